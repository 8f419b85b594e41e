"""The vehicles a bridge flies: Crazyswarm2's ``crazyflies.yaml``, checked against the scenario.

Accepted format (Crazyswarm2's; other keys, such as ``robot_types`` and ``all``, are ignored)::

    robots:
      f1:                          # the name is the scenario's vehicle id
        enabled: true              # optional, default true
        uri: radio://0/80/2M/E7E7E7E701
        initial_position: [-1.0, 0.0, 0.0]   # optional, on the ground [m]
        type: cf21                 # optional, ignored
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import yaml

from feswarm.kernel.scenario import Scenario, ScenarioError

_ID = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
_URI = re.compile(r"^(radio|udp|usb|debug)://\S+$")


@dataclass(frozen=True)
class Robot:
    id: str
    uri: str
    initial_position: tuple[float, float, float] | None


def load_crazyflies(path: str | Path, sc: Scenario) -> list[Robot]:
    """The enabled robots of ``path`` that the scenario knows; errors name the field."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise ScenarioError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(doc, dict):
        raise ScenarioError(f"{path}: expected a mapping with `robots` at the top level")
    robots = doc.get("robots")
    if not isinstance(robots, dict) or not robots:
        raise ScenarioError(f"{path}: `robots`: expected a mapping of robot names")
    out = []
    uris: dict[str, str] = {}
    for name, r in robots.items():
        where = f"{path}: `robots.{name}`"
        if not isinstance(r, dict):
            raise ScenarioError(f"{where}: expected a mapping")
        if not isinstance(name, str) or not _ID.match(name):
            raise ScenarioError(f"{where}: a name must be 1-32 of [A-Za-z0-9_-]")
        enabled = r.get("enabled", True)
        if not isinstance(enabled, bool):
            raise ScenarioError(f"{where}.enabled: expected true or false")
        if not enabled:
            continue
        if name not in sc.ids:
            raise ScenarioError(f"{where}: no vehicle `{name}` in scenario `{sc.name}` "
                                f"(ids: {sc.ids})")
        uri = r.get("uri")
        if not isinstance(uri, str) or not _URI.match(uri):
            raise ScenarioError(f"{where}.uri: expected radio://..., udp://... or usb://...,"
                                f" found {uri!r}")
        if uri in uris:
            raise ScenarioError(f"{where}.uri: {uri} is also robot `{uris[uri]}`'s")
        uris[uri] = name
        pos = r.get("initial_position")
        if pos is not None:
            if (not isinstance(pos, list) or len(pos) != 3
                    or not all(isinstance(c, (int, float)) for c in pos)):
                raise ScenarioError(f"{where}.initial_position: expected [x, y, z] in metres")
            pos = tuple(float(c) for c in pos)
        out.append(Robot(name, uri, pos))
    if not out:
        raise ScenarioError(f"{path}: `robots`: no enabled robot")
    return out
