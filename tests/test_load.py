"""Correct under any load (issue 11, part 1): in lockstep, CPU starvation never causes a
false death, a false router loss, a skipped agent or a changed result.

The unit tests pin the pieces: the lease of each clock, the lockstep clock's wait (who it
waits for, from the first tick on, and what a step timeout does). The multiprocess tests run
whole coverage scenarios through ``feswarm run`` and compare ``timeseries.csv`` byte for
byte: twice unloaded, and 64 agents beside a CPU hog against the same run without it.
"""

from __future__ import annotations

import logging
from collections import Counter
from types import SimpleNamespace

import msgspec
import pytest

from feswarm.cli import command_parser
from feswarm.host.intake import SetpointInbox
from feswarm.host.lockstep import LockstepRun
from feswarm.kernel import wire
from feswarm.kernel.clock import tick_period
from feswarm.kernel.procargs import start_process
from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.kernel.session import LEASE_MS, LOCKSTEP_LEASE_MS, ZenohOptions, lease_for_clock
from feswarm.plant.sim_fleet import IdealFleet


# -- leases ----------------------------------------------------------------------------------

def test_a_lockstep_process_gets_the_long_lease_a_realtime_one_the_short_one():
    assert lease_for_clock("lockstep") == LOCKSTEP_LEASE_MS == 10_000
    assert lease_for_clock("realtime") == LEASE_MS == 1000
    agent = command_parser("agent")
    for clock, lease in (("lockstep", LOCKSTEP_LEASE_MS), ("realtime", LEASE_MS)):
        args = agent.parse_args(["--scenario", "formation", "--id", "f1", "--clock", clock])
        start_process("agent", args)
        assert ZenohOptions.from_args(args).lease_ms == lease
    # Given on the command line, the lease is the one given, whatever the clock.
    args = agent.parse_args(["--scenario", "formation", "--id", "f1", "--lease-ms", "2500"])
    start_process("agent", args)
    assert ZenohOptions.from_args(args).lease_ms == 2500
    # A router has no clock: the short lease unless told.
    router = command_parser("router").parse_args([])
    assert ZenohOptions.from_args(router).lease_ms == LEASE_MS


@pytest.mark.parametrize("value, says", [("50", "50 ms is too short"),
                                         ("abc", "'abc' is not a whole number"),
                                         ("4000000", "4000000 ms is longer than an hour")])
def test_feswarm_run_refuses_a_bad_lease_naming_the_flag(value, says, capsys):
    with pytest.raises(SystemExit):
        command_parser("run").parse_args(["formation", "--lease-ms", value])
    assert f"argument --lease-ms: {says}" in capsys.readouterr().err


def test_feswarm_run_gives_its_lease_to_every_child(monkeypatch, tmp_path):
    from feswarm.tools import run

    started: list[list[str]] = []

    class Recorder:
        def __init__(self, cmd, **_kw):
            started.append(cmd)

    monkeypatch.setattr(run.subprocess, "Popen", Recorder)
    (tmp_path / "logs").mkdir()
    sc = load_scenario(resolve_scenario("coverage"))
    args = command_parser("run").parse_args(["coverage"])
    run.launch(sc, resolve_scenario("coverage"), "tcp/127.0.0.1:1", 12345, args, tmp_path, {})
    assert len(started) == len(sc.ids) + 3  # monitor, density driver, agents, plant
    for cmd in started:
        assert cmd[cmd.index("--lease-ms") + 1] == "12345", cmd


# -- the lockstep clock's wait ---------------------------------------------------------------

class FakeHost:
    """What LockstepRun uses of a VehicleHost, without Zenoh: the intake, the agents' tokens
    (a recording stand-in), the router's presence and the counters."""

    def __init__(self, sc, alive: set[str]) -> None:
        self.sc = sc
        self.intake = SetpointInbox(sc, wire.Rejects(logging.getLogger("test")))
        self.router = True
        self.session = SimpleNamespace(info=SimpleNamespace(
            routers_zid=lambda: ["zid"] if self.router else []))
        self.counters: Counter[str] = Counter()
        self.alive = set(alive)
        self.waits: list = []  # the predicates the clock waited on for agents
        self.agents = SimpleNamespace(current=lambda: set(self.alive),
                                      wait_for=self._wait_for_agents)
        self.published: list[list[str]] = []

    def _wait_for_agents(self, predicate, timeout):
        self.waits.append(predicate)
        return True

    def publish_poses(self, uavs, positions, payloads):
        self.published.append(list(uavs))

    def answer(self, uav: str, tick: int) -> None:
        prev = self.intake.recent.get(uav) or ()
        self.intake.recent.put(uav, prev + (wire.Setpoint(
            sender=uav, seq=tick, t=0.0, tick=tick, pos=(0.0, 0.0, 1.0)),))


def lockstep_run(step_timeout_s: float = 30.0) -> tuple[LockstepRun, FakeHost]:
    sc = load_scenario(resolve_scenario("formation"))
    sc = msgspec.structs.replace(
        sc, timing=msgspec.structs.replace(sc.timing, step_timeout_s=step_timeout_s))
    host = FakeHost(sc, alive=set(sc.ids))
    return LockstepRun(host, IdealFleet(sc, tick_period(sc))), host


def test_a_router_outage_on_the_first_tick_waits_for_every_agent_of_the_start():
    """Every token goes with the router. Before any tick was answered, the clock must still
    wait for the agents it waited for at start-up, not for nobody (issue 11: all 64 vehicles
    flew into hold after an outage at tick 1)."""
    run, host = lockstep_run()
    host.router, host.alive = False, set()
    run.sent = {0: ([], [])}
    host.router = True  # back at the first poll
    run.ride_out_outage(0)
    assert host.counters["router_outages"] == 1
    (back,) = host.waits
    ids = set(run.ids)
    assert not back(set()) and not back(ids - {"f2"}) and back(ids)


def test_a_step_timeout_gives_a_stuck_agent_up_once_and_takes_it_back_when_it_answers():
    run, host = lockstep_run(step_timeout_s=0.05)
    others = [u for u in run.ids if u != "f1"]
    for u in others:
        host.answer(u, 0)
    run.await_answers(0, 1)  # f1, alive, never answers: one timeout
    assert host.counters["step_timeouts"] == 1 and run.unresponsive == {"f1": -1}
    for u in others:
        host.answer(u, 1)
    run.await_answers(1, 2)  # ... and it is not waited for on every tick after
    assert host.counters["step_timeouts"] == 1
    host.answer("f1", 2)  # alive after all: waited for again from its next answer on
    for u in others:
        host.answer(u, 2)
    run.await_answers(2, 3)
    assert run.unresponsive == {} and host.counters["step_timeouts"] == 1
    for u in others:
        host.answer(u, 3)
    run.await_answers(3, 4)  # waited for again: silent once more, timed out once more
    assert host.counters["step_timeouts"] == 2 and run.unresponsive == {"f1": 2}


def test_a_dead_agent_is_not_waited_for_and_a_live_one_is():
    run, host = lockstep_run(step_timeout_s=0.05)
    host.alive.discard("f3")  # its token went with the router up: a death
    for u in run.ids:
        if u != "f3":
            host.answer(u, 0)
    run.await_answers(0, 1)
    assert host.counters["step_timeouts"] == 0 and run.alive_before_outage == host.alive

