"""Connecting the fleet: every robot in parallel, cflib's TOC cache kept across runs, and a
start that does not wait for a robot that never answers.

The radio's known costs (issue 14): a TOC download takes about 5 s per Crazyflie (cflib
#466), connects made one after another add up (cflib #55), and one unreachable vehicle
blocks the start (Crazyswarm2 #355). Here:

- **Parallel**: one thread per robot, each with its own cflib ``Crazyflie``.
- **Cache**: cflib's ``rw_cache`` (``TocCache``: one JSON file per TOC, named by its CRC) in
  ``--cache-dir``, by default ``$XDG_CACHE_HOME/feswarm/cflib`` (``~/.cache/feswarm/cflib``).
  The first contact with a firmware downloads its log and parameter TOCs and writes them;
  from then on a connect to any vehicle running that firmware asks only for the TOCs' CRCs.
  Parameter values are read after ``connected``, in the background, in parallel for
  every robot; the connect does not wait for them, a parameter write does (at most 2 s,
  feswarm.bridge.link.CrazyflieLink.set_params), as a value read would pass for its
  confirmation.
- **Stragglers**: the start waits for every robot that has answered (its first packet:
  cflib's ``link_established``) until it has connected or its ``--connect-timeout`` ends,
  and for one that has not answered at all for at most ``--answer-timeout`` (1 s; a
  Crazyflie in range answers in milliseconds). The others then take off without it; its
  connect goes on in the background, and when its ``--connect-timeout`` ends it is reported
  ``lost`` (unreachable) while they fly. One that connects after the start is closed and
  reported ``refused``: it does not join a flight in progress.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from feswarm.bridge.crazyflies import Robot
from feswarm.bridge.dry_run import DryRunLink
from feswarm.bridge.link import CrazyflieLink

from feswarm.kernel.scenario import Scenario

log = logging.getLogger("bridge")

ANSWER_TIMEOUT_S = 1.0


def default_cache_dir(env: Mapping[str, str] | None = None) -> Path:
    """``$XDG_CACHE_HOME/feswarm/cflib``, or ``~/.cache/feswarm/cflib`` (XDG's default)."""
    vars_: Mapping[str, str] = os.environ if env is None else env
    base = vars_.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "feswarm" / "cflib"


def link_opener(sc: Scenario, *, dry_run: bool, cache_dir: Path) -> Callable[[Robot], object]:
    """How to make one robot's link (not yet open)."""
    if not dry_run:
        import cflib.crtp

        cflib.crtp.init_drivers()
        cache_dir.mkdir(parents=True, exist_ok=True)

    def make(r: Robot):
        if dry_run:
            x, y = sc.vehicle(r.id).initial[:2]
            start = r.initial_position or (x, y, 0.0)
            return DryRunLink(r.id, start, sys.stdout)
        return CrazyflieLink(r.id, r.uri, str(cache_dir))

    return make


@dataclass
class Attempt:
    """One robot's connect, changed only by its own methods (the connector's lock held by
    the caller where the start reads it)."""

    robot: Robot
    link: Any  # a CrazyflieLink or a DryRunLink (or a test's stand-in)
    started: float = 0.0
    done: bool = False
    error: str | None = None
    reported: bool = False  # its outcome, once the start had gone without it
    late: bool = False  # connected after the start: closed, not flying
    thread: threading.Thread | None = field(default=None, repr=False)

    def begin(self, target: Callable[[Attempt], None]) -> None:
        """The connect on a thread of its own, from now."""
        self.started = time.monotonic()
        self.thread = threading.Thread(target=target, args=(self,), daemon=True,
                                       name=f"connect-{self.robot.id}")
        self.thread.start()

    def failed(self, error: str) -> None:
        self.error = error

    def finish(self, start_gone: bool) -> None:
        """Its connect ended; after the start had gone (``start_gone``) a connected one is
        late."""
        self.done = True
        self.late = start_gone and self.error is None

    def report(self, reported: bool = True) -> None:
        self.reported = reported


class Connector:
    """Opens every robot's link in parallel (``start``), lets the start go when every
    robot that answered is connected (``wait_for_start``), and keeps the stragglers'
    outcomes for later (``late``)."""

    def __init__(self, robots: list[Robot], make_link: Callable[[Robot], object], *,
                 connect_timeout_s: float, answer_timeout_s: float = ANSWER_TIMEOUT_S) -> None:
        self.attempts = {r.id: Attempt(r, make_link(r)) for r in robots}
        self.timeout_s, self.answer_s = connect_timeout_s, answer_timeout_s
        self.cond = threading.Condition()
        self.started = False  # the start has gone: what finishes now is late

    def start(self) -> Connector:
        for a in self.attempts.values():
            a.begin(self._open)
        return self

    def _open(self, a: Attempt) -> None:
        try:
            a.link.open(self.timeout_s)
            log.info("%s connected in %.2f s", a.robot.id, time.monotonic() - a.started)
        except Exception as e:  # noqa: BLE001 - one bad robot must not stop the others
            a.failed(str(e) or type(e).__name__)
            log.error("%s left out: %s", a.robot.id, a.error)
        with self.cond:
            a.finish(self.started)
            self.cond.notify_all()
        if a.late:
            log.warning("%s connected after the start: not flying", a.robot.id)
            a.link.close()

    def _answered(self, a: Attempt) -> bool:
        ev = getattr(a.link, "answered", None)
        return ev is None or ev.is_set()

    def wait_for_start(self) -> tuple[dict[str, object], dict[str, str], list[str]]:
        """Until every robot is connected or failed, except those that have not answered
        anything within ``answer_timeout_s``: (the connected links, the failed and why, the
        ids still connecting without an answer). From here on, outcomes are ``late``."""
        with self.cond:
            while True:
                now = time.monotonic()
                waiting = [a for a in self.attempts.values() if not a.done
                           and (self._answered(a) or now < a.started + self.answer_s)]
                if not waiting:
                    break
                silent = [a.started + self.answer_s - now for a in waiting
                          if not self._answered(a)]
                # Woken by a finished connect; an answer deadline is checked when it falls.
                self.cond.wait(min(silent) if silent else 0.05)
            self.started = True
            for a in self.attempts.values():
                a.report(a.done)  # these the start reports itself
            connected = {i: a.link for i, a in self.attempts.items()
                         if a.done and a.error is None}
            failed = {i: a.error for i, a in self.attempts.items() if a.done and a.error}
            pending = [i for i, a in self.attempts.items() if not a.done]
        for i in pending:
            log.warning("%s: no answer within %.1f s: the others start without it (it is "
                        "tried until its %.0f s connect timeout)", i, self.answer_s,
                        self.timeout_s)
        return connected, failed, pending

    def late(self) -> list[tuple[str, bool, str]]:
        """The stragglers finished since the start, each once: (id, connected, why)."""
        out = []
        with self.cond:
            for i, a in self.attempts.items():
                if self.started and a.done and not a.reported:
                    a.report()
                    out.append((i, a.late, a.error or "connected after the start"))
        return out

    def close(self) -> None:
        """Wait for the stragglers' connects to end (each within its connect timeout):
        no link is left half open."""
        for a in self.attempts.values():
            if a.thread is not None:
                a.thread.join(self.timeout_s + 5.0)
