"""Which Crazyradio flies which vehicle, and the rates that predicts: ``feswarm radio-plan``.

Pure: ``plan_radios`` takes the vehicles (name and ``radio://`` URI) and the number of
dongles, and returns each dongle's vehicles; ``predict`` gives a dongle's per-vehicle
setpoint and log rates from the cost model below. No I/O here (feswarm/tools/radio_plan.py
reads the file, prints and writes).

**The plan.** Vehicles are grouped by their URI's channel and data rate (a switch between
groups costs the dongle a channel setup; between vehicles of one group an address setup
only). The groups, largest first, are laid end to end and cut into ``radios`` runs whose
lengths differ by at most one: every dongle is balanced, and a group is split only where a
cut falls in it, so the (dongle, channel) pairs are at most the groups plus the dongles used
minus one, the fewest channel switches a balanced plan can promise without searching.

**The cost model** (per dongle; constants from bitcraze/crazyradio2-firmware #9, the timings
the stand-in Crazyradio of tests/crazyradio_usb.py is paced by and bench/bench_radio.py
measures through cflib's driver):

- cflib 0.1.34's radio driver keeps every link polling: the empty ACK is one byte (the nRF51
  sends ``0xF3``, crazyflie2-nrf-firmware src/esb.c), which cflib counts as data, so a link
  thread never relaxes and the dongle's shared thread serves its k links in turn, one
  transfer each;
- a transfer costs ``bulk_s`` (0.7 ms) plus, when k > 1, one address setup ``setup_s``
  (2.5 ms) and a channel setup with probability p, the chance that the next link in the turn
  is on another channel (for a random order of the turn, p = 1 - sum n_j (n_j - 1) /
  (k (k - 1)) over the groups' sizes n_j), plus ``host_s``, what the host adds per transfer
  (0.2 ms: bench/bench_radio.py measured the stand-in's transfer at 0.80-0.83 ms and its
  setup at 2.60-2.66 ms through cflib on this machine, against 0.7 and 2.5 nominal);
- so each vehicle gets r = 1 / (k T) transfers per second; each carries at most one packet
  up (a setpoint, or cflib's ping every 100 ms) and one down (a log sample, or the ping's
  echo), shared in proportion: setpoints min(hz, r hz / (hz + 10)), log samples min(log, r
  log / (log + 10)).

r falls as vehicles are added (k T grows with k: 2k - S / (k - 1) grows by 2 - 2 n_j / k >= 0
per added vehicle), so the predicted rates never rise with k.
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass
from urllib.parse import urlparse

PING_HZ = 10.0  # cflib.crazyflie.link_statistics: a ping every 100 ms once connected
DATARATES = {"250K": 0, "1M": 1, "2M": 2}
#: Per-vehicle packets of each mode (bench/bench_radio.py flies the same): setpoints up, log
#: samples down (position: a 5-float pose at the rate; rates: a 6-float state at the rate and
#: pm.vbat at 10 Hz).
MODES = ("position", "rates")


class RadioPlanError(ValueError):
    """A vehicle or request the plan cannot take; the message names the field."""


@dataclass(frozen=True)
class RadioUri:
    """A ``radio://`` URI as cflib's ``RadioDriver.parse_uri`` reads it."""

    dongle: str  # the host part: an index or a serial
    channel: int
    datarate: str  # 250K, 1M, 2M
    address: str  # 10 hex digits, upper case
    query: str = ""

    def with_dongle(self, dongle: int | str) -> str:
        q = f"?{self.query}" if self.query else ""
        return f"radio://{dongle}/{self.channel}/{self.datarate}/{self.address}{q}"


def parse_radio_uri(uri: str, where: str = "uri") -> RadioUri:
    """``radio://N/CHANNEL[/DATARATE[/ADDRESS]]``, defaults as cflib's (channel 2, 2M,
    E7E7E7E7E7; an address shorter than 10 hex digits is zero-padded on the left)."""
    if not isinstance(uri, str) or not uri.startswith("radio://"):
        raise RadioPlanError(f"{where}: `{uri}` is not a radio:// URI (radio-plan assigns "
                             f"Crazyradio links)")
    p = urlparse(uri)
    parts = [s for s in p.path.strip("/").split("/") if s] if p.path.strip("/") else []
    if not p.netloc:
        raise RadioPlanError(f"{where}: `{uri}`: no dongle (radio://N/...)")
    try:
        channel = int(parts[0]) if parts else 2
    except ValueError:
        raise RadioPlanError(f"{where}: `{uri}`: channel `{parts[0]}` is not a number") from None
    if not 0 <= channel <= 125:
        raise RadioPlanError(f"{where}: `{uri}`: channel {channel} outside 0-125")
    datarate = parts[1] if len(parts) > 1 else "2M"
    if datarate not in DATARATES:
        raise RadioPlanError(f"{where}: `{uri}`: data rate `{datarate}` (one of "
                             f"{', '.join(DATARATES)})")
    address = "E7E7E7E7E7"
    if len(parts) > 2:
        text = f"{parts[2]:0>10}"
        try:
            if len(text) != 10:
                raise ValueError
            struct.unpack("<BBBBB", binascii.unhexlify(text))
        except (ValueError, binascii.Error, struct.error):
            raise RadioPlanError(f"{where}: `{uri}`: address `{parts[2]}` is not 1-10 hex "
                                 f"digits") from None
        address = text.upper()
    if len(parts) > 3:
        raise RadioPlanError(f"{where}: `{uri}`: unexpected `/{'/'.join(parts[3:])}`")
    return RadioUri(p.netloc, channel, datarate, address, p.query)


@dataclass(frozen=True)
class Vehicle:
    name: str
    uri: RadioUri

    @property
    def group(self) -> tuple[int, str]:
        """What a switch to it costs a channel setup for: channel and data rate."""
        return self.uri.channel, self.uri.datarate


@dataclass(frozen=True)
class CostModel:
    """The dongle's costs per transfer [s] (crazyradio2-firmware #9; ``host_s`` measured by
    bench/bench_radio.py)."""

    setup_s: float = 2.5e-3
    bulk_s: float = 0.7e-3
    host_s: float = 0.2e-3

    def __post_init__(self) -> None:
        for name in ("setup_s", "bulk_s", "host_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise RadioPlanError(f"{name}: a finite time >= 0 s, got {v}")
        if self.bulk_s + self.host_s <= 0:
            raise RadioPlanError("bulk_s + host_s: must be > 0")


@dataclass(frozen=True)
class Rates:
    """Predicted per-vehicle rates on one dongle [Hz], and what they come from."""

    setpoint_hz: float
    log_hz: float
    transfer_s: float  # the dongle's mean time per transfer
    transfers_hz: float  # per vehicle
    channel_switch: float  # p, the chance a transfer changes channel


def log_rates(mode: str, hz: float) -> tuple[float, float]:
    """(log samples asked per second, other downlink packets per second) of a mode."""
    if mode == "position":
        return hz, PING_HZ  # the pose block; the pings' echoes
    if mode == "rates":
        return hz, 10.0 + PING_HZ  # the state block; pm.vbat at 10 Hz and the echoes
    raise RadioPlanError(f"mode: one of {MODES}, got `{mode}`")


def predict(groups: list[int], *, hz: float = 100.0, mode: str = "position",
            model: CostModel = CostModel()) -> Rates:
    """The per-vehicle rates of a dongle whose vehicles are in channel groups of sizes
    ``groups`` (see the module docstring for the model)."""
    if not (math.isfinite(hz) and 0 < hz <= 1000):
        raise RadioPlanError(f"hz: a rate in (0, 1000], got {hz}")
    k = sum(groups)
    if k == 0 or any(n < 0 for n in groups):
        raise RadioPlanError(f"groups: sizes >= 0 with at least one vehicle, got {groups}")
    if k == 1:
        p, setups = 0.0, 0.0
    else:
        p = 1.0 - sum(n * (n - 1) for n in groups) / (k * (k - 1))
        setups = 1.0 + p  # the address every time, the channel with probability p
    t = model.bulk_s + model.host_s + setups * model.setup_s
    r = 1.0 / (k * t)
    log_hz, other_down = log_rates(mode, hz)
    return Rates(setpoint_hz=min(hz, r * hz / (hz + PING_HZ)),
                 log_hz=min(log_hz, r * log_hz / (log_hz + other_down)), transfer_s=t,
                 transfers_hz=r, channel_switch=p)


@dataclass(frozen=True)
class Dongle:
    index: int
    vehicles: tuple[Vehicle, ...]

    @property
    def channels(self) -> list[tuple[int, str]]:
        return list(dict.fromkeys(v.group for v in self.vehicles))

    def group_sizes(self) -> list[int]:
        sizes: dict[tuple[int, str], int] = {}
        for v in self.vehicles:
            sizes[v.group] = sizes.get(v.group, 0) + 1
        return list(sizes.values())


def check_vehicles(vehicles: list[Vehicle]) -> None:
    """Two vehicles at one channel, data rate and address would answer the same packets."""
    seen: dict[tuple[int, str, str], str] = {}
    names: set[str] = set()
    for v in vehicles:
        if v.name in names:
            raise RadioPlanError(f"robots.{v.name}: named twice")
        names.add(v.name)
        key = (v.uri.channel, v.uri.datarate, v.uri.address)
        if key in seen:
            raise RadioPlanError(f"robots.{v.name}.uri: channel {key[0]} {key[1]} address "
                                 f"{key[2]} is robot {seen[key]}'s too: each vehicle needs its "
                                 f"own address on a channel")
        seen[key] = v.name


def plan_radios(vehicles: list[Vehicle], radios: int) -> list[Dongle]:
    """``vehicles`` on ``radios`` dongles: balanced (sizes differ by at most one), each
    group (channel, data rate) split over as few dongles as the cuts allow. Dongle i is
    ``radio://i``; a dongle may be left empty when there are more dongles than vehicles.
    Deterministic: the same input gives the same plan."""
    if not isinstance(radios, int) or radios < 1:
        raise RadioPlanError(f"radios: at least 1, got {radios}")
    if not vehicles:
        raise RadioPlanError("robots: no enabled robot with a radio:// URI to plan")
    check_vehicles(vehicles)
    groups: dict[tuple[int, str], list[Vehicle]] = {}
    for v in vehicles:
        groups.setdefault(v.group, []).append(v)
    # Largest groups first (ties: by channel), each group's vehicles by name: stable.
    order = sorted(groups.items(), key=lambda kv: (-len(kv[1]), kv[0]))
    line = [v for _, vs in order for v in sorted(vs, key=lambda v: v.name)]
    n, used = len(line), min(radios, len(line))
    size, extra = divmod(n, used)
    out, at = [], 0
    for i in range(radios):
        take = (size + (i < extra)) if i < used else 0
        out.append(Dongle(i, tuple(line[at:at + take])))
        at += take
    return out
