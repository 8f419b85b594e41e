"""Poses by tile (feswarm.kernel.space, wire.Poses): strict decoding, one put per occupied
tile and tick then the tick marker, the monitors' frame, and a vehicle's own key put in
coverage only while someone listens to it."""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import pytest
import zenoh
from feswarm.plant.sim_fleet import IdealFleet
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.host.host import VehicleHost
from feswarm.kernel import wire
from feswarm.kernel.scenario import load_scenario, resolve_scenario

QOS = dict(congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.DATA_HIGH)
COORD = st.floats(-1e4, 1e4, allow_nan=False)


def rejects() -> wire.Rejects:
    return wire.Rejects(logging.getLogger("test"))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["c1", "c2", "f-3"]), st.tuples(COORD, COORD, COORD)),
                max_size=8), st.integers(0, 10**11))
def test_a_batch_round_trips_and_each_entry_is_the_pose_its_own_key_would_carry(entries, k):
    msg = wire.Poses(sender="plant", seq=k, t=k * 0.005, tick=k,
                     poses=[wire.VehiclePose(u, p) for u, p in entries])
    back = wire.decode(wire.Poses, wire.encode(msg), "k", rejects())
    assert back == msg
    for v in back.poses:
        assert back.pose(v) == wire.Pose(sender="plant", seq=k, t=k * 0.005, tick=k, pos=v.pos)


@pytest.mark.parametrize("bad", [
    [["c1", [math.nan, 0.0, 1.0], [0.0] * 3, [0.0] * 3]],  # not a number
    [["c/1", [0.0, 0.0, 1.0], [0.0] * 3, [0.0] * 3]],  # not one key chunk
    [["c1", [0.0, 0.0], [0.0] * 3, [0.0] * 3]],  # two coordinates
    [["c1", [0.0, 0.0, 1e5], [0.0] * 3, [0.0] * 3]],  # out of any region
    [["c1", [0.0, 0.0, 1.0], [0.0] * 3, [0.0] * 3]] * (wire.MAX_BATCH + 1),  # too many
])
def test_a_bad_entry_rejects_the_whole_batch(bad):
    import msgspec

    r = rejects()
    payload = msgspec.msgpack.encode({"sender": "plant", "seq": 1, "t": 0.0, "tick": 1,
                                      "poses": bad})
    assert wire.decode(wire.Poses, payload, "k", r) is None
    assert r.by_kind == {"Poses: invalid": 1}


def router_pair():
    """A router on a free port and two clients: (router, host side, observer side)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = f"tcp/127.0.0.1:{port}"

    def conf(mode: str) -> zenoh.Config:
        c = zenoh.Config()
        c.insert_json5("mode", f'"{mode}"')
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("listen/endpoints" if mode == "router" else "connect/endpoints",
                       f'["{ep}"]')
        return c

    router = zenoh.open(conf("router"))
    return router, zenoh.open(conf("client")), zenoh.open(conf("client"))


def wait_until(cond, timeout=20.0) -> bool:
    """Poll a condition with a deadline (what Zenoh propagates has no event to wait on)."""
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


@pytest.mark.multiprocess
def test_coverage_puts_one_batch_per_occupied_tile_then_the_marker_and_own_keys_if_heard():
    sc = load_scenario(resolve_scenario("coverage2d"))
    router, plant, observer = router_pair()
    try:
        fleet = IdealFleet(sc, 0.005)
        ids = fleet.ids
        tiles = observer.declare_subscriber(wire.key_space(sc.name, "**"),
                                            zenoh.handlers.FifoChannel(10_000))
        with VehicleHost(plant, sc, "plant", "plant", qos=QOS, fleet=fleet,
                         counters=fleet.counters) as host:
            frame_sub = observer.declare_subscriber(wire.key_space_frame(sc.name),
                                                    zenoh.handlers.FifoChannel(100))
            assert wait_until(lambda: host._frame_pub.matching_status.matching)
            pos = fleet.measure().pos
            from feswarm.kernel.tiles import tiles_of

            occupied = {tuple(t) for t in tiles_of(pos, np.array(sc.region.lo),
                                                   np.array(sc.region.hi),
                                                   sc.coverage.tile_m).tolist()}
            host.publish_poses(*host.encode_poses(fleet.measure(), 0, 0.0))
            # Nobody listens to the vehicles' own keys: one put per occupied tile, the
            # marker and the frame.
            assert host.counters.pose_puts == len(occupied) + 2
            own = observer.declare_subscriber(wire.key_pose(sc.name, ids[0]),
                                              zenoh.handlers.FifoChannel(100))
            assert wait_until(lambda: host._pose_pubs[ids[0]].matching_status.matching)
            host.publish_poses(*host.encode_poses(fleet.measure(), 1, 0.005))
            assert host.counters.pose_puts == 2 * (len(occupied) + 2) + 1
            # Order on the wire: every tile of a tick, then its marker (then the frame, which
            # ``space/**`` matches too; a tile subscription, three chunks deep, does not).
            assert not zenoh.KeyExpr(wire.key_space(sc.name, "1/2/*")).intersects(
                zenoh.KeyExpr(wire.key_space_frame(sc.name)))
            keys = []
            assert wait_until(lambda: (keys.extend(
                str(s.key_expr) for s in iter(tiles.handler.try_recv, None))
                or keys.count(wire.key_space_tick(sc.name)) == 2))
            keys = [k for k in keys if k != wire.key_space_frame(sc.name)]
            first_marker = keys.index(wire.key_space_tick(sc.name))
            assert first_marker == len(occupied)
            assert keys[first_marker + 1 + len(occupied)] == wire.key_space_tick(sc.name)
            frames = []
            assert wait_until(lambda: frames.extend(iter(frame_sub.handler.try_recv, None))
                              or len(frames) == 2)
            f = wire.decode(wire.Poses, frames[1].payload.to_bytes(), "k", rejects())
            assert [v.uav for v in f.poses] == ids and f.tick == 1
            mine = []
            assert wait_until(lambda: mine.extend(iter(own.handler.try_recv, None))
                              or len(mine) == 1)
            p = wire.decode(wire.Pose, mine[0].payload.to_bytes(), "k", rejects())
            assert p.tick == 1 and p.pos == tuple(pos[0].tolist())
            own.undeclare()
            frame_sub.undeclare()
    finally:
        for s in (observer, plant, router):
            s.close()
