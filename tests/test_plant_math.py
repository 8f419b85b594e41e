"""Quadcopter EoMs (2.1)-(2.2), linearization (2.3)/(2.5), LQR (3.3)-(3.4), saturation."""

import numpy as np
import pytest
from feswarm.plant.dynamics import (
    cascade_rhs,
    hover_state,
    mixer,
    outer_rhs,
    quadcopter_rhs,
    rk4_step,
    saturate_wrench,
)
from feswarm.plant.fleet import advance
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.control.lqr import (
    LqrController,
    hover_linearization,
    lqr_gain,
    lqr_weights,
    wrap_angle,
)
from feswarm.control.params import CRAZYFLIE_2 as P

WEIGHTS = dict(q_pos=1000.0, q_vel=20.0, q_att=2.0, q_yaw=1.0, r_thrust=300.0, r_rate=1.0)
PERIOD, STEPS = 0.005, 3  # the seed's plant: 200 Hz outer loop, RK4 at 600 Hz


def fly(x, sp, yaw, seconds, ctrl, *, ideal=False, each=None):
    """Closed loop for ``seconds``, one outer-loop sample per PERIOD; ``each(x)`` per sample."""
    for _ in range(int(round(seconds / PERIOD))):
        x = advance(x, sp, yaw, duration=PERIOD, steps=STEPS, controller=ctrl, p=P,
                    ideal_inner=ideal)
        if each is not None:
            each(x)
    return x


@given(yaw=st.floats(-np.pi, np.pi), pos=st.tuples(*[st.floats(-3, 3)] * 3))
def test_hover_is_an_equilibrium_at_any_position_and_heading(yaw, pos):
    x = hover_state(np.array([pos]), yaw)
    dx = quadcopter_rhs(x, np.array([P.hover_thrust_n]), np.zeros((1, 3)), P)
    np.testing.assert_allclose(dx, 0.0, atol=1e-12)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0, np.pi - 1e-3])
def test_linearization_matches_finite_differences(yaw):
    a, b = hover_linearization(P, yaw)
    x0 = np.zeros(9)
    x0[8] = yaw
    v0 = np.array([P.hover_thrust_n, 0.0, 0.0, 0.0])
    eps = 1e-6
    a_fd = np.column_stack([
        (outer_rhs((x0 + eps * e)[None], v0[None], P) - outer_rhs((x0 - eps * e)[None],
                                                                  v0[None], P))[0] / (2 * eps)
        for e in np.eye(9)])
    b_fd = np.column_stack([
        (outer_rhs(x0[None], (v0 + eps * e)[None], P) - outer_rhs(x0[None], (v0 - eps * e)[None],
                                                                  P))[0] / (2 * eps)
        for e in np.eye(4)])
    np.testing.assert_allclose(a, a_fd, atol=1e-6)
    np.testing.assert_allclose(b, b_fd, atol=1e-4)


def test_lqr_solves_the_riccati_equation_and_is_hurwitz():
    a, b = hover_linearization(P)
    q, r = lqr_weights(**WEIGHTS)
    k, p, eig = lqr_gain(a, b, q, r)
    residual = q + a.T @ p + p @ a - p @ b @ np.linalg.solve(r, b.T) @ p  # (3.4)
    assert np.abs(residual).max() < 1e-8 * np.abs(p).max()
    np.testing.assert_allclose(k, np.linalg.solve(r, b.T @ p))  # (3.3)
    assert np.all(np.linalg.eigvals(p) > 0)
    assert np.all(eig.real < 0)
    np.testing.assert_allclose(np.sort_complex(eig), np.sort_complex(np.linalg.eigvals(a - b @ k)))


def test_lqr_scalar_integrator_known_answer():
    """xdot = u, cost q x^2 + r u^2: P = sqrt(q r), K = sqrt(q / r)."""
    k, p, eig = lqr_gain(np.zeros((1, 1)), np.ones((1, 1)), np.array([[4.0]]), np.array([[9.0]]))
    assert p[0, 0] == pytest.approx(6.0)
    assert k[0, 0] == pytest.approx(2.0 / 3.0)
    assert eig[0].real == pytest.approx(-2.0 / 3.0)


def test_mixer_reproduces_the_wrench_and_saturates_each_motor():
    m, minv = mixer(P)
    np.testing.assert_allclose(m @ minv, np.eye(4), atol=1e-12)
    thrust, torque = saturate_wrench(np.array([P.hover_thrust_n]), np.zeros((1, 3)), P)
    assert thrust[0] == pytest.approx(P.hover_thrust_n)
    # Ask for ten times the available thrust and a huge roll torque: every rotor clips.
    thrust, torque = saturate_wrench(np.array([10.0]), np.array([[1.0, 0.0, 0.0]]), P)
    rotor = np.concatenate([thrust, torque[0]]) @ minv.T
    assert np.all(rotor <= P.motor_thrust_max_n + 1e-12) and np.all(rotor >= -1e-12)
    assert thrust[0] <= 4 * P.motor_thrust_max_n + 1e-12


@pytest.mark.parametrize("ideal", [False, True])
@pytest.mark.parametrize("yaw", [0.0, 1.5, -3.0])
def test_closed_loop_reaches_a_setpoint_at_any_heading(ideal, yaw):
    ctrl = LqrController.from_weights(P, **WEIGHTS)
    x = hover_state(np.array([[0.0, 0.0, 1.0]]), yaw)
    sp = np.array([[0.5, -0.4, 1.3]])
    x = fly(x, sp, np.array([yaw]), 6.0, ctrl, ideal=ideal)
    np.testing.assert_allclose(x[0, 0:3], sp[0], atol=1e-3)
    assert abs(wrap_angle(x[0, 8] - yaw)) < 1e-3


def test_yaw_turns_the_short_way_across_pi():
    ctrl = LqrController.from_weights(P, **WEIGHTS)
    x = hover_state(np.array([[0.0, 0.0, 1.0]]), 3.1)
    heading = []
    x = fly(x, np.array([[0.0, 0.0, 1.0]]), np.array([-3.1]), 6.0, ctrl,
            each=lambda s: heading.append(s[0, 8]))
    assert abs(wrap_angle(x[0, 8] - (-3.1))) < 0.01
    # Short way: from 3.1 up through pi (about 0.08 rad), never back down through 0.
    assert min(np.abs(wrap_angle(np.array(heading)))) > 3.0


def test_rate_loop_tracks_its_reference():
    x = hover_state(np.array([[0.0, 0.0, 1.0]]))
    ref = np.array([[0.3, -0.2, 0.1]])
    for _ in range(200):  # 0.2 s = 10 time constants of the 50 rad/s rate loop
        x = rk4_step(x, 1e-3, np.array([P.hover_thrust_n]), ref, P, ideal_inner=False)
    np.testing.assert_allclose(x[0, 9:12], ref[0], rtol=1e-3)


def test_rhs_is_vectorised_over_vehicles():
    rng = np.random.default_rng(1)
    x = rng.normal(0, 0.3, size=(7, 12))
    thrust = rng.uniform(0.1, 0.4, 7)
    rates = rng.normal(0, 1, size=(7, 3))
    together = cascade_rhs(x, thrust, rates, P, ideal_inner=False)
    alone = np.vstack([cascade_rhs(x[i:i + 1], thrust[i:i + 1], rates[i:i + 1], P,
                                   ideal_inner=False) for i in range(7)])
    np.testing.assert_allclose(together, alone, rtol=1e-10, atol=1e-12)


@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
@settings(max_examples=12, deadline=None)
@given(step=st.tuples(*[st.floats(-1.5, 1.5)] * 3))
def test_large_setpoint_steps_converge_without_flipping(step):
    """Metres-away setpoints: the saturated error keeps the tilt moderate, and it arrives."""
    ctrl = LqrController.from_weights(P, **WEIGHTS)
    x = hover_state(np.array([[0.0, 0.0, 1.0]]))
    sp = np.array([[step[0], step[1], 1.0 + step[2] / 2]])
    tilt = []
    x = fly(x, sp, np.zeros(1), 8.0, ctrl, each=lambda s: tilt.append(np.abs(s[0, 6:8]).max()))
    assert max(tilt) < np.radians(35)
    np.testing.assert_allclose(x[0, 0:3], sp[0], atol=5e-3)
