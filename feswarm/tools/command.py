"""One vehicle's command, said and followed to its end: what ``feswarm land``, ``feswarm
swap`` and ``feswarm estop --uav`` share (feswarm.host.commands is the other side).

The command is said again every qos.SAY_AGAIN_S until the plant or bridge that flies the
vehicle answers (``CommandReply``); a refusal is printed with its reason. A taken command is
then followed on the vehicle's status key until its safety layer has done it (the vehicle
lands, its motors are cut, a spare flies its slot), so that an operator is never told
"done" on faith.
"""

from __future__ import annotations

import argparse
import logging
import re
import secrets
import threading
import time

import zenoh

from feswarm.kernel import qos, wire
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.procargs import add_scenario_arguments, scenario_from_args
from feswarm.kernel.scenario import ScenarioError
from feswarm.kernel.session import add_zenoh_arguments, open_client

#: How long the command is said before the tool gives up on an answer.
ANSWER_TIMEOUT_S = 2.0
#: What each action has done once the vehicle's status says so: (mode, causes).
DONE = {"land": (wire.Mode.LAND, {wire.Cause.OPERATOR_LAND}),
        "estop": (wire.Mode.LAND, {wire.Cause.ESTOP}),
        # A simulator cannot cut motors: its safety layer lands the vehicle instead.
        "kill": (None, {wire.Cause.ESTOP_KILL, wire.Cause.ESTOP}),
        "swap": (wire.Mode.FLY, {wire.Cause.SWAP_IN})}


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--id", default="operator", help="who commands (default: operator)")
    p.add_argument("--wait", type=float, default=30.0,
                   help="seconds to follow the vehicle until the command is done (default "
                        "30; 0: only the answer)")
    add_zenoh_arguments(p)


class Follow:
    """The answer to one command, and the vehicle's statuses after it."""

    def __init__(self, sender: str, seq: int, log: logging.Logger) -> None:
        self.sender, self.seq, self.log = sender, seq, log
        self.rejects = wire.Rejects(log)
        self.cond = threading.Condition()
        self.reply: wire.CommandReply | None = None
        self.statuses: list[wire.UavStatus] = []

    def on_reply(self, sample: zenoh.Sample) -> None:
        r = wire.decode(wire.CommandReply, sample.payload.to_bytes(), str(sample.key_expr),
                        self.rejects)
        if r is not None and r.to == self.sender and r.seq_of == self.seq:
            with self.cond:
                self.reply = self.reply or r
                self.cond.notify_all()

    def on_status(self, sample: zenoh.Sample) -> None:
        st = wire.decode(wire.UavStatus, sample.payload.to_bytes(), str(sample.key_expr),
                         self.rejects)
        if st is not None:
            with self.cond:
                self.statuses.append(st)
                self.cond.notify_all()


    def until_done(self, mode: wire.Mode | None, causes: set[wire.Cause], end: float,
                   uav: str) -> wire.UavStatus | None:
        """The first status that says the command is done, or None at ``end``."""
        seen = 0
        with self.cond:
            while True:
                for st in self.statuses[seen:]:
                    self.log.info("%s: %s (%s)", uav, st.mode.value, st.reason)
                    if st.cause in causes and (mode is None or st.mode == mode):
                        return st
                seen = len(self.statuses)
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(left)


def send(args: argparse.Namespace, uav: str, action: wire.Action, log: logging.Logger,
         spare: str = "") -> int:
    """Say ``action`` to ``uav`` until answered, then follow it until done or ``--wait``:
    0 done (or taken, with ``--wait 0``), 1 refused, unanswered or not done in time."""
    sc = scenario_from_args(args)
    if uav not in sc.ids:
        raise ScenarioError(f"`{uav}`: no vehicle `{uav}` in scenario `{sc.name}` "
                            f"(ids: {sc.ids})")
    if spare and not re.fullmatch(r"[A-Za-z0-9_-]{1,32}", spare):
        raise ScenarioError(f"`--spare {spare}`: a robot's name is 1-32 of [A-Za-z0-9_-]")
    if not 0.0 <= args.wait <= 3600.0:
        raise ScenarioError(f"`--wait`: {args.wait} is not in [0, 3600] s")
    seq = secrets.randbits(62)  # two tools in the same millisecond: still two commands
    follow = Follow(args.id, seq, log)
    what = f"{action}{' ' + spare if spare else ''}"
    with open_client(args) as session:
        subs = [session.declare_subscriber(wire.key_command_reply(sc.name, uav),
                                           follow.on_reply),
                session.declare_subscriber(wire.key_uav_status(sc.name, uav),
                                           follow.on_status)]
        cmd = wire.encode(wire.Command(sender=args.id, seq=seq, t=0.0, action=action,
                                       spare=spare))
        deadline = time.monotonic() + ANSWER_TIMEOUT_S
        with follow.cond:
            while follow.reply is None and time.monotonic() < deadline:
                session.put(wire.key_command(sc.name, uav), cmd, **qos.ESTOP)
                follow.cond.wait(min(qos.SAY_AGAIN_S, max(0.0, deadline - time.monotonic())))
            reply = follow.reply
        if reply is None:
            log.error("%s: no plant or bridge flying it answered `%s` within %.0f s (none "
                      "running, the vehicle not flown, or the router's access control "
                      "dropped it: is this the operator's user?)", uav, what, ANSWER_TIMEOUT_S)
            return _closed(subs, ExitStatus.ERROR)
        if not reply.accepted:
            log.error("%s: %s refused by %s: %s", uav, what, reply.sender, reply.reason)
            return _closed(subs, ExitStatus.ERROR)
        log.warning("%s: %s taken by %s", uav, what, reply.sender)
        if args.wait == 0:
            return _closed(subs, ExitStatus.SUCCESS)
        done = follow.until_done(*DONE[action], time.monotonic() + args.wait, uav)
        # Outside the condition: undeclaring waits for a callback in flight, which takes it.
        _closed(subs, ExitStatus.SUCCESS)
    if done is not None:
        log.warning("%s: %s done: %s", uav, what, done.reason)
        return ExitStatus.SUCCESS
    log.error("%s: %s taken, not done within %.0f s (the vehicle's last status: %s)", uav,
              what, args.wait, follow.statuses[-1].reason if follow.statuses else "none")
    return ExitStatus.ERROR


def _closed(subs: list, status: int) -> int:
    for s in subs:
        s.undeclare()
    return status
