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
from typing import TypeVar

import msgspec
import yaml
from feswarm.bridge.platforms import DEFAULT_PROPELLERS, PROPELLERS

from feswarm.kernel.scenario import Scenario, ScenarioError

_ID = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
_URI = re.compile(r"^(radio|udp|usb|debug)://\S+$")
_T = TypeVar("_T")
_PARAM_PART = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,30}$")
#: The firmware's ``stabilizer.controller`` values (crazyflie-firmware controller.h).
CONTROLLERS = {0: "auto select (the PID)", 1: "PID", 2: "Mellinger", 3: "INDI",
               4: "Brescianini", 5: "Lee"}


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


def _firmware_params(doc: dict | None, where: str) -> dict[str, Param]:
    """Crazyswarm2's nested ``firmware_params: {group: {name: value}}`` (decoded as a
    mapping; its names and values checked here, each error naming its group and name)."""
    out: dict[str, Param] = {}
    for group, names in (doc or {}).items():
        if not isinstance(group, str) or not _PARAM_PART.match(group):
            raise ScenarioError(f"{where}.{group}: not a parameter group name")
        if not isinstance(names, dict):
            raise ScenarioError(f"{where}.{group}: expected a mapping of parameter names")
        for name, v in names.items():
            if not isinstance(name, str) or not _PARAM_PART.match(name):
                raise ScenarioError(f"{where}.{group}.{name}: not a parameter name")
            out[f"{group}.{name}"] = Param(_number(v, f"{where}.{group}.{name}"), where)
    return out


# -- the file's documents: the Structs are the schema (types checked by msgspec) -------------
class _Doc(msgspec.Struct, kw_only=True):
    """A part of crazyflies.yaml. Unknown keys are not errors (Crazyswarm2 has many the
    bridge does not read): ``_ignored`` lists them."""


class BatteryDoc(_Doc):
    voltage_warning: float | None = None  # V
    voltage_critical: float | None = None


class RobotTypeDoc(_Doc):
    connection: str = "crazyflie"
    battery: BatteryDoc = msgspec.field(default_factory=BatteryDoc)
    firmware_params: dict | None = None
    propellers: str | None = None


class RobotDoc(_Doc):
    enabled: bool = True
    uri: str | None = None
    initial_position: tuple[float, float, float] | None = None  # on the ground [m]
    type: str | None = None
    firmware_params: dict | None = None
    propellers: str | None = None


class AllDoc(_Doc):
    firmware_params: dict | None = None


class CrazyfliesDoc(_Doc):
    # Each robot and type decoded on its own (``_Reading.robot``, ``_robot_type``), so that
    # an error names it: msgspec's path says ``[...]`` for a mapping's key.
    robots: dict[str, object]
    fileversion: int | None = None
    robot_types: dict[str, object] | None = None
    everyone: AllDoc | None = msgspec.field(default=None, name="all")


def _decode(doc: object, cls: type[_T], where: str) -> _T:
    """``doc`` as a ``cls``; a ScenarioError naming the field (``where`` and msgspec's path
    below it, e.g. `robots.cf231`.initial_position) and what was wrong."""
    try:
        return msgspec.convert(doc, cls, strict=False)  # strict=False: YAML 1.1's "1e-3"
    except msgspec.ValidationError as e:
        what, _, at = str(e).partition(" - at ")
        at = at.strip("`").replace("`$", "`" + where).replace("$", "")
        field = f"`{where}`{at}" if where else f"`{at.lstrip('.')}`"
        raise ScenarioError(f"{field}: {what[:1].lower()}{what[1:]}") from None


def _ignored(doc: dict, cls: type[msgspec.Struct], where: str) -> list[str]:
    used = {f.encode_name for f in msgspec.structs.fields(cls)}
    return [f"{where}{k}" for k in doc if k not in used]


@dataclass(frozen=True)
class _Type:
    params: dict[str, Param]
    flies: bool
    connection: str
    vbat_critical: float | None
    vbat_warning: float | None
    propellers: str | None


def _propellers(v: str | None, where: str) -> str | None:
    if v is not None and v not in PROPELLERS:
        raise ScenarioError(f"{where}.propellers: {v!r} is not one of {sorted(PROPELLERS)}")
    return v


def _robot_type(name: str, raw: object, ignored: list[str]) -> _Type:
    where = f"`robot_types.{name}`"
    doc = _decode(raw, RobotTypeDoc, f"robot_types.{name}")
    assert isinstance(raw, dict)  # decoded as a mapping
    ignored += _ignored(raw, RobotTypeDoc, f"robot_types.{name}.")
    if isinstance(raw.get("battery"), dict):
        ignored += _ignored(raw["battery"], BatteryDoc, f"robot_types.{name}.battery.")
    b = doc.battery
    for k, v in (("voltage_warning", b.voltage_warning), ("voltage_critical", b.voltage_critical)):
        if v is not None and not 2.5 <= v <= 5.0:
            raise ScenarioError(f"{where}.battery.{k}: {v:g} V is not in [2.5, 5] V "
                                "(a single-cell LiPo)")
    if (b.voltage_critical or 0.0) > (b.voltage_warning or 5.0):
        raise ScenarioError(f"{where}.battery.voltage_critical: above voltage_warning")
    return _Type(_firmware_params(doc.firmware_params, f"robot_types.{name}.firmware_params"),
                 doc.connection == "crazyflie", doc.connection, b.voltage_critical,
                 b.voltage_warning, _propellers(doc.propellers, where))


def _check_flags(names: dict[str, str], spares: list[str]) -> None:
    """``--spare`` against ``--map``, before the file is read."""
    for name in spares:
        if name in names:
            raise ScenarioError(f"`--spare {name}`: robot `{name}` is mapped to "
                                f"`{names[name]}` (`--map`): a spare flies no id of its own")
        if spares.count(name) > 1:
            raise ScenarioError(f"`--spare {name}`: named twice")


def _check_names(robots: dict[str, object], names: dict[str, str], spares: list[str],
                 sc: Scenario) -> None:
    """Every ``--spare`` and ``--map`` robot is in the file (and enabled), every mapped id
    in the scenario."""
    for name in spares:
        if name not in robots:
            raise ScenarioError(f"`--spare {name}`: no robot `{name}` in `robots` "
                                f"(robots: {list(robots)})")
        r = robots[name]
        if not isinstance(r, dict) or r.get("enabled", True) is False:
            raise ScenarioError(f"`--spare {name}`: robot `{name}` is not enabled")
    for name, ident in names.items():
        if name not in robots:
            raise ScenarioError(f"`--map {name}={ident}`: no robot `{name}` in `robots` "
                                f"(robots: {list(robots)})")
        if ident not in sc.ids:
            raise ScenarioError(f"`--map {name}={ident}`: no vehicle `{ident}` in scenario "
                                f"`{sc.name}` (ids: {sc.ids})")


class _Reading:
    """One pass over the file's robots: what each flies, and what the file says besides."""

    def __init__(self, sc: Scenario, names: dict[str, str], spares: list[str],
                 types: dict[str, _Type], all_params: dict[str, Param]) -> None:
        self.sc, self.names, self.spares = sc, names, spares
        self.types, self.all_params = types, all_params
        self.uris: dict[str, str] = {}  # URI -> robot name
        self.flown_by: dict[str, str] = {}  # scenario id -> robot name
        self.ignored: list[str] = []
        self.notes: list[str] = []

    def robot(self, name: str, raw: object) -> Robot | None:
        """Robot ``name`` of the file, or None (disabled, or not a Crazyflie)."""
        where = f"`robots.{name}`"
        if not _ID.match(name):
            raise ScenarioError(f"{where}: a name must be 1-32 of [A-Za-z0-9_-]")
        r = _decode(raw, RobotDoc, f"robots.{name}")
        if not r.enabled:
            return None
        assert isinstance(raw, dict)  # decoded as a mapping
        self.ignored += _ignored(raw, RobotDoc, f"robots.{name}.")
        if r.type is not None and r.type not in self.types:
            raise ScenarioError(f"{where}.type: no robot type `{r.type}` in `robot_types` "
                                f"(types: {list(self.types)})")
        t = self.types.get(r.type) if r.type is not None else None
        if t is not None and not t.flies:
            self.notes.append(f"robots.{name}: not flown: its type `{r.type}` has connection "
                              f"`{t.connection}` (not a Crazyflie)")
            return None
        spare = name in self.spares
        ident = spare_id(name) if spare else self.names.get(name, name)
        self.claim(name, ident, spare, r.uri)
        params = {**self.all_params, **(t.params if t else {}),
                  **_firmware_params(r.firmware_params, f"robots.{name}.firmware_params")}
        ctl = params.get("stabilizer.controller")
        if ctl is not None and int(ctl.value) not in (0, 1):
            self.notes.append(f"robots.{name}: {ctl.source} sets stabilizer.controller = "
                              f"{ctl.value:g} ({CONTROLLERS.get(int(ctl.value), 'unknown')}): "
                              "the firmware then flies with that controller, not its PID")
        props = (_propellers(r.propellers, where) or (t.propellers if t else None)
                 or DEFAULT_PROPELLERS)
        assert r.uri is not None  # claimed
        return Robot(ident, r.uri, r.initial_position, name, r.type, params,
                     t.vbat_critical if t else None, t.vbat_warning if t else None,
                     spare=spare, propellers=props)

    def claim(self, name: str, ident: str, spare: bool, uri: str | None) -> None:
        """Robot ``name`` flies ``ident`` on ``uri``: each id and URI one robot's."""
        where = f"`robots.{name}`"
        if ident not in self.sc.ids and not spare:
            raise ScenarioError(f"{where}: no vehicle `{name}` in scenario `{self.sc.name}` "
                                f"(ids: {self.sc.ids}); fly it as one with `--map {name}=ID`")
        if ident in self.flown_by:
            raise ScenarioError(f"{where}: flies `{ident}`, as does robot "
                                f"`{self.flown_by[ident]}` (two robots mapped to one id)")
        self.flown_by[ident] = name
        if uri is None or not _URI.match(uri):
            raise ScenarioError(f"{where}.uri: expected radio://..., udp://... or "
                                f"usb://..., found {uri!r}")
        if uri in self.uris:
            raise ScenarioError(f"{where}.uri: {uri} is also robot `{self.uris[uri]}`'s")
        self.uris[uri] = name


def parse_crazyflies(doc, sc: Scenario, names: dict[str, str] | None = None,
                     src: str = "crazyflies.yaml", spares: list[str] | None = None
                     ) -> Crazyflies:
    """The enabled robots of a loaded ``crazyflies.yaml`` that fly the scenario, each with
    the scenario id it flies (``names``, else its own name), its merged firmware parameters
    and battery bounds, then the ``spares`` (robot names: kept on the ground for ``feswarm
    swap``); the keys left unused; errors name the field."""
    names, spares = dict(names or {}), list(spares or [])
    _check_flags(names, spares)
    if not isinstance(doc, dict):
        raise ScenarioError(f"{src}: expected a mapping with `robots` at the top level")
    if not isinstance(doc.get("robots"), dict) or not doc["robots"]:
        raise ScenarioError(f"{src}: `robots`: expected a mapping of robot names")
    try:
        f = _decode(doc, CrazyfliesDoc, "")
        ignored = _ignored(doc, CrazyfliesDoc, "")
        everyone = f.everyone or AllDoc()
        if isinstance(doc.get("all"), dict):
            ignored += _ignored(doc["all"], AllDoc, "all.")
        all_params = _firmware_params(everyone.firmware_params, "all.firmware_params")
        types = {t: _robot_type(t, d, ignored) for t, d in (f.robot_types or {}).items()}
        _check_names(f.robots, names, spares, sc)
        reading = _Reading(sc, names, spares, types, all_params)
        out = [r for r in (reading.robot(n, d) for n, d in f.robots.items()) if r is not None]
    except ScenarioError as e:
        raise ScenarioError(f"{src}: {e}") from None
    if not any(not r.spare for r in out):
        raise ScenarioError(f"{src}: `robots`: no enabled robot")
    return Crazyflies(out, ignored + reading.ignored, reading.notes)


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
