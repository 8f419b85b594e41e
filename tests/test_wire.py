"""Strict decoding: every malformed message is rejected, counted, logged once; none raises."""

import logging
import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.kernel import wire

GOOD_POSE = {"sender": "plant", "seq": 3, "t": 0.015, "tick": 3, "pos": [0.1, 0.2, 1.0],
             "vel": [0.0, 0.0, 0.0], "rpy": [0.0, 0.0, 0.1]}
GOOD_SP = {"sender": "f1", "seq": 7, "t": 0.02, "tick": 4, "pos": [0.5, -0.2, 1.0], "yaw": 0.0}


def enc(obj) -> bytes:
    return msgspec.msgpack.encode(obj)


def with_(base, **kw):
    return {**base, **kw}


def test_round_trip():
    rej = wire.Rejects(logging.getLogger("t"))
    pose = wire.decode(wire.Pose, enc(GOOD_POSE), "k", rej)
    assert pose == wire.Pose(**{**GOOD_POSE, "pos": (0.1, 0.2, 1.0), "vel": (0.0, 0.0, 0.0),
                                "rpy": (0.0, 0.0, 0.1)})
    assert wire.decode(wire.Pose, wire.encode(pose), "k", rej) == pose
    assert rej.total == 0


BAD = [
    pytest.param(b"", id="empty"),
    pytest.param(b"\xc1", id="invalid msgpack byte"),
    pytest.param(enc(GOOD_POSE)[:-3], id="truncated"),
    pytest.param(enc([1, 2, 3]), id="array instead of map"),
    pytest.param(enc(with_(GOOD_POSE, pos=[0.0, 0.0])), id="short vector"),
    pytest.param(enc(with_(GOOD_POSE, pos=["a", 0.0, 0.0])), id="string coordinate"),
    pytest.param(enc(with_(GOOD_POSE, pos=[math.nan, 0.0, 0.0])), id="NaN"),
    pytest.param(enc(with_(GOOD_POSE, pos=[0.0, math.inf, 0.0])), id="inf"),
    pytest.param(enc(with_(GOOD_POSE, pos=[0.0, 0.0, -1e9])), id="out of range"),
    pytest.param(enc(with_(GOOD_POSE, seq=-1)), id="negative seq"),
    pytest.param(enc(with_(GOOD_POSE, t=math.nan)), id="NaN time"),
    pytest.param(enc(with_(GOOD_POSE, sender="a/b")), id="sender with slash"),
    pytest.param(enc(with_(GOOD_POSE, sender="")), id="empty sender"),
    pytest.param(enc({k: v for k, v in GOOD_POSE.items() if k != "tick"}), id="missing field"),
    pytest.param(enc(with_(GOOD_POSE, tick=True)), id="bool as int"),
    pytest.param(enc(with_(GOOD_POSE, rpy=[0.0, 0.0, 1e6])), id="absurd angle"),
]


@pytest.mark.parametrize("payload", BAD)
def test_malformed_pose_is_rejected_and_counted(payload):
    rej = wire.Rejects(logging.getLogger("t"))
    assert wire.decode(wire.Pose, payload, "fes/v1/s/uav/f1/pose", rej) is None
    assert rej.total == 1


def test_setpoint_bounds_and_types():
    rej = wire.Rejects(logging.getLogger("t"))
    assert wire.decode(wire.Setpoint, enc(GOOD_SP), "k", rej) is not None
    for bad in (with_(GOOD_SP, yaw=math.nan), with_(GOOD_SP, pos=[1e5, 0, 0]),
                with_(GOOD_SP, tick=1.5), with_(GOOD_SP, pos=None)):
        assert wire.decode(wire.Setpoint, enc(bad), "k", rej) is None
    assert rej.total == 4


def test_unknown_fields_are_tolerated_for_schema_evolution():
    rej = wire.Rejects(logging.getLogger("t"))
    assert wire.decode(wire.Pose, enc(with_(GOOD_POSE, newer_field=1)), "k", rej) is not None


def test_each_kind_is_logged_once_and_counted_always(caplog):
    rej = wire.Rejects(logging.getLogger("feswarm.test"))
    with caplog.at_level(logging.WARNING):
        for _ in range(50):
            wire.decode(wire.Pose, b"\xc1", "k", rej)
            wire.decode(wire.Pose, enc(with_(GOOD_POSE, pos=[math.nan, 0, 0])), "k", rej)
    assert rej.total == 100
    assert rej.by_kind == {"Pose: malformed": 50, "Pose: invalid": 50}
    assert len([r for r in caplog.records if "rejected" in r.message]) == 2


DECODED = (wire.Pose, wire.Setpoint, wire.RunState, wire.Status, wire.UavStatus, wire.EStop,
           wire.Density)


@settings(max_examples=500)
@given(st.binary(max_size=200))
def test_random_bytes_are_rejected_and_counted_or_decode_to_a_valid_message(payload):
    """Never raises; every payload a decoder does not return is counted once, as malformed
    or invalid (no other kind: that would be a decoder failing), and what it returns is a
    valid message of its type."""
    rej = wire.Rejects(logging.getLogger("t"))
    try:
        msgspec.msgpack.decode(payload)
        well_formed = True
    except msgspec.DecodeError:
        well_formed = False
    accepted = []
    for cls in DECODED:
        msg = wire.decode(cls, payload, "k", rej)
        if msg is not None:
            assert well_formed and type(msg) is cls
            assert msgspec.msgpack.decode(wire.encode(msg), type=cls) == msg
            accepted.append(cls)
    assert rej.total == len(DECODED) - len(accepted)
    assert set(rej.by_kind) <= {f"{c.__name__}: {why}" for c in DECODED if c not in accepted
                                for why in ("malformed", "invalid")}
    assert all(rej.by_kind.get(f"{c.__name__}: malformed", 0)
               + rej.by_kind.get(f"{c.__name__}: invalid", 0) == (c not in accepted)
               for c in DECODED)


json_like = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                 max_size=6),
    max_leaves=20)


@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
@settings(max_examples=500)
@given(json_like)
def test_random_structures_never_raise(obj):
    try:
        payload = enc(obj)
    except (OverflowError, msgspec.EncodeError):
        return
    rej = wire.Rejects(logging.getLogger("t"))
    for cls in (wire.Pose, wire.Setpoint):
        msg = wire.decode(cls, payload, "k", rej)
        if msg is not None:  # anything accepted is physically sane
            assert all(math.isfinite(c) and abs(c) <= 1e4 for c in msg.pos)


def test_keys_are_versioned_and_fixed_depth():
    assert wire.key_pose("s", "f1") == "fes/v1/s/uav/f1/pose"
    assert wire.key_setpoint("s") == "fes/v1/s/uav/*/setpoint"
    assert wire.key_alive("s", "agent", "f1") == "fes/v1/s/alive/agent/f1/*"
    assert wire.token_of("fes/v1/s/alive/agent/f1/0a1b") == ("f1", "0a1b")
    assert wire.uav_of(wire.key_pose("s", "cf-7")) == "cf-7"


def test_a_status_counts_only_on_its_own_key():
    """A well-formed Status claiming another process (an agent posing as the plant, from
    the one status key access control lets it publish on) is not that process' status."""
    st = wire.Status(sender="plant", seq=0, t=0.0, role="plant", state="done",
                     controllers={"f1": "mpc"})
    assert wire.status_from_its_sender(wire.key_status("s", "plant", "plant"), st)
    assert not wire.status_from_its_sender(wire.key_status("s", "agent", "f2"), st)
    assert not wire.status_from_its_sender(wire.key_status("s", "plant", "p2"), st)
    assert not wire.status_from_its_sender(f"{wire.PREFIX}/s/**", st)


def test_the_typed_counters_keep_the_status_readable_both_ways():
    """wire.py's schema rules for item 5's fields: a Status from a sender without them reads
    with their defaults, and a reader without them (an older feswarm) reads a new one."""
    from feswarm.kernel.counters import AgentCounters, VehicleLink

    class OlderStatus(wire.Msg, frozen=True):  # Status before the typed counters
        role: wire.Role
        state: str
        rejected: int = 0
        counters: dict[str, int] = {}

    older = msgspec.msgpack.encode(OlderStatus(sender="f1", seq=1, t=2.0, role="agent",
                                               state="running"))
    rejects = wire.Rejects(logging.getLogger("test"))
    got = wire.decode(wire.Status, older, "k", rejects)
    assert got is not None and got.agent_counters is None and got.host_counters is None
    assert got.rejects == {} and got.links == {}
    new = wire.Status(sender="f1", seq=2, t=3.0, role="agent", state="running",
                      agent_counters=AgentCounters(steps=5), rejects={"Pose: invalid": 2},
                      links={"f1": VehicleLink(setpoints=3)})
    back = msgspec.msgpack.decode(wire.encode(new), type=OlderStatus)
    assert (back.sender, back.state, back.counters) == ("f1", "running", {})
    assert wire.decode(wire.Status, wire.encode(new), "k", rejects) == new
    assert rejects.total == 0


@given(st.dictionaries(
    st.sampled_from(["flying_s", "setpoint_hz", "pose_hz", "latency_ms", "link_quality",
                     "command_latency_p95_ms", "hover_thrust_n"]),
    st.floats(allow_nan=True, allow_infinity=True) | st.none()))
def test_a_bridges_measured_link_figures_always_make_a_status_every_reader_takes(figures):
    """A figure as measured may be NaN, infinite or past its bound (cflib's link quality,
    100 - 10 x retries, goes below 0): one such value on the wire would make the monitor
    reject the bridge's whole Status. measured_link makes each valid, keeping the finite
    ones in bounds as they are."""
    from feswarm.kernel.counters import measured_link

    fields = {k: v for k, v in figures.items()
              if v is not None or k not in ("flying_s", "setpoint_hz", "pose_hz")}
    link = measured_link(fields)
    st_ = wire.Status(sender="bridge", seq=0, t=0.0, role="bridge", state="running",
                      links={"m1": link, "m2~cf9": link})
    rejects = wire.Rejects(logging.getLogger("test"))
    got = wire.decode(wire.Status, wire.encode(st_), "k", rejects)
    assert got is not None and rejects.total == 0
    for k, v in fields.items():
        if v is not None and math.isfinite(v) and 0.0 <= v <= 100.0:
            assert getattr(got.links["m1"], k) == v
