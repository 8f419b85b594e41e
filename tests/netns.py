"""Several "machines" on one: Linux network namespaces joined by veth pairs to a bridge in a
switch namespace, created and removed by the test itself (shared/NETWORK.md).

Addresses come from 10.231.7.0/24, which exists only inside these namespaces; nothing is sent
anywhere else. Packet loss is injected with nftables random drops on a host's input.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid

SUBNET = "10.231.7"


def sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True)


def available() -> str | None:
    """Why namespaces cannot be used here, or None."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "iproute2 (ip) is not installed"
    return None


class Hosts:
    """``Hosts(["router", "plant", "agents"])``: one namespace per name, host k at
    10.231.7.(k+1), all on one switch."""

    def __init__(self, names: list[str]) -> None:
        tag = uuid.uuid4().hex[:6]
        self.switch = f"fes{tag}sw"
        self.ns = {n: f"fes{tag}{k}" for k, n in enumerate(names)}
        self.addr = {n: f"{SUBNET}.{k + 1}" for k, n in enumerate(names)}
        self._made: list[str] = []

    def __enter__(self) -> Hosts:
        try:
            sh("ip", "netns", "add", self.switch)
            self._made.append(self.switch)
            sh("ip", "-n", self.switch, "link", "add", "br0", "type", "bridge")
            sh("ip", "-n", self.switch, "link", "set", "br0", "up")
            for k, (name, ns) in enumerate(self.ns.items()):
                sh("ip", "netns", "add", ns)
                self._made.append(ns)
                host_if, sw_if = f"h{k}", f"s{k}"
                sh("ip", "link", "add", host_if, "netns", ns, "type", "veth", "peer", "name",
                   sw_if, "netns", self.switch)
                sh("ip", "-n", self.switch, "link", "set", sw_if, "master", "br0")
                sh("ip", "-n", self.switch, "link", "set", sw_if, "up")
                sh("ip", "-n", ns, "addr", "add", f"{self.addr[name]}/24", "dev", host_if)
                sh("ip", "-n", ns, "link", "set", host_if, "up")
                sh("ip", "-n", ns, "link", "set", "lo", "up")
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        for ns in reversed(self._made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        self._made.clear()

    def prefix(self, name: str) -> list[str]:
        """Command prefix that runs a process on host ``name``."""
        return ["ip", "netns", "exec", self.ns[name]]

    def drop_inbound(self, name: str, percent: int) -> None:
        """Randomly drop ``percent`` % of the packets arriving at host ``name``."""
        ns = self.ns[name]
        sh("ip", "netns", "exec", ns, "nft", "add", "table", "inet", "fault")
        sh("ip", "netns", "exec", ns, "nft", "add", "chain", "inet", "fault", "input",
           "{ type filter hook input priority 0; }")
        sh("ip", "netns", "exec", ns, "nft", "add", "rule", "inet", "fault", "input",
           "ip", "saddr", f"{SUBNET}.0/24", "numgen", "random", "mod", "100", "<",
           str(percent), "drop")
