"""An agent's status (``wire.Status`` on its own key): its state, its one counter Struct
(``agent_counters``) and its rejections by kind (``rejects``); the old flat ``counters``
stay empty (feswarm.kernel.counters). The message counts are the counters' own
fields, a tick's share each the count over ``steps``: what grows with the neighbours, not
with the swarm."""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import zenoh

from feswarm.kernel import wire
from feswarm.kernel.counters import AgentCounters
from feswarm.kernel.procargs import cpu_ms, peak_rss_kb

State = Literal["starting", "running", "done"]


class AgentStatus:
    """Sends the agent's status on ``publisher``; ``others_in`` counts the messages of no
    kind of their own (run states, liveliness changes) as their receivers keep them."""

    def __init__(self, publisher: zenoh.Publisher, me: str, digest: str,
                 rejects: wire.Rejects, counters: AgentCounters,
                 others_in: Callable[[], int],
                 token_conflicts: Callable[[], int] = lambda: 0) -> None:
        """``token_conflicts``: the tokens of a second session for an id held, as the
        liveliness watches count them (feswarm.kernel.inbox.Members)."""
        self.publisher, self.me, self.digest = publisher, me, digest
        self.rejects, self.counters, self.others_in = rejects, counters, others_in
        self.token_conflicts = token_conflicts
        self.seq = 0
        self.loop_cpu0: int | None = None  # cpu_ms at the first own pose

    def loop_started(self) -> None:
        """The first own pose: the start-up is over (``loop_cpu_ms`` counts from here)."""
        if self.loop_cpu0 is None:
            self.loop_cpu0 = cpu_ms()

    def publish(self, state: State, t: float, note: str = "") -> None:
        c, cpu = self.counters, cpu_ms()
        c.cpu_ms, c.rss_peak_kb = cpu, peak_rss_kb()
        c.loop_cpu_ms = 0 if self.loop_cpu0 is None else cpu - self.loop_cpu0
        c.statuses_out = self.seq + 1  # this one included
        c.others_in = self.others_in()
        c.token_conflicts = self.token_conflicts()
        c.msgs_in = c.poses_in + c.densities_in + c.others_in
        c.msgs_out = c.setpoints_out + c.statuses_out + c.queries_out
        self.publisher.put(wire.encode(wire.Status(
            sender=self.me, seq=self.seq, t=t, role="agent", state=state,
            rejected=self.rejects.total, agent_counters=c, rejects=dict(self.rejects.by_kind),
            note=note, digest=self.digest, host=wire.HOST)))
        self.seq += 1
