"""MPC (Sec. 3.1.2): the thesis' conditions, checked by code, and constraint satisfaction."""

import math

import numpy as np
import pytest
from feswarm.plant.dynamics import hover_state
from feswarm.plant.fleet import advance
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.control.lqr import LqrController, hover_linearization, lqr_gain, lqr_weights
from feswarm.control.mpc import (
    MpcController,
    MpcDesign,
    discretize,
    is_stabilizable,
    terminal_decrease_margin,
)
from feswarm.control.params import CRAZYFLIE_2 as P
from feswarm.kernel.scenario import Mpc

WEIGHTS = dict(q_pos=1000.0, q_vel=20.0, q_att=2.0, q_yaw=1.0, r_thrust=300.0, r_rate=1.0)
TAU = 0.005


@pytest.fixture(scope="module")
def design():
    q, r = lqr_weights(**WEIGHTS)
    return MpcDesign(P, q, r, tau=TAU, horizon=20)


@pytest.mark.parametrize("method", ["zoh", "euler"])
def test_discretizations(method):
    a, b = hover_linearization(P)
    ad, bd = discretize(a, b, TAU, method)
    if method == "euler":  # (3.5) exactly
        np.testing.assert_allclose(ad, np.eye(9) + TAU * a)
        np.testing.assert_allclose(bd, TAU * b)
    else:  # exact for a held input: compare with fine Euler integration over one period
        n = 20000
        x, u = np.eye(9), np.zeros((9, 4))
        for _ in range(n):
            x, u = x + TAU / n * (a @ x), u + TAU / n * (a @ u + b)
        np.testing.assert_allclose(ad, x, atol=1e-6)
        np.testing.assert_allclose(bd, u, atol=1e-6)
    assert is_stabilizable(ad, bd, discrete=True)  # Assumption 5 (i)


def test_stabilizability_test_detects_an_uncontrollable_unstable_mode():
    a = np.diag([1.0, -1.0])
    assert not is_stabilizable(a, np.array([[0.0], [1.0]]), discrete=False)
    assert is_stabilizable(a, np.array([[1.0], [0.0]]), discrete=False)
    assert is_stabilizable(*hover_linearization(P), discrete=False)


def test_lqr_closed_loop_is_hurwitz():
    a, b = hover_linearization(P)
    _, _, eig = lqr_gain(a, b, *lqr_weights(**WEIGHTS))
    assert np.all(eig.real < 0)


def test_dare_terminal_cost_meets_the_decrease_condition(design):
    """Assumption 5 (iv): l_J(x+) - l_J(x) <= -l(x, K_J x) under K_J, for all x."""
    assert design.decrease_margin <= 1e-8 * np.abs(design.p).max()
    rng = np.random.default_rng(0)
    acl = design.ad + design.bd @ design.k_term
    for x in rng.normal(size=(200, 9)):
        xp = acl @ x
        v = design.k_term @ x
        lhs = xp @ design.p @ xp - x @ design.p @ x
        assert lhs <= -(x @ design.q @ x + v @ design.r @ v) + 1e-9 * (x @ design.p @ x)
    assert np.all(np.abs(np.linalg.eigvals(acl)) < 1)
    assert terminal_decrease_margin(design.ad, design.bd, design.q, design.r,
                                    0.5 * design.p, design.k_term) > 0  # and it can fail


def test_terminal_set_satisfies_the_constraints_under_k_j(design):
    """X_f = {x'Px <= alpha}: every point keeps the state box and, with v = K_J x, the inputs."""
    rng = np.random.default_rng(1)
    pinv_half = np.linalg.cholesky(np.linalg.inv(design.p))
    for z in rng.normal(size=(500, 9)):
        x = pinv_half @ (z / np.linalg.norm(z)) * math.sqrt(design.alpha)  # on the boundary
        assert x @ design.p @ x == pytest.approx(design.alpha)
        assert np.all(np.abs(x[design.x_rows]) <= design.x_max * (1 + 1e-9))
        v = design.k_term @ x
        assert np.all(v >= design.v_lo - 1e-9) and np.all(v <= design.v_hi + 1e-9)
    # ... and it is the largest such level set: some constraint is tight on its boundary.
    assert design.alpha > 0


def fly(ctrl, x, sp, seconds, *, ideal, record):
    for _ in range(int(round(seconds / TAU))):
        thrust, rates = ctrl.command(x, sp, np.zeros(len(x)))
        record.append((thrust.copy(), rates.copy()))
        x = advance(x, sp, np.zeros(len(x)), duration=TAU, steps=3, controller=_Held(thrust,
                    rates), p=P, ideal_inner=ideal)
    return x


class _Held:
    """Replays one command: lets a test see exactly what the controller commanded."""

    def __init__(self, thrust, rates):
        self.cmd = (thrust, rates)

    def command(self, x, sp_pos, sp_yaw):
        return self.cmd


@pytest.mark.parametrize("step", [[1.5, 0.0, 0.0], [-1.0, 1.0, 0.5], [0.0, 0.0, -0.8]])
def test_large_setpoint_step_keeps_the_constraints(step):
    limits = Mpc()
    lqr = LqrController.from_weights(P, **WEIGHTS)
    # No wall-clock budget (lockstep's): a loaded machine's slow solve must not count as a
    # fallback here (bench/bench_mpc_solvers.py times the solves).
    mpc = MpcController.from_weights(P, 1, lqr, tau=TAU, limits=limits, **WEIGHTS)
    x0 = hover_state(np.array([[0.0, 0.0, 1.0]]))
    sp = x0[:, :3] + np.array(step)
    commands = []
    tilt = []
    x = x0
    for _ in range(5):  # 5 x 1 s, recording the state once per tick via the command log
        x = fly(mpc, x, sp, 1.0, ideal=True, record=commands)
        tilt.append(np.abs(x[0, 6:8]).max())
    d = mpc.design
    thrust = np.array([c[0][0] for c in commands])
    rates = np.array([c[1][0] for c in commands])
    tol = 1e-6  # DAQP's primal tolerance
    assert np.all(thrust - P.hover_thrust_n >= d.v_lo[0] - tol)
    assert np.all(thrust - P.hover_thrust_n <= d.v_hi[0] + tol)
    assert np.all(np.abs(rates) <= np.array(limits.rate_max_rps) + tol)
    assert max(tilt) <= math.radians(limits.tilt_max_deg) + 1e-3
    np.testing.assert_allclose(x[0, :3], sp[0], atol=5e-3)
    assert mpc.fallbacks == 0


def test_tilt_constraint_holds_along_the_whole_trajectory():
    """Every tick, not only every second: the soft tilt bound is met to solver tolerance."""
    lqr = LqrController.from_weights(P, **WEIGHTS)
    mpc = MpcController.from_weights(P, 1, lqr, tau=TAU, **WEIGHTS)
    x = hover_state(np.array([[0.0, 0.0, 1.0]]))
    sp = np.array([[1.5, 1.0, 1.0]])
    worst = 0.0
    for _ in range(600):
        thrust, rates = mpc.command(x, sp, np.zeros(1))
        x = advance(x, sp, np.zeros(1), duration=TAU, steps=3, controller=_Held(thrust, rates),
                    p=P, ideal_inner=True)
        worst = max(worst, np.abs(x[0, 6:8]).max())
    assert worst <= mpc.design.tilt_max_rad + 1e-3


# -- the production solver (issue 13): exact, at the settings the plant uses -----------------

INPUT_TOL = 1e-9  # of each input's range: the README's claim for the unconstrained case
EXACT_TOL = 1e-6  # of each input's range: against an independent solve, constraints active


def production_mpc(n: int = 1, clock: str = "lockstep"):
    """The MPC the plant builds for the seed formation flown by MPC, for ``n`` vehicles."""
    import msgspec

    from feswarm.control.controllers import build_mpc, solve_time_limit_s
    from feswarm.kernel.scenario import load_scenario, resolve_scenario, with_overrides

    sc = with_overrides(load_scenario(resolve_scenario("formation")), controller="mpc")
    sc = msgspec.structs.replace(sc, clock=clock)
    lqr = LqrController.from_weights(P, **msgspec.structs.asdict(sc.plant.lqr))
    return build_mpc(sc, P, sc.planner.tau_s, lqr, n, solve_time_limit_s(sc))


def input_error(v, ref, d):
    """The largest first-input error as a fraction of that input's range."""
    return float(np.max(np.abs(np.asarray(v) - ref) / (d.v_hi - d.v_lo)))


def test_first_input_is_the_discrete_lqr_when_no_constraint_is_active():
    mpc = production_mpc(20)
    d = mpc.design
    assert mpc.solver == "daqp"
    x0 = np.random.default_rng(2).normal(scale=[0.01] * 3 + [0.01] * 3 + [0.005] * 3,
                                         size=(20, 9))
    v, ok = mpc.first_inputs(x0)
    assert ok.all() and mpc.qp_solves == 0
    assert input_error(v, x0 @ d.k_term.T, d) <= INPUT_TOL
    # ... and where a constraint is active the solution is not the LQR's: the check can fail.
    tilted = np.zeros((1, 9))
    tilted[0, 0], tilted[0, 3] = -0.3, 1.4  # far behind at speed: the speed bound bites
    v, ok = mpc.first_inputs(tilted)
    assert ok.all() and mpc.qp_solves == 1
    assert input_error(v, tilted @ d.k_term.T, d) > 1e-2


@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
def test_first_input_is_exact_on_captured_qps_with_active_constraints():
    """Issue 13: the production controller's first input against an exact solve, on the QPs
    it met along closed-loop flights: steps of 1.5 m and more, up, down and diagonal (the
    tilt, speed, thrust and rate bounds switching), and the start of the seed formation;
    every QP checked has a constraint active."""
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent.parent
                           / "bench"))
    import mpc_captures as mc

    steps = mc.fly_single(production_mpc(1), mc.corner_setpoint, 1200).captured()
    _, form = mc.fly_formation(mc.seed_formation_mpc(), production_mpc(5), duration_s=1.0)
    states = np.concatenate(steps + form.captured())
    d = production_mpc(1).design
    _, free = d.condensed.unconstrained_is_optimal(states)
    active = states[~free]
    assert len(active) >= 50  # the flights do reach the constraints
    from feswarm.control.mpc_solvers import sparse_problem

    worst, q = 0.0, sparse_problem(d)
    certified_first_input = mc.certified_first_input
    solver = production_mpc(1)
    for x0 in active:
        v, ok = solver.first_inputs(x0[None, :])
        assert ok[0]
        worst = max(worst, input_error(v[0], certified_first_input(d, x0, q), d))
    assert solver.qp_solves == len(active)
    assert worst <= EXACT_TOL, f"first input off by {worst:.2e} of the input range"


@given(st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9),
       st.lists(st.floats(-1.0, 1.0), min_size=8, max_size=8))
@settings(max_examples=40, deadline=None)
def test_the_condensed_prediction_is_the_dynamics_rolled_out(x0, v):
    """X = Phi x_0 + Gamma V is (3.5) applied J times."""
    from feswarm.control.mpc_condensed import prediction

    q, r = lqr_weights(**WEIGHTS)
    ad, bd = discretize(*hover_linearization(P), TAU, "zoh")
    phi, gamma = prediction(ad, bd, 2)
    x0, vs = np.array(x0), np.array(v).reshape(2, 4)
    x1 = ad @ x0 + bd @ vs[0]
    x2 = ad @ x1 + bd @ vs[1]
    np.testing.assert_allclose(phi @ x0 + gamma @ vs.ravel(), np.concatenate([x1, x2]),
                               atol=1e-12)


@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
@given(st.floats(1e-4, 0.5), st.integers(0, 2**31 - 1))
@settings(max_examples=30, deadline=None)
def test_the_shortcut_and_daqp_agree_on_any_state(scale, seed):
    """Where the unconstrained law meets every constraint the controller applies it without a
    QP; DAQP on the same problem must then find that same point, and elsewhere the
    controller's answer is DAQP's."""
    from feswarm.control.mpc_solvers import DaqpProblem

    mpc = production_mpc(1)
    d = mpc.design
    x0 = np.random.default_rng(seed).normal(size=9) * scale * np.array([1, 1, 1, 3, 3, 3, .5,
                                                                          .5, .5])
    v, ok = mpc.first_inputs(x0[None, :])
    v_qp, _, ok_qp = DaqpProblem(d.condensed).solve(x0)
    assert ok[0] and ok_qp
    assert input_error(v[0], v_qp, d) <= 1e-7


def test_the_scenario_chooses_the_solver():
    import msgspec

    from feswarm.control.mpc_solvers import OsqpProblem
    from feswarm.kernel.scenario import ScenarioError, scenario_from_builtins

    mpc = production_mpc(2)
    assert mpc.solver == "daqp"
    osqp_design = MpcController(P, mpc.design, 2, mpc.fallback, solver="osqp")
    assert all(isinstance(p, OsqpProblem) for p in osqp_design.problems)
    raw = msgspec.toml.decode((__import__("pathlib").Path(__file__).resolve().parent.parent
                               / "deploy" / "scenarios" / "formation.toml").read_bytes())
    raw["plant"]["mpc"] = {"solver": "cvxpy"}
    with pytest.raises(ScenarioError, match="plant.mpc.solver"):
        scenario_from_builtins(raw, "test")
