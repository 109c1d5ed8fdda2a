"""Gain-scheduled (LPV) H-infinity synthesis for LFT plants, controller scheduled by a copy of Delta.

Implements Apkarian & Gahinet (1995), "A convex characterization of gain-scheduled H-infinity
controllers", IEEE TAC 40(5), Theorem 5.1 (scaled small-gain / D-scalings, constant Lyapunov
matrix), which is the full-block S-procedure of Scherer (1997) with the multiplier restricted to
``[[L, 0], [0, -L]]`` (L in the commutant of Delta) followed by the elimination lemma. The
two steps of the paper's Section IV-B are:

1. LMIs in the Lyapunov matrices ``(R, S)`` and the scalings ``(L, J)`` (eliminated controller):
   minimise gamma, then solve again at ``gamma_b = backoff * gamma_opt`` maximising the coupling
   ``R S >= c^2 I`` (and ``L J >= c^2 I``), which keeps the reconstructed closed-loop Lyapunov
   matrix and scaling well conditioned.
2. Controller construction from the closed-loop scaling ``L_cl`` (completed from ``(L, J)``):
   with ``L_cl`` fixed the problem is an LTI H-infinity problem for the scaled augmented plant
   (Apkarian & Gahinet 1995, Section 4), solvable at level 1.

   - ``method="riccati"`` (default): the central suboptimal controller of that LTI problem at
     level 1 (Glover-Doyle formulas, SLICOT ``SB10FD`` through slycot); the scaled closed loop is
     then checked to be stable with H-infinity norm below 1 (SLICOT ``AB13DD``).
   - ``method="lmi"``: the closed-loop Lyapunov matrix ``X_cl`` is also completed from ``(R, S)``;
     with it fixed the bounded-real inequality is affine in the controller matrices, found by one
     more LMI (largest margin, bounded Frobenius norm) in coordinates where ``X_cl = I`` and
     ``L_cl = I``.

   Both steps run in coordinates balanced by the first solution of step one (states:
   ``T R T' = T^-T S T^-1``; parameter channels per block: ``T_c J T_c' = T_c^-T L T_c^-1``), which
   leave the plant's input-output map unchanged and commute with ``Delta``. Why (docs/synthesis.md):
   in raw coordinates the weight's slow pole makes the Lyapunov matrices span many decades, the
   minimum-gamma SDP may end inaccurate and the LMI reconstruction fail; balanced, they do not.

Finally the bound of the closed loop on the design model is certified independently by
:func:`lpv_reduction_ros.core.analysis.certified_l2_bound` (D/G multipliers, numpy verification).

See docs/synthesis.md for the formulas.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg as sla

from ..analysis import L2Bound, SolverStats, certified_l2_bound
from ..errors import (InfeasibleError, ModelValidationError, SolverError, UnstabilisableError, UnstableSystemError,
                      VerificationError)
from ..lft import Block, LFTSystem, lower_lft

__all__ = ["SynthesisOptions", "SynthesisResult", "synthesise_lpv", "remove_feedthrough"]


@dataclass(frozen=True)
class SynthesisOptions:
    """Settings of :func:`synthesise_lpv`.

    Attributes
    ----------
    balance : bool
        Run step one (after a rough first solve) and step two in balanced coordinates (module
        docstring). ``False`` keeps the given coordinates (for comparison, bench/bench_synthesis.py).
    method : {"riccati", "lmi"}
        Controller construction of step two (module docstring). With ``fallback`` the other
        method is tried where the first fails.
    solver : {"clarabel", "scs"}
        SDP solver (cvxpy); with ``fallback`` the other one is tried if the first fails.
    eps : float
        Strictness of the LMIs (``<= -eps I``) in step one.
    eps_controller : float
        Strictness of the step-two LMI, in coordinates where it reads ``[[He(A), B, C'], ...] <= -eps I``
        with unit-scaled Lyapunov matrix and multiplier; this margin is what the independent
        verification then sees.
    backoff : float
        Step one is solved again at ``backoff * gamma_opt`` (> 1) for a well-conditioned
        reconstruction; the design bound is then at most that value.
    max_coupling : float
        Upper limit of the coupling factor ``c`` maximised at the backed-off gamma.
    gamma_max : float
        Required bound; if no controller reaches it the LMIs are infeasible (``InfeasibleError``).
    solver_options : dict
        Extra options passed to the solver (override the explicit defaults).
    """

    balance: bool = True
    method: str = "riccati"
    solver: str = "clarabel"
    fallback: bool = True
    eps: float = 1e-8
    eps_controller: float = 1e-6
    backoff: float = 1.05
    max_coupling: float = 1.5
    lyapunov_bound: float = 1e4
    gamma_max: float = math.inf
    solver_options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("balance", "fallback"):
            if not isinstance(getattr(self, name), bool):
                raise ModelValidationError(f"synthesis: {name} must be true or false, got {getattr(self, name)!r}")
        if self.method not in ("riccati", "lmi"):
            raise ModelValidationError(f"synthesis: method must be 'riccati' or 'lmi', got {self.method!r}")
        if self.solver not in ("clarabel", "scs"):
            raise ModelValidationError(f"synthesis: solver must be 'clarabel' or 'scs', got {self.solver!r}")
        if not (self.backoff > 1.0 and math.isfinite(self.backoff)):
            raise ModelValidationError(f"synthesis: backoff must be a finite number > 1, got {self.backoff!r}")
        if not self.max_coupling > 1.0:
            raise ModelValidationError(f"synthesis: max_coupling must be > 1, got {self.max_coupling!r}")
        if not self.gamma_max > 0.0:
            raise ModelValidationError(f"synthesis: gamma_max must be positive, got {self.gamma_max!r}")
        for name in ("eps", "eps_controller"):
            v = getattr(self, name)
            if not (0.0 < v < 1e-2):
                raise ModelValidationError(f"synthesis: {name} must be in (0, 1e-2), got {v!r}")

    def to_dict(self) -> dict:
        return {"balance": self.balance, "method": self.method, "solver": self.solver, "fallback": self.fallback, "eps": self.eps,
                "eps_controller": self.eps_controller, "backoff": self.backoff,
                "max_coupling": self.max_coupling,
                "gamma_max": self.gamma_max if math.isfinite(self.gamma_max) else None,
                "solver_options": dict(self.solver_options)}


@dataclass(frozen=True, eq=False)
class SynthesisResult:
    """Outcome of :func:`synthesise_lpv`.

    Attributes
    ----------
    controller : LFTSystem
        Input: the measurement (e), output: the control (u); parameters and blocks copy the design
        plant's (merged per parameter).
    closed_loop : LFTSystem
        ``F_l(P, K)`` on the design generalized plant.
    bound : L2Bound
        Certified (verified) induced-L2 bound of ``closed_loop``.
    gamma_opt : float
        Optimal value of the step-one LMIs (a lower limit for this controller class).
    gamma_design : float
        ``backoff * gamma_opt``, the level at which the controller was constructed.
    coupling : float
        The coupling factor ``c`` reached at ``gamma_design`` (``R S >= c^2 I``).
    stats : dict
        Per solve (``"step1_raw"``: first solve in the given coordinates, ``"step1_min_gamma"``: the same
        in balanced coordinates, ``"step1_backoff"``, ``"step2_controller"``) a
        :class:`~lpv_reduction_ros.core.analysis.SolverStats`.
    timings : dict
        Wall seconds of each phase and in total.
    """

    controller: LFTSystem
    closed_loop: LFTSystem
    bound: L2Bound
    gamma_opt: float
    gamma_design: float
    coupling: float
    stats: dict
    timings: dict
    options: SynthesisOptions

    def to_dict(self) -> dict:
        return {
            "theorem": "Apkarian & Gahinet 1995 (IEEE TAC 40(5)) Thm 5.1: constant Lyapunov matrix, D-scalings, "
                       "controller scheduled by a copy of Delta; two-step (LMIs, then controller LMI)",
            "gamma_opt": self.gamma_opt,
            "gamma_design": self.gamma_design,
            "certified_bound": self.bound.to_dict(),
            "coupling": self.coupling,
            "controller_order": self.controller.nx,
            "controller_blocks": [{"parameter": b.parameter, "size": b.size} for b in self.controller.blocks],
            "stats": {k: dict(v.__dict__) for k, v in self.stats.items()},
            "timings": dict(self.timings),
            "options": self.options.to_dict(),
        }


# ---------------------------------------------------------------------- helpers
def _solve(prob, *, solver: str, fallback: bool, options: dict, what: str) -> SolverStats:
    """Solve a cvxpy problem; accept only status 'optimal'. Returns the stats of the accepted solve."""
    import cvxpy as cp

    order = [solver] + ([s for s in ("clarabel", "scs") if s != solver] if fallback else [])
    if "clarabel" in order and "direct_solve_method" not in options:
        # Clarabel's faer factorisation is about 3x faster, but it has crashed on some step-two
        # problems where the default qdldl factorisation solves: try both before SCS.
        order.insert(order.index("clarabel") + 1, "clarabel-qdldl")
    failures = []
    infeasible = []
    for name in order:
        opts = dict(options)
        if name == "clarabel-qdldl":
            opts["direct_solve_method"] = "qdldl"
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                if name.startswith("clarabel"):
                    opts.setdefault("tol_gap_abs", 1e-9)
                    opts.setdefault("tol_gap_rel", 1e-9)
                    opts.setdefault("tol_feas", 1e-9)
                    opts.setdefault("max_iter", 300)
                    opts.setdefault("direct_solve_method", "faer")
                    prob.solve(solver=cp.CLARABEL, **opts)
                else:
                    opts.setdefault("eps_abs", 1e-8)
                    opts.setdefault("eps_rel", 1e-8)
                    opts.setdefault("max_iters", 200000)
                    prob.solve(solver=cp.SCS, **opts)
        except cp.error.SolverError as exc:
            failures.append(f"{name}: {exc}")
            continue
        st = prob.solver_stats
        stats = SolverStats(solver=name, status=str(prob.status), iterations=int(st.num_iters or 0),
                            solve_time=float(st.solve_time or 0.0), setup_time=float(st.setup_time or 0.0),
                            objective=float(prob.value) if prob.value is not None else float("nan"))
        if prob.status == cp.OPTIMAL:
            return stats
        if prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            infeasible.append(name)
        failures.append(f"{name}: status {prob.status}")
    # one solver's infeasibility certificate, with no solver finding a solution, is taken as proof
    if infeasible:
        raise InfeasibleError(f"{what}: the LMIs are infeasible ({'; '.join(failures)})")
    raise SolverError(f"{what}: no optimal solution ({'; '.join(failures)})")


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


def remove_feedthrough(K0: LFTSystem, D22: np.ndarray) -> LFTSystem:
    """Controller for a plant whose measurement has feedthrough ``y = y0 + D22 u``.

    ``K0`` was designed for ``y0`` (``D22 = 0``); ``u = K0 (y - D22 u)`` gives
    ``u = (I + DK D22)^{-1} (...)``. Parameters and blocks are kept.
    """
    D22 = np.atleast_2d(np.asarray(D22, float))
    if not np.any(D22):
        return K0
    M = np.eye(K0.ny) + K0.Dyu @ D22
    if np.linalg.cond(M) > 1e12:
        raise SolverError("controller: I + D_K D_22 is singular; the loop with the plant's feedthrough is ill posed")
    Mi = np.linalg.inv(M)
    # u = Mi (Cu x + Duw w + Due y)
    Cu, Duw, Due = Mi @ K0.Cy, Mi @ K0.Dyw, Mi @ K0.Dyu
    # y0 = y - D22 u
    Cy0, Dy0w, Dy0y = -D22 @ Cu, -D22 @ Duw, np.eye(K0.nu) - D22 @ Due
    return LFTSystem(A=K0.A + K0.Bu @ Cy0, Bw=K0.Bw + K0.Bu @ Dy0w, Bu=K0.Bu @ Dy0y,
                     Cv=K0.Cv + K0.Dvu @ Cy0, Dvw=K0.Dvw + K0.Dvu @ Dy0w, Dvu=K0.Dvu @ Dy0y,
                     Cy=Cu, Dyw=Duw, Dyu=Due, parameters=K0.parameters, blocks=K0.blocks)


def _check_stabilisable(P: LFTSystem, n_meas: int, n_ctrl: int) -> None:
    """Necessary condition: every frozen model on a small grid is stabilisable and detectable (PBH)."""
    from ..analysis import parameter_grid

    grid = parameter_grid(P, points_per_parameter=3, max_points=27)
    for rho in grid:
        A, B, C, _ = P.frozen_matrices(rho)
        B2, C2 = B[:, -n_ctrl:], C[-n_meas:, :]
        n = A.shape[0]
        for lam in np.linalg.eigvals(A):
            if lam.real < -1e-9 * max(1.0, abs(lam)):
                continue
            tol = 1e-9 * max(1.0, np.linalg.norm(A, 2))
            if np.linalg.svd(np.hstack([A - lam * np.eye(n), B2]), compute_uv=False)[-1] <= tol:
                raise UnstabilisableError(
                    f"generalized plant is not stabilisable: at rho={np.round(rho, 6).tolist()} the mode "
                    f"{complex(lam):.6g} is not controllable from the control input"
                )
            if np.linalg.svd(np.vstack([A - lam * np.eye(n), C2]), compute_uv=False)[-1] <= tol:
                raise UnstabilisableError(
                    f"generalized plant is not detectable: at rho={np.round(rho, 6).tolist()} the mode "
                    f"{complex(lam):.6g} is not observable from the measurement"
                )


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
        stats = _solve(prob, solver=opts.solver, fallback=opts.fallback, options=opts.solver_options, what=what)
    except SolverError as exc:
        # Minimising gamma only locates the level at which the controller is built; that level
        # (the back-off problem, which must end 'optimal') is solved again afterwards, and the
        # final closed loop is certified independently. So an inaccurate minimum may serve as a
        # level estimate; it is never reported as a bound.
        if gamma_fixed is not None or gam.value is None or R.value is None or not np.isfinite(float(gam.value)):
            raise
        stats = SolverStats(solver=opts.solver, status="optimal_inaccurate (level estimate only)", iterations=0,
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


def _completion(R: np.ndarray, S: np.ndarray) -> np.ndarray:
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


def _balancing(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def _balanced_plant(P: LFTSystem, R, S, L, J) -> LFTSystem:
    """``P`` in state coordinates balancing ``(R, S)`` and channel coordinates balancing ``(J, L)``.

    ``x -> T x`` and, per parameter block, ``(v, w) -> (T_c v, T_c w)``: the input-output map and the
    scheduled channel relation ``w = delta v`` (a repeated scalar block) are unchanged.
    """
    _, Ti = _balancing(R, S)
    Tc = np.zeros((P.nw, P.nw))
    k = 0
    for b in P.blocks:
        sl = slice(k, k + b.size)
        Tc[sl, sl] = _balancing(J[sl, sl], L[sl, sl])[0]
        k += b.size
    return P.change_coordinates(Ti, Tc)


def _psd_sqrt(M: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(_sym(M))
    if w[0] <= 0.0:
        raise SolverError(f"controller construction: a reconstructed Lyapunov matrix/scaling is not positive definite (min eig {w[0]:.3e})")
    return (V * np.sqrt(w)) @ V.T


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
    stats = _solve(prob, solver=opts.solver, fallback=opts.fallback, options=opts.solver_options,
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


# ---------------------------------------------------------------------- public entry point
def synthesise_lpv(P: LFTSystem, *, n_meas: int, n_ctrl: int, options: SynthesisOptions | None = None) -> SynthesisResult:
    """LPV controller for an LFT generalized plant, scheduled by a copy of the plant's Delta.

    Parameters
    ----------
    P : LFTSystem
        Generalized plant: inputs ``[w (q), d, u (n_ctrl)]``, outputs ``[v (q), z, y (n_meas)]``.
        Its blocks are merged per parameter (one repeated block each).
    n_meas, n_ctrl : int
        Number of measurements (last outputs) and controls (last inputs).
    options : SynthesisOptions, optional

    Returns
    -------
    SynthesisResult
        With the controller, the closed loop on P and its certified, verified bound.

    Raises
    ------
    ModelValidationError
        Malformed sizes.
    UnstabilisableError
        A frozen generalized plant has a closed-right-half-plane mode that the control cannot
        reach or the measurement cannot see.
    InfeasibleError
        The step-one LMIs have no solution (e.g. a required ``gamma_max`` is unreachable).
    SolverError, VerificationError
        The solver failed, or the closed loop's bound could not be certified.
    """
    opts = options or SynthesisOptions()
    t_start = time.perf_counter()
    if not isinstance(P, LFTSystem):
        raise ModelValidationError(f"synthesis: expected an LFTSystem, got {type(P).__name__}")
    for name, v, lim in (("n_meas", n_meas, P.ny), ("n_ctrl", n_ctrl, P.nu)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v < lim:
            raise ModelValidationError(f"synthesis: {name} must be an integer in 1..{lim - 1}, got {v!r}")
    Pm = P.merged()
    nz = Pm.ny - n_meas
    nd = Pm.nu - n_ctrl
    D22 = Pm.Dyu[nz:, nd:].copy()
    P0 = Pm
    if np.any(D22):
        # design for y0 = y - D22 u (closed-loop matrices then affine in the controller), undo after
        Dyu = Pm.Dyu.copy()
        Dyu[nz:, nd:] = 0.0
        P0 = Pm.replace(Dyu=Dyu)
    _check_stabilisable(P0, n_meas, n_ctrl)
    timings = {}
    t0 = time.perf_counter()
    # The first solve only has to locate the scales of (R, S, L, J) for the balancing: Clarabel
    # alone (no SCS fallback), and an inaccurate end is accepted (measured on the benchmark's
    # mixed-sensitivity plants: the full fallback chain took 47-50 s to end 'inaccurate' anyway).
    rough = replace(opts, fallback=False) if opts.balance else opts
    R1, S1, L1, J1, gamma_raw, _, st0 = _step_one(_Parts(P0, n_meas, n_ctrl), rough, gamma_fixed=None, tau=None)
    timings["step1_raw"] = time.perf_counter() - t0
    if opts.balance:
        # Everything after the first solve runs on the equivalent plant in coordinates balanced by
        # it (module docstring); the controller designed there is a controller of P0 as well.
        Pb = _balanced_plant(P0, R1, S1, L1, J1)
        parts = _Parts(Pb, n_meas, n_ctrl)
        t0 = time.perf_counter()
        try:
            R1, S1, L1, J1, gamma_opt, _, st1 = _step_one(parts, opts, gamma_fixed=None, tau=None)
        except (SolverError, InfeasibleError):
            # the rough solve found a level; the balanced one only sharpens it
            gamma_opt, st1 = gamma_raw, st0
        timings["step1_min_gamma"] = time.perf_counter() - t0
    else:
        Pb, parts, gamma_opt, st1 = P0, _Parts(P0, n_meas, n_ctrl), gamma_raw, st0
    scale = max([np.linalg.eigvalsh(M)[-1] for M in (R1, S1, L1, J1) if M.size] + [1.0])
    # Build the controller at backoff * gamma_opt; if the construction fails there (too close to
    # the optimum for the numerics), back off further. Every accepted SDP solve is 'optimal'.
    backoffs = [opts.backoff] + [b for b in (1.1, 1.25) if b > opts.backoff]
    methods = [opts.method] + ([m for m in ("riccati", "lmi") if m != opts.method] if opts.fallback else [])
    n, q = parts.n, parts.q

    def assemble(Om: np.ndarray) -> LFTSystem:
        AK, BKw, BKy = Om[:n, :n], Om[:n, n:n + q], Om[:n, n + q:]
        CKv, DKvw, DKvy = Om[n:n + q, :n], Om[n:n + q, n:n + q], Om[n:n + q, n + q:]
        CKu, DKuw, DKuy = Om[n + q:, :n], Om[n + q:, n:n + q], Om[n + q:, n + q:]
        K0 = LFTSystem(A=AK, Bw=BKw, Bu=BKy, Cv=CKv, Dvw=DKvw, Dvu=DKvy, Cy=CKu, Dyw=DKuw, Dyu=DKuy,
                       parameters=Pb.parameters, blocks=tuple(Block(b.parameter, b.size) for b in Pb.blocks))
        return remove_feedthrough(K0, D22)

    failures = []
    result = None
    for backoff in backoffs:
        gamma_b = backoff * gamma_opt
        try:
            t0 = time.perf_counter()
            R, S, L, J, _, coupling, st2 = _step_one(parts, opts, gamma_fixed=gamma_b, tau=100.0 * scale)
            timings["step1_backoff"] = time.perf_counter() - t0
        except (SolverError, InfeasibleError) as exc:
            failures.append(f"backoff {backoff:g}: {exc}")
            continue
        Lcl = _completion(J, L) if parts.q else np.zeros((0, 0))
        for method in methods:
            t0 = time.perf_counter()
            try:
                if method == "riccati":
                    Om, st3, _ = _step_two_riccati(parts, Lcl, gamma_b)
                else:
                    Om, st3, _ = _step_two(parts, _completion(R, S), Lcl, gamma_b, opts)
                timings["step2_controller"] = time.perf_counter() - t0
                K = assemble(Om)
                CL = lower_lft(P, K, n_meas=n_meas, n_ctrl=n_ctrl)
                t0 = time.perf_counter()
                try:
                    bound = certified_l2_bound(CL, solver=opts.solver, fallback=opts.fallback)
                except (InfeasibleError, SolverError, VerificationError, UnstableSystemError) as exc:
                    raise VerificationError(f"the closed loop of the constructed controller could not be certified: {exc}") from exc
                timings["verification"] = time.perf_counter() - t0
            except (SolverError, VerificationError) as exc:
                failures.append(f"backoff {backoff:g}, {method}: {exc}")
                continue
            result = (K, CL, bound, gamma_b, coupling, st2, st3)
            break
        if result is not None:
            break
    if result is None:
        raise SolverError("synthesis: no controller could be constructed and certified: " + "; ".join(failures))
    K, CL, bound, gamma_b, coupling, st2, st3 = result
    timings["backoff"] = backoff
    timings["total"] = time.perf_counter() - t_start
    return SynthesisResult(controller=K, closed_loop=CL, bound=bound, gamma_opt=gamma_opt, gamma_design=gamma_b,
                           coupling=coupling, stats={"step1_raw": st0, "step1_min_gamma": st1, "step1_backoff": st2, "step2_controller": st3},
                           timings=timings, options=opts)
