"""Lyapunov solves with one closed-loop matrix and many right-hand sides, in real arithmetic.

The barrier's Hessian (:mod:`.barrier`) solves ``Ab' X_k + X_k Ab + M_k = 0`` for every variable
``k`` with the same ``Ab``. :class:`BlockLyapunovSolver` brings ``Ab`` once to a real block-diagonal
form ``Ab = W Lambda W^{-1}`` (``Lambda`` with 2x2 blocks: a complex pair ``a +- ib`` as
``[[a, b], [-b, a]]``, two real eigenvalues as ``diag(l1, l2)``; an odd count of real eigenvalues
padded with one decoupled dimension). Then ``Lambda' Z + Z Lambda + W' M W = 0`` splits into
independent 2x2 Sylvester equations, one 4x4 linear map per pair of blocks, inverted once; every
solve is two real congruences (four real matrix products for the whole stack) and a batched
4x4 product. The complex eigendecomposition it replaces (``LyapunovSolver(batch=True)``) needed
the same congruences in complex arithmetic (about four times the work and a complex copy of the
stack): measured on the N = 10 reduction (24 states, 301 right-hand sides) the stack solve went
from 6.8 ms to about 1.5 ms (docs/reduction.md).

The eigenvector basis is used only while it is well conditioned (``MAX_CONDITION``); otherwise the
Schur method of :class:`.riccati.LyapunovSolver` (Bartels-Stewart per right-hand side) is used.
"""

from __future__ import annotations

import numpy as np

from .riccati import LyapunovSolver

__all__ = ["BlockLyapunovSolver", "real_block_diagonalisation"]

#: condition number of the real eigenvector basis above which the Schur method is used
MAX_CONDITION = 1e8


def real_block_diagonalisation(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(W, W^{-1}, blocks)`` with ``A_pad = W blkdiag(blocks) W^{-1}``; ``None`` if not usable.

    ``A_pad`` is ``A`` with one extra decoupled dimension when ``A`` has an odd number of real
    eigenvalues (its eigenvalue the mean real part, so it stays in the half-plane of the others);
    ``blocks`` has shape ``(nb, 2, 2)``, ``W`` shape ``(2 nb, 2 nb)``. The real and imaginary parts of
    each complex eigenvector are rotated to be orthogonal (a free complex phase), which keeps ``W``
    as well conditioned as the eigenvectors allow.
    """
    n = A.shape[0]
    lam, V = np.linalg.eig(A)
    if not (np.all(np.isfinite(lam)) and np.all(np.isfinite(V))):
        return None
    real = np.flatnonzero(lam.imag == 0.0)
    pos = np.flatnonzero(lam.imag > 0.0)
    if len(real) + 2 * len(pos) != n:
        return None
    N = n + (len(real) % 2)
    W = np.zeros((N, N))
    blocks = []
    col = 0
    for i in pos:
        x, y = V[:, i].real, V[:, i].imag
        phi = 0.5 * np.arctan2(-2.0 * float(x @ y), float(x @ x - y @ y))
        v = np.exp(1j * phi) * V[:, i]
        nrm = float(np.linalg.norm(v))
        W[:n, col], W[:n, col + 1] = v.real / nrm, v.imag / nrm
        a, b = lam[i].real, lam[i].imag
        blocks.append([[a, b], [-b, a]])
        col += 2
    reals = list(real) + ([-1] if len(real) % 2 else [])   # -1: the padding dimension
    for i, j in zip(reals[::2], reals[1::2]):
        for c, k in ((col, i), (col + 1, j)):
            if k == -1:
                W[:, c] = 0.0
                W[n, c] = 1.0
            else:
                W[:n, c] = V[:, k].real
        lj = float(np.mean(lam.real)) if j == -1 else lam[j].real
        blocks.append([[lam[i].real, 0.0], [0.0, lj]])
        col += 2
    try:
        Wi = np.linalg.inv(W)
    except np.linalg.LinAlgError:
        return None
    cond = float(np.linalg.norm(W, 1) * np.linalg.norm(Wi, 1))
    if not np.isfinite(cond) or cond >= MAX_CONDITION:
        return None
    return W, Wi, np.array(blocks, dtype=float)


def _pair_inverses(blocks: np.ndarray, transpose: bool) -> np.ndarray:
    """For all block pairs ``(a, b)`` the inverse of ``Z -> L_a' Z + Z L_b`` (``transpose``) or
    ``Z -> L_a Z + Z L_b'`` on row-major 2x2 ``Z``: shape ``(nb, nb, 4, 4)``."""
    nb = blocks.shape[0]
    eye = np.eye(2)
    left = np.swapaxes(blocks, 1, 2) if transpose else blocks      # acts from the left
    right = blocks if transpose else np.swapaxes(blocks, 1, 2)     # acts from the right
    # row-major vec: vec(L Z) = kron(L, I) vec(Z), vec(Z R) = kron(I, R') vec(Z)
    KL = np.einsum("aij,kl->aikjl", left, eye).reshape(nb, 4, 4)
    KR = np.einsum("ij,bkl->bikjl", eye, np.swapaxes(right, 1, 2)).reshape(nb, 4, 4)
    K = KL[:, None] + KR[None, :]
    return np.linalg.inv(K)


class BlockLyapunovSolver:
    """Solves ``Ab' X + X Ab + M = 0`` (stacks of ``M``) and ``Ab Y + Y Ab' = P`` (module docstring).

    ``Ab`` has all eigenvalues in one open half-plane (a stabilising or anti-stabilising closed
    loop), so both equations have unique solutions; the interface is that of
    :class:`.riccati.LyapunovSolver`.
    """

    def __init__(self, Ab: np.ndarray):
        self.Ab = Ab
        self.n = Ab.shape[0]
        found = real_block_diagonalisation(Ab) if self.n else None
        self.fallback = LyapunovSolver(Ab, batch=False) if found is None else None
        if found is not None:
            self.W, self.Wi, blocks = found
            self.nb = blocks.shape[0]
            self.K_solve = _pair_inverses(blocks, transpose=True)
            self.K_adjoint = _pair_inverses(blocks, transpose=False)

    def _apply(self, Kinv: np.ndarray, Mt: np.ndarray) -> np.ndarray:
        """``Z`` with ``K_ab vec(Z_ab) = vec(Mt_ab)`` for every block pair, for a stack ``Mt`` (p, N, N)."""
        p, nb = Mt.shape[0], self.nb
        m = Mt.reshape(p, nb, 2, nb, 2).transpose(1, 3, 0, 2, 4).reshape(nb * nb, p, 4)
        z = np.matmul(m, np.swapaxes(Kinv.reshape(nb * nb, 4, 4), 1, 2))
        return z.reshape(nb, nb, p, 2, 2).transpose(2, 0, 3, 1, 4).reshape(p, 2 * nb, 2 * nb)

    def _padded(self, M: np.ndarray) -> np.ndarray:
        N = 2 * self.nb
        if N == self.n:
            return M
        out = np.zeros(M.shape[:-2] + (N, N))
        out[..., :self.n, :self.n] = M
        return out

    def solve(self, M: np.ndarray) -> np.ndarray:
        """``X_k`` with ``Ab' X_k + X_k Ab + M_k = 0`` for a stack ``M`` of shape ``(p, n, n)``."""
        if self.fallback is not None:
            return self.fallback.solve(M)
        from .riccati import sandwich
        n = self.n
        Mt = sandwich(self.W.T, self._padded(M))
        Z = self._apply(self.K_solve, -Mt)
        return sandwich(self.Wi.T, Z)[:, :n, :n]

    def adjoint(self, P: np.ndarray) -> np.ndarray:
        """``Y`` with ``Ab Y + Y Ab' = P``."""
        if self.fallback is not None:
            return self.fallback.adjoint(P)
        n = self.n
        Pt = self.Wi @ self._padded(P) @ self.Wi.T
        Z = self._apply(self.K_adjoint, Pt[None])[0]
        return (self.W @ Z @ self.W.T)[:n, :n]
