"""The one-line progress bar of ``feswarm run``, fed by the plant's RunState messages."""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.scenario import Scenario

log = logging.getLogger("run")


class Progress:
    """A one-line progress bar fed by the plant's RunState messages; ``on_time`` (an event
    hook: the scripted faults' clock) is called with each RunState's run time."""

    def __init__(self, sc: Scenario, enabled: bool,
                 on_time: Callable[[float], None] | None = None) -> None:
        self.duration = sc.duration_s
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.t = 0.0
        self.phase = "waiting"
        self.wall0 = time.monotonic()
        self._last_line = -1
        self.rejects = wire.Rejects(log)
        self.on_time = on_time  # the run's clock, for the scripted faults (a callable of t)

    def on_run(self, sample: zenoh.Sample) -> None:
        run = wire.decode(wire.RunState, sample.payload.to_bytes(), str(sample.key_expr),
                          self.rejects)
        if run is None:
            return
        if run.phase == "running" and self.phase == "waiting":
            self.wall0 = time.monotonic()
        self.t, self.phase = run.t, run.phase
        if self.on_time is not None:
            self.on_time(run.t)

    def draw(self, final: bool = False) -> None:
        if not self.enabled:
            return
        frac = min(1.0, self.t / self.duration) if self.phase != "done" else 1.0
        width = 30
        bar = "#" * int(frac * width) + "." * (width - int(frac * width))
        wall = time.monotonic() - self.wall0 if self.phase != "waiting" else 0.0
        line = (f"[{bar}] {frac * self.duration:6.2f}/{self.duration:.2f} s simulated, "
                f"{wall:5.1f} s wall ({self.phase})")
        if self.tty:
            sys.stderr.write("\r" + line + ("\n" if final else ""))
            sys.stderr.flush()
        else:
            quarter = int(frac * 4)
            if quarter != self._last_line:
                self._last_line = quarter
                sys.stderr.write(line + "\n")
