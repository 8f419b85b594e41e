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

from feswarm.monitor.coverage_eval import cells, coverage_space  # noqa: E402
from feswarm.kernel.demand import density_at  # noqa: E402
from feswarm.math.density import GaussianMixture  # noqa: E402
from feswarm.kernel.scenario import Scenario  # noqa: E402


def plot_cost(sc: Scenario, t: NDArray, cost: NDArray, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, cost, lw=1.5)
    ax.axvline(sc.t_max_s, color="k", ls="--", lw=1, label="$t_{max}$ (demand stops)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("H(y) (4.7)")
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


def _density_image(ax, rho, lo, hi, axes: tuple[int, int]) -> None:
    """The density's marginal on the two ``axes`` (Gaussian marginals are exact)."""
    sel = list(axes)
    marg = GaussianMixture(rho.weights, rho.means[:, sel], rho.covs[:, sel][:, :, sel],
                           rho.uniform)
    gx, gy = np.meshgrid(np.linspace(lo[sel[0]], hi[sel[0]], 120),
                         np.linspace(lo[sel[1]], hi[sel[1]], 120))
    ax.contourf(gx, gy, marg.pdf(np.stack([gx, gy], axis=-1)), levels=14, cmap="Blues")


def plot_cells(sc: Scenario, t: NDArray, y: NDArray, alive: NDArray, picks: list[int],
               path: Path) -> None:
    """Cells at the samples ``picks`` of (t, y (T, N, 3)) of the agents ``alive`` (T, N) then
    (a lost one's vehicle is a grey cross): one column per snapshot; one row in 2D, two (top
    view x-y, side view x-z) in 3D."""
    d = sc.coverage.dims
    lo, hi = coverage_space(sc)
    views = [(0, 1)] if d == 2 else [(0, 1), (0, 2)]
    fig, axes = plt.subplots(len(views), len(picks), figsize=(3.6 * len(picks),
                                                              3.4 * len(views)),
                             squeeze=False)
    for col, k in enumerate(picks):
        yk = y[k][alive[k], :d]
        lost = y[k][~alive[k], :d]
        rho = density_at(sc.density, float(t[k]), d)
        for row, (a, b) in enumerate(views):
            ax = axes[row][col]
            _density_image(ax, rho, lo, hi, (a, b))
            for cell in cells(yk, lo, hi):
                _outline(ax, cell[:, [a, b]], color="k", lw=0.8)
            ax.scatter(yk[:, a], yk[:, b], color="r", s=18, zorder=3)
            if len(lost):
                ax.scatter(lost[:, a], lost[:, b], color="0.5", marker="x", s=30, zorder=3)
            ax.set_xlim(lo[a], hi[a])
            ax.set_ylim(lo[b], hi[b])
            ax.set_aspect("equal")
            ax.set_xlabel("xyz"[a] + " [m]")
            ax.set_ylabel("xyz"[b] + " [m]")
            if row == 0:
                ax.set_title(f"t = {t[k]:.1f} s")
    view = "cells" if d == 2 else "cells, top (x-y) and side (x-z) views"
    fig.suptitle(f"{sc.name}: Voronoi {view} over the demand density")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
