"""The on-board estimate the stand-in logs and flies on: not the truth.

A modelling choice standing for the firmware's Kalman filter (estimator_kalman.c) fed with
external positions (crtp_localization_service.c extpos/extpose): between motion-capture
frames the estimate is predicted with the vehicle's acceleration (an unbiased IMU; body.py
advance), and at each frame it is corrected toward the measured position, as a Kalman update
with fixed gains does. The measurement is the true position ``pose_latency`` ago plus white
noise (``noise_m``, default 0.5 mm per axis), fused as if current (the firmware's extpos
carries no timestamp): the estimate lags the truth by about the latency. The attitude
estimate is the true attitude.
"""

from __future__ import annotations

import numpy as np

K_POSITION = 0.3  # per frame: the share of the innovation taken into the position
K_VELOCITY_PER_S = 3.0  # [1/s] of innovation into the velocity, per frame at 100 Hz


def correct(est: np.ndarray, measured: np.ndarray, frame_dt_s: float) -> np.ndarray:
    """The estimates (n, 6: position, velocity) after a frame of positions (n, 3)."""
    innovation = measured - est[:, 0:3]
    out = est.copy()
    out[:, 0:3] += K_POSITION * innovation
    out[:, 3:6] += K_VELOCITY_PER_S * (frame_dt_s / 0.01) * innovation
    return out


def measure(true_positions: np.ndarray, noise_m: float, rng: np.random.Generator) -> np.ndarray:
    """Motion-capture positions: the (delayed) truth plus white noise."""
    if noise_m <= 0.0:
        return true_positions.copy()
    return true_positions + rng.normal(0.0, noise_m, true_positions.shape)
