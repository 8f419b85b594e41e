"""One vehicle's command, said and followed to its end: what ``feswarm land``, ``feswarm
swap`` and ``feswarm estop --uav`` share (feswarm.host.commands is the other side).

The command is said every qos.SAY_AGAIN_S until the plant or bridge that flies the vehicle
answers (``CommandReply``); then the tool listens CONFIRM_S longer, saying nothing more,
for another answer. A refusal is printed with its reason. A taken command is then followed
on the vehicle's status key until its safety layer has done it (the vehicle lands, its
motors are cut, a spare flies its slot), so that an operator is never told "done" on faith.

Whom to believe. An answer's sender is a payload claim, and zenoh-python gives a
subscriber no trustworthy source of a sample (``Sample.source_info`` is the sender's own
claim, None unless it sets one). Under authentication (deploy/zenoh/secure, ``feswarm
run``'s default) the router lets only the plant and the bridge put on the reply key, so an
answer is a host's. On an open router anyone may answer, under any name. There the tool
cannot tell the true answer from a forged one; what it can see is two different answers to
one command: it then believes neither, names both, and exits CONFLICT (5), whatever the
vehicle then does (a forged "refused" while the true host lands the vehicle is exactly
this). What the open router does not catch: a forger alone (no host flying the vehicle, or
a host whose answer comes more than CONFIRM_S after the forger's) is believed, and so are
forged statuses of the vehicle ("done"); only authentication stops those.

A query/reply would not help on an open router either (measured with zenoh 1.10.2): a
``Reply.replier_id`` is the replying session's Zenoh id, and a session chooses its own id
(config ``id``). A second client with the plant's id (read off the plant's liveliness
token key) is refused by the router while the plant's session is up, but the same client
behind a router of its own, linked to the open one, is not: its replies carry the plant's
id, entity id included, indistinguishable from the plant's. It proves which session
answered only where every session's link is authenticated, which is the ACL's case anyway.

Exit statuses: 0 done (taken, with ``--wait 0``); 1 refused, unanswered, or not done in
time; 2 a bad vehicle or flag; CONFLICT (5) two different answers to the command.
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
from feswarm.kernel.session import add_zenoh_arguments
from feswarm.tools.reach import live_scenario, open_tool

#: How long the command is said before the tool gives up on an answer.
ANSWER_TIMEOUT_S = 2.0
#: After the first answer, how long the tool listens for a different one [s]: the true
#: host answers within a tick or two of the command (a few more under a flood of others).
CONFIRM_S = 1.0
#: The exit status of two different answers to one command (see the module's docstring).
CONFLICT = ExitStatus.CONFLICT
#: Different answers kept at most: a flood of forged ones costs no memory.
ANSWERS_HELD = 8
#: What each action has done once the vehicle's status says so: (mode, causes).
DONE = {"land": (wire.Mode.LAND, {wire.Cause.OPERATOR_LAND}),
        "estop": (wire.Mode.LAND, {wire.Cause.ESTOP}),
        # A simulator cannot cut motors: its safety layer lands the vehicle instead.
        "kill": (None, {wire.Cause.ESTOP_KILL, wire.Cause.ESTOP}),
        "swap": (wire.Mode.FLY, {wire.Cause.SWAP_IN})}


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p, of_live_run=True)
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
        #: The different answers to the command, in their order (a host's answers again
        #: are the same answer: one entry).
        self.replies: list[wire.CommandReply] = []
        self.statuses: list[wire.UavStatus] = []

    def on_reply(self, sample: zenoh.Sample) -> None:
        r = wire.decode(wire.CommandReply, sample.payload.to_bytes(), str(sample.key_expr),
                        self.rejects)
        if r is not None and r.to == self.sender and r.seq_of == self.seq:
            with self.cond:
                if r not in self.replies and len(self.replies) < ANSWERS_HELD:
                    self.replies.append(r)
                self.cond.notify_all()

    def answer(self, session: zenoh.Session, key: str, cmd: bytes) -> list[wire.CommandReply]:
        """Say ``cmd`` on ``key`` every qos.SAY_AGAIN_S until answered (at most
        ANSWER_TIMEOUT_S), then listen CONFIRM_S more: the different answers heard (none,
        one, or a conflict)."""
        deadline = time.monotonic() + ANSWER_TIMEOUT_S
        with self.cond:
            while not self.replies and time.monotonic() < deadline:
                session.put(key, cmd, **qos.ESTOP)
                self.cond.wait(min(qos.SAY_AGAIN_S, max(0.0, deadline - time.monotonic())))
            if self.replies:  # said no more: the true host answers what it was told
                self.cond.wait_for(lambda: len(self.replies) > 1, CONFIRM_S)
            return list(self.replies)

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
    0 done (or taken, with ``--wait 0``), 1 refused, unanswered or not done in time,
    CONFLICT two different answers (see the module's docstring)."""
    args = live_scenario(args)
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
    with open_tool(args, "operator", swarm=sc.name) as session:
        subs = [session.declare_subscriber(wire.key_command_reply(sc.name, uav),
                                           follow.on_reply),
                session.declare_subscriber(wire.key_uav_status(sc.name, uav),
                                           follow.on_status)]
        cmd = wire.encode(wire.Command(sender=args.id, seq=seq, t=0.0, action=action,
                                       spare=spare))
        replies = follow.answer(session, wire.key_command(sc.name, uav), cmd)
        if not replies:
            log.error("%s: no plant or bridge flying it answered `%s` within %.0f s (none "
                      "running, the vehicle not flown, or the router's access control "
                      "dropped it: is this the operator's user?)", uav, what, ANSWER_TIMEOUT_S)
            return _closed(subs, ExitStatus.ERROR)
        if len(replies) > 1:
            log.error("%s: %s: CONFLICT: %d different answers, none believed (on an open "
                      "router anyone may answer: is a second plant or bridge flying this "
                      "swarm, or someone forging answers? Run authenticated). %s", uav, what,
                      len(replies), "; ".join(
                          f"`{r.sender}` says {'taken' if r.accepted else 'refused'}"
                          f"{': ' + r.reason if r.reason else ''}" for r in replies))
            return _closed(subs, CONFLICT)
        reply = replies[0]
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
