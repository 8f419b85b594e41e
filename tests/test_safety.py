"""The safety layer (feswarm.kernel.safety), on a fake clock: margin, speed limit, lease, e-stop."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.kernel.safety import FLY, HOLD, LAND, LANDED, guard, initial_guard, separated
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


@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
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


@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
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


# -- separation (issue 12, row 10) -----------------------------------------------------------

points = st.lists(st.tuples(*[st.floats(-2.0, 2.0)] * 3), min_size=2, max_size=12)


@given(points, st.data())
@settings(deadline=None)
def test_separation_never_lets_two_movable_vehicles_close_below_the_minimum(before, data):
    """Whatever the commanded moves: every pair of movable vehicles ends at least
    min(d, its distance before) apart, and only the vehicles kept are changed."""
    before = np.array(before)
    moves = np.array(data.draw(st.lists(st.tuples(*[st.floats(-0.5, 0.5)] * 3),
                                        min_size=len(before), max_size=len(before))))
    after = before + moves
    d = 0.3
    out, kept = separated(before, after, d, np.ones(len(before), dtype=bool))
    assert np.array_equal(out[~kept], after[~kept]) and np.array_equal(out[kept], before[kept])
    for a in range(len(out)):
        for b in range(a):
            was = np.linalg.norm(before[a] - before[b])
            assert np.linalg.norm(out[a] - out[b]) >= min(d, was) - 1e-12


def test_a_vehicle_steered_onto_a_hovering_one_is_stopped_and_the_other_is_not():
    limits = Safety(min_separation_m=0.3, margin_m=0.1)
    state = initial_guard(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]]), 0.0)
    wanted = np.array([[1.0, 0.0, 1.0], [1.0, 0.0, 1.0]])  # 0 onto 1, which stays put
    for k in range(400):
        state, sp, _ = guard(state, t=(k + 1) * DT, dt=DT, wanted=wanted,
                             fresh=np.ones(2, dtype=bool), measured=state.commanded,
                             lo=LO, hi=HI, limits=limits)
    assert np.linalg.norm(sp[0] - sp[1]) >= 0.3
    assert np.linalg.norm(sp[0] - sp[1]) < 0.3 + limits.max_speed_mps * DT  # stopped there
    assert state.stopped[0] and not state.stopped[1]
    assert np.array_equal(sp[1], wanted[1])


def test_a_landing_vehicle_is_never_stopped_by_the_separation():
    limits = Safety(min_separation_m=0.3)
    state = initial_guard(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.75]]), 0.0)
    for k in range(100):  # an emergency stop: both go straight down
        state, sp, _ = guard(state, t=(k + 1) * DT, dt=DT, wanted=state.commanded,
                             fresh=np.ones(2, dtype=bool), measured=state.commanded,
                             lo=LO, hi=HI, limits=limits, estop=True)
    # Both went straight down at the landing speed: 0.25 m apart, and neither kept.
    assert sp[:, 2] == pytest.approx([1.0 - 100 * DT * 0.3, 0.75 - 100 * DT * 0.3])
    assert not state.stopped.any()
