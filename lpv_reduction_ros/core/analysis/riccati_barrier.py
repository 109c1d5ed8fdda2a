"""The Riccati-gap barrier of a fixed system (analysis), with Hessian-vector products in factored form.

For the analysis there is no controller: the LMI family is affine in ``y = (D, G, gamma)`` and its
derivative ``dF`` does not depend on ``X``. :class:`AnalysisBarrier` is the
:class:`~..kyp.barrier.GapBarrier` of such a family; its linearisation computes the same exact
Hessian-vector product as the generic one (test/test_riccati_analysis.py compares them), but never
forms an ``N_L x N_L`` matrix per product (``N_L = nx + q + nu + ny``, 500 for the 100-mass chain
with ten parameters):

- ``dF`` enters only through ``V' dF V`` and ``(dF V)`` on the slots after ``x`` (``V = [I; -K]``,
  ``nx`` columns), products of the ``q x nx`` maps ``Pv = Lv V``, ``Pw = V_w`` with the
  block-diagonal ``dD``, ``dG`` (block by block);
- the contraction ``tr(dW dF/dy_k)`` of ``dW = dV Y V' + V dY V' + V Y dV'`` needs only the
  diagonal blocks (one per parameter) of ``Lv dW Lv'``, ``(dW)_ww`` and ``(dW Lv')_w``, products
  of ``r_j x 2 nx`` factors;
- the terms ``tr(W d^2F/dy dX)`` and the controller terms of the generic product vanish (affine
  family) and are not computed, and ``dF`` is built once for both extremal solutions;
- the Lyapunov solvers are diagonalised once per linearisation (the Schur method where the
  eigenvectors are ill-conditioned).

Per product that is two Lyapunov solves and about ten ``q x nx x nx`` products per extremal
solution plus a few ``m^3`` ones for ``-log det(-R)`` (``m = q + nu + ny``), against about five
``N_L^2 x nx`` products per solution in the generic form (measured: docs/analysis.md, "The Riccati
route with several parameters"; bench/bench_riccati_hvp.py).
"""

from __future__ import annotations

import numpy as np

from ..kyp.barrier import GapBarrier, Linearization
from ..kyp.family import LMIFamily

__all__ = ["AnalysisBarrier", "AnalysisLinearization"]


class AnalysisBarrier(GapBarrier):
    """:class:`GapBarrier` whose linearisations use the factored products when the family is affine.

    The family must have no controller entries (``n_theta == 0``) and the barrier no trace caps;
    otherwise the generic linearisation is returned (same results, generic cost).
    """

    @property
    def factored(self) -> bool:
        return self.family.n_theta == 0 and self.cap is None

    def with_family(self, family: LMIFamily, T: np.ndarray, S: list[np.ndarray]) -> "AnalysisBarrier":
        b = super().with_family(family, T, S)
        return AnalysisBarrier(family, objective=b.objective, scale=b.scale, cap=b.cap, penalty=b.penalty,
                               cap_weights=b.cap_weights)

    def linearize(self, y: np.ndarray, mu: float, *, batch: bool = False):
        st = self.state(y, mu)
        if st is None:
            return None
        if not self.factored:
            return Linearization(self, y, mu, st, batch=batch)
        # the Lyapunov solvers diagonalised (they fall back to the Schur method when the
        # eigenvectors are ill-conditioned): 20-30 % faster per solve than Bartels-Stewart at
        # nx = 100-200, and a linearisation serves tens of products
        return AnalysisLinearization(self, y, mu, st, batch=True)


class AnalysisLinearization(Linearization):
    """:class:`~..kyp.barrier.Linearization` of an affine family with the factored :meth:`hvp`."""

    def __init__(self, barrier: AnalysisBarrier, y, mu, st, *, batch: bool):
        super().__init__(barrier, y, mu, st, batch=batch)
        fam = barrier.family
        nx, q = fam.nx, fam.q
        pt = st.point
        # Lv restricted to the slots after x (its x columns act through V's identity block)
        Lv = pt.M[nx:nx + q]                      # q x n (slots x, w, d)
        m = fam.NL - nx
        self.Lm = np.zeros((q, m))
        self.Lm[:, :Lv.shape[1] - nx] = Lv[:, nx:]
        self.Lx = Lv[:, :nx]
        self.fac = {}
        for sgn, (X, K, V, lyap, Y, W) in self.sides.items():
            Pv = self.Lx - self.Lm @ K            # Lv V
            Pw = -K[:q]                           # rows w of V
            Pg = -K[q:]                           # rows d, z of V
            self.fac[sgn] = (Pv, Pw, Pg, Pv @ Y, Pw @ Y, Pg @ Y, Pg.T @ Pg, Pw.T @ Pw)
        offs = np.cumsum([0] + fam.sizes)
        self._channels = [slice(int(a), int(b)) for a, b in zip(offs[:-1], offs[1:])]
        self._wd = np.where(fam.da == fam.db, 1.0, 2.0)

    def _multipliers(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        fam = self.barrier.family
        q = fam.q
        dD = np.zeros((q, q))
        dD[fam.da, fam.db] = v[fam.sl_d]
        dD[fam.db, fam.da] = v[fam.sl_d]
        dG = np.zeros((q, q))
        dG[fam.ga, fam.gb] = v[fam.sl_g]
        dG[fam.gb, fam.ga] = -v[fam.sl_g]
        return dD, dG, float(v[fam.i_gamma]), float(v[fam.i_slack]) if fam.has_slack else 0.0

    def _bd(self, M: np.ndarray, P: np.ndarray) -> np.ndarray:
        """``M P`` for a block-diagonal ``q x q`` matrix ``M`` (one block per parameter), block by block."""
        out = np.empty((M.shape[0], P.shape[1]))
        for sl in self._channels:
            out[sl] = M[sl, sl] @ P[sl]
        return out

    def _blockdiag(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """The diagonal blocks (one per parameter) of ``A B'``, zero elsewhere (``q x q``)."""
        Z = np.zeros((A.shape[0], B.shape[0]))
        for sl in self._channels:
            Z[sl, sl] = A[sl] @ B[sl].T
        return Z

    def _add_contraction(self, out: np.ndarray, Zv: np.ndarray, Zw: np.ndarray, Yg: np.ndarray, trace_g: float) -> None:
        """Adds ``tr(dW dF/dy_k)`` from ``Zv = Lv dW Lv'``, ``Zw = (dW)_ww``, ``Yg = (dW Lv')_w`` (diagonal
        blocks) and ``trace_g = tr((dW)_gamma)``, as :meth:`..kyp.family.LMIFamily.contract` does
        (the phase-one slack ``s``: ``dF/ds = -J_w``)."""
        fam = self.barrier.family
        if fam.has_slack:
            out[fam.i_slack] -= float(np.trace(Zw))
        out[fam.sl_d] += self._wd * (Zv - Zw)[fam.da, fam.db]
        if len(fam.ga):
            out[fam.sl_g] += 2.0 * (Yg[fam.ga, fam.gb] - Yg[fam.gb, fam.ga])
        out[fam.i_gamma] -= trace_g

    def hvp(self, v: np.ndarray) -> np.ndarray:
        """The exact Hessian-vector product ``H v`` (equal to the generic one, fewer operations)."""
        fam = self.barrier.family
        q = fam.q
        pt = self.state.point
        v = np.asarray(v, float)
        Ri, nRi, B, Lm = self.Ri, self.nRi, pt.B, self.Lm
        dD, dG, dgam, ds = self._multipliers(v)
        out = np.zeros(fam.p)
        first = {}
        for sgn, (X, K, V, lyap, Y, W) in self.sides.items():
            Pv, Pw, Pg, PvY, PwY, PgY, PgPg, PwPw = self.fac[sgn]
            E1 = self._bd(dD, Pv) + self._bd(dG.T, Pw)   # (dD Lv + dG' Ew) V
            E2 = self._bd(dG, Pv) - self._bd(dD, Pw)     # (dG Lv - dD Ew) V
            Mk = Pv.T @ E1 + Pw.T @ E2 - dgam * PgPg - ds * PwPw
            dX = lyap.solve(Mk[None])[0]
            dX = 0.5 * (dX + dX.T)
            dFV = Lm.T @ E1                       # (dF V)[after x]: w rows get E2, d/z rows -dgamma Pg
            dFV[:q] += E2 - ds * Pw
            dFV[q:] -= dgam * Pg
            dK = Ri @ (dFV + B.T @ dX)
            first[sgn] = (dX, dK)
        dgap = first[+1][0] - first[-1][0]
        dP_gap = -self.P_gap @ dgap @ self.P_gap
        for sgn, (X, K, V, lyap, Y, W) in self.sides.items():
            Pv, Pw, Pg, PvY, PwY, PgY, PgPg, PwPw = self.fac[sgn]
            dX, dK = first[sgn]
            BdK = B @ dK                          # dAb = -B dK
            dY = lyap.adjoint(sgn * dP_gap + BdK @ Y + Y @ BdK.T)
            dY = 0.5 * (dY + dY.T)
            dPv, dPw, dPg = -(Lm @ dK), -dK[:q], -dK[q:]
            # dW = dV Y V' + V dY V' + V Y dV': for maps a, b, a dW b' = [dPa Y + Pa dY, Pa Y] [Pb, dPb]'
            Av = np.hstack([dPv @ Y + Pv @ dY, PvY])
            Aw = np.hstack([dPw @ Y + Pw @ dY, PwY])
            Bv, Bw = np.hstack([Pv, dPv]), np.hstack([Pw, dPw])
            trace_g = 2.0 * float(np.sum(dPg * PgY)) + float(np.sum((Pg @ dY) * Pg))
            self._add_contraction(out, self._blockdiag(Av, Bv), self._blockdiag(Aw, Bw), self._blockdiag(Aw, Bv), trace_g)
        # -log det(-R): dW_R = (-R)^{-1} dR (-R)^{-1} on the slots after x
        dR = Lm.T @ self._bd(dD, Lm)
        GL = self._bd(dG, Lm)
        dR[:q] += GL
        dR[:, :q] += GL.T
        dR[:q, :q] -= dD + ds * np.eye(q)
        dR[q:, q:] -= dgam * np.eye(dR.shape[0] - q)
        dWm = nRi @ dR @ nRi
        dWm = 0.5 * (dWm + dWm.T)
        # the slots after x: Lv dW_R Lv' = Lm dWm Lm', (dW_R Lv')_w = dWm[w, :] Lm'
        self._add_contraction(out, self._blockdiag(Lm @ dWm, Lm), dWm[:q, :q], self._blockdiag(dWm[:q], Lm),
                              float(np.trace(dWm[q:, q:])))
        # -log det D_j
        _, dDb, _, _, _ = fam.unpack(v)
        for j, ((sl, _, iu), Di) in enumerate(zip(fam.d_blocks, self.D_inv)):
            dd = 2.0 * (Di @ dDb[j] @ Di)[iu]
            dd[iu[0] == iu[1]] *= 0.5
            out[sl] += dd
        return self.mu * out
