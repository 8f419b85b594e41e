"""A process' counters, typed: each process holds one mutable counter Struct and writes
its fields; ``wire.Status`` carries it (``host_counters`` or ``agent_counters``), with the
rejections by kind and a bridge's per-vehicle link figures (``links``).

A counter is an event count or a duration in ms; a link figure is a float with its unit in
its name, bounded as every wire float (no NaN, no inf). Unknown fields are ignored when
decoding (wire.py's schema rules): a newer sender's counter reaches an older reader, which
drops that one counter and keeps the Status.

On the wire a counter Struct omits its zeros (``omit_defaults``): a process counts a few of
its fields, and an agent's Status with all of them was ~600 bytes, every second or 200
ticks. ``summary.json`` lists every counter, zeros too (feswarm.kernel.summary's
``*InFull`` Structs)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Annotated

import msgspec
import msgspec.inspect

#: An event count or a duration [ms]: never negative (as on the wire, ``wire.Status``).
Count = Annotated[int, msgspec.Meta(ge=0)]
#: A link figure's units; the bounds reject NaN and inf (every comparison with NaN is false).
Seconds = Annotated[float, msgspec.Meta(ge=0.0, le=1e9)]
Hz = Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]
Ms = Annotated[float, msgspec.Meta(ge=0.0, le=1e9)]
Percent = Annotated[float, msgspec.Meta(ge=0.0, le=100.0)]
#: A thrust [N]: a Crazyflie hovers on ~0.3 N, the largest build on a few.
Newtons = Annotated[float, msgspec.Meta(ge=0.0, le=1e3)]


class Counters(msgspec.Struct, kw_only=True, omit_defaults=True):
    """A process' counters; every field is an event count, a duration in ms or a size in kB,
    0 unless counted."""


class HostCounters(Counters, kw_only=True):
    """The plant's or the bridge's counters (a field one of them never counts stays 0)."""

    #: The process' peak resident memory so far [kB] (feswarm.kernel.procargs.peak_rss_kb).
    rss_peak_kb: Count = 0
    cpu_ms: Count = 0
    #: The run's loop alone (all threads, from the first tick to the last): cpu_ms less the
    #: start-up (imports, the compiled plant's load, the wait for the agents) and the end.
    loop_cpu_ms: Count = 0
    overruns: Count = 0  # ticks that started late (realtime clock)
    setpoints_clamped: Count = 0  # setpoints moved onto the flying region FR
    #: Vehicle-ticks kept at their last commanded point by the separation rule.
    separation_stops: Count = 0
    #: Liveliness tokens for an id another session held already: ignored.
    impostor_tokens: Count = 0
    safety_fly: Count = 0  # safety-mode changes, by the mode entered
    safety_hold: Count = 0
    safety_land: Count = 0
    safety_landed: Count = 0
    safety_refused: Count = 0  # bridge: no take-off (pre-flight)
    safety_lost: Count = 0  # bridge: link lost
    space_queries: Count = 0  # coverage: queries on the poses by tile
    #: One vehicle's commands (feswarm.host.commands): taken, refused (each answered).
    commands_accepted: Count = 0
    commands_refused: Count = 0
    #: Sayings of a command already queued or answered (answered again, acted on once),
    #: and commands not queued: their (vehicle, claimed sender) or the whole queue full
    #: (a flood; a tool says its command again until answered).
    commands_repeated: Count = 0
    commands_dropped: Count = 0
    swaps: Count = 0  # bridge: spares brought into a slot
    swaps_failed: Count = 0  # a spare not brought in (not ready), or up with no pose
    spares_refused: Count = 0  # bridge: --spare robots left out (connect, checks)
    #: Puts of poses: by tile and the tick marker (coverage), on the vehicles' own keys (in
    #: coverage only those someone listens to), and the monitors' frame.
    pose_puts: Count = 0
    # plant
    step_timeouts: Count = 0  # lockstep ticks flown without every answer
    ticks_sent_again: Count = 0  # lockstep: a tick's poses sent again after 5 s of waiting
    mpc_solves: Count = 0
    mpc_qp_solves: Count = 0  # solves with a constraint active (the others: K_J exactly)
    mpc_fallbacks: Count = 0
    mpc_terminal_outside: Count = 0
    router_outages: Count = 0
    router_outage_ms: Count = 0
    wall_ms: Count = 0  # the loop's wall time, and where it went
    wait_ms: Count = 0
    physics_ms: Count = 0
    publish_ms: Count = 0
    # bridge
    robots: Count = 0
    connected: Count = 0
    flying: Count = 0
    #: Rates mode (feswarm.bridge.rates): thrust-and-rate setpoints sent, those cut by a
    #: limit (thrust, rate, tilt), and setpoints handed back to the firmware's position hold
    #: (a late pose or a held planner setpoint).
    rates_sent: Count = 0
    rates_limited: Count = 0
    rates_handbacks: Count = 0
    #: Hand-backs whose cause was the command latency over its certified limit (half the
    #: delay margin, feswarm.control.delay_margin), of rates_handbacks.
    rates_latency_handbacks: Count = 0
    #: Vehicles that needed an arming request (a 2.1 Brushless, a Bolt) and did not arm: they
    #: stay on the ground.
    arming_failed: Count = 0
    #: With motion capture: ticks started by a frame's arrival, and ticks that went on
    #: without one (no frame within 1.5 periods; also counted in overruns).
    frame_ticks: Count = 0
    frames_missed: Count = 0
    #: Crazyswarm2 backend (feswarm.bridge.crazyswarm2): poses taken from ``/<cf>/pose``,
    #: poses refused by the wire checks (the kinds in the status' rejects), setpoints sent on
    #: ``/<cf>/cmd_position``.
    ros_poses: Count = 0
    ros_poses_rejected: Count = 0
    ros_setpoints: Count = 0
    # -- conflicts (issue 25): on an open router anyone can say anything under any name, so
    # what is counted here is two different contents for one thing, never a proven forger.
    #: Agents' ids held by two sessions at once (a second token, its session not the
    #: holder's): the vehicle is held, its setpoints not flown, while the dispute lasts.
    disputed_agents: Count = 0
    #: Setpoints refused because their vehicle's id was disputed then.
    disputed_setpoints: Count = 0
    #: Another session's token for this host's own id (a second plant on the swarm name).
    host_conflicts: Count = 0


class AgentCounters(Counters, kw_only=True):
    """An agent's counters (formation and coverage planners)."""

    #: The process' peak resident memory so far [kB] (feswarm.kernel.procargs.peak_rss_kb).
    rss_peak_kb: Count = 0
    cpu_ms: Count = 0
    #: From the first own pose on (all threads): cpu_ms less the start-up (imports, the
    #: session, the scenario check). loop_cpu_ms / steps is the CPU of one step.
    loop_cpu_ms: Count = 0
    steps: Count = 0  # planner steps, one per own pose
    step_failures: Count = 0  # steps that raised: the vehicle held at its measured position
    waits_timed_out: Count = 0  # lockstep: neighbours' poses not in time
    # formation
    neighbour_losses: Count = 0
    neighbours_alive: Count = 0
    own_ahead_of_neighbours: Count = 0  # own poses not planned on: a tick that lies
    # coverage
    radius_enlargements: Count = 0
    coincident: Count = 0
    cell_failures: Count = 0  # steps held because the cell could not be computed
    sensed: Count = 0  # agents sensed at the last step
    sensed_most: Count = 0  # the most agents sensed at one step
    inbound_poses: Count = 0
    space_queries: Count = 0
    resubscriptions: Count = 0
    sensing_misses: Count = 0
    density_updates: Count = 0
    density_gaps: Count = 0  # versions found missing: planning waited for them
    density_restarts: Count = 0  # drivers of another session that took over
    # messages, by kind: a tick's share is the count over ``steps``
    poses_in: Count = 0  # own pose (coverage: the tick marker), neighbours', tiles, replies
    densities_in: Count = 0
    others_in: Count = 0  # run states, liveliness changes
    msgs_in: Count = 0  # every message above
    setpoints_out: Count = 0
    setpoints_again: Count = 0  # lockstep: answers sent again, on a tick's poses sent again
    statuses_out: Count = 0
    queries_out: Count = 0  # coverage: the sensing's gets
    msgs_out: Count = 0  # every message above
    # -- conflicts (issue 25): two different contents for one thing, counted; on an open
    # router nothing proves which of the two was the real one.
    #: A "done" (RunState, or a host's Status) at a run time this agent had not reached by
    #: its own poses: ignored.
    early_dones: Count = 0
    #: A second pose for a tick already taken (own, a neighbour's, a tile's), different.
    pose_conflicts: Count = 0
    #: Steps not taken on a conflicted tick: the last setpoint kept instead.
    conflict_holds: Count = 0
    #: Tokens for an agent's or a host's id from a second session while the first holds it.
    token_conflicts: Count = 0


class MonitorCounters(Counters, kw_only=True):
    """The monitor's counters (feswarm.monitor.status): what it has taken so far."""

    #: The process' peak resident memory so far [kB] (feswarm.kernel.procargs.peak_rss_kb).
    rss_peak_kb: Count = 0
    cpu_ms: Count = 0
    frames_in: Count = 0  # frames of poses taken from its subscription
    samples: Count = 0  # vehicle poses recorded (one per vehicle and frame kept)
    tokens_in: Count = 0  # agents' token changes taken
    frames_from_history: Count = 0  # frames the hosts' history brought (an outage's)
    frames_again: Count = 0  # frames recorded already, byte for byte: repeats
    statuses_out: Count = 0


class DensityCounters(Counters, kw_only=True):
    """The density driver's counters (feswarm.tools.density_driver); it says them in its log
    at the end (it publishes no Status)."""

    densities_out: Count = 0  # density messages published (their seq)
    #: Lockstep: the demand's versions sent again after a router outage, and how often.
    densities_again: Count = 0
    resends: Count = 0
    joins_under_way: Count = 0  # lockstep: a run joined at its clock, not from tick 0


class VehicleLink(msgspec.Struct, kw_only=True):
    """One vehicle's radio budget as the bridge measured it. Rates are means over its
    flight (from its first setpoint, the take-off done, to its landing, loss or now:
    ``flying_s``); two
    statuses' counts give any window's. ``pings``/``ping_answers``: cflib's link pings
    (every 100 ms) and their echoes, the acknowledgements every link has; ``latency_ms``
    their 95th percentile round trip; ``link_quality``: cflib's radio link quality (0-100,
    from the acknowledgements' retries: 100 - 10 x mean retries), on a radio link only.

    Its defaults are not omitted on the wire: a flying vehicle's figures are mostly set."""

    flying_s: Seconds = 0.0
    setpoints: Count = 0
    setpoint_hz: Hz = 0.0
    poses: Count = 0
    pose_hz: Hz = 0.0
    packets_out: Count = 0
    packets_in: Count = 0
    pings: Count = 0
    ping_answers: Count = 0
    latency_ms: Ms | None = None
    link_quality: Percent | None = None
    #: Rates mode: from a pose's arrival at the bridge to its command leaving cflib's radio
    #: driver (median, 95th percentile), and the age of the attitude the command used
    #: (feswarm.bridge.radio.LatencyLog); the radio's one-way time and the firmware's come
    #: on top (``latency_ms`` / 2 estimates the radio's).
    command_latency_p50_ms: Ms | None = None
    command_latency_p95_ms: Ms | None = None
    attitude_age_p95_ms: Ms | None = None
    #: Setpoints replaced by a newer one before their dongle could send them.
    superseded: Count = 0
    #: Rates mode: the hover thrust measured on the vehicle after take-off (its firmware
    #: PID's command through its thrust map), which the off-board controller flies with.
    hover_thrust_n: Newtons | None = None


def _float_bounds() -> dict[str, tuple[float, float, bool]]:
    """Each float field of VehicleLink: (lowest, highest, whether it may be None)."""
    out: dict[str, tuple[float, float, bool]] = {}
    info = msgspec.inspect.type_info(VehicleLink)
    assert isinstance(info, msgspec.inspect.StructType)  # a Struct's info, by construction
    for f in info.fields:
        t, optional = f.type, False
        if isinstance(t, msgspec.inspect.UnionType):
            optional = any(isinstance(u, msgspec.inspect.NoneType) for u in t.types)
            t = next(u for u in t.types if not isinstance(u, msgspec.inspect.NoneType))
        if isinstance(t, msgspec.inspect.FloatType):
            out[f.name] = (t.ge if t.ge is not None else -math.inf,
                           t.le if t.le is not None else math.inf, optional)
    return out


_LINK_FLOATS = _float_bounds()


def measured_link(fields: Mapping[str, float | int | None]) -> VehicleLink:
    """A VehicleLink from measured figures, made valid for the wire: a non-finite float is
    unknown (None, or 0 where the field has no None), and a float outside its bounds is
    clamped onto them. A figure as measured can be either (a mean over nothing, cflib's
    link quality 100 - 10 x retries below 0), and one such value would make every reader
    reject the bridge's whole Status."""
    clean: dict[str, float | int | None] = {}
    for name, v in fields.items():
        if name in _LINK_FLOATS and v is not None:
            lo, hi, optional = _LINK_FLOATS[name]
            v = (min(max(float(v), lo), hi) if math.isfinite(v)
                 else None if optional else 0.0)
        clean[name] = v
    return msgspec.convert(clean, VehicleLink)
