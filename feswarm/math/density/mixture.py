"""The demand density rho (Sec. 1.4.3): a Gaussian mixture plus a constant (the thesis'
N(mu(t), Sigma(t)) is one component), with its Cholesky factors cached per covariance; and
the record of its mass, first and second moment over a cell.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray


@lru_cache(maxsize=64)
def _cholesky_cached(key: bytes, shape: tuple[int, ...]
                     ) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any]]:
    covs = np.frombuffer(key, dtype=float).reshape(shape)
    chol = np.linalg.cholesky(covs)  # (K, d, d), S = L L^T
    inv = np.linalg.inv(chol)
    logdet = np.log(np.diagonal(chol, axis1=-2, axis2=-1)).sum(axis=-1)  # log det L
    for a in (chol, inv, logdet):
        a.setflags(write=False)
    return chol, inv, logdet


class GaussianMixture(NamedTuple):
    """rho(q) = sum_k w_k N(q; mean_k, cov_k) + uniform; shapes (K,), (K, d), (K, d, d).

    ``uniform`` is a constant density per unit volume [1/m^d] added everywhere (zero by
    default); the cell's integrals of it are its volume and polynomial moments.
    """

    weights: NDArray[Any]
    means: NDArray[Any]
    covs: NDArray[Any]
    uniform: float = 0.0

    @classmethod
    def single(cls, mean: ArrayLike, cov: ArrayLike, weight: float = 1.0, *,
               uniform: float = 0.0) -> GaussianMixture:
        mean = np.asarray(mean, dtype=float)
        return cls(np.array([weight], dtype=float), mean[None],
                   np.asarray(cov, dtype=float)[None], float(uniform))

    def cholesky(self) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any]]:
        """(L, L^{-1}, log det L) per component, (K, d, d), (K, d, d), (K,); cached."""
        covs = np.ascontiguousarray(self.covs, dtype=float)
        return _cholesky_cached(covs.tobytes(), covs.shape)

    def pdf(self, q: NDArray[Any]) -> NDArray[Any]:
        """Density at points q (..., d)."""
        q = np.asarray(q, dtype=float)
        d = q.shape[-1]
        _, inv, logdet = self.cholesky()
        out = np.full(q.shape[:-1], float(self.uniform))
        for w, m, li, ld in zip(self.weights, self.means, inv, logdet):
            z = (q - m) @ li.T  # whitened
            out += w * np.exp(-0.5 * np.einsum("...i,...i->...", z, z)
                              - ld - 0.5 * d * np.log(2 * np.pi))
        return out


class Moments(NamedTuple):
    mass: float  # int rho
    first: NDArray[Any]  # (d,) int rho q
    second: NDArray[Any]  # (d, d) int rho q q^T (about the origin)

    @property
    def centroid(self) -> NDArray[Any]:
        return cast(NDArray[Any], self.first / self.mass)
