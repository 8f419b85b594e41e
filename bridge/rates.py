"""Rates mode: the thesis' own chain on Crazyflies (Sec. 2.2 and 5.1). Per vehicle, the
off-board local controller of Chapter 3 (feswarm.control: the LQR or the MPC, exactly as the
simulated plant builds them from the scenario) turns the measured state and the guarded
setpoint into a collective thrust and body-rate references, and the firmware's rate loop
flies them. Pure functions and one class holding the controllers; the fleet sends.

- **Velocity** (the pose has none): the finite difference of successive positions over their
  own timestamps (the firmware's log milliseconds, or the motion-capture frames' arrival),
  low-passed to first order with time constant ``VELOCITY_TAU_S`` (10 ms; exactly discretized for
  each sample's interval): about tau plus half a sample of lag. A gap longer than
  ``VELOCITY_GAP_S`` restarts the filter on the next difference.
- **Attitude**: roll, pitch and yaw of the on-board estimate (its log block), whatever gives
  the position.
- **Hover**: the command adds, per vehicle, the hover thrust measured on it (the firmware's
  own ``controller.cmd_thrust`` while its PID hovers after take-off, read through the
  vehicle's thrust map) less the nominal vehicle's m g, and an integral of the height error
  while it is within ``HEIGHT_I_BAND_M`` (gain ``HEIGHT_KI_PER_KZ`` times the LQR's height
  gain: about a 2 s integral time, bounded to ``HEIGHT_I_MAX`` of the nominal hover thrust),
  so that a vehicle heavier than the design, or a map a little off, does not sit low (the
  LQR has no integral action).
- **Limits**, before anything is sent: thrust within [the larger of ``plant.mpc.thrust_min_n``
  and twice the firmware's compensation floor (feswarm.bridge.platforms.min_command_thrust_n),
  the firmware's and the battery's ceiling] (feswarm.bridge.thrust, per vehicle's map); each
  body rate within ``plant.mpc.rate_max_rps``; tilt: a roll or pitch rate that would take the
  vehicle past ``plant.mpc.tilt_max_deg`` is cut to the one that brings it back to the limit
  within ``TILT_TAU_S``. The MPC meets the same limits by construction; the LQR does not.
- **Wire**: the generic commander's MANUAL setpoint (crazyflie-firmware
  ``crtp_commander_generic.c`` manualDecoder, from release 2025.09: ``'<BfffHB'`` = type 11,
  roll, pitch, yaw rate, raw 16-bit thrust, rate flag) with the rate flag set: roll and pitch
  are body rates for this packet only, so a bridge killed in flight leaves no rate-mode
  parameter behind. roll = w_x, pitch = -w_y (the PID's rate loop tracks -gyro.y to it, as
  cflib's ``send_setpoint_manual`` negates pitch), yaw rate = w_z (not inverted, unlike the
  legacy RPYT packet; the PID integrates it into a yaw setpoint), all in deg/s; the thrust is
  the 16-bit command of the vehicle's map (feswarm.bridge.thrust). Only the PID controller
  (``stabilizer.controller`` 1) flies rate setpoints as rates: the fleet sets it.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
from feswarm.bridge.platforms import ThrustMap, min_command_thrust_n
from feswarm.bridge.thrust import max_thrust_n, thrust_command
from numpy.typing import NDArray

from feswarm.control.controllers import build_controllers
from feswarm.control.delay_margin import BRIDGE_VELOCITY_TAU_S
from feswarm.control.params import CRAZYFLIE_2, QuadParams
from feswarm.kernel.scenario import Scenario

VELOCITY_TAU_S = BRIDGE_VELOCITY_TAU_S  # the certificate's loop is the one flown
VELOCITY_GAP_S = 0.1
TILT_TAU_S = 0.05
HEIGHT_KI_PER_KZ = 0.5  # 1/s: the height integral's gain over the LQR's height gain
HEIGHT_I_MAX = 0.25  # of the nominal hover thrust
#: The height integral runs only while the height error is within this [m]. The measured
#: hover thrust takes the bulk (a 2 % thrust error sits about 3 mm low); an integral that
#: also ran on the LQR's lag behind a moving setpoint stored that lag as thrust and
#: overshot when the setpoint stopped, and on a follower it integrated the planner's own
#: steps: a second, slow integrator in Algorithm 1's loop (measured in process on the
#: firmware stand-in: the seed formation 17.7 mm at 16 s with it ungated, 1.3-2.3 mm gated
#: at 2-3 mm, 1.7 mm without it).
HEIGHT_I_BAND_M = 0.003
HOVER_RANGE = (0.6, 1.6)  # a measured hover thrust outside these shares of nominal: not used
#: The PID controller (crazyflie-firmware controller.h: ControllerTypePID), the only one that
#: flies a rate setpoint's roll and pitch as rates.
PID_CONTROLLER = {"stabilizer.controller": 1}
MANUAL_TYPE = 11  # crtp_commander_generic.c: manualType


def filtered_velocity(v: NDArray | None, p_prev: NDArray | None, dt: float, p: NDArray
                      ) -> NDArray | None:
    """The velocity estimate after position ``p``, ``dt`` seconds after ``p_prev``: the
    finite difference low-passed (first order, ``VELOCITY_TAU_S``); None until two
    positions are in."""
    if p_prev is None or dt <= 0.0:
        return v
    diff = (p - p_prev) / dt
    if v is None or dt > VELOCITY_GAP_S:
        return diff
    a = 1.0 - math.exp(-dt / VELOCITY_TAU_S)
    return v + a * (diff - v)


@dataclass(frozen=True)
class Limits:
    thrust_min_n: float
    rate_max_rps: NDArray  # (3,)
    tilt_max_rad: float

    @classmethod
    def of(cls, sc: Scenario) -> Limits:
        m = sc.plant.mpc
        return cls(m.thrust_min_n, np.array(m.rate_max_rps, dtype=float),
                   math.radians(m.tilt_max_deg))


def limited(thrust: NDArray, rates: NDArray, rpy: NDArray, lim: Limits, thrust_max: NDArray,
            thrust_min: NDArray | None = None) -> tuple[NDArray, NDArray, NDArray]:
    """(thrust, rates, which rows were limited) within ``lim``; ``thrust_max`` (and
    ``thrust_min``, default the limits') per row."""
    t = np.clip(thrust, lim.thrust_min_n if thrust_min is None else thrust_min, thrust_max)
    w = rates.copy()
    tilt = rpy[:, 0:2]
    w[:, 0:2] = np.clip(w[:, 0:2], (-lim.tilt_max_rad - tilt) / TILT_TAU_S,
                        (lim.tilt_max_rad - tilt) / TILT_TAU_S)
    w = np.clip(w, -lim.rate_max_rps, lim.rate_max_rps)
    hit = (t != thrust) | np.any(w != rates, axis=1)
    return t, w, hit


def manual_rate_setpoint(thrust_n: float, rates: NDArray, m: ThrustMap) -> bytes:
    """The MANUAL generic setpoint's payload (port 7, channel 0), rate flag set, for a
    body-rate reference w [rad/s] and a collective thrust [N] on a vehicle of map ``m``."""
    return struct.pack("<BfffHB", MANUAL_TYPE, math.degrees(rates[0]),
                       -math.degrees(rates[1]), math.degrees(rates[2]),
                       thrust_command(thrust_n, m), 1)


class RatesPilot:
    """The scenario's local controllers for the vehicles ``ids`` (rows of the scenario's
    vehicles: the controllers are built for all, as the plant's are), at ``period``, with
    each vehicle's thrust map, measured hover thrust and height integral."""

    def __init__(self, sc: Scenario, ids: list[str], period: float,
                 params: QuadParams = CRAZYFLIE_2) -> None:
        self.sc, self.params, self.period = sc, params, period
        self.controller, self.lqr, self.mpc = build_controllers(sc, params, period)
        self.fly_only(ids)
        self.limits = Limits.of(sc)
        self.limited = 0
        self.maps: dict[str, ThrustMap] = {}  # set at connect (feswarm.bridge.platforms)
        self.hover_n: dict[str, float] = {}  # measured after take-off; nominal until then
        self.height_i: dict[str, float] = {}  # the height integral's thrust [N]
        # The LQR's thrust per metre of height error: the integral's gain follows from it.
        self.height_ki = HEIGHT_KI_PER_KZ * abs(float(self.lqr.gain[0, 2]))
        n = len(sc.vehicles)
        # Vehicles not flown by this bridge sit at hover on their setpoint: zero error.
        self._x = np.zeros((n, 12))
        self._sp = np.array([v.initial for v in sc.vehicles], dtype=float).reshape(-1, 3)
        self._yaw = np.array([v.yaw for v in sc.vehicles], dtype=float)
        self._x[:, 0:3] = self._sp
        self._x[:, 8] = self._yaw

    def fly_only(self, ids: list[str]) -> None:
        """The rows flown after the pre-flight check."""
        self.ids = list(ids)
        self.rows = np.array([self.sc.ids.index(i) for i in ids], dtype=int)

    def bind(self, uav: str, m: ThrustMap, former: str | None = None) -> None:
        """``uav`` flies with thrust map ``m`` from now on, a vehicle whose hover thrust
        and height integral are yet to be found (``former``: the id it was prepared
        under, a spare's, forgotten)."""
        if former is not None:
            self.maps.pop(former, None)
        self.maps[uav] = m
        self.hover_n.pop(uav, None)
        self.height_i.pop(uav, None)

    def kind(self, uav: str) -> str:
        return self.sc.controller_of(self.sc.vehicle(uav))

    def set_hover(self, uav: str, thrust_n: float) -> str | None:
        """Take ``thrust_n`` as the vehicle's hover thrust, or say why not (outside
        HOVER_RANGE of the nominal: a misread, not a vehicle this controller should fly)."""
        nominal = self.params.hover_thrust_n
        lo, hi = HOVER_RANGE
        if not lo * nominal <= thrust_n <= hi * nominal:
            return (f"measured hover thrust {thrust_n:.3f} N is outside {lo:g}-{hi:g} x the "
                    f"nominal {nominal:.3f} N")
        self.hover_n[uav] = thrust_n
        return None

    def command(self, pos: NDArray, vel: NDArray, rpy: NDArray, sp_pos: NDArray,
                sp_yaw: NDArray, vbat: list[float | None], active: NDArray | None = None
                ) -> tuple[NDArray, NDArray]:
        """Thrust [N] and body rates [rad/s], limited, for the flown rows (``self.ids``);
        the height integral runs on the ``active`` rows (those flown in rates now)."""
        x, sp, yaw, r = self._x.copy(), self._sp.copy(), self._yaw.copy(), self.rows
        x[r, 0:3], x[r, 3:6], x[r, 6:9] = pos, vel, rpy
        sp[r], yaw[r] = sp_pos, sp_yaw
        thrust, rates = self.controller.command(x, sp, yaw)
        thrust = thrust[r].copy()
        nominal = self.params.hover_thrust_n
        bound = HEIGHT_I_MAX * nominal
        for j, i in enumerate(self.ids):
            e = float(sp_pos[j, 2] - pos[j, 2])
            if (active is None or active[j]) and abs(e) < HEIGHT_I_BAND_M:
                self.height_i[i] = float(np.clip(
                    self.height_i.get(i, 0.0) + self.height_ki * e * self.period, -bound,
                    bound))
            thrust[j] += self.hover_n.get(i, nominal) - nominal + self.height_i.get(i, 0.0)
        maps = [self.maps[i] for i in self.ids]
        ceiling = np.array([max_thrust_n(v, m) for v, m in zip(vbat, maps)])
        floor = np.array([max(self.limits.thrust_min_n, min_command_thrust_n(m))
                          for m in maps])
        thrust, rates, hit = limited(thrust, rates[r], rpy, self.limits, ceiling, floor)
        self.limited += int(hit.sum())
        return thrust, rates
