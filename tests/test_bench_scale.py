"""Smoke test of the scale benchmark: ``bench/bench_scale.py --quick`` at the smallest formation
chain, one lockstep run beside the messaging floor, prints a table with one row per run and
positive costs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.multiprocess


def table_rows(md: str) -> list[list[str]]:
    """The body rows of a markdown table, as lists of cell texts."""
    lines = [ln for ln in md.splitlines() if ln.startswith("|")]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[2:]]


def test_quick_scale_bench_has_a_row_per_run_and_positive_costs(tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "bench/bench_scale.py", "--quick", "--kinds",
                          "formation", "--clock", "lockstep", "--out", str(tmp_path)],
                         cwd=ROOT, capture_output=True, text=True, timeout=280)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    rows = table_rows((tmp_path / "scale.md").read_text())
    assert [r[:3] for r in rows] == [["formation", "5", "lockstep"]]
    assert (tmp_path / "scale.md").read_text() in res.stdout + "\n"
    tick, floor_tick = rows[0][4].replace("(", "").replace(")", "").split()
    cpu, floor_cpu = rows[0][5].replace("(", "").replace(")", "").split()
    for cell in (tick, floor_tick, cpu, floor_cpu, rows[0][6], rows[0][7]):
        assert float(cell) > 0
    data = json.loads((tmp_path / "scale.json").read_text())
    (row,) = data["rows"]
    assert row["ok"] and row["agents_short"] == 0 and row["step_timeouts"] == 0
    assert row["ticks"] == 100 and row["final_error_m"] > 0 and row["spacing_m"] > 0
    assert set(data["floors"]) == {"5"}
    assert (tmp_path / "scale.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
