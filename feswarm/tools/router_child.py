"""The router of a run as a child process, for a scripted router cut."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path


class RouterChild:
    """The run's router as a child process (``feswarm router``), for a scripted router cut:
    killed and started again on the same endpoint, where every client reconnects."""

    START_S = 30.0

    def __init__(self, endpoint: str, lease_ms: int, out: Path, env: Mapping[str, str],
                 config: Path | None = None) -> None:
        """``config``: the router's credentials and access control; None: an open router."""
        auth = ["--zenoh-config", str(config)] if config is not None else ["--open"]
        self.cmd = [sys.executable, "-m", "feswarm", "router", "--listen", endpoint,
                    "--lease-ms", str(lease_ms), *auth]
        host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
        self.addr = (host, int(port))
        self.log, self.env = out / "logs" / "router.log", env
        self.lock = threading.Lock()
        self.cutting = self.stopped = False
        self.proc = self._start()

    def _start(self) -> subprocess.Popen:
        with open(self.log, "a") as fh:
            proc = subprocess.Popen(self.cmd, stdout=fh, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, env=self.env,
                                    start_new_session=True)
        deadline = time.monotonic() + self.START_S
        while True:  # until it listens (a condition, with a deadline)
            try:
                with socket.create_connection(self.addr, timeout=0.2):
                    return proc
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    code = proc.poll()
                    if code is None:  # not listening in time: no orphan router left behind
                        proc.kill()
                        proc.wait()
                    raise RuntimeError(f"the router did not start (exit {code}); see "
                                       f"{self.log}") from None
                time.sleep(0.02)

    def cut(self, duration_s: float) -> None:
        with self.lock:
            if self.stopped:
                return
            self.cutting = True
            self.proc.kill()
            self.proc.wait()
        time.sleep(duration_s)  # the fault itself: no router for this long
        with self.lock:
            try:
                if not self.stopped:  # the run may have ended meanwhile: no orphan router
                    self.proc = self._start()
            finally:  # a router that did not start again is the watch's failure
                self.cutting = False

    def failed(self) -> int | None:
        """The router's exit status if it ended by itself (not cut, not stopped)."""
        with self.lock:
            if self.cutting or self.stopped:
                return None
            return self.proc.poll()

    def stop(self) -> None:
        with self.lock:
            self.stopped = True
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


