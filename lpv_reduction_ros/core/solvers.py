"""The one SDP solver layer: every semidefinite program of the package is solved by :func:`solve_sdp`.

A caller builds its cvxpy :class:`~cvxpy.Problem` and passes :class:`SolverSettings`: an ordered
chain of :class:`SolverAttempt` (a cvxpy solver name and the options given to it, any option the
solver accepts), and the statuses that count as a solution. The attempts are tried in order until
one ends with an accepted status; each attempt's outcome is kept in the returned
:class:`SolveResult` (the statistics of the accepted one in ``stats``).

- A solver that raises (cvxpy's ``SolverError``; an unknown option is a ``TypeError``; SCS raises a bare ``ValueError`` when it cannot set
  a problem up) is a failed attempt, the next one is tried.
- When no attempt is accepted: :class:`~lpv_reduction_ros.core.errors.InfeasibleError` if some
  solver returned an infeasibility certificate (a proof stands even if another solver merely
  failed), else :class:`~lpv_reduction_ros.core.errors.SolverError` naming every attempt.
- The values of the problem's variables are those of the last attempt (accepted or not); a caller
  that may use an inaccurate point (e.g. as an estimate) reads them after catching the error.

The presets below are the settings the package's SDPs were tuned with (their reasons are in the
comments). ``SolverSettings`` is a frozen dataclass: derive a variant with
:meth:`SolverSettings.with_options` or :func:`dataclasses.replace`.

Examples
--------
>>> import cvxpy as cp
>>> x = cp.Variable()
>>> result = solve_sdp(cp.Problem(cp.Minimize(x), [x >= 1.0]), CLARABEL_THEN_SCS, what="example")
>>> result.stats.solver, result.status, round(float(x.value), 6)
('clarabel', 'optimal', 1.0)
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType

import numpy as np

# What a solver reported (solver, status, iterations, times, objective, passes). Defined in analysis.py
# until the certified-bound SDP moves onto this layer; the class then moves here (one name, one place).
from .analysis import SolverStats
from .errors import InfeasibleError, ModelValidationError, SolverError

__all__ = ["SolverAttempt", "SolverSettings", "SolverStats", "AttemptRecord", "SolveResult", "solve_sdp", "solve_with",
           "ConicProblem", "solve_conic",
           "CLARABEL_THEN_SCS", "SYNTHESIS_SOLVERS", "GRAMIAN_SOLVERS", "BOUND_SOLVERS", "HYBRID_SOLVERS"]

INFEASIBLE_STATUSES = ("infeasible", "infeasible_inaccurate")


@dataclass(frozen=True, kw_only=True)
class SolverAttempt:
    """One solver of a chain: the cvxpy solver name (``"clarabel"``, ``"scs"``, ...) and its options.

    ``label`` names the attempt in statistics and errors (default: the solver name), e.g.
    ``"clarabel-qdldl"`` for Clarabel with another factorisation.
    """

    solver: str
    options: Mapping = field(default_factory=dict)
    label: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.solver, str) or not self.solver:
            raise ModelValidationError(f"solvers: a solver name must be a non-empty string, got {self.solver!r}")
        if not isinstance(self.options, Mapping):
            raise ModelValidationError(f"solvers: options of {self.solver} must be a mapping, got {self.options!r}")
        object.__setattr__(self, "solver", self.solver.lower())
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))
        object.__setattr__(self, "label", self.label or self.solver)

    def __reduce__(self):  # MappingProxyType does not pickle
        return (_attempt, (self.solver, dict(self.options), self.label))


def _attempt(solver, options, label):
    return SolverAttempt(solver=solver, options=options, label=label)


@dataclass(frozen=True, kw_only=True)
class SolverSettings:
    """An ordered chain of solver attempts and the statuses accepted as a solution."""

    chain: tuple[SolverAttempt, ...]
    accept: tuple[str, ...] = ("optimal",)

    def __post_init__(self) -> None:
        chain = tuple(self.chain)
        if not chain or not all(isinstance(a, SolverAttempt) for a in chain):
            raise ModelValidationError("solvers: chain must be a non-empty sequence of SolverAttempt")
        accept = tuple(str(s) for s in self.accept)
        if not accept:
            raise ModelValidationError("solvers: accept must name at least one status (e.g. 'optimal')")
        object.__setattr__(self, "chain", chain)
        object.__setattr__(self, "accept", accept)

    @property
    def first_solver(self) -> str:
        """The solver name of the first attempt."""
        return self.chain[0].solver

    def primary(self) -> SolverSettings:
        """The attempts of the first solver only (no fallback to another solver)."""
        return replace(self, chain=tuple(a for a in self.chain if a.solver == self.first_solver))

    def only(self, solver: str) -> SolverSettings:
        """The attempts of ``solver`` only (a caller that chooses its solver and falls back itself)."""
        chain = tuple(a for a in self.chain if a.solver == solver)
        if not chain:
            raise ModelValidationError(f"solver: {solver!r} is not in the chain "
                                       f"({[a.solver for a in self.chain]})")
        return replace(self, chain=chain)

    def with_options(self, solver: str, **options) -> SolverSettings:
        """The same chain with ``options`` added to (overriding) every attempt of ``solver``."""
        return replace(self, chain=tuple(replace(a, options={**a.options, **options}) if a.solver == solver else a
                                         for a in self.chain))

    @classmethod
    def from_mapping(cls, data, *, where: str = "solvers") -> SolverSettings:
        """From YAML: ``{chain: [{solver: clarabel, options: {...}, label: ...}, ...], accept: [optimal]}``."""
        from .errors import ConfigError

        if not isinstance(data, Mapping) or set(data) - {"chain", "accept"} or "chain" not in data:
            raise ConfigError(f"{where}: expected a mapping with 'chain' (a list of {{solver, options, label}}) and "
                              "optional 'accept'")
        if not isinstance(data["chain"], list):
            raise ConfigError(f"{where}.chain: expected a list")
        try:
            chain = []
            for i, entry in enumerate(data["chain"]):
                if not isinstance(entry, Mapping) or set(entry) - {"solver", "options", "label"}:
                    raise ConfigError(f"{where}.chain[{i}]: expected a mapping with 'solver', 'options', 'label'")
                chain.append(SolverAttempt(solver=entry.get("solver"), options=entry.get("options") or {},
                                           label=entry.get("label", "")))
            return cls(chain=tuple(chain), accept=tuple(data.get("accept", ("optimal",))))
        except ModelValidationError as exc:
            raise ConfigError(f"{where}: {exc}") from exc


@dataclass(frozen=True)
class AttemptRecord:
    """The outcome of one attempt: its label, and the status or the error it ended with."""

    label: str
    status: str
    error: str = ""


@dataclass(frozen=True)
class SolveResult:
    """The accepted solve: its status and statistics, and every attempt made (in order)."""

    status: str
    stats: SolverStats
    attempts: tuple[AttemptRecord, ...]


def _installed() -> set[str]:
    import cvxpy as cp

    return {s.lower() for s in cp.installed_solvers()}


def solve_sdp(problem, settings: SolverSettings, *, what: str) -> SolveResult:
    """Solve the cvxpy ``problem`` with the chain of ``settings`` (module docstring).

    Parameters
    ----------
    problem : cvxpy.Problem
    settings : SolverSettings
    what : str
        Names the problem in error messages (e.g. ``"synthesis step 1 (minimise gamma)"``).

    Returns
    -------
    SolveResult

    Raises
    ------
    InfeasibleError
        A solver proved the problem infeasible and no attempt was accepted.
    SolverError
        No attempt ended with an accepted status (every attempt is named with its outcome).
    """
    import cvxpy as cp

    installed = _installed()
    records: list[AttemptRecord] = []
    infeasible = False
    for attempt in settings.chain:
        if attempt.solver not in installed:
            records.append(AttemptRecord(attempt.label, "not installed", f"solver {attempt.solver!r} is not installed "
                                                                         f"(installed: {sorted(installed)})"))
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                problem.solve(solver=attempt.solver.upper(), **dict(attempt.options))
        except (cp.error.SolverError, ValueError, TypeError, ArithmeticError) as exc:  # TypeError: an unknown option
            records.append(AttemptRecord(attempt.label, "error", " ".join(str(exc).split())))
            continue
        status = str(problem.status)
        records.append(AttemptRecord(attempt.label, status))
        if status in settings.accept:
            st = problem.solver_stats
            stats = SolverStats(solver=attempt.label, status=status, iterations=int(st.num_iters or 0),
                                solve_time=float(st.solve_time or 0.0), setup_time=float(st.setup_time or 0.0),
                                objective=float(problem.value) if problem.value is not None else float("nan"))
            return SolveResult(status=status, stats=stats, attempts=tuple(records))
        infeasible = infeasible or status in INFEASIBLE_STATUSES
    tried = "; ".join(f"{r.label}: {r.error or 'status ' + r.status}" for r in records)
    if infeasible:
        raise InfeasibleError(f"{what}: the problem is infeasible ({tried})")
    raise SolverError(f"{what}: no accepted solution ({tried})")


def solve_with(problem, settings: SolverSettings, solver: str, options: Mapping | None, *, what: str,
               infeasible: str) -> SolveResult:
    """Solve ``problem`` with the attempts of ``solver`` in ``settings`` only, the caller's ``options`` added.

    For callers that choose one solver and fall back themselves (the bound SDPs of core/analysis).
    A proved infeasibility is re-raised as :class:`InfeasibleError` ``"{what}: {infeasible}"``.
    """
    try:
        return solve_sdp(problem, settings.only(solver).with_options(solver, **dict(options or {})), what=what)
    except InfeasibleError as exc:
        raise InfeasibleError(f"{what}: {infeasible}") from exc


# ---------------------------------------------------------------------- Clarabel without cvxpy
#: Clarabel's statuses as the cvxpy names the rest of the layer uses (cvxpy's own map for Clarabel).
CLARABEL_STATUS = MappingProxyType({
    "Solved": "optimal", "AlmostSolved": "optimal_inaccurate", "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate", "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded_inaccurate", "MaxIterations": "user_limit", "MaxTime": "user_limit"})


@dataclass(frozen=True, eq=False)
class ConicProblem:
    """``min c'x`` subject to ``A x + s = b``, ``s`` in a product of positive semidefinite cones.

    Clarabel's standard form: ``psd`` lists the cone sizes ``n`` in the order of ``A``'s rows, each
    taking ``n (n + 1) / 2`` rows, a symmetric matrix's upper triangle by columns with the
    off-diagonal entries times ``sqrt(2)`` (:func:`svec`). Built by callers whose SDP is small and
    solved often, where cvxpy's import (about 1.3 s) and canonicalisation are most of the cost.
    """

    c: np.ndarray
    A: np.ndarray
    b: np.ndarray
    psd: tuple[int, ...]


def svec(M: np.ndarray) -> np.ndarray:
    """The rows of a symmetric ``M`` in a PSD cone of :class:`ConicProblem` (Clarabel's ordering)."""
    r, c = _svec_index(M.shape[0])
    return M[r, c] * np.where(r == c, 1.0, np.sqrt(2.0))


def _svec_index(n: int) -> tuple[np.ndarray, np.ndarray]:
    # the lower triangle by rows, transposed: the upper triangle by columns
    r, c = np.tril_indices(n)
    return c, r


def solve_conic(problem: ConicProblem, settings: SolverSettings, *, what: str) -> tuple[np.ndarray, SolveResult]:
    """``(x, result)``: ``problem`` solved by the Clarabel attempts of ``settings`` directly (no cvxpy).

    The options of an attempt are set on ``clarabel.DefaultSettings`` as cvxpy would set them; the
    statuses are cvxpy's names (:data:`CLARABEL_STATUS`) and are accepted, recorded and raised as
    by :func:`solve_sdp`. Attempts of other solvers are recorded as not available here.
    """
    import clarabel
    import scipy.sparse as sp

    records: list[AttemptRecord] = []
    infeasible = False
    x = np.full(len(problem.c), np.nan)
    A = sp.csc_matrix(problem.A)
    cones = [clarabel.PSDTriangleConeT(int(n)) for n in problem.psd]
    for attempt in settings.chain:
        if attempt.solver != "clarabel":
            records.append(AttemptRecord(attempt.label, "not available", "only Clarabel solves a ConicProblem"))
            continue
        opts = clarabel.DefaultSettings()
        opts.verbose = False
        try:
            for key, value in attempt.options.items():
                setattr(opts, key, value)
            sol = clarabel.DefaultSolver(sp.csc_matrix((len(problem.c), len(problem.c))), np.asarray(problem.c, float), A,
                                         np.asarray(problem.b, float), cones, opts).solve()
        except (KeyboardInterrupt, SystemExit):
            raise
        except BaseException as exc:  # noqa: BLE001 - an unknown option (AttributeError), a Rust panic (pyo3's PanicException)
            records.append(AttemptRecord(attempt.label, "error", " ".join(str(exc).split())))
            continue
        status = CLARABEL_STATUS.get(str(sol.status), "solver_error")
        records.append(AttemptRecord(attempt.label, status))
        x = np.array(sol.x, dtype=float)
        if status in settings.accept:
            stats = SolverStats(solver=attempt.label, status=status, iterations=int(sol.iterations),
                                solve_time=float(sol.solve_time), setup_time=0.0, objective=float(sol.obj_val))
            return x, SolveResult(status=status, stats=stats, attempts=tuple(records))
        infeasible = infeasible or status in INFEASIBLE_STATUSES
    tried = "; ".join(f"{r.label}: {r.error or 'status ' + r.status}" for r in records)
    if infeasible:
        raise InfeasibleError(f"{what}: the problem is infeasible ({tried})")
    raise SolverError(f"{what}: no accepted solution ({tried})")


# ---------------------------------------------------------------------- presets
def _clarabel(tol: float, max_iter: int, *, label: str = "", **extra) -> SolverAttempt:
    return SolverAttempt(solver="clarabel", label=label,
                         options={"tol_gap_abs": tol, "tol_gap_rel": tol, "tol_feas": tol, "max_iter": max_iter, **extra})


#: General purpose: Clarabel, then SCS.
CLARABEL_THEN_SCS = SolverSettings(chain=(_clarabel(1e-9, 200), SolverAttempt(solver="scs", options={"eps": 1e-8,
                                                                                                       "max_iters": 100000})))

#: LPV controller synthesis (control_design.lpv_synthesis). Clarabel's faer factorisation is about
#: 3x faster, but it crashed on some step-two problems where the default qdldl factorisation solves:
#: both are tried before SCS. Only 'optimal' is accepted.
SYNTHESIS_SOLVERS = SolverSettings(chain=(
    _clarabel(1e-9, 300, direct_solve_method="faer"),
    _clarabel(1e-9, 300, direct_solve_method="qdldl", label="clarabel-qdldl"),
    SolverAttempt(solver="scs", options={"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iters": 200000}),
))

#: Structured Gramians (reduction.balanced). Clarabel often stops at 'optimal_inaccurate' on these
#: SDPs; such a Gramian is used only because it passes the numpy check of balanced.py.
GRAMIAN_SOLVERS = SolverSettings(chain=(_clarabel(1e-10, 200),), accept=("optimal", "optimal_inaccurate"))

#: The certified-bound SDP (analysis.certified_l2_bound): the options it is solved with today; its
#: passes accept a status themselves (the certificate is verified in numpy).
BOUND_SOLVERS = SolverSettings(chain=(_clarabel(1e-9, 200), SolverAttempt(solver="scs", options={"eps": 1e-8,
                                                                                                   "max_iters": 100000})),
                               accept=("optimal", "optimal_inaccurate"))

#: The bound SDP with its dual in the hybrid method (reduction.fixed_structure), as solved today.
HYBRID_SOLVERS = SolverSettings(chain=(SolverAttempt(solver="clarabel", options={
    "tol_gap_abs": 1e-10, "tol_gap_rel": 1e-9, "tol_feas": 1e-10, "max_iter": 200}),),
    accept=("optimal", "optimal_inaccurate"))
