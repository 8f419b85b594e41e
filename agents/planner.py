"""What an agent plans with: the ``Planner`` protocol (formation: agents/formation_planner.py,
coverage: agents/coverage_planner.py).

A planner takes the own pose (its own-pose key and ``take``: formation reads the vehicle's
pose, coverage the tick marker after its tiles), gathers its inputs for that tick (the Zenoh
side, paced by the agent's pace: agents/pace.py), and computes a pure target (Algorithm 1 or
one Lloyd step). The agent's shell (agents/process.py) runs it once per own pose or period.
"""

from __future__ import annotations

from typing import Protocol

import zenoh
from feswarm.agents.poses import OwnPose

from feswarm.kernel import wire
from feswarm.kernel.inbox import Members


class Planner(Protocol):
    #: The key the own pose comes on (read by the shell's thread through a channel).
    own_key: str
    #: Liveliness the planner watches on its own (counted in ``others_in``).
    watches: tuple[Members, ...]

    def take(self, sample: zenoh.Sample) -> OwnPose:
        """One sample on ``own_key``: the own pose to plan on, or a tick sent again."""
        ...

    def conflicted(self, tick: int) -> bool:
        """Whether an input of ``tick`` (a pose, own or another's) came twice with different
        contents, or did so a few ticks before: the step is then not taken (agents/poses.py,
        ``Conflicts``)."""
        ...

    def step(self, own: wire.Pose) -> tuple[float, ...] | None:
        """Gather this tick's inputs and compute the target; None: nothing to plan on."""
        ...

    def take_report(self) -> str:
        """Something the monitor should hear about now, in a status note ("" if nothing)."""
        ...

    def interrupt(self) -> None:
        """End a blocking wait for inputs (the run is over)."""
        ...

    def close(self) -> None: ...
