"""What every optimiser of the fixed-structure engine shares: options, records, outcome, interface."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ...analysis import L2Bound
from ...errors import ModelValidationError

__all__ = ["IterationRecord", "EngineOptions", "OptimiserOutcome", "Optimiser", "STEP_CHOICES", "SCHEDULES", "ANALYSIS_ROUTES",
           "analysis_route", "resolve_schedule"]

#: Inner step choices (``steps=``); each optimiser documents which it uses.
STEP_CHOICES = ("auto", "newton", "newton-cg", "lbfgs")
#: Barrier schedules of the Riccati method (``schedule=``): ``"fixed"`` runs every stage to its
#: decrement tolerance or budget (engine revision 3); ``"adaptive"`` ends a stage once it is
#: centred relative to ``mu`` and stops the path when the certified bound stops decreasing;
#: ``"auto"`` is adaptive where the steps are exact Newton steps and fixed where they are truncated
#: Newton steps on a model with one parameter block (large one-parameter models): the adaptive
#: schedule halved the CPU time on the N = 10 chain at the same bound, but at N = 50 (truncated
#: Newton) it did not finish where the fixed one had and at N = 25 it ended four times higher
#: (bench/results/scale.md), so it is not the default there until that is understood. With several
#: parameter blocks ``"auto"`` is adaptive whatever the steps (engine revision 10,
#: :func:`resolve_schedule`).
SCHEDULES = ("auto", "fixed", "adaptive")
#: How the reduction's baseline and final closed loop are analysed (``analysis=``): ``"sdp"`` is
#: ``certified_l2_bound``'s ``"auto"`` route (the SDP where it is affordable; engine revision 5),
#: ``"riccati"`` the Riccati route without any SDP (the baseline from scratch, the final closed loop
#: warm-started at the optimiser's own certificate, :mod:`...analysis.riccati_warm`); ``"auto"`` is
#: ``"riccati"`` for the Riccati method (unless its schedule is ``"fixed"``, which reproduces
#: engine revision 3) and ``"sdp"`` for the other methods.
ANALYSIS_ROUTES = ("auto", "sdp", "riccati")
#: ``schedule="adaptive"``: the path stops once a stage, or the next one by extrapolation
#: (PathSettings.predict_gain), gains less than this (relative) in the certified bound (or ``tol``
#: if larger; ``EngineOptions.stage_gain_tol``). The final analysis re-optimises the multipliers of
#: the final closed loop, so late stages that only refine them are not worth their Newton steps.
#: Engine revision 6: 1e-3 (on the N = 10 chain, order 4, the affine case stopped after stage 3
#: instead of 5 at the same final bound to 1e-4). Revision 7: 3e-3. With revision 7's Gramians
#: the modal case ran six stages (244 Newton steps) to 0.0044651 at 1e-3 and three to 0.0044699
#: at 3e-3 (the same at 5e-3 and 1e-2), the affine one three to 0.0033615 at 1e-3 and two to
#: 0.0033646 at 3e-3 (docs/reduction.md).
STAGE_GAIN_TOL = 3e-3


def resolve_schedule(schedule: str, *, steps: str, n_blocks: int) -> str:
    """The barrier schedule (``"adaptive"`` or ``"fixed"``) that ``schedule`` stands for on the Riccati path.

    ``"auto"`` is ``"adaptive"`` where the path takes exact Newton steps (``steps="newton"``) or the
    closed loop has more than one parameter block, and ``"fixed"`` where it takes truncated Newton
    steps (``"newton-cg"``) with one block. Why the blocks (engine revision 10; before it, truncated
    Newton steps meant the fixed schedule whatever the blocks): with ten parameters (N = 10, order 4)
    the adaptive schedule ends the ``lft`` reduction at 0.1120362 in 109.5 s and the affine one at
    0.125001 in 85.6 s, where the fixed schedule took 501.6 s for the affine one (0.124667, engine
    revision 3) and, on the ``lft`` one, left the final analysis to an SDP that held 1.2 GB and had
    not ended after 20 minutes (docs/reduction.md, "Ten parameters under ``schedule: auto``"); the
    adaptive schedule certifies every stage, so its best stage is always a verified start for the
    final analysis by the Riccati route.
    """
    if schedule not in SCHEDULES:
        raise ModelValidationError(f"schedule: must be one of {SCHEDULES}, got {schedule!r}")
    if schedule != "auto":
        return schedule
    return "adaptive" if steps == "newton" or n_blocks > 1 else "fixed"


def analysis_route(method: str, schedule: str, analysis: str) -> str:
    """The analysis route (``"sdp"`` or ``"riccati"``) that ``analysis`` stands for with ``method`` and ``schedule``."""
    if analysis not in ANALYSIS_ROUTES:
        raise ModelValidationError(f"analysis: must be one of {ANALYSIS_ROUTES}, got {analysis!r}")
    if analysis != "auto":
        return analysis
    return "riccati" if method == "riccati" and schedule != "fixed" else "sdp"


@dataclass(frozen=True)
class IterationRecord:
    """One iteration of an optimiser (barrier methods: one stage; hybrid: one accepted step)."""

    stage: int
    iteration: int
    gamma: float
    step: float
    mu: float
    evaluations: int
    elapsed: float
    #: the certified bound at the end of the stage, where the optimiser certifies it (nan otherwise)
    certified: float = math.nan

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class EngineOptions:
    """The keyword options of :meth:`~..fixed_structure.FixedStructureSynthesis.optimise`, validated.

    Attributes
    ----------
    tol : float
        Relative decrease of gamma below which an optimiser stops.
    maxit : int
        Iteration limit (barrier methods: per stage, at most 60; hybrid: gradient steps).
    steps : {"auto", "newton", "newton-cg", "lbfgs"}
        Inner steps of the barrier methods (see each optimiser).
    multiplier_cap : float or None
        Joint barrier (``"barrier"``): trace caps of ``X`` and ``D_j`` in the start's coordinates.
    first_stage_factor : int
        Barrier methods: the first stage may take this many times the per-stage budget.
    penalty : float or None
        Riccati barrier (``"riccati"``): weight of the linear terms that bound the multipliers
        (:class:`~...kyp.barrier.GapBarrier`); ``None`` for none.
    schedule : {"auto", "fixed", "adaptive"}
        Riccati method: the barrier schedule (:data:`SCHEDULES`). ``"adaptive"`` certifies every
        stage's end point and stops once the certified bound decreased by less than ``tol``
        (relative) over a stage; the best certified point is returned.
    final_analysis : bool
        Analyse the final closed loop again (``certified_l2_bound``: the SDP where it is
        affordable) and report the lower of that and the optimiser's own verified certificate.
        ``False``: an optimiser that has its own verified certificate reports it (one SDP less).
    analysis : {"auto", "sdp", "riccati"}
        The route of the final analysis (:data:`ANALYSIS_ROUTES`, :func:`analysis_route`).
    stage_gain_tol : float
        Riccati method, adaptive schedule: the path stops once a stage, or by extrapolation the
        next one, gains less than this (relative) in the certified bound (or ``tol`` if larger).
    """

    tol: float = 1e-4
    maxit: int = 400
    steps: str = "auto"
    multiplier_cap: float | None = 100.0
    first_stage_factor: int = 5
    penalty: float | None = 1.0
    schedule: str = "auto"
    final_analysis: bool = True
    analysis: str = "auto"
    stage_gain_tol: float = STAGE_GAIN_TOL

    def __post_init__(self) -> None:
        if self.analysis not in ANALYSIS_ROUTES:
            raise ModelValidationError(f"analysis: must be one of {ANALYSIS_ROUTES}, got {self.analysis!r}")
        if not isinstance(self.final_analysis, bool):
            raise ModelValidationError(f"final_analysis: must be true or false, got {self.final_analysis!r}")
        if self.schedule not in SCHEDULES:
            raise ModelValidationError(f"schedule: must be one of {SCHEDULES}, got {self.schedule!r}")
        if self.steps not in STEP_CHOICES:
            raise ModelValidationError(f"steps: must be one of {STEP_CHOICES}, got {self.steps!r}")
        if isinstance(self.tol, bool) or not isinstance(self.tol, (int, float)) or not math.isfinite(self.tol) or self.tol <= 0:
            raise ModelValidationError(f"tol: must be a positive number, got {self.tol!r}")
        if isinstance(self.maxit, bool) or not isinstance(self.maxit, int) or self.maxit < 1:
            raise ModelValidationError(f"maxit: must be a positive integer, got {self.maxit!r}")
        cap = self.multiplier_cap
        if cap is not None and (isinstance(cap, bool) or not isinstance(cap, (int, float)) or not math.isfinite(cap) or cap <= 1):
            raise ModelValidationError(f"multiplier_cap: must be a number above 1 (the start has tr X = nx) or None, got {cap!r}")
        fsf = self.first_stage_factor
        if isinstance(fsf, bool) or not isinstance(fsf, int) or fsf < 1:
            raise ModelValidationError(f"first_stage_factor: must be a positive integer, got {fsf!r}")
        sgt = self.stage_gain_tol
        if isinstance(sgt, bool) or not isinstance(sgt, (int, float)) or not 0 < sgt < 1:
            raise ModelValidationError(f"stage_gain_tol: must be a number in (0, 1) (a relative gain), got {sgt!r}")
        pen = self.penalty
        if pen is not None and (isinstance(pen, bool) or not isinstance(pen, (int, float)) or not math.isfinite(pen) or pen <= 0):
            raise ModelValidationError(f"penalty: must be a positive number or None, got {pen!r}")

    @property
    def stage_budget(self) -> int:
        return min(self.maxit, 60)


@dataclass(frozen=True, eq=False)
class OptimiserOutcome:
    """What an optimiser returns to the engine: the controller's entries and the evidence."""

    theta: np.ndarray
    #: a verified bound of the final closed loop found by the optimiser itself (or None)
    certified: L2Bound | None
    history: tuple[IterationRecord, ...]
    n_evaluations: int
    n_sdp: int
    converged: bool
    notes: tuple[str, ...] = field(default=())


class Optimiser(ABC):
    """A strategy of :class:`~..fixed_structure.FixedStructureSynthesis` (registered by ``name``)."""

    #: the ``method=`` value
    name: str = ""
    #: whether the engine re-analyses the final closed loop (multipliers optimised again for the
    #: final controller). An optimiser whose own certificate is already the optimum over the
    #: multipliers at its final point (the Riccati method: it optimises them jointly to the end)
    #: sets False; the engine then analyses only if that certificate is missing.
    final_analysis: bool = True

    @abstractmethod
    def run(self, engine, theta0: np.ndarray, b0: L2Bound, *, options: EngineOptions,
            progress: Callable[[IterationRecord], None] | None, t0: float) -> OptimiserOutcome:
        """Locally minimise the certified bound from ``theta0`` (whose verified bound is ``b0``)."""
