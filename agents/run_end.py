"""The run's end as an agent learns it: a RunState ``done`` believed only from the host that
flies this vehicle, and only at the run's end or with that host's own status saying so too
(one forged RunState used to end every agent mid-run)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh
from feswarm.agents.poses import decoded

from feswarm.host.claims import Claims
from feswarm.kernel import wire
from feswarm.kernel.inbox import Members

log = logging.getLogger("agent")

#: A plant or bridge gone this long (its tokens, with the router up) ends the run.
PLANT_GONE_S = 10.0


class RunEnd:
    """``done`` is set once the run is over for ``me``. ``plants``: the live pose
    publishers (plants, bridges); with several hosts (feswarm.host.claims) only the one
    that flies ``me`` (``claims``, fed by ``on_host_status``) can end it: another host's
    end is not this vehicle's."""

    def __init__(self, rejects: wire.Rejects, plants: Members, duration_s: float, me: str,
                 claims: Claims) -> None:
        self.rejects, self.plants, self.duration_s = rejects, plants, duration_s
        self.me, self.claims = me, claims
        self.done = threading.Event()
        self.run_states = 0  # RunState messages received
        self._claimed: str | None = None  # an early "done" from this pose publisher
        self._host_done: set[str] = set()  # pose publishers whose own status says "done"
        self._end_lock = threading.Lock()

    def my_host(self, sender: str) -> bool:
        """Whether ``sender`` is the host that flies this vehicle (any, while none claims
        it: a host that says nothing of what it flies)."""
        host = self.claims.host_of(self.me)
        return host is None or host == sender

    def my_hosts(self, alive: set[str]) -> set[str]:
        """Of the live pose publishers ``alive``, the one that flies this vehicle, or all
        of them while none claims it."""
        host = self.claims.host_of(self.me)
        return alive if host is None else alive & {host}

    def on_run(self, sample: zenoh.Sample) -> None:
        self.run_states += 1
        key, run = decoded(sample, wire.RunState, self.rejects)
        if run is None or run.phase != "done":
            return
        if run.sender not in self.plants.seen:
            self.rejects.reject("RunState: not from a pose publisher", key,
                                f"`{run.sender}` holds no plant or bridge token")
            return
        if not self.my_host(run.sender):
            return  # another host's end: its vehicles', not this one's
        with self._end_lock:
            # An early end (an emergency stop that landed every vehicle) is the host's own
            # only if its status says so; the two come on separate callback threads.
            if run.t >= self.duration_s - 1e-6 or run.sender in self._host_done:
                self.done.set()
            else:
                self._claimed = run.sender

    def on_host_status(self, sample: zenoh.Sample) -> None:
        key, st = decoded(sample, wire.Status, self.rejects)
        if st is None or not wire.status_from_its_sender(key, st):
            return
        self.claims.take(key, st)
        if st.state != "done" or not self.my_host(st.sender):
            return
        with self._end_lock:
            self._host_done.add(st.sender)
            if self._claimed == st.sender:
                self.done.set()

    def watch(self, session: zenoh.Session, on_end: Callable[[], None]) -> None:
        """Until the run is over, then ``on_end()`` (undeclaring closes a channel, which ends
        a blocking recv() with ZError: how the end reaches a thread that waits for a pose
        that will never come). A plant or bridge that vanished for good (its last RunState
        lost with it) ends the run too."""
        gone_since = None
        while not self.done.wait(0.5):
            # Without a router every token is gone: a lost router is not a lost plant.
            if (self.plants.seen and not self.my_hosts(self.plants.current())
                    and list(session.info.routers_zid())):
                gone_since = gone_since or time.monotonic()
                if time.monotonic() - gone_since > PLANT_GONE_S:
                    log.error("no plant or bridge for %.0f s: ending", PLANT_GONE_S)
                    self.done.set()
            else:
                gone_since = None
        on_end()
