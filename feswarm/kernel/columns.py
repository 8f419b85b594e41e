"""``timeseries.csv``'s columns: one spec per kind of run (``formation_columns``,
``coverage_columns``), used by the monitor's writer and by every reader, which reads the
columns by name (a file whose header is not the spec's is refused)."""

from __future__ import annotations

import csv
from collections.abc import Iterable, Sequence
from pathlib import Path

import msgspec
import numpy as np
from numpy.typing import NDArray

from feswarm.kernel.summary import SchemaError


class Column(msgspec.Struct, frozen=True):
    """One CSV column: its name (unit last) and the format spec of its values."""

    name: str
    #: "d": an integer; ".6f": positions and times to the micrometre and microsecond; ".6e":
    #: errors to 7 significant digits (a log-scale figure read from the file resolves an
    #: error of 1e-9 m); ".8g": the cost
    fmt: str


class ColumnSpec(msgspec.Struct, frozen=True):
    columns: tuple[Column, ...]

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.columns]

    def format_row(self, values: Sequence[float]) -> list[str]:
        return [format(int(v) if c.fmt == "d" else v, c.fmt)
                for c, v in zip(self.columns, values, strict=True)]

    def write(self, path: Path, rows: Iterable[Sequence[float]]) -> None:
        # csv's default "\r\n" line ends: files stay byte-identical to earlier runs.
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.names)
            for row in rows:
                w.writerow(self.format_row(row))

    def read(self, path: Path, names: Sequence[str] | None = None
             ) -> dict[str, NDArray[np.float64]]:
        """The columns ``names`` (default: all) of a CSV written by this spec, by name; the
        header must be this spec's."""
        with open(path, newline="") as fh:
            header = next(csv.reader(fh))
        if header != self.names:
            extra = sorted(set(header) - set(self.names))
            missing = sorted(set(self.names) - set(header))
            raise SchemaError(f"{path}: columns differ from the spec (extra {extra}, missing "
                              f"{missing})")
        wanted = list(names) if names is not None else self.names
        idx = [self.names.index(n) for n in wanted]
        data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=idx, ndmin=2)
        return {n: data[:, k] for k, n in enumerate(wanted)}


AXES = "xyz"
TICK, TIME = Column("tick", "d"), Column("t_s", ".6f")


def pos_column(uav: str, axis: str) -> str:
    return f"{uav}_{axis}_m"


def opt_column(follower: str, axis: str) -> str:
    return f"{follower}_opt_{axis}_m"


def truth_column(uav: str, axis: str) -> str:
    return f"{uav}_truth_{axis}_m"


def error_column(uav: str) -> str:
    return f"{uav}_error_m"


def gap_column(uav: str) -> str:
    return f"{uav}_centroid_gap_m"


def _m(names: Iterable[str]) -> list[Column]:
    return [Column(n, ".6f") for n in names]


def _e(names: Iterable[str]) -> list[Column]:
    return [Column(n, ".6e") for n in names]


def formation_columns(ids: Sequence[str], followers: Sequence[str]) -> ColumnSpec:
    """Per recorded tick: every vehicle's position y, each follower's optimum h (4.6) and
    tracking error ||y_i - h_i||."""
    return ColumnSpec((TICK, TIME, *_m(pos_column(v, a) for v in ids for a in AXES),
                       *_m(opt_column(f, a) for f in followers for a in AXES),
                       *_e(error_column(f) for f in followers)))


def coverage_columns(ids: Sequence[str], dims: int) -> ColumnSpec:
    """Per evaluated sample: positions, the Lloyd truth h (Sec. 5.4, its ``dims`` axes),
    each agent's error and centroid gap, and the cost H (4.7)."""
    return ColumnSpec((TICK, TIME, *_m(pos_column(v, a) for v in ids for a in AXES),
                       *_m(truth_column(v, a) for v in ids for a in AXES[:dims]),
                       *_e(error_column(v) for v in ids),
                       *_e(gap_column(v) for v in ids), Column("cost", ".8g")))
