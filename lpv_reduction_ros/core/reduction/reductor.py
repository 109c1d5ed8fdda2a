"""Model reduction as fixed-structure synthesis on the generalized plant ``[[G, -I], [I, 0]]``.

Closing ``G_gp`` with a reduced model ``K`` gives ``F_l(G_gp, K) = G - K``, so minimising the
certified closed-loop bound over K is minimising a certified bound of the approximation error.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from ..analysis import (MULTIPLIER_CLASSES, BoundCertificate, FrozenNorms, L2Bound, bound_from_certificate, certified_l2_bound,
                        frozen_hinf_grid, frozen_stability, parameter_grid)
from ..errors import InfeasibleError, LPVError, ModelValidationError, SolverError, UnstableSystemError, VerificationError
from ..interconnections import difference
from ..lft import Block, LFTSystem
from .balanced import BalancedTruncation, GeneralizedGramians, balanced_truncation
from .gramians_riccati import GRAMIAN_METHODS, resolve_gramian_method
from .closed_loop import system_from_theta
from .config import ReductionSettings
from .fixed_structure import FixedStructureSynthesis, IterationRecord, SynthesisResult, analysis_route, choose_method
from .registry import STRUCTURES, start_for, to_structure
from .scaling import certified_bound_scaled
from .rational import affine_fit, check_structure_applies, is_rational, needs_rational_start, well_posedness_margin
from .starts import frozen_projection_starts, modal_start, polish, refactor_affine
from .structure import Structure, structure_from_mapping
from ..tightness import TightnessSettings, TimeVaryingLowerBound, time_varying_lower_bound

__all__ = ["reduction_generalized_plant", "FixedStructureReductor", "ReductionResult", "BaselineCertificate", "STRUCTURES",
           "to_structure", "error_time_varying_bound"]

# the starts' former private names, used by the engine's benches and tests
_refactor_affine = refactor_affine
_modal_start = modal_start


def reduction_generalized_plant(G: LFTSystem) -> LFTSystem:
    """``G_gp = [[G, -I], [I, 0]]``: inputs ``[w_G, u, u_K]``, outputs ``[v_G, e, y_m = u]``."""
    nu, ny = G.nu, G.ny
    return LFTSystem(
        A=G.A, Bw=G.Bw, Bu=np.hstack([G.Bu, np.zeros((G.nx, ny))]),
        Cv=G.Cv, Dvw=G.Dvw, Dvu=np.hstack([G.Dvu, np.zeros((G.nw, ny))]),
        Cy=np.vstack([G.Cy, np.zeros((nu, G.nx))]), Dyw=np.vstack([G.Dyw, np.zeros((nu, G.nw))]),
        Dyu=np.block([[G.Dyu, -np.eye(ny)], [np.eye(nu), np.zeros((nu, ny))]]),
        parameters=G.parameters, blocks=G.blocks,
    )


def _unused_channels(sys: LFTSystem) -> list[int]:
    """Delta channels that nothing enters and nothing leaves (zero columns of ``Bw, Dvw, Dyw``, zero
    rows of ``Cv, Dvw, Dvu``): the padding of a start with more channels than its baseline."""
    return [i for i in range(sys.nw) if not (sys.Bw[:, i].any() or sys.Dvw[:, i].any() or sys.Dyw[:, i].any()
                                             or sys.Cv[i].any() or sys.Dvw[i].any() or sys.Dvu[i].any())]


def _without_channels(sys: LFTSystem, drop: list[int]) -> LFTSystem:
    keep = [i for i in range(sys.nw) if i not in set(drop)]
    offs = np.cumsum([0] + [b.size for b in sys.blocks])
    blocks = tuple(Block(b.parameter, b.size - sum(offs[j] <= i < offs[j + 1] for i in drop)) for j, b in enumerate(sys.blocks))
    return LFTSystem(A=sys.A, Bw=sys.Bw[:, keep], Bu=sys.Bu, Cv=sys.Cv[keep], Dvw=sys.Dvw[np.ix_(keep, keep)], Dvu=sys.Dvu[keep],
                     Cy=sys.Cy, Dyw=sys.Dyw[:, keep], Dyu=sys.Dyu, parameters=sys.parameters,
                     blocks=tuple(b for b in blocks if b.size > 0))


class BaselineCertificate:
    """The certified bound of the baseline's error ``G - G_bt``, computed once, when first needed.

    The reduction needs it where the start is the baseline (the affine structure: the baseline's
    certificate is the optimiser's start); otherwise (the modal structure) only the caller does, as
    the bound reported beside the result (``ReductionResult.baseline_bound``), so it is not computed
    before it is asked for (engine revision 10; on the N = 10 chain, order 4, modal: 106 Newton steps,
    about 2.5 s, that the reduction itself does not need). The value is the same whenever it is
    computed (:func:`baseline_bound` of the same system by the same route); its time goes into the
    reduction's ``timings["baseline_certification"]``.

    Parameters
    ----------
    error : LFTSystem
        ``G - G_bt`` (the certified baseline's error system).
    route : {"sdp", "riccati"}
        The analysis route (:func:`baseline_bound`).
    timings : dict
        The reduction's timings, where the time of the computation is recorded.
    """

    def __init__(self, error: LFTSystem, route: str, timings: dict):
        self.error = error
        self.route = route
        self._timings = timings
        self._bound: L2Bound | None = None

    @property
    def computed(self) -> bool:
        """Whether the bound has been computed."""
        return self._bound is not None

    @property
    def bound(self) -> L2Bound:
        """The verified bound (computed at the first call)."""
        if self._bound is None:
            t = time.perf_counter()
            self._bound = baseline_bound(self.error, self.route)
            self._timings["baseline_certification"] = time.perf_counter() - t
        return self._bound


def start_bound(engine: FixedStructureSynthesis, start: LFTSystem, baseline: BaselineCertificate,
                route: str = "sdp") -> L2Bound:
    """The verified bound of the closed loop with ``start``, without an SDP where the baseline's carries over.

    ``baseline`` certifies ``baseline.error`` (``G - baseline``, merged). If the start's closed loop
    is that system with unused delta channels added (the affine start pads the minimal
    factorisation of the baseline), the baseline's certificate extended by ``D = 1, G = 0`` on those
    channels satisfies the same LMI with an extra ``-w'w`` term; it is verified on the closed loop
    in numpy (:func:`~..analysis.bound_from_certificate`). Otherwise (or if that check fails) the
    closed loop is analysed by the analysis ``route`` (:func:`baseline_bound`; ``"riccati"``: no SDP,
    engine revision 7; the modal start of the N = 10 chain: 0.060279 in 63 Newton steps, the SDP's
    about 2 s of CPU time saved), and the baseline's bound is not computed here.
    """
    cl = engine.closed_loop(start).merged()
    drop = _unused_channels(cl)
    baseline_error = baseline.error.merged()
    if drop and len(cl.blocks) == len(baseline_error.blocks) and _without_channels(cl, drop).equals(baseline_error):
        baseline_certified = baseline.bound
        cert = baseline_certified.certificate
        Dm, Gm = cert.D_matrix(), cert.G_matrix()
        n = cl.nw
        keep = [i for i in range(n) if i not in set(drop)]
        D, G = np.eye(n), np.zeros((n, n))
        D[np.ix_(keep, keep)], G[np.ix_(keep, keep)] = Dm, Gm
        offs = np.cumsum([0] + [b.size for b in cl.blocks])
        blocks = [slice(offs[j], offs[j + 1]) for j in range(len(cl.blocks))]
        carried = BoundCertificate(X=cert.X, D=tuple(D[b, b] for b in blocks), G=tuple(G[b, b] for b in blocks),
                                   block_parameters=tuple(b.parameter for b in cl.blocks))
        try:
            return bound_from_certificate(cl, carried, margin=baseline_certified.margin)
        except VerificationError:
            pass
    return baseline_bound(cl, route)


def baseline_bound(error: LFTSystem, route: str) -> L2Bound:
    """The verified bound of the baseline's error ``G - G_bt`` by the analysis ``route`` (``analysis_route``).

    ``"riccati"``: the Riccati route (no SDP; on the N = 10 chain, order 4, 0.0060045 against the
    SDP's 0.0060049), the SDP where affordable if it fails; ``"sdp"``: ``certified_l2_bound``'s
    automatic route (the SDP where it is affordable).
    """
    if route == "riccati":
        try:
            return certified_bound_scaled(error, method="riccati")
        except (InfeasibleError, VerificationError, SolverError):
            pass
    return certified_bound_scaled(error)


def error_time_varying_bound(G: LFTSystem, result: ReductionResult, *, max_steps: int) -> TimeVaryingLowerBound:
    """The worst-case time-varying lower bound of ``G - G_red`` (:mod:`..tightness`), checked.

    The search starts from the result's frozen grid of the error. Checked: frozen lower bound <=
    time-varying lower bound <= every certified bound of the result (D/G and final), else a
    :class:`~lpv_reduction_ros.core.errors.VerificationError` (one of them would be wrong).
    """
    tv = time_varying_lower_bound(difference(G, result.reduced), settings=TightnessSettings(max_steps=int(max_steps)),
                                  frozen=result.frozen_error)
    certified = min(result.bound.gamma, result.final_bound.gamma)
    frozen = result.frozen_error.max
    if not frozen * (1 - 1e-9) <= tv.lower_bound <= certified * (1 + 1e-6):
        raise VerificationError(f"internal consistency: time-varying lower bound {tv.lower_bound} of the reduction error is not "
                                f"between the frozen lower bound {frozen} and the certified bound {certified}")
    return tv


@dataclass(frozen=True, eq=False)
class ReductionResult:
    """A reduced model with its certified error bound, the baseline, and what the optimiser did."""

    reduced: LFTSystem
    bound: L2Bound
    frozen_error: FrozenNorms
    baseline: BalancedTruncation
    #: the baseline's certified error bound, computed when first needed (:attr:`baseline_bound`)
    baseline_certificate: BaselineCertificate
    synthesis: SynthesisResult
    structure: Structure
    wall_time: float
    #: The error bound of ``G - G_red`` with the multiplier class ``final_multipliers``
    #: (``ReductionSettings.final_multipliers``; ``bound`` itself for ``"dg"``).
    final_bound: L2Bound
    final_multipliers: str
    timings: dict = field(default_factory=dict)
    #: largest eigenvalue of the certificate's (w, w) block (negative: the reduced LFT is certified
    #: well posed on the whole parameter box, :func:`.rational.well_posedness_margin`); None without channels
    well_posedness_margin: float | None = None

    @property
    def history(self) -> tuple[IterationRecord, ...]:
        return self.synthesis.history

    @property
    def baseline_bound(self) -> L2Bound:
        """The verified bound of the baseline's error ``G - G_bt`` (computed at the first access where
        the reduction did not need it, :class:`BaselineCertificate`)."""
        return self.baseline_certificate.bound

    def summary(self) -> dict:
        return {
            "order": self.reduced.nx, "structure": self.structure.name,
            "blocks": [{"parameter": b.parameter, "size": b.size} for b in self.reduced.blocks],
            "certified_bound": self.bound.gamma, "verification_max_eigenvalue": self.bound.max_eigenvalue,
            "verification_margin": self.bound.margin, "frozen_lower_bound": self.frozen_error.max,
            "frozen_lower_bound_at": self.frozen_error.argmax.tolist(),
            "baseline_bound": self.baseline_bound.gamma, "baseline_a_priori_bound": self.baseline.a_priori_bound,
            "method": self.synthesis.method, "n_evaluations": self.synthesis.n_evaluations, "n_sdp": self.synthesis.n_sdp,
            "wall_time": self.wall_time, "timings": dict(self.timings), "converged": self.synthesis.converged,
            "notes": list(self.synthesis.notes), "well_posedness_margin": self.well_posedness_margin,
            "final_multipliers": self.final_multipliers, "final_certified_bound": self.final_bound.gamma,
            "final_certificate": self.final_bound.certificate.summary(),
        }


class FixedStructureReductor:
    """Reductor of an LFT model by fixed-structure synthesis (the paper's method).

    Parameters
    ----------
    G : LFTSystem
        The full model (stable under arbitrarily fast parameter variation).

    Examples
    --------
    >>> from lpv_reduction_ros.core import mass_spring_damper
    >>> G = mass_spring_damper(n_masses=3)
    >>> result = FixedStructureReductor(G).reduce(2, settings=ReductionSettings(maxit=50))   # doctest: +SKIP
    >>> result.bound.gamma >= result.frozen_error.max                                 # doctest: +SKIP
    True
    """

    def __init__(self, G: LFTSystem):
        if not isinstance(G, LFTSystem):
            raise ModelValidationError(f"G: expected an LFTSystem, got {type(G).__name__}")
        self.G = G.merged()
        # no finite error bound exists for an unstable model: say so before any SDP is tried
        stable, worst, where = frozen_stability(self.G, parameter_grid(self.G, points_per_parameter=5, max_points=243))
        if not stable:
            raise UnstableSystemError(f"model to reduce is unstable: frozen state matrix at rho={np.round(where, 6).tolist()} "
                                      f"has an eigenvalue with real part {worst:.3e}")
        self.plant = reduction_generalized_plant(self.G)
        self._gramians: dict[str, GeneralizedGramians] = {}

    def gramians(self, method: str = "auto", *, direct: bool = False) -> GeneralizedGramians:
        """The structured Gramians of G by ``method`` (``ReductionSettings.gramians``), computed once per method.

        ``direct``: ``"auto"`` takes the SDP given to Clarabel directly (:func:`.resolve_gramian_method`).
        """
        name = resolve_gramian_method(method, self.G.nx, direct=direct)
        if name not in self._gramians:
            try:
                self._gramians[name] = GRAMIAN_METHODS[name](self.G)
            except InfeasibleError:
                # scalar channel multipliers and the shift homotopy can miss Gramians that exist
                # (several parameters); under "auto" the SDP, which decides, is tried then
                if method != "auto":
                    raise
                name = "sdp"
                if name not in self._gramians:
                    self._gramians[name] = GRAMIAN_METHODS[name](self.G)
        return self._gramians[name]

    def baseline(self, order: int, *, gramians: str = "auto", direct: bool = False) -> BalancedTruncation:
        return balanced_truncation(self.G, order, gramians=self.gramians(gramians, direct=direct))

    def reduce(self, order: int, *, settings: ReductionSettings | None = None,
               progress: Callable[[IterationRecord], None] | None = None, **overrides) -> ReductionResult:
        """Reduce to ``order`` states, minimising the certified bound of ``G - G_r``.

        Parameters
        ----------
        order : int
            Reduced order, ``1 <= order < G.nx``.
        settings : ReductionSettings, optional
            Every option of the reduction (its docstring); default ``ReductionSettings()``.
        progress : callable, optional
            Receives every :class:`IterationRecord` (iteration, current bound, step).
        **overrides
            Fields of :class:`ReductionSettings` to change for this call
            (``reduce(4, maxit=8)`` is ``reduce(4, settings=replace(settings, maxit=8))``).

        Examples
        --------
        >>> from lpv_reduction_ros.core import mass_spring_damper
        >>> reductor = FixedStructureReductor(mass_spring_damper(n_masses=3))
        >>> result = reductor.reduce(2, settings=ReductionSettings(structure="affine", maxit=8))  # doctest: +SKIP
        >>> result.bound.gamma >= result.frozen_error.max                                          # doctest: +SKIP
        True
        """
        settings = settings if settings is not None else ReductionSettings()
        if overrides:
            unknown = sorted(set(overrides) - set(settings.__dataclass_fields__))
            if unknown:
                raise ModelValidationError(f"reduce: unknown options {unknown} (the fields of ReductionSettings)")
            settings = replace(settings, **overrides)
        s = settings
        t0 = time.perf_counter()
        G = self.G
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order < G.nx:
            raise ModelValidationError(f"order: must be an integer in 1..{G.nx - 1} (below the model's order {G.nx}), got {order!r}")
        struct = self.structure(int(order), s)
        check_structure_applies(struct)  # before any Gramian is solved
        timings = {}
        engine = FixedStructureSynthesis(self.plant, struct)
        method = s.method if s.method != "auto" else choose_method(engine.map, struct)
        route = analysis_route(method, s.schedule, s.analysis)
        # the Riccati route's reductions take the Gramian SDPs without cvxpy (engine revision 7)
        direct = route == "riccati"
        t = time.perf_counter()
        bt = self.baseline(int(order), gramians=s.gramians, direct=direct)
        timings["gramians_and_truncation"] = time.perf_counter() - t
        if is_rational(G):
            # the truncated model is rational (docs/reduction.md, "Rational models"): certify it as it is
            certified_bt = bt.reduced
            source = self._rational_source(bt, struct, s.gramians, direct=direct)
        else:
            # The truncated model is affine; its minimal re-factorisation (at most order + min(nu, ny)
            # channels per parameter) is the same system with a smaller LMI, so certify that one.
            certified_bt = source = refactor_affine(bt.reduced)
        # certified where the start needs it (below), else when the caller asks (BaselineCertificate)
        baseline_cert = BaselineCertificate(difference(G, certified_bt), route, timings)
        start = start_for(source, struct)
        # the final certificate's multiplier class must fit the error system: say so before optimising
        MULTIPLIER_CLASSES[s.final_multipliers].check(difference(G, start).merged())
        # when the start is the baseline (or, for the Riccati method's adaptive schedule, the baseline
        # with unused channels), its certificate is reused (one SDP less)
        t = time.perf_counter()
        engine_options = s.engine_options()
        b_start = baseline_cert.bound if start.equals(certified_bt) else None
        if b_start is None and method == "riccati" and (s.schedule != "fixed" or s.analysis == "riccati"):
            # engine revision 4 (the fixed schedule reproduces revision 3, which analysed the start);
            # with analysis: riccati (engine revision 10) the fixed schedule has the start of schedule: auto,
            # so schedule: fixed, analysis: riccati is revision 9's auto where the path takes truncated Newton steps
            b_start = start_bound(engine, start, baseline_cert, route)
        syn = engine.optimise(start, progress=progress, initial_bound=b_start, **engine_options)
        start_log = [{"start": 0, "kind": "baseline", "initial_bound": syn.initial_gamma, "final_bound": syn.bound.gamma}]
        rng = np.random.default_rng(s.seed)
        theta0 = start.system_matrix()
        frozen_starts = frozen_projection_starts(G, int(order), struct, max(0, s.starts - 1), start_for)
        for i in range(1, s.starts):
            if frozen_starts:
                kind, trial = frozen_starts.pop(0)
            else:
                kind = "perturbed"
                noise = rng.standard_normal(theta0.shape) * np.abs(theta0) * s.perturbation
                trial = system_from_theta(struct.project(theta0 + np.where(struct.free, noise, 0.0)), struct.shape)
            try:
                # engine revision 11: on the Riccati route a further start is analysed by that route too (its SDP
                # took > 20 min with ten parameters); ``starts_analysis: sdp`` is the SDP analysis of earlier revisions
                b_trial = (baseline_bound(engine.closed_loop(trial).merged(), route)
                           if route == "riccati" and s.starts_analysis == "route" else None)
                cand = engine.optimise(trial, progress=progress, initial_bound=b_trial, **engine_options)
            except LPVError as exc:
                start_log.append({"start": i, "kind": kind, "error": str(exc)})
                continue
            start_log.append({"start": i, "kind": kind, "initial_bound": cand.initial_gamma, "final_bound": cand.bound.gamma,
                              "initial_analysis": b_trial.solver.solver if b_trial is not None else "engine"})
            if cand.bound.gamma < syn.bound.gamma:
                syn = cand
        if s.polish != "none":
            # a second pass from the best result's certificate (starts.polish, docs/reduction.md)
            syn, entry = polish(engine, syn, method=method, polish_method=s.polish, engine_options=engine_options, progress=progress)
            start_log.append(entry)
        # without the baseline's certificate where the start needed it (it has its own entry)
        timings["optimisation"] = time.perf_counter() - t - timings.get("baseline_certification", 0.0)
        timings["starts"] = start_log
        t = time.perf_counter()
        frozen = frozen_hinf_grid(difference(G, syn.controller), points_per_parameter=s.frozen_points)
        timings["frozen_grid"] = time.perf_counter() - t
        if syn.bound.gamma < frozen.max * (1 - 1e-6):
            raise VerificationError(
                f"internal consistency: certified bound {syn.bound.gamma} is below the frozen lower bound {frozen.max}")
        if syn.closed_loop.nw:
            # the certificate proves the reduced LFT well posed on the whole box (rational.py)
            wp_margin = well_posedness_margin(syn.closed_loop, syn.bound.certificate)
        else:
            wp_margin = None
        final = syn.bound
        if s.final_multipliers != "dg":
            t = time.perf_counter()
            error = difference(G, syn.controller)
            # The engine's D/G certificate is one of this error system when the closed loop is it
            # exactly (the usual case): the class starts from it (re-verified as its own kind)
            # instead of a fresh D/G analysis (127 s CPU for the SDP of the ten-parameter order-4 one).
            same = syn.closed_loop.merged().equals(error.merged())
            final = certified_l2_bound(error, multipliers=s.final_multipliers, dg_bound=syn.bound if same else None)
            timings["final_certificate"] = time.perf_counter() - t
            if final.gamma < frozen.max * (1 - 1e-6):
                raise VerificationError(f"internal consistency: {s.final_multipliers} bound {final.gamma} is below the frozen "
                                        f"lower bound {frozen.max}")
        return ReductionResult(reduced=syn.controller, bound=syn.bound, frozen_error=frozen, baseline=bt,
                               baseline_certificate=baseline_cert,
                               synthesis=syn, structure=struct, wall_time=time.perf_counter() - t0, timings=timings,
                               final_bound=final, final_multipliers=s.final_multipliers, well_posedness_margin=wp_margin)

    def structure(self, order: int, settings: ReductionSettings) -> Structure:
        """The :class:`Structure` of ``settings.structure`` (a registry name, a mask mapping or a Structure)."""
        st = settings.structure
        if isinstance(st, Structure):
            struct = st
        elif isinstance(st, str):
            struct = to_structure(self.G, order, st, channels=settings.channels, fixed_feedthrough=settings.fixed_feedthrough)
        else:
            struct = structure_from_mapping(st, parameters=self.G.parameters, n_meas=self.G.nu, n_ctrl=self.G.ny)
        if struct.shape.order != order:
            raise ModelValidationError(f"structure: has order {struct.shape.order}, but order {order} was asked")
        return struct

    def _rational_source(self, bt: BalancedTruncation, struct: Structure, gramians: str, *, direct: bool = False) -> LFTSystem:
        """What the start of ``struct`` is made from when G is rational (module :mod:`.rational`).

        A structure that can be rational starts from the balanced truncation with its number of
        channels per parameter (channels balanced within each block, at most G's); an affine one
        (``Dvw_K = 0``) from the affine fit of the balanced-truncation model.
        """
        if not needs_rational_start(struct):
            return affine_fit(bt.reduced)
        have = bt.reduced.block_sizes_by_parameter()
        want = {p.name: 0 for p in self.G.parameters}
        for b in struct.shape.blocks:
            want[b.parameter] = want.get(b.parameter, 0) + b.size
        keep = {name: min(want.get(name, 0), k) for name, k in have.items() if k}
        if all(keep[name] == have[name] for name in keep):
            return bt.reduced
        if any(k == 0 for k in keep.values()):
            return affine_fit(bt.reduced)  # a parameter without channels in K: only an affine start fits
        return balanced_truncation(self.G, bt.reduced.nx, channels=keep, gramians=self.gramians(gramians, direct=direct)).reduced

    def _start(self, affine: LFTSystem, struct: Structure) -> LFTSystem:
        """A structured starting model from the (minimally re-factored) balanced-truncation model."""
        return start_for(affine, struct)
