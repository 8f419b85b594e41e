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

On the way it applies its faults (feswarm.faults.spec) to the samples whose key the
fault's pattern includes, both ways, while the run's clock (its RunState) is inside the
fault's window: a drop loses each with the fault's probability, drawn from a generator
seeded by the fault (the same messages in the same order, the same drops); a delay holds
each for ``delay_ms`` +- ``jitter_ms`` (uniform), in order: a sample leaves no earlier than
the one held before it, and no sample leaves before one held on its own key (the links are
TCP streams, which keep their order; jitter shows as bunching); samples of other keys pass
the held ones. It says each fault's counts on ``fes/v1/<swarm>/fault``.

It ends once the run is done and the agents behind it have left (or DONE_LINGER_S later),
or on Ctrl-C or SIGTERM. Its links (the two directions, the tokens, the agent's router) are
feswarm.faults.relay_link's.
"""

from __future__ import annotations

import argparse
import logging
import random
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import zenoh

from feswarm.faults.relay_link import REMOTE, AgentSide, Direction, Tokens, token_pair
from feswarm.faults.spec import Fault, parse_fault, spec_of
from feswarm.faults.telling import Applied, Teller
from feswarm.kernel import wire
from feswarm.kernel.config import ScenarioError
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.procargs import add_scenario_arguments, begin_process
from feswarm.kernel.session import ZenohOptions, add_zenoh_arguments, client_config, open_session

log = logging.getLogger("fault-relay")

DONE_LINGER_S = 15.0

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
        self.key = zenoh.KeyExpr(fault.key or "")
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

    def judge(self, direction: str) -> float | None:
        """One sample inside the window, going ``direction``: None to drop it, else how
        long to hold it [s]; counted."""
        self.seen += 1
        f = self.fault
        if f.kind == "drop":
            if self.rng(direction).random() < (f.fraction or 0.0):
                self.affected += 1
                return None
            return 0.0
        delay_ms = f.delay_ms or 0.0
        d = max(0.0, self.rng(direction).uniform(delay_ms - f.jitter_ms,
                                                 delay_ms + f.jitter_ms)) / 1e3
        self.affected += 1
        self.held_sum += d
        self.held_max = max(self.held_max, d)
        return d

    def active(self, t: float) -> bool:
        """Whether the window is open at run time ``t``; notes its begin and end."""
        a = self.applied
        if a.begin_t is None and self.fault.at_s <= t < self.until:
            a.begin(t)
            log.warning("fault %s on at run time %.3f s", spec_of(self.fault), t)
        elif a.active and t >= self.until:
            a.end(t)
            log.warning("fault %s off at run time %.3f s", spec_of(self.fault), t)
        return a.active

    def counts(self) -> None:
        extra: dict[str, object] = {"seen": self.seen, "affected": self.affected}
        if self.fault.kind == "delay" and self.affected:
            extra["held_mean_ms"] = round(self.held_sum / self.affected * 1e3, 3)
            extra["held_max_ms"] = round(self.held_max * 1e3, 3)
        self.applied.counted(extra)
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
                held = r.judge(direction)
                if held is None:
                    return None
                hold += held
        return hold

    def tick(self) -> list[Applied]:
        with self.lock:
            for r in self.rules:
                r.active(self.t)
                r.counts()
            return [r.applied for r in self.rules]




def rules_of(args: argparse.Namespace) -> list[Rule]:
    """The relay's drop and delay faults of ``--fault`` and ``--index``; ScenarioError
    naming the flag for any other."""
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
    return rules


class Links:
    """The relay's two directions and two token tables, and the agent's side; ``outage``
    and ``back`` close and open the agent's side with the router upstream."""

    def __init__(self, relay: Relay, up: zenoh.Session, down_opts: ZenohOptions, swarm: str,
                 pool: ThreadPoolExecutor) -> None:
        self.downward = Direction("down", relay.verdict, None)
        self.upward = Direction("up", relay.verdict, up)
        self.to_down, self.to_up = token_pair(up)
        self.parts: tuple[Direction | Tokens, ...] = (
            self.downward, self.upward, self.to_down, self.to_up)
        for part in self.parts:
            part.thread.start()
        self.agent_side = AgentSide(down_opts, up, self.upward, self.to_up, swarm, pool)
        self.back()

    def outage(self) -> None:
        log.warning("lost the router: closing the agent's side until it is back")
        self.downward.rebind(None)
        self.to_down.rebind(None)
        self.agent_side.close()

    def back(self) -> None:
        down = self.agent_side.open()
        self.downward.rebind(down)
        self.to_down.rebind(down)

    def follow_router(self, up: zenoh.Session) -> None:
        """Close or open the agent's side as the router upstream went or came back."""
        router = bool(list(up.info.routers_zid()))
        if not router and self.agent_side.session is not None:
            self.outage()
        elif router and self.agent_side.session is None:
            log.info("router back: opening the agent's side again")
            self.back()

    def close(self) -> None:
        for part in (self.downward, self.upward, self.to_up, self.to_down):
            part.close()
        self.agent_side.close()


def relay_until_done(relay: Relay, links: Links, up: zenoh.Session, teller: Teller) -> int:
    """Relay until the run is done and the agents behind it have left (or DONE_LINGER_S
    later), or Ctrl-C: the exit status."""
    done_at = None
    try:
        while True:
            time.sleep(0.1)  # the relay's own clock for saying its counts
            links.follow_router(up)
            teller.tick(relay.tick(), relay.t)
            if relay.done and done_at is None:
                done_at = time.monotonic()
            if done_at is not None and (not links.to_up.alive
                                        or time.monotonic() - done_at > DONE_LINGER_S):
                return ExitStatus.SUCCESS
    except KeyboardInterrupt:
        return ExitStatus.INTERRUPTED


def main(args: argparse.Namespace) -> int:
    # The relay logs as fault-relay[<agent>].
    sc, opts = begin_process("fault-relay", args.target, args)
    rules = rules_of(args)
    relay = Relay(sc.name, sc.ids[0], args.target, rules)
    down_opts = ZenohOptions(endpoints=(args.listen,), lease_ms=opts.lease_ms)
    with open_session(client_config(opts)) as up, \
            ThreadPoolExecutor(max_workers=8, thread_name_prefix="query") as pool:
        links = Links(relay, up, down_opts, sc.name, pool)
        held = [up.declare_subscriber(f"{wire.PREFIX}/{sc.name}/**", links.downward.on_sample,
                                      allowed_origin=REMOTE),
                up.liveliness().declare_subscriber(f"{wire.PREFIX}/{sc.name}/alive/**",
                                                   links.to_down.on_sample, history=True)]
        teller = Teller(up, sc.name, f"fault-relay-{args.target}")
        log.info("relaying %s for %s on %s: %s", sc.name, args.target, args.listen,
                 ", ".join(spec_of(r.fault) for r in rules))
        status = relay_until_done(relay, links, up, teller)
        teller.say(relay.tick(), relay.t)
        for h in held:
            h.undeclare()
        links.close()
    log.info("relay ends: %s", ", ".join(f"{spec_of(r.fault)}: {r.affected} of {r.seen}"
                                         for r in rules))
    return status
