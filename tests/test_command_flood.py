"""A flood of per-vehicle commands against a realtime plant, on the secure router
(deploy/zenoh/secure) with the operator's own credentials: the one lie of issue 25 that
authentication does not stop, since the operator may command every vehicle (on an open
router the flood is the same, and anyone's: the desk's logic is the same, tested in
process in tests/test_commands.py).

20 000 commands (10 000 swaps asking for a spare the plant does not have, each said twice)
cost the plant no pose gap past its hold lease and no hold: the flood is judged a few a
tick, counted in full, logged in a few lines, and the operator's `feswarm land f2` amid it
is taken. The gap is counted in events, not on a wall clock: a realtime agent steps every
tau on the newest own pose, so the number of f1's setpoints that answer one pose tick is
how many of its steps passed without a new pose (one, when the plant keeps pace; 322
before the queue was bounded, against the lease's 50).

A forger with the operator's credentials answers every `land` on f2 with a refusal in the
plant's name: the router drops it (only the plant and the bridge may put on the reply
key), and the tool says "taken". The same forgery on an open router makes the tool say
CONFLICT (tests/test_vehicle_commands.py).
"""

from __future__ import annotations

import logging
import subprocess
import sys
import threading
from collections import Counter

import pytest
import zenoh

from feswarm.host.commands import LOG_EVERY_S
from feswarm.kernel import wire
from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.kernel.session import ZenohOptions, client_config
from tests.conftest import ROOT, read_summary, wait_for_port

# flies on the wall clock and asserts its rates: alone (pyproject's markers)
pytestmark = [pytest.mark.multiprocess, pytest.mark.alone]

REL = "deploy/zenoh/secure"  # the configs' paths are relative to the repository root
SWARM = "formation"
FLOOD = 20_000
DURATION_S = 8.0  # the flood comes at 1.5 s; 6.5 s to ride it out and land f2 amid it


def creds(user: str) -> list[str]:
    return ["--zenoh-config", f"{REL}/clients/{user}.json5"]


def forge_refusals(session: zenoh.Session, uav: str, host: str = "plant") -> zenoh.Subscriber:
    """Answer every `land` on ``uav`` with a refusal in ``host``'s name, at once."""
    rejects = wire.Rejects(logging.getLogger("test"))
    forged = {"congestion_control": zenoh.CongestionControl.BLOCK}

    def on_command(sample: zenoh.Sample) -> None:
        cmd = wire.decode(wire.Command, sample.payload.to_bytes(), "", rejects)
        if cmd is not None and cmd.action == "land":
            session.put(wire.key_command_reply(SWARM, uav), wire.encode(wire.CommandReply(
                sender=host, seq=cmd.seq, t=0.0, to=cmd.sender, seq_of=cmd.seq,
                action="land", accepted=False, reason="it is landing or down already")),
                **forged)

    return session.declare_subscriber(wire.key_command(SWARM, uav), on_command)


class Observer:
    """f1's poses and setpoints, as a client of the router sees them."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.pose_tick = -1
        self.steps_on: Counter[int] = Counter()  # pose tick -> f1's setpoints answering it
        self.rejects = wire.Rejects(logging.getLogger("test"))

    def on_pose(self, sample: zenoh.Sample) -> None:
        pose = wire.decode(wire.Pose, sample.payload.to_bytes(), "", self.rejects)
        if pose is not None:
            with self.cond:
                self.pose_tick = max(self.pose_tick, pose.tick)
                self.cond.notify_all()

    def on_setpoint(self, sample: zenoh.Sample) -> None:
        sp = wire.decode(wire.Setpoint, sample.payload.to_bytes(), "", self.rejects)
        if sp is not None:
            with self.cond:
                self.steps_on[sp.tick] += 1

    def wait_for_tick(self, tick: int, timeout: float) -> None:
        with self.cond:
            assert self.cond.wait_for(lambda: self.pose_tick >= tick, timeout), self.pose_tick


def test_a_command_flood_from_the_operator_costs_no_pose_gap_and_no_hold(swarm, tmp_path):
    sc = load_scenario(resolve_scenario(SWARM))
    period = 1.0 / sc.plant.pose_rate_hz
    swarm.spawn("router", "router", "--listen", swarm.endpoint, "--zenoh-config",
                f"{REL}/router.json5", connect=False)
    wait_for_port(swarm.port, 30)
    out = tmp_path / "out"
    common = ["--scenario", SWARM, "--clock", "realtime", "--duration", str(DURATION_S)]
    swarm.spawn("monitor", "monitor", *common, "--out", str(out), *creds("monitor"))
    for v in sc.ids:
        swarm.spawn(f"agent-{v}", "agent", *common, "--id", v, *creds(v))
    swarm.spawn("plant", "plant", *common, *creds("plant"))
    seen = Observer()
    operator = zenoh.open(client_config(ZenohOptions(
        endpoints=(swarm.endpoint,),
        config_file=str(ROOT / REL / "clients/operator.json5"))))
    try:
        subs = [operator.declare_subscriber(wire.key_pose(SWARM, "f1"), seen.on_pose),
                operator.declare_subscriber(wire.key_setpoint(SWARM, "f1"),
                                            seen.on_setpoint),
                forge_refusals(operator, "f2")]
        seen.wait_for_tick(round(1.5 / period), 120)
        first = seen.pose_tick
        # The attacker's choice: ahead of every stream, and blocking, so that every one
        # reaches the plant (and the plant's count can be checked against FLOOD).
        flood = {"congestion_control": zenoh.CongestionControl.BLOCK,
                 "priority": zenoh.Priority.REAL_TIME}
        pubs = {v: operator.declare_publisher(wire.key_command(SWARM, v), **flood)
                for v in sc.ids}
        for n in range(FLOOD):
            v = sc.ids[n // 2 % len(sc.ids)]
            pubs[v].put(wire.encode(wire.Command(sender="operator", seq=n // 2, t=0.0,
                                                 action="swap", spare="cf7")))
        # The operator's own command amid what the flood left queued, and a forged refusal.
        land = subprocess.run(
            [sys.executable, "-m", "feswarm", "land", "f2", "--scenario", SWARM, "--wait", "0",
             "--connect", swarm.endpoint, *creds("operator")],
            cwd=ROOT, capture_output=True, text=True, timeout=60)
        # The router dropped the forgery: the plant's answer alone.
        assert land.returncode == 0 and "land taken by plant" in land.stderr, land.stderr
        last = seen.pose_tick
        seen.wait_for_tick(last + round(0.5 / period), 60)  # the plant's poses, on
        for s in subs:
            s.undeclare()
    finally:
        operator.close()
    for name in ("monitor", "plant", *(f"agent-{v}" for v in sc.ids)):
        assert swarm.wait(name, 120) == 0, swarm.logs()

    # No pose gap past the lease: f1's steps on one pose, from the flood to after the land.
    lease_steps = sc.safety.hold_after_s / sc.planner.tau_s
    steps = max(seen.steps_on[k] for k in range(first, last + 1))
    print(f"f1's most steps on one pose: {steps} (lease: {lease_steps:.0f}); "
          f"poses {first}..{last}")
    # (Measured on a 2-core machine at load 39: 17-36 with the flood, 21 without it; 322
    # with the unbounded queue of before.)
    assert steps < lease_steps, (steps, lease_steps)
    s = read_summary(out)
    h = s.processes["plant/plant"].host
    assert h.safety_hold == 0, [e for e in s.safety_events if e.mode == wire.Mode.HOLD]
    events = [(e.uav, e.mode, e.cause) for e in s.safety_events
              if e.cause != wire.Cause.END_OF_RUN and e.mode != wire.Mode.LANDED]
    assert events == [("f2", wire.Mode.LAND, wire.Cause.OPERATOR_LAND)], events
    # Every saying counted once; the tool's sayings (a few) come on top.
    said = h.commands_accepted + h.commands_refused + h.commands_repeated + h.commands_dropped
    assert FLOOD <= said <= FLOOD + 20, h
    assert h.commands_accepted == 1 and h.commands_dropped > FLOOD / 2, h
    log = (tmp_path / "plant.log").read_text()
    # Per vehicle and kind (refused, dropped, said again): a line per LOG_EVERY_S at most,
    # with the count of the others, and one at the end.
    per_kind = 2 + h.wall_ms / 1e3 / LOG_EVERY_S
    lines = sum("swap" in line for line in log.splitlines())
    assert lines <= 3 * len(sc.ids) * per_kind, log[-3000:]
    assert s.samples == round(DURATION_S / period) + 1  # the monitor lost no frame either
