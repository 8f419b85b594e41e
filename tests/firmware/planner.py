"""The high-level commander's planner (src/modules/src/planner.c,
crtp_commander_high_level.c, commander.c), as a frozen record and pure functions.

Facts, @2026.08:

- States IDLE ("motors off"), FLYING (follow, then hover at the end), LANDING (follow, then
  motors off: IDLE when the trajectory ends), DISABLED. It starts IDLE.
- take-off is accepted only in IDLE; land unless already LANDING; go_to in any state
  (from the present estimate when IDLE or DISABLED). Every command is refused (EBUSY) while
  the supervisor cannot fly (crtpCommanderBlock).
- While IDLE the commander's setpoint is the null setpoint (motors off), fresh every tick,
  at the high-level priority: a low-level (CRTP) setpoint outranks it, and taking one
  stops the planner (commanderSetSetpoint -> crtpCommanderHighLevelStop: IDLE). A
  notify-stop (crtp_commander.c metaNotifySetpointsStop -> commanderRelaxPriority) lowers the
  priority: the planner's null setpoint then turns the motors off -- not a hold -- until a
  take-off, land or go_to.
- The planner's trajectories are 7th-order polynomials; take-off, land and go_to plan from
  the present state to rest at the goal (piecewise_plan_7th_order_no_jerk). Here: the
  rest-to-rest 7th-order polynomial s(u) = 35u^4 - 84u^5 + 70u^6 - 20u^7 (zero velocity,
  acceleration and jerk at both ends) from the present position; a go_to's initial velocity
  is taken as zero (a simplification).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

IDLE, FLYING, LANDING, DISABLED = "idle", "flying", "landing", "disabled"


@dataclass(frozen=True)
class Plan:
    state: str = IDLE
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    goal: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0  # [rad]
    t0: float = 0.0
    duration: float = 1.0


def smooth7(u: float) -> float:
    """The rest-to-rest 7th-order blend on [0, 1]."""
    u = min(max(u, 0.0), 1.0)
    return u ** 4 * (35.0 - 84.0 * u + 70.0 * u * u - 20.0 * u ** 3)


def evaluate(plan: Plan, t: float) -> tuple[Plan, np.ndarray | None]:
    """(plan, position setpoint) at ``t``: None when the planner asks the motors off (IDLE)
    or gives nothing (DISABLED); a finished landing goes IDLE."""
    if plan.state in (IDLE, DISABLED):
        return plan, None
    u = (t - plan.t0) / plan.duration
    if plan.state == LANDING and u >= 1.0:
        return dataclasses.replace(plan, state=IDLE), None
    a, b, s = np.array(plan.start), np.array(plan.goal), smooth7(u)
    return plan, a + s * (b - a)


def _position(plan: Plan, t: float, here: np.ndarray) -> np.ndarray:
    if plan.state in (IDLE, DISABLED):
        return np.asarray(here, dtype=float)
    _, p = evaluate(plan, t)
    return np.asarray(here, dtype=float) if p is None else p


def takeoff(plan: Plan, t: float, here: np.ndarray, height: float,
            duration: float) -> tuple[Plan, bool]:
    if plan.state != IDLE:
        return plan, False
    start = tuple(float(c) for c in here)
    return Plan(FLYING, start, (start[0], start[1], height), plan.yaw, t,
                max(duration, 1e-3)), True


def land(plan: Plan, t: float, here: np.ndarray, height: float,
         duration: float) -> tuple[Plan, bool]:
    if plan.state == LANDING:
        return plan, False
    start = tuple(float(c) for c in _position(plan, t, here))
    return Plan(LANDING, start, (start[0], start[1], height), plan.yaw, t,
                max(duration, 1e-3)), True


def go_to(plan: Plan, t: float, here: np.ndarray, goal: np.ndarray, relative: bool,
          yaw: float, duration: float) -> tuple[Plan, bool]:
    start = _position(plan, t, here)
    target = start + np.asarray(goal) if relative else np.asarray(goal, dtype=float)
    return Plan(FLYING, tuple(float(c) for c in start), tuple(float(c) for c in target), yaw,
                t, max(duration, 1e-3)), True


def stop(plan: Plan) -> Plan:
    return dataclasses.replace(plan, state=IDLE)
