"""Scripted faults (issue 15, item 5): ``[[faults]]`` and ``feswarm run --fault``, applied by
the run's own processes (``feswarm run`` kills, pauses and cuts the router; a
``feswarm fault-relay`` drops and delays), and their effects measured in the summary:
detection, holds, final error. Each multiprocess test prints what it measured."""

from __future__ import annotations

import subprocess
import sys
from types import SimpleNamespace

import msgspec
import pytest

from feswarm.faults.spec import check_faults, parse_fault, relayed, spec_of
from feswarm.kernel import wire
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.results import MonitorReport
from feswarm.kernel.scenario import ScenarioError, load_scenario, resolve_scenario
from tests.conftest import ROOT, read_summary

STILL = ROOT / "tests" / "scenarios" / "fstill.toml"
COVERAGE = ROOT / "tests" / "scenarios" / "cov_short.toml"
TICK = 0.005


# -- the spec syntax and the checks ----------------------------------------------------------

@pytest.mark.parametrize("text", [
    "kill:f1@5", "pause:f2@3+2", "cut@4+1.5", "drop:f1:fes/v1/*/uav/*/pose@2+4=0.2#7",
    "delay:f1:fes/v1/*/uav/f1/setpoint@1=30~10", "delay:*:fes/v1/**@1+2=30"])
def test_a_spec_reads_back_as_itself(text):
    assert spec_of(parse_fault(text)) == text


def test_a_spec_is_parsed_into_its_fields():
    f = parse_fault("drop:f1:fes/v1/*/uav/*/pose@2+4=0.2#7")
    assert (f.kind, f.target, f.key, f.at_s, f.duration_s, f.fraction, f.seed) == (
        "drop", "f1", "fes/v1/*/uav/*/pose", 2.0, 4.0, 0.2, 7)
    f = parse_fault("delay:f2:fes/v1/**@1=30~10")
    assert (f.delay_ms, f.jitter_ms, f.duration_s) == (30.0, 10.0, None)


@pytest.mark.parametrize("text, names", [
    ("kill:f9@5", "`target`: unknown agent `f9`"),
    ("kill:f1@30", "`at_s`: 30.0 s is not before the run's end"),
    ("drop:f1:fes/v1/**@0=1.5", "$.fraction"),
    ("boom:f1@3", "$.kind"),
    ("pause:f1@3", "`duration_s`: a `pause` fault needs it"),
    ("kill:f1@3+2", "`duration_s`: a `kill` fault takes no `duration_s`"),
    ("kill:*@3", "`target`: a `kill` fault names one agent"),
    ("delay:f1:fes/v1/**@1=10~20", "`jitter_ms`"),
    ("drop:f1:fes/v1/a b@0=0.1", "$.key"),
    ("drop:f1:fes/v1/**/*@0=0.1", "`key`: `fes/v1/**/*` is not a canonical key expression"),
    ("delay:f1:fes/v1/**/**/pose@0=5", "`key`"),
    ("kill f1 at 3", "not a fault spec"),
    ("kill:density@3", "unknown agent `density`"),  # a formation has no density driver
    ("drop:plant:fes/v1/**@1=0.5", "unknown agent `plant`"),  # a relay fronts agents only
])
def test_a_bad_spec_is_refused_naming_the_field(text, names):
    sc = load_scenario(resolve_scenario("formation"))
    with pytest.raises(ScenarioError) as e:
        check_faults(sc, [text])
    assert names in str(e.value) and text in str(e.value)


def test_a_kill_or_pause_may_name_the_plant_or_the_density_driver():
    sc = load_scenario(COVERAGE)
    assert [f.target for f in check_faults(sc, ["kill:plant@1", "pause:density@2+1"])] == [
        "plant", "density"]


def test_faults_in_a_scenario_file_are_checked_naming_the_field(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text(STILL.read_text() + """
[[faults]]
kind = "kill"
target = "f3"
at_s = 2.0

[[faults]]
kind = "drop"
target = "f1"
key = "fes/v1/*/uav/*/pose"
at_s = 1.0
duration_s = 2.0
fraction = 0.1
""")
    sc = load_scenario(good)
    assert [spec_of(f) for f in sc.faults] == ["kill:f3@2",
                                               "drop:f1:fes/v1/*/uav/*/pose@1+2=0.1"]
    behind = relayed(check_faults(sc, ["delay:*:fes/v1/**@1=5"]), sc.ids)
    assert sorted(behind) == sorted(sc.ids) and [i for i, _ in behind["f1"]] == [1, 2]
    for table, field in (('kind = "kill"\ntarget = "x9"\nat_s = 1.0', "faults[0].target"),
                         ('kind = "kill"\ntarget = "f1"\nat_s = 9.0', "faults[0].at_s"),
                         ('kind = "drop"\ntarget = "f1"\nkey = "fes/**"\nat_s = 1.0\n'
                          'fraction = 2.0', "$.faults[0].fraction"),
                         ('kind = "melt"\nat_s = 1.0', "$.faults[0].kind"),
                         ('kind = "cut"\nat_s = 1.0\nduration_s = 1.0\nfraction = 0.5',
                          "faults[0].fraction")):
        bad = tmp_path / "bad.toml"
        bad.write_text(STILL.read_text() + "\n[[faults]]\n" + table + "\n")
        with pytest.raises(ScenarioError, match=field.replace("$", r"\$").replace("[", r"\[")):
            load_scenario(bad)


def test_the_fault_message_is_strictly_decoded_and_known_by_its_key():
    assert wire.message_type(wire.key_fault("s")) is wire.Fault
    rejects = wire.Rejects(__import__("logging").getLogger("test"))
    ok = wire.Fault(sender="run", seq=0, t=1.0, index=0, kind="kill", spec="kill:f1@1",
                    target="f1", begin_t=1.0, begin_wall=1.8e9)
    assert wire.decode(wire.Fault, wire.encode(ok), "k", rejects) == ok
    bad = msgspec.msgpack.encode({**msgspec.to_builtins(ok), "kind": "melt"})
    assert wire.decode(wire.Fault, bad, "k", rejects) is None
    assert rejects.by_kind == {"Fault: invalid": 1}


def test_the_monitor_keeps_the_newest_saying_and_dates_the_detection():
    from feswarm.kernel.inbox import Members
    from feswarm.monitor.recorder import Recorder

    sc = load_scenario(STILL)
    rec = Recorder(sc, wire.Rejects(__import__("logging").getLogger("test")), Members())

    def saying(seq, sender="run", **kw):
        f = wire.Fault(sender=sender, seq=seq, t=2.0, index=0, kind="kill", spec="kill:f1@2",
                       target="f1", begin_t=2.0, begin_wall=1000.0, **kw)
        return SimpleNamespace(key_expr=wire.key_fault(sc.name),
                               payload=SimpleNamespace(to_bytes=lambda: wire.encode(f)))

    rec.on_fault(saying(1, end_t=2.0))
    rec.on_fault(saying(0))  # an older one, late: not taken
    rec.token_loss_walls += [(999.0, "f1"), (1000.025, "f2"), (1000.004, "f1")]
    rec.agent_events += [(1.0, "f1", False), (2.01, "f1", False)]
    (e,) = rec.fault_events()
    assert (e.until_s, e.token_lost_at_s) == (2.0, 2.01)
    assert rec.fault_detections() == {"0": 4.0}
    # Only feswarm run and its relays apply faults: another sender's is counted, not kept.
    rec.on_fault(saying(5, sender="intruder"))
    rec.on_fault(saying(5, sender="fault-relay-nobody"))
    assert len(rec.fault_events()) == 1 and rec.rejects.total == 2


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_run_refuses_a_bad_fault_before_starting_anything(tmp_path):
    p = subprocess.run([sys.executable, "-m", "feswarm", "run", "--no-plots", str(STILL), "--out",
                        str(tmp_path / "out"), "--fault", "kill:f7@1"],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == ExitStatus.CONFIG, p.stderr
    assert "`target`: unknown agent `f7`" in p.stderr
    assert not (tmp_path / "out" / "logs").exists()


# -- runs with faults -------------------------------------------------------------------------

def fault_run(tmp_path, scenario, *flags: str):
    """``feswarm run`` with these flags to its end, into ``tmp_path/out``; its summary and
    the monitor's fault detections."""
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "feswarm", "run", "--no-plots",
                        str(scenario), "--no-progress",
                        "--out", str(out), *flags], capture_output=True, text=True,
                       timeout=600, cwd=ROOT)
    if p.returncode != 0:
        logs = "\n".join(f"--- {f.name}\n" + "\n".join(f.read_text().splitlines()[-15:])
                         for f in sorted((out / "logs").glob("*.log")))
        raise AssertionError(f"exit {p.returncode}\n{p.stdout}\n{p.stderr}\n{logs}")
    print(p.stdout)
    s = read_summary(out)
    report = msgspec.json.decode((out / "monitor.json").read_bytes(), type=MonitorReport)
    return s, report.fault_detection_ms


def modes_of(s, uav):
    return [(e.mode.value, round(e.t_s, 3)) for e in s.safety_events if e.uav == uav]


@pytest.mark.multiprocess
def test_a_scripted_kill_of_a_coverage_agent(tmp_path):
    """SIGKILL of c4 at t = 1 s: logged with its time, seen at once through liveliness, its
    vehicle holds and lands, the survivors re-partition without it."""
    s, detection = fault_run(tmp_path, COVERAGE, "--dims", "2", "--fault", "kill:c4@1")
    (f,) = s.faults
    print(f"kill applied at t = {f.at_s:.3f} s; token lost {detection['0']} ms later "
          f"(dated t = {f.token_lost_at_s} s by the monitor); c4: {modes_of(s, 'c4')}; "
          f"lost at {s.coverage.per_agent['c4'].lost_at_s} s; survivors' centroid gap "
          f"{s.coverage.centroid_gap_m * 1e3:.2f} mm, final error "
          f"{s.coverage.final_error_m * 1e3:.2f} mm")
    assert (f.kind, f.target, f.by) == ("kill", "c4", "run")
    # Applied at the first pose at or after 1 s that `feswarm run` took (the lockstep clock
    # runs on meanwhile: a loaded machine lets it run a few ticks), seen at once: a closed
    # socket, not a lease (10 s).
    assert 1.0 <= f.at_s <= 1.2
    assert detection["0"] < 5000
    modes = modes_of(s, "c4")
    assert [m for m, _ in modes] == ["hold", "land", "landed"], modes
    # Its last setpoint answered a pose at or just before the kill: held 0.25 s later,
    # landing 2 s after that.
    assert f.at_s < modes[0][1] <= f.at_s + 0.25 + 0.1
    assert modes[1][1] - modes[0][1] == pytest.approx(1.75, abs=TICK)
    assert s.coverage.agents_alive_at_end == ["c1", "c2", "c3"]
    assert abs(s.coverage.per_agent["c4"].lost_at_s - f.at_s) <= 0.5
    for a in ("c1", "c2", "c3"):
        assert s.processes[f"agent/{a}"].agent.sensed == 2  # c4's vehicle is no generator
    # Lloyd's slow modes: 11 s after the loss the three are close to, not yet within 1 cm
    # of, their centroids (test_faults.py's 30 s run gets there).
    assert s.coverage.centroid_gap_m < 0.03


@pytest.mark.multiprocess
def test_a_scripted_kill_of_a_follower_is_reported_by_its_neighbour(tmp_path):
    s, detection = fault_run(tmp_path, STILL, "--fault", "kill:f3@2")
    (f,) = s.faults
    report = next(r for r in s.reports if r.sender == "agent/f2")
    print(f"kill of f3 at t = {f.at_s:.3f} s, token lost {detection['0']} ms later; f2 "
          f"reported at t = {report.t_s} s: {report.note}; f3: {modes_of(s, 'f3')}")
    assert 2.0 <= f.at_s <= 2.2 and detection["0"] < 5000
    assert "f3 lost" in report.note and f.at_s <= report.t_s <= f.at_s + 0.5
    assert [m for m, _ in modes_of(s, "f3")][:2] == ["hold", "land"]  # landed: after 5 s


@pytest.mark.multiprocess
def test_a_scripted_pause_holds_the_vehicle_then_it_flies_again(tmp_path):
    """Realtime: SIGSTOP of f1 for 1.5 s wall (a 3 s lease: it is not seen dead): its
    vehicle holds after 0.25 s of the plant's clock and flies again when f1 answers again;
    the formation settles. (A starved realtime plant's clock runs slower than the wall's:
    seen 0.21 s of it in a 0.6 s pause, too short to hold; 1.5 s leaves room, and stays
    below land_after_s, 2 s, whatever the load.)"""
    s, detection = fault_run(tmp_path, STILL, "--clock", "realtime", "--lease-ms", "3000",
                             "--fault", "pause:f1@1.5+1.5")
    (f,) = s.faults
    modes = modes_of(s, "f1")
    print(f"pause of f1 from t = {f.at_s:.3f} to {f.until_s:.3f} s "
          f"({f.ended_wall_s - f.applied_wall_s:.3f} s wall); f1: {modes}; final error "
          f"{s.formation.final_error_m * 1e3:.3f} mm")
    assert [m for m, _ in modes] == ["hold", "fly"], modes
    assert f.at_s < modes[0][1] < modes[1][1] and modes[1][1] >= f.until_s - 0.05
    assert 1.5 <= f.ended_wall_s - f.applied_wall_s < 6.5  # a sleep: late under load only
    assert not detection and f.token_lost_at_s is None  # its token never went
    assert s.formation.final_error_m < 0.01


@pytest.mark.multiprocess
def test_a_scripted_router_cut_and_delay_in_lockstep_change_nothing(tmp_path):
    """Lockstep: a router cut (the clock stands still) and f1's setpoints delayed through its
    relay (the plant waits for them) slow the run and leave its result byte for byte: the
    same timeseries.csv as the run without faults."""
    s, _ = fault_run(tmp_path / "faulted", STILL, "--fault", "cut@2+1.5",
                     "--fault", "delay:f1:fes/v1/*/uav/f1/setpoint@1+2=5~2")
    fault_run(tmp_path / "plain", STILL)
    cut, delay = s.faults
    plant = s.processes["plant/plant"]
    print(f"router cut at t = {cut.at_s} s for {cut.ended_wall_s - cut.applied_wall_s:.2f} s "
          f"wall (the clock stood still: back at t = {cut.until_s} s); the plant's outages "
          f"{plant.host.router_outages}, {plant.host.router_outage_ms} ms; {delay.affected} "
          f"setpoints delayed {delay.held_mean_ms} ms on average; final error "
          f"{s.formation.final_error_m * 1e3:.3f} mm; safety events {len(s.safety_events)}")
    assert cut.kind == "cut" and cut.ended_wall_s - cut.applied_wall_s >= 1.5
    assert cut.until_s - cut.at_s < 0.1  # lockstep: no router, no tick
    assert plant.host.router_outages == 1
    assert delay.affected == delay.seen >= 2 * 200 and 3.0 <= delay.held_mean_ms <= 7.0
    assert s.formation.final_error_m < 0.01
    assert s.samples == 5 * 200 + 1 and not s.safety_events
    series = [(tmp_path / run / "out" / "timeseries.csv").read_bytes()
              for run in ("faulted", "plain")]
    assert series[0] == series[1]


@pytest.mark.multiprocess
def test_a_scripted_drop_loses_its_fraction_and_the_formation_settles(tmp_path):
    s, _ = fault_run(tmp_path, STILL, "--clock", "realtime",
                     "--fault", "drop:f1:fes/v1/*/uav/*/pose@1+3=0.2#3")
    (f,) = s.faults
    frac = f.affected / f.seen
    sigma = (0.2 * 0.8 / f.seen) ** 0.5
    print(f"dropped {f.affected} of {f.seen} poses to f1 ({frac:.3f}; 0.2 +- {sigma:.3f}) "
          f"from t = {f.at_s} to {f.until_s} s; final error "
          f"{s.formation.final_error_m * 1e3:.3f} mm")
    assert f.by == "fault-relay-f1" and f.at_s >= 1.0 and f.until_s >= 4.0
    assert f.seen > 1000  # five vehicles' poses at 200 Hz for 3 s
    assert abs(frac - 0.2) < 4 * sigma
    assert s.formation.final_error_m < 0.01


@pytest.mark.multiprocess
def test_a_scripted_delay_holds_its_key_and_the_formation_settles(tmp_path):
    s, _ = fault_run(tmp_path, STILL, "--clock", "realtime",
                     "--fault", "delay:f1:fes/v1/*/uav/f1/setpoint@1+3=20~10")
    (f,) = s.faults
    print(f"delayed {f.affected} of {f.seen} setpoints of f1 by {f.held_mean_ms} ms on "
          f"average, {f.held_max_ms} ms at most; the plant's rejects "
          f"{s.processes['plant/plant'].rejects}; final error "
          f"{s.formation.final_error_m * 1e3:.3f} mm")
    assert f.affected == f.seen > 300
    assert f.held_mean_ms == pytest.approx(20.0, abs=1.5) and f.held_max_ms <= 30.0
    assert s.formation.final_error_m < 0.01


@pytest.mark.multiprocess
@pytest.mark.alone  # flies on the wall clock (pyproject's markers)
def test_a_realtime_router_cut_near_the_end_loses_no_sample_and_no_safety_action(tmp_path):
    """A realtime clock ticks on through a cut: every vehicle holds and lands, and the run
    ends before the clients are back. The plant left at once (no router, so no monitor to
    wait for) and took with it the history of the frames and actions the cut cost the
    monitor: 401 of 1001 samples, none of the 10 safety actions. It now waits for the router
    and a monitor (at most qos.LINGER_S), and the record is whole."""
    s, _ = fault_run(tmp_path, STILL, "--clock", "realtime", "--fault", "cut@2+1")
    holds = {e.uav for e in s.safety_events if e.mode.value == "hold"}
    lands = {e.uav for e in s.safety_events if e.mode.value == "land"}
    print(f"{s.samples} samples, {len(s.safety_events)} safety actions; final error "
          f"{s.formation.final_error_m * 1e3:.1f} mm")
    assert s.samples == 5 * 200 + 1 and not s.interrupted
    assert holds == lands == {"m1", "m2", "f1", "f2", "f3"}
