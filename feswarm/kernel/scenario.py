"""Scenario files: TOML decoded into typed, strict structs.

A scenario describes one experiment completely: the swarm, the flying region, every vehicle
with its role and start, the interaction graph, the planner, the local controller, the clock
and the duration. Every process of a run loads the same file, so a run started by hand in
separate terminals is the same run as ``feswarm run``.

Errors name the field: a decoding error carries msgspec's path (``$.planner.mu``), a semantic
error names the field in the same notation.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import numpy as np

from feswarm.kernel.region import Box
from feswarm.kernel.wire import Ident
from feswarm.math.graph import laplacian_blocks

Pos = Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)]
Vec3 = tuple[Pos, Pos, Pos]
Positive = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]
NonNeg = Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]
#: A weight of the LQR's cost: within twelve orders of magnitude of each other, so that the
#: Riccati equation stays well posed in double precision (1e-300 made it singular).
Weight = Annotated[float, msgspec.Meta(ge=1e-6, le=1e6)]


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the field."""


class Base(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """Strict config struct: an unknown field (a typo) is an error, not silently ignored."""


class Region(Base):
    lo: Vec3  # m
    hi: Vec3  # m


class Planner(Base):
    """Algorithm 1 parameters (Sec. 4.1.2)."""

    algorithm: Literal["ppgd"] = "ppgd"
    mu: Positive = 0.5  # step size; Lemma 9 bounds it by the spectrum of L^II
    #: m, radius of the ball around y_i that bounds one step; at most the region's smallest
    #: side (checked with the region).
    nu: Positive = 0.1
    tau_s: Annotated[float, msgspec.Meta(ge=1e-4, le=10.0)] = 0.005  # s, planner period


class Lqr(Base):
    """Diagonal weights of the outer LQR (3.3)-(3.4), state (p, v, rpy), input (f, omega)."""

    q_pos: Weight = 1000.0  # 1/m^2
    q_vel: Weight = 20.0  # s^2/m^2
    q_att: Weight = 2.0  # 1/rad^2, roll and pitch
    q_yaw: Weight = 1.0
    r_thrust: Weight = 300.0  # 1/N^2
    r_rate: Weight = 1.0  # s^2/rad^2
    #: Position error fed to the law is saturated to this norm: the LQR is local, and a far
    #: setpoint would otherwise command a flipping tilt (see feswarm.plant.lqr.lqr_command).
    max_error_m: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.3


#: The fastest a commanded point or a planned state may move [m/s]: a Crazyflie 2.x flies
#: about 3 m/s at most; a setpoint that outruns its vehicle only drags it into overshoot.
MAX_SPEED_MPS = 4.0
#: Body rates [rad/s]: the Crazyflie firmware's rate loop is limited to a few hundred deg/s.
Rate = Annotated[float, msgspec.Meta(gt=0.0, le=20.0)]


class Mpc(Base):
    """The CFTOC (3.6): horizon, discretization, box constraints, solver limits."""

    horizon: Annotated[int, msgspec.Meta(ge=1, le=200)] = 20
    #: "zoh" is exact for the plant's held command; "euler" is the thesis' (3.5).
    discretization: Literal["zoh", "euler"] = "zoh"
    tilt_max_deg: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 25.0
    speed_max_mps: Annotated[float, msgspec.Meta(gt=0.0, le=MAX_SPEED_MPS)] = 1.5
    rate_max_rps: tuple[Rate, Rate, Rate] = (4.0, 4.0, 2.0)
    #: Below the hover thrust (the plant checks against its vehicle's weight): else the
    #: problem has no feasible point.
    thrust_min_n: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.05
    #: "daqp": the exact solution (the unconstrained law where it meets every constraint,
    #: DAQP's active-set method otherwise); "osqp": OSQP's ADMM to a 1e-4 tolerance, kept for
    #: comparison (bench/bench_mpc_solvers.py).
    solver: Literal["daqp", "osqp"] = "daqp"
    #: "osqp" in realtime: a slower solve falls back to the saturated LQR law. Lockstep
    #: ignores it (a solve runs to its end or the solver's iteration cap): results never
    #: depend on load. "daqp" ends within its iteration cap and has no wall-clock limit.
    time_limit_ms: Positive = 3.0
    #: The terminal cost l_J = x'Px of (3.6): "dare", the discrete ARE's P, meets Assumption 5
    #: (iv) by construction; "stage", P = Q (a common untuned choice), does not: the
    #: certificate (`feswarm check`) shows the failing decrease condition.
    terminal_cost: Literal["dare", "stage"] = "dare"
    slack_l1: NonNeg = 1e3  # exact-penalty weight of the softened state constraints
    slack_l2: NonNeg = 1e3


Controller = Literal["lqr", "mpc"]


class Plant(Base):
    #: What the simulated plant flies: the nonlinear quadcopter EoMs (3.1)-(3.2) behind the
    #: local controller, or an ideal vehicle that is at its (guarded) setpoint one tick later
    #: (the static map y = u of Sec. 2 with a perfect local controller: planners alone).
    model: Literal["quadcopter", "ideal"] = "quadcopter"
    controller: Controller = "lqr"
    inner_loop: Literal["rate", "ideal"] = "rate"  # modelled rate loop, or Assumption 4 exactly
    #: Fixed-step RK4 rate; the step count per planner period is rounded up, so the rate
    #: actually used is ceil(physics_hz * tau_s) / tau_s (600 Hz -> 3 steps of 1.67 ms).
    physics_hz: Annotated[float, msgspec.Meta(ge=500.0, le=20000.0)] = 600.0
    pose_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=2000.0)] = 200.0  # realtime only
    noise_std_m: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.0
    seed: Annotated[int, msgspec.Meta(ge=0)] = 0
    lqr: Lqr = Lqr()
    mpc: Mpc = Mpc()


class Rates(Base):
    """Rates mode (the bridge flies the local controller off-board, the firmware's rate loop
    and motors fly its command): what the pre-flight certificate's delay margin
    (feswarm.control.delay_margin) is computed for and held against."""

    #: Time constant of the motors' first-order response to a commanded thrust [s]: 30-50 ms
    #: for a Crazyflie 2.x's brushed motors and propellers.
    motor_lag_s: Annotated[float, msgspec.Meta(ge=0.0, le=0.5)] = 0.03
    #: The declared total delay from a pose (its capture) to the motors' command [s]: motion
    #: capture, the wait for the bridge's tick, the radio, the attitude log's age. Rates mode
    #: is refused when it is more than half the closed loop's delay margin.
    latency_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.02


Waypoint = tuple[NonNeg, Pos, Pos, Pos]  # (t [s], x, y, z [m])


class Vehicle(Base, kw_only=True):
    id: Ident
    role: Literal["follower", "master"] = "follower"  # coverage: every vehicle a follower
    initial: Vec3  # m
    yaw: Annotated[float, msgspec.Meta(ge=-math.pi, le=math.pi)] = 0.0  # rad, held heading
    trajectory: list[Waypoint] = []  # masters only: (t, x, y, z) keyframes
    interp: Literal["smooth", "linear"] = "smooth"
    controller: Controller | None = None  # this vehicle's local controller; default plant's


class Graph(Base):
    edges: list[tuple[Ident, Ident]] = []


class Coverage(Base):
    """Coverage control (Sec. 4.2): where the cells live and how agents sense each other."""

    #: 3: cells over the whole region; 2: cells in the horizontal plane z = altitude_m.
    dims: Literal[2, 3] = 3
    altitude_m: Pos = 1.0
    #: Edge of the spatial tiles in the pose keys (feswarm.kernel.space): an agent subscribes to
    #: the tiles that meet its sensing ball, so its inbound traffic follows its neighbours.
    tile_m: Annotated[float, msgspec.Meta(ge=0.05, le=100.0)] = 0.5
    r0_m: Positive = 1.0  # first sensing radius of Algorithm 2
    #: The ground truth h(u_bar^k): this many centralized Lloyd updates of y^k (Sec. 5.4).
    truth_lloyd_updates: Annotated[int, msgspec.Meta(ge=1, le=100)] = 10
    #: The monitor evaluates every this many seconds of the run (and the last sample).
    eval_period_s: Positive = 0.05


Std = Annotated[float, msgspec.Meta(ge=1e-3, le=1e3)]


class Keyframe(Base, kw_only=True):
    """The component at time t: mean, axis standard deviations, and a rotation about z."""

    t: NonNeg  # s
    mean: Vec3  # m
    std: tuple[Std, Std, Std]  # m, along the component's axes
    yaw_deg: Annotated[float, msgspec.Meta(ge=-360.0, le=360.0)] = 0.0


class Component(Base, kw_only=True):
    weight: Positive = 1.0
    #: Piecewise-linear in time; held before the first keyframe and after the last.
    keyframes: list[Keyframe]


class Demand(Base):
    """The demand density rho(q, t) (Sec. 5.4): a Gaussian mixture whose means and
    covariances move through keyframes, plus a uniform background (per m^3, or per m^2 in
    2D)."""

    components: list[Component] = []
    uniform: NonNeg = 0.0


class Safety(Base):
    """The safety layer between planners and vehicles (feswarm.kernel.safety), plant and bridge."""

    #: Setpoints stay this far inside every face of the region: room for the overshoot of
    #: a vehicle whose commanded point stops at the face.
    margin_m: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.1
    #: How fast the commanded point may move [m/s].
    max_speed_mps: Annotated[float, msgspec.Meta(gt=0.0, le=MAX_SPEED_MPS)] = 2.0
    #: Setpoint lease: no fresh setpoint for this long -> hold position. At most 1 s: a
    #: vehicle on a dead planner's last setpoint must not fly on for long.
    hold_after_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.25
    #: ... -> land; longer than ``hold_after_s`` (checked), at most a minute.
    land_after_s: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 2.0
    #: A Crazyflie's own landing descends at a few tenths of a metre per second.
    land_speed_mps: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.3
    #: No commanded point comes closer than this to another vehicle's (0: no such rule).
    #: A Crazyflie 2.x is 92 mm across its motors; 0.3 m keeps one out of another's
    #: downwash at the same height.
    min_separation_m: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)] = 0.3


class Timing(Base):
    """Lockstep and start-up timeouts; generous defaults so a slow CI machine still runs."""

    startup_timeout_s: Positive = 120.0
    #: Lockstep: an agent alive but without an answer to one tick for this long is given
    #: up on (feswarm.host.lockstep). Far above any tick on a crowded machine, so that only
    #: a stuck process hits it: a run that does is no longer the reproducible one.
    step_timeout_s: Positive = 30.0
    #: Lockstep: the answer to tick k is flown from tick k + delay on. 1 (default) is the
    #: lab's one-period computational delay and lets planning overlap physics; 0 is the
    #: idealised loop where the plant waits for every answer before it integrates.
    setpoint_delay_ticks: Literal[0, 1] = 1


#: A key expression of the swarm's keys: chunks of key characters, ``*`` or ``**``.
KEY_PATTERN = r"^[A-Za-z0-9_-]+(/([A-Za-z0-9_-]+|\*|\*\*))*$"
FaultKey = Annotated[str, msgspec.Meta(pattern=KEY_PATTERN, max_length=256)]
#: An agent's id, or ``*`` for every agent (drop, delay).
FaultTarget = Annotated[str, msgspec.Meta(pattern=r"^([A-Za-z0-9_-]{1,32}|\*)$")]


class Fault(Base, kw_only=True):
    """A scripted fault (feswarm.tools.faults applies them; ``feswarm run`` only). ``at_s``
    is on the run's clock (simulated in lockstep). The duration of a pause or a router cut
    is wall-clock seconds (a lockstep clock stands still while it waits for a paused agent
    or a router); a drop's or a delay's is on the run's clock (none: to the run's end)."""

    kind: Literal["kill", "pause", "drop", "delay", "cut"]
    at_s: NonNeg
    #: kill, pause: an agent (its vehicle's id), or the process "plant" or "density";
    #: drop, delay: an agent or * (every agent).
    target: FaultTarget | None = None
    duration_s: Positive | None = None  # pause and cut: required
    key: FaultKey | None = None  # drop, delay: the messages' key pattern
    fraction: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] | None = None  # drop
    delay_ms: Annotated[float, msgspec.Meta(ge=0.0, le=60_000.0)] | None = None  # delay
    jitter_ms: Annotated[float, msgspec.Meta(ge=0.0, le=60_000.0)] = 0.0  # delay: +- uniform
    seed: Annotated[int, msgspec.Meta(ge=0, le=2**32)] = 0  # drop, delay: the draws' seed


#: Which fields each kind takes (besides kind and at_s); the required ones first.
FAULT_FIELDS = {
    "kill": (("target",), ()),
    "pause": (("target", "duration_s"), ()),
    "cut": (("duration_s",), ()),
    "drop": (("target", "key", "fraction"), ("duration_s", "seed")),
    "delay": (("target", "key", "delay_ms"), ("duration_s", "jitter_ms", "seed")),
}


#: Processes besides the agents that a kill or a pause may name (a vehicle of that id wins).
PROCESS_TARGETS = {"formation": ("plant",), "coverage": ("plant", "density")}


def check_fault(sc: Scenario, f: Fault, field: str, fail) -> None:
    """One fault against its scenario: the fields its kind takes, its time inside the run,
    its target one of the agents. ``fail(field, why)`` raises."""
    required, optional = FAULT_FIELDS[f.kind]
    defaults = Fault(kind=f.kind, at_s=0.0)
    for name in Fault.__struct_fields__:
        if name in ("kind", "at_s"):
            continue
        given = getattr(f, name) != getattr(defaults, name)
        if name in required and getattr(f, name) is None:
            fail(f"{field}.{name}", f"a `{f.kind}` fault needs it")
        if given and name not in required and name not in optional:
            fail(f"{field}.{name}", f"a `{f.kind}` fault takes no `{name}`")
    if f.at_s >= sc.duration_s:
        fail(f"{field}.at_s", f"{f.at_s} s is not before the run's end "
             f"(duration_s {sc.duration_s} s)")
    processes = PROCESS_TARGETS[sc.kind] if f.kind in ("kill", "pause") else ()
    if (f.target is not None and f.target != "*" and f.target not in sc.ids
            and f.target not in processes):
        fail(f"{field}.target", f"unknown agent `{f.target}` (ids: {sc.ids}"
             + (f"; or the process {' or '.join(processes)}" if processes else "") + ")")
    if f.target == "*" and f.kind in ("kill", "pause"):
        fail(f"{field}.target", f"a `{f.kind}` fault names one agent, not `*`")
    if f.key is not None and any(a == "**" and b in ("*", "**")
                                 for a, b in zip(f.key.split("/"), f.key.split("/")[1:])):
        # Zenoh takes key expressions in their canonical form only: `**/*` is `*/**`, and
        # `**/**` is `**` (a relay would refuse it once the run has started).
        fail(f"{field}.key", f"`{f.key}` is not a canonical key expression: write `*/**` "
             "for `**/*`, and `**` for `**/**`")
    if f.kind == "delay" and f.jitter_ms > f.delay_ms:
        fail(f"{field}.jitter_ms", f"{f.jitter_ms} ms is more than delay_ms "
             f"({f.delay_ms} ms): a message is never sent before it came")


class Scenario(Base, kw_only=True):
    name: Ident  # the swarm name: the key-expression partition fes/v1/<name>/...
    kind: Literal["formation", "coverage"] = "formation"
    duration_s: Positive
    clock: Literal["lockstep", "realtime"] = "lockstep"
    region: Region
    planner: Planner = Planner()
    plant: Plant = Plant()
    rates: Rates = Rates()
    timing: Timing = Timing()
    safety: Safety = Safety()
    vehicles: list[Vehicle]
    graph: Graph = Graph()
    coverage: Coverage = Coverage()
    density: Demand = Demand()
    #: Scripted faults, applied by ``feswarm run`` (not by the swarm's processes).
    faults: list[Fault] = []

    # -- derived views (cheap, computed on demand) -------------------------------------------
    @property
    def box(self) -> Box:
        return Box(self.region.lo, self.region.hi)

    @property
    def ids(self) -> list[str]:
        return [v.id for v in self.vehicles]

    @property
    def followers(self) -> list[str]:
        return [v.id for v in self.vehicles if v.role == "follower"]

    @property
    def masters(self) -> list[str]:
        return [v.id for v in self.vehicles if v.role == "master"]

    def controller_of(self, v: Vehicle) -> str:
        return v.controller or self.plant.controller

    @property
    def controller_label(self) -> str:
        """``lqr``, ``mpc``, or ``mixed`` when vehicles differ."""
        kinds = {self.controller_of(v) for v in self.vehicles}
        return kinds.pop() if len(kinds) == 1 else "mixed"

    def vehicle(self, ident: str) -> Vehicle:
        for v in self.vehicles:
            if v.id == ident:
                return v
        raise ScenarioError(f"no vehicle `{ident}` in scenario `{self.name}` (ids: {self.ids})")

    def neighbours(self, ident: str) -> list[str]:
        """N_i: the vehicles sharing an edge with ``ident`` in the interaction graph."""
        out = []
        for a, b in self.graph.edges:
            if a == ident:
                out.append(b)
            elif b == ident:
                out.append(a)
        return out

    @property
    def t_max_s(self) -> float:
        """When the disturbance stops: the last master's last keyframe (formation), or the
        density's (coverage)."""
        if self.kind == "coverage":
            return max((c.keyframes[-1].t for c in self.density.components), default=0.0)
        ends = [v.trajectory[-1][0] for v in self.vehicles if v.role == "master" and v.trajectory]
        return max(ends, default=0.0)


def physics_steps(sc: Scenario, period: float) -> int:
    """RK4 steps per plant tick of ``period`` seconds: an integer number, at least
    ``physics_hz``."""
    return max(1, math.ceil(sc.plant.physics_hz * period - 1e-9))


def _check(sc: Scenario, where: str, *, assumptions: bool = True) -> None:
    """Every field and the geometry; ``assumptions`` False leaves out the two checks that
    the pre-flight certificate (``feswarm check``, feswarm.kernel.assumptions) reports as
    assumptions of the theory instead: the masters' keyframes inside the region minus the
    margin, and L^II invertible."""
    def fail(field: str, why: str) -> None:
        raise ScenarioError(f"{where}: `{field}`: {why}")

    try:
        box = sc.box
        safe = box.shrunk(sc.safety.margin_m)
    except ValueError as e:
        fail("region", str(e))
    lim = sc.safety
    if lim.land_after_s <= lim.hold_after_s:
        fail("safety.land_after_s", f"{lim.land_after_s} s is not after hold_after_s "
             f"({lim.hold_after_s} s): a vehicle must hold before it lands")
    if sc.planner.nu > float(np.min(box.hi - box.lo)):
        fail("planner.nu", f"{sc.planner.nu} m is larger than the region's smallest side "
             f"({float(np.min(box.hi - box.lo))} m)")
    seen: set[str] = set()
    for i, v in enumerate(sc.vehicles):
        if v.id in seen:
            fail(f"vehicles[{i}].id", f"duplicate id `{v.id}`")
        seen.add(v.id)
        if not safe.contains(np.array(v.initial)):
            fail(f"vehicles[{i}].initial", f"{list(v.initial)} is outside the region minus "
                 f"the safety margin, {safe}")
        if v.role == "follower" and v.trajectory:
            fail(f"vehicles[{i}].trajectory", "only masters follow a trajectory")
        times = [w[0] for w in v.trajectory]
        if any(b <= a for a, b in zip(times, times[1:])):
            fail(f"vehicles[{i}].trajectory", "waypoint times must increase strictly")
        for j, w in enumerate(v.trajectory if assumptions else []):
            if not safe.contains(np.array(w[1:])):
                fail(f"vehicles[{i}].trajectory[{j}]",
                     f"{list(w[1:])} is outside the region minus the safety margin, {safe}")
    initial = np.array([v.initial for v in sc.vehicles], dtype=float)
    for i in range(len(initial)):
        for j in range(i):
            gap = float(np.linalg.norm(initial[i] - initial[j]))
            if gap < lim.min_separation_m:
                fail(f"vehicles[{i}].initial", f"{gap:.3f} m from vehicles[{j}]: closer than "
                     f"safety.min_separation_m ({lim.min_separation_m} m)")
    for i, f in enumerate(sc.faults):
        check_fault(sc, f, f"faults[{i}]", fail)
    if sc.kind == "coverage":
        _check_coverage(sc, fail)
        return
    if len(sc.masters) < 2:
        fail("vehicles", "formation needs at least two masters (Sec. 4.1.1: M >= 2)")
    if not sc.followers:
        fail("vehicles", "formation needs at least one follower")
    for k, (a, b) in enumerate(sc.graph.edges):
        for end in (a, b):
            if end not in seen:
                fail(f"graph.edges[{k}]", f"unknown vehicle `{end}`")
        if a == b:
            fail(f"graph.edges[{k}]", f"self-loop on `{a}`")
    if not assumptions:
        return
    # L^II must be invertible (Lemma 8): every group of followers connected to some master.
    l_ii, _ = laplacian_blocks(sc.followers, sc.masters, sc.graph.edges)
    if np.linalg.matrix_rank(l_ii) < len(sc.followers):
        fail("graph.edges", "some follower has no path to a master: L^II is singular, "
             "the optimal formation (4.6) is not unique")


def _check_coverage(sc: Scenario, fail) -> None:
    if sc.masters:
        fail(f"vehicles[{sc.ids.index(sc.masters[0])}].role",
             "coverage has no masters: every vehicle is a follower")
    if sc.graph.edges:
        fail("graph.edges", "coverage finds its neighbours by sensing, not from a graph")
    if not sc.density.components and sc.density.uniform == 0.0:
        fail("density", "no demand: give components, a uniform background, or both")
    for c, comp in enumerate(sc.density.components):
        if not comp.keyframes:
            fail(f"density.components[{c}].keyframes", "at least one keyframe")
        times = [k.t for k in comp.keyframes]
        if any(b <= a for a, b in zip(times, times[1:])):
            fail(f"density.components[{c}].keyframes", "keyframe times must increase strictly")
    lo, hi = sc.region.lo, sc.region.hi
    if sc.coverage.dims == 2 and not lo[2] <= sc.coverage.altitude_m <= hi[2]:
        fail("coverage.altitude_m", f"{sc.coverage.altitude_m} is outside the region's "
             f"z range [{lo[2]}, {hi[2]}]")
    d = sc.coverage.dims
    pts = np.array([v.initial[:d] for v in sc.vehicles])
    for i in range(len(pts)):
        for j in range(i):
            if np.linalg.norm(pts[i] - pts[j]) < 1e-3:
                fail(f"vehicles[{i}].initial", f"within 1 mm of vehicles[{j}] in the "
                     f"{d}D coverage space: their Voronoi cells are undefined")


def load_scenario(path: str | os.PathLike, *, assumptions: bool = True) -> Scenario:
    """Read and check a scenario file; raises ScenarioError naming the file and the field.
    ``assumptions`` False: as ``_check`` says, for the certificate to report them."""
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
    _check(sc, str(path), assumptions=assumptions)
    return sc


def scenario_dirs() -> list[Path]:
    """Where a bare scenario name is looked up: $FESWARM_SCENARIOS (``:``-separated), then
    the scenarios shipped with feswarm (package data of ``feswarm.scenarios``; in the
    repository that is deploy/scenarios)."""
    import feswarm.scenarios

    dirs = [Path(p) for p in os.environ.get("FESWARM_SCENARIOS", "").split(os.pathsep) if p]
    dirs.append(Path(feswarm.scenarios.__file__).resolve().parent)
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
    (``assumptions``: as ``_check`` says)."""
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


def scenario_from_builtins(raw: dict, where: str, *, assumptions: bool = True) -> Scenario:
    """A scenario from plain dicts and lists (a decoded file), strictly validated and
    checked as a file is; errors name ``where`` and the field."""
    try:
        out = msgspec.convert(raw, type=Scenario)
    except msgspec.ValidationError as e:
        raise ScenarioError(f"{where}: {e}") from None
    _check(out, where, assumptions=assumptions)
    return out
