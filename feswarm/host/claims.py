"""Several vehicle hosts fly one swarm: who flies which vehicle, and one start.

A run may have several vehicle hosts: bridges, one per radio or group of radios, on one
machine or on several, each flying its own part of the scenario's vehicles (its own
crazyflies.yaml), with one router, one monitor, the agents of every vehicle, one emergency
stop and the per-vehicle commands. The hosts of a run are a declared set, not whoever says
so. The rule:

- **A host claims the vehicles it flies**, in every status it says from its first one on
  (``wire.Status.flies``), on its own status key, which access control gives to it alone:
  a plant every vehicle of the scenario, a bridge the robots of its crazyflies.yaml as
  scenario ids (reachable or not: one it cannot reach is its to report lost; its spares
  fly under a slot's id). A claim holds for the whole run.
- **A vehicle is flown by at most one host.** Every receiver (each host, the monitor, each
  agent) binds a vehicle to the first host whose status claims it, for the run; a claim of
  a vehicle bound to another host is refused and counted once per (vehicle, claimer), as
  the rejected ``Status: vehicle claimed by another host``, and changes nothing: no host's
  word counts for another's vehicles (its frames' entries for them, its "done", its safety
  actions in the record). A host that finds one of its own vehicles claimed by another
  live host does not start (two crazyflies.yaml files list one vehicle: a configuration
  error naming both; two hosts started at the same instant both refuse).
- **The hosts of the run** are those bound to a vehicle. A host starts once its own agents
  and a monitor are alive, and every vehicle whose agent is alive is claimed by a host: a
  second bridge is waited for (up to the start-up timeout), not flown without. A vehicle
  whose agent is not started is not waited for (a first flight with one Crazyflie).
- **One clock.** A realtime host, its vehicles up, says when (``up_wall``, Unix time) and
  waits for every other live host of the run to say it too; the run's clock starts at the
  latest of those instants plus CLOCK_SLACK_S on every host (``start_wall``), so that a
  pose's ``t`` and a master's trajectory are the same run time whichever host flies the
  vehicle. The machines' clocks must agree (NTP or PTP, as motion capture needs anyway); a
  host whose peer is running already takes that one's ``start_wall``. Hosts should tick at
  the same pose rate: the monitor pairs their frames by time (feswarm.monitor.recorder).
- **The end is each host's own.** A host says "done" when its vehicles are down; an agent
  ends on the "done" of the host that flies its vehicle (agents/process.py), the monitor
  when every host of the run has said "done" or is gone (feswarm.monitor.recorder).
- **Emergency stop and per-vehicle commands** need nothing more: every host takes every
  ``EStop`` and stops its own vehicles; a ``Command`` is answered by the host that flies
  the vehicle only (feswarm.host.commands).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable

from feswarm.kernel import wire

#: The kind under which a refused claim is counted (wire.Rejects).
CLAIM_REFUSED = "Status: vehicle claimed by another host"
#: The run's clock starts this long after the last host of the run was up: room for each
#: host to hear the last one's status before the instant it computes.
CLOCK_SLACK_S = 0.25


class Claims:
    """Who flies which vehicle, as the hosts' own statuses claim it: the first claim of a
    vehicle binds it for the run (see the module's rule). ``take`` is fed each host's own
    status (its key checked by the caller, ``wire.status_from_its_sender``), from any
    thread; ``on_change`` is called after a binding or a host's status changed."""

    def __init__(self, ids: Iterable[str], rejects: wire.Rejects,
                 on_change: Callable[[], None] | None = None) -> None:
        self.ids = set(ids)
        self.rejects = rejects
        self.cond = threading.Condition()
        self._by_uav: dict[str, str] = {}
        self._status: dict[str, wire.Status] = {}  # each host's newest status
        #: (vehicle, claimer) of every refused claim: counted once each.
        self.refused: set[tuple[str, str]] = set()
        self._on_change = on_change

    def own(self, host: str, uavs: Iterable[str]) -> None:
        """A host's own claim, bound before anyone else's can be heard."""
        with self.cond:
            for uav in uavs:
                self._by_uav.setdefault(uav, host)

    def take(self, key: str, st: wire.Status) -> None:
        """A host's status: its claims bound where free, refused (counted) where another
        host holds the vehicle; the newest status per host kept."""
        with self.cond:
            old = self._status.get(st.sender)
            if old is not None and st.seq < old.seq:
                return  # an older saying overtaken by a newer one
            self._status[st.sender] = st
            for uav in st.flies:
                if uav not in self.ids:
                    self.rejects.reject("Status: unknown uav", key,
                                        f"`{st.sender}` claims `{uav}`, no vehicle here")
                    continue
                holder = self._by_uav.setdefault(uav, st.sender)
                if holder != st.sender and (uav, st.sender) not in self.refused:
                    self.refused.add((uav, st.sender))
                    self.rejects.reject(CLAIM_REFUSED, key,
                                        f"`{st.sender}` claims `{uav}`, which `{holder}` "
                                        "flies")
            self.cond.notify_all()
        if self._on_change is not None:
            self._on_change()

    def host_of(self, uav: str) -> str | None:
        with self.cond:
            return self._by_uav.get(uav)

    def vehicles_of(self, host: str) -> set[str]:
        with self.cond:
            return {u for u, h in self._by_uav.items() if h == host}

    def hosts(self) -> set[str]:
        """Every host bound to a vehicle: the hosts of the run."""
        with self.cond:
            return set(self._by_uav.values())

    def status(self, host: str) -> wire.Status | None:
        with self.cond:
            return self._status.get(host)

    def refused_by(self, host: str) -> dict[str, str]:
        """Vehicles of ``host`` that another host claims too: {vehicle: that host}."""
        with self.cond:
            return {u: h for u, h in self.refused if self._by_uav.get(u) == host}

    def wait(self, timeout: float) -> None:
        """Until the next status taken, or ``timeout`` s."""
        with self.cond:
            self.cond.wait(timeout)


def run_start(up_wall: float, peers: dict[str, wire.Status | None]
              ) -> float | None:
    """The run clock's zero (Unix time) once every other host of the run (``peers``, by id,
    with its newest status) is up, done or running; None while one is still coming. A
    running peer's ``start_wall`` is the run's; otherwise the latest ``up_wall`` (this host's
    too) plus CLOCK_SLACK_S, the same on every host that sees the same; alone: now."""
    running = [st.start_wall for st in peers.values()
               if st is not None and st.start_wall is not None]
    if running:
        return min(running)
    known = [st for st in peers.values() if st is not None]
    if len(known) < len(peers) or any(st.up_wall is None and st.state != "done"
                                      for st in known):
        return None
    ups = [up_wall] + [st.up_wall for st in known if st.up_wall is not None]
    return max(ups) + CLOCK_SLACK_S if len(ups) > 1 else up_wall
