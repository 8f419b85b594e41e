"""The record as it grows (issue 12, row 14). The monitor wrote everything at the end, so a
monitor killed mid-run (SIGKILL, the out-of-memory killer, a laptop's lid) left nothing.
Now, every CHECKPOINT_S of wall clock, it appends the poses it holds for good to
``poses.csv`` and rewrites ``summary.json`` with what is known so far: not evaluated,
``interrupted`` (the end has not been seen), the samples, safety events, reports and
statuses until then. A killed monitor loses at most the last CHECKPOINT_S. The end writes
the evaluated summary over it; ``poses.csv`` stays, the raw record in arrival order.

A pose is held for good once its tick is below every tick that a later frame could still
undo (feswarm.kernel.order: at most KEEP ticks behind the newest), so that a frame that
lied about its tick never reaches the file."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from pathlib import Path

#: Wall-clock seconds between two checkpoints: what a killed monitor loses at most.
CHECKPOINT_S = 2.0
POSES_HEADER = "tick,t_s,uav,x_m,y_m,z_m\n"

#: (tick, uav, t, pos) of one recorded pose, as feswarm.monitor.recorder.Sample.
Row = tuple[int, str, float, tuple[float, float, float]]


def pose_lines(rows: Iterable[Row]) -> str:
    return "".join(f"{k},{t!r},{uav},{p[0]!r},{p[1]!r},{p[2]!r}\n" for k, uav, t, p in rows)


class Checkpoint:
    """``poses.csv`` in ``out``, appended to; ``due()`` every CHECKPOINT_S."""

    def __init__(self, out: Path, write_summary: Callable[[], None]) -> None:
        out.mkdir(parents=True, exist_ok=True)
        self.path = out / "poses.csv"
        self.path.write_text(POSES_HEADER)
        self.write_summary = write_summary
        self.rows = 0
        self.at = time.monotonic()

    def due(self) -> bool:
        return time.monotonic() - self.at >= CHECKPOINT_S

    def append(self, rows: list[Row]) -> None:
        if rows:
            with self.path.open("a") as f:
                f.write(pose_lines(rows))
            self.rows += len(rows)

    def save(self, rows: list[Row]) -> None:
        """The poses held for good since the last one, then the summary so far."""
        self.append(rows)
        self.write_summary()
        self.at = time.monotonic()
