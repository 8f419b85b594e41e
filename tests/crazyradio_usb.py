"""A stand-in Crazyradio at the USB boundary: the pyusb device cflib's radio driver opens.

Everything above it is cflib's own code (``cflib/drivers/crazyradio.py``: ``Crazyradio``;
``cflib/crtp/radiodriver.py``: one ``_SharedRadio`` thread per dongle, one
``_RadioDriverThread`` per link, the one-packet out queue, safelink, the retries). This is
the true hardware edge, where the project allows a stand-in (shared/CFLIB.md, last section).

**The device.** ``usb.core.find(idVendor=0x1915, idProduct=0x7777, find_all=1, ...)``, as
``cflib.drivers.crazyradio._find_devices`` calls it, returns ``FakeCrazyradio`` objects:
``radio://0/...`` is the first, ``radio://1/...`` the second, or one by ``serial_number``. A
device has ``set_configuration``, ``bcdDevice``, ``reset``, ``serial_number``,
``ctrl_transfer`` (the vendor setups of the Crazyradio USB protocol: channel 0x01, address
0x02, data rate 0x03, power 0x04, ARD 0x05, ARC 0x06, ACK enable 0x10, continuous carrier
0x20), ``write(endpoint 1)`` and ``read(0x81, 64)``: one radio packet out, its ACK in (byte 0
the status: bit 0 acked, bit 1 power detector, bits 4-7 the retransmissions; then the ACK
payload), as Bitcraze documents the protocol ("Crazyradio 2.0 compatible USB protocol",
https://www.bitcraze.io/documentation/repository/crazyradio2-firmware/main/development/
compatible-usb-protocol/ : "Send the packet to EP1_OUT ... Read the ACK from EP1_IN. The first
byte is the transfer status and the following bytes are the content of the ACK payload").

**Its timings** (wall clock: the dongle is hardware, paced by time, not by the test):

- a vendor setup (every ``ctrl_transfer``) costs ``SETUP_S`` = 2.5 ms and a bulk send and
  receive ``BULK_S`` = 0.7 ms: measured on a Crazyradio 2.0 with libusb in
  bitcraze/crazyradio2-firmware issue #9 ("setVendorSetup bottleneck for large swarms",
  2025-07: "step 1 takes approximately ~2.5 ms, whereas steps 2 and 3 combined account for
  ~0.7 ms ... the ~3.3 ms period / 300 Hz"). cflib's driver skips a setup whose value is
  already current (channel, address, data rate), so links sharing a dongle on different
  addresses pay one setup per packet, on different channels two. Bitcraze's own prototype
  of in-line settings (issue #23, 2025-11) measured 1274 packets/s for one Crazyflie, 685
  each for two and 456 each for three: what a dongle does without the setups.
- a retransmission (no ACK, or the ACK lost) adds ``RETRY_S`` = 0.5 ms: cflib sets the
  auto-retransmit delay in "bytes" mode for a 32-byte ACK payload (``set_ard_bytes(32)``),
  and 500 us is the delay the nRF24L01+ product specification (v1.0, sec. 7.4.2) gives as
  long enough for any ACK payload at 2 Mbit/s. cflib sets ARC = 3: a packet nobody answers
  costs ``BULK_S + 3 * RETRY_S``.

**The air.** The dongle's radio side is a UDP exchange on 127.0.0.1 with the process of the
stand-in vehicles (tests/fake_crazyflie.py ``Air``): per transmission the dongle sends
``AIR_REQUEST`` (version, sequence number, channel, 5-byte address, data rate, ARC) and the
packet; the air answers ``AIR_REPLY`` (version, the same sequence number, the status byte as
the Crazyradio reports it) and the ACK payload. No vehicle there, or no answer within
``AIR_TIMEOUT_S``: status 0, no ACK, as the radio reports a packet nobody acknowledged
(cflib then counts it and, after 100 in a row, reports the link lost).

**Loading it.** ``install(air, dongles=N)`` in this process (before any radio link opens:
cflib looks devices up when a dongle is first opened); ``python -m tests.radio_shim --air
HOST:PORT [--dongles N] -- <feswarm args>`` in another (tests/radio_shim.py).
"""

from __future__ import annotations

import array
import itertools
import socket
import struct
import threading
import time
from dataclasses import dataclass, field

CRADIO_VID, CRADIO_PID = 0x1915, 0x7777  # cflib.drivers.crazyradio
#: Vendor requests of the Crazyradio USB protocol (cflib.drivers.crazyradio).
SET_RADIO_CHANNEL, SET_RADIO_ADDRESS, SET_DATA_RATE = 0x01, 0x02, 0x03
SET_RADIO_POWER, SET_RADIO_ARD, SET_RADIO_ARC = 0x04, 0x05, 0x06
ACK_ENABLE, SET_CONT_CARRIER = 0x10, 0x20
REQUEST_NAMES = {SET_RADIO_CHANNEL: "channel", SET_RADIO_ADDRESS: "address",
                 SET_DATA_RATE: "datarate", SET_RADIO_POWER: "power", SET_RADIO_ARD: "ard",
                 SET_RADIO_ARC: "arc", ACK_ENABLE: "ack_enable",
                 SET_CONT_CARRIER: "cont_carrier"}

SETUP_S = 2.5e-3  # a vendor setup (USB control transfer): crazyradio2-firmware #9
BULK_S = 0.7e-3  # a bulk write and its read: ibid.
RETRY_S = 0.5e-3  # one retransmission: ARD for any ACK payload at 2 Mbit/s (nRF24L01+ 7.4.2)
AIR_TIMEOUT_S = 0.05  # the air's answer later than this: nobody acknowledged
#: Firmware version 0.55 as bcdDevice (cflib: float('%x.%x' % (bcd >> 8, bcd & 0xff))),
#: at least 0.4, the version from which cflib sets ARC, ARD, power and address.
BCD_DEVICE = 0x0055

AIR_VERSION = 1
#: dongle -> air: version, seq, channel, address (5 bytes as the URI gives them), data rate,
#: ARC; then the radio packet.
AIR_REQUEST = struct.Struct("<BIB5sBB")
#: air -> dongle: version, seq, status byte (bit 0 acked, bits 4-7 retransmissions); then
#: the ACK payload.
AIR_REPLY = struct.Struct("<BIB")
ACKED = 0x01


def ack_status(acked: bool, retries: int) -> int:
    """The status byte of a transfer as the Crazyradio reports it (cflib's ``send_packet``
    reads bit 0 as acked and bits 4-7 as the retransmissions; 0 is no ACK)."""
    return (ACKED | (min(retries, 15) << 4)) if acked else 0


def parse_air_request(data: bytes) -> tuple[int, int, bytes, int, int, bytes] | None:
    """(seq, channel, address, data rate, ARC, packet), or None for a malformed datagram."""
    if len(data) < AIR_REQUEST.size or data[0] != AIR_VERSION:
        return None
    _, seq, channel, address, datarate, arc = AIR_REQUEST.unpack_from(data)
    return seq, channel, address, datarate, arc, data[AIR_REQUEST.size:]


@dataclass
class DongleCounters:
    """What one dongle did: every setup and transfer, and the time they took [s]."""

    setups: dict[str, int] = field(default_factory=dict)  # per request name
    setup_s: float = 0.0
    transfers: int = 0
    acked: int = 0
    no_ack: int = 0
    retries: int = 0
    transfer_s: float = 0.0
    air_timeouts: int = 0

    def setup_count(self) -> int:
        return sum(self.setups.values())


class FakeCrazyradio:
    """One Crazyradio as pyusb shows it to cflib (``usb.core.Device``'s members cflib uses).

    Settings are kept as the dongle keeps them; ``write`` sends the packet over the air with
    the current ones, ``read`` gives its ACK once the transfer's time is over."""

    def __init__(self, index: int, air: tuple[str, int]) -> None:
        self.index = index
        self.serial_number = f"{0xFA4E000000 + index:010X}"
        self.bcdDevice = BCD_DEVICE
        self.idVendor, self.idProduct = CRADIO_VID, CRADIO_PID
        self.air = air
        self.channel, self.datarate, self.arc = 2, 2, 3
        self.address = bytes([0xE7] * 5)
        self.ack_enable = True
        self.counters = DongleCounters()
        self._usb = threading.Lock()  # one USB device: one transfer at a time
        self._sock: socket.socket | None = None
        self._seq = itertools.count(1)
        #: (written at, ready at, status + ACK payload) of the transfer under way
        self._answer: tuple[float, float, bytes] | None = None

    # -- pyusb's Device ------------------------------------------------------------------
    def set_configuration(self, configuration: int = 1) -> None:
        pass

    def reset(self) -> None:
        """A USB port reset (cflib calls it on Linux): the radio keeps no transfer."""
        self._answer = None

    def ctrl_transfer(self, bmRequestType: int, bRequest: int, wValue: int = 0,
                      wIndex: int = 0, data_or_wLength=None, timeout=None):
        """A vendor setup: ``SETUP_S`` of USB time, then the setting is current."""
        t0 = time.perf_counter()
        with self._usb:
            data = bytes(data_or_wLength or b"") if not isinstance(data_or_wLength, int) else b""
            if bRequest == SET_RADIO_CHANNEL:
                self.channel = wValue
            elif bRequest == SET_RADIO_ADDRESS and len(data) == 5:
                self.address = data
            elif bRequest == SET_DATA_RATE:
                self.datarate = wValue
            elif bRequest == SET_RADIO_ARC:
                self.arc = wValue & 0x0F
            elif bRequest == ACK_ENABLE:
                self.ack_enable = bool(wValue)
            name = REQUEST_NAMES.get(bRequest, f"0x{bRequest:02x}")
            c = self.counters
            c.setups[name] = c.setups.get(name, 0) + 1
            _sleep_until(t0 + SETUP_S)
            c.setup_s += time.perf_counter() - t0
        return len(data) if not isinstance(data_or_wLength, int) else array.array("B")

    def write(self, endpoint: int, data, timeout=None) -> int:
        """One radio packet on EP1 OUT: sent over the air with the current settings."""
        t0 = time.perf_counter()
        packet = bytes(data)
        with self._usb:
            status, payload = self._exchange(packet) if self.ack_enable else (0, b"")
            retries = status >> 4 if status & ACKED else self.arc
            self._answer = (t0, t0 + BULK_S + retries * RETRY_S, bytes([status]) + payload)
            c = self.counters
            c.transfers += 1
            c.acked += bool(status & ACKED)
            c.no_ack += not status & ACKED
            c.retries += retries
        return len(packet)

    def read(self, endpoint: int, size_or_buffer, timeout=None) -> array.array:
        """The ACK of the last packet on EP1 IN, when the transfer's time is over."""
        with self._usb:
            answer, self._answer = self._answer, None
        if answer is None:
            return array.array("B", [0])
        written_at, ready_at, data = answer
        _sleep_until(ready_at)
        self.counters.transfer_s += time.perf_counter() - written_at  # as the host sees it
        return array.array("B", data[:64])

    # -- the air -------------------------------------------------------------------------
    def _exchange(self, packet: bytes) -> tuple[int, bytes]:
        if self._sock is None:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.connect(self.air)
        seq = next(self._seq) & 0xFFFFFFFF
        request = AIR_REQUEST.pack(AIR_VERSION, seq, self.channel & 0xFF, self.address,
                                   self.datarate & 0xFF, self.arc) + packet
        try:
            self._sock.send(request)
        except OSError:
            return 0, b""
        deadline = time.monotonic() + AIR_TIMEOUT_S
        while (left := deadline - time.monotonic()) > 0:
            self._sock.settimeout(left)
            try:
                reply = self._sock.recv(128)
            except (TimeoutError, OSError):
                break
            if len(reply) >= AIR_REPLY.size and reply[0] == AIR_VERSION:
                _, got, status = AIR_REPLY.unpack_from(reply)
                if got == seq:
                    return status, reply[AIR_REPLY.size:]
            # an answer to an earlier, timed-out transfer: not this one's
        self.counters.air_timeouts += 1
        return 0, b""

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _sleep_until(t: float) -> None:
    left = t - time.perf_counter()
    if left > 0:
        time.sleep(left)


_installed: dict[str, object] = {"dongles": []}


def dongles() -> list[FakeCrazyradio]:
    """The dongles ``install`` put in this process, radio://0 first."""
    return list(_installed["dongles"])  # type: ignore[arg-type]


def install(air: tuple[str, int], dongles: int = 1) -> list[FakeCrazyradio]:
    """Put ``dongles`` fake Crazyradios on the USB bus of this process, their radios on the
    air at ``air`` (host, port): patches ``usb.core.find`` (what cflib's
    ``_find_devices`` calls) and ``usb.util.dispose_resources`` (what ``Crazyradio.close``
    calls). Called again, it replaces the dongles (a dongle cflib holds open keeps its own)."""
    import usb.core
    import usb.util

    devices = [FakeCrazyradio(i, air) for i in range(dongles)]
    for old in _installed["dongles"]:  # type: ignore[attr-defined]
        old.close()
    _installed["dongles"] = devices
    if "find" not in _installed:
        _installed["find"], _installed["dispose"] = usb.core.find, usb.util.dispose_resources

        def find(*args, find_all=False, idVendor=None, idProduct=None, **kwargs):
            if (idVendor, idProduct) == (CRADIO_VID, CRADIO_PID):
                found = list(_installed["dongles"])  # type: ignore[arg-type]
                return found if find_all else (found[0] if found else None)
            return _installed["find"](*args, find_all=find_all, idVendor=idVendor,
                                      idProduct=idProduct, **kwargs)

        def dispose_resources(device):
            if isinstance(device, FakeCrazyradio):
                return None
            return _installed["dispose"](device)

        usb.core.find = find
        usb.util.dispose_resources = dispose_resources
    return devices
