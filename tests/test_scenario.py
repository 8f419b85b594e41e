"""Scenario files: the shipped one loads; every bad field is named in the error."""

import re

import msgspec
import pytest

from feswarm.kernel.clock import tick_count, tick_period
from feswarm.kernel.scenario import (
    ScenarioError,
    load_scenario,
    physics_steps,
    resolve_scenario,
    scenario_from_builtins,
    with_overrides,
)

SEED = resolve_scenario("formation")


def test_seed_scenario_reproduces_section_5_3():
    sc = load_scenario(SEED)
    assert sc.masters == ["m1", "m2"] and sc.followers == ["f1", "f2", "f3"]
    assert sc.t_max_s == 12.5
    assert sc.planner.tau_s == 0.005  # 200 Hz
    # Hamiltonian path master - f1 - f2 - f3 - master
    assert sc.neighbours("f1") == ["m1", "f2"] and sc.neighbours("f3") == ["f2", "m2"]
    assert tick_period(sc) == 0.005 and tick_count(sc) == 5000
    assert physics_steps(sc, tick_period(sc)) / tick_period(sc) >= 500


def edit(tmp_path, old, new, count=1):
    text = SEED.read_text()
    assert old in text, old
    p = tmp_path / "s.toml"
    p.write_text(text.replace(old, new, count))
    return p


@pytest.mark.parametrize("old,new,field", [
    ("mu = 0.5", "muu = 0.5", "unknown field `muu`"),
    ("mu = 0.5", 'mu = "fast"', "$.planner.mu"),
    ("mu = 0.5", "mu = -1.0", "$.planner.mu"),
    ("tau_s = 0.005", "tau_s = 0.0", "$.planner.tau_s"),
    ('id = "f2"', 'id = "f1"', "vehicles[3].id"),
    ('id = "f2"', 'id = "f/2"', "$.vehicles[3].id"),
    ("initial = [0.0, -1.0, 0.5]", "initial = [0.0, -3.0, 0.5]", "vehicles[3].initial"),
    ('["f3", "m2"]', '["f3", "m9"]', "graph.edges[3]"),
    ('edges = [["m1", "f1"], ["f1", "f2"], ["f2", "f3"], ["f3", "m2"]]',
     'edges = [["m1", "f1"], ["f3", "m2"]]', "graph.edges"),
    ('clock = "lockstep"', 'clock = "sometimes"', "$.clock"),
    ("physics_hz = 600.0", "physics_hz = 100.0", "$.plant.physics_hz"),
    ('[12.5, -1.2, 1.5, 1.4]', '[3.0, -1.2, 1.5, 1.4]', "vehicles[0].trajectory"),
    ('[12.5, -1.2, 1.5, 1.4]', '[12.5, -1.2, 9.5, 1.4]', "vehicles[0].trajectory[3]"),
    ('role = "master"\ninitial = [1.5', 'role = "follower"\ninitial = [1.5', "vehicles"),
])
def test_errors_name_the_bad_field(tmp_path, old, new, field):
    with pytest.raises(ScenarioError, match=re.escape(field)):
        load_scenario(edit(tmp_path, old, new))


def test_not_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [unclosed")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match="no scenario `nope`"):
        resolve_scenario("nope")


def test_overrides_are_validated():
    sc = load_scenario(SEED)
    assert with_overrides(sc, noise=0.001, clock="realtime").plant.noise_std_m == 0.001
    with pytest.raises(ScenarioError, match="noise_std_m"):
        with_overrides(sc, noise=-1.0)
    with pytest.raises(ScenarioError, match="no vehicle `zz`"):
        sc.vehicle("zz")


# -- configuration that cannot fly unsafely (issue 12, rows 11-13) ---------------------------

@pytest.mark.parametrize("override, field", [
    ({"safety": {"max_speed_mps": 1e6}}, "max_speed_mps"),
    ({"planner": {"nu": 1e6}}, "planner.nu"),
    ({"plant": {"lqr": {"max_error_m": 1e6}}}, "max_error_m"),
    ({"plant": {"lqr": {"q_pos": 1e-300}}}, "q_pos"),
    ({"plant": {"lqr": {"r_rate": 1e-300}}}, "r_rate"),
    ({"plant": {"mpc": {"thrust_min_n": 1e6}}}, "thrust_min_n"),
    ({"safety": {"hold_after_s": 1e6}}, "hold_after_s"),
    ({"safety": {"hold_after_s": 0.5, "land_after_s": 0.4}}, "safety.land_after_s"),
    ({"safety": {"land_speed_mps": 1e6}}, "land_speed_mps"),
    ({"safety": {"min_separation_m": 0.9}}, "vehicles[4].initial`: 0.866 m from vehicles[1]"),
])
def test_a_configuration_out_of_physical_bounds_is_refused_naming_the_field(override, field):
    """Each value of rows 11-13, which the plant took silently (and flew 103 m outside the
    region, or raised from the Riccati solver or OSQP)."""
    raw = msgspec.to_builtins(load_scenario(SEED))
    for section, values in override.items():
        for k, v in values.items():
            if isinstance(v, dict):
                raw[section][k].update(v)
            else:
                raw[section][k] = v
    with pytest.raises(ScenarioError, match=re.escape(field)):
        scenario_from_builtins(raw, "test")


def test_mpc_weights_the_plant_cannot_build_from_are_a_scenario_error_not_a_traceback():
    from feswarm.control.controllers import build_controllers
    from feswarm.control.params import CRAZYFLIE_2

    sc = load_scenario(resolve_scenario("formation"))
    sc = msgspec.structs.replace(sc, plant=msgspec.structs.replace(
        sc.plant, controller="mpc",
        mpc=msgspec.structs.replace(sc.plant.mpc, thrust_min_n=0.5)))
    with pytest.raises(ScenarioError, match="plant.mpc.thrust_min_n"):
        build_controllers(sc, CRAZYFLIE_2, sc.planner.tau_s)
