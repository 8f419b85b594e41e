"""The flying region FR: an axis-aligned box, the action set U_i of every UAV (Sec. 2, 4.1)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Floats = NDArray[np.float64]


class Box:
    """Closed box ``{p : lo <= p <= hi}`` [m, world frame]. Immutable."""

    __slots__ = ("lo", "hi")
    lo: Floats
    hi: Floats

    def __init__(self, lo: ArrayLike, hi: ArrayLike) -> None:
        a = np.array(lo, dtype=np.float64)
        b = np.array(hi, dtype=np.float64)
        if a.shape != (3,) or b.shape != (3,):
            raise ValueError(f"box corners must be 3-vectors, found {a.shape} and {b.shape}")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(a < b)):
            raise ValueError(f"box needs finite lo < hi on every axis, found lo={a}, hi={b}")
        a.setflags(write=False)
        b.setflags(write=False)
        object.__setattr__(self, "lo", a)
        object.__setattr__(self, "hi", b)

    def __setattr__(self, name: str, value: object) -> None:  # pragma: no cover - immutable
        raise AttributeError("Box is immutable")

    def __repr__(self) -> str:
        return f"Box(lo={self.lo.tolist()}, hi={self.hi.tolist()})"

    def contains(self, p: ArrayLike, *, tol: float = 0.0) -> NDArray[np.bool_]:
        """Whether each point of ``p`` (…, 3) lies in the box, up to ``tol``."""
        q = np.asarray(p, dtype=np.float64)
        inside: NDArray[np.bool_] = np.all((q >= self.lo - tol) & (q <= self.hi + tol), axis=-1)
        return inside

    def clamp(self, p: ArrayLike) -> Floats:
        """Orthogonal projection onto the box, Pi_FR; NaN is mapped to the box centre."""
        q = np.asarray(p, dtype=np.float64)
        q = np.where(np.isnan(q), (self.lo + self.hi) / 2, q)
        return np.clip(q, self.lo, self.hi)

    def shrunk(self, margin: float) -> Box:
        """The box minus ``margin`` on every face (a safety margin)."""
        if margin < 0 or np.any(2 * margin >= self.hi - self.lo):
            raise ValueError(f"margin {margin} m does not leave a box inside {self}")
        return Box(self.lo + margin, self.hi - margin)
