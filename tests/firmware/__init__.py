"""A model of crazyflie-firmware for the hardware-in-the-loop stand-in (tests/hil_crazyflie.py).

Written from the firmware's documented behaviour and constants, read at its release tags in
bitcraze/crazyflie-firmware (each module cites file@tag); none of its code is copied. The
modules are pure: typed functions over numpy arrays (the loop kernels compiled with numba),
and small frozen state records for the supervisor and the high-level planner.

- ``constants``: per platform (cf21: Crazyflie 2.1 with 2.1+ propellers, cf21kit: with the
  thrust-upgrade kit, cf21bl: Crazyflie 2.1 Brushless) and per release: thrust maps, gains,
  arming, protocol version.
- ``filters``: the gyro's second-order Butterworth low-pass (lpf2p) at 80 Hz.
- ``pid``: the PID object, the attitude and attitude-rate cascade of controller_pid.c.
- ``mellinger``: what controller_mellinger.c does with attitude and rate setpoints.
- ``mixer``: the legacy power distribution, battery compensation, uniform cap, idle thrust,
  and the physical motors and battery the stand-in flies.
- ``supervisor``: the supervisor's state machine (arming, level-out, lock).
- ``planner``: the high-level commander's planner states and its rest-to-rest trajectories.
- ``estimator``: the on-board estimate from delayed, noisy motion capture.
- ``position``: the stand-in for the firmware's position controller (the project's LQR plus
  integral action on height).

This package must not import feswarm.bridge: its constants are its own, so that a wrong map
in the bridge shows.
"""
