"""The flying region FR: an axis-aligned box, the action set U_i of every UAV (Sec. 2, 4.1)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


class Box:
    """Closed box ``{p : lo <= p <= hi}`` [m, world frame]. Immutable."""

    __slots__ = ("lo", "hi")

    def __init__(self, lo, hi) -> None:
        lo = np.array(lo, dtype=float)
        hi = np.array(hi, dtype=float)
        if lo.shape != (3,) or hi.shape != (3,):
            raise ValueError(f"box corners must be 3-vectors, found {lo.shape} and {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ValueError(f"box needs finite lo < hi on every axis, found lo={lo}, hi={hi}")
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    def __setattr__(self, name, value):  # pragma: no cover - immutability guard
        raise AttributeError("Box is immutable")

    def __repr__(self) -> str:
        return f"Box(lo={self.lo.tolist()}, hi={self.hi.tolist()})"

    def contains(self, p: NDArray, *, tol: float = 0.0) -> NDArray[np.bool_]:
        """Whether each point of ``p`` (…, 3) lies in the box, up to ``tol``."""
        p = np.asarray(p, dtype=float)
        return np.all((p >= self.lo - tol) & (p <= self.hi + tol), axis=-1)

    def clamp(self, p: NDArray) -> NDArray:
        """Orthogonal projection onto the box, Pi_FR; NaN is mapped to the box centre."""
        p = np.asarray(p, dtype=float)
        p = np.where(np.isnan(p), (self.lo + self.hi) / 2, p)
        return np.clip(p, self.lo, self.hi)

    def shrunk(self, margin: float) -> Box:
        """The box minus ``margin`` on every face (a safety margin)."""
        if margin < 0 or np.any(2 * margin >= self.hi - self.lo):
            raise ValueError(f"margin {margin} m does not leave a box inside {self}")
        return Box(self.lo + margin, self.hi - margin)
