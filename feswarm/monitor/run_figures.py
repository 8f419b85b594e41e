"""A run's figures in its folder: trajectories and tracking error (formation, Fig. 5.5
style), tracking error, cost and cells (coverage). Its own module because matplotlib is
most of a monitor's start-up CPU: ``feswarm run --no-plots`` (the suite's runs, a sweep)
never imports it."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from feswarm.kernel.scenario import Scenario
from feswarm.monitor.coverage_plots import plot_cells, plot_cost
from feswarm.monitor.plots import plot_tracking_error, plot_trajectories


def write_formation_figures(sc: Scenario, out: Path, t: np.ndarray, y: np.ndarray,
                            h_last: np.ndarray, err: np.ndarray) -> None:
    plot_trajectories(sc, y, h_last, out / "trajectories.png")
    plot_tracking_error(sc, t, err, out / "tracking_error.png")


def write_coverage_figures(sc: Scenario, out: Path, series: Mapping[str, np.ndarray],
                           t: np.ndarray, y: np.ndarray, alive: np.ndarray) -> None:
    plot_tracking_error(sc, series["t"], series["error"], out / "tracking_error.png",
                        truth="ten Lloyd updates of the outputs", stop="demand stops")
    plot_cost(sc, series["t"], series["cost"], out / "cost.png")
    picks = sorted({0, int(np.searchsorted(t, sc.t_max_s / 2)),
                    int(np.searchsorted(t, sc.t_max_s)), len(t) - 1} & set(range(len(t))))
    plot_cells(sc, t, y, alive, picks, out / "cells.png")
