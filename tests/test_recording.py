"""`feswarm record` / `feswarm run --record`: every message of a run into MCAP, read back
with the mcap reader, every schema checked, and the Foxglove scene decoded."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter

import msgspec
import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from scipy.spatial.transform import Rotation

from feswarm.kernel import wire
from feswarm.kernel.recording import SCENARIO_ATTACHMENT
from feswarm.kernel.scenario import Scenario
from feswarm.monitor.scene import box_edges, cell_edges, rotation_quaternion
from tests.conftest import ROOT, read_summary

WIRE_TYPES = {f"feswarm.{c.__name__}": c for c in (wire.Pose, wire.Poses, wire.Setpoint,
                                                   wire.RunState, wire.Status, wire.UavStatus,
                                                   wire.EStop, wire.Density)}


def scene_decoder(schema):
    """The protobuf class of a Foxglove schema, from the file's own FileDescriptorSet."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def record_run(tmp_path, scenario: str, *flags: str):
    out, mcap = tmp_path / "run", tmp_path / "run.mcap"
    res = subprocess.run([sys.executable, "-m", "feswarm", "run", "--no-plots",
                          scenario, "--out", str(out),
                          "--record", str(mcap), "--no-progress", *flags], cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return read_summary(out), mcap


def read_back(mcap):
    """Per topic the decoded messages, every raw one checked against its schema."""
    topics: dict[str, list] = {}
    with open(mcap, "rb") as fh:
        reader = make_reader(fh)
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        decoders = {}
        for schema, channel, message in reader.iter_messages():
            name = schema.name
            if name in WIRE_TYPES:
                cls = WIRE_TYPES[name]
                assert schema.encoding == "jsonschema" and channel.message_encoding == "msgpack"
                expected = json.loads(json.dumps(msgspec.json.schema(cls)))  # tuples as lists
                assert json.loads(schema.data) == expected
                assert wire.message_type(channel.topic) is cls
                msg = msgspec.msgpack.decode(message.data, type=cls)  # strict
                assert message.publish_time == message.log_time
            elif name.startswith("foxglove."):
                assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
                if name not in decoders:
                    decoders[name] = scene_decoder(schema)
                msg = decoders[name].FromString(message.data)
            else:
                assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
                msg = json.loads(message.data)
            topics.setdefault(channel.topic, []).append((message, msg))
    return topics, attachments


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_a_recorded_formation_holds_every_message_and_a_foxglove_scene(tmp_path):
    s, mcap = record_run(tmp_path, "formation", "--duration", "2")
    topics, attachments = read_back(mcap)
    sc = msgspec.msgpack.decode(attachments[SCENARIO_ATTACHMENT], type=Scenario)
    assert sc.name == "formation" and sc.duration_s == 2.0
    # Nothing lost: every frame the monitor recorded, and every agent's every answer.
    frames = topics["fes/v1/formation/space/all"]
    assert len(frames) == s.samples == 401
    assert [m.tick for _, m in frames] == list(range(401))
    for v in sc.ids:
        assert len(topics[f"fes/v1/formation/uav/{v}/setpoint"]) == \
            s.processes[f"agent/{v}"].agent.steps
    alive = Counter(t.split("/")[4] for t in topics if "/alive/" in t)
    assert alive["agent"] == 5 and alive["plant"] == 1 and alive["monitor"] == 1
    scenes = topics["/scene"]
    assert 20 <= len(scenes) <= 21  # 10 Hz of the run's clock over 2 s
    ids = {e.id for e in scenes[-1][1].entities}
    assert ids == {"region", "graph", *(f"vehicle/{v}" for v in sc.ids)}
    region = next(e for e in scenes[-1][1].entities if e.id == "region")
    assert len(region.lines[0].points) == 24  # 12 edges
    f1 = next(e for e in scenes[-1][1].entities if e.id == "vehicle/f1")
    last = frames[-1][1]
    assert f1.spheres[0].pose.position.x == pytest.approx(
        next(p.pos for p in last.poses if p.uav == "f1")[0], abs=0.05)
    errors = [m for _, m in topics["/error"]]
    assert [e["t"] for e in errors] == sorted(e["t"] for e in errors)
    assert set(errors[-1]["error_m"]) == {"f1", "f2", "f3"}
    assert errors[-1]["max_m"] == max(errors[-1]["error_m"].values())


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_a_recorded_coverage_shows_its_cells_and_demand(tmp_path):
    s, mcap = record_run(tmp_path, "coverage2d", "--duration", "1")
    topics, _ = read_back(mcap)
    assert len(topics["fes/v1/coverage2d/space/all"]) == s.samples
    assert topics["fes/v1/coverage2d/density"]
    ids = {e.id for e in topics["/scene"][-1][1].entities}
    assert {"cells", "demand", "region"} <= ids
    cells = next(e for e in topics["/scene"][-1][1].entities if e.id == "cells")
    assert {p.z for p in cells.lines[0].points} == {1.0}  # 2D: at the altitude
    assert set(topics["/error"][-1][1]["error_m"]) == {"c1", "c2", "c3", "c4"}


def test_box_and_cell_edges():
    lo, hi = np.zeros(3), np.ones(3)
    assert len(box_edges(lo, hi)) == 12
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1.0)])
    assert len(cell_edges(cube)) == 12  # the triangulated faces' diagonals cancel
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])
    assert len(cell_edges(square)) == 4


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_rotation_quaternion_matches_scipy(seed):
    r = Rotation.random(random_state=seed)
    w, x, y, z = rotation_quaternion(r.as_matrix())
    q = r.as_quat()  # x, y, z, w
    assert np.allclose([x, y, z, w], q, atol=1e-9) or np.allclose([x, y, z, w], -q, atol=1e-9)


@pytest.mark.multiprocess
def test_a_recorder_stopped_by_sigterm_closes_a_readable_file(swarm, tmp_path):
    """Ctrl-C or SIGTERM: what had come is written before the subscriptions close (their
    channels raised once closed: a traceback, and the tail lost), and the file is whole."""
    import signal
    import time

    from tests.conftest import client_session

    mcap = tmp_path / "stopped.mcap"
    swarm.router()
    proc = swarm.spawn("record", "record", "--scenario", "formation", "--out", str(mcap))
    with client_session(swarm.endpoint) as session:
        deadline = time.monotonic() + 60
        while not list(session.liveliness().get(wire.key_alive("formation", "recorder"),
                                                timeout=1.0)):
            assert time.monotonic() < deadline and proc.poll() is None, swarm.logs()
            time.sleep(0.1)  # polling for the recorder's token, with a deadline
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0, swarm.logs()
    log = (tmp_path / "record.log").read_text()
    assert "Traceback" not in log, log
    topics, attachments = read_back(mcap)
    assert SCENARIO_ATTACHMENT in attachments
    assert [t for t in topics if "/alive/recorder/recorder/" in t]  # its own token's coming
