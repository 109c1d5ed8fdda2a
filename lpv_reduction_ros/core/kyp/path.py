"""Path following on the Riccati-gap barrier: damped Newton steps for a decreasing barrier weight.

``minimise  y[objective] / scale + mu * phi(y)`` for ``mu = mu0, mu0 * factor, ...``: each stage
starts from the previous stage's end point, which is strictly inside the domain, and takes damped
Newton steps with the exact Hessian. The Hessian is indefinite when the problem is not convex (a
controller's entries are variables): it is shifted by its smallest eigenvalue plus a
Levenberg-Marquardt term. A backtracking line search accepts only points inside the domain (every
iterate is a certificate) that decrease the barrier function (Armijo).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from ..errors import ModelValidationError, VerificationError
from ..linalg import lbfgs_direction
from .barrier import GapBarrier
from .krylov import CurvatureMemory, truncated_cg

__all__ = ["PathSettings", "StageRecord", "PathResult", "follow_path", "central_mu", "group_diagonal", "STEP_METHODS"]

#: Inner step methods of a barrier stage.
STEP_METHODS = ("newton", "newton-cg", "lbfgs")


@dataclass(frozen=True)
class PathSettings:
    """Schedule and budgets of the path following (keyword-only, validated).

    Attributes
    ----------
    mu0, mu_factor, max_stages : float, float, int
        Barrier weight of the first stage, its decrease per stage, the number of stages.
    stage_iterations : int
        Newton iterations per stage; the first stage gets ``first_stage_factor`` times as many.
    tol : float
        Stop when the objective changed by less than ``tol`` (relative) over a stage (from the
        fourth stage on), or when ``mu`` times the barrier parameter is below ``tol`` times the
        objective.
    decrement_tol : float
        A stage ends when the Newton decrement ``-g' dy`` falls below it.
    stop_below : float or None
        Stop as soon as the objective is below this value (phase one: a negative slack).
    steps : {"newton", "newton-cg", "lbfgs"}
        Inner steps: exact Newton (``p`` Lyapunov solves and a ``p x p`` Gram matrix per step),
        truncated Newton with exact Hessian-vector products and preconditioned conjugate gradients
        (``O(n^3)`` per product, whatever ``p``), or L-BFGS (one gradient per step).
    lbfgs_memory : int
        Correction pairs kept by L-BFGS.
    cg_iterations : int
        Conjugate-gradient iterations per truncated Newton step at most.
    cg_tol : float
        Relative residual at which the conjugate gradients stop.
    cg_memory : int
        Truncated Newton steps: curvature pairs of the stage's earlier conjugate gradients kept as
        an L-BFGS preconditioner on top of the diagonal (:class:`.krylov.CurvatureMemory`; reset at
        every stage). ``0``: the diagonal alone (the behaviour before, and the reductions').
    cg_pairs : int
        Pairs kept of each solve (evenly spaced over its iterations).
    cg_carry : bool
        With ``cg_memory``: carry the curvature pairs from one stage to the next (scaled by the weight's
        decrease and, after a re-centring, mapped by :func:`follow_path`'s ``transport``; without a
        ``transport`` a re-centring clears them). ``False``: every stage starts with an empty memory
        (engine revision 8, and the reductions').
    centring : float or None
        Adaptive centring: a stage also ends once the Newton decrement is at most ``centring * mu``
        (the decrement of ``f / mu`` below ``centring``: the point is near enough to the central
        path for the next, smaller ``mu``). ``None``: a stage runs until ``decrement_tol`` or its
        budget (the fixed schedule).
    certified_tol : float or None
        With a ``certify`` callback (:func:`follow_path`): stop once the certified bound decreased
        by less than this (relative) over a stage, or increased. ``None``: no such stop.
    predict_gain : bool
        With ``certified_tol``: also stop once the next stage's gain, extrapolated from the last two
        (``gain^2 / previous gain``), is below ``certified_tol``.
    """

    mu0: float = 1e-3
    mu_factor: float = 0.25
    max_stages: int = 10
    stage_iterations: int = 60
    first_stage_factor: int = 5
    tol: float = 1e-4
    decrement_tol: float = 1e-9
    stop_below: float | None = None
    steps: str = "newton"
    lbfgs_memory: int = 20
    cg_iterations: int = 60
    cg_tol: float = 0.05
    cg_memory: int = 0
    cg_pairs: int = 30
    cg_carry: bool = False
    centring: float | None = None
    certified_tol: float | None = None
    predict_gain: bool = False

    def __post_init__(self) -> None:
        if self.steps not in STEP_METHODS:
            raise ModelValidationError(f"steps: must be one of {STEP_METHODS}, got {self.steps!r}")
        if isinstance(self.lbfgs_memory, bool) or not isinstance(self.lbfgs_memory, int) or self.lbfgs_memory < 1:
            raise ModelValidationError(f"lbfgs_memory: must be a positive integer, got {self.lbfgs_memory!r}")
        for name in ("mu0", "tol", "decrement_tol"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ModelValidationError(f"{name}: must be a positive finite number, got {v!r}")
        for name in ("centring", "certified_tol"):
            c = getattr(self, name)
            if c is not None and (isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) or c <= 0):
                raise ModelValidationError(f"{name}: must be a positive finite number or None, got {c!r}")
        if not isinstance(self.cg_carry, bool):
            raise ModelValidationError(f"cg_carry: must be true or false, got {self.cg_carry!r}")
        if not (isinstance(self.mu_factor, (int, float)) and 0 < self.mu_factor < 1):
            raise ModelValidationError(f"mu_factor: must be in (0, 1), got {self.mu_factor!r}")
        if isinstance(self.cg_memory, bool) or not isinstance(self.cg_memory, int) or self.cg_memory < 0:
            raise ModelValidationError(f"cg_memory: must be a non-negative integer, got {self.cg_memory!r}")
        for name in ("max_stages", "stage_iterations", "first_stage_factor", "cg_pairs"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ModelValidationError(f"{name}: must be a positive integer, got {v!r}")


@dataclass(frozen=True)
class StageRecord:
    """One barrier stage."""

    stage: int
    mu: float
    objective: float
    iterations: int
    evaluations: int
    decrement: float
    elapsed: float
    #: the certified bound at the stage's end point (``certify`` of :func:`follow_path`; nan without)
    certified: float = math.nan

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True, eq=False)
class PathResult:
    """End point (in the coordinates of ``barrier``, the last one if re-centred), history, counts."""

    y: np.ndarray
    barrier: GapBarrier
    history: tuple[StageRecord, ...]
    evaluations: int
    newton_iterations: int
    converged: bool
    notes: tuple[str, ...] = field(default=())


def _centred(decrement: float, mu: float, settings: PathSettings) -> bool:
    """Whether a stage may end: the decrement is below ``decrement_tol`` or, with adaptive
    centring, below ``centring * mu``."""
    return decrement < settings.decrement_tol or (settings.centring is not None and decrement <= settings.centring * mu)


def _shifted_newton_step(g: np.ndarray, H: np.ndarray, lam: float, *, convex: bool) -> tuple[np.ndarray, float]:
    """``-(H + shift S)^{-1} g`` and the decrement ``-g' dy``; the shift makes ``H`` positive definite.

    ``S = diag(|H_ii|)`` (Marquardt's scaling): the variables' curvatures span many decades (a
    controller's feedthrough against a multiplier entry: 1e9 on the benchmark), and a shift by a
    multiple of the identity, which an indefinite Hessian needs, would freeze every weakly curved
    variable. In the scaled metric the shift is the smallest eigenvalue of ``S^{-1/2} H S^{-1/2}``
    (1 % more) plus ``lam``.
    """
    d = np.abs(np.diag(H))
    d = np.where(d > 0, d, 1.0)
    s = 1.0 / np.sqrt(d)
    Hs = H * s[:, None] * s[None, :]
    shift = lam
    if not convex:
        ev_min = float(sla.eigh(Hs, eigvals_only=True, subset_by_index=[0, 0])[0])
        shift += max(0.0, -ev_min) * 1.01
    eye = np.eye(len(g))
    for _ in range(60):
        try:
            Lh = np.linalg.cholesky(Hs + shift * eye)
            break
        except np.linalg.LinAlgError:
            shift = 10.0 * shift + 1e-12
    else:
        raise VerificationError("Newton step: the Hessian could not be made positive definite")
    dy = -s * sla.cho_solve((Lh, True), s * g)
    return dy, float(-g @ dy)


def _armijo(barrier, y: np.ndarray, d: np.ndarray, f: float, decrement: float, mu: float, counter: list):
    """Backtracking (halving, at most 40 times) to a point of the domain with Armijo decrease.

    ``(trial, value, step, accepted)``; every value evaluated is counted in ``counter[0]``.
    """
    step = 1.0
    trial, ft = y, f
    for _ in range(40):
        trial = y + step * d
        ft = barrier.value(trial, mu)
        counter[0] += 1
        if ft <= f - 1e-4 * step * decrement:
            return trial, ft, step, True
        step *= 0.5
    return trial, ft, step, False


def _stage(barrier: GapBarrier, y: np.ndarray, mu: float, *, maxit: int, settings: PathSettings, convex: bool,
           counter: list) -> tuple[np.ndarray, int, float]:
    lam = 1e-6
    decrement = math.inf
    it = 0
    for it in range(1, maxit + 1):
        f, g, H = barrier.derivatives(y, mu)
        counter[0] += 1
        if g is None:
            raise VerificationError("barrier path: an iterate left the domain")
        dy, decrement = _shifted_newton_step(g, H, lam, convex=convex)
        if _centred(decrement, mu, settings):
            break
        trial, ft, step, accepted = _armijo(barrier, y, dy, f, decrement, mu, counter)
        if not accepted:
            lam *= 100.0
            if lam > 1e6:
                break
            continue
        y = trial
        lam = max(lam * (0.3 if step == 1.0 else 3.0), 1e-10)
        if settings.stop_below is not None and y[barrier.objective] < settings.stop_below:
            break
    return y, it, decrement


def central_mu(barrier: GapBarrier, y: np.ndarray, *, lo: float, hi: float, krylov: bool = False) -> float:
    """The barrier weight for which ``y`` is closest to the central path.

    With ``g``, ``H`` the barrier's gradient and Hessian and ``c = e_objective / scale``, the Newton
    decrement of ``c'y + mu phi`` is ``a/mu + 2b + mu d`` (``a = c'H^{-1}c``, ``b = c'H^{-1}g``,
    ``d = g'H^{-1}g``), smallest at ``mu = sqrt(a/d)``; clipped to ``[lo, hi]``. ``krylov``: the two
    solves by preconditioned conjugate gradients with Hessian-vector products (large problems).
    """
    c = np.zeros(len(y))
    c[barrier.objective] = 1.0 / barrier.scale
    lin = barrier.linearize(y, 1.0, batch=not krylov)
    if lin is None:
        raise VerificationError("barrier path: the start is not strictly feasible")
    g = lin.gradient - c
    if krylov:
        M = group_diagonal(barrier, y, 1.0, lin.gradient, samples=4, hvp=lin.hvp)
        solve = lambda rhs: truncated_cg(lin.hvp, -rhs, M, lam=0.0, maxit=100, tol=1e-3)[0]
        a, d = float(c @ solve(c)), float(g @ solve(g))
    else:
        H1 = lin.hessian()
        try:
            L = np.linalg.cholesky(H1 + 1e-12 * float(np.mean(np.abs(np.diag(H1)))) * np.eye(len(y)))
        except np.linalg.LinAlgError:
            return hi
        a = float(np.sum(sla.solve_triangular(L, c, lower=True) ** 2))
        d = float(np.sum(sla.solve_triangular(L, g, lower=True) ** 2))
    if not (a > 0 and d > 0):
        return hi
    return float(min(max(math.sqrt(a / d), lo), hi))


def group_diagonal(barrier: GapBarrier, y: np.ndarray, mu: float, g: np.ndarray, *, samples: int = 6,
                   seed: int = 0, hvp: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
    """A diagonal scaling: the mean Hessian diagonal of each group of like variables.

    Hutchinson's estimator ``E[z_g' H z]`` with Rademacher vectors ``z``; Hessian-vector products
    from ``hvp`` or, without it, by one-sided differences of the gradient. On the benchmark,
    L-BFGS with this scaling followed the Newton path stage for stage, where plain L-BFGS stalled
    0.5 % above the optimum (n_rho = 10).
    """
    rng = np.random.default_rng(seed)
    groups = barrier.family.variable_groups()
    acc = np.zeros(len(groups))
    h = 1e-6 * max(1.0, float(np.linalg.norm(y))) / math.sqrt(len(y))
    used = 0
    for _ in range(samples):
        z = rng.choice([-1.0, 1.0], size=len(y))
        if hvp is not None:
            Hz = hvp(z)
        else:
            for _ in range(20):
                _, gz, _ = barrier.derivatives(y + h * z, mu, hessian=False)
                if gz is not None:
                    break
                h *= 0.1
            else:
                continue
            Hz = (gz - g) / h
        acc += [abs(float(z[idx] @ Hz[idx])) / len(idx) for idx in groups]
        used += 1
    diag = np.ones(len(y))
    if used:
        acc /= used
        floor = 1e-12 * max(float(np.max(acc)), 1e-300)
        for idx, a in zip(groups, acc):
            diag[idx] = max(a, floor)
    return diag


def _stage_lbfgs(barrier: GapBarrier, y: np.ndarray, mu: float, *, maxit: int, settings: PathSettings,
                 counter: list) -> tuple[np.ndarray, int, float]:
    """L-BFGS iterations of one stage (two-loop recursion; backtracking that stays in the domain),
    with the diagonal of :func:`group_diagonal` as the initial inverse-Hessian scaling."""
    f, g, _ = barrier.derivatives(y, mu, hessian=False)
    counter[0] += 1
    if g is None:
        raise VerificationError("barrier path: an iterate left the domain")
    h0 = group_diagonal(barrier, y, mu, g)
    counter[0] += 6
    S: list[np.ndarray] = []
    Yc: list[np.ndarray] = []
    decrement = math.inf
    it = 0
    for it in range(1, maxit + 1):
        d = lbfgs_direction(g, S, Yc, h0=h0)
        slope = float(g @ d)
        if slope >= 0.0:
            S.clear()
            Yc.clear()
            d = -g / h0
            slope = float(g @ d)
        decrement = -slope
        if _centred(decrement, mu, settings):
            break
        step, accepted = 1.0, False
        for _ in range(60):
            trial = y + step * d
            ft, gt, _ = barrier.derivatives(trial, mu, hessian=False)
            counter[0] += 1
            if gt is not None and ft <= f - 1e-4 * step * decrement:
                accepted = True
                break
            step *= 0.5 if gt is not None else 0.2
        if not accepted:
            break
        s_new, y_new = trial - y, gt - g
        if float(s_new @ y_new) > 1e-12 * float(np.linalg.norm(s_new)) * float(np.linalg.norm(y_new)):
            S.append(s_new)
            Yc.append(y_new)
            if len(S) > settings.lbfgs_memory:
                S.pop(0)
                Yc.pop(0)
        y, f, g = trial, ft, gt
        if settings.stop_below is not None and y[barrier.objective] < settings.stop_below:
            break
    return y, it, decrement


def _stage_newton_cg(barrier: GapBarrier, y: np.ndarray, mu: float, *, maxit: int, settings: PathSettings,
                     convex: bool, counter: list, memory: CurvatureMemory | None = None) -> tuple[np.ndarray, int, float]:
    """Truncated Newton steps of one stage: exact Hessian-vector products, the diagonal preconditioner
    and, with ``settings.cg_memory``, the stage's curvature pairs on top of it (:mod:`.krylov`;
    ``memory``: the pairs carried from the earlier stages, else a new memory)."""
    lam = 1e-8
    decrement = math.inf
    M = None
    if memory is None and settings.cg_memory:
        memory = CurvatureMemory(settings.cg_memory, settings.cg_pairs)
    it = 0
    for it in range(1, maxit + 1):
        lin = barrier.linearize(y, mu)
        counter[0] += 1
        if lin is None:
            raise VerificationError("barrier path: an iterate left the domain")
        f, g = lin.value, lin.gradient
        if M is None or it % 10 == 1:
            M = group_diagonal(barrier, y, mu, g, samples=4, hvp=lin.hvp)
        pairs = [] if memory is not None else None
        d, products = truncated_cg(lin.hvp, g, M, lam=lam, maxit=settings.cg_iterations, tol=settings.cg_tol,
                                   precondition=memory.preconditioner(M) if memory is not None else None, pairs=pairs)
        if memory is not None:
            memory.add(pairs)
        counter[0] += products
        decrement = -float(g @ d)
        if decrement <= 0.0:
            d = -g / M
            decrement = -float(g @ d)
        if _centred(decrement, mu, settings):
            break
        trial, ft, step, accepted = _armijo(barrier, y, d, f, decrement, mu, counter)
        if not accepted:
            lam = max(lam * 100.0, 1e-6)
            if lam > 1e6:
                break
            continue
        y = trial
        lam = max(lam * (0.3 if step == 1.0 else 3.0), 1e-10)
        if settings.stop_below is not None and y[barrier.objective] < settings.stop_below:
            break
    return y, it, decrement


def follow_path(barrier: GapBarrier, y0: np.ndarray, *, settings: PathSettings = PathSettings(), convex: bool = False,
                progress: Callable[[StageRecord], None] | None = None, barrier_parameter: float | None = None,
                mu0: float | None = None,
                recentre: Callable[[GapBarrier, np.ndarray], tuple[GapBarrier, np.ndarray]] | None = None,
                certify: Callable[[GapBarrier, np.ndarray], float] | None = None,
                transport: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None) -> PathResult:
    """Minimise ``y[objective]`` over the barrier's domain from the strictly feasible ``y0``.

    ``barrier_parameter`` (the sum of the sizes of the log-determinants) lets the path stop early
    once ``mu`` times it is below ``tol`` times the objective (the duality-gap estimate of a
    log-det barrier). ``mu0`` overrides ``settings.mu0``. ``recentre``, called after every stage,
    may return the barrier and the point in new coordinates (the returned ``y`` is then in them).
    ``certify``, called with every stage's end point, returns its certified bound (``inf`` if none
    verifies); it is recorded in the history, and with ``settings.certified_tol`` the path stops
    once it no longer decreases by that much (the caller keeps the best certified point).
    ``transport``, with ``settings.cg_carry``: called after every ``recentre`` with the carried
    curvature pairs (directions and products as rows), returns them in the new coordinates.
    """
    mu = settings.mu0 if mu0 is None else float(mu0)
    if not np.isfinite(barrier.value(y0, mu)):
        raise VerificationError("barrier path: the start is not strictly feasible")
    t0 = time.perf_counter()
    y = np.array(y0, dtype=float)
    counter = [1]
    history: list[StageRecord] = []
    notes: list[str] = []
    converged = False
    newton = 0
    last = float(y[barrier.objective])
    last_cert = math.inf
    last_gain = 0.0
    carried = CurvatureMemory(settings.cg_memory, settings.cg_pairs) \
        if settings.cg_carry and settings.cg_memory and settings.steps == "newton-cg" else None
    for stage in range(settings.max_stages):
        budget = settings.stage_iterations * (settings.first_stage_factor if stage == 0 else 1)
        if settings.steps == "lbfgs":
            y, its, decrement = _stage_lbfgs(barrier, y, mu, maxit=budget, settings=settings, counter=counter)
        elif settings.steps == "newton-cg":
            y, its, decrement = _stage_newton_cg(barrier, y, mu, maxit=budget, settings=settings, convex=convex,
                                                 counter=counter, memory=carried)
        else:
            y, its, decrement = _stage(barrier, y, mu, maxit=budget, settings=settings, convex=convex, counter=counter)
        newton += its
        obj = float(y[barrier.objective])
        cert = float(certify(barrier, y)) if certify is not None else math.nan
        rec = StageRecord(stage=stage, mu=mu, objective=obj, iterations=its, evaluations=counter[0],
                          decrement=decrement, elapsed=time.perf_counter() - t0, certified=cert)
        history.append(rec)
        if progress is not None:
            progress(rec)
        if settings.stop_below is not None and obj < settings.stop_below:
            converged = True
            break
        if stage >= 3 and abs(last - obj) <= settings.tol * abs(obj):
            converged = True
            break
        if settings.certified_tol is not None and math.isfinite(cert) and math.isfinite(last_cert):
            gain = last_cert - cert
            if not gain > settings.certified_tol * cert:
                converged = True
                notes.append(f"stopped after stage {stage}: the certified bound went from {last_cert:.7g} to {cert:.7g}")
                break
            if settings.predict_gain and last_gain > 0 and gain * (gain / last_gain) <= settings.certified_tol * cert:
                # the stages' gains fall geometrically (by 2.5-5 per stage on the benchmark): the next
                # one would gain less than certified_tol
                converged = True
                notes.append(f"stopped after stage {stage}: the certified bound went from {last_cert:.7g} to {cert:.7g}, "
                             f"the next stage would gain about {gain * gain / last_gain / cert:.1e} (relative)")
                break
            last_gain = gain
        last_cert = min(last_cert, cert) if math.isfinite(cert) else last_cert
        if barrier_parameter is not None and mu * barrier_parameter * barrier.scale <= settings.tol * abs(obj) and stage >= 1:
            converged = True
            break
        last = obj
        mu *= settings.mu_factor
        if recentre is not None:
            barrier, y = recentre(barrier, y)
        if carried is not None:
            if recentre is not None and transport is None:
                carried.clear()
            else:
                carried.carry(settings.mu_factor, transport if recentre is not None else None)
    return PathResult(y=y, barrier=barrier, history=tuple(history), evaluations=counter[0], newton_iterations=newton,
                      converged=converged, notes=tuple(notes))
