"""Crazyflie 2.x physical parameters.

Sources
-------
.. [Foerster] J. Förster, "System Identification of the Crazyflie 2.0 Nano Quadrocopter",
   BSc thesis, ETH Zurich, 2015: mass, inertia (diagonal of the identified tensor), arm
   length, torque-to-thrust ratio, and the PWM-to-thrust map whose value at full PWM gives
   the per-motor thrust limit. The Crazyflie firmware carries the same constants in its
   ``physical_constants`` (inertia 16.6e-6/16.6e-6/29.3e-6 kg m^2, torque/thrust 0.005964552 m,
   arm 0.046 m).
.. [Bitcraze] Crazyflie 2.1 datasheet: 27 g take-off weight, ~60 g maximum total thrust.
"""

from __future__ import annotations

import msgspec

from feswarm.kernel.units import Positive


class QuadParams(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    mass_kg: Positive = 0.027  # [Foerster], [Bitcraze]
    gravity_mps2: Positive = 9.81
    inertia_kgm2: tuple[Positive, Positive, Positive] = (16.6e-6, 16.6e-6, 29.3e-6)  # [Foerster]
    arm_m: Positive = 0.046  # centre to rotor axis [Foerster]
    torque_per_thrust_m: Positive = 0.005964552  # yaw drag torque / thrust [Foerster]
    motor_thrust_max_n: Positive = 0.15  # per motor: 4 x 0.15 N = 61 g [Bitcraze], [Foerster]
    #: Bandwidth of the on-board rate loop (a proportional law on body rates with gyroscopic
    #: feed-forward); a modelling choice for the inner loop of Sec. 2.2, fast against the
    #: outer loop as Assumption 4 asks.
    rate_loop_bandwidth_rps: Positive = 50.0

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_mps2


CRAZYFLIE_2 = QuadParams()
