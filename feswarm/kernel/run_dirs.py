"""Run folders: each run writes into a folder of its own, ``<base>/<UTC timestamp>[-n]``,
and ``<base>/latest`` names the newest."""

from __future__ import annotations

import datetime
import os
from pathlib import Path

LATEST = "latest"


def new_run_dir(base: Path, now: datetime.datetime | None = None) -> Path:
    """A new folder ``base/<UTC timestamp>[-n]`` of its own (``-2``, ``-3``, ... when two runs
    start within one second), and ``base/latest`` pointing at it."""
    now = now or datetime.datetime.now(datetime.UTC)
    stamp = now.strftime("%Y%m%dT%H%M%SZ")
    base.mkdir(parents=True, exist_ok=True)
    n = 1
    while True:
        run = base / (stamp if n == 1 else f"{stamp}-{n}")
        try:
            run.mkdir()  # atomic: two runs never get one folder
            break
        except FileExistsError:
            n += 1
    link = base / LATEST
    tmp = base / f".{LATEST}.{os.getpid()}"
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(run.name)  # relative: the results folder may move
    os.replace(tmp, link)
    return run
