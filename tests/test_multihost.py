"""The swarm across "machines": router, plant and agents each on their own network namespace,
joined by veth links; then the same with packet loss on the links (nftables random drop)."""

from __future__ import annotations

import shutil

import pytest

from feswarm.scenario import load_scenario, resolve_scenario
from tests.conftest import read_summary
from tests.netns import Hosts, available

LOSS_PERCENT = 10

pytestmark = [pytest.mark.multiprocess,
              pytest.mark.skipif(available() is not None, reason=str(available()))]


def run_across_hosts(swarm, tmp_path, hosts: Hosts, *overrides: str,
                     lease_ms: int = 1000, scenario: str = "formation") -> dict:
    sc = load_scenario(resolve_scenario(scenario))
    endpoint = f"tcp/{hosts.addr['router']}:7447"
    lease = ["--lease-ms", str(lease_ms)]
    swarm.spawn("router", "router", "--listen", endpoint, *lease, connect=False,
                prefix=hosts.prefix("router"))
    common = ["--scenario", scenario, "--connect", endpoint, *lease, *overrides]
    swarm.spawn("monitor", "monitor", *common, "--out", str(tmp_path / "out"), connect=False,
                prefix=hosts.prefix("agents"))
    for v in sc.ids:
        swarm.spawn(f"agent-{v}", "agent", *common, "--id", v, connect=False,
                    prefix=hosts.prefix("agents"))
    swarm.spawn("plant", "plant", *common, connect=False, prefix=hosts.prefix("plant"))
    assert swarm.wait("monitor", 240) == 0, swarm.logs()
    for name in ("plant", *(f"agent-{v}" for v in sc.ids)):
        assert swarm.wait(name, 30) == 0, swarm.logs()
    return read_summary(tmp_path / "out")


def test_formation_converges_across_three_hosts(swarm, tmp_path):
    with Hosts(["router", "plant", "agents"]) as hosts:
        s = run_across_hosts(swarm, tmp_path, hosts, "--duration", "18")
        swarm.stop()
    assert s["final_error_m"] < 0.01
    assert s["samples"] == 3601


@pytest.mark.skipif(shutil.which("nft") is None, reason="nftables (nft) is not installed")
def test_formation_converges_with_packet_loss(swarm, tmp_path):
    """15 % of the packets into every host dropped. TCP retransmits them, so on Zenoh's links
    loss turns into latency spikes; in realtime the agents then plan on older poses."""
    # Longer leases, Zenoh's and the setpoint lease: with loss, TCP's retransmission back-off
    # silences a link for a second or two now and then. A 1 s Zenoh lease declares live
    # processes dead, and the default setpoint lease (hold after 0.25 s, land after 2 s)
    # lands vehicles whose planner is alive (seen: one landing in a 20 s run).
    lossy = tmp_path / "lossy.toml"
    lossy.write_text(resolve_scenario("formation").read_text()
                     + "\n[safety]\nhold_after_s = 1.0\nland_after_s = 10.0\n")
    with Hosts(["router", "plant", "agents"]) as hosts:
        for h in ("router", "plant", "agents"):
            hosts.drop_inbound(h, LOSS_PERCENT)
        s = run_across_hosts(swarm, tmp_path, hosts, "--clock", "realtime", "--duration", "20",
                             lease_ms=10000, scenario=str(lossy))
        swarm.stop()
    holds = sum(1 for e in s["safety_events"] if e["mode"] == "hold")
    print(f"{LOSS_PERCENT} % loss, realtime: final error {s['final_error_m'] * 1e3:.1f} mm, "
          f"{s['samples']} complete samples of 4001, {holds} lease holds")
    assert not [e for e in s["safety_events"] if e["mode"] == "land"]
    assert s["final_error_m"] < 0.03
