"""`feswarm replay`: a recorded run put back onto Zenoh, and a monitor attached to it writes
the original run's summary.json byte for byte (lockstep), for a formation and a coverage run,
as fast as the monitor takes it."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from feswarm.kernel import wire
from feswarm.kernel.exits import ExitStatus
from tests.conftest import ROOT, client_session, read_summary
from tests.test_recording import record_run as recorded_run

pytestmark = pytest.mark.multiprocess


def record_run(tmp_path, scenario: str, *flags: str):
    """``feswarm run --record --open`` (test_recording's): the run's folder and its
    recording. Open, as the router the replay goes to: the summary names its router."""
    _, mcap = recorded_run(tmp_path, scenario, "--open", *flags)
    return tmp_path / "run", mcap


def replay_into_monitor(swarm, tmp_path, scenario: str, mcap, *flags: str, speed=("--fast",)):
    out = tmp_path / "replayed"
    swarm.router()
    swarm.spawn("monitor", "monitor", "--scenario", scenario, *flags, "--out", str(out))
    swarm.spawn("replay", "replay", str(mcap), *speed)
    assert swarm.wait("replay", 300) == 0, swarm.logs()
    assert swarm.wait("monitor", 120) == 0, swarm.logs()
    return out


@pytest.mark.parametrize("scenario,flags", [
    ("formation", ("--duration", "3")),
    ("tests/scenarios/cov_short.toml", ("--duration", "2")),
], ids=["formation", "coverage"])
def test_a_replayed_lockstep_run_evaluates_to_the_same_summary_byte_for_byte(
        swarm, tmp_path, scenario, flags):
    original, mcap = record_run(tmp_path, scenario, *flags)
    replayed = replay_into_monitor(swarm, tmp_path, scenario, mcap, *flags)
    a = (original / "summary.json").read_bytes()
    b = (replayed / "summary.json").read_bytes()
    s = read_summary(replayed)
    measure = s.formation or s.coverage
    print(f"{scenario}: {s.samples} samples, final error {measure.final_error_m:.3e} m, "
          f"{len(a)} bytes of summary; identical: {a == b}")
    assert s.evaluated and not s.interrupted
    assert a == b
    # The time series the summary was computed from, too.
    assert (original / "timeseries.csv").read_bytes() == (replayed / "timeseries.csv").read_bytes()


def test_a_replay_refuses_a_file_that_is_no_recording(
        swarm, tmp_path):
    bogus = tmp_path / "not.mcap"
    bogus.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)
    res = subprocess.run([sys.executable, "-m", "feswarm", "replay", str(bogus),
                          "--connect", swarm.endpoint], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == ExitStatus.CONFIG, res.stderr
    assert "not.mcap" in res.stderr


def test_a_replay_refuses_a_router_where_its_swarm_has_a_live_host(swarm, tmp_path):
    """The recording's setpoints and emergency stops are not for a flying swarm: a plant's
    token for the swarm on the router, and the replay exits naming it, before it sends."""
    _, mcap = record_run(tmp_path, "formation", "--duration", "0.5")
    swarm.router()
    with client_session(swarm.endpoint) as session:
        token = session.liveliness().declare_token(
            wire.key_token("formation", "plant", "plant", session))
        res = subprocess.run([sys.executable, "-m", "feswarm", "replay", str(mcap), "--fast",
                              "--connect", swarm.endpoint], cwd=ROOT, capture_output=True,
                             text=True, timeout=120)
        token.undeclare()
    assert res.returncode == ExitStatus.CONFIG, res.stderr
    assert "has a live plant or bridge" in res.stderr and "alive/plant/plant" in res.stderr
    # A damaged file (one byte flipped inside a compressed chunk) is refused, or replayed up
    # to the damage, with exit 2 naming it: never a traceback.
    data = bytearray(mcap.read_bytes())
    data[len(data) // 2] ^= 0xFF
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    res = subprocess.run([sys.executable, "-m", "feswarm", "replay", str(damaged), "--fast",
                          "--no-wait", "--connect", swarm.endpoint], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == ExitStatus.CONFIG, res.stderr
    assert "damaged.mcap" in res.stderr and "Traceback" not in res.stderr


def test_a_live_view_follows_a_replay_as_it_follows_a_run(swarm, tmp_path):
    """The view takes only the swarm's keys, which a replay puts: at the recording's pace
    (4x) it hears every frame, and its clock ends where the run ended."""
    from tests.test_view import state, wait_for_url

    original, mcap = record_run(tmp_path, "formation", "--duration", "2")
    swarm.router()
    swarm.spawn("view", "view", "--scenario", "formation", "--duration", "2", "--port", "0")
    url = wait_for_url(swarm, 60)
    swarm.spawn("replay", "replay", str(mcap), "--speed", "4", "--no-wait")
    assert swarm.wait("replay", 120) == 0, swarm.logs()
    deadline = time.monotonic() + 30
    while ((st := state(url))["counters"]["frames_in"] < 401 or st["run"]["t"] < 2.0 - 1e-6
           ) and time.monotonic() < deadline:
        time.sleep(0.1)  # polling the view's counters and clock, with a deadline
    assert st["counters"]["frames_in"] == read_summary(original).samples == 401
    assert st["counters"]["rejected"] == 0
    assert st["run"]["t"] == pytest.approx(2.0) and len(st["vehicles"]) == 5


def test_a_replayed_faulted_lockstep_run_evaluates_to_the_same_summary_byte_for_byte(
        swarm, tmp_path):
    """A kill, a pause and a router cut, recorded and replayed: the monitor of the replay
    dates the killed agent's token loss by the same frame (its ``token_lost_at_s``) and
    counts the same rejections as the run's did, so that its summary.json and
    timeseries.csv are the run's, byte for byte."""
    scenario = str(ROOT / "tests" / "scenarios" / "fstill.toml")
    flags = ("--duration", "3")
    original, mcap = record_run(tmp_path, scenario, *flags, "--fault", "kill:f3@2",
                                "--fault", "pause:f1@0.5+0.5", "--fault", "cut@1+0.5")
    replayed = replay_into_monitor(swarm, tmp_path, scenario, mcap, *flags)
    a, b = read_summary(original), read_summary(replayed)
    kill = next(f for f in b.faults if f.kind == "kill")
    same = (original / "summary.json").read_bytes() == (replayed / "summary.json").read_bytes()
    print(f"faults {[(f.kind, f.at_s, f.token_lost_at_s) for f in b.faults]}; rejected "
          f"{a.rejected_messages} / {b.rejected_messages}; identical: {same}")
    assert [f.kind for f in a.faults] == ["kill", "pause", "cut"]
    assert kill.token_lost_at_s is not None and kill.token_lost_at_s >= kill.at_s
    # The cut took every token, f1's among them while it was paused: the router's loss,
    # not f1's (a 0.5 s pause is well within its session's lease).
    assert next(f for f in b.faults if f.kind == "pause").token_lost_at_s is None
    assert (original / "summary.json").read_bytes() == (replayed / "summary.json").read_bytes()
    assert (original / "timeseries.csv").read_bytes() == (replayed / "timeseries.csv").read_bytes()
