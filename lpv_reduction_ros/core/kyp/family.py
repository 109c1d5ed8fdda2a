"""The certified-bound LMI as a family ``F(X, y)`` over the variables ``y`` that remain once ``X`` is eliminated.

The closed-loop system matrix is affine in the free entries ``theta`` of a controller (empty for a
fixed system, see :mod:`..reduction.closed_loop`)::

    M(theta) = M0 + L Theta R,    rows [x', v, z],  columns [x, w, d]

and the bound LMI of :mod:`..analysis` (slots ``[x, w, d, z]``, ``N_L = nx + q + nd + nz``)::

    F(X, y) = E'X Abar + Abar'X E + Fc(y),        Abar = [Mx, 0],  E = [I, 0]

with ``y = (theta_free, D_j upper triangles, G_j strict upper triangles, gamma[, s])``. ``Fc`` is
quadratic in ``theta`` (through ``Mv' D Mv``) and affine in the multipliers. ``s`` (optional) is
the phase-one slack ``F - s J_w``, ``J_w`` the identity on the ``w`` slots. In KYP form
``A = Mx[:, :nx]``, ``B = [Mx[:, nx:], 0]``, ``Q, S, R`` the blocks of ``Fc``.

Every first derivative ``dF/dy_k`` (at a given ``X``) is a sum of at most two symmetric rank-two
terms ``u v' + v u'`` for ``theta``, ``D`` and ``G``, and a fixed diagonal matrix for ``gamma`` and
``s``; this module provides them, their contractions ``tr(W dF/dy_k)`` and the constant second
derivatives, which is all the barrier of :mod:`.barrier` needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import ModelValidationError
from ..lft import Block

__all__ = ["LMIFamily", "FamilyPoint"]


@dataclass(frozen=True, eq=False)
class FamilyPoint:
    """The family evaluated at ``y``: KYP data and the matrices the derivatives need."""

    y: np.ndarray
    theta: np.ndarray
    D: tuple[np.ndarray, ...]
    G: tuple[np.ndarray, ...]
    gamma: float
    slack: float
    Dm: np.ndarray
    Gm: np.ndarray
    M: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Fc: np.ndarray


class LMIFamily:
    """``F(X, y)`` for a closed loop ``M0 + L Theta R`` (or a fixed system: ``L``, ``R`` empty).

    Parameters
    ----------
    M0, L, R : ndarray
        The closed-loop system matrix map (rows ``[x', v, z]``, columns ``[x, w, d]``).
    nx, nz, nd : int
        States, performance outputs and performance inputs.
    blocks : tuple of Block
        One repeated block per parameter (merged channels), in channel order.
    free : ndarray of bool, optional
        Mask of the free entries of ``Theta`` (shape ``(L.shape[1], R.shape[0])``); none if omitted.
    values : ndarray, optional
        Values of ``Theta``'s fixed entries.
    slack : bool
        Include the phase-one slack ``s`` as the last variable.
    """

    def __init__(self, M0, L, R, *, nx: int, nz: int, nd: int, blocks: tuple[Block, ...], free=None, values=None,
                 slack: bool = False, controller_channels: int = 0, n_controls: int = 0, n_measurements: int = 0):
        self.M0, self.L, self.R = np.asarray(M0, float), np.asarray(L, float), np.asarray(R, float)
        self.nx, self.nz, self.nd = int(nx), int(nz), int(nd)
        self.blocks = tuple(blocks)
        self.sizes = [b.size for b in self.blocks]
        self.q = int(sum(self.sizes))
        self.n = self.nx + self.q + self.nd
        self.NL = self.n + self.nz
        if self.M0.shape != (self.nx + self.q + self.nz, self.n):
            raise ModelValidationError(f"family: M0 has shape {self.M0.shape}, expected {(self.nx + self.q + self.nz, self.n)}")
        tshape = (self.L.shape[1], self.R.shape[0])
        self.free = np.zeros(tshape, dtype=bool) if free is None else np.asarray(free, dtype=bool)
        self.values = np.zeros(tshape) if values is None else np.asarray(values, float)
        self.k_idx, self.l_idx = np.nonzero(self.free)
        self.n_theta = len(self.k_idx)
        offs = np.cumsum([0] + self.sizes)
        self.iu_d = [np.triu_indices(r) for r in self.sizes]
        self.iu_g = [np.triu_indices(r, 1) for r in self.sizes]
        self.da = np.concatenate([offs[j] + iu[0] for j, iu in enumerate(self.iu_d)] or [np.zeros(0, int)]).astype(int)
        self.db = np.concatenate([offs[j] + iu[1] for j, iu in enumerate(self.iu_d)] or [np.zeros(0, int)]).astype(int)
        self.ga = np.concatenate([offs[j] + iu[0] for j, iu in enumerate(self.iu_g)] or [np.zeros(0, int)]).astype(int)
        self.gb = np.concatenate([offs[j] + iu[1] for j, iu in enumerate(self.iu_g)] or [np.zeros(0, int)]).astype(int)
        n_d, n_g = len(self.da), len(self.ga)
        self.sl_theta = slice(0, self.n_theta)
        self.sl_d = slice(self.n_theta, self.n_theta + n_d)
        self.sl_g = slice(self.sl_d.stop, self.sl_d.stop + n_g)
        self.i_gamma = self.sl_g.stop
        self.q_controller = int(controller_channels)
        self.n_controls, self.n_measurements = int(n_controls), int(n_measurements)
        self.has_slack = bool(slack)
        self.i_slack = self.i_gamma + 1 if slack else None
        self.p = self.i_gamma + 1 + int(slack)
        self.n_lowrank = self.sl_g.stop  # theta, D, G: rank-two factors; gamma, s: fixed matrices
        # per-block views of the D variables (for the barrier of D_j > 0)
        self.d_blocks = []
        k = self.sl_d.start
        for r, iu in zip(self.sizes, self.iu_d):
            self.d_blocks.append((slice(k, k + len(iu[0])), r, iu))
            k += len(iu[0])
        self._Rt = np.zeros((self.R.shape[0], self.NL))
        self._Rt[:, :self.n] = self.R
        self._gamma_slots = np.arange(self.nx + self.q, self.NL)
        self._w_slots = np.arange(self.nx, self.nx + self.q)

    # -------------------------------------------------------------- construction
    @classmethod
    def for_system(cls, sys, *, slack: bool = False) -> "LMIFamily":
        """The family of a fixed (merged-block) LFT system: ``y = (D, G, gamma[, s])``."""
        M0 = sys.system_matrix()
        return cls(M0, np.zeros((M0.shape[0], 0)), np.zeros((0, M0.shape[1])), nx=sys.nx, nz=sys.ny, nd=sys.nu,
                   blocks=sys.blocks, slack=slack)

    @classmethod
    def for_closed_loop(cls, cl_map, structure) -> "LMIFamily":
        """The family of a :class:`~..reduction.closed_loop.ClosedLoopMap` in its current coordinates."""
        sh = structure.shape
        return cls(cl_map.M0, cl_map.L, cl_map.R, nx=cl_map.nx, nz=cl_map.nz, nd=cl_map.nd, blocks=cl_map.blocks,
                   free=structure.free, values=structure.values, controller_channels=sh.q, n_controls=sh.n_ctrl,
                   n_measurements=sh.n_meas)

    # -------------------------------------------------------------- packing
    def theta(self, y: np.ndarray) -> np.ndarray:
        out = self.values.copy()
        out[self.free] = y[self.sl_theta]
        return out

    def unpack(self, y: np.ndarray):
        """``(theta, D blocks, G blocks, gamma, slack)``."""
        D, G = [], []
        k = self.sl_d.start
        for r, iu in zip(self.sizes, self.iu_d):
            d = np.zeros((r, r))
            d[iu] = y[k:k + len(iu[0])]
            D.append(d + np.triu(d, 1).T)
            k += len(iu[0])
        for r, iu in zip(self.sizes, self.iu_g):
            g = np.zeros((r, r))
            g[iu] = y[k:k + len(iu[0])]
            G.append(g - g.T)
            k += len(iu[0])
        slack = float(y[self.i_slack]) if self.has_slack else 0.0
        return self.theta(y), tuple(D), tuple(G), float(y[self.i_gamma]), slack

    def pack(self, theta, D, G, gamma: float, slack: float = 0.0) -> np.ndarray:
        parts = [np.asarray(theta, float)[self.free]]
        parts += [np.asarray(d, float)[iu] for d, iu in zip(D, self.iu_d)]
        parts += [np.asarray(g, float)[iu] for g, iu in zip(G, self.iu_g)]
        parts.append(np.array([gamma], float))
        if self.has_slack:
            parts.append(np.array([slack], float))
        return np.concatenate(parts)

    def congruence(self, V: np.ndarray, S: list[np.ndarray], *, dual: bool) -> np.ndarray:
        """Rows of ``V`` in the coordinates ``D~_j = S_j^-T D_j S_j^-1``, ``G~_j = S_j^-T G_j S_j^-1`` (gamma,
        slack unchanged): the re-centring of :func:`..analysis.riccati.recentre_step`.

        ``dual=False``: directions (``dD~ = S^-T dD S^-1``); ``dual=True``: gradients, the derivatives
        of a function with respect to ``y`` (matrix gradient ``S Gamma S'``), so that the pairing
        ``g' s`` and curvature pairs ``(s, H s)`` are carried exactly (a change of coordinates does
        not change the barrier but by a constant). Fixed systems only (no controller entries).
        """
        if self.n_theta:
            raise ModelValidationError("family congruence: only for families without controller entries")
        V = np.atleast_2d(np.asarray(V, float))
        out = V.copy()
        for j, (Sj, r) in enumerate(zip(S, self.sizes)):
            T = np.asarray(Sj, float) if dual else np.linalg.inv(np.asarray(Sj, float)).T
            sl, _, iu = self.d_blocks[j]
            off = iu[0] != iu[1]
            M = np.zeros((len(V), r, r))
            vals = V[:, sl] / np.where(off, 2.0, 1.0) if dual else V[:, sl]
            M[:, iu[0], iu[1]] = vals
            M[:, iu[1], iu[0]] = vals
            Mt = T @ M @ T.T
            out[:, sl] = Mt[:, iu[0], iu[1]] * (np.where(off, 2.0, 1.0) if dual else 1.0)
            ig = self.iu_g[j]
            if len(ig[0]):
                k = self.sl_g.start + sum(len(u[0]) for u in self.iu_g[:j])
                gs = slice(k, k + len(ig[0]))
                vals = 0.5 * V[:, gs] if dual else V[:, gs]
                M = np.zeros((len(V), r, r))
                M[:, ig[0], ig[1]] = vals
                M[:, ig[1], ig[0]] = -vals
                Mt = T @ M @ T.T
                out[:, gs] = Mt[:, ig[0], ig[1]] * (2.0 if dual else 1.0)
        return out

    def variable_groups(self) -> list[np.ndarray]:
        """Index groups of variables of one kind (for diagonal scaling): each matrix of ``Theta``,
        per block the diagonal and off-diagonal entries of ``D_j`` and the entries of ``G_j``,
        ``gamma``, the slack."""
        groups = []
        if self.n_theta:
            rows = np.cumsum([0, self.L.shape[1] - self.q_controller - self.n_controls, self.q_controller])
            cols = np.cumsum([0, self.R.shape[0] - self.q_controller - self.n_measurements, self.q_controller])
            ri = np.searchsorted(rows[1:], self.k_idx, side="right")
            ci = np.searchsorted(cols[1:], self.l_idx, side="right")
            for a in range(3):
                for b in range(3):
                    idx = np.flatnonzero((ri == a) & (ci == b))
                    if idx.size:
                        groups.append(idx)
        for sl, _, iu in self.d_blocks:
            idx = np.arange(sl.start, sl.stop)
            diag = iu[0] == iu[1]
            groups += [g for g in (idx[diag], idx[~diag]) if g.size]
        k = self.sl_g.start
        for iu in self.iu_g:
            if len(iu[0]):
                groups.append(np.arange(k, k + len(iu[0])))
            k += len(iu[0])
        groups.append(np.array([self.i_gamma]))
        if self.has_slack:
            groups.append(np.array([self.i_slack]))
        return groups

    # -------------------------------------------------------------- evaluation
    def lmi(self, M, X, Dm, Gm, gamma: float, slack: float = 0.0) -> np.ndarray:
        """``F(X, y)`` from the closed-loop matrix ``M`` (slots ``[x, w, d, z]``)."""
        nx, q, n = self.nx, self.q, self.n
        F = np.zeros((self.NL, self.NL))
        Mx, Mv, Mz = M[:nx], M[nx:nx + q], M[nx + q:]
        if X is not None:
            XM = X @ Mx
            F[:nx, :n] += XM
            F[:n, :nx] += XM.T
        if q:
            F[:n, :n] += Mv.T @ (Dm @ Mv)
            F[nx:nx + q, nx:nx + q] -= Dm
            GM = Gm @ Mv
            F[nx:nx + q, :n] += GM
            F[:n, nx:nx + q] += GM.T
            if slack:
                F[self._w_slots, self._w_slots] -= slack
        F[n:, :n] = Mz
        F[:n, n:] = Mz.T
        F[self._gamma_slots, self._gamma_slots] -= gamma
        return F

    def evaluate(self, y: np.ndarray) -> FamilyPoint:
        theta, D, G, gamma, slack = self.unpack(y)
        Dm = sla.block_diag(*D) if D else np.zeros((0, 0))
        Gm = sla.block_diag(*G) if G else np.zeros((0, 0))
        M = self.M0 + self.L @ theta @ self.R if self.n_theta else self.M0
        nx = self.nx
        A = M[:nx, :nx]
        B = np.zeros((nx, self.NL - nx))
        B[:, :self.n - nx] = M[:nx, nx:]
        Fc = self.lmi(M, None, Dm, Gm, gamma, slack)
        return FamilyPoint(y=y, theta=theta, D=D, G=G, gamma=gamma, slack=slack, Dm=Dm, Gm=Gm, M=M, A=A, B=B, Fc=Fc)

    # -------------------------------------------------------------- first derivatives
    def _theta_rows(self, X, pt: FamilyPoint) -> np.ndarray:
        """``U`` (N_L x columns of L): ``dF/dTheta_ab = U[:, a] Rt[b]' + Rt[b] U[:, a]'``."""
        nx, q, n = self.nx, self.q, self.n
        U = np.zeros((self.NL, self.L.shape[1]))
        if not self.n_theta:
            return U
        if X is not None:
            U[:nx] += X @ self.L[:nx]
        if q:
            Lv = self.L[nx:nx + q]
            Mv = pt.M[nx:nx + q]
            U[:n] += Mv.T @ (pt.Dm @ Lv)
            U[nx:nx + q] += pt.Gm @ Lv
        U[n:] += self.L[nx + q:]
        return U

    def _v_rows(self, pt: FamilyPoint) -> np.ndarray:
        Lrows = np.zeros((self.q, self.NL))
        Lrows[:, :self.n] = pt.M[self.nx:self.nx + self.q]
        return Lrows

    def first_order(self, X, pt: FamilyPoint):
        """``(u, v)`` of shape ``(n_lowrank, 2, N_L)`` and the fixed derivatives ``(dF/dgamma[, dF/ds])``.

        For ``k < n_lowrank``: ``dF/dy_k = sum_i u_ki v_ki' + v_ki u_ki'`` at ``X``.
        """
        nx, NL = self.nx, self.NL
        u = np.zeros((self.n_lowrank, 2, NL))
        v = np.zeros((self.n_lowrank, 2, NL))
        if self.n_theta:
            U = self._theta_rows(X, pt)
            u[self.sl_theta, 0] = U[:, self.k_idx].T
            v[self.sl_theta, 0] = self._Rt[self.l_idx]
        if self.q:
            Lrows = self._v_rows(pt)
            Ew = np.zeros((self.q, NL))
            Ew[np.arange(self.q), nx + np.arange(self.q)] = 1.0
            sc = np.where(self.da == self.db, 0.5, 1.0)[:, None]
            u[self.sl_d, 0] = Lrows[self.da] * sc
            v[self.sl_d, 0] = Lrows[self.db]
            u[self.sl_d, 1] = -Ew[self.da] * sc
            v[self.sl_d, 1] = Ew[self.db]
            u[self.sl_g, 0] = Ew[self.ga]
            v[self.sl_g, 0] = Lrows[self.gb]
            u[self.sl_g, 1] = -Ew[self.gb]
            v[self.sl_g, 1] = Lrows[self.ga]
        return u, v, self.fixed_derivatives()

    def fixed_derivatives(self) -> list[np.ndarray]:
        """``dF/dgamma`` (and ``dF/ds``): diagonal matrices independent of ``X`` and ``y``."""
        dg = np.zeros((self.NL, self.NL))
        dg[self._gamma_slots, self._gamma_slots] = -1.0
        out = [dg]
        if self.has_slack:
            ds = np.zeros((self.NL, self.NL))
            ds[self._w_slots, self._w_slots] = -1.0
            out.append(ds)
        return out

    def contract(self, W: np.ndarray, X, pt: FamilyPoint) -> np.ndarray:
        """``tr(W dF/dy_k)`` at ``X`` for every variable (``W`` symmetric)."""
        g = np.zeros(self.p)
        nx, q = self.nx, self.q
        if self.n_theta:
            U = self._theta_rows(X, pt)
            T = U.T @ W @ self._Rt.T
            g[self.sl_theta] = 2.0 * T[self.k_idx, self.l_idx]
        if q:
            Lrows = self._v_rows(pt)
            WL = W @ Lrows.T
            Z = Lrows @ WL - W[nx:nx + q, nx:nx + q]
            g[self.sl_d] = np.where(self.da == self.db, 1.0, 2.0) * Z[self.da, self.db]
            Yg = WL[nx:nx + q]  # (W Lrows')[w rows]: Y[a, b] = W_wa . Lv_b
            g[self.sl_g] = 2.0 * (Yg[self.ga, self.gb] - Yg[self.gb, self.ga])
        g[self.i_gamma] = -float(np.trace(W[nx + q:, nx + q:]))
        if self.has_slack:
            g[self.i_slack] = -float(np.trace(W[nx:nx + q, nx:nx + q]))
        return g

    def directional(self, v: np.ndarray, X, pt: FamilyPoint) -> tuple[np.ndarray, np.ndarray]:
        """``(dF, dAbar_x)``: ``sum_k v_k dF/dy_k`` at ``X`` and the change of ``Mx`` (``A``, ``B`` rows)."""
        nx, q, n = self.nx, self.q, self.n
        _, dD, dG, dgamma, ds = self.unpack(v)
        dDm = sla.block_diag(*dD) if dD else np.zeros((0, 0))
        dGm = sla.block_diag(*dG) if dG else np.zeros((0, 0))
        dF = self.lmi(pt.M, None, dDm, dGm, dgamma, ds)
        dF[n:, :n] = 0.0
        dF[:n, n:] = 0.0
        dMx = np.zeros((nx, n))
        if self.n_theta:
            dtheta = np.zeros_like(self.values)
            dtheta[self.free] = v[self.sl_theta]
            dM = self.L @ dtheta @ self.R
            dMx = dM[:nx]
            C = np.zeros((self.NL, n))   # dF = C E_n + E_n' C' (columns :n)
            if X is not None:
                C[:nx] += X @ dMx
            if q:
                dMv = dM[nx:nx + q]
                Mv = pt.M[nx:nx + q]
                C[:n] += Mv.T @ (pt.Dm @ dMv)
                C[nx:nx + q] += pt.Gm @ dMv
            C[n:] += dM[nx + q:]
            dF[:, :n] += C
            dF[:n, :] += C.T
        return dF, dMx

    # -------------------------------------------------------------- second derivatives
    def mixed(self, W: np.ndarray, Xs: np.ndarray) -> np.ndarray:
        """``C[k, l] = tr(W d^2F/dy_k dX [X_l])`` for the stack ``Xs`` (nonzero rows: ``theta``)."""
        C = np.zeros((self.p, Xs.shape[0]))
        if not self.n_theta:
            return C
        nx = self.nx
        Lx = self.L[:nx]
        RWE = self._Rt @ W[:, :nx]
        pl = Xs.shape[0]
        XL = (Xs.reshape(pl * nx, nx) @ Lx).reshape(pl, nx, -1)
        T = (RWE @ np.swapaxes(XL, 0, 1).reshape(nx, -1)).reshape(RWE.shape[0], pl, -1)
        C[self.sl_theta] = 2.0 * T[self.l_idx, :, self.k_idx]
        return C

    def second(self, W: np.ndarray, pt: FamilyPoint) -> np.ndarray:
        """``tr(W d^2Fc/dy_k dy_l)`` (theta-theta, theta-D, theta-G; everything else is affine)."""
        C = np.zeros((self.p, self.p))
        if not (self.n_theta and self.q):
            return C
        nx, q, n = self.nx, self.q, self.n
        k_idx, l_idx, kt = self.k_idx, self.l_idx, self.n_theta
        Lv = self.L[nx:nx + q]
        Mv = pt.M[nx:nx + q]
        Rm = self.R
        Wn = W[:n, :n]
        LDL = Lv.T @ pt.Dm @ Lv
        RWR = Rm @ Wn @ Rm.T
        C[:kt, :kt] = 2.0 * LDL[np.ix_(k_idx, k_idx)] * RWR[np.ix_(l_idx, l_idx)].T
        lamv = Lv[:, k_idx]
        sig = (Mv @ Wn @ Rm.T)[:, l_idx]
        a, b = self.da, self.db
        bd = lamv[a] * sig[b] + lamv[b] * sig[a]
        bd[a == b] *= 0.5
        C[:kt, self.sl_d] = 2.0 * bd.T
        tau = (Rm @ W[:n, nx:nx + q])[l_idx].T
        a, b = self.ga, self.gb
        C[:kt, self.sl_g] = 2.0 * (tau[a] * lamv[b] - tau[b] * lamv[a]).T
        return np.triu(C, 1) + np.triu(C, 1).T + np.diag(np.diag(C))
