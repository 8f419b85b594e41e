"""The run's end as an agent learns it: a RunState ``done`` believed only from the host that
flies this vehicle, only at a run time this agent has reached by its own poses, and only at
the run's end or with that host's own status saying so too (one forged RunState used to end
every agent mid-run).

On an open router the sender field and the key prove nothing (anyone may put a RunState
saying "plant"), so what is checked is what a lie cannot know: where the run is. A "done"
(RunState or the host's Status) at a time more than DONE_SLACK_S beyond the newest own pose
is a conflict: counted (``early_dones``) and ignored for good. One within it waits until the
agent's own poses reach its time: the host says "done" after its last tick's poses, which
travel on other keys and may come a moment later. What remains is a forged "done" sent
within DONE_SLACK_S of the time it names: it can end an agent that much early (the run's
end) or, with a forged Status "done" too, at that time (an early end); only the router's
access control (deploy/zenoh/secure) closes that (docs/trust.md)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh
from feswarm.agents.poses import decoded

from feswarm.host.claims import Claims
from feswarm.kernel import wire
from feswarm.kernel.counters import AgentCounters
from feswarm.kernel.inbox import Members

log = logging.getLogger("agent")

#: A plant or bridge gone this long (its tokens, with the router up) ends the run ...
PLANT_GONE_S = 10.0
#: ... and this long if it had said "done" (a restarted router gives the tokens back within
#: milliseconds: a forged "done" and a router's restart do not end an agent).
LEFT_AFTER_DONE_S = 1.0
#: A "done" this far (run time, s) beyond the newest own pose is not the host's: the host
#: says it once its last tick's poses are out (lockstep: once every agent answered them;
#: realtime: an agent reads its poses every tau, well within this).
DONE_SLACK_S = 1.0
#: A "done" within DONE_SLACK_S is believed without its time reached once no own pose has
#: come for this long (wall): the host has stopped, its last poses before that time.
POSES_STOPPED_S = 2.0


class RunEnd:
    """``done`` is set once the run is over for ``me``. ``plants``: the live pose
    publishers (plants, bridges); with several hosts (feswarm.host.claims) only the one
    that flies ``me`` (``claims``, fed by ``on_host_status``) can end it: another host's
    end is not this vehicle's."""

    def __init__(self, rejects: wire.Rejects, plants: Members, duration_s: float, me: str,
                 claims: Claims, counters: AgentCounters, period_s: float) -> None:
        """``period_s``: the host's tick period (its last poses may be that much before
        the time it says "done" at)."""
        self.rejects, self.plants, self.duration_s = rejects, plants, duration_s
        self.me, self.claims, self.counters = me, claims, counters
        self.reach_tol_s = 2 * period_s + 1e-6
        self.done = threading.Event()
        self.run_states = 0  # RunState messages received
        self._claimed: str | None = None  # an early "done" from this pose publisher
        self._host_done: set[str] = set()  # pose publishers whose own status says "done"
        #: Hosts of this vehicle that said "done" at all (believed or not): one that then
        #: leaves has ended the run (a payload cannot take a host's token away).
        self._said_done: set[str] = set()
        self._end_lock = threading.Lock()
        #: The newest own pose's time planned on (``reach``), and per host a "done" whose
        #: time the own poses have not reached yet (within DONE_SLACK_S of them).
        self.reached_t = 0.0
        #: When the loop last had a new own pose, and that pose's time: a realtime agent
        #: steps every tau on its newest pose, the same one again while none comes, and
        #: that is not a pose coming (its vehicle lost, or its host ended: the "done"
        #: was then ignored, and the agent waited PLANT_GONE_S after the host had gone).
        self.pose_at = time.monotonic()
        self._newest_t = -1.0
        self._pending: dict[str, float] = {}

    def reach(self, t: float, *, counts: bool = True) -> None:
        """The loop plans on an own pose of time ``t``: a "done" waiting for it may end the
        run now. ``counts`` False: a pose not stepped on (a conflicted tick): the own poses
        still come, but its time is not one reached."""
        with self._end_lock:
            if t > self._newest_t:
                self._newest_t, self.pose_at = t, time.monotonic()
            if not counts or t <= self.reached_t:
                return
            self.reached_t = t
            self._resolve()

    def ahead(self, what: str, sender: str, t: float) -> bool:
        """Whether a "done" at ``t`` is beyond this agent's run by more than DONE_SLACK_S:
        then counted and logged (the first), to be ignored."""
        if t <= self.reached_t + DONE_SLACK_S or self.poses_stopped():
            return False  # (own poses that stopped coming cannot tell: believed)
        self.counters.early_dones += 1
        if self.counters.early_dones == 1:
            log.warning("a %s `done` from `%s` at t = %.3f s, but this agent's own poses are "
                        "at %.3f s: ignored (not the host's; further ones counted as "
                        "early_dones)", what, sender, t, self.reached_t)
        return True

    def poses_stopped(self) -> bool:
        """Whether the own poses, having come, stopped for POSES_STOPPED_S (the host has
        ended, or the vehicle's pose is lost): a "done" is then believed without its time
        reached (before the first own pose, nothing is)."""
        return self.reached_t > 0 and time.monotonic() - self.pose_at > POSES_STOPPED_S

    def _resolve(self, *, stopped: bool = False) -> None:
        """End the run for a pending "done" that the own poses have reached (``stopped``:
        or that they will not reach, having stopped) (the lock held): at the run's end, or
        with the host's own status saying so too."""
        for sender, t in list(self._pending.items()):
            if t > self.reached_t + self.reach_tol_s and not stopped:
                continue
            del self._pending[sender]
            if t >= self.duration_s - 1e-6 or sender in self._host_done:
                self.done.set()
            else:
                self._claimed = sender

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
            self._said_done.add(run.sender)
            if self.ahead("RunState", run.sender, run.t):
                return
            # An early end (an emergency stop that landed every vehicle) is the host's own
            # only if its status says so; the two come on separate callback threads.
            self._pending[run.sender] = max(run.t, self._pending.get(run.sender, 0.0))
            self._resolve(stopped=self.poses_stopped())

    def on_host_status(self, sample: zenoh.Sample) -> None:
        key, st = decoded(sample, wire.Status, self.rejects)
        if st is None or not wire.status_from_its_sender(key, st):
            return
        self.claims.take(key, st)
        if st.state != "done" or not self.my_host(st.sender):
            return
        with self._end_lock:
            self._said_done.add(st.sender)
            if self.ahead("Status", st.sender, st.t):
                return
            self._host_done.add(st.sender)
            if self._claimed == st.sender:
                self.done.set()

    def watch(self, session: zenoh.Session, on_end: Callable[[], None]) -> None:
        """Until the run is over, then ``on_end()`` (undeclaring closes a channel, which ends
        a blocking recv() with ZError: how the end reaches a thread that waits for a pose
        that will never come). A plant or bridge that vanished for good (its last RunState
        lost with it) ends the run too, and within LEFT_AFTER_DONE_S if it said "done"
        before it went (a vehicle that never flew has no own pose to believe that "done"
        by)."""
        gone_since = None
        while not self.done.wait(0.5):
            with self._end_lock:
                if self._pending and self.poses_stopped():
                    self._resolve(stopped=True)  # no own pose since: the host has ended
            # Without a router every token is gone: a lost router is not a lost plant.
            if (self.plants.seen and not self.my_hosts(self.plants.current())
                    and list(session.info.routers_zid())):
                gone_since = gone_since or time.monotonic()
                with self._end_lock:
                    left_done = sorted(self._said_done - self.plants.current())
                if left_done and time.monotonic() - gone_since > LEFT_AFTER_DONE_S:
                    log.info("%s said `done` and left: the run is over", left_done[0])
                    self.done.set()
                elif time.monotonic() - gone_since > PLANT_GONE_S:
                    log.error("no plant or bridge for %.0f s: ending", PLANT_GONE_S)
                    self.done.set()
            else:
                gone_since = None
        on_end()
