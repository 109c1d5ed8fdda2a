"""Affine closed-loop map and the certified-bound LMI of a fixed-structure LFT "controller".

For a generalized plant ``P`` (inputs ``[w_P, d, u_c]``, outputs ``[v_P, z, y_m]``) with
``D_22 = 0`` and an LFT controller ``K`` with system matrix::

    Theta = [[A_K, Bw_K, Bu_K], [Cv_K, Dvw_K, Dvu_K], [Cy_K, Dyw_K, Dyu_K]]

(mapping ``[x_K; w_K; y_m]`` to ``[x_K'; v_K; u_c]``), the closed loop ``F_l(P, K)`` has the system
matrix ``M_cl = M0 + L Theta R`` over columns ``[x_P, x_K, w_P, w_K, d]`` and rows
``[x_P', x_K', v_P, v_K, z]``: affine in ``Theta``. The certified-bound LMI of
:mod:`lpv_reduction_ros.core.analysis` is affine in ``(X, D, G, gamma)`` for fixed ``Theta`` and
affine in ``Theta`` (after a Schur complement) for fixed multipliers; this module evaluates it and
the derivatives of ``tr(W F)`` with respect to every variable, which serve both the dual-based
gradient of the SDP optimum (``W`` = dual matrix) and barrier methods (``W = (-F)^{-1}``).

Delta channels of the same parameter are merged (P's and K's channels of a parameter form one
repeated block), and the maps may be expressed in preconditioned coordinates (state ``x = T x~``,
channels ``v~ = S v``), which leaves ``Theta`` untouched, so masks on K are preserved exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import ModelValidationError
from ..lft import Block, LFTSystem, Parameter
from ..interconnections import unite_parameters

__all__ = ["ControllerShape", "ClosedLoopMap", "theta_from_system", "system_from_theta"]


@dataclass(frozen=True)
class ControllerShape:
    """Sizes and parameter blocks of an LFT controller."""

    order: int
    n_meas: int
    n_ctrl: int
    parameters: tuple[Parameter, ...]
    blocks: tuple[Block, ...]

    @property
    def q(self) -> int:
        return sum(b.size for b in self.blocks)

    @property
    def theta_shape(self) -> tuple[int, int]:
        return (self.order + self.q + self.n_ctrl, self.order + self.q + self.n_meas)


def theta_from_system(K: LFTSystem) -> np.ndarray:
    """The controller system matrix ``Theta`` of ``K``."""
    return K.system_matrix()


def system_from_theta(theta: np.ndarray, shape: ControllerShape) -> LFTSystem:
    """The LFT controller with system matrix ``theta``."""
    n, q = shape.order, shape.q
    r1, r2 = n, n + q
    c1, c2 = n, n + q
    T = np.asarray(theta, dtype=float)
    return LFTSystem(A=T[:r1, :c1], Bw=T[:r1, c1:c2], Bu=T[:r1, c2:], Cv=T[r1:r2, :c1], Dvw=T[r1:r2, c1:c2],
                     Dvu=T[r1:r2, c2:], Cy=T[r2:, :c1], Dyw=T[r2:, c1:c2], Dyu=T[r2:, c2:],
                     parameters=shape.parameters, blocks=shape.blocks)


class ClosedLoopMap:
    """``M_cl(Theta) = M0 + L Theta R`` with merged delta channels, plus the bound LMI.

    Parameters
    ----------
    plant : LFTSystem
        Generalized plant; its last ``n_meas`` outputs are measurements and its last ``n_ctrl``
        inputs are controls. ``D_22`` must be zero (then the closed loop is affine in Theta).
    shape : ControllerShape
    """

    def __init__(self, plant: LFTSystem, shape: ControllerShape):
        nm, nc = shape.n_meas, shape.n_ctrl
        if nm > plant.ny or nc > plant.nu:
            raise ModelValidationError("closed loop: the plant has fewer outputs/inputs than measurements/controls")
        nz, nd = plant.ny - nm, plant.nu - nc
        D22 = plant.Dyu[nz:, nd:]
        if np.any(D22 != 0.0):
            raise ModelValidationError("closed loop: D_22 of the generalized plant must be zero for fixed-structure synthesis")
        self.plant, self.shape = plant, shape
        nxp, qp, nk, qk = plant.nx, plant.nw, shape.order, shape.q
        self.nx, self.nz, self.nd = nxp + nk, nz, nd
        self.parameters = unite_parameters(plant, LFTSystem(
            A=np.zeros((0, 0)), Bw=np.zeros((0, 0)), Bu=np.zeros((0, 0)), Cv=np.zeros((0, 0)), Dvw=np.zeros((0, 0)),
            Dvu=np.zeros((0, 0)), Cy=np.zeros((0, 0)), Dyw=np.zeros((0, 0)), Dyu=np.zeros((0, 0)),
            parameters=shape.parameters, blocks=()))
        # channel order after merging: per parameter (closed-loop parameter order), P's then K's channels
        blocks_cl = plant.blocks + shape.blocks
        offsets = np.cumsum([0] + [b.size for b in blocks_cl])
        perm, merged = [], []
        for p in self.parameters:
            size = 0
            for i, b in enumerate(blocks_cl):
                if b.parameter == p.name:
                    perm.extend(range(offsets[i], offsets[i + 1]))
                    size += b.size
            if size:
                merged.append(Block(p.name, size))
        self.perm = np.array(perm, dtype=int)
        self.blocks = tuple(merged)
        self.q = qp + qk
        # M0, L, R in the unmerged order, then permuted
        ncols = self.nx + self.q + nd
        nrows = self.nx + self.q + nz
        cx = slice(0, nxp)
        ck = slice(nxp, nxp + nk)
        cwp = slice(self.nx, self.nx + qp)
        cwk = slice(self.nx + qp, self.nx + self.q)
        cd = slice(self.nx + self.q, ncols)
        rx, rk, rvp, rvk, rz = cx, ck, cwp, cwk, slice(self.nx + self.q, nrows)
        P = plant
        M0 = np.zeros((nrows, ncols))
        M0[rx, cx], M0[rx, cwp], M0[rx, cd] = P.A, P.Bw, P.Bu[:, :nd]
        M0[rvp, cx], M0[rvp, cwp], M0[rvp, cd] = P.Cv, P.Dvw, P.Dvu[:, :nd]
        M0[rz, cx], M0[rz, cwp], M0[rz, cd] = P.Cy[:nz], P.Dyw[:nz], P.Dyu[:nz, :nd]
        tr, tc = shape.theta_shape
        L = np.zeros((nrows, tr))
        L[rx, nk + qk:] = P.Bu[:, nd:]
        L[rk, :nk] = np.eye(nk)
        L[rvp, nk + qk:] = P.Dvu[:, nd:]
        L[rvk, nk:nk + qk] = np.eye(qk)
        L[rz, nk + qk:] = P.Dyu[:nz, nd:]
        R = np.zeros((tc, ncols))
        R[:nk, ck] = np.eye(nk)
        R[nk:nk + qk, cwk] = np.eye(qk)
        R[nk + qk:, cx] = P.Cy[nz:]
        R[nk + qk:, cwp] = P.Dyw[nz:]
        R[nk + qk:, cd] = P.Dyu[nz:, :nd]
        # merge: permute w columns and v rows
        colp = np.concatenate([np.arange(self.nx), self.nx + self.perm, np.arange(self.nx + self.q, ncols)])
        rowp = np.concatenate([np.arange(self.nx), self.nx + self.perm, np.arange(self.nx + self.q, nrows)])
        self._M0, self._L, self._R = M0[np.ix_(rowp, colp)], L[rowp], R[:, colp]
        self.set_preconditioner(np.eye(self.nx), [np.eye(b.size) for b in self.blocks])

    # -------------------------------------------------------------- coordinates
    def set_preconditioner(self, T: np.ndarray, S: list[np.ndarray]) -> None:
        """Express the maps in coordinates ``x = T x~`` and ``v~ = S v`` (``S`` per merged block)."""
        self.T = np.array(T, dtype=float)
        self.S = [np.array(s, dtype=float) for s in S]
        Sm = sla.block_diag(*self.S) if self.S else np.zeros((0, 0))
        Tinv = np.linalg.inv(self.T)
        Sinv = np.linalg.inv(Sm) if self.q else Sm
        row = sla.block_diag(Tinv, Sm, np.eye(self.nz))
        col = sla.block_diag(self.T, Sinv, np.eye(self.nd))
        self.M0 = row @ self._M0 @ col
        self.L = row @ self._L
        self.R = self._R @ col

    def to_original(self, X: np.ndarray, D: list[np.ndarray], G: list[np.ndarray]):
        """Multipliers in the original coordinates from preconditioned ones."""
        Tinv = np.linalg.inv(self.T)
        Xo = Tinv.T @ X @ Tinv
        Do = [s.T @ d @ s for s, d in zip(self.S, D)]
        Go = [s.T @ g @ s for s, g in zip(self.S, G)]
        return 0.5 * (Xo + Xo.T), Do, Go

    def to_preconditioned(self, X: np.ndarray, D: list[np.ndarray], G: list[np.ndarray]):
        """Inverse of :meth:`to_original`."""
        Xp = self.T.T @ X @ self.T
        Si = [np.linalg.inv(s) for s in self.S]
        Dp = [si.T @ d @ si for si, d in zip(Si, D)]
        Gp = [si.T @ g @ si for si, g in zip(Si, G)]
        return 0.5 * (Xp + Xp.T), Dp, Gp

    # -------------------------------------------------------------- closed loop
    def closed_loop_matrix(self, theta: np.ndarray) -> np.ndarray:
        return self.M0 + self.L @ theta @ self.R

    def closed_loop_system(self, theta: np.ndarray) -> LFTSystem:
        """The closed loop in ORIGINAL coordinates as an LFTSystem with merged blocks."""
        M = self._M0 + self._L @ theta @ self._R
        nx, q = self.nx, self.q
        return LFTSystem(A=M[:nx, :nx], Bw=M[:nx, nx:nx + q], Bu=M[:nx, nx + q:], Cv=M[nx:nx + q, :nx],
                         Dvw=M[nx:nx + q, nx:nx + q], Dvu=M[nx:nx + q, nx + q:], Cy=M[nx + q:, :nx],
                         Dyw=M[nx + q:, nx:nx + q], Dyu=M[nx + q:, nx + q:], parameters=self.parameters,
                         blocks=self.blocks)

    @property
    def lmi_size(self) -> int:
        return self.nx + self.q + self.nd + self.nz

    def lmi(self, theta, X, Dm, Gm, gamma) -> np.ndarray:
        """The bound LMI matrix (order: x, w, d, z-slot) in the current coordinates."""
        return self._lmi_from_M(self.closed_loop_matrix(theta), X, Dm, Gm, gamma)

    def _lmi_from_M(self, M, X, Dm, Gm, gamma) -> np.ndarray:
        nx, q, nd, nz = self.nx, self.q, self.nd, self.nz
        n = nx + q + nd
        Mx, Mv, Mz = M[:nx], M[nx:nx + q], M[nx + q:]
        F = np.zeros((n + nz, n + nz))
        XM = X @ Mx
        F[:nx, :n] += XM
        F[:n, :nx] += XM.T
        if q:
            DMv = Dm @ Mv
            F[:n, :n] += Mv.T @ DMv
            F[nx:nx + q, nx:nx + q] -= Dm
            GMv = Gm @ Mv
            F[nx:nx + q, :n] += GMv
            F[:n, nx:nx + q] += GMv.T
        F[n:, :n] = Mz
        F[:n, n:] = Mz.T
        idx = np.arange(nx + q, n + nz)
        F[idx, idx] -= gamma
        return F

    def gradients(self, W, theta, X, Dm, Gm):
        """Partial derivatives of ``tr(W F)`` w.r.t. ``Theta``, ``X``, ``D``, ``G`` and ``gamma``.

        ``W`` is symmetric. The returned ``dX`` is symmetric; ``dD`` and ``dG`` are full q x q
        matrices (the caller restricts them to the block structure, symmetric / skew parts).
        """
        nx, q, nd = self.nx, self.q, self.nd
        n = nx + q + nd
        M = self.closed_loop_matrix(theta)
        Mv = M[nx:nx + q]
        Wn = W[:n, :n]
        Wx = W[:nx, :n]           # rows x of W over (x, w, d)
        Ww = W[nx:nx + q, :n]
        Wz = W[n:, :n]
        # d/dM of tr(W F):  Mx: 2 X W_x ; Mv: 2 D Mv Wn + 2 G' W_w ; Mz: 2 W_z
        gM = np.zeros_like(M)
        gM[:nx] = 2.0 * X @ Wx
        if q:
            gM[nx:nx + q] = 2.0 * (Dm @ Mv @ Wn) + 2.0 * (Gm.T @ Ww)
        gM[nx + q:] = 2.0 * Wz
        gtheta = self.L.T @ gM @ self.R.T
        Mx = M[:nx]
        H = Wx @ Mx.T  # tr(W (E_x' X Mx + Mx' X E_x)) = 2 tr(Mx Wx' X) -> d/dX = Wx Mx' + Mx Wx'
        gX = H + H.T
        if q:
            gD = Mv @ Wn @ Mv.T - W[nx:nx + q, nx:nx + q]
            gG = 2.0 * (Ww @ Mv.T)
        else:
            gD = gG = np.zeros((0, 0))
        ggamma = -float(np.trace(W[nx + q:, nx + q:]))
        return gtheta, gX, gD, gG, ggamma
