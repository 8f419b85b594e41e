"""Multiprocess test support: real OS processes, started through the CLI, on loopback.

Every process gets its own log file; a failing test prints the tails. Nothing sleeps for a
fixed time: the router is waited for by connecting to its port, processes by their exit.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from hypothesis import settings

from feswarm.kernel import wire
from feswarm.kernel.results import Summary, read_summary  # noqa: F401 - the tests' reader
from feswarm.kernel.session import ZenohOptions, client_config, open_session

ROOT = Path(__file__).resolve().parent.parent

# CI explores the same examples on every run (a red CI run blocks every change, and a
# random draw that fails once is found again locally with the default profile). Neither
# profile has a deadline: how long an example takes depends on the machine and its load,
# and must not decide a test's outcome.
settings.register_profile("ci", derandomize=True, print_blob=True, deadline=None)
settings.register_profile("default", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


class ProcessRefused(RuntimeError):
    """A test that is not marked multiprocess tried to start an OS process."""


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> object:
    """``pytest -m "not multiprocess"`` is the fast inner loop (`make check`): a test that
    starts a process (a swarm, a CLI call, a stand-in), in its body or in any fixture it
    sets up (a module-scoped one too), must say so with the marker, or it fails at the call
    that would have started the process."""
    if item.get_closest_marker("multiprocess") is not None:
        return (yield)
    name = item.nodeid

    def refuse(*_args: object, **_kwargs: object) -> None:
        raise ProcessRefused(f"{name} starts an OS process: mark it "
                             "@pytest.mark.multiprocess (it leaves the fast subset)")

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(subprocess.Popen, "_execute_child", refuse)
        for spawn in ("fork", "forkpty", "posix_spawn", "posix_spawnp"):
            patch.setattr(os, spawn, refuse)
        return (yield)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"nothing listens on 127.0.0.1:{port} after {timeout} s") from None
            time.sleep(0.02)  # polling a condition, with a deadline


class Swarm:
    """Processes of one run: ``feswarm <kind> ...`` each, all on one loopback router."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.procs: dict[str, subprocess.Popen] = {}
        #: Every process started, also one whose name a later one took (a second router
        #: under "router" replaced the first in ``procs``, and the first outlived the test).
        self.started: list[subprocess.Popen] = []
        self.env = dict(os.environ, PYTHONUNBUFFERED="1")

    def spawn(self, name: str, *args: str, connect: bool = True,
              prefix: list[str] | None = None, module: str = "feswarm",
              plots: bool = False) -> subprocess.Popen:
        """``python -m feswarm ARGS`` as process ``name``. A monitor draws no figures
        unless ``plots``: matplotlib is a second and a half of CPU per run, and only the
        tests of the figures look at them."""
        if module == "feswarm" and args[:1] == ("monitor",) and not plots:
            args = (*args, "--no-plots")
        if args and args[0] == "router" and not {"--zenoh-config", "--open"} & set(args):
            # A test's router without credentials is an open one, and says so (feswarm
            # router refuses to start open unless told).
            args = (*args, "--open")
        cmd = [*(prefix or []), sys.executable, "-m", module, *args]
        if connect:
            cmd += ["--connect", self.endpoint]
        return self.command(name, cmd)

    def command(self, name: str, cmd: list[str], env: dict[str, str] | None = None
                ) -> subprocess.Popen:
        """Any command, as one of the run's processes (its log, its process group)."""
        with open(self.workdir / f"{name}.log", "w") as log:  # the child holds its own copy
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT,
                                    env={**self.env, **(env or {})}, stdin=subprocess.DEVNULL,
                                    start_new_session=True)
        self.procs[name] = proc
        self.started.append(proc)
        return proc

    def wait_for_time(self, swarm_name: str, uav: str, t: float, timeout: float = 120) -> None:
        """Until ``uav``'s poses report time >= ``t`` (seen by a session of the test's own)."""
        with client_session(self.endpoint) as session:
            reached, sub = when_time_reaches(session, swarm_name, uav, t)
            assert reached.wait(timeout), self.logs()
            sub.undeclare()

    def router(self, *args: str) -> None:
        self.spawn("router", "router", "--listen", self.endpoint, *args, connect=False)
        wait_for_port(self.port, 30)

    def formation(self, out: Path, *overrides: str, scenario: str = "formation",
                  monitor_args: tuple[str, ...] = (), router_args: tuple[str, ...] = (),
                  plots: bool = False) -> None:
        self.experiment(out, *overrides, scenario=scenario, monitor_args=monitor_args,
                        router_args=router_args, plots=plots)

    def experiment(self, out: Path, *overrides: str, scenario: str,
                   monitor_args: tuple[str, ...] = (), router_args: tuple[str, ...] = (),
                   plots: bool = False) -> None:
        """Router, monitor, (density driver,) one agent per vehicle, plant: the run of
        ``feswarm run``."""
        from feswarm.kernel.scenario import load_scenario, resolve_scenario

        sc = load_scenario(resolve_scenario(scenario))
        self.router(*router_args)
        common = ["--scenario", scenario, *overrides]
        self.spawn("monitor", "monitor", *common, "--out", str(out), *monitor_args,
                   connect=not monitor_args, plots=plots)
        if sc.kind == "coverage":
            self.spawn("density", "density", *common)
        for v in sc.ids:
            self.spawn(f"agent-{v}", "agent", *common, "--id", v)
        self.spawn("plant", "plant", *common)

    def wait(self, name: str, timeout: float) -> int:
        try:
            return self.procs[name].wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{name} still running after {timeout} s\n"
                                 + self.logs()) from None

    def logs(self, lines: int = 12) -> str:
        out = []
        for name in self.procs:
            text = (self.workdir / f"{name}.log").read_text(errors="replace").splitlines()
            out.append(f"--- {name} (exit {self.procs[name].poll()})")
            out += text[-lines:]
        return "\n".join(out)

    def stop(self) -> None:
        for proc in self.started:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.started:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


@pytest.fixture
def swarm(tmp_path):
    s = Swarm(tmp_path)
    yield s
    s.stop()


def finish(swarm: Swarm, out: Path, *, timeout: float = 300, skip: tuple[str, ...] = ()
           ) -> Summary:
    """Wait for the monitor, then for every process but the router (and ``skip``) to exit
    with 0; the run's summary."""
    assert swarm.wait("monitor", timeout) == 0, swarm.logs()
    for name in swarm.procs:
        if name != "router" and name not in skip:
            assert swarm.wait(name, 30) == 0, swarm.logs()
    return read_summary(out)


def client_session(endpoint: str) -> zenoh.Session:
    """A plain client session of the test itself (an observer, an intruder, a replayer)."""
    return open_session(client_config(ZenohOptions(endpoints=(endpoint,))))


def when_time_reaches(session: zenoh.Session, swarm_name: str, uav: str,
                      t: float) -> tuple[threading.Event, zenoh.Subscriber]:
    """An event set once ``uav``'s poses report time >= ``t``, and its subscriber."""
    reached = threading.Event()

    def on_pose(sample):
        if not reached.is_set():
            pose = wire.decode(wire.Pose, sample.payload.to_bytes(), "",
                               wire.Rejects(logging.getLogger("test")))
            if pose is not None and pose.t >= t:
                reached.set()

    return reached, session.declare_subscriber(wire.key_pose(swarm_name, uav), on_pose)
