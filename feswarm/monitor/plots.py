"""Figures in the style of the thesis' Figs. 5.2 and 5.3 (trajectories in space and over
time, masters in grey) and 5.4 (tracking error per follower over time, t_max marked); every
axis with its unit, every mark in the legend, log axes down to the smallest error drawn."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display on the machines this runs on
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from feswarm.kernel.scenario import Scenario  # noqa: E402

#: The masters in two greys and line styles, so that they can be told apart (Fig. 5.2 draws
#: them in grey).
MASTER_STYLES = (dict(color="0.35", ls="-"), dict(color="0.6", ls="--"))


def log_floor(errors) -> float:
    """The bottom of a log-scale error axis: half the smallest positive error drawn, not a
    fixed clip, so that an error that ends near 1e-9 m shows as such."""
    positive = [float(e[e > 0].min()) for e in errors if np.any(e > 0)]
    return max(min(positive, default=1e-12) / 2, 1e-15)


def plot_trajectories(sc: Scenario, y: NDArray, h_final: NDArray, path: Path) -> None:
    """3D trajectories (Figs. 5.2a, 5.3a): masters grey, followers coloured, every start a
    dot and the optimum at the end a cross."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    m = 0
    for k, v in enumerate(sc.vehicles):
        tr = y[:, k]
        if v.role == "master":
            ax.plot(*tr.T, lw=2, label=f"{v.id} (master)", **MASTER_STYLES[m % 2])
            m += 1
        else:
            ax.plot(*tr.T, lw=1.5, label=f"{v.id} (follower)")
    starts = y[0]
    ax.scatter(*starts.T, marker="o", s=15, color="k", label="start")
    ax.scatter(*h_final.T, marker="x", s=60, color="r", label="optimum (4.6) at the end")
    ax.set_xlim(sc.region.lo[0], sc.region.hi[0])
    ax.set_ylim(sc.region.lo[1], sc.region.hi[1])
    ax.set_zlim(sc.region.lo[2], sc.region.hi[2])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(f"{sc.name}: trajectories in the flying region "
                 f"({sc.controller_label.upper()})")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_positions(sc: Scenario, t: NDArray, y: NDArray, h: NDArray, path: Path) -> None:
    """The state trajectories over time (Figs. 5.2b, 5.3b): x, y and z of every vehicle,
    masters grey, each follower's optimum (4.6) dotted in its colour, t_max marked."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for a, ax in enumerate(axes):
        m = f = 0
        for k, v in enumerate(sc.vehicles):
            if v.role == "master":
                ax.plot(t, y[:, k, a], lw=2, label=f"{v.id} (master)", **MASTER_STYLES[m % 2])
                m += 1
            else:
                c = colours[f % len(colours)]
                ax.plot(t, y[:, k, a], lw=1.3, color=c, label=f"{v.id} (follower)")
                ax.plot(t, h[:, f, a], lw=1, ls=":", color=c,
                        label="its optimum (4.6)" if f == 0 else None)
                f += 1
        ax.axvline(sc.t_max_s, color="k", ls="--", lw=1,
                   label="$t_{max}$ (masters stop)" if a == 0 else None)
        ax.set_ylabel(f"{'xyz'[a]} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2, loc="upper right")
    axes[0].set_title(f"{sc.name}: positions over time ({sc.controller_label.upper()})")
    axes[-1].set_xlabel("t [s]")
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
            ax.plot(t, err[:, n], lw=1.2, label=f)
        ax.axvline(sc.t_max_s, color="k", ls="--", lw=1, label=f"$t_{{max}}$ ({stop})")
        ax.axhline(0.01, color="r", ls=":", lw=1, label="1 cm")
        ax.set_ylabel("tracking error [m]" + (", log scale" if log else ""))
        ax.grid(alpha=0.3, which="both" if log else "major")
    axes[1].set_yscale("log")
    axes[1].set_ylim(bottom=log_floor([err]))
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
    axes[1][0].set_ylim(bottom=log_floor([e for _, e in runs.values()]))
    axes[0][0].set_ylabel(r"$\|y_i - h(\bar u_i, w)\|$ [m]")
    axes[1][0].set_ylabel(r"$\|y_i - h(\bar u_i, w)\|$ [m], log scale")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"{sc.name}: tracking error to the optimal formation, by local controller")
    fig.tight_layout()
    return fig
