"""Coverage core: Voronoi cells (1.9), Algorithm 2, density integrals, Lloyd step (4.14)."""

import numpy as np
import pytest
import scipy.spatial
from feswarm.agents.coverage import adjustable_radius_cell, lloyd_step
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.special import erf

import feswarm.math.voronoi
from feswarm.math.density import GaussianMixture, cell_moments, cell_moments_quadrature
from feswarm.math.density import moments as assembly  # where cell_moments finds the fallback
from feswarm.math.voronoi import CoincidentAgents, voronoi_cell

BOXES = {2: (np.array([-2.0, -1.0]), np.array([2.0, 1.5])),
         3: (np.array([-2.0, -1.0, 0.0]), np.array([2.0, 1.5, 2.0]))}


def volume(verts):
    return scipy.spatial.ConvexHull(verts).volume


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("n", [1, 2, 7, 20])
@pytest.mark.parametrize("seed", range(3))
def test_cells_partition_the_region(d, n, seed):
    lo, hi = BOXES[d]
    p = np.random.default_rng(seed).uniform(lo, hi, size=(n, d))
    cells = [voronoi_cell(p[i], np.delete(p, i, axis=0), lo, hi) for i in range(n)]
    assert sum(volume(c) for c in cells) == pytest.approx(np.prod(hi - lo), rel=1e-9)
    for i, c in enumerate(cells):  # each cell holds its generator and is nearest to it
        q = c.mean(axis=0)
        assert np.argmin(np.linalg.norm(p - q, axis=1)) == i


@pytest.mark.parametrize("d", [2, 3])
def test_agents_on_the_boundary_and_nearly_coincident(d):
    lo, hi = BOXES[d]
    corner = lo.copy()
    other = lo + 1e-7  # 0.1 um away: still two well-defined cells
    c1 = voronoi_cell(corner, other[None], lo, hi)
    c2 = voronoi_cell(other, corner[None], lo, hi)
    assert volume(c1) + volume(c2) == pytest.approx(np.prod(hi - lo), rel=1e-9)
    with pytest.raises(CoincidentAgents):
        voronoi_cell(corner, corner[None], lo, hi)


def hard_configuration(seed: int, n: int, d: int) -> np.ndarray:
    """n agents in the box: some on its faces and corners, some in tight pairs (1e-6 to
    1e-3 m apart), the rest uniform."""
    lo, hi = BOXES[d]
    rng = np.random.default_rng(seed)
    p = rng.uniform(lo, hi, size=(n, d))
    on_face = rng.random((n, d)) < 0.15
    p = np.where(on_face, np.where(rng.random((n, d)) < 0.5, lo, hi), p)
    for k in range(1, n, 4):  # every fourth agent right next to the one before
        step = rng.normal(size=d)
        p[k] = np.clip(p[k - 1] + step / np.linalg.norm(step) * 10 ** rng.uniform(-6, -3),
                       lo, hi)
    keep = [0]  # coincident after clipping: not a configuration (CoincidentAgents)
    for k in range(1, n):
        if np.min(np.linalg.norm(p[keep] - p[k], axis=1)) > 1e-7:
            keep.append(k)
    return p[keep]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 50), r0=st.floats(0.05, 1.0),
       d=st.sampled_from([2, 3]), who=st.integers(0, 49))
def test_adjustable_radius_gives_exactly_the_full_knowledge_cell(seed, n, r0, d, who):
    lo, hi = BOXES[d]
    p = hard_configuration(seed, n, d)
    i = who % len(p)
    me, others = p[i], np.delete(p, i, axis=0)

    def sense(r):
        return others[np.linalg.norm(others - me, axis=1) <= r]

    got = adjustable_radius_cell(me, sense, lo, hi, r0=r0)
    full = voronoi_cell(me, others, lo, hi)
    assert volume(got.vertices) == pytest.approx(volume(full), rel=1e-9)
    hd = scipy.spatial.distance.directed_hausdorff
    assert max(hd(got.vertices, full)[0], hd(full, got.vertices)[0]) < 1e-9
    assert got.radius >= 2 * np.linalg.norm(got.vertices - me, axis=1).max() or \
        got.radius >= np.linalg.norm(hi - lo)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 30), r0=st.floats(0.05, 1.0),
       d=st.sampled_from([2, 3]), beyond=st.floats(1e-9, 1.0))
def test_an_agent_measured_outside_the_region_gets_the_cell_of_its_nearest_point(
        seed, n, r0, d, beyond):
    """Noise near the boundary, or a lying pose: the agent is up to 1 m outside the box.
    Its cell is the exact full-knowledge cell of its nearest point of the region (sensing
    around the measured point reaches that much farther), never an exception."""
    lo, hi = BOXES[d]
    rng = np.random.default_rng(seed)
    p = hard_configuration(seed, n, d)
    me_in = p[0]
    away = rng.normal(size=d)
    away[rng.integers(d)] += np.sign(away[0]) or 1.0  # mostly off one face
    me = np.clip(me_in + away / np.linalg.norm(away) * (np.linalg.norm(hi - lo)), lo, hi)
    direction = np.where(me >= hi, 1.0, np.where(me <= lo, -1.0, 0.0))
    if not direction.any():
        direction[0] = 1.0
        me[0] = hi[0]
    measured = me + direction * beyond  # outside, by up to 1 m along the faces it is on
    others = p[1:]
    others = others[np.linalg.norm(others - me, axis=1) > 1e-6]  # not coincident with me

    def sense(r):
        return others[np.linalg.norm(others - measured, axis=1) <= r]

    got = adjustable_radius_cell(measured, sense, lo, hi, r0=r0)
    full = voronoi_cell(me, others, lo, hi)
    assert volume(got.vertices) == pytest.approx(volume(full), rel=1e-9)


@pytest.mark.parametrize("d", [2, 3])
def test_the_evaluation_gives_a_vehicle_outside_the_region_its_nearest_points_cell(d):
    """The monitor's ground truth on a row with a vehicle 0.2 m outside (a lying pose, or
    noise at the boundary): no exception, and the cell its agent computes."""
    from feswarm.monitor.coverage_eval import cells, centroids_and_cost

    lo, hi = BOXES[d]
    y = np.array([hi + 0.2, (lo + hi) / 2, lo + 0.3 * (hi - lo)])
    got = cells(y, lo, hi)
    assert volume(got[0]) == pytest.approx(volume(voronoi_cell(hi, y[1:], lo, hi)), rel=1e-12)
    rho = GaussianMixture.single(np.zeros(d), np.eye(d))
    centroids, cost = centroids_and_cost(y, rho, lo, hi)
    assert np.isfinite(centroids).all() and np.isfinite(cost)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 50), d=st.sampled_from([2, 3]))
def test_cells_of_hard_configurations_tile_the_region(seed, n, d):
    lo, hi = BOXES[d]
    p = hard_configuration(seed, n, d)
    cells = [voronoi_cell(p[i], np.delete(p, i, axis=0), lo, hi) for i in range(len(p))]
    assert sum(volume(c) for c in cells) == pytest.approx(np.prod(hi - lo), rel=1e-9)


def phi(x):
    return np.exp(-x * x / 2) / np.sqrt(2 * np.pi)


def box_moments(lo, hi, mu, sig):
    """Exact mass and first moment of an isotropic Gaussian over a box (erf)."""
    a, b = (lo - mu) / sig, (hi - mu) / sig
    px = 0.5 * (erf(b / np.sqrt(2)) - erf(a / np.sqrt(2)))
    mass = np.prod(px)
    return mass, mass * (mu + sig * (phi(a) - phi(b)) / px)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("sig", [0.05, 0.3, 2.0])
def test_moments_match_the_exact_box_integrals_to_1e8(d, sig):
    lo, hi = BOXES[d]
    mu = np.array([0.3, -0.2, 0.7][:d])
    rho = GaussianMixture.single(mu, np.eye(d) * sig**2)
    verts = np.array(np.meshgrid(*zip(lo, hi))).reshape(d, -1).T
    m = cell_moments(verts, rho)
    mass, first = box_moments(lo, hi, mu, sig)
    assert abs(m.mass - mass) <= 1e-8 * mass
    np.testing.assert_allclose(m.first, first, rtol=1e-8, atol=1e-8 * mass)


def test_second_moment_and_mixtures_against_a_fine_reference():
    lo, hi = BOXES[2]
    rho = GaussianMixture(np.array([0.7, 0.3]), np.array([[0.2, 0.1], [-1.0, 0.5]]),
                          np.array([[[0.04, 0.01], [0.01, 0.02]], [[0.5, 0.0], [0.0, 0.1]]]))
    cell = voronoi_cell(np.array([0.0, 0.0]), np.array([[1.0, 0.5], [-0.5, -0.8]]), lo, hi)
    m = cell_moments(cell, rho)
    ref = cell_moments_quadrature(cell, rho, rtol=1e-14, n=12)
    assert m.mass == pytest.approx(ref.mass, rel=1e-9)
    np.testing.assert_allclose(m.second, ref.second, rtol=1e-8, atol=1e-10)
    # Whole box of a wide density: the mass is the box's probability.
    wide = GaussianMixture.single([0.0, 0.25], np.eye(2) * 100.0)
    verts = np.array(np.meshgrid(*zip(lo, hi))).reshape(2, -1).T
    mass, _ = box_moments(lo, hi, np.array([0.0, 0.25]), 10.0)
    assert cell_moments(verts, wide).mass == pytest.approx(mass, rel=1e-10)


def test_lloyd_step_moves_to_the_centroid_within_the_ball():
    lo, hi = BOXES[2]
    rho = GaussianMixture.single([1.0, 0.5], np.eye(2) * 0.1)
    y = np.array([-1.5, -0.5])
    cell = voronoi_cell(y, np.zeros((0, 2)), lo, hi)  # alone: the cell is the box
    z = lloyd_step(y, cell, rho, nu=0.1, lo=lo, hi=hi)
    c = cell_moments(cell, rho).centroid
    assert np.linalg.norm(z - y) == pytest.approx(0.1)
    np.testing.assert_allclose((z - y) / 0.1, (c - y) / np.linalg.norm(c - y), atol=1e-9)
    far = lloyd_step(c, cell, rho, nu=0.1, lo=lo, hi=hi)  # at the centroid: a fixed point
    np.testing.assert_allclose(far, c, atol=1e-9)


def test_generic_cells_need_no_lp(monkeypatch):
    def no_lp(hs):
        raise AssertionError("Chebyshev LP called for a cell with an interior generator")

    monkeypatch.setattr(feswarm.math.voronoi, "chebyshev_centre", no_lp)
    for d in (2, 3):
        lo, hi = BOXES[d]
        p = np.random.default_rng(d).uniform(lo, hi, size=(11, d))
        for i in range(len(p)):
            voronoi_cell(p[i], np.delete(p, i, axis=0), lo, hi)
        voronoi_cell(lo, p[1:], lo, hi)  # a generator on the corner: a point inside is found


def random_spd(rng, d, sig_lo, sig_hi):
    q, _ = np.linalg.qr(rng.normal(size=(d, d)))
    sig = np.exp(rng.uniform(np.log(sig_lo), np.log(sig_hi), d))
    return q @ np.diag(sig**2) @ q.T


def random_cell(rng, d, n, corner):
    lo, hi = BOXES[d]
    p = rng.uniform(lo, hi, size=(n, d))
    if corner:
        p[0] = lo
    return voronoi_cell(p[0], p[1:], lo, hi)


def assert_moments_close(got, ref, cell, rtol=1e-8):
    size = float(np.abs(cell).max() + np.ptp(cell, axis=0).max())
    assert got.mass == pytest.approx(ref.mass, rel=rtol, abs=0)
    np.testing.assert_allclose(got.first, ref.first, rtol=0, atol=rtol * ref.mass * size)
    np.testing.assert_allclose(got.second, ref.second, rtol=0,
                               atol=rtol * ref.mass * size**2)


def reference_moments(cell, rho, n=10):
    """The volume quadrature per component, refined uniformly first (twice in 2D, once in
    3D): left alone, its test (children against parent) can stop early, ~1e-8 off, at a
    narrow 3D peak. The constant part with a rule exact for it (degree 2 + Duffy's 3)."""
    d = cell.shape[1]
    parts = [cell_moments_quadrature(cell, GaussianMixture.single(m, c, w), n=n,
                                     min_depth=4 - d, rtol=1e-13 if d == 2 else 1e-12)
             for w, m, c in zip(rho.weights, rho.means, rho.covs)]
    parts.append(cell_moments_quadrature(cell, rho._replace(weights=rho.weights * 0), n=4))
    return type(parts[0])(sum(p.mass for p in parts), sum(p.first for p in parts),
                          sum(p.second for p in parts))


SIGMA_RANGE = {2: (0.03, 3.0), 3: (0.1, 3.0)}  # the 3D reference takes seconds below 0.1


@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), d=st.sampled_from([2, 2, 3]), n=st.integers(1, 12),
       corner=st.booleans(), k=st.integers(1, 3), uniform=st.sampled_from([0.0, 0.0, 0.05]))
def test_fast_moments_match_the_volume_quadrature(seed, d, n, corner, k, uniform):
    """Random Voronoi cells, Gaussians anywhere (also outside the cell and far in its tail),
    random anisotropic covariances, mixtures with a constant part."""
    rng = np.random.default_rng(seed)
    cell = random_cell(rng, d, n, corner)
    lo, hi = BOXES[d]
    rho = GaussianMixture(rng.uniform(0.1, 1.0, k), rng.uniform(lo - 1, hi + 1, size=(k, d)),
                          np.stack([random_spd(rng, d, *SIGMA_RANGE[d]) for _ in range(k)]),
                          uniform)
    got = cell_moments(cell, rho)
    ref = reference_moments(cell, rho)
    if ref.mass == 0.0:  # underflow: e^-745 and below
        assert got.mass == 0.0
        return
    # The reference is a quadrature too: where it has not converged (a second one of
    # another order disagrees beyond 1e-9; seen at a 3D cell 1e-55 deep in the tail, and
    # once ~1.4e-8 off on a whole box) it gives no verdict. The tail has its own test.
    finer = reference_moments(cell, rho, n=12)
    assume(abs(finer.mass - ref.mass) <= 1e-9 * finer.mass)
    assert_moments_close(got, finer, cell)


@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("sig", [0.03, 0.1])
def test_far_tail_cells_stay_relative_accurate(d, sig):
    """The cell 9 to 30 sigma from a narrow Gaussian (at a neighbour): the mass is 1e-18 to
    1e-190, and still right to 1e-8."""
    lo, hi = BOXES[d]
    p = np.array([[1.5, 1.0, 1.5], [0.0, 0.0, 1.0], [-1.0, 0.5, 0.5]])[:, :d]
    cell = voronoi_cell(p[0], p[1:], lo, hi)
    rho = GaussianMixture.single(p[1], np.diag(np.linspace(1.0, 1.2, d) * sig) ** 2)
    got = cell_moments(cell, rho)
    ref = cell_moments_quadrature(cell, rho, rtol=1e-13, n=10 if d == 2 else 8)
    assert 0.0 < ref.mass < 1e-15
    assert_moments_close(got, ref, cell)


def test_thin_cells_fall_back_to_the_quadrature(monkeypatch):
    """A sliver 1e-7 wide: the boundary terms cancel to 1e-7, so the quadrature is used."""
    lo, hi = BOXES[2]
    cell = voronoi_cell(lo + 1e-7, lo[None], lo, hi)
    cell = voronoi_cell(lo, (lo + 1e-7)[None], lo, hi)
    rho = GaussianMixture.single([-1.9, -0.9], np.eye(2) * 0.01)
    calls = []
    real = cell_moments_quadrature

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(assembly, "cell_moments_quadrature", counted)
    got = cell_moments(cell, rho)
    assert calls
    assert_moments_close(got, real(cell, rho, rtol=1e-13, n=10), cell)


@pytest.mark.parametrize("d", [2, 3])
def test_uniform_density_gives_volume_and_centroid_exactly(d):
    lo, hi = BOXES[d]
    box = np.array(np.meshgrid(*zip(lo, hi))).reshape(d, -1).T
    rho = GaussianMixture(np.zeros(0), np.zeros((0, d)), np.zeros((0, d, d)), uniform=2.5)
    m = cell_moments(box, rho)
    assert m.mass == pytest.approx(2.5 * np.prod(hi - lo), rel=1e-12)
    np.testing.assert_allclose(m.centroid, (lo + hi) / 2, rtol=0, atol=1e-12)
    var = np.diag((hi**3 - lo**3) / (3 * (hi - lo)))  # E[q_i^2] on [lo, hi]
    var += np.outer((lo + hi) / 2, (lo + hi) / 2) * (1 - np.eye(d))
    np.testing.assert_allclose(m.second / m.mass, var, rtol=0, atol=1e-12)
    p = np.random.default_rng(0).uniform(lo, hi, size=(9, d))
    cell = voronoi_cell(p[0], p[1:], lo, hi)
    m = cell_moments(cell, rho)
    assert m.mass == pytest.approx(2.5 * volume(cell), rel=1e-12)
    tri = scipy.spatial.Delaunay(cell)  # an independent triangulation for the centroid
    simp = cell[tri.simplices]
    vol = np.abs(np.linalg.det(simp[:, 1:] - simp[:, :1])) / (2 if d == 2 else 6)
    np.testing.assert_allclose(m.centroid, vol @ simp.mean(axis=1) / vol.sum(), atol=1e-12)


def test_pdf_includes_the_uniform_part_and_integrates_to_one():
    rho = GaussianMixture(np.array([0.6, 0.4]), np.array([[0.1, 0.2], [-0.3, 0.0]]),
                          np.array([[[0.04, 0.01], [0.01, 0.02]], [[0.5, 0.0], [0.0, 0.1]]]),
                          uniform=0.01)
    q = np.array([[0.0, 0.0], [5.0, 5.0]])
    ref = sum(w * np.exp(-0.5 * (q - m) @ np.linalg.inv(c) @ (q - m).T).diagonal()
              / (2 * np.pi * np.sqrt(np.linalg.det(c)))
              for w, m, c in zip(rho.weights, rho.means, rho.covs)) + 0.01
    np.testing.assert_allclose(rho.pdf(q), ref, rtol=1e-13)
    big = np.array([[-30.0, -30.0], [30.0, -30.0], [30.0, 30.0], [-30.0, 30.0]])
    assert cell_moments(big, rho).mass == pytest.approx(1.0 + 0.01 * 3600, rel=1e-12)


# -- no crash on any state (issue 12, item 4) ------------------------------------------------

any_points = st.integers(2, 3).flatmap(lambda d: st.tuples(st.just(d), st.lists(
    st.tuples(*[st.sampled_from([-3.0, -2.0, -1.0, 0.0, 0.5, 1.0, 1.5, 2.0, 3.0])
                | st.floats(-3.0, 3.0)] * d), min_size=1, max_size=8)))


@settings(max_examples=60, deadline=None)
@given(any_points)
def test_the_evaluation_takes_any_positions_inside_or_outside_the_region(case):
    """The monitor's ground truth on arbitrary rows, vehicles outside the region and on top
    of each other included: finite centroids and cost, never an exception."""
    from feswarm.monitor.coverage_eval import centroids_and_cost

    d, pts = case
    lo, hi = BOXES[d]
    y = np.array(pts, dtype=float)
    rho = GaussianMixture.single(np.zeros(d), np.eye(d))
    centroids, cost = centroids_and_cost(y, rho, lo, hi)
    assert np.isfinite(centroids).all() and np.isfinite(cost)


@settings(max_examples=60, deadline=None)
@given(any_points)
def test_an_agents_cell_from_any_positions_is_one_or_a_named_refusal(case):
    """Algorithm 2 for the first vehicle among arbitrary others: a cell inside the region
    with a finite Lloyd step, or CoincidentAgents / ValueError, which the planner holds on
    (agents/coverage_planner.py); never anything else."""
    d, pts = case
    lo, hi = BOXES[d]
    y = np.array(pts, dtype=float)
    me, others = y[0], y[1:]
    rho = GaussianMixture.single(np.zeros(d), np.eye(d))
    try:
        cell = adjustable_radius_cell(
            me, lambda r: others[np.linalg.norm(others - me, axis=1) <= r], lo, hi, r0=0.5)
    except (CoincidentAgents, ValueError):
        return
    assert (cell.vertices >= lo - 1e-9).all() and (cell.vertices <= hi + 1e-9).all()
    step = lloyd_step(np.clip(me, lo, hi), cell.vertices, rho, nu=0.1, lo=lo, hi=hi)
    assert np.isfinite(step).all()
