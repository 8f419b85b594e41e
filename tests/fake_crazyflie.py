"""A stand-in Crazyflie on cflib's UDP link: answers what cflib needs to connect, streams a log
block, flies a crude point-mass toward the commands it gets, and records every CRTP packet.

The radio is the true edge of the bridge; this replaces only the vehicle behind it, so the
bridge runs the real cflib stack down to its packets. Facts from shared/CFLIB.md.

Two transports. **UDP** (the default): one vehicle per port, cflib's ``udp://`` link, one
datagram per CRTP packet. **Radio**: the vehicle is built with ``port=None`` and put on an
``Air`` (``air.add(vehicle, channel, address)``), the 2.4 GHz side of the stand-in
Crazyradios of tests/crazyradio_usb.py, so that cflib's real radio driver talks to it through
``radio://N/CHANNEL/2M/ADDRESS``. On the air the vehicle answers as its nRF51 radio chip does
(bitcraze/crazyflie2-nrf-firmware src/esb.c, read at 0807843): every packet it receives is
acknowledged, and the ACK carries its next queued downlink packet, or a one-byte empty ACK
(``0xF3`` with the safelink bit: the null packet); the safelink handshake (``0xFF 0x05 0x01``,
echoed, counters reset) and its 1-bit counters (header bit 3 up: a repeated bit is a
duplicate, not delivered; bit 2 down: the host's bit equal to the vehicle's asks the last
ACK payload again, else the next one goes). What ``_send`` sends waits in a bounded queue
(``TX_QUEUE``, crazyflie-firmware src/modules/src/crtp.c@2a18fc29 CRTP_TX_QUEUE_SIZE 200),
one packet per ACK; a full queue drops it, counted (the firmware's log task sends with
``crtpSendPacket``, which does not wait: log.c@2a18fc29; its services would wait instead).
The packets received go through the same ``_answer`` as on UDP, on the vehicle's own thread
(a bounded receive queue, ``RX_QUEUE``, as the nRF51's RXQ_LEN 16), so that a slow vehicle
never holds the air.

Run alone: ``python -m tests.fake_crazyflie --port 19850 --start 0 0 0 [--vbat 4.1]``;
``--record FILE`` writes the recorded packets as JSON lines on exit. On the air:
``--air PORT --radio CHANNEL ADDRESS`` (address as in the URI, e.g. E7E7E7E701).
"""

from __future__ import annotations

import argparse
import binascii
import contextlib
import json
import math
import queue
import random
import signal
import socket
import struct
import threading
import time
import zlib
from collections import deque

LOG_VARS = [("stateEstimate", "x"), ("stateEstimate", "y"), ("stateEstimate", "z"),
            ("stateEstimate", "yaw"), ("pm", "vbat")]
PARAMS = [("system", "selftestPassed", 1)]
FLOAT, UINT8 = 0x07, 0x08
PORT_LINK, PORT_PLATFORM, PORT_LOG, PORT_MEM, PORT_PARAM = 15, 13, 5, 4, 2
PORT_COMMANDER_GENERIC, PORT_HL = 7, 8
WATCHDOG_OFF_S = 2.0  # crazyflie-firmware supervisor.c: no setpoint for 2 s, motors off
TX_QUEUE = 200  # crazyflie-firmware src/modules/src/crtp.c@2a18fc29: CRTP_TX_QUEUE_SIZE
RX_QUEUE = 16  # crazyflie2-nrf-firmware src/esb.c: RXQ_LEN, packets received, not yet taken
NULL_HEADER = 0xF3  # port 15, channel 3: the null packet (cflib's 0xFF, the nRF's empty ACK)


def header(port: int, channel: int) -> int:
    return (port << 4) | 0x0C | channel


class FakeCrazyflie:
    """One vehicle on 127.0.0.1:port. ``packets``: (t, port, channel, payload bytes).

    A subclass may serve other log variables and parameters (``log_vars``, ``params``), fly
    otherwise (``_fly``, ``_command``) and report other values (``_log_values``)."""

    log_vars = LOG_VARS
    params = PARAMS
    # cflib's TOC cache is keyed by CRC: another TOC must have another CRC.
    log_crc, param_crc = 0x10C0FFEE, 0x0BADCAFE

    def __init__(self, port: int | None, start=(0.0, 0.0, 0.0), *, vbat: float = 4.1,
                 tau_s: float = 0.15, freeze_pose: bool = False,
                 params: list[tuple[str, str, int]] | None = None) -> None:
        """``port``: its UDP port on 127.0.0.1; None for a vehicle on an ``Air``."""
        if params is not None:  # another parameter TOC (uint8 values), this vehicle only
            self.params = params
            # cflib caches a TOC by its CRC: another TOC needs another CRC.
            self.param_crc = zlib.crc32(repr([(g, n) for g, n, _ in params]).encode())
        self.sock: socket.socket | None = None
        if port is not None:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(("127.0.0.1", port))
            self.sock.settimeout(0.05)
        self.port = port
        #: On an Air: its radio (set by ``Air.add``), and what it received, not yet taken.
        self.radio: RadioEnd | None = None
        self.rx: queue.Queue[bytes] = queue.Queue(RX_QUEUE)
        self.client = None
        self.packets: list[tuple[float, int, int, bytes]] = []
        self.pos = list(start)
        self.target = list(start)
        self.yaw_deg = 0.0
        self.vbat = vbat
        self.tau_s = tau_s
        self.freeze_pose = freeze_pose  # a pose that never updates (a broken estimator)
        self.blocks: dict[int, tuple[list[int], float]] = {}  # id -> (var ids, period s)
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.param_values = [v for _, _, v in self.params]
        #: Set: the link stops both ways (out of range), the vehicle flies on by itself.
        self.silent = threading.Event()
        self.low_level_at: float | None = None  # the last position setpoint, while streaming
        self.watchdog_at: float | None = None  # when the commander watchdog cut the motors
        self.threads = [threading.Thread(target=self._serve, daemon=True),
                        threading.Thread(target=self._fly, daemon=True)]

    def __enter__(self) -> FakeCrazyflie:
        for t in self.threads:
            t.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(2)
        if self.sock is not None:
            self.sock.close()

    # -- link ------------------------------------------------------------------------------
    def _send(self, port: int, channel: int, payload: bytes) -> None:
        if self.silent.is_set():
            return
        if self.radio is not None:  # queued, out one per ACK
            self.radio.queue(bytes([header(port, channel)]) + payload[:30])
        elif self.client is not None and self.sock is not None:
            self.sock.sendto(bytes([header(port, channel)]) + payload, self.client)

    def _receive(self, data: bytes) -> None:
        """One CRTP packet from the host, by either transport."""
        port, channel, payload = data[0] >> 4, data[0] & 0x03, data[1:]
        with self.lock:
            self.packets.append((time.monotonic(), port, channel, payload))
        self._answer(port, channel, payload)

    def _serve(self) -> None:
        if self.sock is None:
            self._serve_air()
            return
        while not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(64)
            except (TimeoutError, OSError):
                continue
            if self.silent.is_set():
                continue  # lost on the way
            if data == b"\xff":  # a scan probe from a fresh socket: answer, do not adopt
                self.sock.sendto(b"\xff", addr)
                continue
            self.client = addr
            self._receive(data)

    def _serve_air(self) -> None:
        """The packets the radio received, one at a time, as the firmware's CRTP task."""
        while not self.stop.is_set():
            try:
                data = self.rx.get(timeout=0.05)
            except queue.Empty:
                continue
            self._receive(data)

    def _toc(self, port: int, items: list[bytes], crc: int, payload: bytes) -> None:
        if payload[0] == 3:  # TOC info v2
            # The CRC follows the TOC's content, as the firmware's does: cflib's cache,
            # kept across runs, must not serve one stand-in's TOC for another's.
            crc ^= zlib.crc32(b"".join(items))
            self._send(port, 0, struct.pack("<BHI", 3, len(items), crc))
        elif payload[0] == 2:  # TOC item v2
            ident = struct.unpack("<H", payload[1:3])[0]
            self._send(port, 0, struct.pack("<BH", 2, ident) + items[ident])

    def _answer(self, port: int, channel: int, payload: bytes) -> None:
        if port == PORT_LINK and channel == 1:
            self._send(PORT_LINK, 1, b"Bitcraze Crazyflie")
        elif port == PORT_LINK and channel == 0:
            self._send(PORT_LINK, 0, payload)  # ping: echo
        elif port == PORT_PLATFORM and channel == 1 and payload[:1] == b"\x00":
            self._send(PORT_PLATFORM, 1, bytes([0, 9]))  # protocol version 9
        elif port == PORT_MEM and channel == 0 and payload[:1] == b"\x01":
            self._send(PORT_MEM, 0, bytes([1, 0]))  # no memories
        elif port == PORT_LOG and channel == 0:
            items = [bytes([FLOAT]) + g.encode() + b"\0" + n.encode() + b"\0"
                     for g, n in self.log_vars]
            self._toc(PORT_LOG, items, self.log_crc, payload)
        elif port == PORT_PARAM and channel == 0:
            items = [bytes([UINT8]) + g.encode() + b"\0" + n.encode() + b"\0"
                     for g, n, _ in self.params]
            self._toc(PORT_PARAM, items, self.param_crc, payload)
        elif port == PORT_PARAM and channel == 1:  # read a value
            ident = struct.unpack("<H", payload[:2])[0]
            self._send(PORT_PARAM, 1, payload[:2] + bytes([0, self.param_values[ident]]))
        elif port == PORT_PARAM and channel == 2:  # write (uint8 values): store, echo
            ident = struct.unpack("<H", payload[:2])[0]
            if ident < len(self.param_values) and len(payload) >= 3:
                with self.lock:
                    self.param_values[ident] = payload[2]
            self._send(PORT_PARAM, 2, payload)
        elif port == PORT_LOG and channel == 1:
            self._log_control(payload)
        else:
            self._command(port, channel, payload)

    def param(self, group: str, name: str) -> int:
        """A parameter's current value."""
        i = [(g, n) for g, n, _ in self.params].index((group, name))
        with self.lock:
            return self.param_values[i]

    def _command(self, port: int, channel: int, payload: bytes) -> None:
        """A commander packet: the point mass takes its target from it."""
        if port == PORT_COMMANDER_GENERIC and channel == 0 and payload[:1] == b"\x07":
            _, x, y, z, yaw = struct.unpack("<Bffff", payload[:17])
            with self.lock:
                self.target, self.yaw_deg = [x, y, z], yaw
                self.low_level_at = time.monotonic()
        elif port == PORT_COMMANDER_GENERIC and channel == 1:  # notify-stop: back to the HL
            with self.lock:
                self.low_level_at = None
        elif port == PORT_HL and channel == 0 and payload[:1] in (b"\x07", b"\x08"):
            _, _, height, _, _, _ = struct.unpack("<BBff?f", payload[:15])
            with self.lock:
                self.target = [self.pos[0], self.pos[1], height]

    def _log_control(self, p: bytes) -> None:
        cmd = p[0]
        if cmd == 5:  # reset
            self.blocks.clear()
            self._send(PORT_LOG, 1, bytes([5, 0, 0]))
            return
        block = p[1]
        if cmd == 6:  # create block v2: (type, id lo, id hi)...
            ids = [struct.unpack("<H", p[i + 1:i + 3])[0] for i in range(2, len(p), 3)]
            self.blocks[block] = (ids, 0.1)
        elif cmd == 3 and block in self.blocks:  # start, period in 10 ms
            self.blocks[block] = (self.blocks[block][0], p[2] / 100.0)
            threading.Thread(target=self._stream, args=(block,), daemon=True).start()
        elif cmd in (2, 4):  # delete, stop
            self.blocks.pop(block, None)
        self._send(PORT_LOG, 1, bytes([cmd, block, 0]))

    def _stream(self, block: int) -> None:
        t0 = due = time.monotonic()
        while not self.stop.is_set() and block in self.blocks:
            ids, period = self.blocks[block]
            with self.lock:
                values = self._log_values()
                ms = self._log_ms(t0) & 0xFFFFFF
            data = bytes([block]) + ms.to_bytes(3, "little")
            data += b"".join(struct.pack("<f", values[i]) for i in ids)
            self._send(PORT_LOG, 2, data)
            # The firmware's own log period, on deadlines (a sleep of one period after the
            # work would run slow); a late sender does not send a burst to catch up.
            due = max(due + period, time.monotonic() - period)
            time.sleep(max(0.0, due - time.monotonic()))

    def _log_ms(self, t0: float) -> int:
        """A log sample's timestamp [ms] (under the lock): the firmware's clock."""
        return int((time.monotonic() - t0) * 1e3)

    def _log_values(self) -> list[float]:
        """The value of every log variable, in ``log_vars`` order (under the lock)."""
        return [*self.pos, self.yaw_deg, self.vbat]

    # -- vehicle ---------------------------------------------------------------------------
    def _fly(self) -> None:
        dt = 0.005
        while not self.stop.wait(dt):
            if self.freeze_pose:
                continue
            with self.lock:
                if (self.low_level_at is not None
                        and time.monotonic() - self.low_level_at > WATCHDOG_OFF_S):
                    # The firmware's commander watchdog: no setpoint for 2 s, motors off;
                    # the point mass comes down.
                    self.low_level_at, self.watchdog_at = None, time.monotonic()
                    self.target = [self.pos[0], self.pos[1], 0.0]
                a = 1.0 - math.exp(-dt / self.tau_s)  # first-order tracking of the command
                self.pos = [p + a * (q - p) for p, q in zip(self.pos, self.target)]

    # -- what tests read -------------------------------------------------------------------
    def recorded(self, port: int, channel: int) -> list[tuple[float, bytes]]:
        with self.lock:
            return [(t, p) for t, pt, ch, p in self.packets if pt == port and ch == channel]


def radio_address(address: str | int | bytes) -> bytes:
    """A radio address as the dongle is given it: ``"E7E7E7E701"`` (a URI's last field,
    zero-padded to 10 hex digits as cflib's ``RadioDriver.parse_uri`` does), an int, or the
    5 bytes themselves."""
    if isinstance(address, bytes):
        if len(address) != 5:
            raise ValueError(f"radio address: 5 bytes, got {len(address)}")
        return address
    text = f"{address:010X}" if isinstance(address, int) else f"{address:0>10}"
    try:
        out = binascii.unhexlify(text)
    except (binascii.Error, ValueError):
        raise ValueError(f"radio address {address!r}: not hexadecimal") from None
    if len(out) != 5:
        raise ValueError(f"radio address {address!r}: more than 5 bytes")
    return out


class RadioEnd:
    """One vehicle's radio chip on the air: what its ACKs carry, safelink, its queues.

    Behaviour from crazyflie2-nrf-firmware src/esb.c (0807843), as facts: the safelink
    request ``(0xF3 mask) 0x05 on/off`` is answered by its echo and resets both counters to
    1; a packet whose up bit (header bit 3) equals the last one received is a duplicate and
    is not delivered; a packet whose down bit (bit 2) differs from the vehicle's counter
    releases the last ACK payload and the next queued packet (or the empty ACK ``0xF3`` with
    the counter's bit) goes, else the last one goes again; no room in the receive queue: the
    packet is not acknowledged at all (the host retransmits)."""

    def __init__(self, vehicle: FakeCrazyflie, key: tuple[int, bytes, int]) -> None:
        self.vehicle, self.key = vehicle, key
        self.tx: deque[bytes] = deque()
        self._lock = threading.Lock()  # log threads queue while the air takes
        self.safelink = False
        self.curr_up = self.curr_down = 1
        self.last: bytes | None = None  # the last ACK payload sent: a retry sends it again
        self.received = self.delivered = self.duplicates = 0
        self.tx_dropped = self.rx_full = self.acks_with_data = 0

    def queue(self, packet: bytes) -> None:
        """A downlink packet from the vehicle (``_send``): out with a coming ACK."""
        with self._lock:
            if len(self.tx) >= TX_QUEUE:
                self.tx_dropped += 1
            else:
                self.tx.append(packet)

    def pending(self) -> int:
        with self._lock:
            return len(self.tx)

    def exchange(self, packet: bytes) -> bytes | None:
        """The ACK payload for one received ``packet``, or None: not acknowledged."""
        if not packet:
            return None
        h = packet[0]
        with self._lock:
            self.received += 1
            if len(packet) == 3 and h & 0xF3 == 0xF3 and packet[1] == 0x05:
                self.safelink, self.curr_up, self.curr_down = bool(packet[2]), 1, 1
                self.last = packet[:3]
                return self.last
            new = not self.safelink or (h >> 3) & 1 != self.curr_up
            wanted = new and not (len(packet) == 1 and h & 0xF3 == NULL_HEADER)
            if wanted and self.vehicle.rx.full():
                self.rx_full += 1
                return None
            if new and self.safelink:
                self.curr_up ^= 1
            if not new:
                self.duplicates += 1
            if not self.safelink or (h >> 2) & 1 != self.curr_down:
                if self.safelink:
                    self.curr_down ^= 1
                bit = self.curr_down << 2 if self.safelink else 0
                if self.tx:
                    nxt = self.tx.popleft()
                    self.last = bytes([(nxt[0] & 0xF3) | bit if self.safelink else nxt[0]]) + (
                        nxt[1:])
                else:
                    self.last = bytes([NULL_HEADER | bit])
            elif self.last is None:
                self.last = bytes([NULL_HEADER | self.curr_down << 2])
            ack = self.last
            self.acks_with_data += len(ack) > 1 or ack[0] & 0xF3 != NULL_HEADER
        if wanted:
            self.delivered += 1
            self.vehicle.rx.put_nowait(packet)
        return ack


class Air:
    """The 2.4 GHz air of this process: one UDP socket on 127.0.0.1 that the stand-in
    Crazyradios (tests/crazyradio_usb.py) send their transmissions to, and the vehicles on it,
    each at a (channel, address, data rate).

    A transmission is tried up to ARC + 1 times, as the radio's auto-retransmit does: each
    try is lost with probability ``loss`` on the way up, and its ACK with ``loss`` on the way
    back (the vehicle took the packet: safelink keeps it from being taken twice); no vehicle
    at that channel and address, or a ``silent`` one: no ACK. The answer is the status byte
    as the Crazyradio reports it and the ACK payload (tests.crazyradio_usb.AIR_REPLY)."""

    def __init__(self, port: int = 0, *, loss: float = 0.0, seed: int = 0,
                 host: str = "127.0.0.1") -> None:
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss: a probability in [0, 1), got {loss}")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.address = (host, self.port)
        self.loss = loss
        self.rng = random.Random(seed)
        self.ends: dict[tuple[int, bytes, int], RadioEnd] = {}
        self.requests = self.acked = self.unanswered = self.lost = self.malformed = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True, name="air")

    def add(self, vehicle: FakeCrazyflie, channel: int, address: str | int | bytes,
            datarate: int = 2) -> FakeCrazyflie:
        """Put ``vehicle`` (built with ``port=None``) on the air at ``channel`` (0-125),
        ``address`` (e.g. ``"E7E7E7E701"``) and ``datarate`` (0 250K, 1 1M, 2 2M, cflib's
        Crazyradio.DR_*). Two vehicles on one channel and address would answer together:
        refused."""
        if not 0 <= channel <= 125:
            raise ValueError(f"channel: 0-125, got {channel}")
        if datarate not in (0, 1, 2):
            raise ValueError(f"datarate: 0, 1 or 2, got {datarate}")
        key = (channel, radio_address(address), datarate)
        if key in self.ends:
            raise ValueError(f"channel {channel} address {key[1].hex().upper()}: taken")
        if vehicle.sock is not None:
            raise ValueError("a vehicle on the air is built with port=None")
        vehicle.radio = self.ends[key] = RadioEnd(vehicle, key)
        return vehicle

    def __enter__(self) -> Air:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(2)
        self.sock.close()

    def _run(self) -> None:
        from tests.crazyradio_usb import AIR_REPLY, AIR_VERSION, parse_air_request

        while not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(256)
            except (TimeoutError, OSError):
                continue
            request = parse_air_request(data)
            if request is None:
                self.malformed += 1
                continue
            seq, channel, address, datarate, arc, packet = request
            status, payload = self.transmit(channel, address, datarate, arc, packet)
            with contextlib.suppress(OSError):
                self.sock.sendto(AIR_REPLY.pack(AIR_VERSION, seq, status) + payload, addr)

    def transmit(self, channel: int, address: bytes, datarate: int, arc: int,
                 packet: bytes) -> tuple[int, bytes]:
        """One transmission with its retransmissions: (status byte, ACK payload)."""
        from tests.crazyradio_usb import ack_status

        self.requests += 1
        end = self.ends.get((channel, address, datarate))
        for attempt in range(arc + 1):
            if end is None or end.vehicle.silent.is_set():
                break  # nobody there: every try goes unanswered
            if self.loss and self.rng.random() < self.loss:
                self.lost += 1
                continue  # lost on the way up
            ack = end.exchange(packet)
            if ack is None:
                continue
            if self.loss and self.rng.random() < self.loss:
                self.lost += 1
                continue  # the ACK lost on the way back
            self.acked += 1
            return ack_status(True, attempt), ack
        self.unanswered += 1
        return ack_status(False, arc), b""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, help="its UDP port (or --air)")
    ap.add_argument("--air", type=int, help="on the air at this UDP port instead")
    ap.add_argument("--radio", nargs=2, metavar=("CHANNEL", "ADDRESS"),
                    default=("80", "E7E7E7E7E7"), help="on the air: channel and address")
    ap.add_argument("--start", type=float, nargs=3, default=(0.0, 0.0, 0.0))
    ap.add_argument("--vbat", type=float, default=4.1)
    ap.add_argument("--record", help="write the recorded packets here (JSON lines) on exit")
    args = ap.parse_args()
    if (args.port is None) == (args.air is None):
        ap.error("one of --port and --air")
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    air = Air(args.air) if args.air is not None else None
    cf = FakeCrazyflie(args.port, args.start, vbat=args.vbat)
    if air is not None:
        air.add(cf, int(args.radio[0]), args.radio[1])
        air.__enter__()
    with cf:
        where = (f"udp://127.0.0.1:{args.port}" if air is None else
                 f"the air at 127.0.0.1:{air.port}, channel {args.radio[0]} address "
                 f"{args.radio[1]}")
        print(f"fake crazyflie on {where}", flush=True)
        done.wait()
    if air is not None:
        air.__exit__(None, None, None)
    if args.record:
        with open(args.record, "w") as fh:
            for t, port, ch, payload in cf.packets:
                fh.write(json.dumps([t, port, ch, payload.hex()]) + "\n")


if __name__ == "__main__":
    main()
