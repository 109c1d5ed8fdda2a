"""A smooth barrier of the set of variables ``y`` for which the bound LMI has a solution ``X``.

For fixed ``y`` the bound LMI ``F(X, y) < 0`` is a KYP inequality in ``X`` (see :mod:`.family`); it
is solvable if and only if ``R(y) < 0`` and the Riccati equation has extremal solutions
``X_min(y) < X_max(y)`` (:mod:`.riccati`). Because the set ``{(X, y): F(X, y) <= 0}`` is jointly
convex in ``(X, multipliers)``, ``X_max`` is a concave and ``X_min`` a convex matrix function of the
multipliers, so

    phi(y) = -log det(X_max - X_min) - log det(-R) - sum_j log det D_j

is a convex barrier of the feasible multipliers (for a fixed controller); it is finite exactly
where a certificate exists and grows without bound at the boundary (the Riccati solutions meet
when the frequency-domain inequality becomes singular at some frequency). ``A`` must be Hurwitz
for the solutions ``X`` to be positive definite; a path cannot leave the Hurwitz set without
crossing that boundary (a mode on the imaginary axis makes the frequency response infinite) unless
the mode is uncontrollable or unobservable, so the domain also checks it. A ``-log det X_max``
term would reward growing ``X_max`` and ``D_j`` together, a direction along which the function
is unbounded below (measured on the benchmark: trace of D grew from 10 to 7e5 in 25 Newton
steps), so it is not part of the barrier. Optional trace caps bound ``X_max`` and ``D_j``.

Derivatives. With ``K = R^{-1}(B'X + S')``, ``Abar = A - B K`` and ``V = [I; -K]``, a first-order
change of ``y`` moves each extremal solution by ``dX`` with ``Abar' dX + dX Abar + V' dF V = 0``, so
``tr(P dX) = -tr(Y V' dF V)`` with ``Abar Y + Y Abar' = P``: the gradient is one contraction
``tr(W dF/dy_k)``, ``W = V Y V'``, per extremal solution. The exact Hessian differentiates the
Riccati equation twice (``Abar' X_kl + X_kl Abar + N_kl = 0``, ``N_kl`` from the second derivative
of the Schur complement and of ``F``) and needs ``dX`` for every variable: ``p`` Lyapunov solves
with a fixed, diagonalised ``Abar``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import InfeasibleError
from ..linalg import psd_sqrt
from .family import FamilyPoint, LMIFamily
from .lyapunov import BlockLyapunovSolver
from .riccati import LyapunovSolver, RiccatiPair, riccati_pair, sandwich

__all__ = ["GapBarrier", "BarrierState"]

_UPPER: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _upper(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices of the upper triangle of an n x n matrix and weights 1 / sqrt(2): for symmetric
    matrices ``tr(A B) = <A[iu] w, B[iu] w>``, so Gram matrices need half the columns."""
    if n not in _UPPER:
        r, c = np.triu_indices(n)
        _UPPER[n] = (r * n + c, np.where(r == c, 1.0, math.sqrt(2.0)))
    return _UPPER[n]


def _chol(M: np.ndarray):
    try:
        L = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        return None
    d = np.diag(L)
    if not np.all(np.isfinite(d)) or np.any(d <= 0.0):
        return None
    return L


def _logdet(L: np.ndarray) -> float:
    return 2.0 * float(np.sum(np.log(np.diag(L))))


def _chol_inv(L: np.ndarray) -> np.ndarray:
    return sla.cho_solve((L, True), np.eye(L.shape[0]))


@dataclass(eq=False)
class BarrierState:
    """Everything computed at one point (reused by the derivatives)."""

    point: FamilyPoint
    pair: RiccatiPair
    value: float
    L_gap: np.ndarray
    L_R: np.ndarray
    L_D: list
    caps: list  # (kind, index or block, slack)


class GapBarrier:
    """``c * y[objective] / scale + mu * phi(y)`` for an :class:`LMIFamily`.

    Parameters
    ----------
    family : LMIFamily
    objective : int
        Index of the variable to minimise (``family.i_gamma``, or ``family.i_slack`` in phase one).
    scale : float
        The objective is divided by it (the starting gamma), so that ``mu`` is a relative weight.
    cap : float or None
        Trace caps ``<W_X, X_max> < cap * nx`` and ``<W_j, D_j> < cap * r_j`` (None: none).
    penalty : float or None
        Linear terms ``penalty * (<W_X, X_max> / nx + sum_j <W_j, D_j> / r_j)`` inside the barrier
        (weighted by ``mu`` like the rest): a soft version of the caps. They make the minimiser of
        every stage exist without a steep boundary, and vanish with ``mu``.
    cap_weights : tuple, optional
        ``(W_X, [W_j])``; identities if omitted. A change of coordinates transforms the weights
        (:meth:`with_family`), so that the caps stay where they were.
    """

    def __init__(self, family: LMIFamily, *, objective: int, scale: float = 1.0, cap: float | None = None,
                 penalty: float | None = None, cap_weights=None):
        self.family = family
        self.objective = int(objective)
        self.scale = float(scale)
        self.cap = None if cap is None else float(cap)
        self.penalty = None if penalty is None else float(penalty)
        if cap_weights is None:
            cap_weights = (np.eye(family.nx), [np.eye(r) for r in family.sizes])
        self.cap_weights = (np.asarray(cap_weights[0], float), [np.asarray(w, float) for w in cap_weights[1]])
        self._fixed_hurwitz: bool | None = None
        # the last state computed, by (mu, y): a Newton step's linearisation is at the point its line
        # search accepted last, so it is not computed twice (the same arithmetic, the same numbers)
        self._last: tuple | None = None

    def with_family(self, family: LMIFamily, T: np.ndarray, S: list[np.ndarray]) -> "GapBarrier":
        """The same barrier for ``family``, the coordinates ``x = T x~``, ``(v, w)~ = S_j (v, w)`` of this one's.

        ``X = T^{-T} X~ T^{-1}`` and ``D_j = S_j' D~_j S_j``, so the cap weights become
        ``T^{-1} W_X T^{-T}`` and ``S_j W_j S_j'``.
        """
        Ti = np.linalg.inv(T)
        WX = Ti @ self.cap_weights[0] @ Ti.T
        WD = [Sj @ Wj @ Sj.T for Sj, Wj in zip(S, self.cap_weights[1])]
        return GapBarrier(family, objective=self.objective, scale=self.scale, cap=self.cap, penalty=self.penalty,
                          cap_weights=(0.5 * (WX + WX.T), [0.5 * (w + w.T) for w in WD]))

    def _hurwitz(self, A: np.ndarray) -> bool:
        # A does not depend on y without controller variables: check it once
        if self.family.n_theta == 0:
            if self._fixed_hurwitz is None:
                self._fixed_hurwitz = bool(np.max(np.linalg.eigvals(A).real) < 0.0) if A.size else True
            return self._fixed_hurwitz
        return bool(np.max(np.linalg.eigvals(A).real) < 0.0) if A.size else True

    # -------------------------------------------------------------- value
    def state(self, y: np.ndarray, mu: float) -> BarrierState | None:
        """The barrier's state at ``y``; ``None`` outside its domain (no certificate there)."""
        y = np.array(y, dtype=float)
        key = (float(mu), y.tobytes())
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        st = self._state(y, mu)
        self._last = (key, st)
        return st

    def _state(self, y: np.ndarray, mu: float) -> BarrierState | None:
        fam = self.family
        nx = fam.nx
        pt = fam.evaluate(y)
        total = 0.0
        L_D = []
        for d in pt.D:
            L = _chol(d)
            if L is None:
                return None
            total += _logdet(L)
            L_D.append(L)
        R = pt.Fc[nx:, nx:]
        L_R = _chol(-R)
        if L_R is None:
            return None
        total += _logdet(L_R)
        try:
            pair = riccati_pair(pt.A, pt.B, pt.Fc[:nx, :nx], pt.Fc[:nx, nx:], R, R_inverse=-_chol_inv(L_R))
        except InfeasibleError:
            return None
        L_gap = _chol(pair.X_max - pair.X_min)
        if L_gap is None or not self._hurwitz(pt.A):
            return None
        total += _logdet(L_gap)
        caps = []
        if self.cap is not None:
            WX, WD = self.cap_weights
            slack = self.cap * nx - float(np.sum(WX * pair.X_max))
            caps.append(("X", None, slack))
            for j, (d, r) in enumerate(zip(pt.D, fam.sizes)):
                caps.append(("D", j, self.cap * r - float(np.sum(WD[j] * d))))
            if any(s <= 0.0 for _, _, s in caps):
                return None
            total += sum(math.log(s) for _, _, s in caps)
        if self.penalty is not None:
            WX, WD = self.cap_weights
            total -= self.penalty * (float(np.sum(WX * pair.X_max)) / nx
                                     + sum(float(np.sum(w * d)) / r for w, d, r in zip(WD, pt.D, fam.sizes)))
        value = float(y[self.objective]) / self.scale - mu * total
        return BarrierState(point=pt, pair=pair, value=value, L_gap=L_gap, L_R=L_R, L_D=L_D, caps=caps)

    def value(self, y: np.ndarray, mu: float) -> float:
        """The barrier function, ``inf`` outside its domain."""
        st = self.state(y, mu)
        return math.inf if st is None else st.value

    # -------------------------------------------------------------- derivatives
    def linearize(self, y: np.ndarray, mu: float, *, batch: bool = False) -> "Linearization | None":
        """Value, gradient and Hessian access at ``y``; ``None`` outside the domain.

        ``batch`` prepares the Lyapunov solvers for many right-hand sides (the full Hessian).
        """
        st = self.state(y, mu)
        if st is None:
            return None
        return Linearization(self, y, mu, st, batch=batch)

    def derivatives(self, y: np.ndarray, mu: float, *, hessian: bool = True):
        """``(value, gradient, Hessian)`` at ``y`` (``value = inf`` and ``None`` outside the domain)."""
        lin = self.linearize(y, mu, batch=hessian)
        if lin is None:
            return math.inf, None, None
        return lin.value, lin.gradient, (lin.hessian() if hessian else None)

    def _cap_direction(self, j: int) -> np.ndarray:
        """Derivative of ``<W_j, D_j>`` with respect to the packed entries of ``D_j``."""
        _, _, iu = self.family.d_blocks[j]
        W = self.cap_weights[1][j]
        return np.where(iu[0] == iu[1], 1.0, 2.0) * W[iu]

class Linearization:
    """The barrier at one point: value, gradient, exact Hessian-vector products and Hessian.

    The gradient needs, for each extremal Riccati solution, the closed-loop matrix, one adjoint
    Lyapunov solve and one contraction. A Hessian-vector product differentiates that computation
    along a direction: two more Lyapunov solves per solution (with the same Schur forms) and a few
    contractions, ``O(n^3)`` whatever the number of variables. The full Hessian needs ``dX`` for
    every variable (``p`` solves) and a ``p x p`` Gram matrix.
    """

    def __init__(self, barrier: GapBarrier, y: np.ndarray, mu: float, st: BarrierState, *, batch: bool):
        self.barrier, self.y, self.mu, self.state = barrier, np.asarray(y, float), float(mu), st
        fam = barrier.family
        nx, NL, p = fam.nx, fam.NL, fam.p
        pt, pair = st.point, st.pair
        S = pt.Fc[:nx, nx:]
        self.nRi = _chol_inv(st.L_R)           # (-R)^{-1}
        self.Ri = -self.nRi
        self.P_gap = _chol_inv(st.L_gap)
        # -log det(X_max - X_min) and the cap of <W_X, X_max>: d = -tr(P_s dX_s) with these P_s
        cap_x = [s for kind, _, s in st.caps if kind == "X"]
        self.cap_x = cap_x[0] if cap_x else None
        WX = barrier.cap_weights[0]
        P_eff = {+1: self.P_gap - (WX / self.cap_x if cap_x else 0.0), -1: -self.P_gap}
        if barrier.penalty is not None:
            P_eff[+1] = P_eff[+1] - (barrier.penalty / nx) * WX
        grad = np.zeros(p)
        self.sides = {}
        for sgn, X in ((+1, pair.X_max), (-1, pair.X_min)):
            K = self.Ri @ (pt.B.T @ X + S.T)
            Ab = pt.A - pt.B @ K
            V = np.vstack([np.eye(nx), -K])
            lyap = BlockLyapunovSolver(Ab) if batch else LyapunovSolver(Ab)
            Y = lyap.adjoint(P_eff[sgn])
            Y = 0.5 * (Y + Y.T)
            W = V @ Y @ V.T
            grad += fam.contract(W, X, pt)
            self.sides[sgn] = (X, K, V, lyap, Y, W)
        self.W_R = np.zeros((NL, NL))
        self.W_R[nx:, nx:] = self.nRi
        grad += fam.contract(self.W_R, None, pt)
        self.D_inv = [_chol_inv(L) for L in st.L_D]
        for (sl, _, iu), Di in zip(fam.d_blocks, self.D_inv):
            gd = 2.0 * Di[iu]
            gd[iu[0] == iu[1]] *= 0.5
            grad[sl] -= gd
        for kind, j, s in st.caps:
            if kind == "D":
                grad[fam.d_blocks[j][0]] += barrier._cap_direction(j) / s
        if barrier.penalty is not None:
            for j, r in enumerate(fam.sizes):
                grad[fam.d_blocks[j][0]] += (barrier.penalty / r) * barrier._cap_direction(j)
        grad *= mu
        grad[barrier.objective] += 1.0 / barrier.scale
        self.value = st.value
        self.gradient = grad

    def hvp(self, v: np.ndarray) -> np.ndarray:
        """The exact Hessian-vector product ``H v``."""
        bar, fam = self.barrier, self.barrier.family
        nx = fam.nx
        m = fam.NL - nx
        pt = self.state.point
        v = np.asarray(v, float)
        Ri, nRi = self.Ri, self.nRi
        B = pt.B
        out = np.zeros(fam.p)
        pt_plus = pt_minus = None
        if fam.n_theta:
            pt_plus, pt_minus = fam.evaluate(self.y + v), fam.evaluate(self.y - v)
        first = {}
        for sgn, (X, K, V, lyap, Y, W) in self.sides.items():
            dF, dMx = fam.directional(v, X, pt)
            dX = lyap.solve((V.T @ dF @ V)[None])[0]
            dX = 0.5 * (dX + dX.T)
            dR = dF[nx:, nx:]
            dK = Ri @ (dF[nx:, :nx] + B.T @ dX - dR @ K)
            dB = np.zeros((nx, m))
            dB[:, :dMx.shape[1] - nx] = dMx[:, nx:]
            dAb = dMx[:, :nx] - dB @ K - B @ dK
            first[sgn] = (dF, dX, dK, dAb)
        dgap = first[+1][1] - first[-1][1]
        dP_gap = -self.P_gap @ dgap @ self.P_gap
        dP = {+1: dP_gap, -1: -dP_gap}
        if self.cap_x is not None:
            WX = bar.cap_weights[0]
            dslack = -float(np.sum(WX * first[+1][1]))
            dP[+1] = dP[+1] + WX * dslack / self.cap_x ** 2
        for sgn, (X, K, V, lyap, Y, W) in self.sides.items():
            dF, dX, dK, dAb = first[sgn]
            dY = lyap.adjoint(dP[sgn] - dAb @ Y - Y @ dAb.T)
            dY = 0.5 * (dY + dY.T)
            dV = np.vstack([np.zeros((nx, nx)), -dK])
            VY = V @ Y
            dW = dV @ VY.T + V @ dY @ V.T + VY @ dV.T
            out += fam.contract(dW, X, pt)
            out += fam.contract(W, dX, pt) - fam.contract(W, None, pt)
            if fam.n_theta:
                out += 0.5 * (fam.contract(W, X, pt_plus) - fam.contract(W, X, pt_minus))
        dR = first[+1][0][nx:, nx:]
        dW_R = np.zeros_like(self.W_R)
        dW_R[nx:, nx:] = nRi @ dR @ nRi
        out += fam.contract(dW_R, None, pt)
        if fam.n_theta:
            out += 0.5 * (fam.contract(self.W_R, None, pt_plus) - fam.contract(self.W_R, None, pt_minus))
        _, dD, _, _, _ = fam.unpack(v)
        for j, ((sl, _, iu), Di) in enumerate(zip(fam.d_blocks, self.D_inv)):
            dd = 2.0 * (Di @ dD[j] @ Di)[iu]
            dd[iu[0] == iu[1]] *= 0.5
            out[sl] += dd
        for kind, j, s in self.state.caps:
            if kind == "D":
                e = bar._cap_direction(j)
                out[fam.d_blocks[j][0]] += e * float(np.sum(bar.cap_weights[1][j] * dD[j])) / s ** 2
        return self.mu * out

    def hessian(self) -> np.ndarray:
        """The exact Hessian (``p`` Lyapunov solves per Riccati solution and a ``p x p`` Gram matrix)."""
        return self.mu * self._hessian(self.state, self.sides, self.Ri, self.nRi, self.P_gap, self.D_inv)

    def _hessian(self, st: BarrierState, sides, Ri, nRi, P_gap, D_inv) -> np.ndarray:
        bar = self.barrier
        fam = bar.family
        nx, NL, p = fam.nx, fam.NL, fam.p
        m = NL - nx
        pt = st.point
        H = np.zeros((p, p))
        dX = {}
        F22_all = None
        for sgn, (X, K, V, lyap, Y, W) in sides.items():
            u, v, fixed = fam.first_order(X, pt)
            nl = u.shape[0]
            Vu = (u.reshape(nl * 2, NL) @ V).reshape(nl, 2, nx)
            Vv = (v.reshape(nl * 2, NL) @ V).reshape(nl, 2, nx)
            Mk = np.matmul(np.swapaxes(Vu, 1, 2), Vv)
            Mk = Mk + np.swapaxes(Mk, 1, 2)
            Fk_fixed = np.array(fixed)
            Mk = np.concatenate([Mk, sandwich(V.T, Fk_fixed)], axis=0)
            Xk = lyap.solve(Mk)
            Xk = 0.5 * (Xk + np.swapaxes(Xk, 1, 2))
            dX[sgn] = Xk
            um, ux, vm, vx = u[:, :, nx:], u[:, :, :nx], v[:, :, nx:], v[:, :, :nx]
            umT, vmT = np.swapaxes(um, 1, 2), np.swapaxes(vm, 1, 2)
            F21 = np.concatenate([np.matmul(umT, vx) + np.matmul(vmT, ux), Fk_fixed[:, nx:, :nx]], axis=0)
            F22 = np.concatenate([np.matmul(umT, vm) + np.matmul(vmT, um), Fk_fixed[:, nx:, nx:]], axis=0)
            F22_all = F22
            BX = np.swapaxes((Xk.reshape(p * nx, nx) @ pt.B).reshape(p, nx, m), 1, 2)
            Uk = BX + F21 - (F22.reshape(p * m, m) @ K).reshape(p, m, nx)
            # -2 tr(U_k Y U_l' R^{-1}) from the second derivative of the Schur complement
            UY = (Uk.reshape(p * m, nx) @ Y).reshape(p, -1)
            RU = np.swapaxes((np.swapaxes(Uk, 1, 2).reshape(p * nx, m) @ Ri).reshape(p, nx, m), 1, 2).reshape(p, -1)
            T2 = UY @ RU.T
            C = fam.mixed(W, Xk)
            H += C + C.T + fam.second(W, pt) - (T2 + T2.T)
        # Gram terms of the log-determinants: tr(P dX_k P dX_l)
        iu, wt = _upper(nx)
        Gk = sandwich(psd_sqrt(P_gap, floor_rel=0.0), dX[+1] - dX[-1]).reshape(p, -1)[:, iu] * wt
        H += Gk @ Gk.T
        for kind, _, s in st.caps:
            if kind == "X":
                tr = np.einsum("kij,ij->k", dX[+1], bar.cap_weights[0])
                H += np.outer(tr, tr) / s ** 2
        # -log det(-R): tr(nRi R_k nRi R_l) + tr(nRi R_kl)
        iu2, w2 = _upper(m)
        Gr = sandwich(psd_sqrt(nRi, floor_rel=0.0), F22_all).reshape(p, -1)[:, iu2] * w2
        W_R = np.zeros((NL, NL))
        W_R[nx:, nx:] = nRi
        H += Gr @ Gr.T + fam.second(W_R, pt)
        # -log det D_j and the D caps
        for (sl, r, iud), Di in zip(fam.d_blocks, D_inv):
            nvar = len(iud[0])
            Eb = np.zeros((nvar, r, r))
            Eb[np.arange(nvar), iud[0], iud[1]] = 1.0
            Eb[np.arange(nvar), iud[1], iud[0]] = 1.0
            iu3, w3 = _upper(r)
            Ge = sandwich(psd_sqrt(Di, floor_rel=0.0), Eb).reshape(nvar, -1)[:, iu3] * w3
            H[sl, sl] += Ge @ Ge.T
        for kind, j, s in st.caps:
            if kind == "D":
                sl = fam.d_blocks[j][0]
                e = bar._cap_direction(j)
                H[sl, sl] += np.outer(e, e) / s ** 2
        return 0.5 * (H + H.T)

