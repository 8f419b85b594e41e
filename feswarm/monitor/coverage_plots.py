"""Coverage figures: tracking error (Fig. 5.5 style, via feswarm.monitor.plots), the coverage cost
H over time, and snapshots of the Voronoi cells over the demand density (2D; a top and a
side view for 3D)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display on the machines this runs on
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import scipy.spatial  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from feswarm.kernel.demand import density_at  # noqa: E402
from feswarm.kernel.scenario import Scenario  # noqa: E402
from feswarm.monitor.coverage_eval import cells, coverage_space  # noqa: E402


def plot_cost(sc: Scenario, t: NDArray, cost: NDArray, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, cost, lw=1.5)
    ax.axvline(sc.t_max_s, color="k", ls="--", lw=1, label="$t_{max}$ (demand stops)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("coverage cost H(y) (4.7) [m^2]")
    ax.set_title(f"{sc.name}: coverage cost")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _outline(ax, pts: NDArray, **kw) -> None:
    hull = scipy.spatial.ConvexHull(pts)
    loop = pts[np.append(hull.vertices, hull.vertices[0])]
    ax.plot(loop[:, 0], loop[:, 1], **kw)


def section(vertices: NDArray, axis: int, at: float) -> NDArray | None:
    """The section of the convex cell with these vertices (V, 3) by the plane
    x_axis = ``at``, as 3D points (None when the plane misses the cell). The section's
    corners are where the cell's edges cross the plane, and every segment between two
    vertices crosses it inside the section (the cell is convex): their hull is the
    section."""
    side = vertices[:, axis] - at
    i, j = np.nonzero((side[:, None] < 0) & (side[None, :] > 0))
    if len(i) == 0:
        return None
    s = side[i] / (side[i] - side[j])
    pts = vertices[i] + s[:, None] * (vertices[j] - vertices[i])
    on = vertices[side == 0]
    return np.vstack([pts, on])


def _density_image(ax, rho, lo, hi, axes: tuple[int, int], fixed: tuple[int, float] | None):
    """The density over the two ``axes``: in 2D rho itself; in 3D on the plane where the
    coordinate ``fixed`` = (axis, value) is held, the plane the cells are cut by."""
    a, b = axes
    gx, gy = np.meshgrid(np.linspace(lo[a], hi[a], 120), np.linspace(lo[b], hi[b], 120))
    if fixed is None:
        q = np.stack([gx, gy], axis=-1)
    else:
        q = np.empty(gx.shape + (3,))
        q[..., a], q[..., b], q[..., fixed[0]] = gx, gy, fixed[1]
    return ax.contourf(gx, gy, rho.pdf(q), levels=14, cmap="Blues")


def plot_cells(sc: Scenario, t: NDArray, y: NDArray, alive: NDArray, picks: list[int],
               path: Path) -> None:
    """Cells at the samples ``picks`` of (t, y (T, N, 3)) of the agents ``alive`` (T, N) then
    (a lost one's vehicle is a grey cross), each labelled with its agent, over the demand
    density with its colour bar: one column per snapshot. In 3D, two rows: the cells' sections
    by the horizontal plane through the agents' median height (top view) and by the vertical
    plane through their median y (side view), with the density on that plane; agents are
    drawn where they are, on or off the plane."""
    d = sc.coverage.dims
    lo, hi = coverage_space(sc)
    views = [((0, 1), None)] if d == 2 else [((0, 1), 2), ((0, 2), 1)]
    fig, axes = plt.subplots(len(views), len(picks), figsize=(4.0 * len(picks),
                                                              3.6 * len(views)),
                             squeeze=False)
    ids = np.array(sc.ids)
    for col, k in enumerate(picks):
        yk = y[k][alive[k], :d]
        names = ids[alive[k]]
        lost = y[k][~alive[k], :d]
        rho = density_at(sc.density, float(t[k]), d)
        cell_list = cells(yk, lo, hi)
        for row, ((a, b), cut) in enumerate(views):
            ax = axes[row][col]
            fixed = None if cut is None else (cut, float(np.median(yk[:, cut])))
            image = _density_image(ax, rho, lo, hi, (a, b), fixed)
            for cell in cell_list:
                pts = cell if fixed is None else section(cell, *fixed)
                if pts is not None and len(pts) >= 3:
                    _outline(ax, pts[:, [a, b]], color="k", lw=0.8)
            ax.scatter(yk[:, a], yk[:, b], color="r", s=18, zorder=3,
                       label="agent" if col == 0 and row == 0 else None)
            for name, p in zip(names, yk):
                ax.annotate(name, (p[a], p[b]), xytext=(3, 3), textcoords="offset points",
                            fontsize=7, zorder=4)
            if len(lost):
                ax.scatter(lost[:, a], lost[:, b], color="0.5", marker="x", s=30, zorder=3,
                           label="lost agent's vehicle")
            ax.set_xlim(lo[a], hi[a])
            ax.set_ylim(lo[b], hi[b])
            ax.set_aspect("equal")
            ax.set_xlabel("xyz"[a] + " [m]")
            ax.set_ylabel("xyz"[b] + " [m]")
            title = f"t = {t[k]:.1f} s"
            if fixed is not None:
                title += f", {'xyz'[fixed[0]]} = {fixed[1]:.2f} m"
            ax.set_title(title, fontsize=9)
            unit = "1/m^2" if d == 2 else "1/m^3"
            fig.colorbar(image, ax=ax, shrink=0.8, label=f"demand rho [{unit}]")
    axes[0][0].legend(fontsize=7, loc="lower left")
    view = "cells" if d == 2 else "cells, cut by a horizontal and a vertical plane,"
    fig.suptitle(f"{sc.name}: Voronoi {view} over the demand", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
