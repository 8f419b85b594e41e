"""What a test sees of a run from its own session, to state timing conditions in the run's
simulated time instead of in the test's wall-clock reaction."""

from __future__ import annotations

import logging

import zenoh

from feswarm.kernel import wire


class LastSetpoint:
    """The newest setpoint one vehicle's agent published (its time, the time of the pose it
    answers), as far as this session has received when :meth:`t` is asked.

    A ring, not a callback: Zenoh's receive thread puts each sample into the ring before it
    handles anything the router sent later on the same link, such as the liveliness delete
    of the agent's token. A callback runs on a thread of its own behind a queue, so a test
    that reacted to the delete could read the setpoint before the callback had seen the last
    one (a CI run read a hold 0.265 s after the last answer instead of 0.260 s)."""

    def __init__(self, session: zenoh.Session, swarm_name: str, uav: str) -> None:
        self._rejects = wire.Rejects(logging.getLogger("test"))
        self.last: wire.Setpoint | None = None
        self.sub = session.declare_subscriber(wire.key_setpoint(swarm_name, uav),
                                              zenoh.handlers.RingChannel(64))

    def t(self) -> float:
        """Call before undeclaring :attr:`sub`: it drains the ring."""
        while (sample := self.sub.handler.try_recv()) is not None:
            sp = wire.decode(wire.Setpoint, sample.payload.to_bytes(), "", self._rejects)
            if sp is not None and (self.last is None or sp.seq > self.last.seq):
                self.last = sp
        assert self.last is not None, "no setpoint seen"
        return self.last.t


class NewestPose:
    """The newest pose of one vehicle this session has received when :meth:`get` is asked
    (a ring, drained then: see LastSetpoint)."""

    def __init__(self, session: zenoh.Session, swarm_name: str, uav: str) -> None:
        self._rejects = wire.Rejects(logging.getLogger("test"))
        self.last: wire.Pose | None = None
        self.sub = session.declare_subscriber(wire.key_pose(swarm_name, uav),
                                              zenoh.handlers.RingChannel(64))

    def get(self) -> wire.Pose:
        while (sample := self.sub.handler.try_recv()) is not None:
            pose = wire.decode(wire.Pose, sample.payload.to_bytes(), "", self._rejects)
            if pose is not None and (self.last is None or pose.tick > self.last.tick):
                self.last = pose
        assert self.last is not None, "no pose seen"
        return self.last
