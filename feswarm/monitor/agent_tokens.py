"""The agents' liveliness as the monitor takes it: each change dated on the run's clock by
the newest frame taken before it (feswarm.monitor.recorder's ``drain``), then held for
feswarm.kernel.router_flaps' grace, so that the tokens a router's loss took are not
reported as the agents' losses (a scripted router cut once showed as a paused agent's loss)."""

from __future__ import annotations

import collections
import time

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.router_flaps import RouterFlaps
from feswarm.monitor.fault_record import AgentEvent, FaultRecord


class AgentTokens:
    """The agents' token changes: queued from Zenoh's thread, taken and dated by ``take``,
    let through by ``release`` as the (t, uav, alive) events the recorder keeps."""

    def __init__(self, fault_record: FaultRecord) -> None:
        self.fault_record = fault_record
        #: (key, alive, Unix time it came), from Zenoh's thread.
        self.queue: collections.deque[tuple[str, bool, float]] = collections.deque()
        self.flaps: RouterFlaps[tuple[float, str, bool, float]] = RouterFlaps()
        #: Agents whose token went after the run's end: they finished (an agent leaves only
        #: then), and their final status may still be on its way (a token loss can
        #: overtake a status in the router).
        self.left_after_done: set[str] = set()
        self.taken = 0  # changes taken (``wire.Taken``: what a replay waits on)

    def on_sample(self, sample: zenoh.Sample) -> None:
        """A token change, from Zenoh's thread: queued for ``take``."""
        self.queue.append((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT,
                           time.time()))

    def take(self, last_t: float, done: bool) -> None:
        """Date what came by ``last_t``, the newest frame's time taken before it."""
        now = time.monotonic()
        while self.queue:
            key, alive, wall = self.queue.popleft()
            self.taken += 1
            uav = wire.token_of(key)[0]
            if done:  # agents leaving because the run is over
                if not alive:
                    self.left_after_done.add(uav)
                continue
            self.flaps.add(now, (last_t, uav, alive, wall), key, alive)

    def release(self, router_up: bool, end: bool = False) -> list[AgentEvent]:
        """The changes held for the grace (``end``: all of them), less the router's."""
        now = time.monotonic()
        out = []
        for t, uav, alive, wall in (self.flaps.flush if end else self.flaps.release)(
                now, router_up):
            if not alive:  # a kill's or pause's detection (feswarm.monitor.fault_record)
                self.fault_record.token_lost(wall, uav)
            out.append((t, uav, alive))
        return out
