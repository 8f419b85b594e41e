"""The plain-float 2D coverage core (feswarm.math.owens, cell2d, moments2d; the agent's
Algorithm 2 and Lloyd step) against the numpy/scipy reference it replaces on the agent's hot
path: Owen's T and Phi, cells, masses, moments and centroids to 1e-9 relative or better, over
random cells with far-away components (deep tail), thin, tiny and corner cells, agents on
the boundary and anisotropic, rotated components; and the skip bound."""

import math

import numpy as np
import pytest
import scipy.spatial
from feswarm.agents.coverage import adjustable_radius_cell, lloyd_step
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.special import ndtr as ndtr_ref
from scipy.special import owens_t as owens_t_ref

from feswarm.math import moments2d
from feswarm.math.cell2d import voronoi_cell_2d
from feswarm.math.density import GaussianMixture, Moments, cell_moments, cell_moments_quadrature
from feswarm.math.moments2d import cell_moments_2d, mass_bound, mixture_components
from feswarm.math.owens import dphi, ndtr, owens_t
from feswarm.math.projection import project_box_ball
from feswarm.math.voronoi import CoincidentAgents, voronoi_cell

LO, HI = np.array([-2.0, -1.0]), np.array([2.0, 1.5])
DIAG = float(np.linalg.norm(HI - LO))


def fine_owens_t(h: float, a: float) -> float:
    """T(h, a) for 0 <= a <= 1 by a composite 20-point Gauss-Legendre rule on 64 pieces: an
    independent reference (scipy's owens_t is off by up to 2e-13 relative at h ~ 3.4)."""
    x, w = np.polynomial.legendre.leggauss(20)
    edges = np.linspace(0.0, a, 65)
    mid, half = (edges[1:] + edges[:-1]) / 2, (edges[1:] - edges[:-1]) / 2
    xs = (mid[:, None] + half[:, None] * x).ravel()
    f = np.exp(-0.5 * h * h * (1 + xs * xs)) / (1 + xs * xs)
    return float((f * np.tile(w, 64) * np.repeat(half, 20)).sum() / (2 * np.pi))


@settings(max_examples=400, deadline=None)
@given(h=st.floats(-12, 12), a=st.floats(-1e8, 1e8))
def test_owens_t_matches_scipy(h, a):
    ref = float(owens_t_ref(h, a))
    assert abs(owens_t(h, a) - ref) <= 1e-12 * abs(ref) + 1e-15 * math.exp(-0.5 * h * h)


@settings(max_examples=200, deadline=None)
@given(h=st.floats(0, 5), a=st.floats(1e-9, 1))
def test_owens_t_is_relative_accurate_where_the_moments_use_it(h, a):
    ref = fine_owens_t(h, a)
    assert abs(owens_t(h, a) - ref) <= 2e-15 * ref


@settings(max_examples=300, deadline=None)
@given(x=st.floats(-37, 37), y=st.floats(-37, 37))  # Phi normal, not subnormal
def test_phi_and_its_differences_match_scipy(x, y):
    """Within the rounding of the argument x / sqrt 2, amplified by the tail's slope x."""
    rel = 4e-16 * (1 + max(x * x, y * y))
    assert ndtr(x) == pytest.approx(float(ndtr_ref(x)), rel=rel, abs=0)
    sa, sb = min(x, y), max(x, y)
    terms = (ndtr_ref(-sa), ndtr_ref(-sb)) if sa >= 0 else (ndtr_ref(sb), ndtr_ref(sa))
    assert abs(dphi(sa, sb) - float(terms[0] - terms[1])) <= rel * float(max(terms))


def configuration(seed: int, n: int, scale: float) -> np.ndarray:
    """n agents: some on the box's faces and corners, every fourth 1e-6 to 1e-3 m next to
    the one before, the rest uniform; with ``scale`` < 1 all of them in a patch of that
    fraction of the box (tiny cells)."""
    rng = np.random.default_rng(seed)
    centre = rng.uniform(LO, HI)
    p = np.clip(centre + scale * rng.uniform(LO - HI, HI - LO, size=(n, 2)) / 2, LO, HI)
    on_face = rng.random((n, 2)) < 0.15
    p = np.where(on_face, np.where(rng.random((n, 2)) < 0.5, LO, HI), p)
    for k in range(1, n, 4):
        step = rng.normal(size=2)
        p[k] = np.clip(p[k - 1] + step / np.linalg.norm(step) * 10 ** rng.uniform(-6, -3),
                       LO, HI)
    keep = [0]
    for k in range(1, n):
        if np.min(np.linalg.norm(p[keep] - p[k], axis=1)) > 1e-7:
            keep.append(k)
    return p[keep]


def boundary_gap(points: np.ndarray, poly: np.ndarray) -> float:
    """Largest distance of ``points`` from the boundary of the polygon ``poly``."""
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("pej,ej->pe", points[:, None] - a[None], ab)
                / np.einsum("ej,ej->e", ab, ab), 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]
    return float(np.linalg.norm(points[:, None] - foot, axis=-1).min(axis=1).max())


def area(verts) -> float:
    return float(scipy.spatial.ConvexHull(np.asarray(verts)).volume)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 40),
       scale=st.sampled_from([1.0, 1.0, 1e-2, 1e-4]))
def test_cells_equal_the_reference(seed, n, scale):
    p = configuration(seed, n, scale)
    for i in range(min(len(p), 4)):
        me, others = p[i], np.delete(p, i, axis=0)
        ref = voronoi_cell(me, others, LO, HI)
        got = np.array(voronoi_cell_2d(tuple(me), others.tolist(), LO.tolist(), HI.tolist()))
        # The same polygon: each one's vertices within 1e-9 of the diagonal of the other's
        # boundary (a vertex where two nearly parallel bisectors meet may be one polygon's
        # and lie within round-off of the other's edge). Qhull's own vertices violate the
        # bisector of a pair 1e-7 apart by up to 2e-10 m; this clip keeps every vertex
        # inside every half-plane to round-off (below).
        assert boundary_gap(got, ref) <= 1e-9 * DIAG
        assert boundary_gap(ref, got) <= 1e-9 * DIAG
        assert area(got) == pytest.approx(area(ref), rel=1e-9)
        e = np.roll(got, -1, axis=0) - got
        assert (e[:, 0] * np.roll(e, -1, axis=0)[:, 1]
                - e[:, 1] * np.roll(e, -1, axis=0)[:, 0] > 0).all()  # convex, CCW
        if len(others):
            n_ = others - me
            n_ /= np.linalg.norm(n_, axis=1)[:, None]
            slack = got @ n_.T - np.einsum("ij,ij->i", n_, (others + me) / 2)
            assert slack.max() <= 1e-14 * DIAG


def test_coincident_agents_are_refused_as_by_the_reference():
    with pytest.raises(CoincidentAgents):
        voronoi_cell_2d(tuple(LO), [LO.tolist()], LO.tolist(), HI.tolist())
    cell = voronoi_cell_2d(tuple(LO), [(LO + 1e-7).tolist()], LO.tolist(), HI.tolist())
    assert area(cell) == pytest.approx(area(voronoi_cell(LO, (LO + 1e-7)[None], LO, HI)),
                                       rel=1e-9)


def random_mixture(rng: np.random.Generator, k: int, far: bool, uniform: float
                   ) -> GaussianMixture:
    """k anisotropic, rotated components (sigma 0.03 to 3 m, axis ratio up to 20), means in
    or around the box, or with ``far`` up to 40 m away (deep in their tails)."""
    covs, means = [], []
    for _ in range(k):
        s = math.exp(rng.uniform(math.log(0.03), math.log(3.0)))
        th = rng.uniform(0, np.pi)
        r = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        covs.append(r @ np.diag([s * s, (s / rng.uniform(1, 20)) ** 2]) @ r.T)
        reach = 40.0 if far else 1.0
        means.append(rng.uniform(LO - reach, HI + reach))
    return GaussianMixture(rng.uniform(0.1, 2.0, k), np.array(means), np.array(covs),
                           uniform)


def core_moments(cell: np.ndarray, rho: GaussianMixture):
    comps = mixture_components(rho.weights, rho.means, rho.covs)
    return cell_moments_2d([tuple(v) for v in cell.tolist()], comps, rho.uniform)


def assert_close(got, ref, cell, rtol=1e-9, rtol_second=1e-8):
    """Mass, first moment and centroid within ``rtol``, the second moment within
    ``rtol_second``: the reference's own tested accuracy for it (1e-8 against the volume
    quadrature, tests/test_coverage_math.py), which it does not beat in the deep tail (one
    cell found 4.7e-9 off, this core 3e-10)."""
    size = float(np.abs(cell).max() + np.ptp(cell, axis=0).max())
    mass, fx, fy, sxx, sxy, syy = got
    assert mass == pytest.approx(ref.mass, rel=rtol, abs=0)
    np.testing.assert_allclose([fx, fy], ref.first, rtol=0, atol=rtol * ref.mass * size)
    if np.isfinite(rtol_second):
        np.testing.assert_allclose([[sxx, sxy], [sxy, syy]], ref.second, rtol=0,
                                   atol=max(rtol, rtol_second) * ref.mass * size ** 2)
    np.testing.assert_allclose(np.array([fx, fy]) / mass, ref.centroid, rtol=0,
                               atol=rtol * size)  # relative to the position


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 25), k=st.integers(1, 6),
       scale=st.sampled_from([1.0, 1.0, 1e-2, 1e-3, 1e-4]), far=st.booleans(),
       uniform=st.sampled_from([0.0, 0.01]))
def test_moments_and_centroids_equal_the_reference(seed, n, k, scale, far, uniform):
    """To 1e-9 relative (the second moment 1e-8, the reference's own tested accuracy in
    tests/test_coverage_math.py). Cells under 1e-2 of the box (tiny, or beside a
    near-coincident pair) and cells whose boundary sums cancel beyond 1e-10
    (``round_off_bound``) against the refined volume quadrature (``truth``) instead, within
    that bound; the second moment where its own bound (``round_off_bound(second=True)``:
    the mass' carried through the translation from each component's mean) is below 1e-10."""
    rng = np.random.default_rng(seed)
    p = configuration(seed, n, scale)
    rho = random_mixture(rng, k, far, uniform)
    cell = voronoi_cell(p[0], p[1:], LO, HI)
    ref = cell_moments(cell, rho)
    assume(ref.mass > 1e-280)  # a cell with no representable demand has no centroid
    got = core_moments(cell, rho)
    width = float(np.ptp(cell, axis=0).max())  # tiny also beside a near-coincident pair
    bound = round_off_bound(cell, rho)
    second = 1e-8 if round_off_bound(cell, rho, second=True) <= 1e-10 else np.inf
    if width >= 1e-2 * DIAG and bound <= 1e-10:
        assert_close(got, ref, cell, rtol_second=second)
    else:  # against the truth: where the boundary sums cancel (tiny cells, slivers deep in
        # the tail) the reference's closed forms lose up to 1e-6 (8e-7 in the second moment
        # of a sliver 2e-6 m wide at 1e-117 found; 1.6e-8 in the mass of a cell 4e-4 m wide);
        # this core integrates small cells by cubature (moments2d.SMALL)
        # The second moment of such cells is not held (the Lloyd step uses the mass and the
        # first moment): 1.5e-6 off in a sliver 2e-6 m wide at 1e-117, both ways.
        assert_close(got, truth(cell, rho), cell, rtol=max(1e-9, bound), rtol_second=second)


def whitened_distance(cell: np.ndarray, mean: np.ndarray, inv: np.ndarray) -> float:
    """Distance of the whitened cell from the origin (0 if it holds it)."""
    x = (cell - mean) @ inv.T
    a, b = x, np.roll(x, -1, axis=0)
    e = b - a
    if (e[:, 0] * -a[:, 1] - e[:, 1] * -a[:, 0] >= 0).all():
        return 0.0
    t = np.clip(-np.einsum("ij,ij->i", a, e) / np.einsum("ij,ij->i", e, e), 0.0, 1.0)
    return float(np.linalg.norm(a + t[:, None] * e, axis=1).min())


def round_off_bound(cell: np.ndarray, rho: GaussianMixture, second: bool = False) -> float:
    """The round-off both ways carry, relative to the mass: the boundary terms' magnitudes
    (the conditioning of moments2d and density.moments) times each term's own rounding,
    (1 + d^2) eps at whitened distance d from the cell (the exponent's), times 10 terms. A
    thin sliver deep in the tail (0.13 x 3e-6 m at 26 sigma: 4.8e4 x 680 eps) reaches 7e-8.

    With ``second``, the second moment's, relative to mass x size^2 (``assert_close``): both
    closed forms build it about the origin from the component's, m0 mu mu^T + 2 mu (L M1)^T
    + L M2 L^T, terms of size |mu|^2 m0 that cancel to the cell's |x|^2 m0, so each carries
    the mass' rounding times (1 + (|mu| + |mu - x|)^2 / size^2): a cell 1.3 cm wide with the
    mean 39 m away lost 4.4e-8 (this core) and 4.3e-7 (the reference) at a mass bound of
    2.6e-11."""
    verts = [tuple(v) for v in cell.tolist()]
    total, bound = 0.0, 0.0
    _, inv, _ = rho.cholesky()
    size = float(np.abs(cell).max() + np.ptp(cell, axis=0).max())
    centre = cell.mean(axis=0)
    for c, li in zip(mixture_components(rho.weights, rho.means, rho.covs), inv):
        _, mass, cond = moments2d._component_moments(c, verts)
        mean = np.array([c.mx, c.my])
        d = whitened_distance(cell, mean, li)
        total += abs(mass)
        reach = float(np.linalg.norm(mean) + np.linalg.norm(mean - centre)) / size
        bound += cond * (1 + d * d) * (1 + reach * reach if second else 1.0)
    total += rho.uniform * moments2d.uniform_polygon(verts)[0]
    return 10 * 2.2e-16 * bound / total if total > 0 else np.inf


def truth(cell: np.ndarray, rho: GaussianMixture):
    """The volume quadrature, refined twice everywhere first, per component (the constant
    part exactly): the truth for tiny cells, where the reference's closed forms lose digits
    (also to the edges' directions: its centroid up to 7e-9 m off in one case found, this
    core's 6e-10 m; moments2d.phi_moments_polygon)."""
    parts = [cell_moments_quadrature(cell, GaussianMixture.single(m, c, w), rtol=1e-13,
                                     min_depth=2)
             for w, m, c in zip(rho.weights, rho.means, rho.covs)]
    verts = [tuple(v) for v in cell.tolist()]
    u = [rho.uniform * v for v in moments2d.uniform_polygon(verts)]
    return Moments(sum(q.mass for q in parts) + u[0],
                   sum(q.first for q in parts) + np.array(u[1:3]),
                   sum(q.second for q in parts) + np.array([[u[3], u[4]], [u[4], u[5]]]))


@pytest.mark.parametrize("width", [1e-3, 1e-5, 1e-7])
def test_thin_cells_equal_the_reference(width):
    """Slivers, whose boundary sums cancel: the same fallback (volume quadrature) as the
    reference's where they cancel too much, the closed forms elsewhere."""
    rng = np.random.default_rng(7)
    cell = np.array([[-1.0, 0.0], [1.2, 0.1], [1.2, 0.1 + width], [-1.0, width]])
    for _ in range(5):
        rho = random_mixture(rng, 3, False, 0.01)
        assert_close(core_moments(cell, rho), cell_moments(cell, rho), cell)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 12))
def test_the_mass_bound_holds(seed, n):
    """w Q(d) bounds a component's mass over any cell inside the disc around its vertex mean
    (module doc of moments2d): checked against the reference's mass of the component."""
    rng = np.random.default_rng(seed)
    p = configuration(seed, n, 1.0)
    cell = voronoi_cell(p[0], p[1:], LO, HI)
    rho = random_mixture(rng, 1, rng.random() < 0.5, 0.0)
    c = cell.mean(axis=0)
    r = float(np.linalg.norm(cell - c, axis=1).max())
    bound = mass_bound(mixture_components(rho.weights, rho.means, rho.covs)[0], *c, r)
    assert cell_moments(cell, rho).mass <= bound * (1 + 1e-12)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 12), k=st.integers(1, 32))
def test_skipped_components_change_mass_and_centroid_within_the_stated_bound(seed, n, k):
    """Skipping (mass bounds summing to <= 2^-53 of the mass) against summing every
    component: the mass within 2^-53 relative, the centroid within 2^-53 of the cell's
    diameter, plus the round-off of the sums themselves (1e-13)."""
    rng = np.random.default_rng(seed)
    p = configuration(seed, n, 1.0)
    cell = voronoi_cell(p[0], p[1:], LO, HI)
    rho = random_mixture(rng, k, True, float(rng.choice([0.0, 0.01])))
    comps = mixture_components(rho.weights, rho.means, rho.covs)
    verts = [tuple(v) for v in cell.tolist()]
    got = cell_moments_2d(verts, comps, rho.uniform)
    every = cell_moments_2d(verts, comps, rho.uniform, skip_fraction=0.0)
    assume(every[0] > 1e-280)
    assert got[0] == pytest.approx(every[0], rel=2.0 ** -53 + 1e-13, abs=0)
    diam = float(scipy.spatial.distance.pdist(cell).max())
    gap = math.hypot(got[1] / got[0] - every[1] / every[0], got[2] / got[0] - every[2] / every[0])
    assert gap <= (2.0 ** -53 + 1e-13) * diam + 1e-13 * float(np.abs(cell).max())


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(2, 30), r0=st.floats(0.05, 1.0),
       who=st.integers(0, 29), k=st.integers(1, 4))
def test_the_agents_step_equals_the_reference(seed, n, r0, who, k):
    """Algorithm 2 and the Lloyd step (4.14) of a 2D agent (the plain-float core) against
    the reference's cell, moments and projection, to round-off."""
    rng = np.random.default_rng(seed)
    p = configuration(seed, n, 1.0)
    i = who % len(p)
    me, others = p[i], np.delete(p, i, axis=0)
    got = adjustable_radius_cell(me, lambda r: others[np.linalg.norm(others - me, axis=1) <= r],
                                 LO, HI, r0=r0)
    full = voronoi_cell(me, others, LO, HI)
    assert area(got.vertices) == pytest.approx(area(full), rel=1e-9)
    rho = random_mixture(rng, k, False, 0.01)
    z = lloyd_step(me, got.vertices, rho, nu=0.1, lo=LO, hi=HI)
    # A cell under 1e-2 of the box (beside a near-coincident pair) against the truth: the
    # reference's centroid of one 3e-6 m wide lay outside it (by 3e-6 m), this core's inside.
    tiny = float(np.ptp(full, axis=0).max()) < 1e-2 * DIAG
    m = truth(full, rho) if tiny else cell_moments(full, rho)
    ref = project_box_ball(m.centroid, LO, HI, me, 0.1)
    np.testing.assert_allclose(z, ref, rtol=0, atol=1e-9 * DIAG)  # 1e-9 relative


@pytest.mark.multiprocess  # one short interpreter: only a fresh one shows what a role imports
def test_the_seed_agent_imports_neither_scipy_nor_numba():
    """A 2D coverage agent's modules, and a step with the seed's demand, load neither scipy
    (the reference path's: the agent's modules and a step cost 36 MB against 81 MB with it)
    nor numba (+120 MB once its machine code is loaded, measured)."""
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from feswarm.agents import coverage_planner\n"
            "from feswarm.agents.coverage import adjustable_radius_cell, lloyd_step\n"
            "from feswarm.math.density import GaussianMixture\n"
            "lo, hi = np.array([-2.0, -2.0]), np.array([2.0, 2.0])\n"
            "p = np.array([[0.5, 0.2], [-1.0, 1.0], [1.0, -1.0]])\n"
            "cell = adjustable_radius_cell(p[0], lambda r: p[1:], lo, hi, r0=1.0)\n"
            "rho = GaussianMixture.single([0.1, 0.2], np.eye(2) * 0.3, uniform=0.01)\n"
            "lloyd_step(p[0], cell.vertices, rho, nu=0.1, lo=lo, hi=hi)\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'scipy', 'numba'}))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip() == "[]"


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**31), k=st.integers(1, 6))
def test_the_plain_float_cholesky_equals_numpys(seed, k):
    """To round-off amplified by the covariance's condition number (d - l21^2 cancels)."""
    rho = random_mixture(np.random.default_rng(seed), k, False, 0.0)
    chol, inv, _ = rho.cholesky()
    for c, lk, lik, cov in zip(mixture_components(rho.weights, rho.means, rho.covs), chol, inv,
                               rho.covs):
        ev = np.linalg.eigvalsh(cov)
        tol = 1e-15 * (1 + ev[1] / ev[0])
        for got, ref in ((c.chol, lk), (c.inv, lik)):
            np.testing.assert_allclose(np.reshape(got, (2, 2)), ref, rtol=0,
                                       atol=tol * np.abs(ref).max())
