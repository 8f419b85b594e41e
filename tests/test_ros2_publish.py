"""feswarm.ros2's publishing side in one process: the graph's names and ids, the options, the
markers (read back with rosbags), and ``Ros2Publishing`` on a router of the test's own: its
tokens, its decimated poses with rising sequence numbers, its markers only while one
listens, and nothing left declared after it."""

from __future__ import annotations

import argparse
import struct
import threading
import time
from collections.abc import Iterator

import msgspec
import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore

from feswarm.kernel import wire
from feswarm.kernel.scenario import ScenarioError, load_scenario, resolve_scenario
from feswarm.kernel.session import (
    ZenohOptions,
    client_config,
    flush,
    has_subscribers,
    open_session,
    router_config,
)
from feswarm.ros2 import graph, markers, options, scene
from feswarm.ros2.options import ros2_publishing
from feswarm.ros2.publisher import Ros2Publishing
from tests.conftest import free_port

TS = get_typestore(Stores.ROS2_JAZZY)
WAIT_S = 30.0  # a generous bound on a condition that holds in milliseconds
FORMATION = load_scenario(resolve_scenario("formation"))
COVERAGE = load_scenario(resolve_scenario("coverage2d"))


def test_ros_names():
    assert graph.check_ros_name("f1") == "f1"
    for bad in ("1f", "a-b", "a__b", "", "a/b"):
        with pytest.raises(ValueError, match="not a ROS name"):
            graph.check_ros_name(bad)


def test_vehicle_publications_have_unique_ids_and_their_own_gids():
    pubs = graph.vehicle_publications(3, "abc", ["f1", "f2"])
    m = graph.markers_publication(3, "abc", 2, "plant")
    ids = [(p.node.nid, p.node.eid, p.publisher.eid) for p in [*pubs.values(), m]]
    assert ids == [(0, 0, 1), (2, 2, 3), (4, 4, 5)]
    assert pubs["f2"].key.startswith("3/f2/pose/geometry_msgs::msg::dds_::PoseStamped_/")
    assert pubs["f2"].publisher.keyexpr().startswith("@ros2_lv/3/abc/2/3/MP/%/%f2/feswarm/")
    assert m.node.keyexpr() == "@ros2_lv/3/abc/4/4/NN/%/%/feswarm_plant"
    assert len({p.gid for p in [*pubs.values(), m]}) == 3


def test_options_and_their_flags():
    p = argparse.ArgumentParser()
    options.add_ros2_arguments(p)
    assert options.ros2_options(p.parse_args([])) is None
    assert options.ros2_flags(None) == ()
    on = options.ros2_options(p.parse_args(["--ros2"]))
    assert on == options.Ros2Options(0, options.DEFAULT_HZ, options.MARKERS_HZ)
    given = options.ros2_options(p.parse_args(["--ros2", "42", "--ros2-hz", "5",
                                               "--ros2-markers-hz", "0"]))
    assert given == options.Ros2Options(42, 5.0, 0.0)
    assert options.ros2_options(p.parse_args(list(options.ros2_flags(given)))) == given
    for bad in (["--ros2", "233"], ["--ros2", "-1"], ["--ros2-hz", "-1"],
                ["--ros2-hz", "nan"]):
        with pytest.raises(SystemExit):
            p.parse_args(bad)


def positions_of(sc) -> dict[str, tuple[float, float, float]]:
    return {v.id: (float(k), 0.5 * k, 1.0) for k, v in enumerate(sc.vehicles)}


def test_formation_markers_read_back_with_rosbags():
    pos = positions_of(FORMATION)
    first = FORMATION.ids[0]
    ms = scene.swarm_markers(FORMATION, pos, {first: (9.0, 9.0, 1.0)}, {first: "hold"})
    back = TS.deserialize_cdr(markers.encode_marker_array(ms, 1, 0, "world"),
                              "visualization_msgs/msg/MarkerArray").markers
    by_ns = {m.ns: m for m in back}
    assert back[0].action == markers.DELETEALL
    assert len(by_ns["vehicles"].points) == len(FORMATION.ids)
    assert len(by_ns["graph"].points) == 2 * len(FORMATION.graph.edges)
    assert [(p.x, p.y, p.z) for p in by_ns["setpoint_lines"].points] == [pos[first],
                                                                         (9.0, 9.0, 1.0)]
    labels = [m.text for m in back if m.ns == "labels"]
    assert labels[0] == f"{first} hold" and labels[1].endswith(" fly")
    hold = by_ns["vehicles"].colors[0]
    assert (hold.r, hold.g, hold.b) == pytest.approx(scene.MODE_COLOUR["hold"][:3])
    assert len(by_ns["region"].points) == 24  # a box's 12 edges


def test_coverage_markers_draw_the_cells_in_the_plane():
    ms = scene.swarm_markers(COVERAGE, positions_of(COVERAGE), {}, {})
    cells = next(m for m in ms if m.ns == "cells")
    assert len(cells.points) >= 2 * 3 * len(COVERAGE.ids)  # a polygon per agent
    assert {p[2] for p in cells.points} == {COVERAGE.coverage.altitude_m}
    assert not any(m.ns == "setpoints" for m in ms)  # an empty list marker is not sent


def patient(conf: zenoh.Config) -> zenoh.Config:
    """``conf`` whose congestion control drops a put only after 1 s of a full queue, not
    1 ms: on this loaded machine a dropped put would be a lost sequence number, and the
    counts below are exact (feswarm.ros2.publisher drops, as a pose stream should)."""
    conf.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop",
                      "1000000")
    return conf


def client_session(endpoint: str) -> zenoh.Session:
    return open_session(patient(client_config(ZenohOptions(endpoints=(endpoint,)))))


@pytest.fixture(scope="module")
def endpoint() -> Iterator[str]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    with open_session(patient(router_config(ZenohOptions(endpoints=(ep,))))):
        yield ep


def frame(k: int, dt: float) -> wire.Poses:
    return wire.Poses(sender="plant", seq=k, t=k * dt, tick=k, poses=[
        wire.VehiclePose(v, (float(j), 0.0, 1.0 + k * 1e-3), rpy=(0.0, 0.0, 0.1))
        for j, v in enumerate(FORMATION.ids)])


def setpoints(k: int | None) -> dict[str, wire.Setpoint]:
    return {v: wire.Setpoint(sender=v, seq=1, t=0.0, tick=k or 0, pos=(0.0, 0.0, 1.0))
            for v in FORMATION.ids}


class Taken:
    def __init__(self) -> None:
        self.lock, self.by_key = threading.Lock(), {}

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.by_key.setdefault(str(sample.key_expr), []).append(
                (sample.payload.to_bytes(), sample.attachment.to_bytes()))

    def wait_for(self, n: int) -> dict:
        deadline = time.monotonic() + WAIT_S
        while sum(len(v) for v in self.by_key.values()) < n:
            assert time.monotonic() < deadline, self.by_key.keys()
            time.sleep(0.005)  # polling a condition, with a deadline
        with self.lock:
            return dict(self.by_key)


def until_matched(pubs) -> None:
    """Until every one of ``pubs`` (RosPublisher) knows a subscriber matches it."""
    deadline = time.monotonic() + WAIT_S
    while not all(has_subscribers(p.zenoh) for p in pubs):
        assert time.monotonic() < deadline
        time.sleep(0.005)  # polling a condition, with a deadline


def tokens_until(s: zenoh.Session, key: str, n: int) -> set[str]:
    """The tokens under ``key`` once ``n`` are there (or at the deadline): a token declared
    a moment ago may not yet have reached the router when a query asks for it."""
    deadline = time.monotonic() + WAIT_S
    while True:
        tokens = {str(r.ok.key_expr) for r in s.liveliness().get(key, timeout=1.0)}
        if len(tokens) >= n or time.monotonic() > deadline:
            return tokens
        time.sleep(0.01)  # polling a condition, with a deadline


def test_off_is_none_and_a_bad_id_is_a_scenario_error(endpoint):
    assert ros2_publishing(None, FORMATION, "plant", None) is None  # type: ignore[arg-type]
    bad = msgspec.structs.replace(FORMATION, vehicles=[
        msgspec.structs.replace(FORMATION.vehicles[0], id="1st"), *FORMATION.vehicles[1:]])
    with client_session(endpoint) as s, pytest.raises(ScenarioError, match="'1st'"):
        ros2_publishing(s, bad, "plant", options.Ros2Options())


def test_publishing_tokens_decimated_poses_and_markers(endpoint):
    dt, opts = 0.01, options.Ros2Options(domain=5, hz=10.0, markers_hz=2.0)
    with client_session(endpoint) as host_s, client_session(endpoint) as ros_s:
        poses, marks = Taken(), Taken()
        subs = [ros_s.declare_subscriber("5/*/pose/**", poses)]
        flush(ros_s, "5/*/pose/**")
        with Ros2Publishing(host_s, FORMATION, "plant", opts) as ros2:
            tokens = tokens_until(ros_s, "@ros2_lv/5/**", 2 * (len(FORMATION.ids) + 1))
            assert len(tokens) == 2 * (len(FORMATION.ids) + 1)
            until_matched(ros2._pubs.values())
            for k in range(51):  # 0.5 s of 10 ms ticks: poses at 0, 0.1, ... 0.5
                ros2.publish(frame(k, dt), setpoints)
            got = poses.wait_for(6 * len(FORMATION.ids))
            subs.append(ros_s.declare_subscriber("5/feswarm/markers/**", marks))
            flush(ros_s, "5/feswarm/markers/**")
            until_matched([ros2._markers_pub])
            for k in range(51, 152):  # markers at 2 Hz once one listens: 0.51, 1.01, 1.51
                ros2.publish(frame(k, dt), setpoints)
            markers_got = marks.wait_for(3)
        for s in subs:
            s.undeclare()
        deadline = time.monotonic() + WAIT_S  # every token undeclared on exit
        while list(ros_s.liveliness().get("@ros2_lv/5/**", timeout=1.0)):
            assert time.monotonic() < deadline, "tokens left after exit"
            time.sleep(0.01)  # polling a condition, with a deadline
    for uav in FORMATION.ids:
        samples = got[graph.vehicle_publications(5, str(host_s.info.zid()), [uav])[uav].key]
        seqs = [struct.unpack_from("<q", att)[0] for _, att in samples[:6]]
        assert seqs == [1, 2, 3, 4, 5, 6]
        stamps = [TS.deserialize_cdr(p, "geometry_msgs/msg/PoseStamped").header.stamp
                  for p, _ in samples[:6]]
        assert [s.sec * 1e9 + s.nanosec for s in stamps] == pytest.approx(
            [k * 1e8 for k in range(6)], abs=10)
    (key, samples), = markers_got.items()
    assert len(samples) == 3 and [struct.unpack_from("<q", a)[0] for _, a in samples] == [
        1, 2, 3]
    back = TS.deserialize_cdr(samples[0][0], "visualization_msgs/msg/MarkerArray")
    assert {m.ns for m in back.markers} >= {"vehicles", "labels", "setpoints", "graph"}
