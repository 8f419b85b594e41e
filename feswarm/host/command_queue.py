"""The bounded intake of one host's per-vehicle commands, without threads, clocks or Zenoh
(feswarm.host.commands is the shell around it).

Whoever sends commands, and however many, a host spends a bounded effort on them: at most
``per_sender`` commands wait per (vehicle, claimed sender) and ``most`` in all; what does
not fit is dropped and counted (the tool says its command again until answered, so a
dropped command is a late one, not a lost one, once the flood stops). A tick takes at most
a bounded number, one sender after the other (round robin), so that one sender's flood does
not starve another's command. A command said again (the same vehicle, sender, seq, action
and spare) is counted as a repeat; one already answered is answered again, once however
often it was said since.

The sender is the payload's claim: on an open router anyone may claim any name (the
operator's too), so the bound per sender only keeps honest senders apart; under
authentication only the operator may put a command at all (deploy/zenoh/secure), and the
total bound is what limits a flood from the operator's own credentials.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from collections.abc import Callable
from enum import Enum

from feswarm.kernel import wire

#: A command as said: (vehicle, sender, seq, action, spare).
Said = tuple[str, str, int, str, str]


def said_of(uav: str, cmd: wire.Command) -> Said:
    return (uav, cmd.sender, cmd.seq, cmd.action, cmd.spare)


class Offer(Enum):
    """What became of one saying of a command."""

    QUEUED = "queued"  # new: waits to be judged
    REPEAT = "repeat"  # said again: waits already, or answered (then answered again)
    DROPPED = "dropped"  # new, but its sender's queue or the whole queue is full


class CommandQueue:
    """The commands waiting to be judged, and the answers kept for the sayings again.

    ``per_sender``: commands waiting per (vehicle, claimed sender); ``most``: waiting in
    all; ``kept``: answers kept (the oldest forgotten first: a command said again after
    that is a new one)."""

    def __init__(self, *, per_sender: int, most: int, kept: int) -> None:
        if not 1 <= per_sender <= most:
            raise ValueError(f"per_sender: {per_sender} is not in [1, most={most}]")
        self.per_sender, self.most, self.kept = per_sender, most, kept
        self._pending: OrderedDict[tuple[str, str], deque[wire.Command]] = OrderedDict()
        self._waiting: set[Said] = set()  # queued or taken, not answered yet
        self._answers: OrderedDict[Said, wire.CommandReply] = OrderedDict()
        self._again: OrderedDict[Said, tuple[str, wire.CommandReply]] = OrderedDict()
        self.queued = 0  # waiting in the queue now (taken ones are not)

    def offer(self, uav: str, cmd: wire.Command) -> Offer:
        said = said_of(uav, cmd)
        answer = self._answers.get(said)
        if answer is not None:
            self._again[said] = (uav, answer)  # one answer again, however many sayings
            return Offer.REPEAT
        if said in self._waiting:
            return Offer.REPEAT  # its answer comes when it is judged
        key = (uav, cmd.sender)
        q = self._pending.get(key)
        if self.queued >= self.most or (q is not None and len(q) >= self.per_sender):
            return Offer.DROPPED
        if q is None:
            q = self._pending[key] = deque()
        q.append(cmd)
        self._waiting.add(said)
        self.queued += 1
        return Offer.QUEUED

    def take(self, limit: int) -> list[tuple[str, wire.Command]]:
        """At most ``limit`` waiting commands, one per (vehicle, sender) in turn, oldest
        first within each; each must be ``answered``."""
        out: list[tuple[str, wire.Command]] = []
        while len(out) < limit and self._pending:
            key, q = next(iter(self._pending.items()))
            out.append((key[0], q.popleft()))
            if q:
                self._pending.move_to_end(key)  # the next sender's turn
            else:
                del self._pending[key]
        self.queued -= len(out)
        return out

    def answered(self, uav: str, cmd: wire.Command,
                 make: Callable[[], wire.CommandReply]) -> tuple[wire.CommandReply, bool]:
        """The answer to ``cmd`` (``make``'s, unless it has one already) and whether it is
        new. A new one is kept for the sayings again."""
        said = said_of(uav, cmd)
        answer = self._answers.get(said)
        if answer is not None:
            return answer, False
        answer = self._answers[said] = make()
        while len(self._answers) > self.kept:
            self._answers.popitem(last=False)
        self._waiting.discard(said)
        self._again.pop(said, None)  # this answer is said now
        return answer, True

    def again(self, limit: int) -> list[tuple[str, wire.CommandReply]]:
        """At most ``limit`` answers to say again (commands said again after their
        answer), oldest first."""
        out: list[tuple[str, wire.CommandReply]] = []
        while self._again and len(out) < limit:
            out.append(self._again.popitem(last=False)[1])
        return out

    def busy(self) -> bool:
        """Whether anything waits: a command to judge or an answer to say again."""
        return bool(self._pending or self._again)


class Tally:
    """One log line per kind per ``every_s`` at most: the first of a kind is logged at once;
    the others within ``every_s`` are counted, and said with their count by the next one
    logged or by ``flush``. ``clock``: seconds, monotonic. A kind is a tuple of words from
    the caller's bounded set (a vehicle, an action, an outcome: never a sender's free
    text); a line is formatted only when it is logged (``fmt % args``): a flood's lines
    that are only counted cost a lookup each."""

    def __init__(self, say: Callable[[str], None], every_s: float,
                 clock: Callable[[], float]) -> None:
        self._say, self.every_s, self._clock = say, every_s, clock
        self._last: dict[tuple[str, ...], float] = {}  # kind -> when it was last logged
        self._quiet: dict[tuple[str, ...], int] = {}  # kind -> counted since, not logged

    def note(self, kind: tuple[str, ...], fmt: str, *args: object) -> None:
        now = self._clock()
        last = self._last.get(kind)
        if last is not None and now - last < self.every_s:
            self._quiet[kind] = self._quiet.get(kind, 0) + 1
            return
        self._last[kind] = now
        line = fmt % args
        more = self._quiet.pop(kind, 0)
        if more and last is not None:
            line = f"{line} (and {more} more {' '.join(kind)} in the last {now - last:.0f} s)"
        self._say(line)

    def flush(self, *, due_only: bool = False) -> None:
        """Say the counts not said yet (``due_only``: those whose interval is over)."""
        now = self._clock()
        for kind in list(self._quiet):
            last = self._last[kind]
            if not due_only or now - last >= self.every_s:
                self._say(f"{self._quiet.pop(kind)} more {' '.join(kind)} in the last "
                          f"{now - last:.0f} s")
                self._last[kind] = now
