"""The motion-capture pose source, with a stand-in for the cameras (the true edge)."""

import math
import threading
import types

from feswarm.bridge.mocap import MocapSource, yaw_of_quaternion


class FakeMocap:
    """motioncapture's interface: waitForNextFrame(), rigidBodies {name: body}."""

    def __init__(self, frames):
        self.frames = list(frames)
        self.rigidBodies = {}
        self.done = threading.Event()

    def waitForNextFrame(self):
        if not self.frames:
            self.done.set()
            threading.Event().wait(0.01)
            raise RuntimeError("no more frames")
        self.rigidBodies = self.frames.pop(0)


def body(x, y, z, yaw=0.0):
    q = types.SimpleNamespace(w=math.cos(yaw / 2), x=0.0, y=0.0, z=math.sin(yaw / 2))
    return types.SimpleNamespace(position=(x, y, z), rotation=q)


def test_frames_become_poses_and_external_poses():
    fake = FakeMocap([{"f1": body(1, 2, 0.5, 0.3), "other": body(0, 0, 0)},
                      {"f1": body(float("nan"), 0, 0), "f2": body(3, 3, 1)},
                      {"f1": body(1.1, 2, 0.5), "f2": body(3, 3, 1)}])
    poses, extpos = [], []

    def broken(pos, quat):
        raise OSError("radio gone")  # one vehicle's failure must not stop the feed

    src = MocapSource("vicon", "host", ["f1", "f2"],
                      lambda i, t, p, yaw, v: poses.append((i, p, round(yaw, 6))),
                      forward={"f1": lambda p, q: extpos.append((p, q)), "f2": broken},
                      connect=lambda kind, opts: fake)
    src.start()
    assert fake.done.wait(5)
    src.stop()
    assert poses[0] == ("f1", (1.0, 2.0, 0.5), 0.3)
    assert ("f1", (1.1, 2.0, 0.5), 0.0) in poses
    assert not [p for p in poses if p[0] == "other" or math.isnan(p[1][0])]  # occluded: none
    # The orientation goes with the position (x, y, z, w): the estimator observes the yaw.
    q03 = (0.0, 0.0, math.sin(0.15), math.cos(0.15))
    assert extpos == [((1.0, 2.0, 0.5), q03), ((1.1, 2.0, 0.5), (0.0, 0.0, 0.0, 1.0))]
    assert [p for p in poses if p[0] == "f2"]  # reported although forwarding failed


def test_dropped_robots_are_neither_reported_nor_forwarded():
    fake = FakeMocap([{"f1": body(1, 2, 0.5)}, {"f1": body(1, 2, 0.6)}])
    poses, extpos = [], []
    src = MocapSource("vicon", "host", ["f1"], lambda i, t, p, y, v: poses.append(i),
                      forward={"f1": lambda p, q: extpos.append(p)},
                      connect=lambda kind, opts: fake)
    src.drop("f1")
    src.start()
    assert fake.done.wait(5)
    src.stop()
    assert poses == [] and extpos == []


def test_yaw_of_quaternion():
    for yaw in (0.0, 1.0, -2.5, math.pi - 1e-9):
        assert yaw_of_quaternion(math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)) == \
            __import__("pytest").approx(yaw)
