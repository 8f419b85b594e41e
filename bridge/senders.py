"""Per-dongle sender threads: the bridge's tick hands a packet over and never waits for a radio.

Why. cflib's radio driver (cflib/crtp/radiodriver.py, 0.1.34) gives each link a one-packet
out queue, and ``send_packet`` waits up to 2 s for room in it; the links of one Crazyradio
share one USB device and one ``_SharedRadio`` thread, which pays a USB setup per packet when
they differ in channel or address (bitcraze/crazyradio2-firmware #9: ~2.5 ms against
~0.7 ms for the transfer). A bridge that sends every vehicle's setpoint in turn on its tick
thread waits behind the slowest dongle, and its motion-capture forwarding with it.

What. One sender thread per dongle (the ``N`` of ``radio://N/...``; one per link for
``udp://`` and any other link, which share no hardware). Per (vehicle, kind) one slot that
holds the newest packet not yet sent: a new one replaces it (counted ``superseded``), so a
congested dongle sends fresher setpoints, not a backlog, and ``submit`` never blocks. A
dongle's thread serves its pending slots round robin (vehicles and kinds in turn, from the
one after the last served), so one vehicle's stream cannot starve another's nor setpoints
the motion capture. Per vehicle: ``sent``, ``superseded``, ``failed`` (the send raised) and
the time spent inside the blocking send, p50 and p95 in ms, over the last ``window`` sends.

Use::

    senders = DongleSenders()
    senders.add("cf1", "radio://0/80/2M/E7E7E7E701")
    senders.submit("cf1", "setpoint", lambda: link.send_position(pos, yaw))  # returns at once
    senders.stats("cf1")  # SenderStats(sent=..., superseded=..., ...)
    senders.close()
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import NamedTuple
from urllib.parse import urlparse

log = logging.getLogger(__name__)

KINDS = ("setpoint", "extpos")  # a setpoint (position or rates) and motion-capture forwarding
WINDOW = 1000  # sends kept per vehicle for the percentiles


def per_link(uri: str) -> str:
    """A ``key_of`` that gives every link a sender thread of its own."""
    return uri


def dongle_key(uri: str) -> str:
    """The hardware a link's packets queue on: ``radio://N`` for a Crazyradio link (N its
    index or serial, as cflib's ``RadioDriver.parse_uri`` reads the URI's host part), else
    the URI itself (a UDP or USB link shares nothing with another)."""
    if uri.startswith("radio://"):
        return f"radio://{urlparse(uri).netloc}"
    return uri


class SenderStats(NamedTuple):
    """One vehicle's sends: counts, and the time inside the blocking send [ms]."""

    sent: int
    superseded: int
    failed: int
    send_p50_ms: float | None
    send_p95_ms: float | None


def percentile(values: list[float], q: float) -> float | None:
    """The ``q``-quantile (0-1) by the nearest rank, or None with no values."""
    if not values:
        return None
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


class _Vehicle:
    """One vehicle's sends: counted by its own methods."""

    def __init__(self, window: int) -> None:
        self.sent = self.superseded = self.failed = 0
        self.send_s: deque[float] = deque(maxlen=window)

    def replaced(self) -> None:
        self.superseded += 1

    def failure(self) -> None:
        self.failed += 1

    def done(self, dt: float) -> None:
        self.sent += 1
        self.send_s.append(dt)


class _Dongle:
    """One sender thread and the slots it serves (under ``cond``'s lock)."""

    def __init__(self, key: str, owner: DongleSenders) -> None:
        self.key, self.owner = key, owner
        self.cond = threading.Condition()
        self.order: list[tuple[str, str]] = []  # the slots, in the round robin's order
        self.pending: dict[tuple[str, str], Callable[[], object]] = {}
        self.cursor = 0  # the round robin starts at this slot
        self.busy = False  # a send under way
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True,
                                       name=f"sender {key}")
        self.thread.start()

    # Changed only by these methods, each under ``cond``'s lock (held by the caller).
    def serve(self, uav: str, kinds: tuple[str, ...]) -> None:
        """``uav``'s slots join the round robin."""
        self.order.extend((uav, k) for k in kinds)

    def drop(self, uav: str, kinds: tuple[str, ...]) -> None:
        """``uav``'s pending packets are dropped and its slots leave the round robin."""
        for k in kinds:
            self.pending.pop((uav, k), None)
        self.order = [s for s in self.order if s[0] != uav]
        self.cursor = self.cursor % len(self.order) if self.order else 0

    def put(self, uav: str, kind: str, send: Callable[[], object]) -> bool:
        """``send`` pending in ``uav``'s ``kind`` slot, the thread woken: whether it
        replaced one not yet sent."""
        replaced = (uav, kind) in self.pending
        self.pending[(uav, kind)] = send
        self.cond.notify_all()
        return replaced

    def halt(self) -> None:
        """Pending packets dropped, the thread told to end."""
        self.stop = True
        self.pending.clear()
        self.cond.notify_all()

    def _next(self) -> tuple[tuple[str, str], Callable[[], object]] | None:
        n = len(self.order)
        for i in range(n):
            slot = self.order[(self.cursor + i) % n]
            if slot in self.pending:
                self.cursor = (self.cursor + i + 1) % n
                return slot, self.pending.pop(slot)
        return None

    def _run(self) -> None:
        while True:
            with self.cond:
                while not self.stop and not self.pending:
                    self.cond.wait()
                if self.stop:
                    return
                slot, send = self._next()  # type: ignore[misc]
                self.busy = True
            self.owner._send(slot[0], send)
            with self.cond:
                self.busy = False
                self.cond.notify_all()


class DongleSenders:
    """Sender threads, one per dongle; latest-wins slots per (vehicle, kind).

    Parameters
    ----------
    kinds : the packet kinds a vehicle may have pending at once, in their round-robin order.
    window : sends kept per vehicle for the send-time percentiles.
    clock : seconds, monotonic (injected in tests: the send time is what it says).
    key_of : a link's URI -> the sender thread it shares (``dongle_key``, the default: one
        per dongle; ``per_link``: one per link, so that a send waiting for one link's queue
        holds up no other link of its dongle).
    """

    def __init__(self, *, kinds: tuple[str, ...] = KINDS, window: int = WINDOW,
                 clock: Callable[[], float] = time.perf_counter,
                 key_of: Callable[[str], str] = dongle_key) -> None:
        if not kinds or len(set(kinds)) != len(kinds):
            raise ValueError(f"kinds: distinct names, at least one, got {kinds!r}")
        self.kinds = tuple(kinds)
        self.window = window
        self.clock = clock
        self.key_of = key_of
        self._lock = threading.Lock()  # the tables below; never held during a send
        self._dongles: dict[str, _Dongle] = {}
        self._of: dict[str, _Dongle] = {}  # vehicle -> its dongle
        self._vehicles: dict[str, _Vehicle] = {}
        self._failed_logged: set[str] = set()
        self._closed = False

    # -- set-up ----------------------------------------------------------------------------
    def add(self, uav: str, uri: str) -> str:
        """Serve ``uav``'s packets on the sender of ``uri``'s dongle (started on first use);
        returns that dongle's key. A vehicle is added once."""
        with self._lock:
            if self._closed:
                raise RuntimeError("DongleSenders: closed")
            if uav in self._of:
                raise ValueError(f"{uav}: added already (on {self._of[uav].key})")
            key = self.key_of(uri)
            d = self._dongles.get(key)
            if d is None:
                d = self._dongles[key] = _Dongle(key, self)
            self._of[uav] = d
            self._vehicles[uav] = _Vehicle(self.window)
        with d.cond:
            d.serve(uav, self.kinds)
        return key

    def remove(self, uav: str) -> None:
        """``uav``'s pending packets are dropped and it is served no more (its counts stay)."""
        with self._lock:
            d = self._of.pop(uav, None)
        if d is None:
            return
        with d.cond:
            d.drop(uav, self.kinds)

    def dongles(self) -> dict[str, list[str]]:
        """Each dongle's key and its vehicles."""
        with self._lock:
            out: dict[str, list[str]] = {k: [] for k in self._dongles}
            for uav, d in self._of.items():
                out[d.key].append(uav)
            return out

    # -- the tick's side -------------------------------------------------------------------
    def submit(self, uav: str, kind: str, send: Callable[[], object]) -> bool:
        """Hand ``send`` (a call that sends one packet to ``uav``, e.g. cflib's
        ``send_position_setpoint`` bound to its values) to ``uav``'s dongle; returns at once.
        It replaces a ``kind`` packet of ``uav`` not yet sent (counted superseded). False:
        not taken (an unknown vehicle or kind, or closed)."""
        d = self._of.get(uav)
        if d is None or kind not in self.kinds or self._closed:
            return False
        with d.cond:
            if d.put(uav, kind, send):
                self._vehicles[uav].replaced()
        return True

    # -- the senders' side -----------------------------------------------------------------
    def _send(self, uav: str, send: Callable[[], object]) -> None:
        t0 = self.clock()
        try:
            send()
        except Exception as e:  # a link that fails must not end its dongle's thread
            self._vehicles[uav].failure()
            if uav not in self._failed_logged:
                self._failed_logged.add(uav)
                log.warning("%s: a send failed (%s: %s); counted, said once", uav,
                            type(e).__name__, e)
            return
        dt = self.clock() - t0
        self._vehicles[uav].done(dt)

    # -- reading ---------------------------------------------------------------------------
    def stats(self, uav: str) -> SenderStats:
        """``uav``'s counts and send-time percentiles (KeyError: never added)."""
        v = self._vehicles[uav]
        times = [t * 1e3 for t in list(v.send_s)]
        return SenderStats(v.sent, v.superseded, v.failed, percentile(times, 0.5),
                           percentile(times, 0.95))

    def wait_idle(self, timeout_s: float) -> bool:
        """Wait until no packet is pending or being sent on any dongle (at most
        ``timeout_s``); True if so."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            dongles = list(self._dongles.values())
        for d in dongles:
            with d.cond:
                while d.pending or d.busy:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return False
                    d.cond.wait(left)
        return True

    # -- the end ---------------------------------------------------------------------------
    def close(self, timeout_s: float = 2.5) -> list[str]:
        """Stop every sender: pending packets are dropped, a send under way is waited for
        up to ``timeout_s`` in all (cflib's ``send_packet`` gives up after 2 s). Returns the
        dongles whose thread was still inside a send (daemon threads: they do not hold the
        process). Idempotent."""
        with self._lock:
            self._closed = True
            dongles = list(self._dongles.values())
        for d in dongles:
            with d.cond:
                d.halt()
        deadline = time.monotonic() + timeout_s
        stuck = []
        for d in dongles:
            d.thread.join(max(0.0, deadline - time.monotonic()))
            if d.thread.is_alive():
                stuck.append(d.key)
        return stuck

    def __enter__(self) -> DongleSenders:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
