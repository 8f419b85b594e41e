"""The results contract: what a run leaves in its folder, as msgspec Structs.

``summary.json`` is a ``Summary``; the monitor writes it with ``write_summary`` and every
reader (``feswarm run``, ``feswarm compare``, the benchmarks, the tests) reads it back with
``read_summary``, by attribute. A process' status counters travel on the wire as the flat
``wire.Status.counters`` (``dict[str, int]``); ``HostCounters`` (plant, bridge) and
``AgentCounters`` are their typed form, built by the producers (``to_wire``) and restored by
the monitor (``process_status``). ``timeseries.csv`` has one column spec per kind of run
(``formation_columns``, ``coverage_columns``), used by the writer and by every reader.

Evolution (msgspec's rules): a new field gets a default; a field never changes its type; a
change that breaks a reader bumps ``SCHEMA_VERSION``.
"""

from __future__ import annotations

import csv
import datetime
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Literal

import msgspec
import numpy as np

from feswarm.kernel.certificate import Certificate
from feswarm.kernel.counters import (  # noqa: F401  (re-exported)
    VEHICLE_FIELDS,
    VEHICLE_PREFIX,
    AgentCounters,
    Count,
    Counters,
    HostCounters,
    VehicleLink,
)
from feswarm.kernel.wire import Cause, Mode

#: 1: the first typed summary (the measure in ``formation`` or ``coverage``, the counters
#: typed per role, ``interrupted``). 2: the monitor's own wall time moved to
#: ``monitor.json`` (``MonitorReport``): a lockstep run's summary depends on the run alone,
#: so a replay of its recording (``feswarm replay``) evaluates to the same bytes.
SCHEMA_VERSION = 2


def vehicle_key(uav: str, name: str) -> str:
    """The flat counter name of ``uav``'s ``name`` (a key of VEHICLE_FIELDS)."""
    return f"{VEHICLE_PREFIX}{uav}.{name}"


def vehicle_links(counters: Mapping[str, int]) -> dict[str, VehicleLink]:
    """The ``vehicle.<id>.<name>`` counters, typed per vehicle (unknown names ignored)."""
    fields: dict[str, dict[str, float]] = {}
    for k, v in counters.items():
        if not k.startswith(VEHICLE_PREFIX):
            continue
        uav, _, name = k[len(VEHICLE_PREFIX):].rpartition(".")
        if uav and name in VEHICLE_FIELDS:
            field, scale = VEHICLE_FIELDS[name]
            fields.setdefault(uav, {})[field] = v / scale if scale != 1 else v
    return {uav: msgspec.convert(f, VehicleLink) for uav, f in sorted(fields.items())}


class ProcessStatus(msgspec.Struct, kw_only=True, omit_defaults=True):
    """A process' last status as the monitor saw it. ``host`` (plant, bridge) or ``agent``
    holds the typed counters; ``rejects`` the rejections by kind; ``unknown`` any counter
    not declared here (a producer ahead of this contract), kept rather than lost."""

    role: str
    state: str
    rejected: int  # messages it rejected, of every kind
    host: HostCounters | None = None
    agent: AgentCounters | None = None
    rejects: dict[str, int] = {}
    unknown: dict[str, int] = {}
    #: Bridge: each vehicle's radio budget (``VehicleLink``), from its ``vehicle.*`` counters.
    vehicles: dict[str, VehicleLink] = {}


COUNTERS_OF_ROLE: dict[str, type[Counters]] = {
    "plant": HostCounters, "bridge": HostCounters, "agent": AgentCounters}


def is_reject_kind(name: str) -> bool:
    """``wire.Rejects`` kinds read ``"<message type>: <error class>"``; counter names are
    identifiers."""
    return ": " in name


def process_status(role: str, state: str, rejected: int,
                   counters: Mapping[str, int]) -> ProcessStatus:
    """The typed form of a ``wire.Status``' role, state, rejected and counters."""
    rejects = {k: v for k, v in counters.items() if is_reject_kind(k)}
    rest = {k: v for k, v in counters.items()
            if not is_reject_kind(k) and not k.startswith(VEHICLE_PREFIX)}
    cls = COUNTERS_OF_ROLE.get(role)
    fields = set(cls.__struct_fields__) if cls is not None else set()
    typed = msgspec.convert({k: v for k, v in rest.items() if k in fields}, cls) if cls else None
    return ProcessStatus(
        role=role, state=state, rejected=rejected,
        host=typed if isinstance(typed, HostCounters) else None,
        agent=typed if isinstance(typed, AgentCounters) else None,
        rejects=rejects, unknown={k: v for k, v in rest.items() if k not in fields},
        vehicles=vehicle_links(counters))


class Region(msgspec.Struct):
    lo: list[float]
    hi: list[float]


class FinalPosition(msgspec.Struct):
    id: str
    role: str
    controller: str  # the local controller that flew it
    pos: list[float]


class SafetyEvent(msgspec.Struct):
    """A ``wire.UavStatus``: a safety action on one vehicle, by a plant or bridge."""

    t_s: float
    uav: str
    mode: Mode
    reason: str
    by: str
    cause: Cause = Cause.OTHER  # what a reader decides on; ``reason`` is for people


class Report(msgspec.Struct):
    """A ``wire.Status`` note: something a process had to tell."""

    t_s: float
    sender: str = msgspec.field(name="from")  # "<role>/<id>"
    note: str = ""


class FaultEvent(msgspec.Struct, kw_only=True):
    """A scripted fault (feswarm.tools.faults) as its applier last said it (``wire.Fault``),
    and what the monitor saw of its target."""

    index: int  # its place in the run's list of faults
    kind: str  # kill, pause, drop, delay, cut
    spec: str  # as scripted, in --fault syntax
    target: str = ""  # the agent ("*": every agent; "": the router)
    key: str = ""  # drop, delay: the key pattern
    by: str = ""  # the applier: "run" (feswarm run) or "fault-relay-<agent>"
    at_s: float | None = None  # the run's clock when it was applied
    until_s: float | None = None  # ... when it ended (null: not before the run's end)
    applied_wall_s: float | None = None  # the applier's Unix time then
    ended_wall_s: float | None = None
    seen: int = 0  # drop, delay: messages on the key while it was on
    affected: int = 0  # drop: dropped; delay: delayed
    held_mean_ms: float | None = None  # delay: the delays applied
    held_max_ms: float | None = None
    #: kill, pause: the target's first liveliness loss after the fault, on the run's clock
    #: (dated as ``agent_events`` are: the newest frame taken then); how long after the
    #: applier's time the monitor saw it is in ``monitor.json`` (wall clock).
    token_lost_at_s: float | None = None
    note: str = ""


class FollowerMeasure(msgspec.Struct):
    final_error_m: float
    settle_time_s: float | None
    peak_error_while_masters_move_m: float | None
    peak_tracking_error_m: float | None  # second half of the masters' motion


class FormationMeasure(msgspec.Struct, kw_only=True):
    """The formation's measure (Sec. 5.2), worst follower; see monitor.evaluation."""

    followers: list[str]
    final_error_m: float
    max_error_after_settle_m: float | None
    settle_time_s: float | None  # after t_max; None: not within 1 cm at the end
    per_follower: dict[str, FollowerMeasure]


class Density(msgspec.Struct):
    weights: list[float]
    means: list[list[float]]
    covs: list[list[list[float]]]
    uniform: float


class AgentMeasure(msgspec.Struct):
    """None where the agent was lost before the end (``lost_at_s``)."""

    final_error_m: float | None
    settle_time_s: float | None
    final_centroid_gap_m: float | None
    lost_at_s: float | None


class CoverageMeasure(msgspec.Struct, kw_only=True):
    """The coverage measure (Sec. 5.4) over the agents alive at the end; see
    monitor.coverage_eval. Also the neighbour traffic each agent received."""

    dims: int
    final_error_m: float
    max_error_after_settle_m: float | None
    settle_time_s: float | None
    final_cost: float  # H(y) (4.7) at the last evaluated sample
    centroid_gap_m: float
    agents_alive_at_end: list[str]
    final_density: Density
    per_agent: dict[str, AgentMeasure]
    inbound_pose_msgs_per_agent_per_s: float | None
    inbound_pose_msgs_per_s_by_agent: dict[str, float]
    all_to_all_pose_msgs_per_agent_per_s: float


class Summary(msgspec.Struct, kw_only=True):
    """``summary.json``. ``evaluated``: the measure was computed (then ``formation`` or
    ``coverage`` holds it, after ``kind``); ``interrupted``: the run did not reach its end
    (Ctrl-C, SIGTERM, or the plant or bridge gone), whatever was recorded is here."""

    schema_version: int = SCHEMA_VERSION
    scenario: str
    kind: Literal["formation", "coverage"]
    controller: str
    clock: str
    duration_s: float
    t_max_s: float
    evaluated: bool
    interrupted: bool
    missing_vehicles: list[str] = []  # vehicles of which no pose was recorded
    samples: int  # poses recorded (evaluated: ticks with every vehicle's pose)
    rejected_messages: int  # by the monitor and every process
    region: Region
    final_positions: list[FinalPosition]
    mpc_fallbacks: int
    safety_events: list[SafetyEvent]
    reports: list[Report]
    noise_std_m: float
    inner_loop: str
    processes: dict[str, ProcessStatus]
    formation: FormationMeasure | None = None
    coverage: CoverageMeasure | None = None
    #: The static pre-flight certificate of the scenario (`feswarm check --static`): the
    #: game's checks, and the simulated plant's when a plant flew the run.
    certificate: Certificate | None = None
    #: The scripted faults of the run (``feswarm run --fault``, ``[[faults]]``), as applied.
    faults: list[FaultEvent] = []


class MonitorReport(msgspec.Struct, kw_only=True):
    """``monitor.json``: how the monitor itself fared, beside the run's results: what
    depends on the machine that evaluated the run, not on the run."""

    wall_s: float  # from its start to the summary's writing
    #: What the hosts' history brought that the subscriptions had missed (feswarm.host.history).
    frames_from_history: int = 0
    events_from_history: int = 0
    #: By fault index: how long after its applier applied a kill or pause the monitor saw
    #: the target's token go [ms; the applier's and the monitor's wall clocks].
    fault_detection_ms: dict[str, float] = {}


def write_monitor_report(path: Path, report: MonitorReport) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(msgspec.json.format(msgspec.json.encode(report), indent=2) + b"\n")
    os.replace(tmp, path)


class SchemaError(ValueError):
    """A results file this version of feswarm cannot read."""


_summary_decoder = msgspec.json.Decoder(Summary)


class _Versioned(msgspec.Struct):
    schema_version: int | None = None


#: Reads the version alone (msgspec skips every other field) before the typed decode.
_version_decoder = msgspec.json.Decoder(_Versioned)


def write_summary(path: Path, summary: Summary) -> None:
    """Written whole or not at all: the monitor rewrites it while the run goes on, and a
    reader, or a monitor killed in the middle, never sees half of one."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(msgspec.json.format(msgspec.json.encode(summary), indent=2) + b"\n")
    os.replace(tmp, path)


def read_summary(path: Path) -> Summary:
    """``summary.json`` of a run folder (or the file itself)."""
    path = Path(path)
    if path.is_dir():
        path = path / "summary.json"
    raw = path.read_bytes()
    try:
        version = _version_decoder.decode(raw).schema_version
    except msgspec.ValidationError:  # not even a number: not a summary of this feswarm
        version = "unreadable"
    if version != SCHEMA_VERSION:
        raise SchemaError(f"{path}: schema_version {version!r}, this feswarm reads "
                          f"{SCHEMA_VERSION}")
    try:
        return _summary_decoder.decode(raw)
    except msgspec.ValidationError as e:
        raise SchemaError(f"{path}: {e}") from None


# --- timeseries.csv -----------------------------------------------------------------------

class Column(msgspec.Struct, frozen=True):
    """One CSV column: its name (unit last) and the format spec of its values."""

    name: str
    #: "d": an integer; ".6f": positions and times to the micrometre and microsecond; ".6e":
    #: errors to 7 significant digits (a log-scale figure read from the file resolves an
    #: error of 1e-9 m); ".8g": the cost
    fmt: str


class ColumnSpec(msgspec.Struct, frozen=True):
    columns: tuple[Column, ...]

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.columns]

    def format_row(self, values: Sequence[float]) -> list[str]:
        return [format(int(v) if c.fmt == "d" else v, c.fmt)
                for c, v in zip(self.columns, values, strict=True)]

    def write(self, path: Path, rows: Iterable[Sequence[float]]) -> None:
        # csv's default "\r\n" line ends: files stay byte-identical to earlier runs.
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.names)
            for row in rows:
                w.writerow(self.format_row(row))

    def read(self, path: Path, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """The columns ``names`` (default: all) of a CSV written by this spec, by name; the
        header must be this spec's."""
        with open(path, newline="") as fh:
            header = next(csv.reader(fh))
        if header != self.names:
            extra = sorted(set(header) - set(self.names))
            missing = sorted(set(self.names) - set(header))
            raise SchemaError(f"{path}: columns differ from the spec (extra {extra}, missing "
                              f"{missing})")
        wanted = list(names) if names is not None else self.names
        idx = [self.names.index(n) for n in wanted]
        data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=idx, ndmin=2)
        return {n: data[:, k] for k, n in enumerate(wanted)}


AXES = "xyz"
TICK, TIME = Column("tick", "d"), Column("t_s", ".6f")


def pos_column(uav: str, axis: str) -> str:
    return f"{uav}_{axis}_m"


def opt_column(follower: str, axis: str) -> str:
    return f"{follower}_opt_{axis}_m"


def truth_column(uav: str, axis: str) -> str:
    return f"{uav}_truth_{axis}_m"


def error_column(uav: str) -> str:
    return f"{uav}_error_m"


def gap_column(uav: str) -> str:
    return f"{uav}_centroid_gap_m"


def _m(names: Iterable[str]) -> list[Column]:
    return [Column(n, ".6f") for n in names]


def _e(names: Iterable[str]) -> list[Column]:
    return [Column(n, ".6e") for n in names]


def formation_columns(ids: Sequence[str], followers: Sequence[str]) -> ColumnSpec:
    """Per recorded tick: every vehicle's position y, each follower's optimum h (4.6) and
    tracking error ||y_i - h_i||."""
    return ColumnSpec((TICK, TIME, *_m(pos_column(v, a) for v in ids for a in AXES),
                       *_m(opt_column(f, a) for f in followers for a in AXES),
                       *_e(error_column(f) for f in followers)))


def coverage_columns(ids: Sequence[str], dims: int) -> ColumnSpec:
    """Per evaluated sample: positions, the Lloyd truth h (Sec. 5.4, its ``dims`` axes),
    each agent's error and centroid gap, and the cost H (4.7)."""
    return ColumnSpec((TICK, TIME, *_m(pos_column(v, a) for v in ids for a in AXES),
                       *_m(truth_column(v, a) for v in ids for a in AXES[:dims]),
                       *_e(error_column(v) for v in ids),
                       *_e(gap_column(v) for v in ids), Column("cost", ".8g")))


# --- run folders --------------------------------------------------------------------------

LATEST = "latest"


def new_run_dir(base: Path, now: datetime.datetime | None = None) -> Path:
    """A new folder ``base/<UTC timestamp>[-n]`` of its own (``-2``, ``-3``, ... when two runs
    start within one second), and ``base/latest`` pointing at it."""
    now = now or datetime.datetime.now(datetime.UTC)
    stamp = now.strftime("%Y%m%dT%H%M%SZ")
    base.mkdir(parents=True, exist_ok=True)
    n = 1
    while True:
        run = base / (stamp if n == 1 else f"{stamp}-{n}")
        try:
            run.mkdir()  # atomic: two runs never get one folder
            break
        except FileExistsError:
            n += 1
    link = base / LATEST
    tmp = base / f".{LATEST}.{os.getpid()}"
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(run.name)  # relative: the results folder may move
    os.replace(tmp, link)
    return run
