"""Every status a run's processes publish, recorded beside ``feswarm run``: the counters at
the start of each process' loop, so that its CPU per step leaves start-up out.

``summary.json`` holds each process' last status only, and ``cpu_ms`` there counts the whole
process: imports, the Zenoh session, joining, waiting for the others. Over a short run that
start-up outweighs the steps. An agent publishes a ``starting`` status as its loop begins,
and the plant a ``running`` status at its first tick; the difference to the final status
is the loop's own CPU.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

import msgspec
import zenoh

from feswarm.kernel import wire
from feswarm.kernel.session import ZenohOptions, client_config
from feswarm.tools.keys import Keys
from feswarm.tools.live_runs import live_runs

_decoder = msgspec.msgpack.Decoder(wire.Status)


def wait_for_port(endpoint: str, timeout_s: float, alive: Callable[[], bool]) -> bool:
    """Until something listens on the tcp ``endpoint``; False if ``alive()`` turns false or
    the deadline passes first."""
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and alive():
        try:
            with socket.create_connection((host, int(port)), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)  # polling a condition, with a deadline
    return False


class StatusRecorder:
    """Subscribes to ``fes/v1/<swarm>/status/**`` through the run's router; keeps, per
    ``role/id``, the first status of its loop (agent: ``starting``; plant: ``running`` at
    t = 0) and the last one."""

    def __init__(self, session: zenoh.Session, swarm: str) -> None:
        self.lock = threading.Lock()
        self.start: dict[str, wire.Status] = {}
        self.last: dict[str, wire.Status] = {}
        self._sub = session.declare_subscriber(wire.key_status(swarm, "*", "*"), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            st = _decoder.decode(sample.payload.to_bytes())
        except msgspec.DecodeError:
            return
        who = f"{st.role}/{st.sender}"
        loop_start = (st.state == "starting" if st.role == "agent"
                      else st.state == "running" and st.t == 0.0)
        with self.lock:
            if loop_start and who not in self.start:
                self.start[who] = st
            self.last[who] = st

    def loop_counters(self, who: str) -> dict[str, int] | None:
        """Counters accrued in ``who``'s loop (last minus start; each counter is monotone),
        or None if its start was not seen."""
        with self.lock:
            a, b = self.start.get(who), self.last.get(who)
        if a is None or b is None:
            return None
        return {k: v - a.counters.get(k, 0) for k, v in b.counters.items()}


    def monitor_rss_mb(self) -> float | None:
        """The monitor's peak resident memory [MB] at its last status (None: not seen)."""
        with self.lock:
            peaks = [st.monitor_counters.rss_peak_kb for who, st in self.last.items()
                     if who.startswith("monitor/") and st.monitor_counters is not None]
        return max(peaks) / 1024 if peaks and max(peaks) else None


def observer_config(endpoint: str, timeout_s: float, alive: Callable[[], bool]) -> str | None:
    """The observer's client file of the run listening at ``endpoint``, as the tools find it
    (feswarm.tools.live_runs): ``feswarm run`` is authenticated unless ``--open``, and a
    session without credentials waits for ever. None for an open run."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and alive():
        run = next((r for r in live_runs() if r.endpoint == endpoint), None)
        if run is not None:
            return str(Keys(Path(run.keys)).client("observer")) if run.keys else None
        time.sleep(0.05)  # polling a condition, with a deadline
    return None


def recording(endpoint: str, swarm: str, alive: Callable[[], bool],
              timeout_s: float = 60.0) -> tuple[zenoh.Session, StatusRecorder] | None:
    """A client session of the run's router at ``endpoint`` with a recorder on it, once the
    router listens; None if the run ended or the router did not come up in time."""
    if not wait_for_port(endpoint, timeout_s, alive):
        return None
    config = observer_config(endpoint, timeout_s, alive)
    session = zenoh.open(client_config(ZenohOptions(
        endpoints=(endpoint,), config_file=config, connect_timeout_ms=int(timeout_s * 1e3))))
    return session, StatusRecorder(session, swarm)
