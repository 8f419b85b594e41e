"""A TCP relay that delays every chunk by a sampled latency, both ways: the kernel here has no
netem (shared/NETWORK.md), so delay and jitter are added above it, in the path between a
host's processes and the router.

    python -m tests.delay_relay --listen 127.0.0.1:7447 --to 10.231.7.1:7447 \
        --delay-ms 20 --jitter-ms 10 --seed 1

Each chunk read from one side is released to the other side at arrival + d, with d uniform in
[delay - jitter, delay + jitter], but never before the chunk ahead of it: a TCP stream keeps
its order, so jitter shows up as bunching, as it does on a real link.
"""

from __future__ import annotations

import argparse
import contextlib
import queue
import random
import socket
import sys
import threading
import time


def pump(src: socket.socket, dst: socket.socket, delay: float, jitter: float,
         rng: random.Random) -> None:
    held: queue.Queue[tuple[float, bytes] | None] = queue.Queue()

    def release() -> None:
        while (item := held.get()) is not None:
            due, data = item
            pause = due - time.monotonic()
            if pause > 0:
                time.sleep(pause)  # the relay's job: hold the chunk until it is due
            try:
                dst.sendall(data)
            except OSError:
                break
        with contextlib.suppress(OSError):
            dst.shutdown(socket.SHUT_WR)

    sender = threading.Thread(target=release, daemon=True)
    sender.start()
    last_due = 0.0
    try:
        while data := src.recv(65536):
            due = max(last_due, time.monotonic() + max(0.0, rng.uniform(delay - jitter,
                                                                        delay + jitter)))
            last_due = due
            held.put((due, data))
    except OSError:
        pass
    held.put(None)
    sender.join()


def serve(listen: tuple[str, int], upstream: tuple[str, int], delay: float, jitter: float,
          seed: int) -> None:
    srv = socket.create_server(listen, reuse_port=False)
    rng = random.Random(seed)
    print(f"relay {listen[0]}:{listen[1]} -> {upstream[0]}:{upstream[1]}, "
          f"delay {delay * 1e3:.0f} +- {jitter * 1e3:.0f} ms", flush=True)
    while True:
        client, _ = srv.accept()
        try:
            up = socket.create_connection(upstream, timeout=10)
        except OSError:
            client.close()
            continue
        up.settimeout(None)
        for s in (client, up):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        for a, b in ((client, up), (up, client)):
            threading.Thread(target=pump, args=(a, b, delay, jitter,
                                                random.Random(rng.random())),
                             daemon=True).start()


def hostport(text: str) -> tuple[str, int]:
    host, port = text.rsplit(":", 1)
    return host, int(port)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--listen", type=hostport, required=True)
    ap.add_argument("--to", type=hostport, required=True)
    ap.add_argument("--delay-ms", type=float, default=20.0)
    ap.add_argument("--jitter-ms", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with contextlib.suppress(KeyboardInterrupt):
        serve(args.listen, args.to, args.delay_ms / 1e3, args.jitter_ms / 1e3, args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
