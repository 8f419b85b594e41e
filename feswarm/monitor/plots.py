"""Figures in the style of the thesis' Figs. 5.2 (trajectories, masters in grey) and 5.4a
(tracking error per follower over time, t_max marked)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display on the machines this runs on
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from feswarm.kernel.scenario import Scenario  # noqa: E402


def plot_trajectories(sc: Scenario, y: NDArray, h_final: NDArray, path: Path) -> None:
    """3D trajectories: masters grey, followers coloured, final optimum as crosses."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    for k, v in enumerate(sc.vehicles):
        tr = y[:, k]
        if v.role == "master":
            ax.plot(*tr.T, color="0.6", lw=2, label=f"{v.id} (master)")
        else:
            ax.plot(*tr.T, lw=1.5, label=v.id)
        ax.scatter(*tr[0], marker="o", s=15, color="k")
    ax.scatter(*h_final.T, marker="x", s=60, color="r", label="optimum at the end")
    ax.set_xlim(sc.region.lo[0], sc.region.hi[0])
    ax.set_ylim(sc.region.lo[1], sc.region.hi[1])
    ax.set_zlim(sc.region.lo[2], sc.region.hi[2])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(f"{sc.name}: trajectories ({sc.controller_label.upper()})")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_tracking_error(sc: Scenario, t: NDArray, err: NDArray, path: Path, *,
                        truth: str = "the optimal formation (4.6)",
                        stop: str = "masters stop") -> None:
    """||y_i - h(u_bar_i, w)|| per follower over time, linear and log scale, t_max marked
    (Fig. 5.4a; Fig. 5.5 for coverage)."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for ax, log in zip(axes, (False, True)):
        for n, f in enumerate(sc.followers):
            ax.plot(t, np.maximum(err[:, n], 1e-6) if log else err[:, n], lw=1.2, label=f)
        ax.axvline(sc.t_max_s, color="k", ls="--", lw=1, label=f"$t_{{max}}$ ({stop})")
        ax.axhline(0.01, color="r", ls=":", lw=1, label="1 cm")
        ax.set_ylabel("tracking error [m]")
        if log:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"{sc.name}: tracking error to {truth}, "
                      f"{sc.controller_label.upper()}")
    axes[1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_comparison(sc: Scenario, runs: dict[str, tuple[NDArray, NDArray]], path: Path) -> None:
    """``comparison_figure`` saved to ``path``."""
    fig = comparison_figure(sc, runs)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def comparison_figure(sc: Scenario, runs: dict[str, tuple[NDArray, NDArray]]):
    """Fig. 5.4 style: tracking error per follower over time, one column per controller on a
    shared axis, t_max marked; the lower row is the same on a log scale, where a
    sub-millimetre difference between controllers (a limit cycle, a residual) shows."""
    fig, axes = plt.subplots(2, len(runs), figsize=(5.5 * len(runs), 7), sharey="row",
                             sharex=True, squeeze=False)
    for col, (name, (t, err)) in enumerate(runs.items()):
        for row in (0, 1):
            ax = axes[row][col]
            for n, f in enumerate(sc.followers):
                ax.plot(t, err[:, n], lw=1.2, label=f)
            ax.axvline(sc.t_max_s, color="k", ls="--", lw=1, label="$t_{max}$")
            ax.grid(alpha=0.3, which="both" if row else "major")
        axes[0][col].set_title(name.upper())
        axes[1][col].set_yscale("log")
        axes[1][col].set_xlabel("t [s]")
    floor = min((float(e[e > 0].min()) for _, e in runs.values() if np.any(e > 0)),
                default=1e-12)
    # The floor is the smallest error the runs reached, not a fixed clip: an exact solve
    # ends near 1e-9 m and must show as such.
    axes[1][0].set_ylim(bottom=max(floor / 2, 1e-15))
    axes[0][0].set_ylabel(r"$\|y_i - h(\bar u_i, w)\|$ [m]")
    axes[1][0].set_ylabel(r"$\|y_i - h(\bar u_i, w)\|$ [m], log scale")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"{sc.name}: tracking error to the optimal formation, by local controller")
    fig.tight_layout()
    return fig
