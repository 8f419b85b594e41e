"""feswarm radio-plan: the plan's invariants (every robot once, balanced, a dongle's vehicles
on as few channels as the cuts allow, predicted rates that fall as vehicles are added), the
URI reader against cflib's, and the CLI on Crazyswarm2's own sample file and on a swarm."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml
from cflib.crtp.radiodriver import RadioDriver
from feswarm.bridge.radio_plan import (
    CostModel,
    RadioPlanError,
    RadioUri,
    Vehicle,
    parse_radio_uri,
    plan_radios,
    predict,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import ROOT

SAMPLE = ROOT / "tests" / "data" / "crazyswarm2_crazyflies.yaml"
CHANNELS = [20, 40, 60, 80, 100]


def fleet(channels: list[int]) -> list[Vehicle]:
    return [Vehicle(f"cf{i}", RadioUri("0", c, "2M", f"E7E7E7E7{i:02X}"))
            for i, c in enumerate(channels)]


fleets = st.lists(st.sampled_from(CHANNELS), min_size=1, max_size=40).map(fleet)


@settings(max_examples=200, deadline=None)
@given(fleets, st.integers(1, 8))
def test_every_robot_is_planned_once_on_balanced_dongles(vehicles, radios):
    plan = plan_radios(vehicles, radios)
    assert [d.index for d in plan] == list(range(radios))
    names = [v.name for d in plan for v in d.vehicles]
    assert sorted(names) == sorted(v.name for v in vehicles)  # each once
    sizes = [len(d.vehicles) for d in plan]
    used = [s for s in sizes if s]
    assert max(used) - min(used) <= 1 and len(used) == min(radios, len(vehicles))


@settings(max_examples=200, deadline=None)
@given(fleets, st.integers(1, 8))
def test_a_dongles_vehicles_are_on_as_few_channels_as_the_cuts_allow(vehicles, radios):
    plan = plan_radios(vehicles, radios)
    groups = {v.group for v in vehicles}
    used = [d for d in plan if d.vehicles]
    pairs = sum(len(d.channels) for d in used)
    # Each cut between two dongles splits at most one group.
    assert pairs <= len(groups) + len(used) - 1
    # A group no larger than the smallest dongle's share is split over two dongles at most.
    smallest = len(vehicles) // len(used)
    for g in groups:
        if sum(v.group == g for v in vehicles) <= smallest:
            assert sum(g in d.channels for d in used) <= 2
    if radios == 1:
        assert plan[0].channels == sorted(groups, key=lambda g: (
            -sum(v.group == g for v in vehicles), g))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(1, 6), min_size=1, max_size=5), st.integers(0, 4),
       st.sampled_from(["position", "rates"]), st.floats(10, 500))
def test_the_predicted_rates_fall_as_vehicles_are_added(groups, which, mode, hz):
    before = predict(groups, hz=hz, mode=mode)
    more = list(groups)
    if which < len(more):
        more[which] += 1  # one more on a channel the dongle has
    else:
        more.append(1)  # one more on a channel of its own
    after = predict(more, hz=hz, mode=mode)
    assert after.transfers_hz < before.transfers_hz
    assert after.setpoint_hz <= before.setpoint_hz and after.log_hz <= before.log_hz
    assert 0 < after.setpoint_hz <= hz and 0 < after.log_hz <= hz


def test_the_cost_model_by_hand():
    m = CostModel(setup_s=2.5e-3, bulk_s=0.7e-3, host_s=0.0)
    one = predict([1], hz=100, model=m)
    assert one.transfer_s == pytest.approx(0.7e-3) and one.setpoint_hz == 100
    same = predict([3], hz=100, model=m)  # an address setup per transfer
    assert same.transfer_s == pytest.approx(3.2e-3) and same.channel_switch == 0
    assert same.transfers_hz == pytest.approx(1 / (3 * 3.2e-3))
    own = predict([1, 1, 1], hz=100, model=m)  # and a channel setup too
    assert own.channel_switch == 1 and own.transfer_s == pytest.approx(5.7e-3)
    assert own.setpoint_hz == pytest.approx(1 / (3 * 5.7e-3) * 100 / 110)
    # rates mode: pm.vbat at 10 Hz shares the downlink with the state block and the echoes
    assert predict([3], hz=100, mode="rates", model=m).log_hz == pytest.approx(
        1 / (3 * 3.2e-3) * 100 / 120)


@pytest.mark.parametrize("uri", ["radio://0/80/2M/E7E7E7E7E7", "radio://1/80/2M/E7E7E701",
                                 "radio://0/80", "radio://2/125/250K/1", "radio://0/5/1M"])
def test_uris_read_as_cflib_reads_them(uri):
    devid, channel, datarate, address, _ = RadioDriver.parse_uri(uri)
    u = parse_radio_uri(uri)
    assert (int(u.dongle), u.channel) == (devid, channel)
    assert {"250K": 0, "1M": 1, "2M": 2}[u.datarate] == datarate
    assert bytes.fromhex(u.address) == bytes(address)


@pytest.mark.parametrize("uri, match", [
    ("udp://127.0.0.1:19850", "not a radio:// URI"), ("radio://0/200/2M", "outside 0-125"),
    ("radio://0/80/3M", "data rate `3M`"), ("radio://0/80/2M/XYZ", "address `XYZ`"),
    ("radio://0/eighty", "channel `eighty`")])
def test_bad_uris_name_the_field(uri, match):
    with pytest.raises(RadioPlanError, match=match):
        parse_radio_uri(uri, "robots.cf1.uri")


def test_two_robots_at_one_address_are_refused():
    twins = [Vehicle("a", RadioUri("0", 80, "2M", "E7E7E7E701")),
             Vehicle("b", RadioUri("1", 80, "2M", "E7E7E7E701"))]
    with pytest.raises(RadioPlanError, match="robots.b.uri: .* robot a's too"):
        plan_radios(twins, 2)


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "feswarm", "radio-plan", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_the_cli_on_crazyswarm2s_sample_file():
    res = run_cli(str(SAMPLE), "--radios", "1")
    assert res.returncode == 0, res.stderr
    # cf231 is enabled, cf5 is not: one vehicle, alone on its dongle, carried at 100 Hz
    assert "1 vehicle(s) on 1 Crazyradio(s), position mode at 100 Hz" in res.stdout
    assert "radio://0: 1 vehicle(s) on channel(s) 80 (2M): cf231" in res.stdout
    assert "setpoints 100.0 Hz, log 100.0 Hz" in res.stdout and "not carried" not in res.stdout


def swarm_file(tmp_path, n: int, channels: list[int]):
    doc = yaml.safe_load(SAMPLE.read_text())
    doc["robots"] = {f"cf{i}": {"enabled": True,
                                "uri": f"radio://0/{channels[i % len(channels)]}/2M/"
                                       f"E7E7E7E7{i:02X}",
                                "initial_position": [0.5 * i, 0.0, 0.0], "type": "cf21"}
                     for i in range(n)}
    path = tmp_path / "swarm.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_the_cli_writes_one_file_per_bridge_and_their_command_lines(tmp_path):
    path = swarm_file(tmp_path, 6, [80, 90])
    res = run_cli(str(path), "--radios", "3", "--mode", "rates", "--out", str(tmp_path / "o"),
                  "--scenario", "formation")
    assert res.returncode == 0, res.stderr
    for i in range(3):
        f = tmp_path / "o" / f"crazyflies-radio{i}.yaml"
        part = yaml.safe_load(f.read_text())
        assert len(part["robots"]) == 2 and "robot_types" in part
        assert all(r["uri"].startswith(f"radio://{i}/") for r in part["robots"].values())
        assert (f"feswarm bridge --scenario formation --crazyflies {f} --id bridge-radio{i} "
                f"--mode rates") in res.stdout
    # each robot once over the files, its channel and address kept
    merged = {}
    for i in range(3):
        merged.update(yaml.safe_load((tmp_path / "o" / f"crazyflies-radio{i}.yaml")
                                     .read_text())["robots"])
    original = yaml.safe_load(path.read_text())["robots"]
    assert sorted(merged) == sorted(original)
    for name, r in merged.items():
        assert r["uri"].split("/", 3)[3] == original[name]["uri"].split("/", 3)[3]


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_the_cli_says_when_a_dongle_is_not_enough(tmp_path):
    res = run_cli(str(swarm_file(tmp_path, 8, [80])), "--radios", "1")
    assert res.returncode == 0
    assert "under 95% of 100 Hz" in res.stdout and "not carried at 100 Hz: radio://0" in (
        res.stdout)
    more = run_cli(str(swarm_file(tmp_path, 8, [80])), "--radios", "4")
    assert "not carried" not in more.stdout, more.stdout


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_the_cli_names_the_bad_field(tmp_path):
    doc = yaml.safe_load(SAMPLE.read_text())
    doc["robots"]["cf231"]["uri"] = "udp://127.0.0.1:19850"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc))
    res = run_cli(str(bad), "--radios", "1")
    assert res.returncode == 2 and "robots.cf231.uri" in res.stderr
    doc["robots"]["cf231"]["type"] = "nosuch"
    bad.write_text(yaml.safe_dump(doc))
    res = run_cli(str(bad), "--radios", "1")
    assert res.returncode == 2 and "robots.cf231`.type" in res.stderr
    res = run_cli(str(SAMPLE), "--radios", "0")
    assert res.returncode == 2 and "radios: at least 1" in res.stderr
