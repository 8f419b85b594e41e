"""Configuration that cannot fly unsafely (issue 12, item 7): the worst overshoot past a
commanded point must fit inside the margin, checked at load on the vehicle's own closed loop
(feswarm.plant.excursion); and any accepted configuration flies 0.5 s without a traceback
and without leaving the region, under setpoints that aim outside it."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
from feswarm.plant.sim_fleet import make_fleet
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from feswarm.kernel.clock import tick_period
from feswarm.kernel.safety import guard, initial_guard
from feswarm.kernel.scenario import (
    ScenarioError,
    load_scenario,
    resolve_scenario,
    scenario_from_builtins,
)

SEED = load_scenario(resolve_scenario("formation"))
replace = msgspec.structs.replace


def with_lqr(sc, **lqr):
    return replace(sc, plant=replace(sc.plant, lqr=replace(sc.plant.lqr, **lqr)))


def fly_at_the_walls(sc, seconds: float) -> float:
    """Fly ``sc``'s fleet through the safety layer with every setpoint aimed 100 m outside
    the region (each vehicle at another corner) for ``seconds``; the farthest any vehicle
    got outside the region minus the margin [m] (negative: never reached it). Raises
    AssertionError on a sample outside the region."""
    period = tick_period(sc)
    fleet = make_fleet(sc, period)
    fleet.check_excursion()
    box = sc.box
    n = len(sc.ids)
    corners = np.array([[1 if (j >> b) & 1 else -1 for b in range(3)] for j in range(n)])
    wanted = corners * 100.0
    state = initial_guard(fleet.measure().pos, 0.0)
    fresh = np.ones(n, dtype=bool)
    yaw = np.zeros(n)
    beyond = -np.inf
    for k in range(int(round(seconds / period))):
        pos = fleet.measure().pos
        assert np.isfinite(pos).all() and (pos >= box.lo).all() and (pos <= box.hi).all(), (
            k, pos)
        beyond = max(beyond, float(np.max(np.maximum(box.lo + sc.safety.margin_m - pos,
                                                     pos - (box.hi - sc.safety.margin_m)))))
        state, sp, _ = guard(state, t=k * period, dt=period, wanted=wanted, fresh=fresh,
                             measured=pos, lo=box.lo, hi=box.hi, limits=sc.safety)
        fleet.fly(sp, yaw, fresh, period)
    return beyond


def test_the_seed_scenario_overshoots_far_less_than_its_margin():
    worst = make_fleet(SEED, tick_period(SEED)).check_excursion()
    print(f"seed: worst overshoot {worst * 1e3:.2f} mm, margin {SEED.safety.margin_m * 1e3:.0f} mm")
    assert 0.0 <= worst < 0.1 * SEED.safety.margin_m


@pytest.mark.parametrize("lqr, speed", [
    ({"q_pos": 1e6, "q_vel": 1e-6}, 2.0),  # overshoots ~2 m
    ({"max_error_m": 1.0}, 4.0),  # the vehicle diving at the floor loses control
])
def test_an_lqr_too_aggressive_for_the_margin_is_refused_naming_the_fields(lqr, speed):
    """Each field is in bounds; the combination is not."""
    sc = with_lqr(replace(SEED, safety=replace(SEED.safety, max_speed_mps=speed)), **lqr)
    with pytest.raises(ScenarioError, match=r"`safety.margin_m`.*`safety.max_speed_mps`"):
        make_fleet(sc, tick_period(sc)).check_excursion()


def test_the_check_measures_what_a_vehicle_does_at_a_wall():
    """The fastest commanded point the schema allows, and twice the seed's saturation: the
    check's overshoot (32 mm, here) is what the fleet flies at the region's walls, within
    a few millimetres, and the margin holds it. (With the loosest saturation, 1 m, the
    vehicle that dives at the floor loses control: refused at load.)"""
    sc = with_lqr(replace(SEED, safety=replace(SEED.safety, max_speed_mps=4.0)),
                  max_error_m=0.6)
    worst = make_fleet(sc, tick_period(sc)).check_excursion()
    flown = fly_at_the_walls(sc, 3.0)
    print(f"checked {worst * 1e3:.1f} mm, flown {flown * 1e3:.1f} mm past the margin's face")
    assert 0.0 < flown <= worst + 0.005
    assert worst <= sc.safety.margin_m


weights = st.floats(1e-6, 1e6).map(lambda w: float(f"{w:.3g}"))


@st.composite
def scenarios(draw) -> dict:
    """The seed formation with every safety-relevant field drawn over its schema's range
    (and a little past it: the loader must refuse those)."""
    raw = msgspec.to_builtins(SEED)
    hold = draw(st.floats(0.01, 1.05))
    raw["safety"].update(
        margin_m=draw(st.floats(0.0, 0.5)), max_speed_mps=draw(st.floats(0.01, 4.1)),
        hold_after_s=hold, land_after_s=hold + draw(st.floats(-0.05, 3.0)),
        land_speed_mps=draw(st.floats(0.01, 1.05)),
        min_separation_m=draw(st.sampled_from([0.0, 0.1, 0.3])))
    raw["planner"].update(nu=draw(st.floats(1e-3, 2.1)))
    raw["plant"]["lqr"].update(
        q_pos=draw(weights), q_vel=draw(weights), q_att=draw(weights), q_yaw=draw(weights),
        r_thrust=draw(weights), r_rate=draw(weights), max_error_m=draw(st.floats(0.01, 1.0)))
    raw["plant"].update(controller=draw(st.sampled_from(["lqr", "lqr", "lqr", "mpc"])),
                        inner_loop=draw(st.sampled_from(["rate", "ideal"])),
                        model=draw(st.sampled_from(["quadcopter", "quadcopter", "ideal"])))
    return raw


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_every_accepted_configuration_flies_half_a_second_inside_the_region(raw):
    try:
        sc = scenario_from_builtins(raw, "drawn")
        fly_at_the_walls(sc, 0.5)
    except ScenarioError as e:
        event(f"refused: {str(e).split('`')[1]}")
        return  # refused at load, naming the field: what the loader is for
    event("flew")
