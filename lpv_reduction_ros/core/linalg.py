"""Small dense linear-algebra helpers shared by the core (symmetric part, PSD square roots)."""

from __future__ import annotations

import numpy as np

__all__ = ["sym", "psd_sqrt", "psd_factor"]


def sym(M: np.ndarray) -> np.ndarray:
    """The symmetric part ``(M + M') / 2``."""
    return 0.5 * (M + M.T)


def psd_sqrt(M: np.ndarray, *, floor_rel: float | None = None) -> np.ndarray:
    """The symmetric square root of the symmetric part of ``M``.

    Without ``floor_rel`` the matrix must be positive definite (:class:`numpy.linalg.LinAlgError`
    otherwise, naming the smallest eigenvalue); with it, eigenvalues are floored at
    ``floor_rel * max(largest eigenvalue, 1e-300)`` first (for coordinates, not certificates).
    """
    w, V = np.linalg.eigh(sym(M))
    if floor_rel is not None:
        w = np.maximum(w, floor_rel * max(w.max(), 1e-300))
    elif w[0] <= 0.0:
        raise np.linalg.LinAlgError(f"not positive definite (min eig {w[0]:.3e})")
    return (V * np.sqrt(w)) @ V.T


def psd_factor(M: np.ndarray) -> np.ndarray:
    """A factor ``L`` with ``L L' = M`` of the symmetric part of a positive semidefinite ``M``
    (eigenvectors scaled by the square roots of the eigenvalues, negative rounding clipped to 0)."""
    w, U = np.linalg.eigh(sym(M))
    return U * np.sqrt(np.clip(w, 0.0, None))
