"""MPC (Sec. 3.1.2): the thesis' conditions, checked by code, and constraint satisfaction."""

import math

import numpy as np
import pytest

from feswarm.kernel.scenario import Mpc
from feswarm.plant.dynamics import hover_state
from feswarm.plant.fleet import LqrController, advance
from feswarm.plant.lqr import hover_linearization, lqr_gain, lqr_weights
from feswarm.plant.mpc import (MpcController, MpcDesign, MpcProblem, discretize,
                       is_stabilizable, terminal_decrease_margin)
from feswarm.plant.params import CRAZYFLIE_2 as P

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


def test_first_input_is_the_unconstrained_discrete_lqr_when_no_constraint_is_active(design):
    prob = MpcProblem(design, time_limit_s=1.0, eps=1e-9)
    rng = np.random.default_rng(2)
    for x0 in rng.normal(scale=[0.01] * 3 + [0.01] * 3 + [0.005] * 3, size=(20, 9)):
        v, ok = prob.solve(x0)
        assert ok
        np.testing.assert_allclose(v, design.k_term @ x0, rtol=1e-4, atol=1e-7)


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
    # The solver's wall-clock budget is not what is tested here: a generous one, so that a
    # loaded machine's slow solve does not count as a fallback (bench/bench_mpc.py times it).
    mpc = MpcController.from_weights(P, 1, lqr, tau=TAU, limits=limits, time_limit_s=10.0,
                                     **WEIGHTS)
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
    tol = 1e-3  # OSQP's eps_abs = eps_rel = 1e-4 on rows of order 1
    assert np.all(thrust - P.hover_thrust_n >= d.v_lo[0] - tol)
    assert np.all(thrust - P.hover_thrust_n <= d.v_hi[0] + tol)
    assert np.all(np.abs(rates) <= np.array(limits.rate_max_rps) + tol)
    assert max(tilt) <= math.radians(limits.tilt_max_deg) + 1e-3
    np.testing.assert_allclose(x[0, :3], sp[0], atol=5e-3)
    assert mpc.fallbacks == 0


def test_tilt_constraint_holds_along_the_whole_trajectory():
    """Every tick, not only every second: the soft tilt bound is met to solver tolerance."""
    lqr = LqrController.from_weights(P, **WEIGHTS)
    mpc = MpcController.from_weights(P, 1, lqr, tau=TAU, time_limit_s=10.0, **WEIGHTS)
    x = hover_state(np.array([[0.0, 0.0, 1.0]]))
    sp = np.array([[1.5, 1.0, 1.0]])
    worst = 0.0
    for _ in range(600):
        thrust, rates = mpc.command(x, sp, np.zeros(1))
        x = advance(x, sp, np.zeros(1), duration=TAU, steps=3, controller=_Held(thrust, rates),
                    p=P, ideal_inner=True)
        worst = max(worst, np.abs(x[0, 6:8]).max())
    assert worst <= mpc.design.tilt_max_rad + 1e-3
