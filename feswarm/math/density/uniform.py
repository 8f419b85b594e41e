"""The constant part of the density over a cell, exactly: the volume and polynomial moments
of the simplex fan of the cell."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray


def uniform_moments(simplices: NDArray[Any]) -> tuple[float, NDArray[Any], NDArray[Any]]:
    """Volume, first and second moment of the union of simplices (S, d+1, d), exactly:
    int_T x x^T = vol / ((d+1)(d+2)) (sum_k v_k v_k^T + (sum_k v_k)(sum_k v_k)^T)."""
    d = simplices.shape[-1]
    vol = np.abs(np.linalg.det(simplices[:, 1:] - simplices[:, :1])) / (2.0 if d == 2 else 6.0)
    vsum = simplices.sum(axis=1)  # (S, d)
    outer = (np.einsum("ski,skj->sij", simplices, simplices)
             + np.einsum("si,sj->sij", vsum, vsum))
    return (float(vol.sum()), vol @ vsum / (d + 1),
            np.einsum("s,sij->ij", vol, outer) / ((d + 1) * (d + 2)))
