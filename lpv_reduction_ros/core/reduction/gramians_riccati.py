"""Structured Gramians without an SDP: Riccati solutions at scalar channel multipliers.

For fixed channel multipliers ``P_d = blkdiag(c_j I)`` the controllability Gramian inequality of
:mod:`.balanced` is a KYP inequality in ``P`` (``A_kyp = A'``, ``B_kyp = Cv'``)::

    [[A P + P A' + Q,  P Cv' + S], [.,  R]] < 0,
    Q = Bw P_d Bw' + Bu Bu',  S = Bw P_d Dvw' + Bu Dvu',  R = Dvw P_d Dvw' + Dvu Dvu' - P_d,

whose smallest solution is the stabilising solution of the Riccati equation (:mod:`...kyp.riccati`).
With ``Q`` raised by ``eps * ||Q|| I`` that solution satisfies the strict inequality, so it is a
structured Gramian, checked in numpy as the SDP's are. The scalars ``c_j`` are chosen by a
log-grid and golden-section search on the same objective as the SDP (``trace(W P) + sum
trace(W_j P_j)``), per block in turn. The result is the SDP's optimum over a smaller set (scalar
rather than full ``P_j``), so its a-priori bound is valid but can be larger; the cost is ``O(n^3)``
per evaluation instead of an SDP with ``n^2/2`` variables, which does not finish for ``n >= 100``.
"""

from __future__ import annotations

import time
from types import MappingProxyType

import numpy as np
from threadpoolctl import threadpool_limits

from ..errors import InfeasibleError, ModelValidationError
from ..kyp.riccati import riccati_pair
from ..linalg import lbfgs_direction
from ..lft import LFTSystem
from .balanced import GeneralizedGramians, _check_gramian

__all__ = ["riccati_gramians", "GRAMIAN_METHODS", "GRAMIAN_SDP_MAX_STATES", "resolve_gramian_method"]

#: Points of the log grid of each channel scale: ``SPAN`` decades either side of the natural scale
#: ``||Bu||^2 / ||Bw||^2`` (where ``c Bw Bw'`` and ``Bu Bu'`` weigh alike), above the smallest ``c`` with ``R < 0``.
GRID_POINTS = 25
SPAN = 6.0
#: Golden-section steps refining the best grid interval.
GOLDEN_STEPS = 14
#: L-BFGS iterations of the full-block refinement of each Gramian (engine revision 6; 200 before).
#: The refinement is the dominant cost (about 85 % of the evaluations at N = 20), and more
#: iterations did not give a better truncation: the a-priori bound of the order-4 truncation was 2.50 with 40 and 6.32 with 200
#: iterations at N = 10 (0.5 s against 1.1 s of CPU), 2.47 against 8.22 at N = 20 (2.2 s against
#: 5.9 s) (the trace heuristic's second pass is weighted by the first pass's Gramians; measured
#: with a /tmp script timing riccati_gramians and balanced_truncation, load 8-10).
REFINE_ITERATIONS = 40
#: Shift-homotopy stages and L-BFGS iterations per stage (scalar multipliers infeasible).
HOMOTOPY_STAGES = 40
HOMOTOPY_ITERATIONS = 30
#: Fraction of the last shift decrease kept back from the edge at each stage.
HOMOTOPY_MARGIN = 0.2
_GOLD = 0.5 * (np.sqrt(5.0) - 1.0)


def _kyp_data(args, Pd, q_raise, shift=0.0):
    A, B, Cv, Dvu, Bw, Dvw = args
    if shift:
        A = A - shift * np.eye(A.shape[0])
    Q = Bw @ Pd @ Bw.T + B @ B.T + q_raise * np.eye(A.shape[0])
    S = Bw @ Pd @ Dvw.T + B @ Dvu.T
    R = Dvw @ Pd @ Dvw.T + Dvu @ Dvu.T - Pd
    return A.T, Cv.T, Q, S, 0.5 * (R + R.T)


def _raise(args, Pd, eps) -> float:
    A, B, _, _, Bw, _ = args
    return eps * max(float(np.linalg.norm(Bw @ Pd @ Bw.T + B @ B.T, 2)), 1e-300)


def _gramian_at(args, Pd, q_raise, W, Wd, sizes, *, gradient: bool, shift: float = 0.0):
    """Objective, ``P`` and (optionally) the gradient in ``P_d``'s blocks at channel multiplier ``Pd``.

    ``InfeasibleError`` if the inequality has no solution there. The gradient of
    ``trace(W P_min)`` is ``T' M T - M_22`` with ``M = Z' Y Z``, ``Z = [I, -K']``, ``Y`` the
    closed-loop Lyapunov solution of ``W`` and ``T = [Bw; Dvw]`` (envelope theorem on the Riccati
    equation), restricted to the diagonal blocks.
    """
    import scipy.linalg as sla

    Ak, Bk, Q, S, R = _kyp_data(args, Pd, q_raise, shift)
    n = Ak.shape[0]
    if not sizes:
        P = sla.solve_continuous_lyapunov(Ak.T, -Q)
        P = 0.5 * (P + P.T)
        return float(np.sum(W * P)), P, []
    if np.linalg.eigvalsh(R)[-1] >= 0.0:
        raise InfeasibleError("channel multiplier too small (R is not negative definite)")
    P = riccati_pair(Ak, Bk, Q, S, R).X_min
    if np.linalg.eigvalsh(P)[0] <= 0.0:
        raise InfeasibleError("the Riccati solution is not positive definite")
    off = np.cumsum([0] + list(sizes))
    blocks = [Pd[off[j]:off[j + 1], off[j]:off[j + 1]] for j in range(len(sizes))]
    value = float(np.sum(W * P)) + sum(float(np.sum(w * b)) for w, b in zip(Wd, blocks))
    if not gradient:
        return value, P, []
    A, B, Cv, Dvu, Bw, Dvw = args
    K = np.linalg.solve(R, Bk.T @ P + S.T)
    Acl = Ak - Bk @ K
    Y = sla.solve_continuous_lyapunov(Acl, -W)
    Z = np.hstack([np.eye(n), -K.T])
    M = Z.T @ (0.5 * (Y + Y.T)) @ Z
    T = np.vstack([Bw, Dvw])
    GE = T.T @ M @ T - M[n:, n:]
    grads = [0.5 * (GE[off[j]:off[j + 1], off[j]:off[j + 1]] + GE[off[j]:off[j + 1], off[j]:off[j + 1]].T) + w
             for j, w in enumerate(Wd)]
    return value, P, grads


def _objective(args, scales, sizes, eps, W, Wd, shift=0.0):
    Pd = np.diag(np.repeat(scales, sizes)) if sizes else np.zeros((0, 0))
    try:
        value, P, _ = _gramian_at(args, Pd, _raise(args, Pd, eps), W, Wd, sizes, gradient=False, shift=shift)
    except InfeasibleError:
        return np.inf, None
    return value, (P, [c * np.eye(r) for c, r in zip(scales, sizes)])


def _lowest_scale(args, sizes, j, scales) -> float:
    """The smallest ``c_j`` with ``R < 0`` for the other scales fixed (bisection on a log scale)."""
    _, _, _, Dvu, _, Dvw = args
    off = np.cumsum([0] + list(sizes))
    sl = slice(off[j], off[j + 1])
    # R_jj = Dvw_j. Pd Dvw_j.' + Dvu_j Dvu_j' - c_j I must be < 0: c_j above its top eigenvalue
    Pd = np.diag(np.repeat(scales, sizes))
    Rjj = Dvw[sl] @ Pd @ Dvw[sl].T + Dvu[sl] @ Dvu[sl].T
    return max(float(np.linalg.eigvalsh(0.5 * (Rjj + Rjj.T))[-1]), 1e-12) * 1.0001


def _natural_scale(args) -> float:
    _, B, _, _, Bw, _ = args
    return max(float(np.linalg.norm(B, 2)) ** 2, 1e-300) / max(float(np.linalg.norm(Bw, 2)) ** 2, 1e-300)


def _grid(lo: float, nat: float) -> np.ndarray:
    top = max(nat * 10.0 ** SPAN, lo * 10.0 ** (2 * SPAN))
    bottom = max(lo, nat * 10.0 ** -SPAN)
    return np.exp(np.linspace(np.log(bottom), np.log(top), GRID_POINTS))


def _search_block(args, scales, sizes, j, eps, W, Wd):
    """Minimise the objective over ``c_j`` (log grid, then golden section in the best interval)."""
    lo = _lowest_scale(args, sizes, j, scales)
    grid = _grid(lo, _natural_scale(args))
    vals = []
    for c in grid:
        trial = scales.copy()
        trial[j] = c
        vals.append(_objective(args, trial, sizes, eps, W, Wd)[0])
    vals = np.array(vals)
    if not np.any(np.isfinite(vals)):
        raise InfeasibleError("no structured Gramian with scalar channel multipliers was found on the search grid")
    i = int(np.argmin(vals))
    a, b = np.log(grid[max(i - 1, 0)]), np.log(grid[min(i + 1, len(grid) - 1)])

    def f(logc):
        trial = scales.copy()
        trial[j] = np.exp(logc)
        return _objective(args, trial, sizes, eps, W, Wd)[0]

    x1, x2 = b - _GOLD * (b - a), a + _GOLD * (b - a)
    f1, f2 = f(x1), f(x2)
    for _ in range(GOLDEN_STEPS):
        if f1 <= f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - _GOLD * (b - a)
            f1 = f(x1)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + _GOLD * (b - a)
            f2 = f(x2)
    candidates = [(vals[i], grid[i]), (f1, np.exp(x1)), (f2, np.exp(x2))]
    best = min(candidates, key=lambda t: t[0])
    out = scales.copy()
    out[j] = best[1]
    return out


def _refine_full(args, Pd0, sizes, q_raise, W, Wd, maxit: int, tol: float, shift: float = 0.0):
    """Full-block channel multipliers: L-BFGS from ``Pd0`` on the convex ``trace(W P_min(Pd)) + sum trace(W_j P_j)``.

    The function is convex (a partial minimum of a linear function over an LMI set) and finite
    exactly on the open set where a Gramian exists; it grows without bound towards its edge, so a
    backtracking line search that rejects infeasible points keeps every iterate feasible.
    """
    off = np.cumsum([0] + list(sizes))
    k = len(sizes)

    def assemble(blocks):
        Pd = np.zeros((off[-1], off[-1]))
        for j in range(k):
            Pd[off[j]:off[j + 1], off[j]:off[j + 1]] = blocks[j]
        return Pd

    def pack(blocks):
        return np.concatenate([b.ravel() for b in blocks])

    def unpack(x):
        return [x[sum(r * r for r in sizes[:j]):sum(r * r for r in sizes[:j + 1])].reshape(sizes[j], sizes[j])
                for j in range(k)]

    def evaluate(x, gradient=True):
        blocks = unpack(x)
        blocks = [0.5 * (b + b.T) for b in blocks]
        try:
            f, P, g = _gramian_at(args, assemble(blocks), q_raise, W, Wd, sizes, gradient=gradient, shift=shift)
        except InfeasibleError:
            return np.inf, None, None
        return f, P, (pack(g) if gradient else None)

    x = pack([Pd0[off[j]:off[j + 1], off[j]:off[j + 1]] for j in range(k)])
    f, P, g = evaluate(x)
    if not np.isfinite(f):
        raise InfeasibleError("the start of the full-block refinement is not feasible")
    hist_s, hist_y = [], []
    f_start = f
    for _ in range(maxit):
        d = lbfgs_direction(g, hist_s, hist_y, first_scale=0.1 * np.linalg.norm(x) / max(np.linalg.norm(g), 1e-300))
        slope = float(g @ d)
        if slope >= 0.0:
            hist_s.clear()
            hist_y.clear()
            d = -g * 0.1 * np.linalg.norm(x) / max(np.linalg.norm(g), 1e-300)
            slope = float(g @ d)
        t = 1.0
        for _ls in range(40):
            xn = x + t * d
            fn, Pn, gn = evaluate(xn)
            if np.isfinite(fn) and fn <= f + 1e-4 * t * slope:
                break
            t *= 0.5
        else:
            break
        s_, y_ = xn - x, gn - g
        if s_ @ y_ > 1e-12 * np.linalg.norm(s_) * np.linalg.norm(y_):
            hist_s.append(s_)
            hist_y.append(y_)
            if len(hist_s) > 10:
                hist_s.pop(0)
                hist_y.pop(0)
        decrease = f - fn
        x, f, P, g = xn, fn, Pn, gn
        if decrease <= tol * abs(f_start):
            break
    blocks = [0.5 * (b + b.T) for b in unpack(x)]
    return P, blocks


def _feasible(args, Pd, q_raise, sizes, shift) -> bool:
    try:
        _gramian_at(args, Pd, q_raise, np.eye(args[0].shape[0]), [np.zeros((r, r)) for r in sizes], sizes,
                    gradient=False, shift=shift)
    except InfeasibleError:
        return False
    return True


def _scalar_start(args, sizes, eps, W, Wd, shift):
    k = len(sizes)
    lo = max(_lowest_scale(args, sizes, j, np.zeros(k)) for j in range(k))
    best = (np.inf, np.ones(k))
    for c in _grid(lo, _natural_scale(args)):
        v = _objective(args, np.full(k, c), sizes, eps, W, Wd, shift)[0]
        if v < best[0]:
            best = (v, np.full(k, c))
    return best


def _homotopy_start(args, sizes, eps, W, Wd, refine_tol):
    """Full-block multipliers with a Gramian, found by a shift homotopy when scalar ones have none.

    With ``A`` replaced by ``A - sigma I`` every stable enough inequality has scalar multipliers for a
    large ``sigma``. Each stage re-centres the multipliers by minimising the objective at the
    current shift (it grows without bound towards the edge of the feasible set, so its minimiser
    keeps a distance from it), then lowers the shift as far as those multipliers stay feasible
    (bisection). It ends when the shift reaches zero.
    """
    A = args[0]
    scale = max(float(np.max(np.abs(np.linalg.eigvals(A).real))), 1e-12)
    shift = 0.0
    for _ in range(60):
        shift = scale if shift == 0.0 else 2.0 * shift
        best = _scalar_start(args, sizes, eps, W, Wd, shift)
        if np.isfinite(best[0]):
            break
    else:
        raise InfeasibleError("structured Gramian (riccati): no feasible shifted start was found")
    Pd = np.diag(np.repeat(best[1], sizes))
    q_raise = _raise(args, Pd, eps)
    for _ in range(HOMOTOPY_STAGES):
        _, blocks = _refine_full(args, Pd, sizes, q_raise, W, Wd, HOMOTOPY_ITERATIONS, refine_tol, shift=shift)
        Pd = _blocks_matrix(blocks)
        if _feasible(args, Pd, q_raise, sizes, 0.0):
            return Pd, q_raise
        lo, hi = 0.0, shift
        for _b in range(30):
            mid = 0.5 * (lo + hi)
            if _feasible(args, Pd, q_raise, sizes, mid):
                hi = mid
            else:
                lo = mid
        # the smallest feasible shift for these multipliers is hi; keep a margin from that edge so
        # the next re-centring starts strictly inside
        shift = hi + HOMOTOPY_MARGIN * (shift - hi)
    raise InfeasibleError(f"structured Gramian (riccati): the shift homotopy stopped at shift {shift:.3e} > 0 "
                          f"after {HOMOTOPY_STAGES} stages (the model may not be stable for arbitrarily fast variation)")


def _blocks_matrix(blocks):
    import scipy.linalg as sla
    return sla.block_diag(*blocks)


def _one_gramian(args, sizes, eps, W, Wd, sweeps: int, refine_iterations: int, refine_tol: float):
    k = len(sizes)
    if not k:
        value, sol = _objective(args, np.ones(0), sizes, eps, W, Wd)
        if sol is None:
            raise InfeasibleError("no Gramian: the state matrix is not Hurwitz")
        return sol
    best = _scalar_start(args, sizes, eps, W, Wd, 0.0)
    if np.isfinite(best[0]):
        scales = best[1]
        for _ in range(sweeps):
            for j in range(k):
                scales = _search_block(args, scales, sizes, j, eps, W, Wd)
        Pd0 = np.diag(np.repeat(scales, sizes))
        q_raise = _raise(args, Pd0, eps)
    else:
        Pd0, q_raise = _homotopy_start(args, sizes, eps, W, Wd, refine_tol)
    return _refine_full(args, Pd0, sizes, q_raise, W, Wd, max(refine_iterations, 1), refine_tol)


def riccati_gramians(sys: LFTSystem, *, iterations: int = 2, eps: float = 1e-7, sweeps: int = 1,
                     refine_iterations: int = REFINE_ITERATIONS, refine_tol: float = 1e-7) -> GeneralizedGramians:
    """Structured Gramians from Riccati equations at searched scalar channel multipliers.

    Parameters
    ----------
    sys : LFTSystem
    iterations : int
        Passes of the ``trace(P Q)`` heuristic, as :func:`.balanced.structured_gramians`.
    eps : float
        Relative raise of ``Q`` that makes the Riccati solution strictly feasible.
    sweeps : int
        Block-by-block refinements of the channel scales after the common scale.

    Raises
    ------
    InfeasibleError
        No Gramian with scalar channel multipliers was found (the SDP route may still find one).
    VerificationError
        A Gramian does not satisfy its inequality in numpy.
    """
    # many small factorisations: BLAS threads only add synchronisation (at N = 50, 100 states, on the
    # loaded 2-core machine the four Gramians took 35 s of wall time with one thread, 565 s in the bench with two)
    with threadpool_limits(limits=1, user_api="blas"):
        t0 = time.perf_counter()
        m = sys.merged()
        nx = m.nx
        sizes = [b.size for b in m.blocks]
        ctrl_args = (m.A, m.Bu, m.Cv, m.Dvu, m.Bw, m.Dvw)
        obs_args = (m.A.T, m.Cy.T, m.Bw.T, m.Dyw.T, m.Cv.T, m.Dvw.T)
        WP, WQ = np.eye(nx), np.eye(nx)
        WPd = [np.eye(r) for r in sizes]
        WQd = [np.eye(r) for r in sizes]
        for _ in range(max(1, iterations)):
            P, Pds = _one_gramian(ctrl_args, sizes, eps, WQ, WQd, sweeps, refine_iterations, refine_tol)
            Q, Qds = _one_gramian(obs_args, sizes, eps, WP, WPd, sweeps, refine_iterations, refine_tol)
            WQ, WP = Q / np.trace(Q), P / np.trace(P)
            WQd = [v / max(np.trace(v), 1e-300) for v in Qds]
            WPd = [v / max(np.trace(v), 1e-300) for v in Pds]
        _check_gramian(ctrl_args, P, Pds, "controllability Gramian (riccati)")
        _check_gramian(obs_args, Q, Qds, "observability Gramian (riccati)")
    return GeneralizedGramians(P=0.5 * (P + P.T), Q=0.5 * (Q + Q.T), Pd=tuple(Pds), Qd=tuple(Qds), blocks=m.blocks,
                               solve_time=time.perf_counter() - t0, n_sdp=0, solver_status=("riccati", "riccati"))


#: Models with more states than this get their Gramians from the Riccati route under ``"auto"``:
#: the SDP (``n^2/2`` variables through cvxpy) took 1.4 s at 20 states and does not finish at 100.
GRAMIAN_SDP_MAX_STATES = 40


def _sdp_gramians(sys: LFTSystem) -> GeneralizedGramians:
    from .balanced import structured_gramians

    return structured_gramians(sys)


def _direct_sdp_gramians(sys: LFTSystem) -> GeneralizedGramians:
    """The same SDPs given to Clarabel directly (no cvxpy; ``structured_gramians(interface="clarabel")``)."""
    from .balanced import structured_gramians

    return structured_gramians(sys, interface="clarabel")


#: Structured-Gramian methods by name (``ReductionSettings.gramians``).
def _equilibrated_riccati_gramians(sys: LFTSystem) -> GeneralizedGramians:
    """:func:`riccati_gramians` of the power-of-two equilibrated model (.scaling), mapped back exactly."""
    from .scaling import equilibrate

    m = sys.merged()
    sc = equilibrate(m)
    if sc.is_identity():
        return riccati_gramians(m)
    return sc.unscale_gramians(m, riccati_gramians(sc.apply(m)))


GRAMIAN_METHODS = MappingProxyType({"sdp": _sdp_gramians, "sdp-direct": _direct_sdp_gramians,
                                    "riccati": _equilibrated_riccati_gramians})


def resolve_gramian_method(method: str, n_states: int, *, direct: bool = False) -> str:
    """The method ``"auto"`` stands for at ``n_states`` states (other names unchanged).

    ``direct``: the SDP is ``"sdp-direct"`` (Clarabel without cvxpy; the reductions whose analysis
    route is the Riccati one, engine revision 7) instead of ``"sdp"`` (through cvxpy).
    """
    if method == "auto":
        if n_states > GRAMIAN_SDP_MAX_STATES:
            return "riccati"
        return "sdp-direct" if direct else "sdp"
    if method not in GRAMIAN_METHODS:
        raise ModelValidationError(f"gramians: must be 'auto' or one of {list(GRAMIAN_METHODS)}, got {method!r}")
    return method
