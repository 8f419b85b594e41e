"""The swarm across "machines": router, plant and agents each on their own network namespace,
joined by veth links; then the same with packet loss on the links (nftables random drop)."""

from __future__ import annotations

import shutil
import sys

import pytest

from feswarm.scenario import load_scenario, resolve_scenario
from tests.conftest import ROOT, read_summary
from tests.netns import Hosts, available

LOSS_PERCENT = 10

pytestmark = [pytest.mark.multiprocess,
              pytest.mark.skipif(available() is not None, reason=str(available()))]


def run_across_hosts(swarm, tmp_path, hosts: Hosts, *overrides: str,
                     lease_ms: int = 1000, scenario: str = "formation",
                     delay_ms: float = 0.0, jitter_ms: float = 0.0) -> dict:
    """With ``delay_ms``, the plant's and the agents' hosts reach the router through a
    delaying relay (tests/delay_relay.py) on their own loopback, both ways."""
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
    assert swarm.wait("monitor", 240) == 0, swarm.logs()
    for name in ("plant", *(f"agent-{v}" for v in sc.ids)):
        assert swarm.wait(name, 30) == 0, swarm.logs()
    return read_summary(tmp_path / "out")


def run_lossy(swarm, tmp_path, *, duration_s: int, **delay) -> dict:
    """The formation across three hosts, LOSS_PERCENT of the packets into every host dropped,
    realtime. Longer leases, Zenoh's and the setpoint lease: with loss, TCP's retransmission
    back-off silences a link for a second or two now and then. A 1 s Zenoh lease declares live
    processes dead, and the default setpoint lease (hold after 0.25 s, land after 2 s) lands
    vehicles whose planner is alive (seen: one landing in a 20 s run)."""
    lossy = tmp_path / "lossy.toml"
    lossy.write_text(resolve_scenario("formation").read_text()
                     + "\n[safety]\nhold_after_s = 1.0\nland_after_s = 10.0\n")
    with Hosts(["router", "plant", "agents"]) as hosts:
        for h in ("router", "plant", "agents"):
            hosts.drop_inbound(h, LOSS_PERCENT)
        s = run_across_hosts(swarm, tmp_path, hosts, "--clock", "realtime", "--duration",
                             str(duration_s), lease_ms=10000, scenario=str(lossy), **delay)
        swarm.stop()
    return s


def holds(s: dict) -> int:
    return sum(1 for e in s["safety_events"] if e["mode"] == "hold")


def test_formation_converges_across_three_hosts_started_as_the_readme_says(swarm, tmp_path):
    """deploy/multihost/start-host.sh on each "machine", exactly as its README walks through:
    the router on one, the plant on another, the agents and the monitor on a third."""
    script = str(ROOT / "deploy" / "multihost" / "start-host.sh")
    with Hosts(["router", "plant", "agents"]) as hosts:
        env = {"ROUTER_HOST": hosts.addr["router"], "FESWARM": f"{sys.executable} -m feswarm",
               "FESWARM_ARGS": "--duration 18", "OUT": str(tmp_path / "out"),
               "LOGS": str(tmp_path / "logs")}
        swarm.command("router", [*hosts.prefix("router"), script, "router"], env)
        swarm.command("monitor", [*hosts.prefix("agents"), script, "monitor"], env)
        swarm.command("agents", [*hosts.prefix("agents"), script, "agents", "m1", "m2", "f1",
                                 "f2", "f3"], env)
        swarm.command("plant", [*hosts.prefix("plant"), script, "plant"], env)
        for name in ("monitor", "agents", "plant"):
            assert swarm.wait(name, 240) == 0, swarm.logs() + host_logs(tmp_path / "logs")
        swarm.stop()
    s = read_summary(tmp_path / "out")
    assert s["final_error_m"] < 0.01
    assert s["samples"] == 3601


def host_logs(folder) -> str:
    return "\n".join(f"--- {p.name}\n" + "\n".join(p.read_text().splitlines()[-8:])
                     for p in sorted(folder.glob("*.log")))


@pytest.mark.skipif(shutil.which("nft") is None, reason="nftables (nft) is not installed")
def test_formation_converges_with_packet_loss(swarm, tmp_path):
    """10 % of the packets into every host dropped. TCP retransmits them, so on Zenoh's links
    loss turns into latency spikes; in realtime the agents then plan on older poses."""
    s = run_lossy(swarm, tmp_path, duration_s=20)
    print(f"{LOSS_PERCENT} % loss, realtime: final error {s['final_error_m'] * 1e3:.1f} mm, "
          f"{s['samples']} complete samples of 4001, {holds(s)} lease holds")
    assert not [e for e in s["safety_events"] if e["mode"] == "land"]
    assert s["final_error_m"] < 0.03


@pytest.mark.skipif(shutil.which("nft") is None, reason="nftables (nft) is not installed")
def test_formation_converges_with_loss_delay_and_jitter(swarm, tmp_path):
    """10 % loss into every host, and 20 +- 10 ms each way between the plant's host and the
    router and between the agents' host and the router (a pose reaches an agent ~40 ms
    after it was measured, its answer reaches the plant ~40 ms later), realtime clock."""
    # 30 s: settling takes ~5 s after the masters stop at 12.5 s here, and a TCP stall now
    # and then makes a vehicle hold for a second (seen: 5 holds, 7.9 cm at 20 s).
    s = run_lossy(swarm, tmp_path, duration_s=30, delay_ms=20, jitter_ms=10)
    print(f"{LOSS_PERCENT} % loss + 20 +- 10 ms each way, realtime: final error "
          f"{s['final_error_m'] * 1e3:.1f} mm, settle {s['settle_time_s']} s, "
          f"{s['samples']} complete samples of 6001, {holds(s)} lease holds")
    assert not [e for e in s["safety_events"] if e["mode"] == "land"]
    assert s["final_error_m"] < 0.03
