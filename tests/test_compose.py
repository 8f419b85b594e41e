"""deploy/compose.yaml end to end: builds the image from deploy/Dockerfile, runs the formation
with podman-compose (router, plant, five agent replicas, monitor, each its own container on
podman's network, each logged in with its own credentials of ``feswarm keys``) to the
monitor's exit, and checks the monitor's summary.json in the mounted results folder.

Needs podman and podman-compose (``.ci/run`` installs them with shared/CONTAINERS.md's
set-up); skipped only where they are not installed. The image is kept between runs
(``localhost/feswarm:test``; podman's layer cache makes a rebuild after a code change take
seconds); the run's containers and network are removed at the end.

Base image: ``$FESWARM_TEST_BASE``, else the local Debian image of shared/CONTAINERS.md when
it exists (machines without an image registry), else python:3.11-slim. pip in the build
trusts this machine's CA bundle (mounted, ``PIP_CERT``).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import msgspec
import pytest

from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.tools.keys import write_keys
from tests.conftest import ROOT, read_summary

pytestmark = pytest.mark.multiprocess

COMPOSE_FILE = ROOT / "deploy" / "compose.yaml"
IMAGE = "localhost/feswarm:test"
LOCAL_BASE = "localhost/debian-min:bookworm"
CA_BUNDLE = Path("/etc/ssl/certs/ca-certificates.crt")
BUILD_TIMEOUT_S = 900  # a first build downloads numpy, scipy, matplotlib, ... from PyPI
RUN_TIMEOUT_S = 300
DURATION_S = 16.0  # the masters stop at t_max = 12.5 s; the followers settle about 1 s later


def tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} is not installed (.ci/run installs it; see shared/CONTAINERS.md)")
    return path


def run(cmd: list[str], timeout: float, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL, **kw)


def base_image(podman: str) -> str:
    if os.environ.get("FESWARM_TEST_BASE"):
        return os.environ["FESWARM_TEST_BASE"]
    if run([podman, "image", "exists", LOCAL_BASE], 60).returncode == 0:
        return LOCAL_BASE
    return "python:3.11-slim"


def image_id(podman: str) -> str | None:
    p = run([podman, "image", "inspect", "--format", "{{.Id}}", IMAGE], 60)
    return p.stdout.strip() if p.returncode == 0 else None


def build_image(podman: str) -> None:
    """Builds IMAGE; the image it replaces (after a code change) is removed, not left
    dangling. Intermediate containers of a failed build are removed too (--force-rm)."""
    before = image_id(podman)
    cmd = [podman, "build", "--network=host", "--force-rm", "-f", "deploy/Dockerfile",
           "-t", IMAGE, "--build-arg", f"BASE={base_image(podman)}"]
    if CA_BUNDLE.is_file():
        cmd += ["-v", f"{CA_BUNDLE}:/etc/ssl/certs/host-ca.crt:ro",
                "--build-arg", "PIP_CERT=/etc/ssl/certs/host-ca.crt"]
    try:
        p = run([*cmd, "."], BUILD_TIMEOUT_S, cwd=ROOT)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"podman build still running after {BUILD_TIMEOUT_S} s\n{e.stdout}")
    assert p.returncode == 0, ("podman build failed:\n" + " ".join(cmd) + "\n"
                               + (p.stdout + p.stderr)[-6000:])
    if before is not None and image_id(podman) != before:
        run([podman, "rmi", before], 120)  # fails harmlessly while a container uses it


class Project:
    """One podman-compose project of deploy/compose.yaml, its output kept in a file."""

    def __init__(self, compose: str, podman: str, name: str, env: dict[str, str],
                 workdir: Path) -> None:
        self.compose, self.podman, self.name = compose, podman, name
        self.env = dict(os.environ, **env)
        self.log = workdir / "compose-up.log"

    def cmd(self, *args: str) -> list[str]:
        return [self.compose, "-p", self.name, "-f", str(COMPOSE_FILE), *args]

    def up(self, timeout: float) -> int:
        with open(self.log, "w") as out:
            proc = subprocess.Popen(self.cmd("up", "--exit-code-from", "monitor"), cwd=ROOT,
                                    env=self.env, stdout=out, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            return proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            raise AssertionError(f"podman-compose up still running after {timeout} s\n"
                                 + self.report()) from None

    def containers(self) -> list[str]:
        p = run([self.podman, "ps", "-a", "--format", "{{.Names}}",
                 "--filter", f"label=io.podman.compose.project={self.name}"], 60)
        return sorted(p.stdout.split())

    def report(self, lines: int = 25) -> str:
        """compose's output, then every container's state and its last log lines."""
        out = ["--- podman-compose up (last 60 lines)",
               *self.log.read_text(errors="replace").splitlines()[-60:]]
        for name in self.containers():
            fmt = "{{.State.Status}} exit {{.State.ExitCode}} restarts {{.RestartCount}}"
            state = run([self.podman, "inspect", "--format", fmt, name], 60).stdout.strip()
            logs = run([self.podman, "logs", "--tail", str(lines), name], 60)
            out += [f"--- {name}: {state}", *(logs.stdout + logs.stderr).splitlines()]
        return "\n".join(out)

    def down(self) -> None:
        with contextlib.suppress(subprocess.TimeoutExpired):
            run(self.cmd("down", "-t", "5"), 180, cwd=ROOT, env=self.env)
        # Whatever `down` left (a half-started project): containers, then the network.
        for name in self.containers():
            run([self.podman, "rm", "-f", "-t", "0", name], 120)
        run([self.podman, "network", "rm", "-f", f"{self.name}_default"], 60)


def test_compose_runs_the_formation_to_the_monitors_summary(tmp_path):
    podman, compose = tool("podman"), tool("podman-compose")
    t0 = time.monotonic()
    build_image(podman)
    t_build = time.monotonic() - t0
    results = tmp_path / "results"
    results.mkdir()
    # The swarm's credentials, as the compose file's header says (feswarm keys).
    keys = write_keys(tmp_path / "keys", load_scenario(resolve_scenario("formation")).ids,
                      seen_as="/keys")
    project = Project(compose, podman, f"feswarmtest{os.getpid()}", {
        "FESWARM_IMAGE": IMAGE,
        "FESWARM_RESULTS": str(results),
        "FESWARM_KEYS_DIR": str(keys.root),
        "FESWARM_ARGS": f"--duration {DURATION_S}",
        "COMPOSE_PROFILES": "",
    }, tmp_path)
    try:
        code = project.up(RUN_TIMEOUT_S)
        assert code == 0, f"podman-compose up exited {code}\n" + project.report()
        assert (results / "summary.json").is_file(), "no summary.json\n" + project.report()
        s = read_summary(results)
        m = s.formation
        detail = msgspec.json.encode({"evaluated": s.evaluated, "samples": s.samples,
                                      "measure": m, "rejected": s.rejected_messages}).decode()
        assert s.scenario == "formation" and s.evaluated and m is not None, detail
        assert s.router == "authenticated", detail  # every container logged in
        assert s.duration_s == DURATION_S, detail  # FESWARM_ARGS reached the processes
        assert s.samples == int(DURATION_S * 200) + 1, detail  # every tick, lockstep
        assert m.final_error_m < 0.01, detail
        assert m.settle_time_s is not None, detail
        assert s.rejected_messages == 0, detail
        # Five agent containers, five different UAVs, each of them ran to the end.
        agents = {n: p for n, p in s.processes.items() if n.startswith("agent/")}
        assert set(agents) == {f"agent/{i}" for i in ("m1", "m2", "f1", "f2", "f3")}, agents
        assert all(p.state == "done" for p in agents.values()), agents
        assert {p.id for p in s.final_positions} == {"m1", "m2", "f1", "f2", "f3"}
        assert (results / "timeseries.csv").is_file()
        print(f"build {t_build:.0f} s, compose run {time.monotonic() - t0 - t_build:.0f} s")
    finally:
        project.down()
    assert project.containers() == [], "containers left behind"
