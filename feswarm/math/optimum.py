"""The optimal formation h(u_bar, w): the closed-form solution of the GE (4.6).

Used by the monitor only, for evaluation (Sec. 5.2); the agents never see it.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
from numpy.typing import NDArray


def optimal_formation(l_ii: NDArray[Any], l_mi: NDArray[Any], w: NDArray[Any]) -> NDArray[Any]:
    r"""Followers' optimal positions for master positions ``w``.

    .. math:: \bar z = -(L^{II} \otimes I_3)^{-1} (L^{MI} \otimes I_3)\, w   \qquad (4.6)

    The normal cone term of (4.6) vanishes: -(L^II)^{-1} L^MI is a non-negative matrix with
    unit row sums (L^II is a non-singular M-matrix and each row of L sums to zero), so every
    follower's optimum is a convex combination of master positions and lies in the convex
    flying region whenever the masters do.

    Parameters
    ----------
    l_ii : (N, N) ndarray   Follower-follower block of the binary Laplacian.
    l_mi : (N, M) ndarray   Follower-master block.
    w : (M, 3) or (T, M, 3) ndarray   Measured master positions [m], optionally over T samples.

    Returns
    -------
    (N, 3) or (T, N, 3) ndarray   Optimal follower positions [m].
    """
    w = np.asarray(w, dtype=float)
    gain = -np.linalg.solve(l_ii, l_mi)  # (N, M), rows are convex weights
    return cast(NDArray[Any], np.einsum("nm,...md->...nd", gain, w))
