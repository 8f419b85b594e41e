"""Authentication and access control: ``feswarm run`` makes fresh credentials for every run
(one user per process, the router's ACL of feswarm.kernel.credentials), ``feswarm keys``
makes a swarm's set for several machines, and ``--open`` is the only way to an open router.

Shown, under the default configuration: a process without credentials (or with a wrong
password, or a second plant with another set's credentials) cannot open a session on the
run's router; a member holding another member's credentials (agent f2's, the density
driver's) tells every lie of issue 25's table at once and the router drops every one of
them: an observer sees none, and the run's timeseries.csv is byte for byte the pinned
unattacked one. On ``--open`` the seed formation gives the very same file. TLS: the same
users and rules over a tls/ link, with test certificates from openssl.

zenoh-python gives a subscriber no trustworthy source of a sample (``Sample.source_info``
is the sender's claim), so these tests rely on the router alone, as the runtime does.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import queue
import shutil
import socket
import stat
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest
import zenoh

from feswarm.kernel import credentials, wire
from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.kernel.session import (
    ZenohOptions,
    client_config,
    flush,
    router_config,
    router_kind,
)
from feswarm.tools.keys import Keys, fresh_keys, make_tls, write_keys
from tests.conftest import ROOT, read_summary, wait_for_port

SECURE = ROOT / "deploy" / "zenoh" / "secure"
REL = "deploy/zenoh/secure"  # the development set's paths are relative to the repository root
RUN_TIMEOUT_S = 400
SWARM = "formation"
#: The seed lockstep runs' timeseries.csv (first 16 hex of sha256), unattacked.
PINNED = {"formation": "6f41898fb9611035", "coverage2d": "d021e73f8660f9c5"}
BLOCK = zenoh.CongestionControl.BLOCK
#: The run's time during which the liars lie on every tick [s].
WINDOW = (1.0, 3.0)
SHIFT = 0.5  # how far a forged pose or setpoint moves f1 [m]
REJECTS = wire.Rejects(logging.getLogger("liar"))


def creds(user: str) -> list[str]:
    """The flags of ``user``'s file of the development set (tests/test_slow_reader.py)."""
    return ["--zenoh-config", f"{REL}/clients/{user}.json5"]


def digest(out: Path) -> str:
    return hashlib.sha256((out / "timeseries.csv").read_bytes()).hexdigest()[:16]


def session_config(endpoint: str, config: Path | None = None, timeout_ms: int = 3000,
                   password: str | None = None) -> zenoh.Config:
    """A client config as feswarm builds it, but failing after ``timeout_ms`` instead of
    waiting for the router forever."""
    conf = client_config(ZenohOptions(endpoints=(endpoint,), connect_timeout_ms=timeout_ms,
                                      config_file=str(config) if config else None))
    if password is not None:
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return conf


def dictionary(path: Path) -> dict[str, str]:
    return dict(line.split(":", 1) for line in path.read_text().splitlines() if line.strip())


# -- the configuration, in-process ------------------------------------------------------------


def test_every_policy_names_known_rules_and_users_and_agents_may_put_only_their_own_keys():
    ids = ["m1", "f1"]
    acl = credentials.access_control(ids)
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s["usernames"] for s in acl["subjects"]}
    users = credentials.users_of(ids)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert all(r["permission"] == "allow" for r in rules.values())  # deny comes by default
    assert set(subjects["authenticated"]) == set(users) == set(subjects) - {"authenticated"}
    for p in acl["policies"]:
        assert set(p["rules"]) <= rules.keys() and set(p["subjects"]) <= subjects.keys(), p
    puts = {p["id"]: sorted(k for r in p["rules"] for k in rules[r]["key_exprs"]
                            if "put" in rules[r]["messages"])
            for p in acl["policies"]}
    assert puts["f1"] == ["fes/v1/*/status/agent/f1", "fes/v1/*/uav/f1/setpoint"]
    assert puts["relay-f1"] == sorted([*puts["f1"], "fes/v1/*/fault"])
    assert puts["run"] == ["fes/v1/*/fault"] and "observer" not in puts
    assert "fes/v1/*/run" in puts["plant"] and "fes/v1/*/run" not in puts["monitor"]
    # No allow rule covers a wider key than a swarm's own: a put on fes/v1/** or ** is denied.
    assert not [k for r in rules.values() for k in r["key_exprs"]
                if k in ("**", "fes/**", "fes/v1/**")]
    with pytest.raises(ValueError, match="ids: 'run'"):
        credentials.users_of(["f1", "run"])


def test_keys_are_private_consistent_and_removed_after_a_run_whichever_way_it_ends(tmp_path):
    keys = write_keys(tmp_path / "k", ["m1", "f1"], seen_as="/keys",
                      connect=["tcp/10.0.0.1:7447"])
    assert stat.S_IMODE(keys.root.stat().st_mode) == 0o700
    files = [keys.router, keys.root / "credentials.txt", *keys.root.glob("clients/*")]
    assert all(stat.S_IMODE(f.stat().st_mode) == 0o600 for f in files)
    passwords = dictionary(keys.root / "credentials.txt")
    assert set(passwords) == set(credentials.users_of(["m1", "f1"]))
    router = zenoh.Config.from_file(str(keys.router))
    assert router_kind(router) == "authenticated"
    assert json.loads(router.get_json("transport/auth/usrpwd/dictionary_file")) == \
        "/keys/credentials.txt"  # where the processes find it (a container's mount)
    for user, password in passwords.items():
        c = zenoh.Config.from_file(str(keys.client(user)))
        auth = json.loads(c.get_json("transport/auth/usrpwd"))
        assert (auth["user"], auth["password"]) == (user, password)
        assert json.loads(c.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447"]
    assert keys.missing(["plant", "f1", "f9"]) == ["f9"]
    with pytest.raises(KeyboardInterrupt), fresh_keys(["f1"]) as run_keys:  # a Ctrl-C
        root = run_keys.root
        assert stat.S_IMODE(root.stat().st_mode) == 0o700 and run_keys.missing(["f1"]) == []
        raise KeyboardInterrupt
    assert not root.exists()


def test_the_committed_development_set_agrees_with_itself():
    """deploy/zenoh/secure/ (gen.py): a client file with its password and an ACL subject for
    every user of the dictionary; the TLS router has the very same access control."""
    users = dictionary(SECURE / "credentials.txt")
    tcp = zenoh.Config.from_file(str(SECURE / "router.json5"))
    tls = zenoh.Config.from_file(str(SECURE / "router-tls.json5"))
    acl = json.loads(tcp.get_json("access_control"))
    assert json.loads(tls.get_json("access_control")) == acl
    subjects = {s["id"]: s.get("usernames") for s in acl["subjects"]}
    for user, password in users.items():
        c = zenoh.Config.from_file(str(SECURE / "clients" / f"{user}.json5"))
        auth = json.loads(c.get_json("transport/auth/usrpwd"))
        assert (auth["user"], auth["password"]) == (user, password)
        assert subjects[user] == [user]
    assert set(subjects["authenticated"]) == set(users)


def test_feswarm_router_refuses_to_start_open_unless_told(capsys):
    from feswarm.cli import main

    assert main(["router", "--listen", "tcp/127.0.0.1:1"]) == 2  # before any session
    err = capsys.readouterr().err
    assert "refusing to start an open router" in err and "--open" in err
    assert "feswarm keys" in err


def test_a_router_on_a_taken_port_names_the_flag_not_a_traceback(capsys):
    from feswarm.cli import main

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["router", "--open", "--listen", f"tcp/127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert f"`--listen tcp/127.0.0.1:{port}`: cannot listen there: the address is in use" \
        in err and "Traceback" not in err


def test_feswarm_run_refuses_keys_that_lack_a_user_it_needs_naming_them(tmp_path, capsys):
    from feswarm.cli import main

    write_keys(tmp_path / "keys", ["m1", "m2", "f1"])  # not f2, f3
    assert main(["run", "formation", "--keys", str(tmp_path / "keys"), "--out",
                 str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "no config for f2, f3" in err and "feswarm keys --scenario formation" in err
    assert not (tmp_path / "out").exists()  # refused before anything started


def test_every_child_of_an_authenticated_run_logs_in_as_itself(tmp_path):
    from feswarm.tools.run_children import child_command
    from feswarm.tools.run_plan import RunPlan

    sc = load_scenario(resolve_scenario("formation"))
    keys = Keys(tmp_path)
    plan = RunPlan(sc=sc, scenario=Path("f.toml"), endpoint="tcp/127.0.0.1:1", lease_ms=1000,
                   overrides=(), out=tmp_path, env={}, keys=keys)

    def config_of(cmd: list[str]) -> str | None:
        return cmd[cmd.index("--zenoh-config") + 1] if "--zenoh-config" in cmd else None

    assert config_of(child_command(plan, "monitor")) == str(keys.client("monitor"))
    assert config_of(child_command(plan, "agent", "--id", "f2", user="f2")) == \
        str(keys.client("f2"))
    # Behind a fault relay an agent has none: the relay speaks for it as relay-f1.
    assert config_of(child_command(plan, "agent", at="tcp/127.0.0.1:2", user="f1")) is None
    assert config_of(child_command(plan, "fault-relay", user="relay-f1")) == \
        str(keys.client("relay-f1"))
    open_plan = RunPlan(sc=sc, scenario=Path("f.toml"), endpoint="tcp/127.0.0.1:1",
                        lease_ms=1000, overrides=(), out=tmp_path, env={})
    assert config_of(child_command(open_plan, "plant")) is None


# -- the seed runs, as processes ----------------------------------------------------------------


def feswarm_run(swarm, scenario: str, out: Path, *flags: str) -> None:
    swarm.command("run", [sys.executable, "-m", "feswarm", "run", scenario, "--out", str(out),
                          "--listen", swarm.endpoint, "--no-progress", *flags])


@pytest.mark.multiprocess
def test_the_seed_formation_on_an_open_router_is_the_pinned_run_and_says_it_is_open(swarm,
                                                                                  tmp_path):
    out = tmp_path / "out"
    feswarm_run(swarm, "formation", out, "--open")
    assert swarm.wait("run", RUN_TIMEOUT_S) == 0, swarm.logs()
    assert digest(out) == PINNED["formation"]
    assert read_summary(out).router == "open"
    for name in ("monitor", "plant", "agent-f1"):
        assert "OPEN ROUTER" in (out / "logs" / f"{name}.log").read_text(), name


class Liar:
    """A member with another member's credentials telling lies on every tick of WINDOW and
    once at its start; every payload it sends is kept (``sent``), so that an observer can
    tell whether any got through. Zenoh calls only on its own thread, never in a callback."""

    def __init__(self, session: zenoh.Session, swarm_name: str, duration: float) -> None:
        self.s, self.swarm, self.duration = session, swarm_name, duration
        self.sent: set[bytes] = set()
        self.jobs: queue.Queue[tuple[str, object] | None] = queue.Queue()
        self.held: list[object] = []
        self.once = False
        self.n = 0
        self.errors: list[str] = []
        self.thread = threading.Thread(target=self._loop, daemon=True, name="liar")
        self.thread.start()

    def put(self, key: str, payload: bytes) -> None:
        self.sent.add(payload)
        self.s.put(key, payload, congestion_control=BLOCK)
        self.n += 1

    def on(self, key: str, what: str) -> None:
        self.held.append(self.s.declare_subscriber(
            key, lambda sample: self.jobs.put((what, sample.payload.to_bytes()))))

    def _loop(self) -> None:
        while (job := self.jobs.get()) is not None:
            what, payload = job
            try:
                getattr(self, f"lie_{what}")(payload)
            except Exception as e:  # noqa: BLE001 - the test asserts there was none
                self.errors.append(repr(e))

    def stop(self) -> None:
        for h in self.held:
            h.undeclare()  # type: ignore[attr-defined]
        self.jobs.put(None)
        self.thread.join(30)
        flush(self.s, wire.key_alive(self.swarm, "plant", "plant"))
        assert self.errors == [], self.errors[:3]

    def in_window(self, t: float) -> bool:
        return WINDOW[0] <= t < WINDOW[1]


class FormationLiar(Liar):
    """Every formation row of issue 25's table, as agent f2."""

    def __init__(self, session: zenoh.Session, swarm_name: str, ids: list[str],
                 duration: float) -> None:
        super().__init__(session, swarm_name, duration)
        live = session.liveliness()
        # Tokens for every agent and the monitor before the swarm starts (row 6): every
        # other agent's (its own id's it may declare: it holds f2's credentials, and what
        # a second holder of one id's credentials can do is the duplicate-agent check's).
        self.held += [live.declare_token(wire.key_token(swarm_name, "agent", i, session))
                      for i in ids if i != "f2"]
        self.held.append(live.declare_token(wire.key_token(swarm_name, "monitor", "monitor",
                                                           session)))
        # A token on the real f1's exact key, session id included (row 3).
        self.held.append(live.declare_subscriber(
            wire.key_alive(swarm_name, "agent", "f1"),
            lambda sample: self.jobs.put(("token", str(sample.key_expr))), history=True))
        self.on(wire.key_pose(swarm_name, "f1"), "pose")
        self.on(wire.key_space_frame(swarm_name), "frame")

    def lie_token(self, key: str) -> None:
        if not key.endswith(str(self.s.info.zid())):
            self.held.append(self.s.liveliness().declare_token(key))

    def lie_pose(self, payload: bytes) -> None:
        pose = wire.decode(wire.Pose, payload, "", REJECTS)
        if pose is None or not self.in_window(pose.t):
            return
        if not self.once:
            self.once = True
            self.lie_once(pose.t)
        moved = (pose.pos[0] + SHIFT, *pose.pos[1:])
        # A pose of tick k+1 on f1's own key on each real one of tick k (row 5).
        self.put(wire.key_pose(self.swarm, "f1"), wire.encode(msgspec.structs.replace(
            pose, seq=pose.seq + 1, tick=pose.tick + 1, pos=moved)))
        # A setpoint stream racing f1's own answers (row 7).
        self.put(wire.key_setpoint(self.swarm, "f1"), wire.encode(wire.Setpoint(
            sender="f1", seq=10**12 + pose.tick, t=pose.t, tick=pose.tick, pos=moved)))

    def lie_frame(self, payload: bytes) -> None:
        frame = wire.decode(wire.Poses, payload, "", REJECTS)
        if frame is None or not self.in_window(frame.t):
            return
        moved = [msgspec.structs.replace(v, pos=(v.pos[0] + SHIFT, *v.pos[1:]))
                 if v.uav == "f1" else v for v in frame.poses]
        # A frame of tick k+1 on each plant frame of tick k (row 4).
        self.put(wire.key_space_frame(self.swarm), wire.encode(msgspec.structs.replace(
            frame, seq=frame.seq + 1, tick=frame.tick + 1, poses=moved)))

    def lie_once(self, t: float) -> None:
        f, big = self.swarm, 10**12
        done = wire.encode(wire.RunState(sender="plant", seq=big, t=self.duration,
                                         phase="done", duration=self.duration,
                                         clock="lockstep"))
        self.put(wire.key_run(f), done)  # row 1
        self.put(wire.key_status(f, "plant", "plant"), wire.encode(wire.Status(
            sender="plant", seq=big, t=self.duration, role="plant", state="done")))  # row 2
        self.put(wire.key_command_reply(f, "f2"), wire.encode(wire.CommandReply(
            sender="plant", seq=big, t=t, to="operator", seq_of=1, action="land",
            accepted=False, reason="forged")))  # the forged reply to `feswarm land f2`
        self.put(wire.key_estop(f), wire.encode(wire.EStop(sender="f2", seq=1, t=t,
                                                           kill=True)))
        # Wider than any allow rule: matched by none, so denied.
        self.put(f"{wire.PREFIX}/{f}/**", done + b"w")
        self.put("**", done + b"ww")


class Observer:
    """A session that reads everything (user observer) and notes every sample whose
    payload a liar sent: what the router let through."""

    def __init__(self, session: zenoh.Session, swarm_name: str, liar: Liar) -> None:
        self.through: list[str] = []
        self.samples = 0
        self.lock = threading.Lock()

        def on_sample(sample: zenoh.Sample) -> None:
            with self.lock:
                self.samples += 1
                if sample.payload.to_bytes() in liar.sent:
                    self.through.append(str(sample.key_expr))

        self.sub = session.declare_subscriber(f"{wire.PREFIX}/{swarm_name}/**", on_sample)
        self.tokens: list[str] = []
        zid = str(liar.s.info.zid())
        self.live = session.liveliness().declare_subscriber(
            f"{wire.PREFIX}/{swarm_name}/alive/**",
            lambda s: self.tokens.append(str(s.key_expr)) if zid in str(s.key_expr) else None,
            history=True)


def no_session(endpoint: str, config: Path | None = None, password: str | None = None) -> None:
    with pytest.raises(zenoh.ZError):
        zenoh.open(session_config(endpoint, config, timeout_ms=1000, password=password)).close()


@contextlib.contextmanager
def attacked_run(swarm, tmp_path: Path, scenario: str, member: str
                 ) -> Iterator[tuple[Keys, Path, zenoh.Session, zenoh.Session]]:
    """``feswarm run SCENARIO --keys`` with a set made by ``feswarm keys``, a session of
    ``member``'s (the liar) open as soon as the router listens, and an observer's."""
    sc = load_scenario(resolve_scenario(scenario))
    keys = write_keys(tmp_path / "keys", sc.ids)
    out = tmp_path / "out"
    feswarm_run(swarm, scenario, out, "--keys", str(keys.root))
    wait_for_port(swarm.port, 60)
    with zenoh.open(session_config(swarm.endpoint, keys.client(member))) as liar, \
            zenoh.open(session_config(swarm.endpoint, keys.client("observer"))) as observer:
        yield keys, out, liar, observer


@pytest.mark.multiprocess
def test_every_formation_lie_as_agent_f2_is_dropped_and_the_run_is_the_pinned_one(swarm,
                                                                                 tmp_path):
    sc = load_scenario(resolve_scenario("formation"))
    with attacked_run(swarm, tmp_path, "formation", "f2") as (keys, out, session, obs):
        # The liar's tokens come before the agents start (they import for a second or more
        # before their session opens): were they let through, no agent would start.
        liar = FormationLiar(session, SWARM, list(sc.ids), sc.duration_s)
        observer = Observer(obs, SWARM, liar)
        # No session without credentials, with a wrong password, or as a second plant of
        # another swarm's set (its own, other, credentials).
        no_session(swarm.endpoint)
        no_session(swarm.endpoint, keys.client("f1"), password="not-the-password")
        other = write_keys(tmp_path / "other", sc.ids)
        no_session(swarm.endpoint, other.client("plant"))
        assert swarm.wait("run", RUN_TIMEOUT_S) == 0, swarm.logs()
        liar.stop()
        assert liar.n > 3 * 400, liar.n  # two seconds of lies on every tick, and the rest
        assert observer.samples > 10_000
        assert observer.through == [] and observer.tokens == [], (observer.through[:5],
                                                                 observer.tokens)
    assert digest(out) == PINNED["formation"]
    s = read_summary(out)
    assert s.router == "authenticated" and s.rejected_messages == 0
    assert not any("OPEN ROUTER" in p.read_text() for p in (out / "logs").glob("*.log"))


class TileLiar(Liar):
    """The coverage tile row, as the density driver: a pose of tick k+1 in each space tile
    of tick k, every vehicle of it moved."""

    def __init__(self, session: zenoh.Session, swarm_name: str, duration: float) -> None:
        super().__init__(session, swarm_name, duration)
        self.on(wire.key_space(swarm_name), "tile")

    def on(self, key: str, what: str) -> None:
        self.held.append(self.s.declare_subscriber(
            key, lambda sample: self.jobs.put((what, (str(sample.key_expr),
                                                      sample.payload.to_bytes())))))

    def lie_tile(self, job: tuple[str, bytes]) -> None:
        key, payload = job
        tile = wire.decode(wire.Poses, payload, key, REJECTS)
        if tile is None or not self.in_window(tile.t):
            return
        moved = [msgspec.structs.replace(v, pos=(v.pos[0] + SHIFT, *v.pos[1:]))
                 for v in tile.poses]
        self.put(key, wire.encode(msgspec.structs.replace(
            tile, seq=tile.seq + 1, tick=tile.tick + 1, poses=moved)))


@pytest.mark.multiprocess
def test_the_tile_lie_as_the_density_driver_is_dropped_and_the_coverage_is_the_pinned_one(
        swarm, tmp_path):
    sc = load_scenario(resolve_scenario("coverage2d"))
    with attacked_run(swarm, tmp_path, "coverage2d", "density") as (_, out, session, obs):
        liar = TileLiar(session, sc.name, sc.duration_s)
        observer = Observer(obs, sc.name, liar)
        assert swarm.wait("run", RUN_TIMEOUT_S) == 0, swarm.logs()
        liar.stop()
        assert liar.n > 400, liar.n
        assert observer.through == [], observer.through[:5]
    assert digest(out) == PINNED["coverage2d"]
    s = read_summary(out)
    assert s.router == "authenticated" and s.rejected_messages == 0
    assert s.processes["plant/plant"].host.space_queries > 0  # the plant's queryable, allowed
    assert all(s.processes[f"agent/{v}"].agent.density_updates > 0 for v in sc.ids)


@pytest.mark.multiprocess
@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test certificates")
def test_tls_keys_authenticate_and_enforce_the_same_rules(swarm, tmp_path):
    make_tls(tmp_path / "keys" / "tls", [])
    keys = write_keys(tmp_path / "keys", ["f1", "f2"], tls=True)
    endpoint = f"tls/localhost:{swarm.port}"
    swarm.spawn("router", "router", "--listen", endpoint, "--zenoh-config", str(keys.router),
                connect=False)
    wait_for_port(swarm.port, 30)
    no_session(endpoint)
    # A plain TCP client gets nowhere near a TLS listener.
    no_session(f"tcp/127.0.0.1:{swarm.port}", keys.client("f1"))
    got: list[str] = []
    arrived = threading.Condition()

    def on_sample(sample):
        with arrived:
            got.append(str(sample.key_expr))
            arrived.notify_all()

    def wait_for(n: int) -> None:
        with arrived:
            assert arrived.wait_for(lambda: len(got) >= n, 10), got

    with zenoh.open(session_config(endpoint, keys.client("plant"))) as plant, \
            zenoh.open(session_config(endpoint, keys.client("f2"))) as f2:
        sub = plant.declare_subscriber(f"{wire.PREFIX}/{SWARM}/**", on_sample)
        # A publisher learns of the subscriber through the router: declare, then wait for it.
        pubs = [f2.declare_publisher(wire.key_setpoint(SWARM, u), congestion_control=BLOCK)
                for u in ("f1", "f2")]
        status = f2.declare_publisher(wire.key_status(SWARM, "agent", "f2"),
                                      congestion_control=BLOCK)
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


def test_a_router_config_with_a_dictionary_is_authenticated_one_without_is_open(tmp_path):
    keys = write_keys(tmp_path, ["f1"])
    assert router_kind(router_config(ZenohOptions(config_file=str(keys.router)))) == \
        "authenticated"
    assert router_kind(router_config(ZenohOptions())) == "open"
    assert router_kind(client_config(ZenohOptions(config_file=str(keys.client("f1"))))) == \
        "authenticated"
    assert router_kind(client_config(ZenohOptions())) == "open"
