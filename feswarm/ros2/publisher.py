"""The swarm into ROS 2 through Zenoh, as rmw_zenoh publishes (the one module of
feswarm.ros2 that imports Zenoh): a vehicle host's collaborator (feswarm.host.host), None
when ``--ros2`` is off.

On entry it declares every vehicle's node and publisher tokens and the markers' (feswarm.ros2
.graph), so ``ros2 node list`` and ``ros2 topic info -v`` see them; on exit it undeclares
them. Per pose tick due (``hz``) each vehicle's PoseStamped goes on its data key with the
33-byte attachment: sequence numbers from 1, one more per put of that publisher, the source
timestamp the wall clock at the put (rmw_zenoh's: ns since the Unix epoch), the publisher's
GID. The header stamp is the pose's time on the run's clock (feswarm.ros2.pose.stamp): a
lockstep run's simulated seconds from its start, a realtime run's seconds from its agreed
start, in frame ``world`` (feswarm's world frame, z up, metres; no /tf needed).

A put is dropped under congestion and never blocks (priority below feswarm's own traffic); it
is made only while a subscriber matches, so an idle ROS side costs a check per tick.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable
from typing import Any

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.scenario import Scenario
from feswarm.kernel.session import has_subscribers
from feswarm.ros2.attachment import encode_attachment
from feswarm.ros2.graph import Publication, markers_publication, vehicle_publications
from feswarm.ros2.markers import encode_marker_array
from feswarm.ros2.options import Ros2Options
from feswarm.ros2.pose import PoseEncoder, quaternion_of_rpy, stamp
from feswarm.ros2.scene import swarm_markers

FRAME = "world"
PUTS: dict[str, Any] = dict(congestion_control=zenoh.CongestionControl.DROP,
                            priority=zenoh.Priority.DATA_LOW)
#: A tick due within this of its time is due (lockstep ticks are sums of floats).
DUE_SLACK_S = 1e-6


class RosPublisher:
    """One rmw_zenoh publisher: its Zenoh publisher, its GID and its sequence numbers."""

    def __init__(self, session: zenoh.Session, pub: Publication) -> None:
        self.publication, self.next_seq = pub, 1
        self.zenoh = session.declare_publisher(pub.key, **PUTS)

    def put(self, payload: bytes, wall_ns: int) -> None:
        attachment = encode_attachment(self.next_seq, wall_ns, self.publication.gid)
        self.zenoh.put(payload, attachment=attachment)
        self.next_seq += 1


class Ros2Publishing:
    """The host's ROS 2 side. Use as a context manager (``VehicleHost`` enters it)."""

    def __init__(self, session: zenoh.Session, sc: Scenario, host: str, opts: Ros2Options,
                 *, wall_ns: Callable[[], int] = time.time_ns) -> None:
        self.session, self.sc, self.opts, self._wall_ns = session, sc, opts, wall_ns
        zid = str(session.info.zid())
        self.poses = vehicle_publications(opts.domain, zid, list(sc.ids))
        self.markers = markers_publication(opts.domain, zid, len(sc.ids), host)
        self.modes: dict[str, str] = {}  # the newest safety state said, by id
        self.rejects = wire.Rejects(logging.getLogger("ros2"))
        self._encoder = PoseEncoder(FRAME)
        self._pubs: dict[str, RosPublisher] = {}
        self._markers_pub: RosPublisher | None = None
        self._pose_due = self._markers_due = float("-inf")
        self._stack = contextlib.ExitStack()
        self.puts = 0

    def __enter__(self) -> Ros2Publishing:
        s, hold = self.session, self._stack.enter_context
        pubs = [*self.poses.values(), self.markers]
        for pub in pubs:
            hold(s.liveliness().declare_token(pub.node.keyexpr()))
            hold(s.liveliness().declare_token(pub.publisher.keyexpr()))
        self._pubs = {uav: RosPublisher(s, pub) for uav, pub in self.poses.items()}
        self._markers_pub = RosPublisher(s, self.markers)
        for p in [*self._pubs.values(), self._markers_pub]:
            hold(p.zenoh)
        # The safety states as the hosts say them (rare: on a change), for the labels.
        hold(s.declare_subscriber(wire.key_uav_status(self.sc.name), self._on_uav_status))
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    def _on_uav_status(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        st = wire.decode(wire.UavStatus, sample.payload.to_bytes(), key, self.rejects)
        if st is not None:
            self.modes[key.split("/")[-2]] = st.mode.value

    def publish(self, frame: wire.Poses,
                setpoints: Callable[[int | None], dict[str, wire.Setpoint]]) -> None:
        """One tick's poses, when due; the markers too when due (``setpoints`` is asked only
        then: per vehicle its newest answer to a tick <= the argument)."""
        t = frame.t
        if t >= self._pose_due - DUE_SLACK_S:
            self._pose_due = t + (1.0 / self.opts.hz if self.opts.hz > 0 else 0.0)
            self._publish_poses(frame)
        if (self.opts.markers_hz > 0 and t >= self._markers_due - DUE_SLACK_S
                and self._markers_pub is not None and has_subscribers(self._markers_pub.zenoh)):
            self._markers_due = t + 1.0 / self.opts.markers_hz
            self._publish_markers(frame, setpoints(frame.tick))

    def _publish_poses(self, frame: wire.Poses) -> None:
        sec, nanosec = stamp(frame.t)
        wall = self._wall_ns()
        encode = self._encoder.encode
        for entry in frame.poses:
            pub = self._pubs.get(entry.uav)
            if pub is None or not has_subscribers(pub.zenoh):
                continue
            pub.put(encode(sec, nanosec, entry.pos, quaternion_of_rpy(*entry.rpy)), wall)
            self.puts += 1

    def _publish_markers(self, frame: wire.Poses, setpoints: dict[str, wire.Setpoint]) -> None:
        positions = {e.uav: e.pos for e in frame.poses}
        wanted = {u: sp.pos for u, sp in setpoints.items()}
        sec, nanosec = stamp(frame.t)
        payload = encode_marker_array(swarm_markers(self.sc, positions, wanted, self.modes),
                                      sec, nanosec, FRAME)
        if self._markers_pub is not None:
            self._markers_pub.put(payload, self._wall_ns())
            self.puts += 1
