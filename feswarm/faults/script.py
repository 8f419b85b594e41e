"""The supervisor that applies ``feswarm run``'s faults on processes (kill, pause) and on
the router (cut): it started the processes, and for a cut it runs the router as a child
process of its own. A drop or a delay is a fault relay's (feswarm.faults.relay)."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable

from feswarm.faults.spec import Fault, spec_of
from feswarm.faults.telling import SAY_EVERY_S, Applied, Teller

log = logging.getLogger("faults")


class Supervisor:
    """``feswarm run``'s faults on processes and the router: each applied once the run's
    clock (its RunState, ``on_time``) reaches its ``at_s``, on this object's own thread (a
    Zenoh callback only sets the clock). ``children`` are the run's processes by name (the
    run fills the dict as it starts them), ``child_of(target)`` the name of a fault's
    target's process; ``cut(duration)`` kills the router and starts it again."""

    def __init__(self, faults: list[tuple[int, Fault]], children: dict[str, subprocess.Popen],
                 child_of: Callable[[str], str], cut: Callable[[float], None] | None,
                 teller: Teller) -> None:
        self.pending = sorted((Applied(i, f) for i, f in faults), key=lambda a: a.fault.at_s)
        self.applied: list[Applied] = []
        self.children, self.child_of = children, child_of
        self.cut = cut
        self.teller = teller
        self.killed: set[str] = set()  # children whose end is the fault's, not a failure
        self.t = 0.0
        self._wake = threading.Condition()
        self._stop = False
        self.thread = threading.Thread(target=self._loop, name="faults", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        with self._wake:
            self._stop = True
            self._wake.notify()
        if self.thread.is_alive():
            self.thread.join(timeout=30)
        for a in self.applied:  # a pause cut short by the run's end: let the process go on
            if a.fault.kind == "pause" and a.end_t is None:
                self._signal(a, signal.SIGCONT)
        self.teller.say(self.applied, self.t)

    def on_time(self, t: float) -> None:
        """The run's clock (from a Zenoh callback, every tick): wakes the loop only when a
        fault is due."""
        with self._wake:
            self.t = max(self.t, t)
            if self._due():
                self._wake.notify()

    def _due(self) -> bool:
        """Whether the next fault is due (with ``_wake`` held)."""
        return bool(self.pending) and self.pending[0].fault.at_s <= self.t

    def _loop(self) -> None:
        while True:
            with self._wake:
                self._wake.wait_for(lambda: self._stop or self._due(), timeout=SAY_EVERY_S / 2)
                if self._stop:
                    return
                t = self.t
            while True:
                with self._wake:
                    if not self._due():
                        break
                    t = self.t
                    a = self.pending.pop(0)
                self._apply(a, t)
            self.teller.tick(self.applied, t)

    def _signal(self, a: Applied, sig: int) -> bool:
        name = self.child_of(a.fault.target or "")
        proc = self.children.get(name)
        if proc is None:
            a.noted(f"no process {name} to signal")
            return False
        try:
            os.kill(proc.pid, sig)
        except ProcessLookupError:
            a.noted(f"{name} had ended already")
            return False
        return True

    def _apply(self, a: Applied, t: float) -> None:
        f = a.fault
        a.begin(t)
        self.applied.append(a)
        log.warning("fault %s at run time %.3f s", spec_of(f), t)
        if f.kind == "kill":
            self.killed.add(self.child_of(f.target or ""))
            # Said before the kill, so that the monitor has the time to measure against.
            self.teller.say(self.applied, t)
            self._signal(a, signal.SIGKILL)
            a.end(t, wall=a.begin_wall)
        elif f.kind == "pause":
            self.teller.say(self.applied, t)
            if self._signal(a, signal.SIGSTOP):
                self._after(f.duration_s or 0.0, lambda: self._resume(a))
        elif f.kind == "cut":
            self.teller.say(self.applied, t)
            if self.cut is None:
                a.noted("no router of a child process to cut")
            else:
                self._after(0.0, lambda: self._cut(a))
        self.teller.say(self.applied, t)

    def _after(self, delay: float, fn: Callable[[], None]) -> None:
        """``fn`` on a daemon thread of its own ``delay`` seconds from now (a Timer's daemon
        flag can only be set after its construction)."""
        def later() -> None:
            time.sleep(delay)  # the fault's own duration, not a wait for a condition
            fn()

        threading.Thread(target=later, name="fault-after", daemon=True).start()

    def _resume(self, a: Applied) -> None:
        if a.end_t is None and self._signal(a, signal.SIGCONT):
            a.end(self.t)
            log.warning("fault %s over at run time %.3f s", spec_of(a.fault), self.t)
            self.teller.say(self.applied, self.t)

    def _cut(self, a: Applied) -> None:
        try:
            if self.cut is not None:
                self.cut(a.fault.duration_s or 0.0)
        except RuntimeError as e:  # the router did not start again: the run's watch sees it
            a.noted(str(e))
        a.end(self.t)
        log.warning("fault %s over (router back) at run time %.3f s", spec_of(a.fault), self.t)
        self.teller.say(self.applied, self.t)
