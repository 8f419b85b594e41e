"""Correct under any load (issue 11, part 1): in lockstep, CPU starvation never causes a
false death, a false router loss, a skipped agent or a changed result.

The unit tests pin the pieces: the lease of each clock, the lockstep clock's wait (who it
waits for, from the first tick on, and what a step timeout does). The multiprocess tests run
whole coverage scenarios through ``feswarm run`` and compare ``timeseries.csv`` byte for
byte: twice unloaded, and 64 agents three times, twice beside two CPU hogs.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import msgspec
import pytest
from feswarm.plant.sim_fleet import IdealFleet

from feswarm.cli import command_parser
from feswarm.host.intake import SetpointInbox
from feswarm.host.lockstep import LockstepRun
from feswarm.kernel import wire
from feswarm.kernel.clock import tick_count, tick_period
from feswarm.kernel.counters import HostCounters
from feswarm.kernel.procargs import begin_process
from feswarm.kernel.results import Summary, read_summary
from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.kernel.session import LEASE_MS, LOCKSTEP_LEASE_MS, ZenohOptions, lease_for_clock
from feswarm.tools import density_driver
from tests.conftest import ROOT

SCENARIOS = ROOT / "tests" / "scenarios"


# -- leases ----------------------------------------------------------------------------------

def test_a_lockstep_process_gets_the_long_lease_a_realtime_one_the_short_one():
    assert lease_for_clock("lockstep") == LOCKSTEP_LEASE_MS == 10_000
    assert lease_for_clock("realtime") == LEASE_MS == 1000
    agent = command_parser("agent")
    for clock, lease in (("lockstep", LOCKSTEP_LEASE_MS), ("realtime", LEASE_MS)):
        args = agent.parse_args(["--scenario", "formation", "--id", "f1", "--clock", clock])
        _, opts = begin_process("agent", args.id, args)
        assert opts.lease_ms == lease
        assert args.lease_ms is None  # the options carry the lease; the flags stay as given
    # Given on the command line, the lease is the one given, whatever the clock.
    args = agent.parse_args(["--scenario", "formation", "--id", "f1", "--lease-ms", "2500"])
    _, opts = begin_process("agent", args.id, args)
    assert opts.lease_ms == 2500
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
        #: The recorders' liveliness subscriber the clock declares: its callback, to feed.
        self.on_recorder_token = None
        self.session = SimpleNamespace(info=SimpleNamespace(
            routers_zid=lambda: ["zid"] if self.router else []),
            liveliness=lambda: SimpleNamespace(declare_subscriber=self._declare))
        self.counters = HostCounters()
        self.alive = set(alive)
        self.waits: list = []  # the predicates the clock waited on for agents
        self.agents = SimpleNamespace(current=lambda: set(self.alive),
                                      wait_for=self._wait_for_agents)
        self.published: list[list[str]] = []

    def _declare(self, key, callback, history=False):
        self.on_recorder_token = callback
        return SimpleNamespace(undeclare=lambda: None)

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
    assert host.counters.router_outages == 1
    (back,) = host.waits
    ids = set(run.ids)
    assert not back(set()) and not back(ids - {"f2"}) and back(ids)


def test_after_an_outage_the_clock_waits_for_a_recorder_alive_before_it():
    """A recorder has no history to ask for the ticks it missed while it reconnected (a
    client took up to 1.9 s after the router was back): the replay of a cut run lost 286
    ticks. The clock now waits for a recorder alive before the outage, as for the agents."""
    from tests.test_conflicts import token

    run, host = lockstep_run()
    rec_up, rec_gone = token("recorder", "recorder", "r1"), token("recorder", "recorder",
                                                                  "r1", put=False)
    host.on_recorder_token(rec_up)
    for u in run.ids:
        host.answer(u, 0)
    run.await_answers(0, 1)
    assert run.recorders_before_outage == {"recorder"}
    host.on_recorder_token(rec_gone)  # with the router
    came_back: list[bool] = []

    def recorder_back() -> None:
        came_back.append(True)
        host.on_recorder_token(rec_up)

    back = threading.Timer(1.0, recorder_back)
    back.start()
    run.sent = {0: ([], []), 1: ([], [])}
    run.ride_out_outage(1)  # the router is back at once, the agents too
    assert came_back, "the clock went on before the recorder was back"
    back.join()


def test_a_step_timeout_gives_a_stuck_agent_up_once_and_takes_it_back_when_it_answers():
    run, host = lockstep_run(step_timeout_s=0.05)
    others = [u for u in run.ids if u != "f1"]
    for u in run.ids:
        host.answer(u, 0)
    run.await_answers(0, 1)
    for u in others:
        host.answer(u, 1)
    run.await_answers(1, 2)  # f1, alive, does not answer: one timeout
    assert host.counters.step_timeouts == 1 and run.unresponsive == {"f1": 0}
    for u in others:
        host.answer(u, 2)
    run.await_answers(2, 3)  # ... and it is not waited for on every tick after
    assert host.counters.step_timeouts == 1
    host.answer("f1", 3)  # alive after all: waited for again from its next answer on
    for u in others:
        host.answer(u, 3)
    run.await_answers(3, 4)
    assert run.unresponsive == {} and host.counters.step_timeouts == 1
    for u in others:
        host.answer(u, 4)
    run.await_answers(4, 5)  # waited for again: silent once more, timed out once more
    assert host.counters.step_timeouts == 2 and run.unresponsive == {"f1": 3}


def test_a_tick_that_waits_is_sent_again_and_tick_0_only_after_the_warm_up(monkeypatch):
    """A tick whose answers are missing after SEND_AGAIN_FIRST_S goes out again (ticks k
    and k + 1, oldest first), then after twice as long each time up to SEND_AGAIN_S;
    tick 0 only after SEND_AGAIN_TICK0_FIRST_S, since its answers carry every agent's
    warm-up."""
    from feswarm.host import lockstep

    monkeypatch.setattr(lockstep, "WAITING_SAY_S", 0.02)
    monkeypatch.setattr(lockstep, "SEND_AGAIN_FIRST_S", 0.02)
    monkeypatch.setattr(lockstep, "SEND_AGAIN_S", 0.08)
    monkeypatch.setattr(lockstep, "SEND_AGAIN_TICK0_FIRST_S", 10.0)
    run, host = lockstep_run(step_timeout_s=0.3)
    run.sent = {0: (["y0"], [b"p0"]), 1: (["y1"], [b"p1"]), 2: (["y2"], [b"p2"])}
    sent_of = []
    host.publish_poses = lambda uavs, ys, payloads: sent_of.append(payloads[0])
    for u in run.ids:
        if u != "f1":
            host.answer(u, 1)
    run.await_answers(1, 2)  # f1 silent: sent again, then given up on at the step timeout
    assert sent_of[:2] == [b"p1", b"p2"] and len(sent_of) >= 4
    sends = host.counters.ticks_sent_again
    assert sends == len(sent_of) // 2
    # at 0.02, 0.06, 0.14, 0.22 s, ...: at most 0.3 / 0.08 + 3 sends, not one per 0.02 s
    assert 2 <= sends <= 6
    assert host.counters.step_timeouts == 1
    sent_of.clear()
    run2, host2 = lockstep_run(step_timeout_s=0.3)
    run2.sc = msgspec.structs.replace(run2.sc, timing=msgspec.structs.replace(
        run2.sc.timing, startup_timeout_s=0.3))
    run2.sent = run.sent
    host2.publish_poses = host.publish_poses
    run2.await_answers(0, 1)  # nobody answers tick 0 within 0.3 s: warming up, not lost
    assert sent_of == [] and host2.counters.ticks_sent_again == 0


def test_tick_0_waits_as_long_as_the_start_up_for_the_agents_warm_up():
    from feswarm.host.lockstep import timeout_of

    run, _ = lockstep_run(step_timeout_s=0.05)
    assert timeout_of(run.sc, 0) == run.sc.timing.startup_timeout_s == 120.0
    assert timeout_of(run.sc, 1) == 0.05


def test_a_dead_agent_is_not_waited_for_and_a_live_one_is():
    run, host = lockstep_run(step_timeout_s=0.05)
    host.alive.discard("f3")  # its token went with the router up: a death
    for u in run.ids:
        if u != "f3":
            host.answer(u, 1)
    run.await_answers(1, 2)
    assert host.counters.step_timeouts == 0 and run.alive_before_outage == host.alive



# -- the demand keyed to the ticks -----------------------------------------------------------

def sample(msg) -> SimpleNamespace:
    raw = wire.encode(msg)
    return SimpleNamespace(key_expr="fes/v1/x/density", payload=SimpleNamespace(
        to_bytes=lambda: raw))


def density(version: int, valid_from: int, tick: int, mean: float) -> wire.Density:
    return wire.Density(sender="density", seq=tick, t=0.0, version=version, components=[
        wire.GaussianComponent(weight=1.0, mean=(mean, 0.0, 1.0), cov=(1, 0, 0, 1, 0, 1))],
        valid_from=valid_from, tick=tick)


def test_an_agent_plans_on_the_demand_valid_at_its_tick_each_version_decoded_once():
    from feswarm.agents.coverage_planner import DensityInbox

    rejects = wire.Rejects(logging.getLogger("test"))
    inbox = DensityInbox(2, rejects, 10**6)
    inbox.on_sample(sample(density(1, 0, 0, mean=0.1)))
    for tick in (1, 2):  # the same version, the driver's clock moving on
        inbox.on_sample(sample(density(1, 0, tick, mean=0.1)))
    inbox.on_sample(sample(density(2, 3, 3, mean=0.2)))
    assert inbox.updates == 2 and inbox.reached == 3
    assert inbox.at(2).means[0][0] == 0.1 and inbox.at(3).means[0][0] == 0.2
    assert inbox.rho.means[0][0] == 0.2  # realtime: the newest
    assert inbox.wait_for_tick(3, 0.0, gone=lambda: False)
    # Tick 4 is not known yet: wait (here: time out, which the planner counts) ...
    assert not inbox.wait_for_tick(4, 0.01, gone=lambda: False)
    # ... unless the driver is gone: then there is nothing to wait for.
    assert inbox.wait_for_tick(4, 10.0, gone=lambda: True)
    # An older version again: the driver only ever repeats its newest, so either this one or
    # the newer ones were not its own. Planned on until the driver's next heartbeat, which
    # brings the newest back: one message costs at most a heartbeat's time.
    inbox.on_sample(sample(density(1, 0, 9, mean=0.1)))
    assert rejects.by_kind["Density: jump undone"] == 1 and inbox.reached == 3
    assert inbox.rho.means[0][0] == 0.1
    inbox.on_sample(sample(density(2, 3, 4, mean=0.2)))  # the driver's heartbeat
    assert inbox.rho.means[0][0] == 0.2 and inbox.reached == 4
    inbox.on_sample(sample(density(2**62, 0, 5, mean=0.3)))  # more versions than ticks
    assert rejects.by_kind["Density: beyond the run"] == 1
    assert inbox.rho.means[0][0] == 0.2 and inbox.version == 2


def clock_at(tick: int, *, resent: bool = False) -> density_driver.Clock:
    """The driver's clock as the newest pose of ``tick`` left it (and a resend, if any)."""
    clock = density_driver.Clock(wire.Rejects(logging.getLogger("test")))
    clock.tick, clock.resent = tick, resent
    return clock


def test_the_driver_sends_every_tick_in_order_each_change_valid_from_its_tick():
    from feswarm.tools.density_driver import LOOKAHEAD_TICKS, Driver

    sc = load_scenario(SCENARIOS / "cov_repro.toml")
    sent: list[wire.Density] = []
    pub = SimpleNamespace(put=lambda raw: sent.append(msgspec.msgpack.decode(
        raw, type=wire.Density)))
    driver = Driver(sc, "density", pub)
    driver.step(clock_at(-1))  # before the first pose: tick 0 only
    assert [(m.version, m.valid_from, m.tick) for m in sent] == [(1, 0, 0)]
    sent.clear()
    driver.step(clock_at(5))  # a driver woken late still keys every tick's change to it
    ticks = list(range(1, 5 + LOOKAHEAD_TICKS + 1))
    assert [m.tick for m in sent] == [m.valid_from for m in sent] == ticks  # it moves
    assert [m.version for m in sent] == [k + 1 for k in ticks]
    period = tick_period(sc)
    assert all(m.t == m.tick * period for m in sent)
    sent.clear()
    driver.step(clock_at(5, resent=True))  # the plant resent old ticks after a router outage
    assert [m.tick for m in sent] == [0, *ticks]


# -- whole runs ------------------------------------------------------------------------------

RUN_TIMEOUT_S = 600
#: The CPU hog's own bound [s]: it ends by itself even if the test is killed before its end.
HOG_MAX_S = 900
HOG = ("import time\nend = time.monotonic() + float(__import__('sys').argv[1])\n"
       "while time.monotonic() < end:\n    pass\n")


def feswarm_run(scenario: str, out: Path) -> Summary:
    """``feswarm run SCENARIO`` to its end (exit 0); its summary."""
    res = subprocess.run([sys.executable, "-m", "feswarm", "run", "--no-plots",
                          scenario, "--out", str(out),
                          "--no-progress"], cwd=ROOT, capture_output=True, text=True,
                         timeout=RUN_TIMEOUT_S)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "NOT REPRODUCIBLE" not in res.stdout, res.stdout
    return read_summary(out)


def assert_every_agent_stepped_on_every_tick(s: Summary, scenario: str) -> None:
    """No step timeout, no timed-out wait, no router outage, no vehicle held or lost: the
    clock waited for every agent on every tick, and every agent answered every pose."""
    sc = load_scenario(scenario)
    ticks = tick_count(sc) + 1  # every pose, the last one too
    assert s.evaluated and not s.interrupted
    plant = s.processes["plant/plant"].host
    assert plant.step_timeouts == 0 and plant.router_outages == 0, plant
    assert plant.safety_hold == 0 and plant.safety_land == 0, plant
    agents = {n: p.agent for n, p in s.processes.items() if n.startswith("agent/")}
    assert len(agents) == len(sc.ids)
    for name, a in agents.items():
        assert a.steps == ticks and a.waits_timed_out == 0, (name, a)
    assert s.coverage.agents_alive_at_end == sorted(sc.ids)  # no death, false or real
    assert all(m.lost_at_s is None for m in s.coverage.per_agent.values())
    assert not s.safety_events, s.safety_events  # no hold, no landing: nobody skipped


@pytest.mark.multiprocess
@pytest.mark.timeout(2 * RUN_TIMEOUT_S)
def test_two_lockstep_coverage_runs_under_a_moving_demand_are_the_same_run(tmp_path):
    """The demand moves on every tick; each agent plans on the version valid at its pose's
    tick, so two runs agree to the last digit (they differed by up to 0.36 mm when agents
    planned on the newest version they held)."""
    scenario = str(SCENARIOS / "cov_repro.toml")
    runs = [feswarm_run(scenario, tmp_path / f"run{n}") for n in (1, 2)]
    for s in runs:
        assert_every_agent_stepped_on_every_tick(s, scenario)
    first, second = ((tmp_path / f"run{n}" / "timeseries.csv").read_bytes() for n in (1, 2))
    assert first.count(b"\n") == runs[0].samples // 5 + 2  # header, and every 5th tick
    assert first == second


#: Runs of the 64-agent test: one quiet, the others beside two busy loops each (issue 26's
#: acceptance, five runs, two loaded, is bench/bench_repro.py's: each run is 1-2 min).
RUNS_64 = 3


@pytest.mark.multiprocess
@pytest.mark.timeout(RUNS_64 * RUN_TIMEOUT_S)  # 64 agents: 1-2 min a run on a 2-core box, more
def test_64_agents_beside_cpu_hogs_step_on_every_tick_and_give_one_run_every_time(tmp_path):
    """64 agent processes, the plant, the density driver and the monitor on one 2-core
    machine: run once quietly, then twice with two busy loops beside. Starvation slows the
    run, and changes nothing in it (no false death, no router loss, no skipped agent, no
    other result): every run's timeseries.csv is the first's, byte for byte. (Issue 26: of
    three runs, one had sent tick 0 again, and its agents planned ticks on an older demand
    while the density driver's resend went by; tests/test_repro.py pins the pieces.)
    (Its hogs starve the test beside it too: `make test` runs only tests whose results do
    not depend on load beside each other, and the realtime flights alone.)"""
    scenario = str(SCENARIOS / "cov64.toml")
    walls, runs = [], []
    for n in range(RUNS_64):
        t0 = time.monotonic()
        hogs = ([subprocess.Popen([sys.executable, "-c", HOG, str(HOG_MAX_S)])
                 for _ in range(2)] if n > 0 else [])
        try:
            runs.append(feswarm_run(scenario, tmp_path / f"run{n}"))
            assert all(h.poll() is None for h in hogs)  # the load was there to the end
        finally:
            for h in hogs:
                h.kill()
                h.wait()
        walls.append(time.monotonic() - t0)
    print("64 agents: wall of the whole feswarm run, quiet then beside two CPU hogs: "
          + ", ".join(f"{w:.0f} s" for w in walls))
    for s in runs:
        assert_every_agent_stepped_on_every_tick(s, scenario)
    first = (tmp_path / "run0" / "timeseries.csv").read_bytes()
    for n in range(1, RUNS_64):
        assert (tmp_path / f"run{n}" / "timeseries.csv").read_bytes() == first, f"run {n}"
