"""One vehicle's commands, while the rest fly on: ``feswarm land``, ``feswarm estop --uav``,
``feswarm swap`` (feswarm.tools.command) put a ``wire.Command`` on the vehicle's
``key_command``; the plant or bridge that flies it answers on ``key_command_reply`` and acts
at its next setpoint tick (feswarm.host.realtime).

Zenoh's thread decodes each command strictly and queues it (a full queue's commands
undecoded: dropped), and does nothing more (no answer, no Zenoh call: a slow callback
stalls the whole link, setpoints too, ZENOH.md); the
run judges it (``refusal``), acts on it and answers, on its own thread, at most
JUDGED_PER_TICK per setpoint tick. Outside a realtime run (before it, after it, and in a
lockstep run, which refuses every command: its results must not depend on when a message
comes) the desk's own thread refuses them, as boundedly. A command said again (the same
vehicle, sender, seq and action: the tool says it again until answered, as puts and
replies may be lost) is answered again with the first answer and acted on once. A host
that does not fly the vehicle says nothing: another host of the swarm may.

The queue is bounded per (vehicle, claimed sender) and in all (feswarm.host.command_queue):
a flood of commands, from anyone, the operator's credentials included, costs the host a
bounded effort per tick and a bounded log (one line per vehicle, action and outcome per
LOG_EVERY_S, with a count); what did not fit is counted (``commands_dropped``), and so are
the sayings again (``commands_repeated``). The sender a command names is its own claim
(zenoh-python tells a subscriber no trustworthy source): the bound per sender keeps honest
senders apart, the bound in all holds against anyone.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh

from feswarm.host.command_queue import CommandQueue, Offer, Tally
from feswarm.kernel import wire
from feswarm.kernel.counters import HostCounters
from feswarm.kernel.safety import LAND, LANDED

log = logging.getLogger("host")

#: How many answers are kept for commands said again: a tool says its command until its
#: first answer comes, and an answer forgotten meanwhile (by a flood) would be judged
#: anew, a different answer to one command (feswarm.tools.command: a conflict).
ANSWERS_KEPT = 4096
#: Commands waiting per (vehicle, claimed sender), and in all: a tool says one command at a
#: time, again until answered; an operator commands a few vehicles at once.
QUEUED_PER_SENDER = 4
QUEUED_MOST = 64
#: Commands judged per setpoint tick (the realtime run), or per SERVE_EVERY_S outside a run
#: (the desk's thread); answers said again alike. An honest command is judged within a
#: tick or two; a flood is judged at this pace and the rest dropped.
JUDGED_PER_TICK = 8
ANSWERED_AGAIN_PER_TICK = 16
SERVE_EVERY_S = 0.02
#: One log line per vehicle, action and outcome (taken, refused, dropped, said again) per
#: this many seconds at most, with the count of those not logged.
LOG_EVERY_S = 5.0
LOCKSTEP_REFUSAL = ("a lockstep run takes no per-vehicle commands (its results must not "
                    "depend on when one comes): fly realtime, or script a fault")


def refusal(action: str, *, mode: int | None, swapping: bool, spare: str,
            spares: list[str]) -> str | None:
    """Why a realtime run does not take ``action`` for a vehicle in guard mode ``mode``
    (None: not flying yet), or None. ``spares``: the spares ready to take a slot."""
    if mode is None:
        return ("the run has not started (the vehicles are taking off): `feswarm estop` "
                "stops every vehicle")
    if action == "kill":  # whatever it is doing: a swap, a landing, lost
        return "its motors are off already" if mode == LANDED and not swapping else None
    if swapping:
        return "a swap of this vehicle is in progress"
    if mode >= LAND:
        return "it is landing or down already"
    if action == "swap":
        if not spare:
            return "swap: no spare named (--spare ROBOT)"
        if spare not in spares:
            return (f"no spare `{spare}` ready here (ready: {', '.join(spares) or 'none'}; "
                    "a spare is a robot of the bridge's crazyflies.yaml named with "
                    "`feswarm bridge --spare`)")
    return None


def _not_running() -> float:
    return 0.0


class CommandDesk:
    """Between Zenoh's thread and the run's. ``on_sample`` decodes and queues (bounded:
    CommandQueue); the run, at its setpoint tick, ``take``s at most JUDGED_PER_TICK, judges
    each against its own state, acts on it and ``answer``s it, and says the answers asked
    for again (``answer_again``), all on its own thread, so that what it answers is what it
    does. While no realtime run has the desk open (``open`` not called, or ``close``d), the
    desk's own thread answers with ``refused_why``, at the same bounded pace.

    ``flown``: whether this host flies a vehicle (another host's vehicle gets no answer
    from here); ``refused_why``: the answer before a run opens the desk (a lockstep host's:
    LOCKSTEP_REFUSAL); ``counters``: commands_accepted, commands_refused,
    commands_repeated and commands_dropped are counted there."""

    def __init__(self, swarm: str, ident: str, ids: list[str], rejects: wire.Rejects,
                 reply: Callable[[str, bytes], None], next_seq: Callable[[], int], *,
                 counters: HostCounters, flown: Callable[[str], bool],
                 refused_why: str = "the host is not flying yet") -> None:
        self.swarm, self.ident, self.ids = swarm, ident, set(ids)
        self.rejects, self._reply, self._next_seq = rejects, reply, next_seq
        self.flown, self.refused_why, self.counters = flown, refused_why, counters
        #: The run's clock once it opened the desk: an answer's ``t``.
        self._run_clock: Callable[[], float] = _not_running
        self._lock = threading.Lock()
        self._open = False
        self._serving = False  # the desk's thread answers outside a run
        self.queue = CommandQueue(per_sender=QUEUED_PER_SENDER, most=QUEUED_MOST,
                                  kept=ANSWERS_KEPT)
        self.tally = Tally(log.warning, LOG_EVERY_S, time.monotonic)

    def open(self, clock: Callable[[], float]) -> None:
        """A realtime run takes commands from now on; ``clock``: its time, said in every
        answer (the last run's, after it closed the desk)."""
        with self._lock:
            self._open, self._run_clock = True, clock

    def close(self, why: str) -> None:
        """No more commands (the run is over): those still queued are refused with ``why``
        (at most QUEUED_MOST), the answers asked for said again."""
        with self._lock:
            self._open, self.refused_why = False, why
            taken = self.queue.take(QUEUED_MOST)
        for uav, cmd in taken:
            self.answer(uav, cmd, why)
        self.answer_again(QUEUED_MOST)
        with self._lock:
            self.tally.flush()

    def on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh's thread: decode, queue, count; nothing else, and as little as it can (a
        flood's every sample passes here)."""
        key = str(sample.key_expr)
        uav = wire.uav_of(key)
        if uav in self.ids and not self.flown(uav):
            return  # another host's vehicle: that host answers (left undecoded)
        if self.queue.queued >= QUEUED_MOST:
            # Full (a flood): dropped undecoded, a saying again too (its tool says it again).
            with self._lock:
                self.counters.commands_dropped += 1
                self.tally.note(("commands dropped undecoded",), "a command on %s dropped "
                                "undecoded: %d commands wait already", key, QUEUED_MOST)
            return
        got = wire.decode_for_uav(wire.Command, sample.payload.to_bytes(), key, self.ids,
                                  self.rejects)
        if got is None:
            return
        cmd = got[1]
        with self._lock:  # the log's pace and the counts, too, are shared with the run
            offer = self.queue.offer(uav, cmd)
            if offer is Offer.REPEAT:
                self.counters.commands_repeated += 1
                self.tally.note((uav, cmd.action, "sayings again"),
                                "%s: %s from %s said again (answered again, acted on once)",
                                uav, cmd.action, cmd.sender)
            elif offer is Offer.DROPPED:
                self.counters.commands_dropped += 1
                self.tally.note((uav, cmd.action, "commands dropped"),
                                "%s: %s from %s dropped: %d of its sender or %d in all wait "
                                "already (its tool says it again)", uav, cmd.action,
                                cmd.sender, QUEUED_PER_SENDER, QUEUED_MOST)
            serve = not self._open and not self._serving
            self._serving = self._serving or serve
        if serve:
            threading.Thread(target=self._serve, name="commands", daemon=True).start()

    def _serve(self) -> None:
        """The desk's thread, while no run has it open: refuse what comes, at most
        JUDGED_PER_TICK per SERVE_EVERY_S; ends when nothing waits (a new command starts
        it again), or when the session is gone."""
        try:
            while True:
                with self._lock:  # the end decided with the flag: a new command restarts it
                    if self._open or not self.queue.busy():
                        self._serving = False
                        return
                    taken = self.queue.take(JUDGED_PER_TICK)
                    why = self.refused_why
                for uav, cmd in taken:
                    self.answer(uav, cmd, why)
                self.answer_again()
                with self._lock:
                    self.tally.flush(due_only=True)
                time.sleep(SERVE_EVERY_S)  # the pace of a flood's refusals
        except zenoh.ZError:
            pass  # the host's session closed under it: nobody to answer
        finally:
            with self._lock:
                self._serving = False

    def take(self) -> list[tuple[str, wire.Command]]:
        """At most JUDGED_PER_TICK of the commands queued, each sender in turn; each must
        be ``answer``ed."""
        with self._lock:
            self.tally.flush(due_only=True)
            return self.queue.take(JUDGED_PER_TICK)

    def answer(self, uav: str, cmd: wire.Command, why: str | None) -> None:
        """Say whether ``cmd`` was taken (``why`` None) or refused and why; kept for the
        sayings again, counted and logged (refusals at the log's pace)."""
        def make() -> wire.CommandReply:
            return wire.CommandReply(
                sender=self.ident, seq=self._next_seq(), t=max(0.0, self._run_clock()),
                to=cmd.sender, seq_of=cmd.seq, action=cmd.action, accepted=why is None,
                reason=(why or "")[:512])

        what = f"{cmd.action}{' ' + cmd.spare if cmd.spare else ''}"
        with self._lock:
            answer, new = self.queue.answered(uav, cmd, make)
            if new and why is None:
                self.counters.commands_accepted += 1
                self.tally.note((uav, cmd.action, "commands taken"), "%s: %s from %s: taken",
                                uav, what, cmd.sender)
            elif new:
                self.counters.commands_refused += 1
                self.tally.note((uav, cmd.action, "refusals"), "%s: %s from %s: refused: %s",
                                uav, what, cmd.sender, why)
        self._reply(uav, wire.encode(answer))

    def answer_again(self, limit: int = ANSWERED_AGAIN_PER_TICK) -> None:
        """Say again (at most ``limit``) the answers to commands said again since."""
        with self._lock:
            again = self.queue.again(limit)
        for uav, answer in again:
            self._reply(uav, wire.encode(answer))
