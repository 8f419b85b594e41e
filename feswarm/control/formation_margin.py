r"""The formation's delay margin: PPGD (Algorithm 1) closed through the followers' sampled,
delayed loops (feswarm.control.vehicle_margin).

**The formation's loop** (``formation_delay_margin_s``). A follower's setpoint is not an
input from outside: its agent computes it from the poses (Algorithm 1, one step per pose in
realtime, on the pose of tick k for tick k + 1), so PPGD closes a second loop through the
vehicles' setpoint-to-position response. With the projections inactive (small motions:
inside the region, steps under nu) the followers' setpoints are
s^{k+1} = (I - mu L^II) y_I^k - mu L^MI y_M^k; L^II is symmetric, so in its eigenvectors the
loop is one scalar feedback per mode, of gain g = 1 - mu lambda_i(L^II), around each
vehicle's sampled, delayed loop (``formation_matrix``). A negative g is a negative feedback
through the vehicle's resonance: on the seed's path graph at mu = 0.5, g = -0.707 (f2
against f1 and f3) on the height, whose closed loop with the delay peaks near 2 Hz, leaves
stability at 28.7 ms with 30 ms of motor lag, where the vehicle alone keeps 42.9 ms.
``latency_limit_s`` (feswarm.control.delay_margin) holds the declared latency to half of
both.
Pure functions over numpy arrays; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from feswarm.control.params import CRAZYFLIE_2, QuadParams
from feswarm.control.sampled_loop import closed_loop_matrices, spectral_radius
from feswarm.control.vehicle_margin import (
    BRIDGE_VELOCITY_TAU_S,
    ControllerKind,
    Loop,
    first_unstable_latency,
    rates_loop,
)
from feswarm.kernel.scenario import Scenario, ScenarioError
from feswarm.math.graph import laplacian_blocks

#: The formation margin's safety factor: the declared latency may be at most this share of
#: it, as of the single vehicle's margin (``latency_limit_s``). See ``latency_limit_s``.
FORMATION_SAFETY = 0.5


def ppgd_mode_gains(sc: Scenario) -> NDArray:
    r"""The gains of PPGD's linear iteration per mode, sorted: the eigenvalues of
    I - mu L^II (Algorithm 1 with the gradient (4.5) and no active projection: the followers'
    setpoints are z^{k+1} = (I - mu L^II) y_I^k - mu L^MI y_M^k; the masters' positions are an
    input of that loop, not part of it). L^II is symmetric (feswarm.math.graph.laplacian_blocks,
    as Lemma 9's check in feswarm.kernel.assumptions builds it), so the gains are real and the
    loop decouples into one scalar loop per eigenvector."""
    l_ii, _ = laplacian_blocks(sc.followers, sc.masters, [(a, b) for a, b in sc.graph.edges])
    return np.sort(1.0 - sc.planner.mu * np.linalg.eigvalsh(l_ii))


def formation_matrix(loop: Loop, latency_s: float, gain: float, *,
                     planner_delay_ticks: int = 1, axes: tuple[int, ...] = (0, 1, 2)
                     ) -> NDArray:
    r"""The transition matrix over one pose period of one vehicle's sampled, delayed loop
    (``Loop``) in feedback with one mode of the planner: the setpoint of tick k is
    ``gain`` times the vehicle's measured position of tick k - ``planner_delay_ticks`` on
    ``axes`` (the others held at the hover point), the planner stepping once per pose.

    State (z_k, r_k): z_k the loop's (``closed_loop_matrices``), and r_k = (o_{k-1}, ..,
    o_{k-D}) the planner's answers on their way, o_j = g P_A y_j, D = ``planner_delay_ticks``;
    s_k = P_A^T o_{k-D} drives the law through Ds:

    .. math:: z_{k+1} = M z_k + W D_s P_A^T o_{k-D}, \quad o_k = g P_A C z_k.

    D = 0 is an answer within the tick (s_k = g P_A^T P_A y_k). The measured position is the
    one the vehicle's own law reads (the first three states: the loop's delay sits on its
    input, so the measurement is the pose the bridge forwards to the agent as it flies it).
    """
    if planner_delay_ticks < 0:
        raise ValueError(f"planner_delay_ticks: {planner_delay_ticks} is not >= 0")
    if not axes or any(a not in (0, 1, 2) for a in axes):
        raise ValueError(f"axes: {axes} is not a non-empty subset of (0, 1, 2)")
    m, w = closed_loop_matrices(loop.a, loop.b, loop.law, period_s=loop.period_s,
                                latency_s=latency_s)
    nz, na, dp = m.shape[0], len(axes), planner_delay_ticks
    pa = np.zeros((na, 3))
    pa[np.arange(na), list(axes)] = 1.0
    feed = w @ loop.law.ds @ pa.T                # (nz, na): o -> z_{k+1}
    measure = gain * pa                          # (na, nz): z_k -> o_k, on p = z[0:3]
    if dp == 0:
        out = m.copy()
        out[:, 0:3] += feed @ measure
        return out
    out = np.zeros((nz + dp * na, nz + dp * na))
    out[:nz, :nz] = m
    out[:nz, nz + (dp - 1) * na:] = feed         # o_{k-D}, the register's last slot
    out[nz:nz + na, 0:3] = measure               # o_k into the first slot
    for j in range(1, dp):
        out[nz + j * na:nz + (j + 1) * na, nz + (j - 1) * na:nz + j * na] = np.eye(na)
    return out


@dataclass(frozen=True)
class FormationLoop:
    """The vehicles' loop (``Loop``, the same for every follower: the law is flown in each
    one's heading frame, and the vehicle is symmetric in x and y, so a heading rotates the
    horizontal loop into itself) closed through every mode ``gains`` of the planner."""

    loop: Loop
    gains: tuple[float, ...]
    planner_delay_ticks: int = 1
    axes: tuple[int, ...] = (0, 1, 2)

    @property
    def period_s(self) -> float:
        return self.loop.period_s

    def mode_radii(self, latency_s: float) -> list[float]:
        return [spectral_radius(formation_matrix(
            self.loop, latency_s, g, planner_delay_ticks=self.planner_delay_ticks,
            axes=self.axes)) for g in self.gains]

    def spectral_radius(self, latency_s: float) -> float:
        """The worst mode's spectral radius."""
        return max(self.mode_radii(latency_s))


def formation_loop(sc: Scenario, *, controller: ControllerKind, motor_lag_s: float,
                   period_s: float, planner_delay_ticks: int = 1,
                   velocity_tau_s: float | None = BRIDGE_VELOCITY_TAU_S,
                   axes: tuple[int, ...] = (0, 1, 2), p: QuadParams = CRAZYFLIE_2
                   ) -> FormationLoop:
    """The formation scenario's followers in rates mode with PPGD closed through them
    (``formation_matrix``), per mode of ``ppgd_mode_gains``. A ScenarioError for a scenario
    that is not a PPGD formation."""
    if sc.kind != "formation":
        raise ScenarioError(f"`kind`: {sc.kind!r}: the formation's loop is PPGD's "
                            "(Algorithm 1), of a formation")
    loop = rates_loop(sc, controller=controller, motor_lag_s=motor_lag_s, period_s=period_s,
                      p=p, velocity_tau_s=velocity_tau_s)
    gains = tuple(float(g) for g in ppgd_mode_gains(sc))
    # Modes of equal gain have equal loops: each once.
    unique = tuple(sorted({round(g, 12) for g in gains}))
    return FormationLoop(loop, unique, planner_delay_ticks, tuple(axes))


def formation_delay_margin_s(sc: Scenario, *, controller: ControllerKind, motor_lag_s: float,
                             period_s: float, planner_delay_ticks: int = 1,
                             velocity_tau_s: float | None = BRIDGE_VELOCITY_TAU_S,
                             axes: tuple[int, ...] = (0, 1, 2), max_s: float = 0.2,
                             p: QuadParams = CRAZYFLIE_2) -> float:
    """The formation's delay margin [s]: the smallest pose-to-motor latency at which the
    worst mode of the followers' loop through PPGD (``formation_loop``) has spectral radius
    1, to ``RESOLUTION_S`` (``first_unstable_latency``). A mode of gain 0 (the seed has
    one) is the single vehicle's loop; in general a mode may also be more stable than the
    vehicle alone, so ``latency_limit_s`` takes both margins."""
    return first_unstable_latency(
        formation_loop(sc, controller=controller, motor_lag_s=motor_lag_s, period_s=period_s,
                       planner_delay_ticks=planner_delay_ticks, velocity_tau_s=velocity_tau_s,
                       axes=axes, p=p), max_s=max_s)
