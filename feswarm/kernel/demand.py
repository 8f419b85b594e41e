"""The demand density rho(q, t) of a coverage scenario (Sec. 5.4), its wire form, and back.

A scenario's demand is a Gaussian mixture whose components move through keyframes (mean,
axis standard deviations, rotation about z), linearly in time and held outside the
keyframes' span, plus a uniform background. The density driver publishes ``density_at(t)``;
agents and the monitor turn the message back into a ``GaussianMixture`` over the coverage
space (the x, y marginal in 2D). Pure functions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from feswarm.kernel import wire
from feswarm.kernel.scenario import Demand, Keyframe
from feswarm.math.density import GaussianMixture

_UPPER = (np.array([0, 0, 0, 1, 1, 2]), np.array([0, 1, 2, 1, 2, 2]))


def keyframe_cov(k: Keyframe) -> NDArray[np.float64]:
    """Sigma = R_z(yaw) diag(std^2) R_z(yaw)^T."""
    a = np.deg2rad(k.yaw_deg)
    rot = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0, 0, 1.0]],
                   dtype=np.float64)
    cov: NDArray[np.float64] = rot @ np.diag(np.square(k.std)) @ rot.T
    return cov


def component_at(keyframes: list[Keyframe],
                 t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Mean (3,) and covariance (3, 3) at time t: mean, std and yaw interpolated linearly
    between the keyframes around t, the first or last one held outside them."""
    times = np.array([k.t for k in keyframes])
    if t <= times[0] or len(keyframes) == 1:
        k = keyframes[0] if t <= times[0] else keyframes[-1]
        return np.array(k.mean), keyframe_cov(k)
    if t >= times[-1]:
        return np.array(keyframes[-1].mean), keyframe_cov(keyframes[-1])
    j = int(np.searchsorted(times, t, side="right"))
    a, b = keyframes[j - 1], keyframes[j]
    s = (t - a.t) / (b.t - a.t)
    mid = Keyframe(t=t, mean=tuple((1 - s) * np.array(a.mean) + s * np.array(b.mean)),
                   std=tuple((1 - s) * np.array(a.std) + s * np.array(b.std)),
                   yaw_deg=(1 - s) * a.yaw_deg + s * b.yaw_deg)
    return np.array(mid.mean), keyframe_cov(mid)


def demand_message(demand: Demand, t: float, *, sender: str, seq: int,
                   version: int) -> wire.Density:
    comps = []
    for c in demand.components:
        mean, cov = component_at(c.keyframes, t)
        comps.append(wire.GaussianComponent(weight=c.weight, mean=tuple(mean.tolist()),
                                            cov=tuple(cov[_UPPER].tolist())))
    return wire.Density(sender=sender, seq=seq, t=t, version=version, components=comps,
                        uniform=demand.uniform)


def mixture_from_message(msg: wire.Density, dims: int) -> GaussianMixture:
    """The density over the coverage space; raises ValueError naming the component whose
    covariance is not positive definite (a decoded message can still carry one)."""
    k = len(msg.components)
    weights = np.array([c.weight for c in msg.components], dtype=float)
    means = np.array([c.mean for c in msg.components], dtype=float).reshape(k, 3)[:, :dims]
    covs = np.zeros((k, 3, 3))
    for n, c in enumerate(msg.components):
        covs[n][_UPPER] = c.cov
        covs[n] = covs[n] + np.triu(covs[n], 1).T
    covs = covs[:, :dims, :dims]
    for n in range(k):
        try:
            np.linalg.cholesky(covs[n])
        except np.linalg.LinAlgError:
            raise ValueError(f"components[{n}].cov is not positive definite") from None
    return GaussianMixture(weights, means, covs, msg.uniform)


def density_at(demand: Demand, t: float, dims: int) -> GaussianMixture:
    """rho(., t) over the coverage space, straight from the scenario (the monitor's truth)."""
    return mixture_from_message(demand_message(demand, t, sender="scenario", seq=0,
                                               version=0), dims)
