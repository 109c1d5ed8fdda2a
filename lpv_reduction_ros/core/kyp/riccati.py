"""Riccati solutions of a KYP inequality, and Lyapunov solves with a fixed closed-loop matrix.

A KYP inequality in the symmetric matrix ``X``::

    F(X) = [[A'X + XA + Q, XB + S], [B'X + S', R]]  <  0,        R < 0,

holds for some ``X`` if and only if the Hamiltonian matrix of the Riccati equation

    Ric(X) = A'X + XA + Q - (XB + S) R^{-1} (B'X + S') = 0

has no eigenvalue on the imaginary axis (KYP lemma; ``A`` without imaginary-axis eigenvalues).
Then the equation has a stabilising solution ``X_min`` (``A - B K`` Hurwitz, ``K = R^{-1}(B'X + S')``)
and, for controllable ``(A, B)``, an anti-stabilising one ``X_max``; every solution of the strict
inequality lies strictly between them (``X_min < X < X_max``), because ``-F`` is a dissipation
inequality whose extremal storage functions these are (Willems 1971). Both come from one real
Schur form of the Hamiltonian, reordered twice (``O(n^3)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.linalg import lapack

from ..errors import InfeasibleError

__all__ = ["RiccatiPair", "riccati_pair", "LyapunovSolver", "sandwich"]

#: Eigenvalues of the Hamiltonian closer to the imaginary axis than this fraction of its norm
#: count as on the axis: the two invariant subspaces are then not numerically separable.
AXIS_TOLERANCE = 1e-11


@dataclass(frozen=True, eq=False)
class RiccatiPair:
    """The extremal solutions ``X_min`` (stabilising) and ``X_max`` (anti-stabilising)."""

    X_min: np.ndarray
    X_max: np.ndarray
    #: smallest distance of a Hamiltonian eigenvalue to the imaginary axis, relative to ``||H||``
    axis_distance: float


def _subspace_solution(T: np.ndarray, Z: np.ndarray, select: np.ndarray, n: int) -> np.ndarray:
    ts, qs, _, _, m, _, _, info = lapack.dtrsen(select.astype(np.int32), T, Z, job="N")
    if info != 0 or m != n:
        raise InfeasibleError("Riccati: the Hamiltonian's invariant subspace could not be separated")
    U1, U2 = qs[:n, :n], qs[n:, :n]
    try:
        X = np.linalg.solve(U1.T, U2.T).T
    except np.linalg.LinAlgError as exc:
        raise InfeasibleError("Riccati: the invariant subspace is not a graph (no solution X)") from exc
    if not np.all(np.isfinite(X)):
        raise InfeasibleError("Riccati: the solution is not finite")
    # The graph subspace of a Hamiltonian matrix is Lagrangian, so X is symmetric; a visibly
    # unsymmetric X means the subspace was computed inaccurately.
    asym = float(np.max(np.abs(X - X.T)))
    if asym > 1e-6 * max(1.0, float(np.max(np.abs(X)))):
        raise InfeasibleError(f"Riccati: inaccurate solution (asymmetry {asym:.2e})")
    return 0.5 * (X + X.T)


def riccati_pair(A: np.ndarray, B: np.ndarray, Q: np.ndarray, S: np.ndarray, R: np.ndarray, *,
                 R_inverse: np.ndarray | None = None) -> RiccatiPair:
    """``X_min`` and ``X_max`` of ``A'X + XA + Q - (XB + S) R^{-1} (B'X + S') = 0`` with ``R < 0``.

    Raises
    ------
    InfeasibleError
        The Hamiltonian has eigenvalues on (or numerically at) the imaginary axis, i.e. the KYP
        inequality has no solution, or the subspaces do not define solutions.
    """
    n = A.shape[0]
    Ri = np.linalg.inv(R) if R_inverse is None else R_inverse
    RiS = Ri @ S.T
    As = A - B @ RiS
    H = np.empty((2 * n, 2 * n))
    H[:n, :n] = As
    H[:n, n:] = -(B @ Ri @ B.T)
    H[n:, :n] = -(Q - S @ RiS)
    H[n:, n:] = -As.T
    if not np.all(np.isfinite(H)):
        raise InfeasibleError("Riccati: the Hamiltonian is not finite")
    try:
        T, Z = sla.schur(H, output="real")
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise InfeasibleError(f"Riccati: Schur decomposition failed ({exc})") from exc
    # eigenvalue real parts in the order of the quasi-triangular diagonal
    re = np.diag(T).copy()
    scale = max(float(np.max(np.abs(H))), 1e-300)
    distance = float(np.min(np.abs(re))) / scale
    if distance <= AXIS_TOLERANCE:
        raise InfeasibleError("Riccati: the Hamiltonian has eigenvalues on the imaginary axis")
    left = re < 0.0
    if int(left.sum()) != n:
        raise InfeasibleError("Riccati: the Hamiltonian's spectrum is not split evenly")
    X_min = _subspace_solution(T, Z, left, n)
    X_max = _subspace_solution(T, Z, ~left, n)
    return RiccatiPair(X_min=X_min, X_max=X_max, axis_distance=distance)


def sandwich(L: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``L @ M_k @ L.T`` for every matrix of the stack ``M`` (shape ``(p, n, n)``), as two GEMMs."""
    p, n, _ = M.shape
    a = L.shape[0]
    Z = (M.reshape(p * n, n) @ L.T).reshape(p, n, a)
    Z = np.swapaxes(Z, 1, 2).reshape(p * a, n) @ L.T
    return np.swapaxes(Z.reshape(p, a, a), 1, 2)



class LyapunovSolver:
    """Solves ``Ab' X + X Ab + M = 0`` (for stacks of ``M``) and ``Ab Y + Y Ab' = P``.

    ``Ab`` has all eigenvalues in one open half-plane (a stabilising or anti-stabilising closed
    loop), so both equations have unique solutions. Two methods:

    - ``batch=False``: the real Schur form of ``Ab`` once, then the Bartels-Stewart back
      substitution (LAPACK ``dtrsyl``) per equation: stable for any ``Ab``, ``O(n^3)`` each.
    - ``batch=True`` (many right-hand sides): ``Ab`` diagonalised once, which turns every solve into
      two matrix products and an elementwise division; if the eigenvectors are badly conditioned
      (``MAX_EIGENVECTOR_CONDITION``) it falls back to the Schur method.
    """

    #: condition number of the eigenvector matrix above which the Schur method is used
    MAX_EIGENVECTOR_CONDITION = 1e8

    def __init__(self, Ab: np.ndarray, *, batch: bool = False):
        self.Ab = Ab
        self.diagonal = False
        if batch:
            lam, V = np.linalg.eig(Ab)
            try:
                Vi = np.linalg.inv(V)
            except np.linalg.LinAlgError:
                Vi = None
            if Vi is not None:
                cond = float(np.linalg.norm(V, 1) * np.linalg.norm(Vi, 1))
                if np.isfinite(cond) and cond < self.MAX_EIGENVECTOR_CONDITION:
                    self.diagonal = True
                    self.V, self.Vi = V, Vi
                    self.den = lam[:, None] + lam[None, :]
        if not self.diagonal:
            self.T, self.Q = sla.schur(Ab, output="real")

    def _trsyl(self, trana: str, tranb: str, C: np.ndarray) -> np.ndarray:
        X, scale, info = lapack.dtrsyl(self.T, self.T, C, trana=trana, tranb=tranb, isgn=1)
        if info < 0:
            raise InfeasibleError("Lyapunov solve: invalid arguments")
        return X / scale

    def solve(self, M: np.ndarray) -> np.ndarray:
        """``X_k`` with ``Ab' X_k + X_k Ab + M_k = 0`` for a stack ``M`` of shape ``(p, n, n)``."""
        if self.diagonal:
            return sandwich(self.Vi.T, -sandwich(self.V.T, M) / self.den).real
        Q = self.Q
        out = np.empty_like(M)
        for k, Mk in enumerate(M):
            out[k] = Q @ self._trsyl("T", "N", -(Q.T @ Mk @ Q)) @ Q.T
        return out

    def adjoint(self, P: np.ndarray) -> np.ndarray:
        """``Y`` with ``Ab Y + Y Ab' = P``."""
        if self.diagonal:
            Pt = self.Vi @ P @ self.Vi.T
            return (self.V @ (Pt / self.den) @ self.V.T).real
        Q = self.Q
        return Q @ self._trsyl("N", "T", Q.T @ P @ Q) @ Q.T
