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

    def __init__(self, family: LMIFamily, *, structured: bool = True, **kwargs):
        super().__init__(family, **kwargs)
        self.structured = bool(structured)
        self._last: tuple | None = None

    def state(self, y: np.ndarray, mu: float):
        """:meth:`GapBarrier.state`, the last one remembered: the line search's accepted trial point is
        the next Newton step's linearisation point (one Schur form of the Hamiltonian instead of two;
        the same state object, so the same numbers)."""
        key = (float(mu), np.asarray(y, float).tobytes())
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        st = super().state(y, mu)
        self._last = (key, st)
        return st

    @property
    def factored(self) -> bool:
        return self.family.n_theta == 0 and self.cap is None

    def with_family(self, family: LMIFamily, T: np.ndarray, S: list[np.ndarray]) -> "AnalysisBarrier":
        b = super().with_family(family, T, S)
        return AnalysisBarrier(family, objective=b.objective, scale=b.scale, cap=b.cap, penalty=b.penalty,
                               cap_weights=b.cap_weights, structured=self.structured)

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
        # the structured products: the columns of Lm that are not zero (none for an affine model:
        # Dvw = 0, Dvd = 0) and whether R^-1 is block diagonal (one block per parameter, one for the
        # gamma slots), exactly, as the Cholesky factors of such an R are
        self._cols = np.flatnonzero(np.any(self.Lm != 0.0, axis=0))
        self.Lmc = self.Lm[:, self._cols]
        mask = np.ones(self.Ri.shape, dtype=bool)
        for sl in self._channels + [slice(q, self.Ri.shape[0])]:
            mask[sl, sl] = False
        self._ri_blocks = not np.any(self.Ri[mask])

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
        """The exact Hessian-vector product ``H v`` (equal to the generic one, fewer operations): by
        :meth:`hvp_structured`, or :meth:`hvp_dense` when the barrier's ``structured`` is off."""
        return self.hvp_structured(v) if self.barrier.structured else self.hvp_dense(v)

    # ---------------------------------------------------------------- padded blocks
    def _setup_blocks(self) -> None:
        """The per-parameter blocks as one padded stack ``(nb, r_max, .)`` (zero rows where ``r_j < r_max``),
        so that the block-diagonal products are batched matrix products instead of a loop per block."""
        fam = self.barrier.family
        q = fam.q
        nb, rmax = len(fam.sizes), max(fam.sizes)
        self._nb, self._rmax = nb, rmax
        self._prow = np.concatenate([j * rmax + np.arange(r) for j, r in enumerate(fam.sizes)]).astype(int)

        def flat(a, b):
            pa, pb = self._prow[a], self._prow[b]
            return (pa // rmax) * rmax * rmax + (pa % rmax) * rmax + pb % rmax
        self._fd, self._fdt = flat(fam.da, fam.db), flat(fam.db, fam.da)
        self._fg, self._fgt = flat(fam.ga, fam.gb), flat(fam.gb, fam.ga)
        self.pfac = {sgn: tuple(self._pad(fac[i]) for i in (0, 1, 3, 4)) for sgn, fac in self.fac.items()}  # Pv, Pw, PvY, PwY
        m = self.nRi.shape[0]
        cols_p = np.zeros((m, nb * rmax))
        cols_p[:, self._prow] = self.nRi[:, :q]
        self._nRi_cols = np.ascontiguousarray(cols_p.reshape(m, nb, rmax).transpose(1, 0, 2))    # (nb, m, rmax)
        D_inv, Ri = np.zeros((nb, rmax, rmax)), np.zeros((nb, rmax, rmax))
        for j, (Di, sl) in enumerate(zip(self.D_inv, self._channels)):
            D_inv[j, :len(Di), :len(Di)] = Di
            Ri[j, :len(Di), :len(Di)] = self.Ri[sl, sl]
        self._D_inv_p = D_inv
        self._Ri_p = Ri if self._ri_blocks else None
        self._Lmc_p = self._pad(self.Lmc)

    def _pad(self, P: np.ndarray) -> np.ndarray:
        out = np.zeros((self._nb * self._rmax, P.shape[1]))
        out[self._prow] = P
        return out.reshape(self._nb, self._rmax, P.shape[1])

    def _unpad(self, Pp: np.ndarray) -> np.ndarray:
        return Pp.reshape(self._nb * self._rmax, Pp.shape[2])[self._prow]

    def _padded_multipliers(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fam = self.barrier.family
        size = self._nb * self._rmax * self._rmax
        dD, dG = np.zeros(size), np.zeros(size)
        dD[self._fd] = v[fam.sl_d]
        dD[self._fdt] = v[fam.sl_d]
        dG[self._fg] = v[fam.sl_g]
        dG[self._fgt] = -v[fam.sl_g]
        shape = (self._nb, self._rmax, self._rmax)
        return dD.reshape(shape), dG.reshape(shape)

    def _add_padded_contraction(self, out: np.ndarray, Zv, Zw, Yg, trace_g: float) -> None:
        """:meth:`_add_contraction` from padded diagonal blocks (``(nb, r_max, r_max)``; ``None``: zero)."""
        fam = self.barrier.family
        if fam.has_slack:
            out[fam.i_slack] -= float(np.einsum("kii->", Zw))
        Zd = -Zw.ravel()[self._fd] if Zv is None else (Zv - Zw).ravel()[self._fd]
        out[fam.sl_d] += self._wd * Zd
        if len(fam.ga) and Yg is not None:
            yg = Yg.ravel()
            out[fam.sl_g] += 2.0 * (yg[self._fg] - yg[self._fgt])
        out[fam.i_gamma] -= trace_g

    def _ri(self, M: np.ndarray) -> np.ndarray:
        """``R^-1 M``, block by block when ``R^-1`` is block diagonal."""
        if self._Ri_p is None:
            return self.Ri @ M
        q = self.barrier.family.q
        out = np.empty_like(M)
        out[:q] = self._unpad(self._Ri_p @ self._pad(M[:q]))
        out[q:] = self.Ri[q:, q:] @ M[q:]
        return out

    def hvp_structured(self, v: np.ndarray) -> np.ndarray:
        """:meth:`hvp_dense` with the structure of the factors used (the same product to rounding):

        - ``Lm`` (``[Dvw, Dvd]`` of the channels) enters only through its non-zero columns (none for
          affine models);
        - ``R^-1`` is applied block by block where it is block diagonal;
        - of ``dW`` only the diagonal blocks of ``Lv dW Lv'``, ``dW_ww`` and ``(dW Lv')_w`` are needed:
          with ``Y V' Pa' = (Pa Y)'`` stored, they take two products with ``dY`` (``Pv dY``, ``Pw dY``)
          instead of four; ``Y dK' B'`` is the transpose of ``B dK Y``;
        - of ``dW_R = (-R)^-1 dR (-R)^-1`` only the diagonal blocks, the columns of ``Lm`` and the
          trace of the gamma slots are needed, and ``dR`` is block diagonal but for those columns;
        - the block-diagonal products run on the blocks padded to one stack (batched products).
        """
        fam = self.barrier.family
        q = fam.q
        pt = self.state.point
        v = np.asarray(v, float)
        if not hasattr(self, "_prow"):
            self._setup_blocks()
        nRi, B = self.nRi, pt.B
        cols, Lmc = self._cols, self.Lmc
        pad, unpad = self._pad, self._unpad
        dgam = float(v[fam.i_gamma])
        ds = float(v[fam.i_slack]) if fam.has_slack else 0.0
        dD, dG = self._padded_multipliers(v)
        dGt = dG.transpose(0, 2, 1)
        out = np.zeros(fam.p)
        first = {}
        for sgn, (X, K, V, lyap, Y, W) in self.sides.items():
            Pv, Pw, Pg, PvY, PwY, PgY, PgPg, PwPw = self.fac[sgn]
            Pvp, Pwp, _, _ = self.pfac[sgn]
            E1 = unpad(dD @ Pvp + dGt @ Pwp)    # (dD Lv + dG' Ew) V
            E2 = unpad(dG @ Pvp - dD @ Pwp)     # (dG Lv - dD Ew) V
            Mk = Pv.T @ E1 + Pw.T @ E2 - dgam * PgPg - ds * PwPw
            dX = lyap.solve(Mk[None])[0]
            dX = 0.5 * (dX + dX.T)
            rhs = B.T @ dX                      # dF V + B' dX on the slots after x
            rhs[:q] += E2 - ds * Pw
            rhs[q:] -= dgam * Pg
            if cols.size:
                rhs[cols] += Lmc.T @ E1
            first[sgn] = (dX, self._ri(rhs))
        dgap = first[+1][0] - first[-1][0]
        dP_gap = -self.P_gap @ dgap @ self.P_gap
        for sgn, (X, K, V, lyap, Y, W) in self.sides.items():
            Pv, Pw, Pg, PvY, PwY, PgY, PgPg, PwPw = self.fac[sgn]
            Pvp, Pwp, PvYp, PwYp = self.pfac[sgn]
            dX, dK = first[sgn]
            T1 = (B @ dK) @ Y
            dY = lyap.adjoint(sgn * dP_gap + T1 + T1.T)
            dY = 0.5 * (dY + dY.T)
            dPwp, dPg = pad(-dK[:q]), -dK[q:]
            Cvp, Cwp = pad(Pv @ dY), pad(Pw @ dY)
            Zw = dPwp @ PwYp.transpose(0, 2, 1)
            Zw = Zw + Zw.transpose(0, 2, 1) + Cwp @ Pwp.transpose(0, 2, 1)
            Yg = dPwp @ PvYp.transpose(0, 2, 1) + Cwp @ Pvp.transpose(0, 2, 1)
            Zv = Cvp @ Pvp.transpose(0, 2, 1)
            if cols.size:
                dPvp = pad(-(Lmc @ dK[cols]))
                Z1 = dPvp @ PvYp.transpose(0, 2, 1)
                Zv = Zv + Z1 + Z1.transpose(0, 2, 1)
                Yg = Yg + PwYp @ dPvp.transpose(0, 2, 1)
            trace_g = 2.0 * float(np.sum(dPg * PgY)) + float(np.sum((Pg @ dY) * Pg))
            self._add_padded_contraction(out, Zv, Zw, Yg, trace_g)
        # -log det(-R): dW_R = (-R)^{-1} dR (-R)^{-1} on the slots after x; X1 = (-R)^{-1} dR
        m = nRi.shape[0]
        X1 = np.empty((m, m))
        X1[:, :q] = -unpad((self._nRi_cols @ dD).transpose(0, 2, 1)).T
        if ds:
            X1[:, :q] -= ds * nRi[:, :q]
        X1[:, q:] = -dgam * nRi[:, q:]
        if cols.size:
            GL = unpad(dG @ self._Lmc_p)        # dR[:q, cols] += GL, dR[cols, :q] += GL'
            E = np.zeros((m, len(cols)))
            E[:q] = GL
            E[cols] += Lmc.T @ unpad(dD @ self._Lmc_p)
            X1[:, cols] += nRi @ E
            X1[:, :q] += nRi[:, cols] @ GL.T
        # the diagonal blocks of dW_R's w slots, its columns of Lm, the trace of its gamma slots
        b = pad(X1[:q]) @ self._nRi_cols
        Zw = 0.5 * (b + b.transpose(0, 2, 1))
        Zv = Yg = None
        if cols.size:
            Wc = 0.5 * (X1 @ nRi[:, cols] + (X1[cols] @ nRi).T)      # dW_R[:, cols], symmetrised
            Lp = self._Lmc_p
            Zv = pad(Lmc @ Wc[cols]) @ Lp.transpose(0, 2, 1)
            Yg = pad(Wc[:q]) @ Lp.transpose(0, 2, 1)
        self._add_padded_contraction(out, Zv, Zw, Yg, float(np.sum(X1[q:] * nRi[q:])))
        # -log det D_j
        out[fam.sl_d] += self._wd * (self._D_inv_p @ dD @ self._D_inv_p).ravel()[self._fd]
        return self.mu * out

    def hvp_dense(self, v: np.ndarray) -> np.ndarray:
        """The exact Hessian-vector product in the factored form of engine revision 8 (dense factors)."""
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
