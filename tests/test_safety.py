"""The safety layer (feswarm.kernel.safety), on a fake clock: margin, speed limit, lease, e-stop."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.kernel.safety import FLY, HOLD, LAND, LANDED, guard, initial_guard
from feswarm.kernel.scenario import Safety

LO, HI = np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 2.0])
LIM = Safety()
DT = 0.005


def run(state, seconds, *, wanted, fresh_until=np.inf, estop_at=np.inf, t0=0.0, measured=None):
    t = t0
    log = []
    n = len(state.mode)
    for _ in range(int(round(seconds / DT))):
        t += DT
        fresh = np.full(n, t <= fresh_until)
        meas = state.commanded if measured is None else measured
        state, sp, changes = guard(state, t=t, dt=DT, wanted=wanted, fresh=fresh,
                                   measured=meas, lo=LO, hi=HI, limits=LIM,
                                   estop=t >= estop_at)
        log += [(t, *c) for c in changes]
    return state, sp, log


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-1e3, 1e3)] * 3), min_size=1, max_size=5))
def test_setpoints_never_leave_the_region_minus_margin(points):
    wanted = np.array(points)
    state = initial_guard(np.zeros((len(wanted), 3)) + [0, 0, 1], 0.0)
    state, sp, _ = run(state, 3.0, wanted=wanted)
    assert np.all(sp >= LO + LIM.margin_m - 1e-12) and np.all(sp <= HI - LIM.margin_m + 1e-12)


def test_commanded_point_moves_at_most_max_speed():
    state = initial_guard(np.array([[0.0, 0.0, 1.0]]), 0.0)
    prev = state.commanded.copy()
    for k in range(300):
        state, sp, _ = guard(state, t=(k + 1) * DT, dt=DT, wanted=np.array([[1.8, 1.8, 1.8]]),
                             fresh=np.array([True]), measured=prev, lo=LO, hi=HI, limits=LIM)
        assert np.linalg.norm(sp - prev) <= LIM.max_speed_mps * DT + 1e-12
        prev = sp.copy()
    # 2.67 m at 2 m/s: it arrives after 1.33 s.
    np.testing.assert_allclose(sp, [[1.8, 1.8, 1.8]], atol=1e-9)


def test_lease_holds_then_lands_on_time():
    state = initial_guard(np.array([[0.5, 0.5, 1.5], [0.0, 0.0, 1.0]]), 0.0)
    wanted = np.array([[0.6, 0.5, 1.5], [0.0, 0.1, 1.0]])
    state, sp, log = run(state, 1.0, wanted=wanted, fresh_until=0.5,
                         measured=np.array([[0.55, 0.5, 1.5], [0.0, 0.05, 1.0]]))
    holds = [(t, i) for t, i, old, new in log if new == HOLD]
    assert [i for _, i in holds] == [0, 1]
    assert all(abs(t - (0.5 + LIM.hold_after_s)) <= DT + 1e-9 for t, _ in holds)
    np.testing.assert_allclose(sp, [[0.55, 0.5, 1.5], [0.0, 0.05, 1.0]])  # measured, held
    state, sp, log2 = run(state, 8.0, wanted=wanted, fresh_until=0.5, t0=1.0)
    lands = [t for t, i, old, new in log2 if new == LAND]
    assert len(lands) == 2 and all(abs(t - (0.5 + LIM.land_after_s)) <= DT + 1e-9 for t in lands)
    landed = {i: t for t, i, old, new in log2 if new == LANDED}
    # Straight down at the landing speed: 1.5 m takes 5 s, 1.0 m takes 3.33 s.
    assert abs(landed[0] - (2.5 + 1.5 / LIM.land_speed_mps)) < 0.02
    assert abs(landed[1] - (2.5 + 1.0 / LIM.land_speed_mps)) < 0.02
    assert np.all(state.mode == LANDED)
    np.testing.assert_allclose(sp[:, 2], LO[2])


def test_fresh_setpoints_resume_a_holding_vehicle_but_not_a_landing_one():
    state = initial_guard(np.array([[0.0, 0.0, 1.0]]), 0.0)
    state, _, _ = run(state, 0.5, wanted=np.array([[0.0, 0.0, 1.0]]), fresh_until=0.0)
    assert state.mode[0] == HOLD
    state, _, log = run(state, 0.1, wanted=np.array([[0.0, 0.0, 1.0]]), t0=0.5)
    assert state.mode[0] == FLY and log[0][2:] == (HOLD, FLY)
    state, _, _ = run(state, 3.0, wanted=np.array([[0.0, 0.0, 1.0]]), fresh_until=0.6, t0=0.6)
    assert state.mode[0] == LAND
    state, _, _ = run(state, 0.1, wanted=np.array([[0.0, 0.0, 1.0]]), t0=3.6)
    assert state.mode[0] in (LAND, LANDED)  # a landing is never called off by a planner


def test_emergency_stop_lands_every_vehicle():
    state = initial_guard(np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 1.9], [-1, 0, 0.5]]), 0.0)
    wanted = state.commanded + 0.05
    state, sp, log = run(state, 8.0, wanted=wanted, estop_at=1.0)
    assert sorted(i for t, i, old, new in log if new == LAND) == [0, 1, 2]
    assert all(abs(t - 1.0) <= DT for t, i, old, new in log if new == LAND)
    assert np.all(state.mode == LANDED)
