"""How a tool finds the running swarm (feswarm.tools.live_runs, feswarm.tools.reach): in
process, on a runtime folder of the test's own."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import pytest

from feswarm.kernel.scenario import ScenarioError
from feswarm.kernel.session import DEFAULT_ENDPOINT
from feswarm.tools.live_runs import (
    RUNTIME_ENV,
    LiveRun,
    RuntimeDirError,
    announced,
    live_runs,
    runtime_dir,
)
from feswarm.tools.reach import live_scenario, reach, swarm_of_key


def a_run(pid: int, swarm: str = "formation", started: float = 100.0,
          keys: str | None = "/tmp/keys-x", overrides: tuple[str, ...] = ()) -> LiveRun:
    return LiveRun(pid=pid, swarm=swarm, scenario=f"/s/{swarm}.toml",
                   endpoint=f"tcp/127.0.0.1:{7000 + pid % 1000}", out=f"/r/{pid}",
                   started_unix=started, overrides=list(overrides), keys=keys)


def tool_args(**kw: object) -> argparse.Namespace:
    base = dict(connect=None, zenoh_config=None, multicast_scouting=False, lease_ms=None,
                scenario=None, controller=None, noise=None, clock=None, duration=None,
                dims=None)
    return argparse.Namespace(**{**base, **kw})


@pytest.fixture
def env(tmp_path):
    return {RUNTIME_ENV: str(tmp_path / "runtime")}


def a_dead_pid() -> int:
    """A pid no process has now (starting one to let it end would leave the fast subset)."""
    top = int(Path("/proc/sys/kernel/pid_max").read_text())
    return next(p for p in range(top - 1, 1, -1) if not os.path.exists(f"/proc/{p}"))


def test_the_runtime_folder_is_the_override_then_xdg_then_a_private_tmp_one():
    assert str(runtime_dir({RUNTIME_ENV: "/x/y", "XDG_RUNTIME_DIR": "/run/u"})) == "/x/y"
    assert str(runtime_dir({"XDG_RUNTIME_DIR": "/run/user/7"})) == "/run/user/7/feswarm"
    assert runtime_dir({}).name == f"feswarm-{os.getuid()}"


def test_an_announced_run_is_found_while_it_runs_and_gone_after(env):
    me = a_run(os.getpid())
    with announced(me, env) as path:
        assert path is not None and path.stat().st_mode & 0o777 == 0o600
        assert path.parent.stat().st_mode & 0o777 == 0o700
        assert live_runs(env) == [me]
    assert live_runs(env) == [] and not path.exists()


def test_the_newest_live_run_comes_first_and_a_dead_ones_file_is_cleared(env, caplog):
    old, new = a_run(os.getpid(), started=10.0), a_run(os.getppid(), "cov", started=20.0)
    dead = a_run(a_dead_pid(), "gone", started=30.0)
    with announced(old, env), announced(new, env), announced(dead, env) as dead_path:
        (dead_path.parent / "run-1.json").write_text("{not json")
        assert live_runs(env) == [new, old]
        assert not dead_path.exists()  # its process is gone: cleared by the reader
        assert "run-1.json: not a live run's file" in caplog.text


def test_a_folder_others_may_write_in_is_refused_naming_the_override(env, tmp_path):
    folder = tmp_path / "runtime"
    folder.mkdir(mode=0o777)
    folder.chmod(0o777)
    with pytest.raises(RuntimeDirError, match=f"mode 777.*{RUNTIME_ENV}"):
        live_runs(env)
    with announced(a_run(os.getpid()), env) as path:  # the run goes on, unannounced
        assert path is None


def test_a_tool_takes_the_live_runs_endpoint_and_its_own_users_credentials(env):
    me = a_run(os.getpid(), keys="/tmp/feswarm-keys-abc")
    with announced(me, env):
        r = reach(tool_args(), "observer", env=env)
        assert r.run == me and r.opts.endpoints == (me.endpoint,)
        assert r.opts.config_file == "/tmp/feswarm-keys-abc/clients/observer.json5"
        assert r.opts.connect_timeout_ms == 5000  # never waits on for a missing router
        assert reach(tool_args(), "observer", swarm="other", env=env).run is None
        given = reach(tool_args(connect=["tcp/10.0.0.9:7447"]), "observer", env=env)
        assert given.run is None and given.opts.endpoints == ("tcp/10.0.0.9:7447",)
        assert given.opts.config_file is None  # what it is given, nothing else


def test_an_open_live_run_gives_no_credentials(env):
    with announced(a_run(os.getpid(), keys=None), env):
        assert reach(tool_args(), "operator", env=env).opts.config_file is None


def test_with_no_live_run_a_tool_tries_the_default_and_says_what_it_tried(env):
    r = reach(tool_args(), "observer", env=env)
    assert r.run is None and r.opts.endpoints == (DEFAULT_ENDPOINT,)
    assert "no `feswarm run` is running" in r.tried and "--connect" in r.tried


def test_a_tool_without_scenario_takes_the_live_runs_with_its_overrides(env):
    with pytest.raises(ScenarioError, match="`--scenario`: not given"):
        live_scenario(tool_args(), env)
    me = a_run(os.getpid(), overrides=("--clock", "realtime", "--duration", "20",
                                       "--dims", "3"))
    with announced(me, env):
        got = live_scenario(tool_args(duration=5.0), env)
    assert (got.scenario, got.clock, got.duration, got.dims) == (me.scenario, "realtime",
                                                                 5.0, 3)
    mine = tool_args(scenario="coverage")
    assert live_scenario(mine, env) is mine  # a scenario given is the one used


@pytest.mark.parametrize("key, swarm", [("fes/v1/formation/uav/*/pose", "formation"),
                                        ("fes/v1/*/run", None), ("fes/v1/**", None),
                                        ("other/thing", None)])
def test_the_swarm_a_key_expression_names(key, swarm):
    assert swarm_of_key(key) == swarm
