"""Truncated Newton directions: preconditioned conjugate gradients and a limited-memory preconditioner.

The truncated Newton steps of :mod:`.path` solve ``(H + lam M) d = -g`` approximately with exact
Hessian-vector products. The base preconditioner is a diagonal ``M`` (:func:`.path.group_diagonal`);
:class:`CurvatureMemory` adds, on top of it, the curvature the conjugate gradients of the earlier
Newton steps of the same barrier stage have measured: their pairs ``(p_i, H p_i)`` form an L-BFGS
inverse-Hessian approximation (Morales and Nocedal's automatic preconditioning, 2000), applied in
compact form (:class:`..linalg.LBFGSInverse`).

Why: with ten parameters the Newton systems of the analysis become ill-conditioned along the path
(condition 2e2 -> 2e10 after the diagonal scaling), not in a few directions that a low-rank or
diagonal correction captures but within each parameter's multiplier block; the pairs of the
previous solves carry that block structure where the stage's Hessians are alike
(docs/analysis.md, "The Riccati route with several parameters").
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..errors import ModelValidationError
from ..linalg import LBFGSInverse

__all__ = ["truncated_cg", "CurvatureMemory"]


def truncated_cg(hvp: Callable[[np.ndarray], np.ndarray], g: np.ndarray, M: np.ndarray, *, lam: float, maxit: int,
                 tol: float, precondition: Callable[[np.ndarray], np.ndarray] | None = None,
                 pairs: list | None = None) -> tuple[np.ndarray, int]:
    """Approximate ``(H + lam M) d = -g`` by preconditioned conjugate gradients.

    ``M`` is diagonal (the shift's metric and, without ``precondition``, the preconditioner
    ``r -> r / M``); ``precondition`` replaces the latter (an approximation of the inverse of
    ``H + lam M``, symmetric positive definite). The iteration stops at a relative residual ``tol``
    in the preconditioned norm, after ``maxit`` products, or at negative curvature (Steihaug),
    returning the last iterate (or the preconditioned gradient direction). ``pairs``, if given,
    receives every search direction with its product, ``(p_i, (H + lam M) p_i)``, of positive
    curvature. Returns ``(d, products)``.
    """
    prec = precondition if precondition is not None else (lambda r: r / M)
    d = np.zeros_like(g)
    r = -g.copy()
    z = prec(r)
    pdir = z.copy()
    rz = float(r @ z)
    gnorm = math.sqrt(max(rz, 0.0))
    products = 0
    for _ in range(maxit):
        Hp = hvp(pdir) + lam * M * pdir
        products += 1
        curv = float(pdir @ Hp)
        if curv <= 0.0:
            if not d.any():
                d = z.copy()
            break
        if pairs is not None:
            pairs.append((pdir.copy(), Hp))
        alpha = rz / curv
        d += alpha * pdir
        r -= alpha * Hp
        z = prec(r)
        rz_new = float(r @ z)
        if math.sqrt(max(rz_new, 0.0)) <= tol * gnorm:
            break
        pdir = z + (rz_new / rz) * pdir
        rz = rz_new
    return d, products


class CurvatureMemory:
    """The last ``size`` curvature pairs of the conjugate gradients of one barrier stage.

    Of each solve's pairs ``per_solve`` are kept, evenly spaced over the iterations (the first
    ones resolve the largest curvature, the late ones the small); the oldest are dropped beyond
    ``size``. :meth:`preconditioner` is the L-BFGS inverse of these pairs over the diagonal ``M``,
    or ``r / M`` while the memory is empty.
    """

    def __init__(self, size: int, per_solve: int):
        for name, v in (("size", size), ("per_solve", per_solve)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ModelValidationError(f"curvature memory: {name} must be a positive integer, got {v!r}")
        self.size, self.per_solve = size, per_solve
        self.S: list[np.ndarray] = []
        self.Y: list[np.ndarray] = []

    def add(self, pairs: list) -> None:
        if not pairs:
            return
        keep = np.unique(np.linspace(0, len(pairs) - 1, min(self.per_solve, len(pairs))).astype(int))
        for i in keep:
            s, y = pairs[int(i)]
            self.S.append(s)
            self.Y.append(y)
        del self.S[:-self.size], self.Y[:-self.size]

    def carry(self, factor: float, transport: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None) -> None:
        """Keep the pairs for the next barrier stage: the products scaled by ``factor`` (the Hessian
        of ``c'y + mu phi`` is ``mu`` times the barrier's, so ``factor = mu_new / mu_old``) and, after a
        change of coordinates, ``transport(S, Y)`` (pairs as rows) maps both into the new ones
        (:meth:`.family.LMIFamily.congruence`). Pairs that lose positive curvature are dropped."""
        if not self.S:
            return
        Sm, Ym = np.array(self.S), factor * np.array(self.Y)
        if transport is not None:
            Sm, Ym = transport(Sm, Ym)
        keep = np.einsum("ij,ij->i", Sm, Ym) > 0.0
        self.S, self.Y = list(Sm[keep]), list(Ym[keep])

    def clear(self) -> None:
        self.S.clear()
        self.Y.clear()

    def preconditioner(self, M: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        if not self.S:
            return lambda r: r / M
        return LBFGSInverse(self.S, self.Y, h0=M)
