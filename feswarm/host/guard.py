"""The safety layer between a host's intake and its fleet: feswarm.kernel.safety's pure
``guard`` run once per setpoint tick on the host's vehicles, each mode change reported as a
vehicle status and each separation stop counted (the first of each vehicle logged); and
every vehicle's mode changes counted by the mode entered (``count_mode``, whoever changed
it)."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from feswarm.kernel import wire
from feswarm.kernel.counters import HostCounters
from feswarm.kernel.safety import MODES, GuardState, change_cause, guard
from feswarm.kernel.scenario import Scenario

log = logging.getLogger("host")

#: A vehicle's mode change said: (uav, mode, cause, t) (the host's ``vehicle_status``).
Report = Callable[[str, wire.Mode, wire.Cause, float], None]


def land_mask(n: int, land: dict[int, wire.Cause] | None) -> NDArray | None:
    """The rows of ``land`` as a mask over ``n`` rows; None if there are none."""
    if not land:
        return None
    mask = np.zeros(n, dtype=bool)
    mask[list(land)] = True
    return mask


def count_mode(c: HostCounters, mode: wire.Mode) -> None:
    """One vehicle's entry into ``mode``, counted by the mode entered."""
    if mode is wire.Mode.FLY:
        c.safety_fly += 1
    elif mode is wire.Mode.HOLD:
        c.safety_hold += 1
    elif mode is wire.Mode.LAND:
        c.safety_land += 1
    elif mode is wire.Mode.LANDED:
        c.safety_landed += 1
    elif mode is wire.Mode.REFUSED:
        c.safety_refused += 1
    else:
        c.safety_lost += 1


class SafetyLayer:
    """Sec. 5's safety layer for one host (flying region FR with its margin, speed limit,
    setpoint lease, separation, emergency stop), with what it does said and counted."""

    def __init__(self, sc: Scenario, *, estop: threading.Event, counters: HostCounters,
                 report: Report) -> None:
        self.limits = sc.safety
        self._box = sc.box  # built once: Scenario.box makes a new Box per call
        self.estop, self.counters, self.report = estop, counters, report
        self._separation_said: set[str] = set()  # vehicles whose separation stop was logged

    def guarded(self, state: GuardState, *, t: float, dt: float, ids: list[str],
                wanted: NDArray, fresh: NDArray, measured: NDArray, end: bool = False,
                land: dict[int, wire.Cause] | None = None) -> tuple[GuardState, NDArray]:
        """One tick of feswarm.kernel.safety for the vehicles ``ids``, its mode changes
        reported; ``end``: the run is over, land (as an emergency stop would); ``land``:
        rows to land and why (one vehicle's command, feswarm.host.commands)."""
        estop = self.estop.is_set()
        box = self._box
        before = state.stopped
        state, sp_pos, changes = guard(state, t=t, dt=dt, wanted=wanted, fresh=fresh,
                                       measured=measured, lo=box.lo, hi=box.hi,
                                       limits=self.limits, estop=estop or end,
                                       land=land_mask(len(ids), land))
        if state.stopped.any():
            self.counters.separation_stops += int(state.stopped.sum())
            self._say_stopped([ids[j] for j in np.flatnonzero(state.stopped & ~before)])
        for j, old, new in changes:
            cause = change_cause(old, new, estop=estop, end=end)
            if land and j in land and MODES[new] == wire.Mode.LAND and not (estop or end):
                cause = land[j]
            self.report(ids[j], MODES[new], cause, t)
        return state, sp_pos

    def _say_stopped(self, uavs: list[str]) -> None:
        for uav in uavs:
            if uav not in self._separation_said:
                self._separation_said.add(uav)
                log.warning("%s: stopped %.2f m from another vehicle (min_separation_m): its "
                            "setpoints would bring it closer (further stops are counted as "
                            "separation_stops, not logged)", uav,
                            self.limits.min_separation_m)
