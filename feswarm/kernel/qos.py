"""How every feswarm message is sent: nothing blocks (issue 12, row 9).

Zenoh's router forwards a message with the congestion control its publisher chose, to every
subscriber's link in turn. A ``BLOCK`` message waits for room in each link's send queue:
one subscriber that reads slowly (a person's ``**`` subscriber on a laptop, or a hostile
one, with the operator's credentials or without access control) fills its queue, and the
router's task that forwards the publisher's messages then waits for it, up to the link's
``wait_before_close``, for every message. Measured: a subscriber reading one message per
second on ``fes/v1/formation/**`` stalled the poses of a realtime run after ~11 s, and
every vehicle held and landed.

So every publisher sends ``DROP``: a full queue loses that link's message, and no other
link waits. Nothing is lost for good by that where loss matters:

- lockstep poses and setpoints: the clock sends a tick's poses again while an answer is
  missing, and an agent answers a pose again with the same setpoint
  (feswarm.host.lockstep);
- the monitor's frames: the host keeps them in its history queryable, and the monitor asks
  for the ticks it lacks (feswarm.host.history);
- the demand: a lockstep agent does not plan past a version it knows it lacks, and the
  driver sends its recent versions again when the plant sends a tick again
  (feswarm.tools.density_driver);
- the run's end, and every status that ends a process: said again until the listeners are
  gone (feswarm.host.host.VehicleHost.end, the agents' own linger);
- an emergency stop: sent again until a plant or bridge acknowledges it
  (feswarm.tools.estop);
- a safety action: kept in the host's history.

Realtime poses and setpoints are superseded every tick: a lost one is the next one's.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypedDict

import zenoh


class Publishing(TypedDict, total=False):
    """The keywords of ``Session.declare_publisher`` and ``Session.put`` that say how a
    message travels, typed as Zenoh types them: ``**STREAM`` passes the type check."""

    congestion_control: zenoh.CongestionControl
    priority: zenoh.Priority
    express: bool


#: Poses, tiles, frames, setpoints, the demand: the control loop's streams.
STREAM: Publishing = dict(congestion_control=zenoh.CongestionControl.DROP,
                          priority=zenoh.Priority.DATA_HIGH, express=False)
#: Run states and statuses: said again (every few hundred ticks, and at the end).
STATE: Publishing = dict(congestion_control=zenoh.CongestionControl.DROP,
                         priority=zenoh.Priority.DATA)
#: An emergency stop: ahead of every stream in each link's queue.
ESTOP: Publishing = dict(congestion_control=zenoh.CongestionControl.DROP,
                         priority=zenoh.Priority.REAL_TIME)
#: A message that ends a process is said again this often [s] ...
SAY_AGAIN_S = 0.25
#: ... until its listeners have gone, or for at most this long [s].
LINGER_S = 10.0


def say_until(say: Callable[[], None], gone: Callable[[float], bool]) -> None:
    """``say()``, and again every SAY_AGAIN_S until ``gone(timeout)`` (a wait for the
    listeners to leave, True once they have) or LINGER_S in all: how a message that ends a
    process is made to arrive without blocking."""
    deadline = time.monotonic() + LINGER_S
    while True:
        say()
        left = deadline - time.monotonic()
        if left <= 0 or gone(min(SAY_AGAIN_S, left)):
            return


#: Each link's send queue for STREAM, in batches (Zenoh's maximum; its default is 2): a
#: process the machine starves for a while (64 agents on 2 cores) loses less from its queue
#: in the router (not measured), and what it loses costs a tick sent again.
STREAM_QUEUE_BATCHES = 16
