"""The fleets behind the vehicle host (feswarm.host.backend.Fleet): the simulated quadcopters,
the ideal plant, and a whole run on the ideal plant that reaches the formation's optimum."""

from __future__ import annotations

import numpy as np
import pytest
from feswarm.plant.sim_fleet import IdealFleet, SimFleet, make_fleet

from feswarm.host.backend import HasLinks, HasSpares, Kills, Lands, TakesOff, TicksOnFrames
from feswarm.kernel.clock import tick_period
from feswarm.kernel.counters import HostCounters
from feswarm.kernel.scenario import load_scenario, resolve_scenario, with_overrides
from tests.conftest import ROOT, finish


@pytest.fixture(scope="module")
def formation():
    return load_scenario(resolve_scenario("formation"))


def test_the_simulated_fleet_hovers_where_it_starts(formation):
    fleet = SimFleet(formation, tick_period(formation))
    start = np.array([v.initial for v in formation.vehicles])
    m = fleet.measure()
    assert m.fresh.all() and np.array_equal(m.pos, start)
    yaw = np.array([v.yaw for v in formation.vehicles])
    for _ in range(200):  # one second of hover at its own setpoint
        fleet.fly(start, yaw, np.ones(len(start), dtype=bool), tick_period(formation))
    assert np.abs(fleet.measure().pos - start).max() < 1e-3
    assert {fleet.local_controller(i) for i in fleet.ids} == {"lqr"}


@pytest.mark.parametrize("make", [SimFleet, IdealFleet])
def test_a_simulated_fleet_is_the_core_alone(formation, make):
    """No capability of a real fleet (feswarm.host.backend): it starts at hover, the safety
    layer lands it, nothing to kill, no spares, no radio, no camera frames."""
    fleet = make(formation, tick_period(formation))
    for capability in (TakesOff, Lands, Kills, HasSpares, HasLinks, TicksOnFrames):
        assert not isinstance(fleet, capability), capability
    m = fleet.measure()
    assert m.sensed is None and m.published is m.pos  # no noise: the truth is published


@pytest.mark.parametrize("make", [SimFleet, IdealFleet])
def test_the_sensor_reads_each_state_once_with_the_draws_in_order(formation, make):
    """The simulated sensor's noise (``plant.noise_std_m``, ``plant.seed``): one reading per
    state, drawn at the start and after every sample, the seed's draws in that order; every
    measurement of one state reads the same; the truth beside it is the state's."""
    sc = with_overrides(formation, noise=0.01)
    fleet = make(sc, tick_period(sc))
    rng = np.random.default_rng(sc.plant.seed)
    yaw = np.array([v.yaw for v in sc.vehicles])
    sp = np.array([v.initial for v in sc.vehicles]) + [0.01, 0.0, 0.0]
    for _ in range(3):
        m = fleet.measure()
        expected = m.pos + rng.normal(0.0, 0.01, size=m.pos.shape)
        np.testing.assert_array_equal(m.sensed, expected)
        np.testing.assert_array_equal(fleet.measure().published, expected)  # read again
        assert not np.array_equal(m.sensed, m.pos)
        fleet.fly(sp, yaw, np.ones(len(sp), dtype=bool), tick_period(sc))


def test_the_mpc_fleet_counts_its_solves_in_the_process_counters(formation):
    sc = with_overrides(formation, controller="mpc")
    counters = HostCounters()
    fleet = SimFleet(sc, tick_period(sc), counters)
    start = np.array([v.initial for v in sc.vehicles])
    yaw = np.array([v.yaw for v in sc.vehicles])
    for _ in range(5):
        fleet.fly(start + [0.2, 0.0, 0.0], yaw, np.ones(len(start), dtype=bool),
                  tick_period(sc))
    assert counters.mpc_solves == fleet.mpc.solves == 5 * len(start)
    assert counters.mpc_qp_solves == fleet.mpc.qp_solves
    assert counters.mpc_fallbacks == fleet.mpc.fallbacks == 0


def test_the_ideal_fleet_is_at_its_setpoint_one_tick_later(formation):
    fleet = IdealFleet(formation, 0.005)
    sp = np.array([v.initial for v in formation.vehicles]) + [0.01, -0.02, 0.03]
    yaw = np.full(len(sp), 0.3)
    fleet.fly(sp, yaw, np.ones(len(sp), dtype=bool), 0.005)
    m = fleet.measure()
    np.testing.assert_array_equal(m.pos, sp)
    np.testing.assert_allclose(m.vel, np.tile([2.0, -4.0, 6.0], (len(sp), 1)))
    np.testing.assert_array_equal(m.rpy[:, 2], yaw)
    assert {fleet.local_controller(i) for i in fleet.ids} == {"ideal"}


def test_the_scenario_chooses_the_fleet(formation, tmp_path):
    counters = HostCounters()
    fleet = make_fleet(formation, 0.005, counters)
    assert type(fleet) is SimFleet and fleet.counters is counters
    path = tmp_path / "ideal.toml"
    path.write_text((ROOT / "deploy/scenarios/formation.toml").read_text()
                    .replace("[plant]", '[plant]\nmodel = "ideal"'))
    assert type(make_fleet(load_scenario(path), 0.005)) is IdealFleet


@pytest.mark.multiprocess
def test_a_formation_on_the_ideal_plant_reaches_the_optimum(swarm, tmp_path):
    """The same agents, host and monitor with the ideal plant behind the host: with a
    perfect local controller the followers track the optimum (4.6) exactly once the masters
    stop, and the summary names the ideal plant as what flew every vehicle."""
    scenario = tmp_path / "ideal.toml"
    scenario.write_text((ROOT / "deploy/scenarios/formation.toml").read_text()
                        .replace("[plant]", '[plant]\nmodel = "ideal"'))
    out = tmp_path / "out"
    swarm.formation(out, "--duration", "15", scenario=str(scenario))
    s = finish(swarm, out, timeout=300)
    assert s.evaluated and not s.interrupted
    assert s.formation.final_error_m < 1e-4
    assert {p.controller for p in s.final_positions} == {"ideal"}
    assert s.controller == "ideal"
