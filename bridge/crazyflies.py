"""The vehicles a bridge flies: Crazyswarm2's ``crazyflies.yaml`` as it is, checked against the
scenario. Pure: ``parse_crazyflies`` takes the loaded document, ``load_crazyflies`` reads it.

Crazyswarm2's format (``crazyflie/config/crazyflies.yaml``, fileversion 3)::

    robots:
      cf231:                       # the robot's name; flies the scenario id it is mapped to
        enabled: true              # optional, default true
        uri: radio://0/80/2M/E7E7E7E7E7
        initial_position: [0.0, 0.0, 0.0]   # optional, on the ground [m]
        type: cf21                 # a key of robot_types (optional)
        firmware_params: {kalman: {pNAcc_xy: 1.0}}
    robot_types:
      cf21:
        battery: {voltage_warning: 3.8, voltage_critical: 3.7}
        firmware_params: {...}
        propellers: 2.1+           # feswarm's own key (also per robot): see below
    all:
      firmware_params: {stabilizer: {estimator: 2}}

A robot flies the scenario id it is mapped to (``names``: robot name -> id, from
``feswarm bridge --map cf231=f1``), else the id equal to its name. Firmware parameters merge
as in Crazyswarm2's server: ``all`` < ``robot_types.<type>`` < ``robots.<name>``. A type's
``battery.voltage_critical`` raises the pre-flight battery bound (never lowers it below
``--min-vbat``), ``voltage_warning`` is a warning at pre-flight, ``connection`` other than
``crazyflie`` marks robots the bridge cannot fly (Crazyswarm2's tracked-only objects). Every
other key is returned in ``ignored``, for the bridge to say so once at start-up.

``propellers`` (feswarm's key, on a robot type or a robot; default ``2.1+``): ``2.1+``,
``thrust-upgrade-kit`` or ``legacy``, the firmware build's propeller choice. The vehicle
cannot tell it, and rates mode reads its thrust through it (feswarm.bridge.platforms).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from feswarm.bridge.platforms import DEFAULT_PROPELLERS, PROPELLERS

from feswarm.kernel.scenario import Scenario, ScenarioError

_ID = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
_URI = re.compile(r"^(radio|udp|usb|debug)://\S+$")
_PARAM_PART = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,30}$")
#: The firmware's ``stabilizer.controller`` values (crazyflie-firmware controller.h).
CONTROLLERS = {0: "auto select (the PID)", 1: "PID", 2: "Mellinger", 3: "INDI",
               4: "Brescianini", 5: "Lee"}
#: Keys the bridge reads; everything else in the file is reported as ignored.
_TOP_USED = {"fileversion", "robots", "robot_types", "all"}
_ROBOT_USED = {"enabled", "uri", "initial_position", "type", "firmware_params", "propellers"}
_TYPE_USED = {"battery", "firmware_params", "connection", "propellers"}
_ALL_USED = {"firmware_params"}


@dataclass(frozen=True)
class Param:
    """One firmware parameter to set at connect, and the field it comes from."""

    value: int | float
    source: str  # e.g. "all.firmware_params"


@dataclass(frozen=True)
class Robot:
    id: str  # the scenario's vehicle id it flies
    uri: str
    initial_position: tuple[float, float, float] | None
    name: str = ""  # its name in crazyflies.yaml ("" when it is the id)
    type: str | None = None
    firmware_params: dict[str, Param] = field(default_factory=dict)  # "group.name" -> Param
    vbat_critical: float | None = None  # robot_types.<type>.battery
    vbat_warning: float | None = None
    #: A spare (``--spare``): connected, checked and kept on the ground until ``feswarm
    #: swap`` brings it into a slot; its ``id`` is then ``SPARE_ID`` of its name.
    spare: bool = False
    propellers: str = DEFAULT_PROPELLERS  # feswarm.bridge.platforms.PROPELLERS

    @property
    def label(self) -> str:
        """``f1`` or ``f1 (cf231)``: the id, and the robot's name when it differs."""
        if self.spare:
            return f"spare {self.name}"
        return self.id if not self.name or self.name == self.id else f"{self.id} ({self.name})"


def spare_id(name: str) -> str:
    """A spare's id until it takes a slot: never a scenario id (``:`` is not in one)."""
    return f"spare:{name}"


@dataclass(frozen=True)
class Crazyflies:
    robots: list[Robot]
    ignored: list[str]  # dotted paths of keys the bridge does not use
    notes: list[str]  # what the file changes that the operator should know (warnings)


def parse_map(specs: list[str] | None) -> dict[str, str]:
    """``["cf231=f1", ...]`` (``--map``) -> {robot name: scenario id}."""
    out: dict[str, str] = {}
    for spec in specs or []:
        name, sep, ident = spec.partition("=")
        name, ident = name.strip(), ident.strip()
        if not sep or not _ID.match(name) or not _ID.match(ident):
            raise ScenarioError(f"`--map {spec}`: expected ROBOT=ID, each 1-32 of [A-Za-z0-9_-]")
        if name in out:
            raise ScenarioError(f"`--map {spec}`: robot `{name}` is already mapped to "
                                f"`{out[name]}`")
        out[name] = ident
    return out


def _number(v, where: str) -> int | float:
    # PyYAML reads YAML 1.1, where `1e-3` (no dot, as in Crazyswarm2's sample) is a string.
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, (int, float)):
        return v
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            pass
    raise ScenarioError(f"{where}: expected a number, found {v!r}")


def _firmware_params(doc, where: str) -> dict[str, Param]:
    """Crazyswarm2's nested ``firmware_params: {group: {name: value}}``."""
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ScenarioError(f"{where}: expected a mapping of parameter groups")
    out = {}
    for group, names in doc.items():
        if not isinstance(group, str) or not _PARAM_PART.match(group):
            raise ScenarioError(f"{where}.{group}: not a parameter group name")
        if not isinstance(names, dict):
            raise ScenarioError(f"{where}.{group}: expected a mapping of parameter names")
        for name, v in names.items():
            if not isinstance(name, str) or not _PARAM_PART.match(name):
                raise ScenarioError(f"{where}.{group}.{name}: not a parameter name")
            out[f"{group}.{name}"] = Param(_number(v, f"{where}.{group}.{name}"), where)
    return out


def _ignored(doc: dict, used: set[str], where: str) -> list[str]:
    return [f"{where}{k}" for k in doc if k not in used]


@dataclass(frozen=True)
class _Type:
    params: dict[str, Param]
    flies: bool
    vbat_critical: float | None
    vbat_warning: float | None
    propellers: str | None


def _propellers(doc: dict, where: str) -> str | None:
    v = doc.get("propellers")
    if v is None:
        return None
    if not isinstance(v, str) or v not in PROPELLERS:
        raise ScenarioError(f"{where}.propellers: {v!r} is not one of {sorted(PROPELLERS)}")
    return v


def _robot_type(name, doc, ignored: list[str]) -> _Type:
    where = f"`robot_types.{name}`"
    if not isinstance(doc, dict):
        raise ScenarioError(f"{where}: expected a mapping")
    ignored += _ignored(doc, _TYPE_USED, f"robot_types.{name}.")
    connection = doc.get("connection", "crazyflie")
    if not isinstance(connection, str):
        raise ScenarioError(f"{where}.connection: expected a string such as crazyflie")
    battery = doc.get("battery", {})
    if not isinstance(battery, dict):
        raise ScenarioError(f"{where}.battery: expected a mapping")
    ignored += _ignored(battery, {"voltage_warning", "voltage_critical"},
                        f"robot_types.{name}.battery.")
    volts = {}
    for k in ("voltage_warning", "voltage_critical"):
        if k in battery:
            v = _number(battery[k], f"{where}.battery.{k}")
            if not 2.5 <= v <= 5.0:
                raise ScenarioError(f"{where}.battery.{k}: {v} V is not in [2.5, 5] V "
                                    "(a single-cell LiPo)")
            volts[k] = float(v)
    if volts.get("voltage_critical", 0.0) > volts.get("voltage_warning", 5.0):
        raise ScenarioError(f"{where}.battery.voltage_critical: above voltage_warning")
    return _Type(_firmware_params(doc.get("firmware_params"), f"robot_types.{name}"
                                  ".firmware_params"),
                 connection == "crazyflie", volts.get("voltage_critical"),
                 volts.get("voltage_warning"), _propellers(doc, where))


def parse_crazyflies(doc, sc: Scenario, names: dict[str, str] | None = None,
                     src: str = "crazyflies.yaml", spares: list[str] | None = None
                     ) -> Crazyflies:
    """The enabled robots of a loaded ``crazyflies.yaml`` that fly the scenario, each with
    the scenario id it flies (``names``, else its own name), its merged firmware parameters
    and battery bounds, then the ``spares`` (robot names: kept on the ground for ``feswarm
    swap``); the keys left unused; errors name the field."""
    names = dict(names or {})
    spares = list(spares or [])
    for name in spares:
        if name in names:
            raise ScenarioError(f"`--spare {name}`: robot `{name}` is mapped to "
                                f"`{names[name]}` (`--map`): a spare flies no id of its own")
        if spares.count(name) > 1:
            raise ScenarioError(f"`--spare {name}`: named twice")
    if not isinstance(doc, dict):
        raise ScenarioError(f"{src}: expected a mapping with `robots` at the top level")
    robots = doc.get("robots")
    if not isinstance(robots, dict) or not robots:
        raise ScenarioError(f"{src}: `robots`: expected a mapping of robot names")
    ignored = _ignored(doc, _TOP_USED, "")
    notes: list[str] = []
    if "fileversion" in doc and not isinstance(doc["fileversion"], int):
        raise ScenarioError(f"{src}: `fileversion`: expected an integer")
    everyone = doc.get("all") or {}
    if not isinstance(everyone, dict):
        raise ScenarioError(f"{src}: `all`: expected a mapping")
    ignored += _ignored(everyone, _ALL_USED, "all.")
    all_params = _firmware_params(everyone.get("firmware_params"), "all.firmware_params")
    types_doc = doc.get("robot_types") or {}
    if not isinstance(types_doc, dict):
        raise ScenarioError(f"{src}: `robot_types`: expected a mapping of type names")
    try:
        types = {t: _robot_type(t, d, ignored) for t, d in types_doc.items()}
        for name in spares:
            if name not in robots:
                raise ScenarioError(f"`--spare {name}`: no robot `{name}` in `robots` "
                                    f"(robots: {list(robots)})")
            if not isinstance(robots[name], dict) or robots[name].get("enabled",
                                                                        True) is False:
                raise ScenarioError(f"`--spare {name}`: robot `{name}` is not enabled")
        for name in names:
            if name not in robots:
                raise ScenarioError(f"`--map {name}={names[name]}`: no robot `{name}` in "
                                    f"`robots` (robots: {list(robots)})")
            if names[name] not in sc.ids:
                raise ScenarioError(f"`--map {name}={names[name]}`: no vehicle "
                                    f"`{names[name]}` in scenario `{sc.name}` (ids: {sc.ids})")
        out: list[Robot] = []
        uris: dict[str, str] = {}
        flown_by: dict[str, str] = {}  # scenario id -> robot name
        for name, r in robots.items():
            where = f"`robots.{name}`"
            if not isinstance(r, dict):
                raise ScenarioError(f"{where}: expected a mapping")
            if not isinstance(name, str) or not _ID.match(name):
                raise ScenarioError(f"{where}: a name must be 1-32 of [A-Za-z0-9_-]")
            enabled = r.get("enabled", True)
            if not isinstance(enabled, bool):
                raise ScenarioError(f"{where}.enabled: expected true or false")
            if not enabled:
                continue
            ignored += _ignored(r, _ROBOT_USED, f"robots.{name}.")
            kind = r.get("type")
            if kind is not None and kind not in types:
                raise ScenarioError(f"{where}.type: no robot type `{kind}` in `robot_types` "
                                    f"(types: {list(types)})")
            t = types.get(kind)
            if t is not None and not t.flies:
                notes.append(f"robots.{name}: not flown: its type `{kind}` has connection "
                             f"`{types_doc[kind]['connection']}` (not a Crazyflie)")
                continue
            ident = spare_id(name) if name in spares else names.get(name, name)
            if ident not in sc.ids and name not in spares:
                raise ScenarioError(f"{where}: no vehicle `{name}` in scenario `{sc.name}` "
                                    f"(ids: {sc.ids}); fly it as one with "
                                    f"`--map {name}=ID`")
            if ident in flown_by:
                raise ScenarioError(f"{where}: flies `{ident}`, as does robot "
                                    f"`{flown_by[ident]}` (two robots mapped to one id)")
            flown_by[ident] = name
            uri = r.get("uri")
            if not isinstance(uri, str) or not _URI.match(uri):
                raise ScenarioError(f"{where}.uri: expected radio://..., udp://... or "
                                    f"usb://..., found {uri!r}")
            if uri in uris:
                raise ScenarioError(f"{where}.uri: {uri} is also robot `{uris[uri]}`'s")
            uris[uri] = name
            pos = r.get("initial_position")
            if pos is not None:
                if (not isinstance(pos, list) or len(pos) != 3
                        or not all(isinstance(c, (int, float)) for c in pos)):
                    raise ScenarioError(f"{where}.initial_position: expected [x, y, z] in "
                                        "metres")
                pos = tuple(float(c) for c in pos)
            params = {**all_params, **(t.params if t else {}),
                      **_firmware_params(r.get("firmware_params"),
                                         f"robots.{name}.firmware_params")}
            ctl = params.get("stabilizer.controller")
            if ctl is not None and int(ctl.value) not in (0, 1):
                notes.append(f"robots.{name}: {ctl.source} sets stabilizer.controller = "
                             f"{ctl.value:g} ({CONTROLLERS.get(int(ctl.value), 'unknown')}): "
                             "the firmware then flies with that controller, not its PID")
            props = (_propellers(r, where) or (t.propellers if t else None)
                     or DEFAULT_PROPELLERS)
            out.append(Robot(ident, uri, pos, name, kind, params,
                             t.vbat_critical if t else None, t.vbat_warning if t else None,
                             spare=name in spares, propellers=props))
    except ScenarioError as e:
        raise ScenarioError(f"{src}: {e}") from None
    if not any(not r.spare for r in out):
        raise ScenarioError(f"{src}: `robots`: no enabled robot")
    return Crazyflies(out, ignored, notes)


def read_crazyflies(path: str | Path, sc: Scenario, names: dict[str, str] | None = None,
                    spares: list[str] | None = None) -> Crazyflies:
    """``parse_crazyflies`` of the file at ``path``."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise ScenarioError(f"{path}: not valid YAML: {e}") from None
    return parse_crazyflies(doc, sc, names, str(path), spares)


def load_crazyflies(path: str | Path, sc: Scenario,
                    names: dict[str, str] | None = None) -> list[Robot]:
    """The enabled robots of ``path`` that fly the scenario; errors name the field."""
    return read_crazyflies(path, sc, names).robots
