"""cflib's real radio driver (cflib.crtp.radiodriver, cflib.drivers.crazyradio) over the
stand-in Crazyradio at the USB boundary (tests/crazyradio_usb.py) to stand-in Crazyflies on
the air (tests/fake_crazyflie.py ``Air``): connect with the TOC download, a log block,
setpoints, several vehicles on one dongle and on two, a vehicle whose air stops, a lossy air.

Every assertion is on counted events (packets, setups, callbacks), waited for with a
timeout, never on a wall-clock window: the dongle's timings are wall time, and the machine
is shared."""

from __future__ import annotations

import struct
import subprocess
import sys
import threading
import time

import cflib.crtp
import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig

from tests.conftest import ROOT
from tests.crazyradio_usb import SETUP_S, FakeCrazyradio, install
from tests.fake_crazyflie import PORT_COMMANDER_GENERIC, Air, FakeCrazyflie, radio_address

TIMEOUT_S = 30.0  # a generous bound for a loaded machine; every wait ends on its event


def wait_for(cond, timeout: float = TIMEOUT_S, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


class Link:
    """One cflib Crazyflie on a radio URI, its connection events and its log samples."""

    def __init__(self, uri: str, cache: str) -> None:
        self.uri = uri
        self.cf = Crazyflie(rw_cache=cache)
        self.connected, self.failed, self.lost = (threading.Event(), threading.Event(),
                                                  threading.Event())
        self.cf.fully_connected.add_callback(lambda uri: self.connected.set())
        self.cf.connection_failed.add_callback(lambda uri, msg: self.failed.set())
        self.cf.connection_lost.add_callback(lambda uri, msg: self.lost.set())
        self.samples: list[dict] = []

    def open(self) -> Link:
        self.cf.open_link(self.uri)
        deadline = time.monotonic() + TIMEOUT_S
        while not (self.connected.is_set() or self.failed.is_set()):
            assert time.monotonic() < deadline, f"{self.uri}: no connection"
            time.sleep(0.01)
        return self

    def log_pose(self, period_ms: int = 10) -> None:
        lc = LogConfig("pose", period_ms)
        for n in ("x", "y", "z", "yaw"):
            lc.add_variable(f"stateEstimate.{n}", "float")
        lc.add_variable("pm.vbat", "float")
        self.cf.log.add_config(lc)
        lc.data_received_cb.add_callback(lambda ts, data, conf: self.samples.append(data))
        lc.start()

    def close(self) -> None:
        self.cf.close_link()


@pytest.fixture(scope="module", autouse=True)
def drivers():
    cflib.crtp.init_drivers()


@pytest.fixture
def radio(tmp_path):
    """An air, vehicles on it, dongles on this process's USB, and the links opened; all
    closed at the end (links first: cflib's shared radio closes the dongle with its last)."""

    class Radio:
        def __init__(self) -> None:
            self.air: Air | None = None
            self.vehicles: list[FakeCrazyflie] = []
            self.links: list[Link] = []
            self.dongles: list[FakeCrazyradio] = []

        def start(self, placed: list[tuple[int, str]], *, dongles: int = 1,
                  loss: float = 0.0) -> list[FakeCrazyflie]:
            self.air = Air(loss=loss, seed=7).__enter__()
            for i, (channel, address) in enumerate(placed):
                v = FakeCrazyflie(None, (float(i), 0.0, 0.0))
                self.air.add(v, channel, address)
                self.vehicles.append(v.__enter__())
            self.dongles = install(self.air.address, dongles)
            return self.vehicles

        def link(self, uri: str) -> Link:
            link = Link(uri, str(tmp_path / "cache"))
            self.links.append(link)
            return link.open()

    r = Radio()
    yield r
    for link in r.links:
        link.close()
    for v in r.vehicles:
        v.__exit__(None, None, None)
    if r.air is not None:
        r.air.__exit__(None, None, None)


def position_setpoints(v: FakeCrazyflie) -> list[tuple[float, float, float, float]]:
    return [struct.unpack("<ffff", p[1:17]) for _, p in v.recorded(PORT_COMMANDER_GENERIC, 0)
            if p[:1] == b"\x07"]


def test_three_vehicles_on_one_dongle_connect_log_and_take_setpoints(radio):
    addresses = ["E7E7E7E701", "E7E7E7E702", "E7E7E7E703"]
    vehicles = radio.start([(80, a) for a in addresses])
    links = [radio.link(f"radio://0/80/2M/{a}") for a in addresses]
    assert all(link.connected.is_set() for link in links)
    for v in vehicles:  # every vehicle served its TOCs over the air, safelink on
        assert v.radio.safelink and v.recorded(5, 0) and v.recorded(2, 0)
    for link in links:
        link.log_pose(10)
    wait_for(lambda: all(len(link.samples) >= 20 for link in links), what="20 log samples each")
    for i, link in enumerate(links):  # each link hears its own vehicle: x is its index
        assert {round(s["stateEstimate.x"]) for s in link.samples} == {i}
    for k in range(30):
        for i, link in enumerate(links):
            link.cf.commander.send_position_setpoint(float(i), float(k), 1.0, 0.0)
    wait_for(lambda: all(len(position_setpoints(v)) == 30 for v in vehicles),
             what="30 setpoints each")
    for i, v in enumerate(vehicles):  # all, once each, in order, none of another's
        assert [sp[:2] for sp in position_setpoints(v)] == [(float(i), float(k))
                                                           for k in range(30)]
        assert v.radio.tx_dropped == 0 and v.radio.rx_full == 0
    d = radio.dongles[0]
    # One channel: set once at open; three addresses in turn: an address setup per switch.
    assert d.counters.setups["channel"] <= 2
    assert d.counters.setups["address"] > d.counters.transfers // 2
    assert d.counters.no_ack == 0


def test_two_dongles_each_on_its_own_channel(radio):
    vehicles = radio.start([(80, "E7E7E7E701"), (90, "E7E7E7E702")], dongles=2)
    links = [radio.link("radio://0/80/2M/E7E7E7E701"), radio.link("radio://1/90/2M/E7E7E7E702")]
    for link in links:
        link.log_pose(10)
    for k in range(20):
        for link in links:
            link.cf.commander.send_position_setpoint(0.0, float(k), 1.0, 0.0)
    wait_for(lambda: all(len(position_setpoints(v)) == 20 for v in vehicles), what="setpoints")
    wait_for(lambda: all(len(link.samples) >= 10 for link in links), what="log samples")
    d0, d1 = radio.dongles
    assert d0.channel == 80 and d1.channel == 90
    assert d0.address == radio_address("E7E7E7E701") and d1.address == radio_address(
        "E7E7E7E702")
    # One link per dongle: after opening, no setup per packet. How many transfers a wall
    # second holds depends on the machine: wait for a hundred, then count the setups.
    wait_for(lambda: all(d.counters.transfers > 100 for d in (d0, d1)),
             what="100 transfers on each dongle")
    for d in (d0, d1):
        assert d.counters.setup_count() < 20


def test_a_vehicle_whose_air_stops_is_lost_and_the_other_flies_on(radio):
    quiet, other = radio.start([(80, "E7E7E7E701"), (80, "E7E7E7E702")])
    a, b = radio.link("radio://0/80/2M/E7E7E7E701"), radio.link("radio://0/80/2M/E7E7E7E702")
    b.log_pose(10)
    wait_for(lambda: len(b.samples) >= 5, what="b's first samples")
    quiet.silent.set()
    assert a.lost.wait(TIMEOUT_S), "cflib did not see the silent vehicle lost"
    assert not b.lost.is_set()
    seen = len(b.samples)
    wait_for(lambda: len(b.samples) >= seen + 20, what="b's samples after a's loss")
    assert radio.dongles[0].counters.no_ack >= 100  # cflib: 100 unanswered in a row


def test_nobody_at_the_address_fails_the_connection(radio):
    radio.start([(80, "E7E7E7E701")])
    link = radio.link("radio://0/80/2M/E7E7E7E7AA")
    assert link.failed.is_set() and not link.connected.is_set()
    assert radio.dongles[0].counters.acked == 0


def test_a_lossy_air_delivers_every_setpoint_once(radio):
    (v,) = radio.start([(80, "E7E7E7E701")], loss=0.15)
    link = radio.link("radio://0/80/2M/E7E7E7E701")
    for k in range(100):
        link.cf.commander.send_position_setpoint(0.0, float(k), 1.0, 0.0)
    wait_for(lambda: len(position_setpoints(v)) >= 100, what="100 setpoints")
    # Safelink: a retransmitted packet whose ACK was lost is a duplicate, not taken twice.
    assert [sp[1] for sp in position_setpoints(v)] == [float(k) for k in range(100)]
    assert radio.air.lost > 0 and v.radio.duplicates > 0
    assert radio.dongles[0].counters.retries > 0


def test_the_dongle_pays_a_setup_per_address_switch():
    """The setup's cost is what cflib's driver pays per switch: counted, and at least
    SETUP_S of USB time each (the fake's clock only ever runs late)."""
    d = FakeCrazyradio(0, ("127.0.0.1", 9))
    for address in (b"\x01" * 5, b"\x02" * 5, b"\x01" * 5):
        d.ctrl_transfer(0x40, 0x02, data_or_wLength=address)
    assert d.counters.setups == {"address": 3}
    assert d.counters.setup_s >= 3 * SETUP_S
    assert d.address == b"\x01" * 5


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_the_shim_puts_the_dongle_in_another_process(tmp_path):
    """python -m tests.radio_shim installs the fake dongle, then runs feswarm's CLI: a
    command there that opens a radio link reaches a vehicle on this process's air."""
    with Air() as air:
        v = FakeCrazyflie(None)
        air.add(v, 80, "E7E7E7E701")
        with v:
            res = subprocess.run(
                [sys.executable, "-m", "tests.radio_shim", "--air", f"127.0.0.1:{air.port}",
                 "--probe", "radio://0/80/2M/E7E7E7E701"],
                cwd=ROOT, capture_output=True, text=True, timeout=60)
            assert res.returncode == 0, res.stderr
            assert "radio://0/80/2M/E7E7E7E701: connected" in res.stdout
            assert v.radio.safelink and v.recorded(5, 0)
