"""The two steps of the LPV synthesis (:mod:`.lpv_synthesis`): the LMIs of step one, the balanced
coordinates and the completions, and the controller construction of step two.

Every SDP goes through the solver layer (:mod:`lpv_reduction_ros.core.solvers`) with the chain of
the synthesis options; see the docstring of :mod:`.lpv_synthesis` and docs/synthesis.md.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla

from ..errors import InfeasibleError, SolverError
from ..lft import LFTSystem
from ..linalg import psd_sqrt
from ..solvers import SolverSettings, SolverStats, solve_sdp

__all__ = ["completion", "balancing", "balanced_plant"]

if TYPE_CHECKING:
    from .lpv_synthesis import SynthesisOptions


# ---------------------------------------------------------------------- helpers
def _solve(prob, solvers: SolverSettings, *, what: str) -> SolverStats:
    """Solve a cvxpy problem through the solver layer; the statistics of the accepted solve."""
    return solve_sdp(prob, solvers, what=what).stats


def _sym(M):
    return 0.5 * (M + M.T)


def _block_diag_var(cp, sizes):
    """A symmetric block-diagonal variable with one full block per parameter."""
    blocks = [cp.Variable((r, r), symmetric=True) for r in sizes]
    if not blocks:
        return None, []
    if len(blocks) == 1:
        return blocks[0], blocks
    full = cp.bmat([[blocks[i] if i == j else np.zeros((sizes[i], sizes[j])) for j in range(len(sizes))]
                    for i in range(len(sizes))])
    return full, blocks


# ---------------------------------------------------------------------- step one
class _Parts:
    """Partition of the generalized plant (merged blocks)."""

    def __init__(self, P: LFTSystem, n_meas: int, n_ctrl: int) -> None:
        nd = P.nu - n_ctrl
        nz = P.ny - n_meas
        self.n, self.q, self.nd, self.nz, self.nm, self.nc = P.nx, P.nw, nd, nz, n_meas, n_ctrl
        self.A = P.A
        self.Bw, self.Bd, self.B2 = P.Bw, P.Bu[:, :nd], P.Bu[:, nd:]
        self.Cv, self.Dvw, self.Dvd, self.Dv2 = P.Cv, P.Dvw, P.Dvu[:, :nd], P.Dvu[:, nd:]
        self.Cz, self.Dzw, self.Dzd, self.Dz2 = P.Cy[:nz], P.Dyw[:nz], P.Dyu[:nz, :nd], P.Dyu[:nz, nd:]
        self.C2, self.D2w, self.D2d = P.Cy[nz:], P.Dyw[nz:], P.Dyu[nz:, :nd]
        self.sizes = [b.size for b in P.blocks]


def _step_one_blocks(p: _Parts, R, S, L, J, gam, cp):
    """The two projected LMI matrices (cvxpy expressions), affine in (R, S, L, J, gamma)."""
    n, q, nd, nz = p.n, p.q, p.nd, p.nz
    Z = np.zeros
    # ---- R condition: rows/cols (x, w, d, v, z), projected on ker [B2' Dv2' Dz2'] x (w, d)
    NR = sla.null_space(np.hstack([p.B2.T, p.Dv2.T, p.Dz2.T]))
    kR = NR.shape[1]
    Nx, Nv, Nz = NR[:n], NR[n:n + q], NR[n + q:]
    WR = np.zeros((n + q + nd + q + nz, kR + q + nd))
    WR[:n, :kR] = Nx
    WR[n:n + q, kR:kR + q] = np.eye(q)
    WR[n + q:n + q + nd, kR + q:] = np.eye(nd)
    WR[n + q + nd:n + 2 * q + nd, :kR] = Nv
    WR[n + 2 * q + nd:, :kR] = Nz
    # ---- S condition: projected on ker [C2 D2w D2d] x (v, z)
    NS = sla.null_space(np.hstack([p.C2, p.D2w, p.D2d]))
    kS = NS.shape[1]
    WS = np.zeros((n + q + nd + q + nz, kS + q + nz))
    WS[:n + q + nd, :kS] = NS
    WS[n + q + nd:n + 2 * q + nd, kS:kS + q] = np.eye(q)
    WS[n + 2 * q + nd:, kS + q:] = np.eye(nz)

    if q:
        PhiR = cp.bmat([
            [p.A @ R + R @ p.A.T, p.Bw @ J, p.Bd, R @ p.Cv.T, R @ p.Cz.T],
            [J @ p.Bw.T, -J, Z((q, nd)), J @ p.Dvw.T, J @ p.Dzw.T],
            [p.Bd.T, Z((nd, q)), -gam * np.eye(nd), p.Dvd.T, p.Dzd.T],
            [p.Cv @ R, p.Dvw @ J, p.Dvd, -J, Z((q, nz))],
            [p.Cz @ R, p.Dzw @ J, p.Dzd, Z((nz, q)), -gam * np.eye(nz)],
        ])
        PhiS = cp.bmat([
            [p.A.T @ S + S @ p.A, S @ p.Bw, S @ p.Bd, p.Cv.T @ L, p.Cz.T],
            [p.Bw.T @ S, -L, Z((q, nd)), p.Dvw.T @ L, p.Dzw.T],
            [p.Bd.T @ S, Z((nd, q)), -gam * np.eye(nd), p.Dvd.T @ L, p.Dzd.T],
            [L @ p.Cv, L @ p.Dvw, L @ p.Dvd, -L, Z((q, nz))],
            [p.Cz, p.Dzw, p.Dzd, Z((nz, q)), -gam * np.eye(nz)],
        ])
    else:
        PhiR = cp.bmat([
            [p.A @ R + R @ p.A.T, p.Bd, R @ p.Cz.T],
            [p.Bd.T, -gam * np.eye(nd), p.Dzd.T],
            [p.Cz @ R, p.Dzd, -gam * np.eye(nz)],
        ])
        PhiS = cp.bmat([
            [p.A.T @ S + S @ p.A, S @ p.Bd, p.Cz.T],
            [p.Bd.T @ S, -gam * np.eye(nd), p.Dzd.T],
            [p.Cz, p.Dzd, -gam * np.eye(nz)],
        ])
    return WR.T @ PhiR @ WR, WS.T @ PhiS @ WS


def _step_one(p: _Parts, opts: SynthesisOptions, *, gamma_fixed: float | None, tau: float | None):
    """Solve step one. ``gamma_fixed=None``: minimise gamma. Else maximise the coupling c."""
    import cvxpy as cp

    n, q = p.n, p.q
    R = cp.Variable((n, n), symmetric=True)
    S = cp.Variable((n, n), symmetric=True)
    L, Lb = _block_diag_var(cp, p.sizes)
    J, Jb = _block_diag_var(cp, p.sizes)
    gam = cp.Variable() if gamma_fixed is None else gamma_fixed
    c = 1.0 if gamma_fixed is None else cp.Variable()
    MR, MS = _step_one_blocks(p, R, S, L, J, gam, cp)
    eps = opts.eps
    cons = [_sym(MR) << -eps * np.eye(MR.shape[0]), _sym(MS) << -eps * np.eye(MS.shape[0]),
            _sym(cp.bmat([[R, c * np.eye(n)], [c * np.eye(n), S]])) >> eps * np.eye(2 * n)]
    if q:
        cons.append(_sym(cp.bmat([[L, c * np.eye(q)], [c * np.eye(q), J]])) >> eps * np.eye(2 * q))
    if gamma_fixed is None:
        if math.isfinite(opts.gamma_max):
            cons.append(gam <= opts.gamma_max)
        cons += [R << opts.lyapunov_bound * np.eye(n), S << opts.lyapunov_bound * np.eye(n)]
        if q:
            cons += [L << opts.lyapunov_bound * np.eye(q), J << opts.lyapunov_bound * np.eye(q)]
        prob = cp.Problem(cp.Minimize(gam), cons)
        what = "synthesis step 1 (minimise gamma)"
    else:
        cons += [c >= 1.0, c <= opts.max_coupling, R << tau * np.eye(n), S << tau * np.eye(n)]
        if q:
            cons += [L << tau * np.eye(q), J << tau * np.eye(q)]
        prob = cp.Problem(cp.Maximize(c), cons)
        what = f"synthesis step 1 (coupling at gamma={gamma_fixed:.6g})"
    try:
        stats = _solve(prob, opts.active_solvers, what=what)
    except SolverError:
        # Minimising gamma only locates the level at which the controller is built; that level
        # (the back-off problem, which must end 'optimal') is solved again afterwards, and the
        # final closed loop is certified independently. So an inaccurate minimum may serve as a
        # level estimate; it is never reported as a bound.
        if gamma_fixed is not None or gam.value is None or R.value is None or not np.isfinite(float(gam.value)):
            raise
        stats = SolverStats(solver=opts.solvers.first_solver, status="optimal_inaccurate (level estimate only)", iterations=0,
                            solve_time=0.0, setup_time=0.0, objective=float(gam.value))
    except InfeasibleError as exc:
        if gamma_fixed is None and math.isfinite(opts.gamma_max):
            raise InfeasibleError(
                f"no LPV controller reaches the required bound gamma_max={opts.gamma_max:g} with these weights ({exc})"
            ) from exc
        raise InfeasibleError(
            f"{exc}; the generalized plant admits no controller with a constant Lyapunov matrix and D-scalings "
            "(check that the design model is stabilisable/detectable and the weights are stable)"
        ) from exc
    val = lambda v: np.array(v.value) if v is not None else np.zeros((0, 0))  # noqa: E731
    Rv, Sv = _sym(val(R)), _sym(val(S))
    Lv = _sym(val(L)) if q else np.zeros((0, 0))
    Jv = _sym(val(J)) if q else np.zeros((0, 0))
    gv = float(gam.value) if gamma_fixed is None else float(gamma_fixed)
    cv = 1.0 if gamma_fixed is None else float(c.value)
    return Rv, Sv, Lv, Jv, gv, cv, stats


def completion(R: np.ndarray, S: np.ndarray) -> np.ndarray:
    """Symmetric ``X > 0`` of twice the size with ``X_11 = S`` and ``(X^{-1})_11 = R`` (needs ``S > R^{-1}``).

    ``X = [[S, N], [N', N' M^{-1} N]]`` with ``M = S - R^{-1}`` is the general form; ``N = M^{1/2} S^{1/2}``
    gives ``X_22 = S``, the best-conditioned choice: where ``R = S = sigma I`` (balanced coordinates)
    the eigenvalues are ``sigma +- sqrt(sigma^2 - 1)``, condition about ``4 sigma^2``, whereas
    ``N = R^{-1} - S`` gives about ``4 sigma^3``.
    """
    if R.size == 0:
        return np.zeros((0, 0))
    M = _sym(S - _sym(np.linalg.inv(R)))
    N = _psd_sqrt(M) @ _psd_sqrt(S)
    return _sym(np.block([[S, N], [N.T, S]]))


def balancing(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``T`` (and ``T^{-1}``) with ``T P T' = T^{-T} Q T^{-1}`` diagonal, for ``P, Q > 0``.

    Eigenvalues below ``1e-12`` of the largest are floored (an inaccurate solution of step one may
    be only semidefinite; the balancing is a change of coordinates, not a certificate).
    """
    def factor(W):
        w, V = np.linalg.eigh(_sym(W))
        top = max(float(w[-1]), 1e-300)
        return V * np.sqrt(np.maximum(w, 1e-12 * top))

    Lp, Lq = factor(P), factor(Q)
    U, sv, Vt = np.linalg.svd(Lq.T @ Lp)
    T = (U * sv ** -0.5).T @ Lq.T
    Ti = Lp @ Vt.T * sv ** -0.5
    return T, Ti


def balanced_plant(P: LFTSystem, R, S, L, J) -> LFTSystem:
    """``P`` in state coordinates balancing ``(R, S)`` and channel coordinates balancing ``(J, L)``.

    ``x -> T x`` and, per parameter block, ``(v, w) -> (T_c v, T_c w)``: the input-output map and the
    scheduled channel relation ``w = delta v`` (a repeated scalar block) are unchanged.
    """
    _, Ti = balancing(R, S)
    Tc = np.zeros((P.nw, P.nw))
    k = 0
    for b in P.blocks:
        sl = slice(k, k + b.size)
        Tc[sl, sl] = balancing(J[sl, sl], L[sl, sl])[0]
        k += b.size
    return P.change_coordinates(Ti, Tc)


def _psd_sqrt(M: np.ndarray) -> np.ndarray:
    try:
        return psd_sqrt(M)
    except np.linalg.LinAlgError as exc:
        raise SolverError(f"controller construction: a reconstructed Lyapunov matrix/scaling is not positive definite ({exc})") from exc


# ---------------------------------------------------------------------- step two
_OMEGA_MAX = 1e4  # bound of ||Omega||_F in the LMI construction (coordinates with X_cl = I and L_cl = I)


def _augmented_plant(p: _Parts):
    """The plant with the controller's Delta channel pulled out: (A, B1, B2, C1, C2, D11, D12, D21).

    Inputs ``(w_P, w_K, d)``, controls ``(v_K, u)``, outputs ``(v_P, v_K, z)``, measurements ``(w_K, y)``.
    """
    n, q, nd, nz, nm, nc = p.n, p.q, p.nd, p.nz, p.nm, p.nc
    B1 = np.hstack([p.Bw, np.zeros((n, q)), p.Bd])
    B2 = np.hstack([np.zeros((n, q)), p.B2])
    C1 = np.vstack([p.Cv, np.zeros((q, n)), p.Cz])
    D11 = np.block([[p.Dvw, np.zeros((q, q)), p.Dvd], [np.zeros((q, q + q + nd))], [p.Dzw, np.zeros((nz, q)), p.Dzd]])
    D12 = np.block([[np.zeros((q, q)), p.Dv2], [np.eye(q), np.zeros((q, nc))], [np.zeros((nz, q)), p.Dz2]])
    C2 = np.vstack([np.zeros((q, n)), p.C2])
    D21 = np.block([[np.zeros((q, q)), np.eye(q), np.zeros((q, nd))], [p.D2w, np.zeros((nm, q)), p.D2d]])
    return B1, B2, C1, C2, D11, D12, D21


def _io_scalings(p: _Parts, Lcl: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """``Lambda_i^{-1/2}`` on the inputs (w, d) and ``Lambda_o^{1/2}`` on the outputs (v, z).

    ``Lambda_i = blkdiag(L_cl, gamma I)``, ``Lambda_o = blkdiag(L_cl, I / gamma)``: the scaled closed
    loop has H-infinity norm below 1 iff the scaled small-gain condition holds at level gamma.
    """
    if p.q:
        Lh = _psd_sqrt(Lcl)
        Lhi = np.linalg.inv(Lh)
    else:
        Lh = Lhi = np.zeros((0, 0))
    return (sla.block_diag(Lhi, np.eye(p.nd) / math.sqrt(gamma)),
            sla.block_diag(Lh, np.eye(p.nz) / math.sqrt(gamma)))


def _step_two_riccati(p: _Parts, Lcl: np.ndarray, gamma: float):
    """Controller matrices Omega (layout of :func:`_step_two`) by the central H-infinity controller.

    The scaled augmented plant (:func:`_io_scalings`) is an LTI H-infinity problem that step one
    proved solvable at level 1 (with ``L_cl`` fixed, the remaining conditions are the LTI ones).
    SLICOT ``SB10FD`` computes the central controller at level 1 (not at the optimum of the LTI
    problem, where the central controller has poles going to infinity); the scaled closed loop is
    then checked independently (stable, H-infinity norm < 1, SLICOT ``AB13DD``).
    """
    import control
    import slycot
    from slycot.exceptions import SlycotError

    n, q, nm, nc = p.n, p.q, p.nm, p.nc
    B1, B2, C1, C2, D11, D12, D21 = _augmented_plant(p)
    Si, So = _io_scalings(p, Lcl, gamma)
    B = np.hstack([B1 @ Si, B2])
    C = np.vstack([So @ C1, C2])
    D = np.block([[So @ D11 @ Si, So @ D12], [D21 @ Si, np.zeros((q + nm, q + nc))]])
    t0 = time.perf_counter()
    try:
        AK, BK, CK, DK, rcond = slycot.sb10fd(n, B.shape[1], C.shape[0], q + nc, q + nm, 1.0, p.A, B, C, D)
    except (SlycotError, ValueError, ArithmeticError) as exc:
        raise SolverError(f"synthesis step 2 (riccati, SB10FD at gamma={gamma:.6g}): {exc}") from exc
    solve_time = time.perf_counter() - t0
    Om = np.block([[AK, BK], [CK, DK]])
    if not np.all(np.isfinite(Om)):
        raise SolverError(f"synthesis step 2 (riccati at gamma={gamma:.6g}): non-finite controller matrices")
    # scaled closed loop F_l(P_scaled, K_aug), with D22 = 0
    Acl = np.block([[p.A + B2 @ DK @ C2, B2 @ CK], [BK @ C2, AK]])
    Bcl = np.vstack([B1 @ Si + B2 @ DK @ D21 @ Si, BK @ D21 @ Si])
    Ccl = np.hstack([So @ C1 + So @ D12 @ DK @ C2, So @ D12 @ CK])
    Dcl = So @ D11 @ Si + So @ D12 @ DK @ D21 @ Si
    worst = float(np.max(np.linalg.eigvals(Acl).real))
    if not worst < 0.0:
        raise SolverError(f"synthesis step 2 (riccati at gamma={gamma:.6g}): the scaled closed loop is not stable "
                          f"(eigenvalue real part {worst:.3e})")
    norm = float(control.linfnorm(control.ss(Acl, Bcl, Ccl, Dcl))[0])
    if not norm < 1.0:
        raise SolverError(f"synthesis step 2 (riccati at gamma={gamma:.6g}): the scaled closed loop has "
                          f"H-infinity norm {norm:.6g} >= 1")
    stats = SolverStats(solver="slycot-sb10fd", status="optimal", iterations=0, solve_time=solve_time,
                        setup_time=0.0, objective=norm)
    return Om, stats, norm - 1.0


def _step_two(p: _Parts, Xcl: np.ndarray, Lcl: np.ndarray, gamma: float, opts: SynthesisOptions):
    """Controller matrices Omega = [[AK, BKw, BKy], [CKv, DKvw, DKvy], [CKu, DKuw, DKuy]] by one LMI."""
    import cvxpy as cp

    n, q, nd, nz, nm, nc = p.n, p.q, p.nd, p.nz, p.nm, p.nc
    nk = n
    B1, B2, C1, C2, D11, D12, D21 = _augmented_plant(p)
    ni, no = 2 * q + nd, 2 * q + nz
    ny_a, nu_a = q + nm, q + nc
    # closed loop = constant + Bbar Omega Cbar-type terms
    A0 = sla.block_diag(p.A, np.zeros((nk, nk)))
    Bb = np.block([[np.zeros((n, nk)), B2], [np.eye(nk), np.zeros((nk, nu_a))]])
    Cb = np.block([[np.zeros((nk, n)), np.eye(nk)], [C2, np.zeros((ny_a, nk))]])
    B0 = np.vstack([B1, np.zeros((nk, ni))])
    D21b = np.vstack([np.zeros((nk, ni)), D21])
    C0 = np.hstack([C1, np.zeros((no, nk))])
    D12b = np.hstack([np.zeros((no, nk)), D12])
    Xh = _psd_sqrt(Xcl)
    Xhi = np.linalg.inv(Xh)
    Si_inv, So = _io_scalings(p, Lcl, gamma)
    Om = cp.Variable((nk + nu_a, nk + ny_a))
    Ah = Xh @ A0 @ Xhi + (Xh @ Bb) @ Om @ (Cb @ Xhi)
    Bh = Xh @ B0 @ Si_inv + (Xh @ Bb) @ Om @ (D21b @ Si_inv)
    Ch = So @ C0 @ Xhi + (So @ D12b) @ Om @ (Cb @ Xhi)
    Dh = So @ D11 @ Si_inv + (So @ D12b) @ Om @ (D21b @ Si_inv)
    N = 2 * n + ni + no
    big = cp.bmat([[Ah + Ah.T, Bh, Ch.T], [Bh.T, -np.eye(ni), Dh.T], [Ch, Dh, -np.eye(no)]])
    # Largest margin with a bounded controller, rather than the smallest controller at a fixed
    # margin: the problem is then strictly feasible whatever margin the data allow (measured on the
    # modal benchmark model: the fixed-margin form ended in a numerical error where this one solves).
    margin = cp.Variable()
    prob = cp.Problem(cp.Minimize(margin), [_sym(big) << margin * np.eye(N), cp.norm(Om, "fro") <= _OMEGA_MAX])
    stats = _solve(prob, opts.active_solvers,
                   what=f"synthesis step 2 (controller at gamma={gamma:.6g})")
    Omv = np.array(Om.value)
    # independent check of the step-two inequality at the returned controller (numpy)
    M = np.block([[Xh @ (A0 + Bb @ Omv @ Cb) @ Xhi, Xh @ (B0 + Bb @ Omv @ D21b) @ Si_inv],
                  [So @ (C0 + D12b @ Omv @ Cb) @ Xhi, So @ (D11 + D12b @ Omv @ D21b) @ Si_inv]])
    nA = 2 * n
    Ahv, Bhv, Chv, Dhv = M[:nA, :nA], M[:nA, nA:], M[nA:, :nA], M[nA:, nA:]
    bigv = np.block([[Ahv + Ahv.T, Bhv, Chv.T], [Bhv.T, -np.eye(ni), Dhv.T], [Chv, Dhv, -np.eye(no)]])
    lam = float(np.linalg.eigvalsh(_sym(bigv))[-1])
    if not lam <= -opts.eps_controller:
        raise SolverError(f"synthesis step 2: the controller LMI does not hold at the solver's solution "
                          f"(largest eigenvalue {lam:.3e}); the reconstruction is numerically unreliable")
    return Omv, stats, lam
