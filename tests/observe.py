"""What a test sees of a run from its own session, to state timing conditions in the run's
simulated time instead of in the test's wall-clock reaction."""

from __future__ import annotations

import logging
import threading

import zenoh

from feswarm.kernel import wire


class LastSetpoint:
    """The newest setpoint one vehicle's agent published (its time, the time of the pose it
    answers), held while the subscriber is."""

    def __init__(self, session: zenoh.Session, swarm_name: str, uav: str) -> None:
        self._lock = threading.Lock()
        self._rejects = wire.Rejects(logging.getLogger("test"))
        self.last: wire.Setpoint | None = None
        self.sub = session.declare_subscriber(wire.key_setpoint(swarm_name, uav), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        sp = wire.decode(wire.Setpoint, sample.payload.to_bytes(), "", self._rejects)
        if sp is not None:
            with self._lock:
                if self.last is None or sp.seq > self.last.seq:
                    self.last = sp

    def t(self) -> float:
        with self._lock:
            assert self.last is not None, "no setpoint seen"
            return self.last.t
