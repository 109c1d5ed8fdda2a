"""Fixed-structure synthesis of an LFT "controller" minimising the certified closed-loop L2 bound.

One engine serves model reduction (generalized plant ``[[G, -I], [I, 0]]``) and fixed-order LPV
control (a control generalized plant). The optimisers are strategies selected by ``method=``
(:mod:`.optimisers`): ``"riccati"`` (default; the Lyapunov matrix eliminated, scales to 100-200
states), ``"barrier"`` (the joint barrier in all variables, the previous default) and
``"hybrid"`` (the gradient-LMI method of the paper's reference).

Every result is certified: the reported bound is a verified :class:`~..analysis.L2Bound` of the
closed loop with the final K (the lower of the optimiser's own verified certificate and a final
certified analysis of that closed loop), never worse than the start's.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..analysis import L2Bound, bound_from_certificate, certified_l2_bound
from ..analysis.riccati_warm import warm_riccati_bound
from .scaling import certified_bound_scaled
from ..errors import ModelValidationError, SolverError, VerificationError
from ..lft import LFTSystem
from .closed_loop import ClosedLoopMap, system_from_theta, theta_from_system
from .optimisers import METHODS, OPTIMISERS, EngineOptions, IterationRecord
from .optimisers.base import ANALYSIS_ROUTES, SCHEDULES, STAGE_GAIN_TOL, analysis_route
from .optimisers.joint_barrier import FIRST_STAGE_FACTOR, MULTIPLIER_CAP
from .structure import Structure

__all__ = ["IterationRecord", "SynthesisResult", "FixedStructureSynthesis", "METHODS", "DEFAULT_METHOD", "choose_method",
           "AUTO_JOINT_UNKNOWNS",
           "ENGINE_REVISION", "MULTIPLIER_CAP", "FIRST_STAGE_FACTOR", "PENALTY", "DEFAULT_SCHEDULE", "SCHEDULES",
           "ANALYSIS_ROUTES", "STAGE_GAIN_TOL", "analysis_route"]

#: The optimiser used when none is named: ``"auto"`` (:func:`choose_method`).
DEFAULT_METHOD = "auto"
#: ``method="auto"`` takes the joint barrier while its Newton system (X, multipliers, controller
#: entries) has at most this many unknowns, the Riccati method above. Measured by
#: bench/bench_scale.py on the N = 10 chain (529-1010 joint unknowns; bench/results/scale.md):
#: order 4 affine / modal 0.0033641 / 0.0044732 (joint) against 0.0033618 / 0.0044634 (Riccati),
#: order 8 affine 2.44e-5 against 4.16e-5 (the Riccati path stalls on such small gains,
#: docs/analysis.md "Limits"), order 8 modal 7.45e-4 against 1.76e-4; times within a factor of
#: 1.4. No method wins everywhere; the joint barrier, the established one, is kept where it is
#: affordable (every N = 10, n_rho = 1 case; N = 15 order 4 has 1070), the Riccati method above,
#: where the dense joint Hessian (the square of its unknowns: N = 25 about 2500) is out of reach.
AUTO_JOINT_UNKNOWNS = 1050
#: Weight of the multiplier terms of the Riccati method's barrier (EngineOptions.penalty).
PENALTY = 1.0
#: The Riccati method's barrier schedule when none is named (EngineOptions.schedule); ``"fixed"``
#: reproduces engine revision 3; ``"auto"`` is adaptive with exact Newton steps or several parameter
#: blocks, fixed with truncated Newton steps on one block (optimisers/base.py, resolve_schedule).
DEFAULT_SCHEDULE = "auto"

# Bumped whenever a change of the optimisers changes their results. It is part of every reduction
# cache key (core.workflow.reduction_key), so results cached by an older engine are not reused.
# 2: trace caps on the multipliers and the longer first barrier stage. 3: the Riccati method, the
# default. 4: rational models, equilibrated Gramians and certification of badly scaled models, the
# optimiser's own certificate checked again (issue 15). 5: the adaptive schedule of the Riccati
# method (schedule="auto": adaptive with exact Newton steps; "fixed" is revision 3's path). 6: the
# Riccati method without SDPs (analysis="auto": the baseline by the Riccati route, the final closed
# loop warm-started at the optimiser's certificate) and its faster path (issue 11). 7: on that route
# the Gramian SDPs given to Clarabel directly (gramians="auto": "sdp-direct"), a start that is not
# the baseline's analysed by the Riccati route, STAGE_GAIN_TOL 3e-3 (was 1e-3) (issue 11, N = 10).
# 8: the Riccati route of the analysis with adaptive centring, a deeper phase one and the curvature-pair
# preconditioner of its truncated Newton steps (RiccatiSettings.centring, phase_one_depth, cg_memory; issue 11,
# ten parameters): the reductions' final analysis runs it. 9: that route's truncated Newton steps carry the
# curvature pairs from stage to stage through the re-centrings (RiccatiSettings.cg_carry), structured
# Hessian-vector products (RiccatiSettings.structured_products) (issue 11, ten parameters).
# 10: schedule="auto" adaptive with several parameter blocks whatever the steps (optimisers/base.py,
# resolve_schedule; before: fixed with truncated Newton steps, which left ten-parameter reductions to a final
# SDP); schedule="fixed" with analysis="riccati" starts as auto does (revision 9's auto there) (issue 11).
# 11: with 10, the starts after the first analysed by the reduction's route, the Riccati route for method
# riccati (ReductionSettings.starts_analysis; "sdp" is the earlier SDP analysis; issue 11, ten parameters).
# 12: 9, 10 and 11 together (three branches of one day, merged).
# 13: the final certificate of a class other than dg starts from the engine's D/G certificate when the
# closed loop is the error system (before: a fresh D/G analysis of it); class full-block-pairs (issue 11).
# 14: the Riccati route of the analysis certifies where its path ends near a singular R (the end point's gamma
# raised by 1e-6 if it fails its Riccati test after the last re-centring, a stage's failed re-centring not
# taken; RiccatiSettings.final_gamma_raises, keep_failed_recentring): analyses that failed, and the reductions'
# fallbacks after them, change (issue 11, ten parameters). 13 and 14 together.
ENGINE_REVISION = 14


def choose_method(cl_map, structure: Structure) -> str:
    """The optimiser ``method="auto"`` takes for a closed-loop map and a structure."""
    nx = cl_map.nx
    joint = nx * (nx + 1) // 2 + sum(b.size ** 2 for b in cl_map.blocks) + int(np.count_nonzero(structure.free))
    return "barrier" if joint <= AUTO_JOINT_UNKNOWNS else "riccati"


@dataclass(frozen=True, eq=False)
class SynthesisResult:
    """Outcome of :meth:`FixedStructureSynthesis.optimise`."""

    controller: LFTSystem
    bound: L2Bound
    closed_loop: LFTSystem
    initial_gamma: float
    history: tuple[IterationRecord, ...]
    method: str
    n_evaluations: int
    n_sdp: int
    wall_time: float
    converged: bool
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {
            "method": self.method, "gamma": self.bound.gamma, "initial_gamma": self.initial_gamma,
            "n_evaluations": self.n_evaluations, "n_sdp": self.n_sdp, "wall_time": self.wall_time,
            "converged": self.converged, "bound": self.bound.to_dict(), "notes": list(self.notes),
        }


# ---------------------------------------------------------------------- the engine
class FixedStructureSynthesis:
    """Minimise the certified L2 bound of ``F_l(plant, K)`` over the free entries of ``K``.

    Parameters
    ----------
    plant : LFTSystem
        Generalized plant; its last ``structure.shape.n_meas`` outputs feed K and its last
        ``structure.shape.n_ctrl`` inputs are K's outputs; ``D_22 = 0``.
    structure : Structure
        Order, parameter blocks and free/fixed entries of K.

    Examples
    --------
    See :class:`~lpv_reduction_ros.core.reduction.FixedStructureReductor`, which builds the
    generalized plant of model reduction and calls this engine.
    """

    def __init__(self, plant: LFTSystem, structure: Structure):
        self.plant = plant
        self.structure = structure
        self.map = ClosedLoopMap(plant, structure.shape)

    # -------------------------------------------------------------- helpers
    def controller(self, theta: np.ndarray) -> LFTSystem:
        return system_from_theta(self.structure.project(theta), self.structure.shape)

    def closed_loop(self, K: LFTSystem) -> LFTSystem:
        """Closed loop (merged blocks, original coordinates) with controller ``K``."""
        return self.map.closed_loop_system(self._theta_of(K))

    def _theta_of(self, K: LFTSystem) -> np.ndarray:
        sh = self.structure.shape
        if (K.nx, K.nu, K.ny) != (sh.order, sh.n_meas, sh.n_ctrl) or K.blocks != sh.blocks:
            raise ModelValidationError(
                f"controller: expected order {sh.order}, {sh.n_meas} inputs, {sh.n_ctrl} outputs and blocks {sh.blocks}; "
                f"got order {K.nx}, {K.nu} inputs, {K.ny} outputs and blocks {K.blocks}"
            )
        theta = theta_from_system(K)
        viol = self.structure.violation(theta)
        if viol > 1e-12:
            raise ModelValidationError(f"controller: violates the structure (a fixed entry is off by {viol:.3e})")
        return self.structure.project(theta)

    def bound(self, K: LFTSystem, **kwargs) -> L2Bound:
        """Verified certified bound of the closed loop with ``K``."""
        return certified_l2_bound(self.closed_loop(K), **kwargs)

    # -------------------------------------------------------------- public optimiser
    def optimise(self, initial: LFTSystem, *, method: str = DEFAULT_METHOD, tol: float = 1e-4, maxit: int = 400,
                 steps: str = "auto", progress: Callable[[IterationRecord], None] | None = None,
                 initial_bound: L2Bound | None = None, multiplier_cap: float | None = MULTIPLIER_CAP,
                 first_stage_factor: int = FIRST_STAGE_FACTOR, penalty: float | None = PENALTY,
                 schedule: str = DEFAULT_SCHEDULE, final_analysis: bool = True, analysis: str = "auto",
                 stage_gain_tol: float = STAGE_GAIN_TOL) -> SynthesisResult:
        """Locally minimise the certified bound, starting from the stabilising controller ``initial``.

        Parameters
        ----------
        initial : LFTSystem
            A controller that respects the structure and for which the closed-loop bound exists.
        method : {"auto", "riccati", "barrier", "hybrid"}
            The optimiser (:mod:`.optimisers`); ``"auto"``: :func:`choose_method`.
        tol : float
            Relative decrease of gamma below which the optimiser stops.
        maxit : int
            Iteration limit (barrier methods: Newton iterations per stage, at most 60; hybrid:
            gradient steps).
        steps : {"auto", "newton", "newton-cg", "lbfgs"}
            Inner steps. Riccati method: exact Newton (``p`` Lyapunov solves and a ``p x p`` Gram
            matrix per step) or truncated Newton with Hessian-vector products (``"newton-cg"``;
            ``"auto"`` above 600 variables). Joint barrier: exact Newton (closed-form Hessian
            including the bilinear curvature) or L-BFGS (``"auto"``: Newton up to 2000 variables).
        progress : callable, optional
            Called with each :class:`IterationRecord`.
        initial_bound : L2Bound, optional
            The verified bound of ``initial`` if the caller already has it.
        multiplier_cap : float or None
            Barrier method: upper bounds ``tr X < cap * nx`` and ``tr D_j < cap * r_j`` in the
            coordinates where the start's certificate is ``X = I, D = I`` (``None``: no bound;
            the barrier problem can then be unbounded, see docs/reduction.md).
        first_stage_factor : int
            Barrier methods: the first stage (largest ``mu``) may take this many times the
            per-stage iteration budget ``min(maxit, 60)``.
        penalty : float or None
            Riccati method: weight of the linear multiplier terms of its barrier (they bound the
            multipliers without a steep cap, see docs/reduction.md); ``None``: none.
        schedule : {"auto", "adaptive", "fixed"}
            Riccati method: ``"adaptive"`` ends each barrier stage once it is centred relative to
            ``mu`` and stops when the certified bound (computed after every stage) decreased by less
            than ``tol``; ``"fixed"`` is the schedule of engine revision 3 (docs/reduction.md).
        final_analysis : bool
            Analyse the final closed loop again (``certified_l2_bound``) and report the lower of
            that and the optimiser's own verified certificate; ``False``: report the optimiser's
            own certificate where it has one (the Riccati and joint barrier methods; one SDP less).
        analysis : {"auto", "sdp", "riccati"}
            The route of that final analysis (:func:`analysis_route`): ``"riccati"`` re-optimises
            the multipliers of the final closed loop on the Riccati route, started at the
            optimiser's own certificate (no SDP; :mod:`..analysis.riccati_warm`); ``"sdp"``:
            ``certified_l2_bound``'s automatic route (the SDP where it is affordable).
        stage_gain_tol : float
            Riccati method, adaptive schedule: stop once a stage (or the next, extrapolated) gains
            less than this in the certified bound (:data:`~.optimisers.base.STAGE_GAIN_TOL`).

        Raises
        ------
        UnstableSystemError
            If the initial closed loop has no certified bound.
        """
        if method == "auto":
            method = choose_method(self.map, self.structure)
        elif method not in OPTIMISERS:
            raise ModelValidationError(f"method: must be 'auto' or one of {METHODS}, got {method!r}")
        options = EngineOptions(tol=tol, maxit=maxit, steps=steps, multiplier_cap=multiplier_cap,
                                first_stage_factor=first_stage_factor, penalty=penalty, schedule=schedule,
                                final_analysis=final_analysis, analysis=analysis, stage_gain_tol=stage_gain_tol)
        t0 = time.perf_counter()
        theta0 = self._theta_of(initial)
        b0 = initial_bound if initial_bound is not None else certified_bound_scaled(self.map.closed_loop_system(theta0))
        out = OPTIMISERS[method].run(self, theta0, b0, options=options, progress=progress, t0=t0)
        theta, cert_gamma, history, n_eval, n_sdp = out.theta, out.certified, out.history, out.n_evaluations, out.n_sdp
        notes, converged = out.notes, out.converged
        K = self.controller(theta)
        cl = self.map.closed_loop_system(theta)
        optimiser = OPTIMISERS[method]
        if cert_gamma is not None:
            # the optimiser's own certificate is reported only if it passes the analysis's numpy
            # check for this closed loop (D, X positive definite with margin, LMI negative definite)
            try:
                bound_from_certificate(cl, cert_gamma.certificate)
            except VerificationError as exc:
                notes = notes + (f"the {method} method's own certificate did not pass the numpy check of the "
                                 f"closed loop ({exc}); the final analysis decides",)
                cert_gamma = None
        if cert_gamma is not None and not (optimiser.final_analysis and options.final_analysis):
            final = cert_gamma
        elif cert_gamma is not None and analysis_route(method, schedule, analysis) == "riccati":
            # the multipliers of the final closed loop re-optimised from the optimiser's certificate
            final = warm_riccati_bound(cl, cert_gamma)
        else:
            try:
                final = certified_bound_scaled(cl)
                n_sdp += int(final.solver.solver != "riccati")
            except (SolverError, VerificationError) as exc:
                if cert_gamma is None:
                    raise
                final = cert_gamma
                notes = notes + (f"the final analysis failed ({type(exc).__name__}); the {method} method's own "
                                 "verified certificate is reported",)
        best = final
        if cert_gamma is not None and cert_gamma.gamma < final.gamma:
            best = cert_gamma
            notes = notes + (f"the {method} method's own certificate gave a lower verified bound than the final analysis",)
        if best.gamma > b0.gamma:
            # never return something worse than the start
            K, cl, best = initial, self.map.closed_loop_system(theta0), b0
            notes = notes + ("no improvement over the initial controller",)
        return SynthesisResult(controller=K, bound=best, closed_loop=cl, initial_gamma=b0.gamma, history=tuple(history),
                               method=method, n_evaluations=n_eval, n_sdp=n_sdp, wall_time=time.perf_counter() - t0,
                               converged=converged, notes=tuple(notes))
