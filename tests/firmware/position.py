"""The stand-in for the firmware's position controller: the project's LQR (feswarm.control.lqr,
the scenarios' weights) on the on-board estimate, plus integral action on the height.

What the firmware does (src/modules/src/position_controller_pid.c, platform_defaults_cf2.h,
facts): cascaded PIDs, position to velocity to attitude and thrust, at POSITION_RATE 100 Hz,
with integrators on z position (PID_POS_Z_KI 0.5) and z velocity (PID_VEL_Z_KI 15) and a
thrust base (PID_VEL_THRUST_BASE 36000, cf21bl 30000) in command units: its hover command
converges to whatever the vehicle needs, heavier or not, and ``controller.cmd_thrust`` logs
it. The stand-in keeps those properties and not the PIDs' dynamics:

- the LQR's total thrust [N] and body-rate references [rad/s] at 100 Hz; the rates are
  handed to the firmware's rate PID (pid.py) as setpoints in the PID's convention
  (roll, -pitch, yaw in deg/s);
- the thrust in newtons turned into the 16-bit command by the firmware's own belief of the
  map (c = 65535 F / (4 THRUST_MAX), or the 60 g model), plus an integrator on the height
  error in command units, so that the hover command converges to the true one of a vehicle
  of any mass. Its gain: the LQR's own height gain over an integral time of 2 s,
  clamped to +-40 % of the nominal hover command; reset with the firmware's PIDs (motors
  off, zero thrust).
"""

from __future__ import annotations

import msgspec
import numpy as np

from feswarm.control.lqr import LqrController
from feswarm.control.params import CRAZYFLIE_2, QuadParams
from feswarm.kernel.scenario import Lqr
from tests.firmware.constants import MAP_GRAMS60, MAP_NONE, Firmware

UINT16_MAX = 65535.0
INTEGRAL_TIME_S = 2.0
INTEGRAL_SHARE = 0.4


def newtons_per_command(fw: Firmware) -> float:
    """Total thrust [N] the firmware believes one command unit (on all four motors) asks."""
    tm = fw.thrust_map
    if tm.kind == MAP_GRAMS60:
        return 4 * 60.0 / 65536.0 * 9.81e-3
    if tm.kind == MAP_NONE:
        return 4 * 0.1625 / UINT16_MAX  # no map: the 2025.09 brushless THRUST_MAX as a scale
    return 4 * tm.thrust_max_n / UINT16_MAX


class PositionStandIn:
    """The LQR for every vehicle of a world (one nominal model: the bridge's 27 g)."""

    def __init__(self, params: QuadParams = CRAZYFLIE_2) -> None:
        self.lqr = LqrController.from_weights(params, **msgspec.structs.asdict(Lqr()))
        self.params = params
        self.kz = float(self.lqr.gain[0, 2])  # N per m of height error

    def command(self, x: np.ndarray, sp_pos: np.ndarray, sp_yaw: np.ndarray,
                integ: np.ndarray, n_per_cmd: np.ndarray, dt: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(thrust commands (n,), rate setpoints (n, 3) deg/s in the PID's convention, the
        integrators (n,) after this step) for estimates ``x`` (n, 12)."""
        thrust_n, w = self.lqr.command(x, sp_pos, sp_yaw)
        hover_cmd = self.params.hover_thrust_n / n_per_cmd
        ki_cmd = self.kz / INTEGRAL_TIME_S / n_per_cmd  # command per m s
        integ = np.clip(integ + ki_cmd * (sp_pos[:, 2] - x[:, 2]) * dt,
                        -INTEGRAL_SHARE * hover_cmd, INTEGRAL_SHARE * hover_cmd)
        cmd = np.clip(thrust_n / n_per_cmd + integ, 0.0, UINT16_MAX)
        rates = np.degrees(np.column_stack([w[:, 0], -w[:, 1], w[:, 2]]))
        return cmd, rates, integ
