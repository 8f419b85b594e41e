"""``feswarm record --scenario S --out FILE.mcap``: every message on a swarm's keys into an
MCAP file, with a visual layer Foxglove shows as a 3D scene (feswarm.kernel.recording).

A passive process: it subscribes to ``fes/v1/<swarm>/**`` and the liveliness tokens, and
nothing waits for it. Samples are queued as they arrive (the Zenoh callback only appends)
and written by one thread, so that a slow disk never blocks Zenoh; nothing is dropped. The
visual layer follows the pose frames (``space/all``) at ``--scene-hz`` of the run's clock.
It stops when the run is done and every host's token is gone, or on Ctrl-C / SIGTERM, and
closes the file either way. ``feswarm run --record FILE.mcap`` starts one before the rest
of the run and waits for its token.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import zenoh
from mcap.writer import CompressionType, Writer

import feswarm
from feswarm.kernel import recording as rf
from feswarm.kernel import wire
from feswarm.kernel.demand import mixture_from_message
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.procargs import add_scenario_arguments, start_process
from feswarm.kernel.scenario import ScenarioError
from feswarm.kernel.session import add_zenoh_arguments, open_client
from feswarm.monitor import scene

log = logging.getLogger("record")
TRAIL_S = 3.0  # how much of each vehicle's path its trail shows [s]
POLL_S = 0.02  # the writer's look at the queue when it is empty [s]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--out", required=True, help="the MCAP file to write")
    p.add_argument("--id", default="recorder", help="this recorder's id (default recorder)")
    p.add_argument("--scene-hz", type=float, default=10.0,
                   help="visual layer rate on the run's clock (default 10; 0: none)")
    add_zenoh_arguments(p)


class Recorder:
    """The file and its channels; fed in arrival order by one thread."""

    def __init__(self, path: Path, sc, scene_hz: float) -> None:
        self.sc = sc
        self.fh = open(path, "wb")
        # LZ4 chunks: a fraction of zstd's CPU for a recorder that shares the run's cores.
        self.w = Writer(self.fh, compression=CompressionType.LZ4)
        self.w.start(profile=rf.PROFILE, library=f"feswarm {feswarm.__version__}")
        self.w.add_metadata("feswarm", {"swarm": sc.name, "version": feswarm.__version__})
        self.w.add_attachment(time.time_ns(), time.time_ns(), rf.SCENARIO_ATTACHMENT,
                              "application/msgpack", msgspec.msgpack.encode(sc))
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.types: dict[str, type | None] = {}
        self.period = 1.0 / scene_hz if scene_hz > 0 else None
        self.next_scene = 0.0
        self.setpoints: dict[str, np.ndarray] = {}
        self.trails: dict[str, collections.deque] = {
            v.id: collections.deque(maxlen=max(2, int(TRAIL_S * (scene_hz or 1))))
            for v in sc.vehicles}
        self.rho = None
        self.messages = 0
        if self.period is not None:
            sid = self._schema_of("foxglove.SceneUpdate", "protobuf",
                                  scene.SceneUpdate.get_schema().data)
            self.scene_ch = self.w.register_channel(rf.SCENE_TOPIC, "protobuf", sid)
            eid = self._schema_of(rf.ERROR_SCHEMA, "jsonschema", rf.error_schema())
            self.error_ch = self.w.register_channel(rf.ERROR_TOPIC, "json", eid)

    def _schema_of(self, name: str, encoding: str, data: bytes) -> int:
        if name not in self.schemas:
            self.schemas[name] = self.w.register_schema(name, encoding, data)
        return self.schemas[name]

    def _channel(self, key: str, cls, encoding: str = rf.RAW_ENCODING) -> int:
        if key not in self.channels:
            if cls is rf.LIVELINESS_SCHEMA:
                sid = self._schema_of(rf.LIVELINESS_SCHEMA, "jsonschema", rf.liveliness_schema())
            else:
                sid = self._schema_of(rf.schema_name(cls), "jsonschema" if cls else "",
                                      rf.schema_data(cls))
            self.channels[key] = self.w.register_channel(key, encoding, sid)
        return self.channels[key]

    def sample(self, key: str, payload: bytes, arrival_ns: int) -> None:
        channel = self.channels.get(key)
        cls = self.types.get(key) if channel is not None else wire.message_type(key)
        if channel is None:
            channel, self.types[key] = self._channel(key, cls), cls
        msg = None
        if cls is not None:
            try:
                msg = msgspec.msgpack.decode(payload, type=cls)
            except (msgspec.DecodeError, msgspec.ValidationError):
                pass  # recorded raw all the same; the scene shows only what decodes
        publish = arrival_ns if msg is None else int(round(msg.t * 1e9))
        self.w.add_message(channel, arrival_ns, payload, publish)
        self.messages += 1
        if self.period is not None and msg is not None:
            self._follow(key, cls, msg, arrival_ns)

    def liveliness(self, key: str, alive: bool, arrival_ns: int) -> None:
        self.w.add_message(self._channel(key, rf.LIVELINESS_SCHEMA, "json"), arrival_ns,
                           json.dumps({"alive": alive}).encode(), arrival_ns)
        self.messages += 1

    def _follow(self, key: str, cls, msg, arrival_ns: int) -> None:
        """The visual layer's state; a scene at every period of the run's clock."""
        if cls is wire.Setpoint:
            if msg.sender == wire.uav_of(key):  # an agent plans for its own vehicle only
                self.setpoints[msg.sender] = np.array(msg.pos)
        elif cls is wire.Density:
            try:
                self.rho = mixture_from_message(msg, self.sc.coverage.dims)
            except ValueError:
                pass
        elif cls is wire.Poses and key.endswith("/space/all") and msg.t >= self.next_scene:
            by_id = {p.uav: p.pos for p in msg.poses}
            if not all(v in by_id for v in self.sc.ids):
                return
            y = np.array([by_id[v] for v in self.sc.ids])
            for v, p in zip(self.sc.ids, y):
                self.trails[v].append(p)
            trails = {v: list(d) for v, d in self.trails.items()}
            update = scene.scene(self.sc, msg.t, y, self.setpoints, trails, self.rho)
            t_ns = int(round(msg.t * 1e9))
            self.w.add_message(self.scene_ch, arrival_ns, update.encode(), t_ns)
            err = scene.errors(self.sc, y, self.rho)
            self.w.add_message(self.error_ch, arrival_ns, json.dumps(
                {"t": msg.t, "error_m": err, "max_m": max(err.values(), default=0.0)}
            ).encode(), t_ns)
            self.next_scene = msg.t + self.period - 1e-9

    def close(self) -> None:
        self.w.finish()
        self.fh.close()


def main(args: argparse.Namespace) -> int:
    sc = start_process("record", args)
    if args.scene_hz < 0:
        raise ScenarioError("`--scene-hz`: must be at least 0")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    queue: collections.deque = collections.deque()
    state = {"done": False}
    hosts: set[str] = set()  # the pose publishers' tokens up now
    hosts_seen = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        # Only an append (atomic on a deque): the writer polls every POLL_S, so that a
        # sample costs Zenoh's thread no lock.
        queue.append(("s", str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

    def on_token(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        alive = sample.kind == zenoh.SampleKind.PUT
        queue.append(("l", key, alive, time.time_ns()))
        parts = key.split("/")
        if len(parts) > 4 and parts[4] in wire.POSE_PUBLISHERS:
            # The end needs every host's token gone, not one delete: an intruder's own
            # token for a host id, come and gone, does not end the recording.
            (hosts.add if alive else hosts.discard)(key)
            hosts_seen.set()

    rec = Recorder(out, sc, args.scene_hz)
    try:
        with open_client(args) as session, \
                session.declare_subscriber(f"{wire.PREFIX}/{sc.name}/**", on_sample), \
                session.liveliness().declare_subscriber(wire.key_alive(sc.name, "*", "*"),
                                                        on_token, history=True):
            token = session.liveliness().declare_token(
                wire.key_token(sc.name, "recorder", args.id, session))
            log.info("recording swarm %s into %s", sc.name, out)
            while True:
                if not queue:
                    time.sleep(POLL_S)
                while queue:
                    kind, key, data, arrival = queue.popleft()
                    if kind == "s":
                        rec.sample(key, data, arrival)
                        if key.endswith("/run") and not state["done"]:
                            run = wire.decode(wire.RunState, data, key,
                                              wire.Rejects(log))
                            state["done"] = run is not None and run.phase == "done"
                    else:
                        rec.liveliness(key, data, arrival)
                if state["done"] and hosts_seen.is_set() and not hosts:
                    break
            token.undeclare()
    except KeyboardInterrupt:
        pass
    finally:
        while queue:  # what arrived before the end is written too
            kind, key, data, arrival = queue.popleft()
            (rec.sample if kind == "s" else rec.liveliness)(key, data, arrival)
        rec.close()
        log.info("done: %d messages in %s", rec.messages, out)
    return ExitStatus.SUCCESS
