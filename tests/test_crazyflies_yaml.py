"""Crazyswarm2's crazyflies.yaml as it is: robot names mapped to scenario ids, robot types and
firmware parameters applied or reported (feswarm.bridge.crazyflies), and, through cflib to a
stand-in Crazyflie, a parameter from the file set on the vehicle and a mapped robot flying its
scenario id."""

from __future__ import annotations

import copy
import struct

import pytest
import yaml
from feswarm.bridge.crazyflies import parse_crazyflies, parse_map, read_crazyflies
from feswarm.bridge.fleet import CrazyflieFleet, LinkOptions
from feswarm.bridge.params import held_value, param_value_problem

from feswarm.kernel.scenario import ScenarioError, load_scenario, resolve_scenario
from tests.conftest import ROOT, read_summary

SAMPLE = ROOT / "tests" / "data" / "crazyswarm2_crazyflies.yaml"


@pytest.fixture(scope="module")
def sc():
    return load_scenario(resolve_scenario("formation"))


@pytest.fixture
def doc():
    return yaml.safe_load(SAMPLE.read_text())


def test_crazyswarm2s_own_file_with_a_mapping(sc):
    cfs = read_crazyflies(SAMPLE, sc, parse_map(["cf231=f1"]))
    [r] = cfs.robots  # cf5 is disabled in the sample
    assert (r.id, r.name, r.label, r.type) == ("f1", "cf231", "f1 (cf231)", "cf21")
    assert r.uri == "radio://0/80/2M/E7E7E7E7E7" and r.initial_position == (0.0, 0.0, 0.0)
    # all.firmware_params, nested group: name; `1e-3` is a string to PyYAML, read as 0.001.
    assert {k: p.value for k, p in r.firmware_params.items()} == {
        "commander.enHighLevel": 1, "stabilizer.estimator": 2, "stabilizer.controller": 2,
        "locSrv.extPosStdDev": 1e-3, "locSrv.extQuatStdDev": 0.05}
    assert {p.source for p in r.firmware_params.values()} == {"all.firmware_params"}
    assert (r.vbat_critical, r.vbat_warning) == (3.7, 3.8)  # robot_types.cf21.battery
    # Everything read and not used is listed, not dropped.
    for key in ("all.firmware_logging", "all.reference_frame", "all.broadcasts",
                "robot_types.cf21.motion_capture", "robot_types.cf21.big_quad",
                "robot_types.cf21_mocap_deck.motion_capture"):
        assert key in cfs.ignored, cfs.ignored
    assert not any(k.startswith(("robots.cf5", "all.firmware_params")) for k in cfs.ignored)
    # Mellinger, not the PID the README's position mode speaks of: said.
    [note] = cfs.notes
    assert "stabilizer.controller = 2 (Mellinger)" in note and "robots.cf231" in note
    # ... and the statuses name the controller that flies it.
    fleet = CrazyflieFleet(sc, {}, LinkOptions(), cfs.robots)
    assert fleet.local_controller("f1") == "crazyflie-firmware-mellinger"
    assert fleet.local_controller("f2") == "crazyflie-firmware-pid"


def test_a_robot_named_as_an_id_flies_it_without_a_mapping(sc, doc):
    doc["robots"]["f2"] = doc["robots"].pop("cf231")
    assert [r.id for r in parse_crazyflies(doc, sc).robots] == ["f2"]


def test_firmware_params_robot_over_type_over_all(sc, doc):
    doc["robot_types"]["cf21"]["firmware_params"] = {"stabilizer": {"estimator": 1},
                                                      "kalman": {"pNAcc_xy": 0.7}}
    doc["robots"]["cf231"]["firmware_params"] = {"kalman": {"pNAcc_xy": 1.0}}
    [r] = parse_crazyflies(doc, sc, {"cf231": "f1"}).robots
    p = r.firmware_params
    assert (p["stabilizer.estimator"].value, p["stabilizer.estimator"].source) == (
        1, "robot_types.cf21.firmware_params")
    assert (p["kalman.pNAcc_xy"].value, p["kalman.pNAcc_xy"].source) == (
        1.0, "robots.cf231.firmware_params")
    assert p["commander.enHighLevel"].source == "all.firmware_params"


@pytest.mark.parametrize("edit, names, field", [
    (None, {}, r"`robots\.cf231`: no vehicle `cf231`.*--map cf231=ID"),
    (None, {"cf9": "f1"}, r"`--map cf9=f1`: no robot `cf9`"),
    (None, {"cf231": "f9"}, r"`--map cf231=f9`: no vehicle `f9`"),
    (lambda d: d["robots"]["cf5"].update(enabled=True), {"cf231": "f1", "cf5": "f1"},
     r"`robots\.cf5`: flies `f1`, as does robot `cf231`"),
    (lambda d: d["robots"].update(f1=dict(d["robots"]["cf5"], enabled=True)),
     {"cf231": "f1"}, r"`robots\.f1`: flies `f1`, as does robot `cf231`"),
    (lambda d: d["robots"]["cf231"].update(type="cf99"), {"cf231": "f1"},
     r"`robots\.cf231`\.type: no robot type `cf99`"),
    (lambda d: d["robots"]["cf231"].update(firmware_params={"kalman": {"pNAcc_xy": "fast"}}),
     {"cf231": "f1"}, r"robots\.cf231\.firmware_params\.kalman\.pNAcc_xy: expected a number"),
    (lambda d: d["all"]["firmware_params"].update(ring=5), {"cf231": "f1"},
     r"all\.firmware_params\.ring: expected a mapping of parameter names"),
    (lambda d: d["robot_types"]["cf21"]["battery"].update(voltage_critical=3.9),
     {"cf231": "f1"}, r"`robot_types\.cf21`\.battery\.voltage_critical: above voltage_warning"),
    (lambda d: d["robot_types"]["cf21"]["battery"].update(voltage_warning=38),
     {"cf231": "f1"}, r"`robot_types\.cf21`\.battery\.voltage_warning: 38"),
    (lambda d: d["robots"]["cf231"].update(uri="bluetooth://x"), {"cf231": "f1"},
     r"`robots\.cf231`\.uri"),
    # Decoded by msgspec into the file's Structs: its path below the named robot or type.
    (lambda d: d["robots"]["cf231"].update(initial_position=[1, 2]), {"cf231": "f1"},
     r"`robots\.cf231`\.initial_position: expected `array` of length 3, got 2"),
    (lambda d: d["robots"]["cf231"].update(enabled="maybe"), {"cf231": "f1"},
     r"`robots\.cf231`\.enabled: expected `bool`, got `str`"),
    (lambda d: d["robots"].update(cf231=5), {"cf231": "f1"},
     r"`robots\.cf231`: expected `object`, got `int`"),
    (lambda d: d["robot_types"]["cf21"]["battery"].update(voltage_warning="high"),
     {"cf231": "f1"}, r"`robot_types\.cf21`\.battery\.voltage_warning: expected `float"),
    (lambda d: d.update(fileversion="3a"), {"cf231": "f1"}, r"`fileversion`: expected `int"),
])
def test_each_error_names_its_field(sc, doc, edit, names, field):
    doc = copy.deepcopy(doc)
    if edit is not None:
        edit(doc)
    with pytest.raises(ScenarioError, match=field):
        parse_crazyflies(doc, sc, names, "cf.yaml")


def test_map_flag_syntax():
    assert parse_map(["cf231=f1", "cf5 = f2"]) == {"cf231": "f1", "cf5": "f2"}
    assert parse_map(None) == {}
    with pytest.raises(ScenarioError, match="`--map cf231`: expected ROBOT=ID"):
        parse_map(["cf231"])
    with pytest.raises(ScenarioError, match="`--map cf231=f2`: robot `cf231` is already mapped"):
        parse_map(["cf231=f1", "cf231=f2"])


def test_an_id_without_a_robot_is_a_partial_flight(sc, doc):
    doc["robots"]["cf5"]["enabled"] = True
    cfs = parse_crazyflies(doc, sc, {"cf231": "m1", "cf5": "f3"})
    assert [(r.id, r.name) for r in cfs.robots] == [("m1", "cf231"), ("f3", "cf5")]


def test_a_type_that_is_not_a_crazyflie_is_not_flown(sc, doc):
    doc["robot_types"]["marker"] = {"connection": "none", "motion_capture": {}}
    doc["robots"]["obstacle"] = {"type": "marker", "initial_position": [1, 1, 0]}
    cfs = parse_crazyflies(doc, sc, {"cf231": "f1"})
    assert [r.name for r in cfs.robots] == ["cf231"]
    assert any("robots.obstacle: not flown" in n for n in cfs.notes), cfs.notes


def test_parameter_values_as_the_vehicle_holds_them():
    # What cflib reports back for a written value (the bridge waits for exactly that).
    assert held_value("<B", 2) == "2"
    assert held_value("<f", 1e-3) == str(struct.unpack("<f", struct.pack("<f", 1e-3))[0])
    assert held_value("<f", 1e-3) != "0.001"
    assert param_value_problem(None, False, 1) == "not in the vehicle's parameter TOC"
    assert param_value_problem("<B", True, 1) == "read-only on the vehicle"
    assert "not an integer (the vehicle's type is uint8)" in param_value_problem("<B", False, 1.5)
    assert "out of range" in param_value_problem("<B", False, 300)
    assert param_value_problem("<f", False, 0.05) is None
    assert param_value_problem("<B", False, 2.0) is None


@pytest.mark.multiprocess
@pytest.mark.alone  # flies on the wall clock (pyproject's markers)
def test_a_mapped_robot_flies_its_id_with_the_files_firmware_params(swarm, tmp_path):
    """cf231 flies m1 with all.firmware_params and robots.cf231.firmware_params set on the
    stand-in vehicle, confirmed; cf5 (flying m2) asks for a parameter its TOC lacks: refused,
    named; the unused keys are said once."""
    from tests.fake_crazyflie import FakeCrazyflie
    from tests.test_bridge import udp_port

    p1, p2 = udp_port(), udp_port()
    toc = [("system", "selftestPassed", 1), ("commander", "enHighLevel", 0),
           ("stabilizer", "estimator", 1)]
    (tmp_path / "cf.yaml").write_text(f"""
fileversion: 3
robots:
  cf231:
    uri: udp://127.0.0.1:{p1}
    initial_position: [-1.5, -1.0, 0.0]
    type: cf21
    firmware_params: {{commander: {{enHighLevel: 1}}}}
    reference_frame: "odom_cf231"
  cf5:
    uri: udp://127.0.0.1:{p2}
    type: cf21
    firmware_params: {{kalman: {{pNAcc_xy: 1.0}}}}
robot_types:
  cf21:
    motion_capture: {{tracking: librigidbodytracker, marker: default_single_marker}}
    battery: {{voltage_warning: 3.8, voltage_critical: 3.7}}
all:
  firmware_logging: {{enabled: true}}
  firmware_params: {{stabilizer: {{estimator: 2}}}}
  broadcasts: {{num_repeats: 15}}
""")
    with FakeCrazyflie(p1, (-1.5, -1.0, 0.0), params=toc) as fake, \
            FakeCrazyflie(p2, (1.5, 1.0, 0.0), params=toc[:1]) as other:
        swarm.router()
        common = ["--scenario", "formation", "--clock", "realtime", "--duration", "2"]
        swarm.spawn("monitor", "monitor", *common, "--out", str(tmp_path / "out"))
        swarm.spawn("agent-m1", "agent", *common, "--id", "m1")
        swarm.spawn("bridge", "bridge", *common, "--crazyflies", str(tmp_path / "cf.yaml"),
                    "--map", "cf231=m1", "--map", "cf5=m2")
        assert swarm.wait("bridge", 90) == 0, swarm.logs()
        assert swarm.wait("monitor", 60) == 0, swarm.logs()
        values = (fake.param("commander", "enHighLevel"), fake.param("stabilizer", "estimator"))
        writes = fake.recorded(2, 2)
        kinds = [p[0] for _, p in fake.recorded(8, 0)]
        other_hl = other.recorded(8, 0)
    log = (tmp_path / "bridge.log").read_text()
    assert values == (1, 2), log  # the file's values, on the vehicle
    assert len(writes) == 2
    assert kinds == [7, 8]  # m1, flown by cf231: took off and landed
    assert not other_hl  # cf5 never took off
    s = read_summary(tmp_path / "out")
    assert [p.id for p in s.final_positions] == ["m1"]
    assert "robot cf231 flies m1" in log
    assert ("m1 (cf231): firmware parameter stabilizer.estimator = 2 set "
            "(all.firmware_params), confirmed") in log
    assert ("m1 (cf231): firmware parameter commander.enHighLevel = 1 set "
            "(robots.cf231.firmware_params), confirmed") in log
    # Every parameter its TOC lacks, named with where the file set it.
    assert ("m2: refused (no take-off: firmware parameter `stabilizer.estimator` "
            "(all.firmware_params): not in the vehicle's parameter TOC; firmware parameter "
            "`kalman.pNAcc_xy` (robots.cf5.firmware_params): not in the vehicle's parameter "
            "TOC)") in log
    [ignored] = [line for line in log.splitlines() if "ignored: " in line]
    for key in ("all.firmware_logging", "all.broadcasts", "robots.cf231.reference_frame",
                "robot_types.cf21.motion_capture"):
        assert key in ignored
