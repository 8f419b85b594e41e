"""Coverage core: Voronoi cells (1.9), Algorithm 2, density integrals, Lloyd step (4.14)."""

import numpy as np
import pytest
import scipy.spatial
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import erf

from agents.coverage import adjustable_radius_cell, lloyd_step
from feswarm.density import GaussianMixture, cell_moments
from feswarm.voronoi import CoincidentAgents, voronoi_cell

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


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 25), r0=st.floats(0.05, 1.0),
       d=st.sampled_from([2, 3]))
def test_adjustable_radius_gives_exactly_the_full_knowledge_cell(seed, n, r0, d):
    lo, hi = BOXES[d]
    p = np.random.default_rng(seed).uniform(lo, hi, size=(n, d))
    me, others = p[0], p[1:]

    def sense(r):
        return others[np.linalg.norm(others - me, axis=1) <= r]

    got = adjustable_radius_cell(me, sense, lo, hi, r0=r0)
    full = voronoi_cell(me, others, lo, hi)
    assert volume(got.vertices) == pytest.approx(volume(full), rel=1e-9)
    assert scipy.spatial.distance.directed_hausdorff(got.vertices, full)[0] < 1e-9
    assert got.radius >= 2 * np.linalg.norm(got.vertices - me, axis=1).max() or \
        got.radius >= np.linalg.norm(hi - lo)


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
    ref = cell_moments(cell, rho, rtol=1e-14, n=12)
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
