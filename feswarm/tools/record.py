"""``feswarm record --scenario S --out FILE.mcap``: every message on a swarm's keys into an
MCAP file, with a visual layer Foxglove shows as a 3D scene (feswarm.kernel.recording).

A passive process: it subscribes to ``fes/v1/<swarm>/**`` and the liveliness tokens, and
nothing waits for it. Samples wait in the subscribers' channels (Zenoh's thread fills them
without the GIL, a million deep) and one thread writes them, stamped when it takes them
(their arrival, within POLL_S and the backlog; token changes after the samples of the same
look, as a monitor takes them); nothing is dropped. The
visual layer follows the pose frames (``space/all``) at ``--scene-hz`` of the run's clock;
each message of a known type is mirrored as JSON (``--no-json``: not), decoded once for both;
``--ros2 DOMAIN`` adds that domain's ROS 2 topics (feswarm.tools.record_ros2).
It stops when the run is done and every host's token is gone, or on Ctrl-C / SIGTERM, and
closes the file either way. ``feswarm run --record FILE.mcap`` starts one before the rest
of the run and waits for its token.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import logging
import time
from collections.abc import Callable
from pathlib import Path

import foxglove
import msgspec
import numpy as np
import zenoh
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

import feswarm
from feswarm.kernel import recording as rf
from feswarm.kernel import wire
from feswarm.kernel.demand import mixture_from_message
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.json_mirror import Mirror
from feswarm.kernel.procargs import add_scenario_arguments, begin_process, cpu_ms
from feswarm.kernel.router_flaps import RouterFlaps
from feswarm.kernel.scenario import Scenario, ScenarioError
from feswarm.kernel.session import add_zenoh_arguments, open_client
from feswarm.math.density import GaussianMixture
from feswarm.monitor import scene
from feswarm.ros2.options import DEFAULT_DOMAIN, MAX_DOMAIN
from feswarm.tools.record_ros2 import Ros2Recording

log = logging.getLogger("record")
TRAIL_S = 3.0  # how much of each vehicle's path its trail shows [s]
POLL_S = 0.02  # the writer's look at the queue when it is empty [s]
#: Samples the channels hold for the writer: minutes of a 64-vehicle run's traffic.
QUEUE_DEPTH = 1_000_000


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--out", required=True, help="the MCAP file to write")
    p.add_argument("--id", default="recorder", help="this recorder's id (default recorder)")
    p.add_argument("--scene-hz", type=float, default=10.0,
                   help="visual layer rate on the run's clock (default 10; 0: none)")
    p.add_argument("--no-json", action="store_true",
                   help="leave out the raw layer's JSON mirror, which Foxglove reads (the "
                        "msgpack bytes, which replay puts back, are kept either way)")
    p.add_argument("--ros2", nargs="?", const=DEFAULT_DOMAIN, type=int, metavar="DOMAIN",
                   help="also record ROS 2 domain DOMAIN's topics (default 0), into the file "
                        "and into a ROS 2 bag beside it, OUT.ros2.mcap (feswarm run --record "
                        "--ros2 passes it on)")
    add_zenoh_arguments(p)


class Header(msgspec.Struct):
    """The run's clock of a message, decoded without the rest of it."""

    t: float


class Recorder:
    """The file and its channels; fed in arrival order by one thread.

    Written with the Foxglove SDK's MCAP writer (Rust): a message costs the recorder's
    Python a call, not the records' packing (the ``mcap`` package's pure-Python writer was
    65 % of the recorder's CPU; bench/bench_record.py ``--feed``). Only what the visual
    layer draws is decoded, and only when it draws: the newest setpoint of each vehicle
    is kept as bytes."""

    def __init__(self, path: Path, sc: Scenario, scene_hz: float, json_mirror: bool = True,
                 ros2_domain: int | None = None) -> None:
        self.sc = sc
        self.ctx = foxglove.Context()
        # LZ4 chunks: a fraction of zstd's CPU for a recorder that shares the run's cores.
        self.w = foxglove.open_mcap(path, allow_overwrite=True, context=self.ctx,
                                    writer_options=MCAPWriteOptions(
                                        compression=MCAPCompression.Lz4, profile=rf.PROFILE))
        self.w.write_metadata("feswarm", {"swarm": sc.name, "version": feswarm.__version__})
        self.w.attach(log_time=time.time_ns(), create_time=time.time_ns(),
                      name=rf.SCENARIO_ATTACHMENT, media_type="application/msgpack",
                      data=msgspec.msgpack.encode(sc))
        #: Key -> its channel's ``log(bytes, log_time)``: the SDK's own, under the Python
        #: wrapper's checks (a fifth of the recorder's time per message).
        self.channels: dict[str, Callable[[bytes, int], None]] = {}
        self.held: list[foxglove.Channel] = []
        self.schemas: dict[type | None, foxglove.Schema | None] = {}
        #: The JSON mirror (feswarm.kernel.json_mirror): per key, its type's mirror and its
        #: channel's ``log`` (None for a key of no known type); per type, its mirror.
        self.json_mirror = json_mirror
        self.mirrored: dict[str, tuple[Mirror, Callable[[bytes, int], None]] | None] = {}
        self.mirrors: dict[type, Mirror] = {}
        self.period = 1.0 / scene_hz if scene_hz > 0 else None
        self.next_scene = 0.0
        #: The newest setpoint on each vehicle's key: its bytes until a scene decodes it.
        self.setpoints: dict[str, bytes | wire.Setpoint] = {}
        self.trails: dict[str, collections.deque] = {
            v.id: collections.deque(maxlen=max(2, int(TRAIL_S * (scene_hz or 1))))
            for v in sc.vehicles}
        self.rho: GaussianMixture | None = None
        self.messages = 0
        self.rejects = wire.Rejects(log)
        if self.period is not None:
            self.scene_ch = SceneUpdateChannel(rf.SCENE_TOPIC, context=self.ctx)
            self.error_ch = foxglove.Channel(
                rf.ERROR_TOPIC, message_encoding="json", context=self.ctx,
                schema=foxglove.Schema(name=rf.ERROR_SCHEMA, encoding="jsonschema",
                                       data=rf.error_schema()))
            self.tf_ch = FrameTransformsChannel(rf.TF_TOPIC, context=self.ctx)
        self.live_schema = foxglove.Schema(name=rf.LIVELINESS_SCHEMA, encoding="jsonschema",
                                           data=rf.liveliness_schema())
        #: The ROS 2 domain's topics (feswarm.tools.record_ros2), if asked for.
        self.ros2 = None if ros2_domain is None else Ros2Recording(path, self.ctx, ros2_domain,
                                                                   self.rejects)

    def _schema(self, cls: type | None) -> foxglove.Schema | None:
        if cls not in self.schemas:  # a JSON Schema costs ms: once per type
            self.schemas[cls] = None if cls is None else foxglove.Schema(
                name=rf.schema_name(cls), encoding="jsonschema", data=rf.schema_data(cls))
        return self.schemas[cls]

    def _channel(self, key: str, schema: foxglove.Schema | None, encoding: str
                 ) -> Callable[[bytes, int], None]:
        log_ = self.channels.get(key)
        if log_ is None:
            ch = foxglove.Channel(key, schema=schema, context=self.ctx, message_encoding=encoding)
            self.held.append(ch)
            log_ = self.channels[key] = ch.base.log
        return log_

    def sample(self, key: str, payload: bytes, arrival_ns: int) -> None:
        log_ = self.channels.get(key)
        if log_ is None:
            log_ = self._channel(key, self._schema(wire.message_type(key)), rf.RAW_ENCODING)
        log_(payload, arrival_ns)
        self.messages += 1
        msg: msgspec.Struct | None = None
        if self.json_mirror:
            msg = self._mirror(key, payload, arrival_ns)
            if msg is None:
                return  # of no known type, or rejected (counted): nothing to draw either
        if self.period is not None:
            self._follow(key, payload, arrival_ns, self.period, msg)

    def _mirror(self, key: str, payload: bytes, arrival_ns: int) -> msgspec.Struct | None:
        """The message on ``key`` decoded and logged on its JSON mirror's channel."""
        if key not in self.mirrored:
            cls = wire.message_type(key)
            if cls is None:
                self.mirrored[key] = None
            else:
                if cls not in self.mirrors:
                    self.mirrors[cls] = Mirror(cls)
                m = self.mirrors[cls]
                self.mirrored[key] = (m, self._channel(
                    rf.JSON_PREFIX + key, foxglove.Schema(
                        name=rf.mirror_schema_name(cls), encoding="jsonschema",
                        data=m.schema), "json"))
        entry = self.mirrored[key]
        if entry is None:
            return None
        mirror, log_ = entry
        msg = wire.decode(mirror.cls, payload, key, self.rejects)
        if msg is not None:
            log_(mirror.encode(msg), arrival_ns)
            self.messages += 1
        return msg

    def liveliness(self, key: str, alive: bool, arrival_ns: int) -> None:
        self._channel(key, self.live_schema, "json")(
            b'{"alive": true}' if alive else b'{"alive": false}', arrival_ns)
        self.messages += 1

    def _follow(self, key: str, payload: bytes, arrival_ns: int, period: float,
                msg: msgspec.Struct | None) -> None:
        """The visual layer's state; a scene at every ``period`` of the run's clock. ``msg``:
        the message decoded already (by the JSON mirror), else None: decoded here, when and
        only as far as a scene needs it."""
        if key.endswith("/setpoint"):
            if wire.uav_of(key) in self.trails:  # a vehicle of the run: bounded
                self.setpoints[key] = msg if isinstance(msg, wire.Setpoint) else payload
        elif key.endswith("/density"):
            rho = msg if isinstance(msg, wire.Density) else wire.decode(
                wire.Density, payload, key, self.rejects)
            if rho is not None:
                with contextlib.suppress(ValueError):
                    self.rho = mixture_from_message(rho, self.sc.coverage.dims)
        elif key.endswith("/space/all"):
            if isinstance(msg, wire.Poses):
                if msg.t >= self.next_scene:
                    self._scene(msg, arrival_ns, period)
                return
            try:
                t = msgspec.msgpack.decode(payload, type=Header).t
            except (msgspec.DecodeError, msgspec.ValidationError):
                return  # recorded raw all the same; the scene shows only what decodes
            if t >= self.next_scene:
                frame = wire.decode(wire.Poses, payload, key, self.rejects)
                if frame is not None:
                    self._scene(frame, arrival_ns, period)

    def _setpoints(self) -> dict[str, np.ndarray]:
        """The newest setpoint of each agent for its own vehicle (an agent plans for its
        own vehicle only: another's on its key is not drawn). Each is decoded once: one
        that does not decode is counted once, and dropped."""
        out = {}
        for key, payload in list(self.setpoints.items()):
            msg = payload if isinstance(payload, wire.Setpoint) else wire.decode(
                wire.Setpoint, payload, key, self.rejects)
            if msg is None:
                del self.setpoints[key]
                continue
            self.setpoints[key] = msg
            if msg.sender == wire.uav_of(key):
                out[msg.sender] = np.array(msg.pos)
        return out

    def _scene(self, frame: wire.Poses, arrival_ns: int, period: float) -> None:
        by_id = {p.uav: p.pos for p in frame.poses}
        if not all(v in by_id for v in self.sc.ids):
            return
        y = np.array([by_id[v] for v in self.sc.ids])
        for v, p in zip(self.sc.ids, y):
            self.trails[v].append(p)
        trails = {v: list(d) for v, d in self.trails.items()}
        self.tf_ch.log(scene.frames(self.sc, arrival_ns, y), log_time=arrival_ns)
        self.scene_ch.log(scene.scene(self.sc, arrival_ns, frame.t, y, self._setpoints(), trails,
                                      self.rho), log_time=arrival_ns)
        err = scene.errors(self.sc, y, self.rho)
        self.error_ch.log(json.dumps({"t": frame.t, "error_m": err,
                                      "max_m": max(err.values(), default=0.0)}).encode(),
                          log_time=arrival_ns)
        self.next_scene = frame.t + period - 1e-9

    def close(self) -> None:
        self.w.close()
        if self.ros2 is not None:
            self.ros2.close()


class Intake:
    """The subscribers' channels, taken by the writer's loop: the samples that had come,
    then the token changes, and whether the run is over (done, and every host gone). What
    is taken is written ROUTER_GRACE_S later, in the order taken, less the tokens a
    router's loss took and gave back (feswarm.kernel.router_flaps): a replay then shows no
    agent lost where the router was."""

    def __init__(self, rec: Recorder, samples, tokens, ros2_samples=None,
                 router_up: Callable[[], bool] = lambda: True) -> None:
        self.rec, self.samples, self.tokens = rec, samples, tokens
        self.ros2_samples = ros2_samples  # the ROS 2 domain's data keys' channel, if any
        self.router_up = router_up
        self.flaps: RouterFlaps[tuple[str, bytes | bool, int]] = RouterFlaps()
        self.done = False
        self.hosts: set[str] = set()  # the pose publishers' tokens up now
        self.hosts_seen = False

    def take(self) -> int:
        """Take what the channels hold, and write what has been held for the grace, the
        samples first, then the token changes, as a monitor takes them
        (feswarm.monitor.recorder's ``drain``): a replay puts them back in this order, and
        a monitor of the replay dates an agent's loss by the frames before it as the run's
        monitor did. How many it took."""
        took = 0
        now = time.monotonic()
        while (sample := self.samples.try_recv()) is not None:
            key, data = str(sample.key_expr), sample.payload.to_bytes()
            self.flaps.add(now, (key, data, time.time_ns()))
            if not self.done and key.endswith("/run"):
                run = wire.decode(wire.RunState, data, key, self.rec.rejects)
                self.done = run is not None and run.phase == "done"
            took += 1
        while (tok := self.tokens.try_recv()) is not None:
            key, alive = str(tok.key_expr), tok.kind == zenoh.SampleKind.PUT
            self.flaps.add(now, (key, alive, time.time_ns()), key, alive)
            parts = key.split("/")
            if len(parts) > 4 and parts[4] in wire.POSE_PUBLISHERS:
                # The end needs every host's token gone, not one delete: an intruder's own
                # token for a host id, come and gone, does not end the recording.
                (self.hosts.add if alive else self.hosts.discard)(key)
                self.hosts_seen = True
            took += 1
        self.write(self.flaps.release(now, self.router_up()))
        ros2 = self.rec.ros2
        while ros2 is not None and self.ros2_samples is not None and \
                (sample := self.ros2_samples.try_recv()) is not None:
            ros2.sample(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())
            took += 1
        return took

    def write(self, taken: list[tuple[str, bytes | bool, int]]) -> None:
        for key, what, arrival_ns in taken:
            if isinstance(what, bool):
                self.rec.liveliness(key, what, arrival_ns)
            else:
                self.rec.sample(key, what, arrival_ns)

    def flush(self) -> None:
        """Write everything held (the end)."""
        self.take()
        self.write(self.flaps.flush(time.monotonic(), self.router_up()))

    def over(self) -> bool:
        return self.done and self.hosts_seen and not self.hosts


def main(args: argparse.Namespace) -> int:
    sc, opts = begin_process("record", args.id, args)
    if not 0 <= args.scene_hz <= 1000:
        raise ScenarioError(f"`--scene-hz {args.scene_hz}`: must be 0 to 1000")
    if args.ros2 is not None and not 0 <= args.ros2 <= MAX_DOMAIN:
        raise ScenarioError(f"`--ros2 {args.ros2}`: a ROS domain is 0 to {MAX_DOMAIN}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = Recorder(out, sc, args.scene_hz, json_mirror=not args.no_json, ros2_domain=args.ros2)
    try:
        # Channels, not callbacks: a Python callback runs on a thread of its own behind a
        # 256-deep queue (shared/ZENOH.md; the monitor lost a status to one), and a
        # recorder must lose nothing; the session's thread fills these without the GIL.
        with open_client(opts) as session, \
                session.declare_subscriber(f"{wire.PREFIX}/{sc.name}/**",
                                           zenoh.handlers.FifoChannel(QUEUE_DEPTH)) as samples, \
                session.liveliness().declare_subscriber(
                    wire.key_alive(sc.name, "*", "*"), zenoh.handlers.FifoChannel(QUEUE_DEPTH),
                    history=True) as tokens, \
                contextlib.ExitStack() as more:
            ros2 = None if rec.ros2 is None else more.enter_context(session.declare_subscriber(
                rec.ros2.key_expr, zenoh.handlers.FifoChannel(QUEUE_DEPTH))).handler
            intake = Intake(rec, samples.handler, tokens.handler, ros2,
                            lambda: bool(list(session.info.routers_zid())))
            token = session.liveliness().declare_token(
                wire.key_token(sc.name, "recorder", args.id, session))
            log.info("recording swarm %s into %s", sc.name, out)
            try:
                while not intake.over():
                    if not intake.take():
                        time.sleep(POLL_S)  # the channels are empty: look again soon
                intake.flush()
            except KeyboardInterrupt:  # Ctrl-C or SIGTERM: what had come is written too,
                intake.flush()  # before the channels close with the subscribers
            token.undeclare()
    except KeyboardInterrupt:
        pass  # before the subscriptions: nothing to write
    finally:
        rec.close()
        ros2_n = 0 if rec.ros2 is None else rec.ros2.messages
        log.info("done: %d messages in %s (%d of ROS 2, also in %s); %d ms of CPU",
                 rec.messages + ros2_n, out, ros2_n,
                 "-" if rec.ros2 is None else rec.ros2.path, cpu_ms())
    return ExitStatus.SUCCESS
