"""The compiled fleet sample (feswarm.plant.fused) against its numpy reference
(feswarm.plant.dynamics.rk4_step, feswarm.control.lqr.lqr_command, feswarm.plant.fleet.advance):
random states and commands, both inner loops, with the rotors and the LQR's position error
saturated."""

from __future__ import annotations

import numpy as np
import pytest
from feswarm.plant import fused
from feswarm.plant.dynamics import mixer, rk4_step, saturate_wrench
from feswarm.plant.fleet import advance
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.control.controllers import MixedController
from feswarm.control.lqr import LqrController
from feswarm.control.params import CRAZYFLIE_2 as P

WEIGHTS = dict(q_pos=1000.0, q_vel=20.0, q_att=2.0, q_yaw=1.0, r_thrust=300.0, r_rate=1.0)
LQR = LqrController.from_weights(P, **WEIGHTS)
#: Round-off only: the compiled loop sums a few products in another order.
RTOL, ATOL = 1e-9, 1e-11


def states(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random flying states: metres, m/s, tilts up to ~0.8 rad, any heading, rad/s."""
    x = np.empty((n, 12))
    x[:, 0:3] = rng.uniform(-5, 5, (n, 3))
    x[:, 3:6] = rng.normal(0, 1.0, (n, 3))
    x[:, 6:8] = rng.uniform(-0.8, 0.8, (n, 2))
    x[:, 8] = rng.uniform(-np.pi, np.pi, n)
    x[:, 9:12] = rng.normal(0, 2.0, (n, 3))
    return x


SEEDS = st.integers(0, 2**32 - 1)
SIZES = st.integers(1, 40)


@settings(max_examples=60, deadline=None)
@given(seed=SEEDS, n=SIZES, ideal=st.booleans(), steps=st.integers(1, 4))
def test_the_compiled_integrator_is_the_reference_rk4(seed, n, ideal, steps):
    rng = np.random.default_rng(seed)
    x = states(rng, n)
    # Up to three times the rotors' total thrust and rate references far from the state:
    # the per-motor saturation is active in most rows.
    thrust = rng.uniform(0.0, 12 * P.motor_thrust_max_n, n)
    rates = rng.normal(0, 5.0, (n, 3))
    dt = 1.0 / 600
    ref = x
    for _ in range(steps):
        ref = rk4_step(ref, dt, thrust, rates, P, ideal_inner=ideal)
    got = fused.integrate(fused.constants(P), x, thrust, rates, dt, steps, ideal)
    np.testing.assert_allclose(got, ref, rtol=RTOL, atol=ATOL)
    assert not np.shares_memory(got, x)


def test_the_random_commands_do_saturate_the_rotors():
    """What the property above relies on to cover the clipped branch."""
    rng = np.random.default_rng(3)
    x = states(rng, 200)
    thrust = rng.uniform(0.0, 12 * P.motor_thrust_max_n, 200)
    _, minv = mixer(P)
    torque = (np.array(P.inertia_kgm2) * P.rate_loop_bandwidth_rps
              * (rng.normal(0, 5.0, (200, 3)) - x[:, 9:12]))
    rotor = np.column_stack([thrust, torque]) @ minv.T
    clipped = (rotor < 0).any(axis=1) | (rotor > P.motor_thrust_max_n).any(axis=1)
    assert 0.5 < clipped.mean() < 1.0
    out, _ = saturate_wrench(thrust, torque, P)
    assert (out <= 4 * P.motor_thrust_max_n + 1e-12).all()


@settings(max_examples=60, deadline=None)
@given(seed=SEEDS, n=SIZES, ideal=st.booleans(), far=st.booleans())
def test_the_compiled_lqr_sample_is_the_reference_advance(seed, n, ideal, far):
    """Command (3.2a) at the measurement instant, then 3 RK4 steps held: with setpoints
    metres away (``far``) the position error is saturated too."""
    rng = np.random.default_rng(seed)
    x = states(rng, n)
    x[:, 9:12] *= 0.2
    sp = x[:, 0:3] + rng.normal(0, 2.0 if far else 0.05, (n, 3))
    yaw = rng.uniform(-4, 4, n)  # beyond pi: the yaw error is wrapped
    kw = dict(duration=0.005, steps=3, controller=LQR, p=P, ideal_inner=ideal)
    ref = advance(x, sp, yaw, **kw)
    got = fused.advance_fused(x, sp, yaw, **kw)
    np.testing.assert_allclose(got, ref, rtol=RTOL, atol=ATOL)


def test_a_mixed_fleet_takes_its_controllers_command_and_the_compiled_integrator():
    rng = np.random.default_rng(7)
    x = states(rng, 6)
    sp, yaw = x[:, 0:3] + 0.1, np.zeros(6)
    ctrl = MixedController([(np.array([0, 2, 4]), LQR), (np.array([1, 3, 5]), LQR)])
    kw = dict(duration=0.005, steps=3, p=P, ideal_inner=False)
    np.testing.assert_allclose(fused.advance_fused(x, sp, yaw, controller=ctrl, **kw),
                               advance(x, sp, yaw, controller=LQR, **kw),
                               rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("ideal", [False, True])
def test_a_closed_loop_flight_stays_with_the_reference(ideal):
    """Four seconds of 200 Hz samples towards a setpoint step: round-off does not grow."""
    x = ref = states(np.random.default_rng(11), 4) * [1, 1, 1, 0, 0, 0, 0.1, 0.1, 1, 0, 0, 0]
    sp = x[:, 0:3] + [0.8, -0.5, 0.3]
    yaw = np.array([0.0, 3.0, -3.0, 1.0])
    kw = dict(duration=0.005, steps=3, controller=LQR, p=P, ideal_inner=ideal)
    for _ in range(800):
        ref = advance(ref, sp, yaw, **kw)
        x = fused.advance_fused(x, sp, yaw, **kw)
    np.testing.assert_allclose(x, ref, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(x[:, 0:3], sp, atol=1e-3)
