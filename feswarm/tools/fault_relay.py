"""``feswarm fault-relay``: one agent's link to the swarm, with scripted drops and delays.

The relay holds two Zenoh sessions: a client of the run's router (upstream), and a router
of its own on ``--listen`` (downstream), to which the faulted agent connects instead of the
run's router. It bridges the swarm's keys between them: every put and delete both ways
(subscribed with ``Locality.REMOTE`` origin and sent with ``REMOTE`` destination, so that
nothing it sends comes back to it), the liveliness tokens both ways (the agent's token is
declared upstream under the same key, its Zenoh id included), and the agent's queries
upstream (the scenario check, coverage's sensing queries), their replies back. Queryables
downstream (an agent declares none) are not bridged. While the upstream side has no router
(a router cut), the relay closes its own router, so that the agent sees its router gone as
it would without a relay, instead of every other process' token going (which it would take
for their deaths), and opens it again when the router is back.

On the way it applies its faults (feswarm.tools.faults) to the samples whose key the
fault's pattern includes, both ways, while the run's clock (its RunState) is inside the
fault's window: a drop loses each with the fault's probability, drawn from a generator
seeded by the fault (the same messages in the same order, the same drops); a delay holds
each for ``delay_ms`` +- ``jitter_ms`` (uniform), in order: a sample leaves no earlier than
the one held before it, and no sample leaves before one held on its own key (the links are
TCP streams, which keep their order; jitter shows as bunching); samples of other keys pass
the held ones. It says each fault's counts on ``fes/v1/<swarm>/fault``.

It ends once the run is done and the agents behind it have left (or DONE_LINGER_S later),
or on Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import heapq
import logging
import queue
import random
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.procargs import add_scenario_arguments, start_process
from feswarm.kernel.scenario import Fault, ScenarioError
from feswarm.kernel.session import (
    ZenohOptions,
    add_zenoh_arguments,
    client_config,
    open_session,
    router_config,
)
from feswarm.tools.faults import Applied, Teller, parse_fault, spec_of

log = logging.getLogger("fault-relay")

QUERY_TIMEOUT_S = 10.0
DONE_LINGER_S = 15.0
REMOTE = zenoh.Locality.REMOTE


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--listen", required=True, metavar="ENDPOINT",
                   help="the endpoint the faulted agent connects to")
    p.add_argument("--target", required=True, help="the agent behind this relay (its id)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="a drop or delay fault (feswarm run's --fault syntax); repeatable")
    p.add_argument("--index", action="append", type=int, default=[], metavar="N",
                   help="each --fault's place in the run's list of faults (default: 0, 1, ...)")
    add_zenoh_arguments(p)


class Rule:
    """One drop or delay fault on this relay: its window on the run's clock, its draws and
    counts."""

    def __init__(self, index: int, fault: Fault, target: str) -> None:
        self.fault = fault
        self.applied = Applied(index, fault)
        self.key = zenoh.KeyExpr(fault.key)
        self.seed = f"{fault.seed}/{index}/{target}"
        #: A generator per direction: the two pumps draw on threads of their own, and one
        #: shared generator would give the drops in the order the threads ran.
        self.rngs: dict[str, random.Random] = {}
        self.until = (fault.at_s + fault.duration_s if fault.duration_s is not None
                      else float("inf"))
        self.seen = self.affected = 0
        self.held_sum = self.held_max = 0.0

    def rng(self, direction: str) -> random.Random:
        if direction not in self.rngs:
            self.rngs[direction] = random.Random(f"{self.seed}/{direction}")
        return self.rngs[direction]

    def active(self, t: float) -> bool:
        """Whether the window is open at run time ``t``; notes its begin and end."""
        a = self.applied
        if a.begin_t is None and self.fault.at_s <= t < self.until:
            a.begin_t, a.begin_wall = t, time.time()
            log.warning("fault %s on at run time %.3f s", spec_of(self.fault), t)
        elif a.begin_t is not None and a.end_t is None and t >= self.until:
            a.end_t, a.end_wall = t, time.time()
            log.warning("fault %s off at run time %.3f s", spec_of(self.fault), t)
        return a.begin_t is not None and a.end_t is None

    def counts(self) -> None:
        extra: dict[str, object] = {"seen": self.seen, "affected": self.affected}
        if self.fault.kind == "delay" and self.affected:
            extra["held_mean_ms"] = round(self.held_sum / self.affected * 1e3, 3)
            extra["held_max_ms"] = round(self.held_max * 1e3, 3)
        self.applied.extra = extra


#: (key, payload, kind, congestion control, priority, express, attachment) of a sample.
Item = tuple


def item_of(sample: zenoh.Sample) -> Item:
    att = sample.attachment
    return (str(sample.key_expr), sample.payload.to_bytes(), sample.kind,
            sample.congestion_control, sample.priority, sample.express,
            att.to_bytes() if att is not None else None)


class Direction:
    """One way through the relay: samples from a subscriber's callback into a queue, sent
    on by a thread of its own (no Zenoh call inside a callback), a delayed one when due."""

    def __init__(self, name: str, relay: Relay, out: zenoh.Session | None) -> None:
        self.name, self.relay, self.out = name, relay, out
        self.inbox: queue.Queue[Item | None] = queue.Queue()
        self.held: list[tuple[float, int, Item]] = []  # (due, order, item)
        self.order = 0
        self.last_due = 0.0
        self.due_by_key: dict[str, float] = {}  # the last held sample's due time, per key
        self.thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.inbox.put(item_of(sample))

    def _send(self, item: Item) -> None:
        key, payload, kind, cc, prio, express, att = item
        if self.out is None:
            return  # no router on that side now: lost, as in a router outage
        try:
            if kind == zenoh.SampleKind.DELETE:
                self.out.delete(key, congestion_control=cc, priority=prio, express=express,
                                attachment=att, allowed_destination=REMOTE)
            else:
                self.out.put(key, payload, congestion_control=cc, priority=prio,
                             express=express, attachment=att, allowed_destination=REMOTE)
        except zenoh.ZError as e:  # a session closing at the end
            log.debug("%s: %s not sent: %s", self.name, key, e)

    def _loop(self) -> None:
        while True:
            timeout = None
            if self.held:
                timeout = max(0.0, self.held[0][0] - time.monotonic())
            try:
                item = self.inbox.get(timeout=timeout)
            except queue.Empty:
                item = ()
            now = time.monotonic()
            while self.held and self.held[0][0] <= now:
                self._send(heapq.heappop(self.held)[2])
            if item is None:
                return
            if item:
                self._route(item, now)

    def _route(self, item: Item, now: float) -> None:
        hold = self.relay.verdict(item[0], item[1], self.name)
        if hold is None:
            return  # dropped
        key = item[0]
        behind = self.due_by_key.get(key, 0.0)
        if hold <= 0.0 and behind <= now:
            self._send(item)  # not delayed: it overtakes the delayed ones of other keys
            return
        # In order: never before the delayed sample held ahead of it, nor before one held
        # on its own key (a key's stream keeps its order, as on a TCP link: at a delay's
        # end, a lockstep setpoint overtaking the one before it was refused as stale).
        due = max(behind, now + hold)
        if hold > 0.0:
            due = max(self.last_due, due)
            self.last_due = due
        self.due_by_key[key] = due
        self.order += 1
        heapq.heappush(self.held, (due, self.order, item))

    def close(self) -> None:
        self.inbox.put(None)
        self.thread.join(timeout=5)


class Relay:
    def __init__(self, swarm: str, first: str, target: str, rules: list[Rule]) -> None:
        self.swarm = swarm
        self.target = target
        self.rules = rules
        self.run_key = wire.key_run(swarm)
        #: The run's clock: its RunState (every 0.5 s of it), and one vehicle's poses.
        self.clock_key = wire.key_pose(swarm, first)
        self.t = 0.0
        self.done = False
        self.rejects = wire.Rejects(log)
        self.lock = threading.Lock()

    def verdict(self, key: str, payload: bytes, direction: str) -> float | None:
        """How long to hold a sample on ``key`` going ``direction`` [s], or None to drop
        it."""
        if key == self.run_key:
            run = wire.decode(wire.RunState, payload, key, self.rejects)
            if run is not None:
                self.t = max(self.t, run.t)
                self.done = self.done or run.phase == "done"
        elif key == self.clock_key:
            pose = wire.decode(wire.Pose, payload, key, self.rejects)
            if pose is not None:
                self.t = max(self.t, pose.t)
        hold = 0.0
        with self.lock:
            for r in self.rules:
                if not r.active(self.t) or not r.key.includes(zenoh.KeyExpr(key)):
                    continue
                r.seen += 1
                if r.fault.kind == "drop":
                    if r.rng(direction).random() < r.fault.fraction:
                        r.affected += 1
                        return None
                else:
                    f = r.fault
                    d = max(0.0, r.rng(direction).uniform(f.delay_ms - f.jitter_ms,
                                                          f.delay_ms + f.jitter_ms)) / 1e3
                    r.affected += 1
                    r.held_sum += d
                    r.held_max = max(r.held_max, d)
                    hold += d
        return hold

    def tick(self) -> list[Applied]:
        with self.lock:
            for r in self.rules:
                r.active(self.t)
                r.counts()
            return [r.applied for r in self.rules]


class Tokens:
    """Liveliness tokens seen on one side (``source``), declared on the other (``out``) under
    the same key; the ones this relay declared on a side are not sent back. Every change
    goes through this object's thread: the token jobs, and the two the outage asks for
    (``reset``: the source side is gone; ``rebind``: a new session to declare on)."""

    def __init__(self, name: str, out: zenoh.Session | None) -> None:
        self.name, self.out = name, out
        self.alive: set[str] = set()  # the source's tokens, not ours
        self.declared: dict[str, zenoh.LivelinessToken] = {}
        self.mine: set[str] = set()  # keys declared here, set before the declaration
        self.other: Tokens | None = None
        self.jobs: queue.Queue[tuple | None] = queue.Queue()
        self.thread = threading.Thread(target=self._loop, name=f"tokens-{name}", daemon=True)

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.jobs.put(("token", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def reset(self) -> None:
        self.jobs.put(("reset",))

    def rebind(self, out: zenoh.Session | None) -> None:
        self.jobs.put(("rebind", out))

    def _declare(self, key: str) -> None:
        if self.out is not None and key not in self.declared:
            self.mine.add(key)
            try:
                self.declared[key] = self.out.liveliness().declare_token(key)
            except zenoh.ZError as e:  # the session closing
                log.debug("token %s not declared: %s", key, e)

    def _undeclare(self, key: str) -> None:
        tok = self.declared.pop(key, None)
        self.mine.discard(key)
        if tok is not None:
            try:
                tok.undeclare()
            except zenoh.ZError as e:
                log.debug("token %s not undeclared: %s", key, e)

    def _loop(self) -> None:
        while (job := self.jobs.get()) is not None:
            if job[0] == "reset":
                for key in list(self.declared):
                    self._undeclare(key)
                self.alive.clear()
            elif job[0] == "rebind":
                self.declared.clear()  # they went with the old session
                self.mine.clear()
                self.out = job[1]
                for key in sorted(self.alive):
                    self._declare(key)
            else:
                _, key, up = job
                if self.other is not None and key in self.other.mine:
                    continue  # our own, declared on that side
                if up:
                    self.alive.add(key)
                    self._declare(key)
                else:
                    self.alive.discard(key)
                    self._undeclare(key)

    def close(self) -> None:
        self.jobs.put(None)
        self.thread.join(timeout=5)
        for key in list(self.declared):
            self._undeclare(key)


class AgentSide:
    """The relay's own router, the one the agent connects to, with what is declared on it.
    Closed while the upstream side has no router: the agent then sees its router gone, as
    it would without the relay (it waits for the router instead of taking its neighbours'
    tokens' loss for their deaths), and reconnects when it is back."""

    def __init__(self, opts: ZenohOptions, up: zenoh.Session, upward: Direction,
                 to_up: Tokens, swarm: str, pool: ThreadPoolExecutor) -> None:
        self.opts, self.up, self.upward, self.to_up, self.pool = opts, up, upward, to_up, pool
        self.keys = f"{wire.PREFIX}/{swarm}/**"
        self.alive = f"{wire.PREFIX}/{swarm}/alive/**"
        self.session: zenoh.Session | None = None
        self.held: list = []

    def open(self) -> zenoh.Session:
        s = self.session = open_session(router_config(self.opts))
        self.held = [
            s.declare_subscriber(self.keys, self.upward.on_sample, allowed_origin=REMOTE),
            s.liveliness().declare_subscriber(self.alive, self.to_up.on_sample, history=True),
            s.declare_queryable(self.keys,
                                lambda q: self.pool.submit(forward_query, self.up, q),
                                complete=False, allowed_origin=REMOTE)]
        return s

    def close(self) -> None:
        for h in self.held:
            h.undeclare()
        self.held = []
        if self.session is not None:
            self.session.close()
            self.session = None
        self.to_up.reset()  # the agent's token is gone from the swarm too


def forward_query(up: zenoh.Session, query: zenoh.Query) -> None:
    """Ask upstream what the agent asked, and answer it with every reply."""
    try:
        payload = query.payload.to_bytes() if query.payload is not None else None
        replies = up.get(query.selector, target=zenoh.QueryTarget.ALL,
                         consolidation=zenoh.ConsolidationMode.NONE, timeout=QUERY_TIMEOUT_S,
                         payload=payload)
        for reply in replies:
            if reply.ok is not None:
                s = reply.ok
                query.reply(s.key_expr, s.payload.to_bytes())
            elif reply.err is not None:
                query.reply_err(reply.err.payload.to_bytes())
    except zenoh.ZError as e:
        log.debug("query %s not answered: %s", query.selector, e)
    finally:
        query.drop()


def main(args: argparse.Namespace) -> int:
    args.id = args.target  # the relay logs as fault-relay[<agent>]
    sc = start_process("fault-relay", args)
    if len(args.index) not in (0, len(args.fault)):
        raise ScenarioError(f"--index: {len(args.index)} given for {len(args.fault)} --fault")
    indices = args.index or list(range(len(args.fault)))
    rules = []
    for i, text in zip(indices, args.fault):
        f = parse_fault(text)
        if f.kind not in ("drop", "delay"):
            raise ScenarioError(f"--fault {text!r}: a relay applies drop and delay faults, "
                                f"not `{f.kind}`")
        rules.append(Rule(i, f, args.target))
    relay = Relay(sc.name, sc.ids[0], args.target, rules)
    opts = ZenohOptions.from_args(args)
    down_opts = ZenohOptions(endpoints=(args.listen,), lease_ms=opts.lease_ms)
    swarm_keys = f"{wire.PREFIX}/{sc.name}/**"
    alive = f"{wire.PREFIX}/{sc.name}/alive/**"
    with open_session(client_config(opts)) as up, \
            ThreadPoolExecutor(max_workers=8, thread_name_prefix="query") as pool:
        downward, upward = Direction("down", relay, None), Direction("up", relay, up)
        to_down, to_up = Tokens("down", None), Tokens("up", up)
        to_down.other, to_up.other = to_up, to_down
        for th in (downward, upward, to_down, to_up):
            th.thread.start()
        agent_side = AgentSide(down_opts, up, upward, to_up, sc.name, pool)
        downward.out = agent_side.open()
        to_down.rebind(downward.out)
        held = [up.declare_subscriber(swarm_keys, downward.on_sample, allowed_origin=REMOTE),
                up.liveliness().declare_subscriber(alive, to_down.on_sample, history=True)]
        teller = Teller(up, sc.name, f"fault-relay-{args.target}")
        log.info("relaying %s for %s on %s: %s", sc.name, args.target, args.listen,
                 ", ".join(spec_of(r.fault) for r in rules))
        status = ExitStatus.SUCCESS
        done_at = None
        try:
            while True:
                time.sleep(0.1)  # the relay's own clock for saying its counts
                router = bool(list(up.info.routers_zid()))
                if not router and agent_side.session is not None:
                    log.warning("lost the router: closing the agent's side until it is back")
                    downward.out = None
                    to_down.rebind(None)
                    agent_side.close()
                elif router and agent_side.session is None:
                    log.info("router back: opening the agent's side again")
                    downward.out = agent_side.open()
                    to_down.rebind(downward.out)
                teller.tick(relay.tick(), relay.t)
                if relay.done and done_at is None:
                    done_at = time.monotonic()
                if done_at is not None and (not to_up.alive
                                            or time.monotonic() - done_at > DONE_LINGER_S):
                    break
        except KeyboardInterrupt:
            status = ExitStatus.INTERRUPTED
        teller.say(relay.tick(), relay.t)
        for h in held:
            h.undeclare()
        for d in (downward, upward):
            d.close()
        for tk in (to_up, to_down):
            tk.close()
        agent_side.close()
    log.info("relay ends: %s", ", ".join(f"{spec_of(r.fault)}: {r.affected} of {r.seen}"
                                         for r in rules))
    return status
