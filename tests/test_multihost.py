"""The swarm across "machines": router, plant and agents each on their own network namespace,
joined by veth links; then the same with packet loss on the links (nftables random drop)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from collections.abc import Callable

import pytest

from feswarm.kernel import wire
from feswarm.kernel.scenario import load_scenario, resolve_scenario
from tests.conftest import ROOT, read_summary
from tests.netns import Hosts, available

#: The top of the issue's 10-20 % range. Untuned, TCP's retransmission back-off stalls links
#: for seconds at this loss (seen: 0.72 m off after 20 s, 13 lease holds), hence
#: TUNE_SCRIPT on every host, as deploy/multihost/README.md tells users to.
LOSS_PERCENT = 20
TUNE_SCRIPT = ROOT / "deploy" / "multihost" / "tune-lossy-link.sh"

# realtime across lossy links: alone (pyproject's markers)
pytestmark = [pytest.mark.multiprocess, pytest.mark.alone,
              pytest.mark.skipif(available() is not None, reason=str(available()))]


def run_across_hosts(swarm, tmp_path, hosts: Hosts, *overrides: str,
                     lease_ms: int = 1000, scenario: str = "formation",
                     delay_ms: float = 0.0, jitter_ms: float = 0.0,
                     once_running: Callable[[], None] | None = None) -> dict:
    """With ``delay_ms``, the plant's and the agents' hosts reach the router through a
    delaying relay (tests/delay_relay.py) on their own loopback, both ways.
    ``once_running`` is called when the plant has started the run."""
    sc = load_scenario(resolve_scenario(scenario))
    router_port = 7447
    endpoint = f"tcp/{hosts.addr['router']}:{router_port}"
    lease = ["--lease-ms", str(lease_ms)]
    swarm.spawn("router", "router", "--listen", endpoint, *lease, connect=False,
                prefix=hosts.prefix("router"))
    via = {}
    for k, host in enumerate(("plant", "agents")):
        via[host] = endpoint
        if delay_ms > 0:
            swarm.spawn(f"relay-{host}", "--listen", "127.0.0.1:7448", "--to",
                        f"{hosts.addr['router']}:{router_port}", "--delay-ms", str(delay_ms),
                        "--jitter-ms", str(jitter_ms), "--seed", str(k), connect=False,
                        prefix=hosts.prefix(host), module="tests.delay_relay")
            via[host] = "tcp/127.0.0.1:7448"
    common = ["--scenario", scenario, *lease, *overrides]
    swarm.spawn("monitor", "monitor", *common, "--connect", via["agents"], "--out",
                str(tmp_path / "out"), connect=False, prefix=hosts.prefix("agents"))
    for v in sc.ids:
        swarm.spawn(f"agent-{v}", "agent", *common, "--connect", via["agents"], "--id", v,
                    connect=False, prefix=hosts.prefix("agents"))
    swarm.spawn("plant", "plant", *common, "--connect", via["plant"], connect=False,
                prefix=hosts.prefix("plant"))
    if once_running is not None:
        wait_for_log_line(swarm, "plant", "all agents alive; running", timeout=180)
        once_running()
    assert swarm.wait("monitor", 240) == 0, swarm.logs()
    for name in ("plant", *(f"agent-{v}" for v in sc.ids)):
        assert swarm.wait(name, 30) == 0, swarm.logs()
    return read_summary(tmp_path / "out")


def wait_for_log_line(swarm, name: str, text: str, *, timeout: float) -> None:
    """The test's namespace has no route to the hosts' subnet, so it reads the log."""
    log = swarm.workdir / f"{name}.log"
    deadline = time.monotonic() + timeout
    while text not in log.read_text(errors="replace"):
        assert swarm.procs[name].poll() is None, swarm.logs()
        assert time.monotonic() < deadline, f"no `{text}` from {name}\n" + swarm.logs()
        time.sleep(0.05)  # polling a condition, with a deadline


def run_lossy(swarm, tmp_path, *, duration_s: int, **delay) -> dict:
    """The formation across three hosts, LOSS_PERCENT of the packets into every host dropped
    from the run's start on, every host's TCP tuned by TUNE_SCRIPT, realtime. The flight is
    what this measures, not the start: one of twelve runs started under 20 % loss failed
    after ~2 min, by its duration the plant's 120 s start-up timeout (its logs were lost).
    Longer leases, Zenoh's and the setpoint lease, as the README says for lossy links: a
    retransmission can still silence a link for a moment. A 1 s Zenoh lease declared live
    processes dead, and the default setpoint lease (hold after 0.25 s, land after 2 s)
    landed vehicles whose planner was alive (seen at 15 % loss, untuned)."""
    lossy = tmp_path / "lossy.toml"
    lossy.write_text(resolve_scenario("formation").read_text()
                     + "\n[safety]\nhold_after_s = 1.0\nland_after_s = 10.0\n")
    with Hosts(["router", "plant", "agents"]) as hosts:
        for h in ("router", "plant", "agents"):
            subprocess.run([*hosts.prefix(h), str(TUNE_SCRIPT)], check=True,
                           capture_output=True)

        def lossy_links() -> None:
            for h in ("router", "plant", "agents"):
                hosts.drop_inbound(h, LOSS_PERCENT)

        s = run_across_hosts(swarm, tmp_path, hosts, "--clock", "realtime", "--duration",
                             str(duration_s), lease_ms=10000, scenario=str(lossy),
                             once_running=lossy_links, **delay)
        swarm.stop()
    return s


def holds(s: dict) -> int:
    return sum(1 for e in s.safety_events if e.mode == wire.Mode.HOLD)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the certificates")
def test_formation_converges_across_three_hosts_started_as_the_readme_says(swarm, tmp_path):
    """deploy/multihost/start-host.sh on each "machine", exactly as its README walks through:
    the swarm's credentials and TLS certificates from `feswarm keys --tls`, then the router
    on one, the plant on another, the agents and the monitor on a third, every link TLS and
    every process logged in as itself."""
    from feswarm.cli import main

    script = str(ROOT / "deploy" / "multihost" / "start-host.sh")
    keys = tmp_path / "keys"
    with Hosts(["router", "plant", "agents"]) as hosts:
        assert main(["keys", "--scenario", "formation", "--out", str(keys), "--tls",
                     "--router", hosts.addr["router"]]) == 0
        env = {"ROUTER_HOST": hosts.addr["router"], "FESWARM": f"{sys.executable} -m feswarm",
               "FESWARM_ARGS": "--duration 18", "OUT": str(tmp_path / "out"),
               "LOGS": str(tmp_path / "logs"), "KEYS": str(keys)}
        swarm.command("router", [*hosts.prefix("router"), script, "router"], env)
        swarm.command("monitor", [*hosts.prefix("agents"), script, "monitor"], env)
        swarm.command("agents", [*hosts.prefix("agents"), script, "agents", "m1", "m2", "f1",
                                 "f2", "f3"], env)
        swarm.command("plant", [*hosts.prefix("plant"), script, "plant"], env)
        for name in ("monitor", "agents", "plant"):
            assert swarm.wait(name, 240) == 0, swarm.logs() + host_logs(tmp_path / "logs")
        swarm.stop()
    s = read_summary(tmp_path / "out")
    assert s.formation.final_error_m < 0.01
    assert s.samples == 3601
    assert s.router == "authenticated"
    assert "tls/" in (tmp_path / "logs" / "plant.log").read_text()  # connected over TLS


def host_logs(folder) -> str:
    return "\n".join(f"--- {p.name}\n" + "\n".join(p.read_text().splitlines()[-8:])
                     for p in sorted(folder.glob("*.log")))


@pytest.mark.skipif(shutil.which("nft") is None, reason="nftables (nft) is not installed")
def test_formation_converges_with_packet_loss(swarm, tmp_path):
    """20 % of the packets into every host dropped. TCP retransmits them, so on Zenoh's links
    loss turns into latency spikes; in realtime the agents then plan on older poses."""
    s = run_lossy(swarm, tmp_path, duration_s=20)
    print(f"{LOSS_PERCENT} % loss, realtime: final error {s.formation.final_error_m * 1e3:.1f} mm, "
          f"{s.samples} complete samples of 4001, {holds(s)} lease holds")
    assert not [e for e in s.safety_events if e.mode == wire.Mode.LAND]
    assert s.formation.final_error_m < 0.03


@pytest.mark.skipif(shutil.which("nft") is None, reason="nftables (nft) is not installed")
def test_formation_converges_with_loss_delay_and_jitter(swarm, tmp_path):
    """20 % loss into every host, and 20 +- 10 ms each way between the plant's host and the
    router and between the agents' host and the router (a pose reaches an agent ~40 ms
    after it was measured, its answer reaches the plant ~40 ms later), realtime clock."""
    # 30 s: settling takes ~5 s after the masters stop at 12.5 s here, and a TCP stall now
    # and then makes a vehicle hold for a second (seen: 5 holds, 7.9 cm at 20 s).
    s = run_lossy(swarm, tmp_path, duration_s=30, delay_ms=20, jitter_ms=10)
    print(f"{LOSS_PERCENT} % loss + 20 +- 10 ms each way, realtime: final error "
          f"{s.formation.final_error_m * 1e3:.1f} mm, settle {s.formation.settle_time_s} s, "
          f"{s.samples} complete samples of 6001, {holds(s)} lease holds")
    assert not [e for e in s.safety_events if e.mode == wire.Mode.LAND]
    assert s.formation.final_error_m < 0.03
