"""The simulated fleets behind the plant's vehicle host (feswarm.host.backend.Fleet).

``SimFleet`` is the plant of Fig. 2.3: every vehicle's nonlinear EoMs (3.1)-(3.2) in closed
loop with its local controller (the LQR of Sec. 3.1.1 or the MPC of Sec. 3.1.2, per vehicle
as the scenario says), integrated with fixed-step RK4, and a simulated position sensor with
Gaussian noise. ``IdealFleet`` is the static map y = u of Sec. 2 with a perfect local
controller: every vehicle is at its guarded setpoint one tick later, for planners alone.
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
from feswarm.plant.dynamics import hover_state
from feswarm.plant.excursion import check_excursion
from feswarm.plant.fleet import advance
from numpy.typing import NDArray

from feswarm.control.controllers import build_controllers
from feswarm.control.params import CRAZYFLIE_2, QuadParams
from feswarm.host.backend import Measurement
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
    """What both simulated fleets share: a simulated position sensor with Gaussian noise,
    no take-off (the simulation starts at hover), and landing only through the safety
    layer's descending setpoints (there is nothing to disarm)."""

    lands_at_end = False  # a simulation just stops

    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        self.ids = sc.ids
        self.rng = np.random.default_rng(sc.plant.seed)
        # A simulation measures every vehicle at every tick: the same read-only flags for
        # every measurement, not two new arrays per tick.
        self._fresh = np.ones(len(self.ids), dtype=bool)
        self._age = np.zeros(len(self.ids))
        self._fresh.setflags(write=False)
        self._age.setflags(write=False)

    def noise(self, shape: tuple[int, ...]) -> NDArray:
        return self.rng.normal(0.0, self.sc.plant.noise_std_m, size=shape)

    def take_off(self, estop: threading.Event) -> bool:
        return True

    def land(self, rows: list[int]) -> list[int]:
        return []

    def kill(self, rows: list[int] | None = None) -> bool:
        return False

    def landed(self) -> bool:
        return False

    def spares(self) -> list[str]:
        return []  # a simulation has no spare vehicles: a swap is refused

    def down(self, row: int) -> bool:
        return True  # landed by the safety layer's descending setpoints: down when it says

    def bring_in(self, row: int, spare: str) -> float | str:
        return "a simulation has no spares"

    def finish(self) -> None:
        pass

    def counters(self) -> dict[str, int]:
        return {}

    def ready(self) -> None:
        """Return once the fleet can fly without a start-up cost in its first tick."""

    def check_excursion(self) -> float:
        """The worst overshoot of a vehicle past its commanded point [m]; a ScenarioError
        if ``safety.margin_m`` cannot hold it (feswarm.plant.excursion). None here: a
        vehicle is where it was told."""
        return 0.0


class SimFleet(SimulatedFleet):
    """Nonlinear quadcopters pre-stabilized by LQR or MPC; the state ``x`` is (N, 12)."""

    def __init__(self, sc: Scenario, period: float, params: QuadParams = CRAZYFLIE_2) -> None:
        super().__init__(sc)
        self.params = params
        self.controller, self.lqr, self.mpc = build_controllers(sc, params, period)
        self.period = period
        self.x = hover_state(np.array([v.initial for v in sc.vehicles]),
                             np.array([v.yaw for v in sc.vehicles]))
        self.steps = physics_steps(sc, period)
        self.ideal_inner = sc.plant.inner_loop == "ideal"
        # numba and the compiled sample load on a thread of their own (about a second,
        # mostly in LLVM, which releases the GIL) while the host declares itself and waits
        # for the agents; the first tick waits for it (its exception, if any, is raised
        # there). An ideal plant never loads numba.
        self._fused: Future | None = _LOADER.submit(_load_fused, params)

    def local_controller(self, uav: str) -> str:
        return self.sc.controller_of(self.sc.vehicle(uav))

    def measure(self) -> Measurement:
        return Measurement(self.x[:, 0:3], self.x[:, 3:6], self.x[:, 6:9], self._fresh,
                           self._age)

    def fly(self, sp_pos: NDArray, sp_yaw: NDArray, flying: NDArray, dt: float,
            holding: NDArray | None = None) -> None:
        # Landing rows fly the safety layer's descending setpoints like any other. The
        # compiled sample; feswarm.plant.fleet.advance is its numpy reference.
        self.ready()
        self.x = self._advance(self.x, sp_pos, sp_yaw, duration=dt, steps=self.steps,
                         controller=self.controller, p=self.params,
                         ideal_inner=self.ideal_inner)

    def ready(self) -> None:
        if self._fused is not None:
            self._advance, self._fused = self._fused.result(), None

    def check_excursion(self) -> float:
        # On the compiled sample: ~0.1 s, against seconds in numpy.
        self.ready()
        return check_excursion(self.sc, self.params, self.period, self.lqr, self._advance)

    def counters(self) -> dict[str, int]:
        if self.mpc is None:
            return {}
        return {"mpc_solves": self.mpc.solves, "mpc_qp_solves": self.mpc.qp_solves,
                "mpc_fallbacks": self.mpc.fallbacks,
                "mpc_terminal_outside": self.mpc.terminal_outside}


class IdealFleet(SimulatedFleet):
    """Every vehicle exactly at its guarded setpoint one tick later (y^{k+1} = u^k)."""

    def __init__(self, sc: Scenario, period: float) -> None:
        super().__init__(sc)
        self.pos = np.array([v.initial for v in sc.vehicles], dtype=float)
        self.vel = np.zeros_like(self.pos)
        self.rpy = np.zeros_like(self.pos)
        self.rpy[:, 2] = [v.yaw for v in sc.vehicles]

    def local_controller(self, uav: str) -> str:
        return "ideal"

    def measure(self) -> Measurement:
        return Measurement(self.pos, self.vel, self.rpy, self._fresh, self._age)

    def fly(self, sp_pos: NDArray, sp_yaw: NDArray, flying: NDArray, dt: float,
            holding: NDArray | None = None) -> None:
        new = np.array(sp_pos, dtype=float)
        self.vel = (new - self.pos) / dt
        self.pos = new
        self.rpy = self.rpy.copy()
        self.rpy[:, 2] = sp_yaw


def make_fleet(sc: Scenario, period: float) -> SimulatedFleet:
    """The fleet the scenario's ``plant.model`` asks for."""
    return IdealFleet(sc, period) if sc.plant.model == "ideal" else SimFleet(sc, period)
