"""The coverage planner of one agent (Sec. 4.2, Algorithm 3): the shell around the core.

Each step: the newest demand density from the density driver, the exact Voronoi cell from
spatial sensing (Algorithm 2 over agents/sensing.py), one Lloyd step (4.14) at the measured
position. In 2D the cell lives in the plane z = altitude and the setpoint holds that height.
"""

from __future__ import annotations

import logging
import threading

import numpy as np
import zenoh

from feswarm.agents.coverage import adjustable_radius_cell, lloyd_step
from feswarm.agents.sensing import NeighbourSensing
from feswarm.kernel import wire
from feswarm.kernel.demand import mixture_from_message
from feswarm.math.density import GaussianMixture
from feswarm.kernel.inbox import Members
from feswarm.kernel.scenario import Scenario
from feswarm.math.voronoi import CoincidentAgents

log = logging.getLogger("agent")

#: Algorithm 2's closing line, r_i <- 2 max ||u_i - q||, with a little room so that the next
#: step, a few millimetres on, does not have to enlarge it again.
NEXT_RADIUS_FACTOR = 2.1


class DensityInbox:
    """The newest valid density (by version), strictly decoded and checked."""

    def __init__(self, dims: int, rejects: wire.Rejects) -> None:
        self.dims, self.rejects = dims, rejects
        self.rho: GaussianMixture | None = None
        self.version = -1
        self.updates = 0
        self.ready = threading.Event()

    def on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        msg = wire.decode(wire.Density, sample.payload.to_bytes(), key, self.rejects)
        if msg is None:
            return
        if msg.version < self.version:
            self.rejects.reject("Density: stale", key, f"version {msg.version} after "
                                f"{self.version}")
            return
        if msg.version == self.version:
            return  # the driver's heartbeat
        try:
            rho = mixture_from_message(msg, self.dims)
        except ValueError as e:
            self.rejects.reject("Density: not positive definite", key, str(e))
            return
        self.rho, self.version = rho, msg.version  # one assignment each: read lock-free
        self.updates += 1
        self.ready.set()


class CoveragePlanner:
    def __init__(self, sc: Scenario, session: zenoh.Session, me: str, rejects: wire.Rejects,
                 alive: Members, counters: dict[str, int], held: list) -> None:
        cov = sc.coverage
        self.d = cov.dims
        self.altitude = cov.altitude_m
        self.lo = np.array(sc.region.lo)[:self.d]
        self.hi = np.array(sc.region.hi)[:self.d]
        self.nu = sc.planner.nu
        self.r = cov.r0_m
        self.counters = counters
        counters.update(radius_enlargements=0, coincident=0, sensed=0)
        self.density = DensityInbox(self.d, rejects)
        held.append(session.declare_subscriber(wire.key_density(sc.name),
                                               self.density.on_sample))
        self.sensing = NeighbourSensing(session, sc, me, rejects, alive)

    def wait_for_density(self, timeout: float) -> bool:
        return self.density.ready.wait(timeout)

    def step(self, own: wire.Pose, lockstep: bool) -> np.ndarray:
        p = np.array(own.pos)
        y = p[:self.d]
        rho = self.density.rho
        try:
            cell = adjustable_radius_cell(
                y, lambda r: self.sensing.sense(p, r, own, lockstep), self.lo, self.hi,
                r0=self.r)
        except CoincidentAgents as e:
            # Two vehicles at one point have no cells: hold, and let the plant's or the
            # bridge's safety layer keep them apart; the next step will see them apart.
            self.counters["coincident"] += 1
            if self.counters["coincident"] == 1:
                log.warning("%s; holding position", e)
            return self._setpoint(np.clip(y, self.lo, self.hi))
        self.counters["radius_enlargements"] += cell.enlargements
        self.counters["sensed"] = len(cell.neighbours)
        self.r = NEXT_RADIUS_FACTOR * cell.reach
        self.sensing.settle(p, cell.radius)
        target = lloyd_step(y, cell.vertices, rho, nu=self.nu, lo=self.lo, hi=self.hi)
        return self._setpoint(target)

    def _setpoint(self, target: np.ndarray) -> np.ndarray:
        return target if self.d == 3 else np.array([target[0], target[1], self.altitude])

    def counters_now(self) -> dict[str, int]:
        s = self.sensing
        return {"inbound_poses": s.inbound, "space_queries": s.queries,
                "resubscriptions": s.resubscriptions, "sensing_misses": s.misses,
                "density_updates": self.density.updates}

    def take_report(self) -> str:
        return ""  # a lost neighbour is not news in coverage: the cells re-partition

    def close(self) -> None:
        self.sensing.close()
