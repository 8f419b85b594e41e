"""Algorithm 1 and the optimal formation (4.6): known answers, invariants, references."""

import numpy as np
import pytest
import scipy.optimize
from feswarm.agents.formation import formation_gradient, ppgd_step, ppgd_step_floats
from hypothesis import example, given, settings
from hypothesis import strategies as st

from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.math.graph import laplacian, laplacian_blocks
from feswarm.math.optimum import optimal_formation
from feswarm.math.projection import project_box_ball, project_box_ball_floats
from feswarm.math.trajectory import trajectory_point, trajectory_point_floats

LO = np.array([-2.0, -2.0, 0.0])
HI = np.array([2.0, 2.0, 2.0])
LO_F, HI_F = tuple(LO.tolist()), tuple(HI.tolist())  # as plain floats

coord = st.floats(-5.0, 5.0, allow_nan=False)
inside = st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(0.0, 2.0))


@pytest.fixture(scope="module")
def seed_scenario():
    return load_scenario(resolve_scenario("formation"))


# -- the exact box ∩ ball projection --------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(z=st.tuples(coord, coord, coord), c=inside, r=st.floats(1e-3, 3.0))
def test_projection_is_feasible_and_satisfies_the_variational_inequality(z, c, r):
    """x = Pi_C(z) iff x in C and (z - x)·(q - x) <= 0 for every q in C: checked on many q."""
    z, c = np.array(z), np.array(c)
    x = project_box_ball(z, LO, HI, c, r)
    assert np.all(x >= LO - 1e-12) and np.all(x <= HI + 1e-12)
    assert np.linalg.norm(x - c) <= r * (1 + 1e-9) + 1e-12
    rng = np.random.default_rng(0)
    q = rng.uniform(LO, HI, size=(400, 3))
    d = q - c
    q = c + d * np.minimum(1.0, r / np.maximum(np.linalg.norm(d, axis=1), 1e-15))[:, None]
    q = np.clip(q, LO, HI)  # points of box ∩ ball (c is in the box, the box is convex)
    q = q[np.linalg.norm(q - c, axis=1) <= r]
    scale = max(1.0, np.linalg.norm(z - x))
    assert np.all((q - x) @ (z - x) <= 1e-9 * scale)


@settings(max_examples=100, deadline=None)
@given(z=st.tuples(coord, coord, coord), c=inside, r=st.floats(1e-2, 3.0))
@example(z=(2.5, -3.0, 3.0), c=(0.0, 2.0, 1.875), r=2.25)  # two faces met at the same s
def test_projection_matches_a_generic_solver(z, c, r):
    z, c = np.array(z), np.array(c)
    x = project_box_ball(z, LO, HI, c, r)
    ref = scipy.optimize.minimize(
        lambda p: np.sum((p - z) ** 2), x0=c, jac=lambda p: 2 * (p - z), method="SLSQP",
        bounds=list(zip(LO, HI)),
        constraints=[{"type": "ineq", "fun": lambda p: r * r - np.sum((p - c) ** 2),
                      "jac": lambda p: -2 * (p - c)}],
        options={"ftol": 1e-14, "maxiter": 500})
    # SLSQP may stop slightly outside the ball (4e-7 in r^2 on one CI draw), where the cost is
    # lower than the optimum. Pulled radially back into the ball it is feasible (c is in the
    # box, which is convex), so its cost is a true upper bound on the optimum.
    back = c + (ref.x - c) * min(1.0, r / max(np.linalg.norm(ref.x - c), 1e-300))
    assert np.sum((x - z) ** 2) <= np.sum((back - z) ** 2) + 1e-9  # never worse
    np.testing.assert_allclose(x, ref.x, atol=2e-5)


@given(z=inside, c=inside)
def test_projection_is_identity_on_the_set_and_idempotent(z, c):
    z, c = np.array(z), np.array(c)
    r = np.linalg.norm(z - c) + 0.1
    np.testing.assert_allclose(project_box_ball(z, LO, HI, c, r), z)
    x = project_box_ball(z + 10.0, LO, HI, c, 0.3)
    np.testing.assert_allclose(project_box_ball(x, LO, HI, c, 0.3), x, atol=1e-12)


def test_projection_known_answers():
    c = np.array([0.0, 0.0, 1.0])
    # Far along +x: the ball caps the step at r.
    np.testing.assert_allclose(project_box_ball([10.0, 0, 1], LO, HI, c, 0.5), [0.5, 0, 1])
    # Straight down through the floor from near the floor: the box face wins over the ball.
    c2 = np.array([0.0, 0.0, 0.05])
    np.testing.assert_allclose(project_box_ball([0.3, 0, -5], LO, HI, c2, 0.1),
                               [np.sqrt(0.1**2 - 0.05**2), 0, 0.0])


# -- the plain-float projection the agents run, against the numpy reference -----------------


def assert_round_off(got: tuple[float, ...], ref: np.ndarray) -> None:
    """Equal up to the last bits: the two differ only in how a squared norm is rounded."""
    assert isinstance(got, tuple) and all(type(v) is float for v in got)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


@settings(max_examples=500, deadline=None)
@given(z=st.tuples(coord, coord, coord), c=inside, r=st.floats(1e-3, 3.0))
@example(z=(2.5, -3.0, 3.0), c=(0.0, 2.0, 1.875), r=2.25)  # two faces met at the same s
@example(z=(0.0, 0.0, 1.0), c=(0.0, 0.0, 1.0), r=0.1)  # z = c: no direction at all
@example(z=(0.3, 0.0, -5.0), c=(0.0, 0.0, 0.05), r=0.1)  # a face inside the ball
def test_projection_on_floats_agrees_with_the_numpy_reference(z, c, r):
    ref = project_box_ball(np.array(z), LO, HI, np.array(c), r)
    assert_round_off(project_box_ball_floats(z, LO_F, HI_F, c, r), ref)


@settings(max_examples=300, deadline=None)
@given(z=st.tuples(coord, coord), c=st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)),
       r=st.floats(1e-3, 3.0))
def test_projection_on_floats_agrees_with_the_numpy_reference_in_2d(z, c, r):
    """The Lloyd step of 2D coverage projects a centroid in the plane."""
    ref = project_box_ball(np.array(z), LO[:2], HI[:2], np.array(c), r)
    assert_round_off(project_box_ball_floats(z, LO_F[:2], HI_F[:2], c, r), ref)


@settings(max_examples=500, deadline=None)
@given(y=st.tuples(coord, coord, coord),
       nb=st.lists(st.tuples(coord, coord, coord), min_size=0, max_size=5),
       mu=st.floats(0.01, 1.0), nu=st.floats(1e-3, 3.0))
def test_ppgd_step_on_floats_agrees_with_the_numpy_reference(y, nb, mu, nu):
    """Algorithm 1 as the agents run it, on plain floats, and as numpy computes it: any own
    position (a noisy one outside FR too), zero to five neighbours, any step and radius."""
    ref = ppgd_step(np.array(y), np.array(nb).reshape(-1, 3), mu=mu, nu=nu, lo=LO, hi=HI)
    assert_round_off(ppgd_step_floats(y, nb, mu=mu, nu=nu, lo=LO_F, hi=HI_F), ref)


@settings(max_examples=300, deadline=None)
@given(gaps=st.lists(st.floats(0.01, 5.0), min_size=1, max_size=5),
       pts=st.lists(st.tuples(coord, coord, coord), min_size=6, max_size=6),
       t=st.floats(-1.0, 30.0), smooth=st.booleans())
def test_trajectory_on_floats_equals_the_numpy_reference(gaps, pts, t, smooth):
    """The masters' w_j(t): the same operations elementwise, so equal to the last bit."""
    times = np.concatenate([[0.0], np.cumsum(gaps)])
    wp = [(float(tk), *pts[k]) for k, tk in enumerate(times)]
    ref = trajectory_point(np.array(wp), t, smooth=smooth)
    assert trajectory_point_floats(wp, t, smooth=smooth) == tuple(ref.tolist())


# -- the optimum (4.6) ------------------------------------------------------------------------


def test_seed_optimum_is_equally_spaced_on_the_master_segment(seed_scenario):
    l_ii, l_mi = laplacian_blocks(seed_scenario.followers, seed_scenario.masters,
                                  seed_scenario.graph.edges)
    w = np.array([[-1.0, 0.0, 1.0], [2.0, 3.0, 1.0]])
    h = optimal_formation(l_ii, l_mi, w)
    np.testing.assert_allclose(h, [w[0] + (w[1] - w[0]) * s for s in (0.25, 0.5, 0.75)])


@settings(max_examples=50, deadline=None)
@given(n=st.integers(1, 6), m=st.integers(2, 3), seed=st.integers(0, 10_000))
def test_optimum_matches_a_generic_minimiser_of_the_global_cost(n, m, seed):
    """h(w) minimises J (4.2); compare with BFGS on random connected graphs."""
    rng = np.random.default_rng(seed)
    edges = [(k, k + 1) for k in range(n - 1)]  # followers connected (Assumption 6)
    edges += [(int(rng.integers(n)), n + j) for j in range(m)]  # every master attached
    edges += [(int(a), int(b)) for a, b in rng.integers(0, n + m, size=(3, 2)) if a != b
              and not (a >= n and b >= n)]
    lap = laplacian(n + m, edges)
    w = rng.uniform(-2, 2, size=(m, 3))
    h = optimal_formation(lap[:n, :n], lap[:n, n:], w)
    eset = {tuple(sorted(e)) for e in edges}

    def cost(u):
        pts = np.vstack([u.reshape(n, 3), w])
        return 0.5 * sum(np.sum((pts[a] - pts[b]) ** 2) for a, b in eset)

    ref = scipy.optimize.minimize(cost, np.zeros(3 * n), method="BFGS", options={"gtol": 1e-10})
    np.testing.assert_allclose(h.ravel(), ref.x, atol=1e-5)


def test_optimum_is_a_fixed_point_of_ppgd(seed_scenario):
    """Assumption 3(i): z = T(z, w) at the solution; one step from there does not move."""
    sc = seed_scenario
    l_ii, l_mi = laplacian_blocks(sc.followers, sc.masters, sc.graph.edges)
    w = np.array([[-1.2, 1.5, 1.4], [1.4, -1.3, 0.9]])
    h = optimal_formation(l_ii, l_mi, w)
    pos = dict(zip(sc.followers, h)) | dict(zip(sc.masters, w))
    for f in sc.followers:
        nb = np.array([pos[j] for j in sc.neighbours(f)])
        np.testing.assert_allclose(formation_gradient(pos[f], nb), 0.0, atol=1e-12)
        z = ppgd_step(pos[f], nb, mu=sc.planner.mu, nu=sc.planner.nu, lo=LO, hi=HI)
        np.testing.assert_allclose(z, pos[f], atol=1e-12)


def test_ppgd_iterated_alone_converges_linearly_to_the_optimum(seed_scenario):
    """With an ideal plant (y = z), Algorithm 1 converges for mu < 2 / lambda_max(L^II)."""
    sc = seed_scenario
    l_ii, l_mi = laplacian_blocks(sc.followers, sc.masters, sc.graph.edges)
    assert sc.planner.mu < 2 / np.linalg.eigvalsh(l_ii).max()
    w = np.array([[-1.2, 1.5, 1.4], [1.4, -1.3, 0.9]])
    h = optimal_formation(l_ii, l_mi, w)
    pos = {v.id: np.array(v.initial) for v in sc.vehicles} | dict(zip(sc.masters, w))
    errs = []
    for _ in range(400):
        pos |= {f: ppgd_step(pos[f], np.array([pos[j] for j in sc.neighbours(f)]),
                             mu=sc.planner.mu, nu=sc.planner.nu, lo=LO, hi=HI)
                for f in sc.followers}
        errs.append(max(np.linalg.norm(pos[f] - h[k]) for k, f in enumerate(sc.followers)))
    assert errs[-1] < 1e-9
    assert all(b <= a + 1e-12 for a, b in zip(errs, errs[1:]))


def test_ppgd_steps_are_bounded_by_nu_and_stay_in_the_region():
    y = np.array([1.95, 0.0, 0.05])
    far = np.array([[50.0, 0.0, -50.0], [50.0, 10.0, -50.0]])
    z = ppgd_step(y, far, mu=0.5, nu=0.1, lo=LO, hi=HI)
    assert np.linalg.norm(z - y) <= 0.1 + 1e-12
    assert np.all(z >= LO) and np.all(z <= HI)


def test_permuting_neighbours_does_not_change_the_step():
    y = np.array([0.1, 0.2, 1.0])
    nb = np.array([[1.0, 1.0, 1.0], [-1.0, 0.5, 1.2], [0.0, -1.0, 0.5]])
    a = ppgd_step(y, nb, mu=0.3, nu=0.2, lo=LO, hi=HI)
    b = ppgd_step(y, nb[::-1], mu=0.3, nu=0.2, lo=LO, hi=HI)
    np.testing.assert_allclose(a, b)
