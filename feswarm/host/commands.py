"""One vehicle's commands, while the rest fly on: ``feswarm land``, ``feswarm estop --uav``,
``feswarm swap`` (feswarm.tools.command) put a ``wire.Command`` on the vehicle's
``key_command``; the plant or bridge that flies it answers on ``key_command_reply`` and acts
at its next setpoint tick (feswarm.host.realtime).

Zenoh's thread decodes each command strictly and queues it; the run judges it
(``refusal``), acts on it and answers, on its own thread. A command said again (the same
vehicle, sender, seq and action: the tool says it again until answered, as puts and
replies may be lost) is answered again with the first answer and acted on once. A host
that does not fly the vehicle says nothing: another host of the swarm may. A lockstep run
refuses every command: its results must not depend on when a message comes.
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from collections.abc import Callable

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.counters import HostCounters
from feswarm.kernel.safety import LAND, LANDED

log = logging.getLogger("host")

#: How many answers are kept for commands said again.
ANSWERS_KEPT = 256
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
    """Between Zenoh's thread and the run's. ``on_sample`` decodes and queues; the run, at
    its setpoint tick, ``take``s the queue, judges each command against its own state,
    acts on it and ``answer``s it, all on its own thread, so that what it answers is what
    it does. A host that is not running a realtime run (``open`` not called, or ``close``d)
    answers at once with ``refused_why``.

    ``flown``: whether this host flies a vehicle (another host's vehicle gets no answer
    from here); ``refused_why``: the answer before a run opens the desk (a lockstep host's:
    LOCKSTEP_REFUSAL); ``counters``: commands_accepted and commands_refused are counted
    there."""

    def __init__(self, swarm: str, ident: str, ids: list[str], rejects: wire.Rejects,
                 reply: Callable[[str, bytes], None], next_seq: Callable[[], int], *,
                 counters: HostCounters, flown: Callable[[str], bool],
                 refused_why: str = "the host is not flying yet") -> None:
        self.swarm, self.ident, self.ids = swarm, ident, set(ids)
        self.rejects, self._reply, self._next_seq = rejects, reply, next_seq
        self.flown, self.refused_why, self.counters = flown, refused_why, counters
        #: The run's clock once it opened the desk: an answer's ``t``.
        self._clock: Callable[[], float] = _not_running
        self._lock = threading.Lock()
        self._open = False
        self._pending: list[tuple[str, wire.Command]] = []
        self._waiting: set[tuple] = set()  # queued, not answered yet: a saying again waits
        self._answers: OrderedDict[tuple, wire.CommandReply] = OrderedDict()

    @staticmethod
    def _said(uav: str, cmd: wire.Command) -> tuple:
        return (uav, cmd.sender, cmd.seq, cmd.action, cmd.spare)

    def open(self, clock: Callable[[], float]) -> None:
        """A realtime run takes commands from now on; ``clock``: its time, said in every
        answer (the last run's, after it closed the desk)."""
        with self._lock:
            self._open, self._clock = True, clock

    def close(self, why: str) -> None:
        """No more commands (the run is over): those still queued are refused with ``why``."""
        with self._lock:
            self._open, self.refused_why = False, why
        for uav, cmd in self.take():
            self.answer(uav, cmd, why)

    def on_sample(self, sample: zenoh.Sample) -> None:
        got = wire.decode_for_uav(wire.Command, sample.payload.to_bytes(),
                                  str(sample.key_expr), self.ids, self.rejects)
        if got is None:
            return
        uav, cmd = got
        if not self.flown(uav):
            return
        said = self._said(uav, cmd)
        with self._lock:
            answer = self._answers.get(said)
            if answer is None:
                if said in self._waiting:
                    return  # the run answers it at its next tick
                if self._open:
                    self._waiting.add(said)
                    self._pending.append((uav, cmd))
                    return
        if answer is None:
            self.answer(uav, cmd, self.refused_why)
        else:
            self._reply(uav, wire.encode(answer))

    def take(self) -> list[tuple[str, wire.Command]]:
        """The commands queued since the last call, in their order; each must be
        ``answer``ed."""
        with self._lock:
            out, self._pending = self._pending, []
        return out

    def answer(self, uav: str, cmd: wire.Command, why: str | None) -> None:
        """Say whether ``cmd`` was taken (``why`` None) or refused and why; kept for the
        sayings again, counted and logged."""
        said = self._said(uav, cmd)
        with self._lock:
            answer = self._answers.get(said)
            if answer is None:
                answer = wire.CommandReply(
                    sender=self.ident, seq=self._next_seq(), t=max(0.0, self._clock()),
                    to=cmd.sender, seq_of=cmd.seq, action=cmd.action, accepted=why is None,
                    reason=(why or "")[:512])
                self._answers[said] = answer
                while len(self._answers) > ANSWERS_KEPT:
                    self._answers.popitem(last=False)
                self._waiting.discard(said)
                if why is None:
                    self.counters.commands_accepted += 1
                else:
                    self.counters.commands_refused += 1
                what = f"{cmd.action}{' ' + cmd.spare if cmd.spare else ''}"
                if why is None:
                    log.warning("%s: %s from %s: taken", uav, what, cmd.sender)
                else:
                    log.warning("%s: %s from %s: refused: %s", uav, what, cmd.sender, why)
        self._reply(uav, wire.encode(answer))
