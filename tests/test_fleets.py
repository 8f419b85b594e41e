"""The fleets behind the vehicle host (feswarm.host.backend.Fleet): the simulated quadcopters,
the ideal plant, and a whole run on the ideal plant that reaches the formation's optimum."""

from __future__ import annotations

import numpy as np
import pytest
from feswarm.plant.sim_fleet import IdealFleet, SimFleet, make_fleet

from feswarm.host.backend import HasLinks, HasSpares, Kills, Lands, TakesOff, TicksOnFrames
from feswarm.kernel import wire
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


class SparedFleet(IdealFleet):
    """The ideal plant with a real fleet's landing and one spare (feswarm.host.backend's
    Lands and HasSpares), recording what the run asks of it."""

    def __init__(self, sc) -> None:
        super().__init__(sc, 0.005)
        self.calls: list[tuple] = []
        self.up = True  # whether a vehicle's pose is fresh (a spare up and measured)

    def land(self, rows: list[int]) -> list[int]:
        self.calls.append(("land", rows))
        return rows

    def landed(self) -> bool:
        return False

    def finish(self) -> None:
        self.calls.append(("finish",))

    def spares(self) -> list[str]:
        return ["cf9"]

    def down(self, row: int) -> bool:
        return True

    def bring_in(self, row: int, spare: str) -> float | str:
        self.calls.append(("bring_in", row, spare))
        return 2.5

    def measure(self):
        m = super().measure()
        return m._replace(fresh=np.full(len(self.ids), self.up))


def realtime_run(fleet):
    from types import SimpleNamespace

    from feswarm.host.realtime import RealtimeRun
    from feswarm.kernel.safety import initial_guard

    said: list[tuple] = []
    host = SimpleNamespace(sc=fleet.sc, counters=fleet.counters,
                           vehicle_status=lambda *a: said.append(a))
    run = RealtimeRun(host, fleet, period=0.005)
    run.state = initial_guard(fleet.measure().pos, 0.0)
    return run, said


def test_the_realtime_run_handles_a_fleet_without_capabilities_as_a_simulation(formation):
    run, _ = realtime_run(IdealFleet(formation, 0.005))
    assert run.lands is run.kills is run.spare_fleet is None
    assert run.land([0, 1]) == [] and run.spares() == [] and not run.kill(1.0)
    run.finish()  # nothing to wait for
    assert run.arriving_mask() is None


def test_a_spare_taking_off_is_one_record_of_the_run_and_a_mask_to_the_fleet(formation):
    """A slot's spare, from the swap to flying the slot: the run's ``arriving`` alone says
    which row takes off (the mask the fleet's ``fly`` gets), until the spare's pose is in."""
    from feswarm.kernel.safety import FLY, grounded

    fleet = SparedFleet(formation)
    run, said = realtime_run(fleet)
    assert run.lands is fleet and run.spare_fleet is fleet and run.kills is None
    run.swaps[3] = "cf9"
    run.state = grounded(run.state, [3])  # its vehicle down
    run.advance_swaps(10.0)
    assert fleet.calls == [("bring_in", 3, "cf9")] and run.arriving == {3: (12.5, "cf9")}
    assert run.arriving_mask().tolist() == [False, False, False, True, False]
    fleet.up = False
    run.advance_swaps(12.6)  # up, no pose yet: it waits, within SPARE_POSE_GRACE_S
    assert 3 in run.arriving
    fleet.up = True
    run.advance_swaps(12.7)
    assert run.arriving == {} and run.arriving_mask() is None
    assert run.state.mode[3] == FLY and said[-1][:3] == ("f2", wire.Mode.FLY,
                                                         wire.Cause.SWAP_IN)
    # A spare up with no pose for the grace: landed, counted, said.
    run.swaps[3] = "cf9"
    run.state = grounded(run.state, [3])
    run.advance_swaps(20.0)
    fleet.up = False
    run.advance_swaps(23.6)
    assert run.arriving == {} and fleet.calls[-1] == ("land", [3])
    assert fleet.counters.swaps_failed == 1 and said[-1][:2] == ("f2", wire.Mode.LOST)
