"""Small dense linear-algebra helpers shared by the core (symmetric part, PSD square roots, L-BFGS directions)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["sym", "psd_sqrt", "psd_factor", "lbfgs_direction"]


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


def lbfgs_direction(g: np.ndarray, S: Sequence[np.ndarray], Y: Sequence[np.ndarray], *, h0: np.ndarray | None = None,
                    first_scale: float = 1.0) -> np.ndarray:
    """The L-BFGS search direction ``-H g`` by the two-loop recursion (Nocedal and Wright, Alg. 7.4).

    Parameters
    ----------
    g : ndarray
        The gradient.
    S, Y : sequences of ndarray
        The correction pairs ``s_k = x_{k+1} - x_k``, ``y_k = g_{k+1} - g_k``, oldest first
        (every ``y_k' s_k > 0``; the caller keeps the memory).
    h0 : ndarray, optional
        Diagonal of the initial Hessian approximation (its inverse scales the gradient);
        the identity if omitted.
    first_scale : float
        Without pairs the direction is ``-first_scale * g / h0``. With pairs the initial inverse
        Hessian ``diag(1 / h0)`` is scaled by ``s'y / (y' diag(1 / h0) y)`` of the newest pair.
    """
    q = np.array(g, dtype=float)
    alphas = []
    for s_k, y_k in zip(reversed(S), reversed(Y)):
        rho = 1.0 / float(y_k @ s_k)
        a = rho * float(s_k @ q)
        alphas.append((a, rho, s_k, y_k))
        q -= a * y_k
    if h0 is not None:
        q /= h0
    if len(S):
        y_last = Y[-1]
        q *= float(S[-1] @ y_last) / float(y_last @ (y_last if h0 is None else y_last / h0))
    else:
        q *= first_scale
    for a, rho, s_k, y_k in reversed(alphas):
        q += (a - rho * float(y_k @ q)) * s_k
    return -q
