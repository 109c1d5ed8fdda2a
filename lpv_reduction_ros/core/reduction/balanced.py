"""LPV balanced truncation with constant structured generalized Gramians (Wood 1995, Beck 1997).

For an LFT system with merged blocks, the structured Gramians ``(P, P_d)`` and ``(Q, Q_d)`` satisfy::

    [[A P + P A' + Bw P_d Bw' + Bu Bu',  P Cv' + Bw P_d Dvw' + Bu Dvu'],
     [   *                           ,  Dvw P_d Dvw' + Dvu Dvu' - P_d ]]  <  0

    [[A'Q + Q A + Cv' Q_d Cv + Cy' Cy,  Q Bw + Cv' Q_d Dvw + Cy' Dyw],
     [   *                           ,  Dvw' Q_d Dvw + Dyw' Dyw - Q_d ]]  <  0

with ``P_d, Q_d`` block diagonal (full blocks per parameter, so they commute with Delta). A balancing
transformation of the states (and, optionally, of the delta channels within each block) makes both
diagonal and equal; truncating the states (and channels) with the smallest generalized singular
values gives a reduced LFT model with a-priori bound ``2 * sum(truncated singular values)``. The
bound is certified a posteriori with :func:`~lpv_reduction_ros.core.analysis.certified_l2_bound`.
For affine models with ``Dvw = 0`` these are the Gramians of the vertex Lyapunov inequalities with
a D-scaled parameter channel.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
import scipy.linalg as sla

from ..errors import InfeasibleError, ModelValidationError, SolverError, VerificationError
from ..lft import Block, LFTSystem
from ..solvers import GRAMIAN_SOLVERS, ConicProblem, SolverSettings, solve_conic, solve_sdp, svec

__all__ = ["GeneralizedGramians", "structured_gramians", "balanced_truncation", "BalancedTruncation"]


@dataclass(frozen=True, eq=False)
class GeneralizedGramians:
    P: np.ndarray
    Q: np.ndarray
    Pd: tuple[np.ndarray, ...]
    Qd: tuple[np.ndarray, ...]
    blocks: tuple[Block, ...]
    solve_time: float
    n_sdp: int
    solver_status: tuple[str, str] = ("", "")  # of the last controllability / observability solve


def _blockdiag_var(cp, sizes):
    Vs = [cp.Variable((r, r), symmetric=True) for r in sizes]
    full = cp.bmat([[Vs[i] if i == j else np.zeros((sizes[i], sizes[j])) for j in range(len(sizes))]
                    for i in range(len(sizes))]) if sizes else None
    return Vs, full


def _solve(prob, solvers: SolverSettings, what: str) -> bool:
    """Solve through the solver layer; whether the accepted status is 'optimal' (not merely inaccurate)."""
    try:
        result = solve_sdp(prob, solvers, what=what)
    except InfeasibleError as exc:
        raise InfeasibleError(f"{what}: no structured Gramian exists (the model is not stable for arbitrarily fast "
                              f"parameter variation): {exc}") from exc
    return result.status == "optimal"


def _gramian_residual(A, B, Cv, Dvu, Bw, Dvw, P, Pds) -> np.ndarray:
    """The Gramian inequality's matrix at numerical ``(P, [P_j])`` (numpy; see :func:`_gramian_sdp`)."""
    Pd = sla.block_diag(*Pds) if Pds else np.zeros((0, 0))
    r11 = A @ P + P @ A.T + B @ B.T + Bw @ Pd @ Bw.T
    r12 = P @ Cv.T + B @ Dvu.T + Bw @ Pd @ Dvw.T
    r22 = Dvu @ Dvu.T + Dvw @ Pd @ Dvw.T - Pd
    M = np.block([[r11, r12], [r12.T, r22]]) if Pds else r11
    return 0.5 * (M + M.T)


def _check_gramian(args, P, Pds, what: str) -> None:
    """Re-verify a Gramian in numpy: ``P, P_j > 0`` and the inequality negative definite beyond rounding."""
    M = _gramian_residual(*args, P, Pds)
    rounding = 100.0 * M.shape[0] * np.finfo(float).eps * max(1.0, float(np.linalg.norm(M, 2)))
    lam = float(np.linalg.eigvalsh(M)[-1])
    low = min(float(np.linalg.eigvalsh(0.5 * (X + X.T))[0]) for X in [P, *Pds])
    if not (lam < -rounding and low > 0.0):
        raise VerificationError(f"{what}: the solver's Gramian does not verify in numpy (largest eigenvalue of the "
                                f"inequality {lam:.3e}, smallest eigenvalue of the Gramian {low:.3e})")


def _gramian_sdp(cp, A, B, Cv, Dvu, Bw, Dvw, W, Wd, sizes, eps: float, what: str, solvers: SolverSettings):
    """Structured controllability Gramian ``(P, [P_j])`` minimising ``trace(W P) + sum trace(W_j P_j)``.

    ``[[A P + P A' + B B' + Bw Pd Bw', P Cv' + B Dvu' + Bw Pd Dvw'],
    [., Dvu Dvu' + Dvw Pd Dvw' - Pd]] < 0`` with ``Pd = blkdiag(P_j)`` (one block per parameter).
    """
    nx, q = A.shape[0], Bw.shape[1]
    P = cp.Variable((nx, nx), symmetric=True)
    Pds, Pd = _blockdiag_var(cp, sizes)
    r11 = A @ P + P @ A.T + B @ B.T
    if q:
        r12 = P @ Cv.T + B @ Dvu.T + Bw @ Pd @ Dvw.T
        r22 = Dvu @ Dvu.T + Dvw @ Pd @ Dvw.T - Pd
        lmi = cp.bmat([[r11 + Bw @ Pd @ Bw.T, r12], [r12.T, r22]])
    else:
        lmi = r11
    lmi = 0.5 * (lmi + lmi.T)
    obj = cp.trace(W @ P) + sum(cp.trace(w @ v) for w, v in zip(Wd, Pds))
    cons = [lmi << -eps * np.eye(lmi.shape[0]), P >> eps * np.eye(nx)] + [v >> eps * np.eye(v.shape[0]) for v in Pds]
    optimal = _solve(cp.Problem(cp.Minimize(obj), cons), solvers, what)
    return np.array(P.value), [np.array(v.value) for v in Pds], optimal


def _gramian_conic(A, B, Cv, Dvu, Bw, Dvw, W, Wd, sizes, eps: float, what: str, solvers: SolverSettings):
    """:func:`_gramian_sdp`'s SDP given to Clarabel directly (:func:`~..solvers.solve_conic`, no cvxpy).

    The unknowns are the upper-triangle entries of ``P`` and of each ``P_j``; the inequality's
    columns are :func:`_gramian_residual` of each unit symmetric matrix, less its constant part.
    ``P > 0`` and ``P_j > 0`` are implied by the inequality (its (2,2) block gives ``P_d > Dvw P_d Dvw'``,
    then its (1,1) block a Lyapunov inequality with Hurwitz ``A``), so they are first left out: on
    the N = 10 chain that halved the solve time (docs/reduction.md). If the solution is not
    positive definite nonetheless, the SDP is solved again with them.
    """
    nx = A.shape[0]
    dims = [nx, *sizes]
    units = [(k, i, j) for k, n in enumerate(dims) for j in range(n) for i in range(j + 1)]
    zero = [np.zeros((n, n)) for n in dims]
    const = _gramian_residual(A, B, Cv, Dvu, Bw, Dvw, zero[0], zero[1:])
    weights = [W, *Wd]
    cols, c, unit_svecs = [], [], []
    for k, i, j in units:
        mats = [z.copy() for z in zero]
        mats[k][i, j] = mats[k][j, i] = 1.0
        cols.append(svec(_gramian_residual(A, B, Cv, Dvu, Bw, Dvw, mats[0], mats[1:]) - const))
        c.append(float(np.sum(weights[k] * mats[k])))
        unit_svecs.append(svec(mats[k]))
    # the inequality's cone: -(residual) - eps I >= 0
    rows_A, rows_b, cones = [np.array(cols).T], [svec(-const - eps * np.eye(const.shape[0]))], [const.shape[0]]

    def solve(with_positivity: bool):
        A_, b_, psd = list(rows_A), list(rows_b), list(cones)
        if with_positivity:
            for k, n in enumerate(dims):   # P - eps I >= 0, P_j - eps I >= 0
                block = np.zeros((n * (n + 1) // 2, len(units)))
                for col, (kk, _, _) in enumerate(units):
                    if kk == k:
                        block[:, col] = -unit_svecs[col]
                A_.append(block)
                b_.append(-svec(eps * np.eye(n)))
                psd.append(n)
        prob = ConicProblem(c=np.array(c), A=np.vstack(A_), b=np.concatenate(b_), psd=tuple(psd))
        try:
            x, result = solve_conic(prob, solvers, what=what)
        except InfeasibleError as exc:
            raise InfeasibleError(f"{what}: no structured Gramian exists (the model is not stable for arbitrarily fast "
                                  f"parameter variation): {exc}") from exc
        mats = [np.zeros((n, n)) for n in dims]
        for xv, (k, i, j) in zip(x, units):
            mats[k][i, j] = mats[k][j, i] = xv
        return mats, result.status == "optimal"

    mats, optimal = solve(False)
    if not all(float(np.linalg.eigvalsh(M)[0]) > 0.0 for M in mats if M.size):
        mats, optimal = solve(True)
    return mats[0], mats[1:], optimal


def _gramian_cvxpy(*args):
    import cvxpy as cp

    return _gramian_sdp(cp, *args)


#: How the Gramian SDPs reach the solver (``structured_gramians(interface=...)``): through cvxpy
#: (engine revision 6, and the joint barrier's reductions) or Clarabel directly (:func:`_gramian_conic`).
GRAMIAN_INTERFACES = MappingProxyType({"cvxpy": _gramian_cvxpy, "clarabel": _gramian_conic})


def structured_gramians(sys: LFTSystem, *, iterations: int = 2, eps: float = 1e-9,
                        solvers: SolverSettings = GRAMIAN_SOLVERS, interface: str = "cvxpy") -> GeneralizedGramians:
    """Structured generalized Gramians minimising ``trace(P Q)`` heuristically.

    The first pass minimises ``trace(P)`` and ``trace(Q)``; each further pass minimises
    ``trace(Q_prev P)`` and ``trace(P_prev Q)`` (with the channel parts weighted alike), the usual
    convex heuristic for the non-convex ``trace(P Q)``. The SDPs are solved with ``solvers``
    (core.solvers; an accepted inaccurate solution is used only if it passes the numpy check),
    through cvxpy or, ``interface="clarabel"``, given to Clarabel directly (:data:`GRAMIAN_INTERFACES`).

    Raises
    ------
    InfeasibleError
        No structured Gramian exists.
    SolverError
        The solver failed.
    VerificationError
        The returned Gramians do not satisfy their inequalities in numpy.
    """
    t0 = time.perf_counter()
    if interface not in GRAMIAN_INTERFACES:
        raise ModelValidationError(f"interface: must be one of {list(GRAMIAN_INTERFACES)}, got {interface!r}")
    solve = GRAMIAN_INTERFACES[interface]
    m = sys.merged()
    # A badly scaled model (e.g. an input gain of 1000, or states in units far apart) is solved in
    # equilibrated coordinates (.scaling: states, channels, scalar input and output
    # gains; exact congruences), and the Gramians are mapped back exactly.
    from .scaling import equilibrate

    sc = equilibrate(m)
    if sc.is_identity():
        return _gramians_with_retry(m, iterations=iterations, eps=eps, solvers=solvers, t0=t0, solve=solve)
    g = _gramians_with_retry(sc.apply(m), iterations=iterations, eps=eps, solvers=solvers, t0=t0, solve=solve)
    return sc.unscale_gramians(m, g)


def _gramians_with_retry(m: LFTSystem, *, iterations: int, eps: float, solvers: SolverSettings, t0: float,
                         solve) -> GeneralizedGramians:
    """The Gramians of merged ``m``, retried in frozen-balanced coordinates where the first solve fails."""
    try:
        return _structured_gramians(m, iterations=iterations, eps=eps, solvers=solvers, t0=t0, solve=solve)
    except (VerificationError, SolverError) as first:
        # A badly scaled model (e.g. an input gain of 100) can give Gramians that miss the numpy
        # check by rounding, or make the solver fail. The inequalities are congruent in other state
        # coordinates: solve and check them where the frozen model at the centre of the box is
        # balanced, then map back (P = T P~ T', Q = T^-T Q~ T^-1; the channel parts are unchanged).
        try:
            T = _frozen_balancing(m)
        except (np.linalg.LinAlgError, ValueError, ArithmeticError):
            raise first from None
        work = m.change_coordinates(T, np.eye(m.nw))
        # the solver meets "<= -eps I" only to its tolerance, relative to the data: ask for a
        # strictness above it if the same eps fails again (the Gramians grow by O(eps) only)
        strict = max(eps, 1e-7 * max(1.0, float(np.linalg.norm(work.system_matrix(), 2))))
        errors = [str(first)]
        for eps_try in dict.fromkeys((eps, strict)):
            try:
                g = _structured_gramians(work, iterations=iterations, eps=eps_try, solvers=solvers, t0=t0, solve=solve)
                break
            except (VerificationError, SolverError) as exc:
                errors.append(f"in balanced coordinates (eps {eps_try:.1e}): {exc}")
        else:
            raise type(first)("; ".join(errors))
        Ti = np.linalg.inv(T)
        P, Q = T @ g.P @ T.T, Ti.T @ g.Q @ Ti
        return GeneralizedGramians(P=0.5 * (P + P.T), Q=0.5 * (Q + Q.T), Pd=g.Pd, Qd=g.Qd, blocks=g.blocks,
                                   solve_time=time.perf_counter() - t0, n_sdp=g.n_sdp,
                                   solver_status=tuple(f"{st} (balanced coordinates)" for st in g.solver_status))


def _frozen_balancing(m: LFTSystem) -> np.ndarray:
    """``T`` (``x = T x~``) balancing the Gramians of the frozen model at delta = 0 with all inputs and outputs."""
    B = np.hstack([m.Bw, m.Bu])
    C = np.vstack([m.Cv, m.Cy])
    Wc = sla.solve_continuous_lyapunov(m.A, -B @ B.T)
    Wo = sla.solve_continuous_lyapunov(m.A.T, -C.T @ C)
    _, Ti = _balancing_transform(Wc, Wo)
    if not np.all(np.isfinite(Ti)) or np.linalg.cond(Ti) > 1e14:
        raise ValueError("no usable balancing transformation")
    return Ti


def _balancing_transform(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(T, T^-1)`` with ``T P T' = T^-T Q T^-1`` diagonal (eigenvalues floored at 1e-12 of the largest)."""
    def factor(W):
        w, V = np.linalg.eigh(0.5 * (W + W.T))
        return V * np.sqrt(np.maximum(w, 1e-12 * max(float(w[-1]), 1e-300)))

    Lp, Lq = factor(P), factor(Q)
    U, sv, Vt = np.linalg.svd(Lq.T @ Lp)
    return (U * sv ** -0.5).T @ Lq.T, Lp @ Vt.T * sv ** -0.5


def _structured_gramians(m: LFTSystem, *, iterations: int, eps: float, solvers: SolverSettings, t0: float,
                         solve) -> GeneralizedGramians:
    nx = m.nx
    sizes = [b.size for b in m.blocks]
    WP, WQ = np.eye(nx), np.eye(nx)
    WPd = [np.eye(r) for r in sizes]
    WQd = [np.eye(r) for r in sizes]
    n_sdp = 0
    P_val = Q_val = None
    Pd_val: list = []
    Qd_val: list = []
    ctrl_args = (m.A, m.Bu, m.Cv, m.Dvu, m.Bw, m.Dvw)
    # The observability inequality is the controllability one of the dual LFT
    # (A', Cy', Bw', Dyw'; channels Cv', Dvw'), so one SDP serves both.
    obs_args = (m.A.T, m.Cy.T, m.Bw.T, m.Dyw.T, m.Cv.T, m.Dvw.T)
    # Clarabel often stops at 'optimal_inaccurate' on these SDPs (e.g. every pass for small LTI
    # models in the tests): the Gramians are then used only because they pass the numpy check
    # below; the statuses are recorded in the result.
    statuses = ("", "")
    for _ in range(max(1, iterations)):
        P_val, Pd_val, ok_p = solve(*ctrl_args, WQ, WQd, sizes, eps, "controllability Gramian", solvers)
        Q_val, Qd_val, ok_q = solve(*obs_args, WP, WPd, sizes, eps, "observability Gramian", solvers)
        n_sdp += 2
        statuses = tuple("optimal" if ok else "optimal_inaccurate" for ok in (ok_p, ok_q))
        # weights for the next pass, normalised so that neither term dominates
        WQ, WP = Q_val / np.trace(Q_val), P_val / np.trace(P_val)
        WQd = [v / max(np.trace(v), 1e-300) for v in Qd_val]
        WPd = [v / max(np.trace(v), 1e-300) for v in Pd_val]
    _check_gramian(ctrl_args, P_val, Pd_val, "controllability Gramian")
    _check_gramian(obs_args, Q_val, Qd_val, "observability Gramian")
    return GeneralizedGramians(P=0.5 * (P_val + P_val.T), Q=0.5 * (Q_val + Q_val.T), Pd=tuple(Pd_val), Qd=tuple(Qd_val),
                               blocks=m.blocks, solve_time=time.perf_counter() - t0, n_sdp=n_sdp,
                               solver_status=statuses)


def _balance(P: np.ndarray, Q: np.ndarray):
    """``T, Tinv, sigma`` with ``Tinv P Tinv' = T' Q T = diag(sigma)`` (square-root method)."""
    Lp = np.linalg.cholesky(0.5 * (P + P.T))
    Lq = np.linalg.cholesky(0.5 * (Q + Q.T))
    U, s, Vt = np.linalg.svd(Lq.T @ Lp)
    root = np.sqrt(s)
    T = Lp @ Vt.T / root
    Tinv = (U.T @ Lq.T) / root[:, None]
    return T, Tinv, s


@dataclass(frozen=True, eq=False)
class BalancedTruncation:
    """Result of :func:`balanced_truncation`."""

    reduced: LFTSystem
    state_singular_values: np.ndarray
    channel_singular_values: tuple[np.ndarray, ...]
    a_priori_bound: float
    gramians: GeneralizedGramians

    def to_dict(self) -> dict:
        return {"state_singular_values": self.state_singular_values.tolist(),
                "channel_singular_values": [s.tolist() for s in self.channel_singular_values],
                "a_priori_bound": self.a_priori_bound, "gramian_solve_time": self.gramians.solve_time,
                "n_sdp": self.gramians.n_sdp}


def balanced_truncation(sys: LFTSystem, order: int, *, channels: dict[str, int] | None = None,
                        gramians: GeneralizedGramians | None = None, iterations: int = 2) -> BalancedTruncation:
    """LPV balanced truncation to ``order`` states (and, optionally, fewer delta channels).

    Parameters
    ----------
    sys : LFTSystem
    order : int
        Number of states kept, ``0 <= order < sys.nx``.
    channels : dict, optional
        Number of delta channels to keep per parameter (default: all). Channels are balanced within
        each parameter's block, so the reduced Delta is still ``delta_j I``.
    gramians : GeneralizedGramians, optional
        Precomputed Gramians of ``sys`` (as returned by :func:`structured_gramians`).

    Returns
    -------
    BalancedTruncation
        The reduced model (merged blocks) and the a-priori bound ``2 * sum`` of the truncated
        state and channel singular values.
    """
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 0 <= order < sys.nx:
        raise ModelValidationError(f"order: must be an integer in 0..{sys.nx - 1} (the model has {sys.nx} states), got {order!r}")
    m = sys.merged()
    gram = gramians if gramians is not None else structured_gramians(m, iterations=iterations)
    T, Tinv, sig = _balance(gram.P, gram.Q)
    keep = {b.parameter: b.size for b in m.blocks}
    for name, k in (channels or {}).items():
        if name not in keep:
            raise ModelValidationError(f"channels: unknown parameter {name!r} (known: {list(keep)})")
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= keep[name]:
            raise ModelValidationError(f"channels: parameter {name!r} needs 1..{keep[name]} channels, got {k!r}")
        keep[name] = int(k)
    Td_list, Tdinv_list, sigd = [], [], []
    for b, Pd, Qd in zip(m.blocks, gram.Pd, gram.Qd):
        Td, Tdinv, sd = _balance(Pd, Qd)
        Td_list.append(Td[:, :keep[b.parameter]])
        Tdinv_list.append(Tdinv[:keep[b.parameter]])
        sigd.append(sd)
    Tr, Tinvr = T[:, :order], Tinv[:order]
    if m.blocks:
        Tdr = sla.block_diag(*Td_list)
        Tdinvr = sla.block_diag(*Tdinv_list)
    else:
        Tdr = Tdinvr = np.zeros((0, 0))
    new_blocks = tuple(Block(b.parameter, keep[b.parameter]) for b in m.blocks)
    red = LFTSystem(A=Tinvr @ m.A @ Tr, Bw=Tinvr @ m.Bw @ Tdr, Bu=Tinvr @ m.Bu, Cv=Tdinvr @ m.Cv @ Tr,
                    Dvw=Tdinvr @ m.Dvw @ Tdr, Dvu=Tdinvr @ m.Dvu, Cy=m.Cy @ Tr, Dyw=m.Dyw @ Tdr, Dyu=m.Dyu,
                    parameters=m.parameters, blocks=new_blocks)
    bound = 2.0 * (float(np.sum(sig[order:])) + sum(float(np.sum(sd[keep[b.parameter]:])) for b, sd in zip(m.blocks, sigd)))
    return BalancedTruncation(reduced=red, state_singular_values=sig, channel_singular_values=tuple(sigd),
                              a_priori_bound=bound, gramians=gram)


def balanced_realization(sys: LFTSystem, *, gramians: GeneralizedGramians | None = None, iterations: int = 1) -> LFTSystem:
    """The same system in coordinates where its structured Gramians are equal and diagonal.

    States and, within each parameter block, delta channels are transformed (a channel transform
    inside a block commutes with ``delta I``, so the system is unchanged). Synthesis LMIs on a model
    in these coordinates are well scaled; nothing is truncated.
    """
    m = sys.merged()
    gram = gramians if gramians is not None else structured_gramians(m, iterations=iterations)
    T, Tinv, _ = _balance(gram.P, gram.Q)
    if m.blocks:
        pairs = [_balance(Pd, Qd)[:2] for Pd, Qd in zip(gram.Pd, gram.Qd)]
        Td = sla.block_diag(*[p[0] for p in pairs])
        Tdinv = sla.block_diag(*[p[1] for p in pairs])
    else:
        Td = Tdinv = np.zeros((0, 0))
    return LFTSystem(A=Tinv @ m.A @ T, Bw=Tinv @ m.Bw @ Td, Bu=Tinv @ m.Bu, Cv=Tdinv @ m.Cv @ T,
                     Dvw=Tdinv @ m.Dvw @ Td, Dvu=Tdinv @ m.Dvu, Cy=m.Cy @ T, Dyw=m.Dyw @ Td, Dyu=m.Dyu,
                     parameters=m.parameters, blocks=m.blocks)
