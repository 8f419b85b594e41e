"""The supervisor's state machine (src/modules/src/supervisor.c, supervisor_state_machine.c),
as pure functions over a frozen record, stepped at RATE_SUPERVISOR 25 Hz.

Facts, @2026.08 unless said:

- States: PreFlChecksNotPassed -> PreFlChecksPassed (unless tumbled) -> [Arming, 2026.08
  only: spin-up, then ReadyToFly once the RPMs are valid; with plain DSHOT or brushed
  motors they are at once; 2 s spin-up timeout] -> ReadyToFly (when armed) -> Flying (when a
  motor runs over the idle thrust) -> Landed (no motor over idle for 2 s,
  IS_FLYING_HYSTERESIS_THRESHOLD) -> Reset (landing timeout 3 s, or disarmed) ->
  PreFlChecksNotPassed.
- Auto-arming (no MOTORS_REQUIRE_ARMING: the cf2 platform): entering PreFlChecksPassed arms.
  Otherwise (cf21bl) only an arming request arms, accepted in PreFlChecksPassed only
  (supervisorCanArm).
- Preflight timeout: ReadyToFly for 30 s after arming without flying -> PreFlChecksNotPassed,
  disarmed (an auto-arming platform re-arms at once).
- The commander watchdog (setpoint age: now - the timestamp of the last setpoint the
  commander took): in Flying, > 500 ms -> WarningLevelOut: the setpoint's x/y disabled,
  roll/pitch angles 0 (modeAbs), yaw rate 0, **z as it was: a setpoint with thrust keeps
  its thrust**; back to Flying when a fresh setpoint comes. > 2 s (in Flying or
  WarningLevelOut) -> ExceptFreeFall (motors stopped) -> Locked at the next update: every
  setpoint is replaced by the null setpoint, motors off, until reboot
  (info bit 6, "is locked").
- Emergency stop (the supervisor's or the localization port's request, or the emergency
  stop watchdog 1 s after its last notification) -> ExceptFreeFall -> Locked, from any
  state but Locked/Crashed.
- Leaving {Arming, ReadyToFly, Flying, WarningLevelOut, Landed} disarms. canFly (the
  stabilizer executes setpoints; the high-level commander takes commands) in ReadyToFly,
  Flying, WarningLevelOut, Landed; the motors may run in those and in Arming.
- Not modelled: tumble and crash detection (tilt > 60 degrees for a while, crash G's),
  deck faults, bidirectional-DSHOT RPM checks (not in configs/cf21bl_defconfig).

Info bitfield (supervisor.c updateLogData): bit 0 can be armed, 1 armed, 2 auto-arm, 3 can
fly, 4 flying, 5 tumbled, 6 locked, 7 crashed, 8 high-level flying, 9 high-level trajectory
finished, 10 high-level disabled.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from tests.firmware.constants import (
    ARMING_SPINUP_TIMEOUT_S,
    ESTOP_WATCHDOG_S,
    IS_FLYING_HYSTERESIS_S,
    LANDING_TIMEOUT_S,
    PREFLIGHT_TIMEOUT_S,
    WDT_LEVEL_S,
    WDT_SHUTDOWN_S,
)

NOT_PASSED, PASSED, ARMING, READY, FLYING, LANDED, RESET, LEVEL_OUT, FREE_FALL, LOCKED = (
    "PreFlChecksNotPassed", "PreFlChecksPassed", "Arming", "ReadyToFly", "Flying", "Landed",
    "Reset", "WarningLevelOut", "ExceptFreeFall", "Locked")
EPS = 1e-9
CAN_FLY = (READY, FLYING, LEVEL_OUT, LANDED)
MOTORS_ALLOWED = (ARMING, READY, FLYING, LEVEL_OUT, LANDED)


@dataclass(frozen=True)
class Supervisor:
    auto_arming: bool
    arming_state: bool  # the release has the Arming (spin-up) state
    state: str = NOT_PASSED
    armed: bool = False
    latest_thrust_t: float | None = None  # last time a motor ran over idle
    latest_arming_t: float = 0.0
    latest_landing_t: float | None = None
    arming_start_t: float = 0.0
    estop_requested: bool = False
    estop_watchdog_t: float | None = None
    transitions: tuple[tuple[float, str], ...] = ()

    @property
    def can_fly(self) -> bool:
        return self.state in CAN_FLY

    @property
    def motors_allowed(self) -> bool:
        return self.state in MOTORS_ALLOWED

    @property
    def locked(self) -> bool:
        return self.state == LOCKED

    @property
    def flying(self) -> bool:
        return self.state in (FLYING, LEVEL_OUT)


def request_arming(sv: Supervisor, do_arm: bool) -> tuple[Supervisor, bool]:
    """supervisorRequestArming: (new record, success)."""
    if do_arm == sv.armed:
        return sv, True
    if do_arm and sv.state != PASSED:
        return sv, False
    return dataclasses.replace(sv, armed=do_arm), True


def request_emergency_stop(sv: Supervisor) -> Supervisor:
    return dataclasses.replace(sv, estop_requested=True)


def notify_emergency_watchdog(sv: Supervisor, t: float) -> Supervisor:
    return dataclasses.replace(sv, estop_watchdog_t=t)


def _next_state(sv: Supervisor, t: float, setpoint_age: float, flying: bool,
                estop: bool) -> str:
    s = sv.state
    # The firmware counts integer ticks; EPS keeps float sums of chunks from tripping early.
    wdt_warning = setpoint_age > WDT_LEVEL_S + EPS
    wdt_timeout = setpoint_age > WDT_SHUTDOWN_S + EPS
    if s == NOT_PASSED:
        return FREE_FALL if estop else PASSED
    if s == PASSED:
        if estop:
            return FREE_FALL
        return ARMING if sv.armed and sv.arming_state else READY if sv.armed else PASSED
    if s == ARMING:
        if estop:
            return FREE_FALL
        if not sv.armed or t - sv.arming_start_t > ARMING_SPINUP_TIMEOUT_S + EPS:
            return NOT_PASSED
        return READY  # RPMs valid at once (no bidirectional DSHOT)
    if s == READY:
        if estop:
            return FREE_FALL
        if not sv.armed or t - sv.latest_arming_t > PREFLIGHT_TIMEOUT_S + EPS:
            return NOT_PASSED
        return FLYING if flying else READY
    if s == FLYING:
        if wdt_timeout or estop:
            return FREE_FALL
        if not sv.armed:
            return RESET
        if wdt_warning:
            return LEVEL_OUT
        return FLYING if flying else LANDED
    if s == LANDED:
        landing_timeout = (sv.latest_landing_t is not None
                           and t - sv.latest_landing_t > LANDING_TIMEOUT_S + EPS)
        if landing_timeout or not sv.armed:
            return RESET
        return FLYING if flying else LANDED
    if s == RESET:
        return NOT_PASSED
    if s == LEVEL_OUT:
        if wdt_timeout or estop:
            return FREE_FALL
        return LEVEL_OUT if wdt_warning else FLYING
    if s == FREE_FALL:
        return LOCKED
    return s  # Locked: until reboot


def supervisor_update(sv: Supervisor, t: float, setpoint_age: float,
                      motor_over_idle: bool) -> Supervisor:
    """One 25 Hz update at time ``t`` [s]: ``setpoint_age`` [s] of the commander's setpoint,
    ``motor_over_idle`` whether a motor ran over the idle thrust since the last update."""
    latest_thrust = t if motor_over_idle else sv.latest_thrust_t
    flying = latest_thrust is not None and t - latest_thrust < IS_FLYING_HYSTERESIS_S
    estop = sv.estop_requested or (sv.estop_watchdog_t is not None
                                   and t >= sv.estop_watchdog_t + ESTOP_WATCHDOG_S)
    new = _next_state(sv, t, setpoint_age, flying, estop)
    out = dataclasses.replace(sv, latest_thrust_t=latest_thrust)
    if new == sv.state:
        return out
    changes: dict = {"state": new, "transitions": sv.transitions + ((t, new),)}
    if new == ARMING:
        changes["arming_start_t"] = t
    if new == READY:
        changes["latest_arming_t"] = t
    if new == LANDED:
        changes["latest_landing_t"] = t
    if new not in MOTORS_ALLOWED:
        changes["armed"] = False
    if sv.auto_arming and new == PASSED:
        changes["armed"] = True
    return dataclasses.replace(out, **changes)


def info_bitfield(sv: Supervisor, hl_flying: bool, hl_finished: bool,
                  hl_disabled: bool) -> int:
    bits = 0
    bits |= 0x0001 if sv.state == PASSED else 0
    bits |= 0x0002 if sv.armed else 0
    bits |= 0x0004 if sv.auto_arming else 0
    bits |= 0x0008 if sv.can_fly else 0
    bits |= 0x0010 if sv.flying else 0
    bits |= 0x0040 if sv.locked else 0
    bits |= 0x0100 if hl_flying else 0
    bits |= 0x0200 if hl_finished else 0
    bits |= 0x0400 if hl_disabled else 0
    return bits
