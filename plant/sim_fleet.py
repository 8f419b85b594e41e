"""The simulated fleets behind the plant's vehicle host (feswarm.host.backend.Fleet).

``SimFleet`` is the plant of Fig. 2.3: every vehicle's nonlinear EoMs (3.1)-(3.2) in closed
loop with its local controller (the LQR of Sec. 3.1.1 or the MPC of Sec. 3.1.2, per vehicle
as the scenario says), integrated with fixed-step RK4, and a simulated position sensor with
Gaussian noise. ``IdealFleet`` is the static map y = u of Sec. 2 with a perfect local
controller: every vehicle is at its guarded setpoint one tick later, for planners alone.
"""

from __future__ import annotations

import logging
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
from feswarm.plant.dynamics import hover_state
from feswarm.plant.excursion import check_excursion
from feswarm.plant.fleet import advance
from numpy.typing import NDArray

from feswarm.control.controllers import build_controllers
from feswarm.control.params import CRAZYFLIE_2, QuadParams
from feswarm.host.backend import Measurement
from feswarm.kernel.counters import HostCounters
from feswarm.kernel.scenario import Scenario, physics_steps

_LOADER = ThreadPoolExecutor(1, thread_name_prefix="load-fused")


def _load_fused(params: QuadParams):
    try:
        from feswarm.plant import fused
    except ImportError as e:  # an environment installed before numba was a dependency
        logging.getLogger("plant").warning("%s: integrating with numpy (slower; reinstall "
                                           "feswarm for the compiled plant)", e)
        return advance
    fused.warm_up(params)
    return fused.advance_fused


class SimulatedFleet:
    """What both simulated fleets share: the core of feswarm.host.backend.Fleet and no
    capability (the simulation starts at hover, the safety layer's descending setpoints
    land it, there is nothing to disarm and no spare), and a simulated position sensor
    with Gaussian noise: one reading per state, drawn when the state is reached (at the
    start and after every ``fly``), so that every ``measure`` of one tick reads the same."""

    lands_at_end = False  # a simulation just stops

    def __init__(self, sc: Scenario, counters: HostCounters | None = None) -> None:
        """``counters``: the process' one counter Struct, the host's too (default: one of
        its own, for a fleet flown alone: a benchmark, a test)."""
        self.sc = sc
        self.ids = sc.ids
        self.counters = HostCounters() if counters is None else counters
        self.rng = np.random.default_rng(sc.plant.seed)
        # A simulation measures every vehicle at every tick: the same read-only flags for
        # every measurement, not two new arrays per tick.
        self._fresh = np.ones(len(self.ids), dtype=bool)
        self._age = np.zeros(len(self.ids))
        self._fresh.setflags(write=False)
        self._age.setflags(write=False)
        self._sensed: NDArray | None = None

    def _sense(self, pos: NDArray) -> None:
        """The sensor's reading of the state just reached (None without noise: the truth)."""
        std = self.sc.plant.noise_std_m
        self._sensed = pos + self.rng.normal(0.0, std, size=pos.shape) if std > 0 else None

    def ready(self) -> None:
        """Return once the fleet can fly without a start-up cost in its first tick."""

    def check_excursion(self) -> float:
        """The worst overshoot of a vehicle past its commanded point [m]; a ScenarioError
        if ``safety.margin_m`` cannot hold it (feswarm.plant.excursion). None here: a
        vehicle is where it was told."""
        return 0.0


class SimFleet(SimulatedFleet):
    """Nonlinear quadcopters pre-stabilized by LQR or MPC; the state ``x`` is (N, 12)."""

    def __init__(self, sc: Scenario, period: float, counters: HostCounters | None = None,
                 params: QuadParams = CRAZYFLIE_2) -> None:
        super().__init__(sc, counters)
        self.params = params
        self.controller, self.lqr, self.mpc = build_controllers(sc, params, period)
        self.period = period
        self.x = hover_state(np.array([v.initial for v in sc.vehicles]),
                             np.array([v.yaw for v in sc.vehicles]))
        self.steps = physics_steps(sc, period)
        self.ideal_inner = sc.plant.inner_loop == "ideal"
        self._sense(self.x[:, 0:3])
        # numba and the compiled sample load on a thread of their own (about a second,
        # mostly in LLVM, which releases the GIL) while the host declares itself and waits
        # for the agents; the first tick waits for it (its exception, if any, is raised
        # there). An ideal plant never loads numba.
        self._fused: Future | None = _LOADER.submit(_load_fused, params)

    def local_controller(self, uav: str) -> str:
        return self.sc.controller_of(self.sc.vehicle(uav))

    def measure(self) -> Measurement:
        return Measurement(self.x[:, 0:3], self.x[:, 3:6], self.x[:, 6:9], self._fresh,
                           self._age, self._sensed)

    def fly(self, sp_pos: NDArray, sp_yaw: NDArray, flying: NDArray, dt: float,
            holding: NDArray | None = None, arriving: NDArray | None = None) -> None:
        # Landing rows fly the safety layer's descending setpoints like any other. The
        # compiled sample; feswarm.plant.fleet.advance is its numpy reference.
        self.ready()
        self.x = self._advance(self.x, sp_pos, sp_yaw, duration=dt, steps=self.steps,
                               controller=self.controller, p=self.params,
                               ideal_inner=self.ideal_inner)
        self._sense(self.x[:, 0:3])
        if self.mpc is not None:  # the MPC counts its solves itself: the status says them
            c, mpc = self.counters, self.mpc
            c.mpc_solves, c.mpc_qp_solves = mpc.solves, mpc.qp_solves
            c.mpc_fallbacks, c.mpc_terminal_outside = mpc.fallbacks, mpc.terminal_outside

    def ready(self) -> None:
        if self._fused is not None:
            self._advance, self._fused = self._fused.result(), None

    def check_excursion(self) -> float:
        # On the compiled sample: ~0.1 s, against seconds in numpy.
        self.ready()
        return check_excursion(self.sc, self.params, self.period, self.lqr, self._advance)


class IdealFleet(SimulatedFleet):
    """Every vehicle exactly at its guarded setpoint one tick later (y^{k+1} = u^k)."""

    def __init__(self, sc: Scenario, period: float,
                 counters: HostCounters | None = None) -> None:
        super().__init__(sc, counters)
        self.pos = np.array([v.initial for v in sc.vehicles], dtype=float)
        self.vel = np.zeros_like(self.pos)
        self.rpy = np.zeros_like(self.pos)
        self.rpy[:, 2] = [v.yaw for v in sc.vehicles]
        self._sense(self.pos)

    def local_controller(self, uav: str) -> str:
        return "ideal"

    def measure(self) -> Measurement:
        return Measurement(self.pos, self.vel, self.rpy, self._fresh, self._age,
                           self._sensed)

    def fly(self, sp_pos: NDArray, sp_yaw: NDArray, flying: NDArray, dt: float,
            holding: NDArray | None = None, arriving: NDArray | None = None) -> None:
        new = np.array(sp_pos, dtype=float)
        self.vel = (new - self.pos) / dt
        self.pos = new
        self.rpy = self.rpy.copy()
        self.rpy[:, 2] = sp_yaw
        self._sense(self.pos)


def make_fleet(sc: Scenario, period: float,
               counters: HostCounters | None = None) -> SimFleet | IdealFleet:
    """The fleet the scenario's ``plant.model`` asks for, counting into ``counters``."""
    return (IdealFleet(sc, period, counters) if sc.plant.model == "ideal"
            else SimFleet(sc, period, counters))
