"""Scenario files: TOML decoded into typed, strict structs, checked, with the command
line's overrides; a bare name found among the shipped scenarios.

Every process of a run loads the same file, so a run started by hand in separate terminals
is the same run as ``feswarm run``. The structs are feswarm.kernel.scenario_schema's (and
a fault's, feswarm.faults.spec's), the checks feswarm.kernel.scenario_checks': re-exported
here, where the rest of the code imports them from.

Errors name the field: a decoding error carries msgspec's path (``$.planner.mu``), a semantic
error names the field in the same notation.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Any

import msgspec

from feswarm.faults.spec import Fault
from feswarm.kernel.config import Base, ScenarioError
from feswarm.kernel.scenario_checks import check_scenario
from feswarm.kernel.scenario_schema import (
    MAX_SPEED_MPS,
    Component,
    Controller,
    Coverage,
    Demand,
    Graph,
    Keyframe,
    Lqr,
    Mpc,
    Planner,
    Plant,
    Rate,
    Rates,
    Region,
    Safety,
    Scenario,
    Std,
    Timing,
    Vehicle,
    Waypoint,
    Weight,
    physics_steps,
)
from feswarm.kernel.units import NonNeg, Pos, Positive

__all__ = [
    "MAX_SPEED_MPS", "Base", "Component", "Controller", "Coverage", "Demand", "Fault",
    "Graph", "Keyframe", "Lqr", "Mpc", "NonNeg", "Planner", "Plant", "Pos", "Positive",
    "Rate", "Rates", "Region", "Safety", "Scenario", "ScenarioError", "Std", "Timing",
    "Vehicle", "Waypoint", "Weight", "check_scenario", "load_scenario", "physics_steps",
    "resolve_scenario", "scenario_dirs", "scenario_from_builtins", "with_overrides",
]


def load_scenario(path: str | os.PathLike[str], *, assumptions: bool = True) -> Scenario:
    """Read and check a scenario file; raises ScenarioError naming the file and the field.
    ``assumptions`` False: as ``check_scenario`` says, for the certificate to report them."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read scenario: {e.strerror}") from None
    try:
        sc = msgspec.toml.decode(data, type=Scenario)
    except msgspec.ValidationError as e:
        raise ScenarioError(f"{path}: {e}") from None
    except msgspec.DecodeError as e:
        raise ScenarioError(f"{path}: not valid TOML: {e}") from None
    check_scenario(sc, str(path), assumptions=assumptions)
    return sc


def scenario_dirs() -> list[Path]:
    """Where a bare scenario name is looked up: $FESWARM_SCENARIOS (``:``-separated), then
    the scenarios shipped with feswarm (package data of ``feswarm.scenarios``; in the
    repository that is deploy/scenarios)."""
    # Imported by name: the package is deploy/scenarios, laid out as feswarm.scenarios only
    # by the installation (a type checker over the source tree does not see it).
    shipped = importlib.import_module("feswarm.scenarios")
    if shipped.__file__ is None:
        raise ScenarioError("feswarm.scenarios is installed without its files: reinstall "
                            "feswarm")
    dirs = [Path(p) for p in os.environ.get("FESWARM_SCENARIOS", "").split(os.pathsep) if p]
    dirs.append(Path(shipped.__file__).resolve().parent)
    return dirs


def resolve_scenario(name_or_path: str) -> Path:
    """A path to an existing file, or the name of a shipped scenario (``formation``)."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    for d in scenario_dirs():
        cand = d / f"{name_or_path}.toml"
        if cand.is_file():
            return cand
    shipped = sorted(p.stem for d in scenario_dirs() for p in d.glob("*.toml"))
    raise ScenarioError(f"no scenario `{name_or_path}`: not a file, and not found in "
                        + ", ".join(str(d) for d in scenario_dirs())
                        + f" (known: {', '.join(shipped) or 'none'}; add folders to "
                        "$FESWARM_SCENARIOS)")


def with_overrides(sc: Scenario, *, controller: str | None = None, noise: float | None = None,
                   clock: str | None = None, duration: float | None = None,
                   dims: int | None = None, assumptions: bool = True) -> Scenario:
    """The scenario with the command-line overrides applied, re-validated through msgspec
    (``assumptions``: as ``check_scenario`` says)."""
    raw = msgspec.to_builtins(sc)
    if controller is not None:  # every vehicle, whatever the file says per vehicle
        raw["plant"]["controller"] = controller
        for v in raw["vehicles"]:
            v.pop("controller", None)
    if noise is not None:
        raw["plant"]["noise_std_m"] = noise
    if clock is not None:
        raw["clock"] = clock
    if duration is not None:
        raw["duration_s"] = duration
    if dims is not None:
        if sc.kind != "coverage":
            raise ScenarioError(f"command-line override: `--dims` applies to coverage "
                                f"scenarios, and `{sc.name}` is {sc.kind}")
        raw["coverage"]["dims"] = dims
    return scenario_from_builtins(raw, "command-line override", assumptions=assumptions)


def scenario_from_builtins(raw: dict[str, Any], where: str, *,
                           assumptions: bool = True) -> Scenario:
    """A scenario from plain dicts and lists (a decoded file), strictly validated and
    checked as a file is; errors name ``where`` and the field."""
    try:
        out = msgspec.convert(raw, type=Scenario)
    except msgspec.ValidationError as e:
        raise ScenarioError(f"{where}: {e}") from None
    check_scenario(out, where, assumptions=assumptions)
    return out
