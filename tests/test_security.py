"""Authentication and access control (deploy/zenoh/secure/): a real router with the secure
config, the formation swarm with one user per process, and an intruder.

Shown: without credentials (or with a wrong password) no session opens; with agent f2's
credentials, setpoints for f1, poses, the run's phase, an emergency stop, wildcard puts and a
forged liveliness token of f1 are all dropped by the router, so the plant never sees them
(its rejected count stays 0) and the swarm converges as if they had never been sent. A
coverage run covers the remaining keys (tiles, the plant's queryable, the density). TLS:
the same users and rules over a tls/ link, with test certificates from openssl.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading

import numpy as np
import pytest
import zenoh

from feswarm.kernel import wire
from feswarm.kernel.session import ZenohOptions, client_config
from tests.conftest import ROOT, read_summary, wait_for_port

SECURE = ROOT / "deploy" / "zenoh" / "secure"
REL = "deploy/zenoh/secure"  # the configs' paths are relative to the repository root
RUN_TIMEOUT_S = 240
SWARM = "formation"


def creds(user: str) -> list[str]:
    return ["--zenoh-config", f"{REL}/clients/{user}.json5"]


def start_router(swarm, config: str = f"{REL}/router.json5",
                 endpoint: str | None = None) -> None:
    swarm.spawn("router", "router", "--listen", endpoint or swarm.endpoint,
                "--zenoh-config", config, connect=False)
    wait_for_port(swarm.port, 30)


def session_config(endpoint: str, user: str | None = None, password: str | None = None,
                   timeout_ms: int = 3000) -> zenoh.Config:
    """A client config as feswarm builds it, but failing after ``timeout_ms`` instead of
    waiting for the router forever."""
    conf = client_config(ZenohOptions(
        endpoints=(endpoint,), connect_timeout_ms=timeout_ms,
        config_file=str(SECURE / "clients" / f"{user}.json5") if user else None))
    if password is not None:
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return conf


def dictionary() -> dict[str, str]:
    lines = (SECURE / "credentials.txt").read_text().splitlines()
    return dict(line.split(":", 1) for line in lines if line.strip())


def test_configs_agree_with_each_other():
    """Every user of the dictionary has a client file with its password and an ACL subject;
    the TLS router has the very same access control as the TCP one."""
    users = dictionary()
    tcp = zenoh.Config.from_file(str(SECURE / "router.json5"))
    tls = zenoh.Config.from_file(str(SECURE / "router-tls.json5"))
    acl = json.loads(tcp.get_json("access_control"))
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert json.loads(tls.get_json("access_control")) == acl
    subjects = {s["id"]: s.get("usernames") for s in acl["subjects"]}
    for user, password in users.items():
        c = zenoh.Config.from_file(str(SECURE / "clients" / f"{user}.json5"))
        auth = json.loads(c.get_json("transport/auth/usrpwd"))
        assert (auth["user"], auth["password"]) == (user, password)
        assert subjects[user] == [user]
    assert set(subjects["authenticated"]) == set(users)
    assert all(r["permission"] == "allow" for r in acl["rules"])  # deny comes by default


@pytest.mark.multiprocess
def test_no_session_without_credentials_or_with_a_wrong_password(swarm):
    start_router(swarm)
    stranger = session_config(swarm.endpoint, "f1", timeout_ms=1000)
    stranger.insert_json5("transport/auth/usrpwd/user", '"f9"')  # not in the dictionary
    for conf in (session_config(swarm.endpoint, timeout_ms=1000),
                 session_config(swarm.endpoint, "f1", password="not-the-password",
                                timeout_ms=1000),
                 stranger):
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf).close()
    # The real credentials do open one (the router is the same).
    zenoh.open(session_config(swarm.endpoint, "f1")).close()


def intruder_puts(session: zenoh.Session) -> int:
    """What agent f2's credentials must not be able to do; returns how many puts."""
    block = {"congestion_control": zenoh.CongestionControl.BLOCK}
    forged_setpoint = wire.encode(wire.Setpoint(sender="f1", seq=10**12, t=0.0, tick=1,
                                                pos=(1.8, 1.8, 1.8)))
    forged_pose = wire.encode(wire.Pose(sender="plant", seq=10**12, t=0.0, tick=10**12,
                                        pos=(1.8, 1.8, 1.8)))
    done = wire.encode(wire.RunState(sender="plant", seq=10**12, t=0.0, phase="done",
                                     duration=1.0, clock="lockstep"))
    puts = [(wire.key_setpoint(SWARM, "f1"), forged_setpoint),
            (wire.key_pose(SWARM, "f1"), forged_pose),
            (wire.key_space(SWARM, "0/0/0"), forged_pose),
            (wire.key_run(SWARM), done),
            (wire.key_estop(SWARM), wire.encode(wire.EStop(sender="f2", seq=1, t=0.0,
                                                           kill=True))),
            (wire.key_status(SWARM, "plant", "plant"), b"\xc1"),
            (f"{wire.PREFIX}/{SWARM}/**", forged_setpoint),  # wider than any allow rule
            ("**", forged_setpoint)]
    n = 0
    for _ in range(50):
        for key, payload in puts:
            session.put(key, payload, **block)
            n += 1
    return n


@pytest.mark.multiprocess
def test_intruder_with_agent_f2_credentials_has_no_effect_and_the_swarm_converges(swarm,
                                                                                 tmp_path):
    start_router(swarm)
    # The intruder comes first, holding f1's liveliness token: were it let through, the real
    # agent f1 would refuse to start as a duplicate and the run would never begin.
    intruder = zenoh.open(session_config(swarm.endpoint, "f2"))
    try:
        forged_token = intruder.liveliness().declare_token(
            wire.key_token(SWARM, "agent", "f1", intruder))
        running = threading.Event()

        def on_run(sample):  # reading is allowed to every authenticated user
            if b"running" in sample.payload.to_bytes():
                running.set()

        run_sub = intruder.declare_subscriber(wire.key_run(SWARM), on_run)
        out = tmp_path / "out"
        common = ["--scenario", SWARM, "--duration", "16"]  # the masters stop at 12.5 s
        swarm.spawn("monitor", "monitor", *common, "--out", str(out), *creds("monitor"))
        for v in ("m1", "m2", "f1", "f2", "f3"):
            swarm.spawn(f"agent-{v}", "agent", *common, "--id", v, *creds(v))
        swarm.spawn("plant", "plant", *common, *creds("plant"))
        assert running.wait(120), swarm.logs()
        run_sub.undeclare()  # (its own puts would reach it: they never leave its session)
        assert intruder_puts(intruder) == 400
        forged_token.undeclare()
    finally:
        intruder.close()

    assert swarm.wait("monitor", RUN_TIMEOUT_S) == 0, swarm.logs()
    for name in swarm.procs:
        if name != "router":
            assert swarm.wait(name, 30) == 0, swarm.logs()
    s = read_summary(out)
    procs = s.processes
    # Every legitimate process could publish its status (and its liveliness token, or the
    # plant would not have started).
    assert {"plant/plant", "agent/m1", "agent/m2", "agent/f1", "agent/f2",
            "agent/f3"} <= procs.keys()
    plant = procs["plant/plant"]
    assert plant.rejected == 0, plant  # no forged setpoint arrived, not even a stale one
    assert plant.host.setpoints_clamped == 0  # the 1.8 m forgery would have been clamped
    h = plant.host
    assert h.safety_hold == h.safety_land == h.safety_landed == h.safety_lost == 0, plant
    assert s.rejected_messages == 0
    assert s.samples == 3201  # 16 s at 200 Hz: the forged "done" ended nothing
    assert s.formation.final_error_m < 0.01
    pos = {p.id: np.array(p.pos) for p in s.final_positions}
    assert np.linalg.norm(pos["f1"] - (pos["m1"] + (pos["m2"] - pos["m1"]) / 4)) < 0.01


@pytest.mark.multiprocess
@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test certificates")
def test_tls_variant_authenticates_and_enforces_the_same_rules(swarm, tmp_path):
    subprocess.run([sys.executable, str(SECURE / "gen.py"), "--tls-only", "--out",
                    str(tmp_path)], check=True, capture_output=True, cwd=ROOT)
    config = tmp_path / "router-tls.json5"
    config.write_text((SECURE / "router-tls.json5").read_text()
                      .replace(f'"{REL}/tls/', f'"{tmp_path}/tls/'))
    endpoint = f"tls/localhost:{swarm.port}"
    start_router(swarm, str(config), endpoint)

    def tls_config(user: str | None, **kw) -> zenoh.Config:
        conf = session_config(endpoint, user, **kw)
        conf.insert_json5("transport/link/tls/root_ca_certificate",
                          json.dumps(str(tmp_path / "tls" / "ca.pem")))
        return conf

    with pytest.raises(zenoh.ZError):
        zenoh.open(tls_config(None)).close()
    # A plain TCP client gets nowhere near a TLS listener.
    with pytest.raises(zenoh.ZError):
        zenoh.open(session_config(f"tcp/127.0.0.1:{swarm.port}", "f1")).close()
    got: list[str] = []
    arrived = threading.Condition()

    def on_sample(sample):
        with arrived:
            got.append(str(sample.key_expr))
            arrived.notify_all()

    def wait_for(n: int) -> None:
        with arrived:
            assert arrived.wait_for(lambda: len(got) >= n, 10), got

    block = zenoh.CongestionControl.BLOCK
    with zenoh.open(tls_config("plant")) as plant, zenoh.open(tls_config("f2")) as f2:
        sub = plant.declare_subscriber(f"{wire.PREFIX}/{SWARM}/**", on_sample)
        # A publisher learns of the subscriber through the router: declare, then wait for it.
        pubs = [f2.declare_publisher(wire.key_setpoint(SWARM, u), congestion_control=block)
                for u in ("f1", "f2")]
        status = f2.declare_publisher(wire.key_status(SWARM, "agent", "f2"),
                                      congestion_control=block)
        for _ in range(500):
            if all(p.matching_status.matching for p in (pubs[1], status)):
                break
            threading.Event().wait(0.02)  # polling a condition, with a bound
        else:
            raise AssertionError("the router never told f2 about the plant's subscriber")
        for pub in pubs:
            pub.put(b"x")
        status.put(b"x")
        wait_for(2)
        status.put(b"x")  # a barrier: whatever the router let through has arrived by now
        wait_for(3)
        sub.undeclare()
    assert sorted(got) == [wire.key_status(SWARM, "agent", "f2")] * 2 + [
        wire.key_setpoint(SWARM, "f2")]


@pytest.mark.multiprocess
def test_secure_coverage_run_with_density_driver_and_space_queries(swarm, tmp_path):
    """The other keys: tiles under space/**, the plant's queryable and its replies, the
    density driver's demand and its liveliness token."""
    out = tmp_path / "out"
    start_router(swarm)
    common = ["--scenario", str(ROOT / "tests" / "scenarios" / "cov_short.toml")]
    swarm.spawn("monitor", "monitor", *common, "--out", str(out), *creds("monitor"))
    swarm.spawn("density", "density", *common, *creds("density"))
    for v in ("c1", "c2", "c3", "c4"):
        swarm.spawn(f"agent-{v}", "agent", *common, "--id", v, *creds(v))
    swarm.spawn("plant", "plant", *common, *creds("plant"))
    assert swarm.wait("monitor", RUN_TIMEOUT_S) == 0, swarm.logs()
    for name in swarm.procs:
        if name != "router":
            assert swarm.wait(name, 30) == 0, swarm.logs()
    s = read_summary(out)
    assert s.samples == 2401 and s.rejected_messages == 0
    assert s.processes["plant/plant"].host.space_queries > 0  # queries in, replies out
    rho = s.coverage.final_density  # the demand at the end, as the density driver sent it
    assert len(rho.weights) == len(rho.means) == len(rho.covs) > 0
    for v in ("c1", "c2", "c3", "c4"):
        p = s.processes[f"agent/{v}"]
        assert p.state == "done" and p.agent.steps == 2401, (v, p)
        a = p.agent
        assert a.density_updates > 0 and a.sensed > 0 and a.sensing_misses == 0, (v, p)
    # Everyone finished (an agent that left at the end is not taken for a lost one), and
    # the swarm converged under access control too.
    assert s.coverage.agents_alive_at_end == ["c1", "c2", "c3", "c4"]
    assert s.coverage.centroid_gap_m < 0.01
