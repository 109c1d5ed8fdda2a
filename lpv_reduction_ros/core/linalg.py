"""Small dense linear-algebra helpers shared by the core (symmetric part, PSD square roots, L-BFGS directions
and the same inverse-Hessian approximation in compact form)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg as sla

__all__ = ["sym", "psd_sqrt", "psd_factor", "lbfgs_direction", "LBFGSInverse"]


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


class LBFGSInverse:
    """The inverse-Hessian approximation of :func:`lbfgs_direction` as a linear map, in compact form.

    ``H r`` equals ``-lbfgs_direction(r, S, Y, h0=h0)`` (same pairs, same scaled initial matrix
    ``gamma diag(1 / h0)``), computed from the compact representation of Byrd, Nocedal and
    Schnabel (1994, eq. 3.1): ``H = H0 + [S, H0 Y] [[R^-T (E + Y' H0 Y) R^-1, -R^-T], [-R^-1, 0]]
    [S'; Y' H0]``, ``R`` the upper triangle of ``S' Y`` and ``E`` its diagonal. Built once for a set of
    pairs, each application is four matrix-vector products with the ``p x k`` matrices instead of
    the two-loop recursion's ``4 k`` vector operations (a preconditioner applied once per
    conjugate-gradient iteration).

    Parameters
    ----------
    S, Y : sequences of ndarray
        At least one correction pair, oldest first, every ``y_k' s_k > 0``.
    h0 : ndarray, optional
        Diagonal of the initial Hessian approximation (the identity if omitted).
    """

    def __init__(self, S: Sequence[np.ndarray], Y: Sequence[np.ndarray], *, h0: np.ndarray | None = None):
        if not len(S) or len(S) != len(Y):
            raise ValueError("LBFGSInverse: needs at least one pair and as many s as y vectors")
        Sm = np.column_stack([np.asarray(s, float) for s in S])
        Ym = np.column_stack([np.asarray(y, float) for y in Y])
        inv0 = np.ones(Sm.shape[0]) if h0 is None else 1.0 / np.asarray(h0, float)
        y_last = Ym[:, -1]
        self.H0 = inv0 * (float(Sm[:, -1] @ y_last) / float(y_last @ (inv0 * y_last)))
        SY = Sm.T @ Ym
        R = np.triu(SY)
        self.Rinv = sla.solve_triangular(R, np.eye(R.shape[0]), lower=False)
        self.H0Y = self.H0[:, None] * Ym
        self.A = self.Rinv.T @ (np.diag(np.diag(SY)) + Ym.T @ self.H0Y) @ self.Rinv
        self.S = Sm

    def __call__(self, r: np.ndarray) -> np.ndarray:
        """``H r``."""
        u = self.S.T @ r
        w = self.H0Y.T @ r
        return self.H0 * r + self.S @ (self.A @ u - self.Rinv.T @ w) - self.H0Y @ (self.Rinv @ u)
