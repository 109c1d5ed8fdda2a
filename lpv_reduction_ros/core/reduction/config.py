"""Reduction settings (:class:`ReductionSettings`) and the reduction config file (:class:`ReductionConfig`).

::

    model:                     # optional (default: the benchmark); see core.sources
      benchmark: {n_masses: 10, n_rho: 1, coupling: paper}   # or  file: path/to/model.json
    reduction:
      order: 4
      structure: affine        # a name of core.reduction.registry.STRUCTURES (affine | lft | modal),
                               # a mask mapping (see structure_from_mapping) or a path to a YAML file of one
      maxit: 40                # ... and any other field of ReductionSettings (its docstring)

Every key of ``reduction:`` other than ``order`` is a field of :class:`ReductionSettings`, read by
:func:`~lpv_reduction_ros.core.settings.settings_from_mapping` from the field's type.

Adding an engine option
-----------------------
One field: ``name: type = field(default=..., metadata=ENGINE)``. Fields marked :data:`ENGINE` are
passed as keywords to ``FixedStructureSynthesis.optimise`` by the reductor; every field is part of
the cache key, readable from YAML and recorded in the results.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any

import math

import numpy as np

from ..analysis import MULTIPLIER_CLASSES
from ..config_limits import read_config_file
from ..errors import ConfigError, ModelValidationError
from ..settings import settings_data, settings_from_mapping
from ..sources import BenchmarkSource, ModelSource, model_source_from_mapping
from .fixed_structure import (ANALYSIS_ROUTES, DEFAULT_METHOD, DEFAULT_SCHEDULE, FIRST_STAGE_FACTOR, METHODS, MULTIPLIER_CAP, PENALTY,
                              SCHEDULES, STAGE_GAIN_TOL)
from .gramians_riccati import resolve_gramian_method
from .registry import STRUCTURES
from .starts import POLISH_CHOICES
from .structure import Structure

__all__ = ["ENGINE", "ReductionSettings", "ReductionConfig", "load_reduction_config", "reduction_config_from_mapping",
           "SETTINGS_LIMITS"]

#: Field metadata of the options passed on to the engine (``FixedStructureSynthesis.optimise``).
ENGINE = MappingProxyType({"engine": True})


#: Upper limits of the settings (docs/configuration.md): beyond them a run is a mistake, not a wish
#: (``frozen_points: 100000000`` was silently capped to a 2000-point grid).
SETTINGS_LIMITS = MappingProxyType({"order": 1000, "channels": 1000, "maxit": 10_000, "starts": 100, "seed": 2 ** 32 - 1,
                                    "frozen_points": 2000, "tv_max_steps": 200_000, "perturbation": 10.0, "first_stage_factor": 1000})


#: ``ReductionSettings.starts_analysis``: how the further starts are analysed (the reduction's route, or the SDP).
STARTS_ANALYSES = ("route", "sdp")


def _positive_int(name: str, value, minimum: int = 1) -> None:
    top = SETTINGS_LIMITS.get(name)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum or (top is not None and value > top):
        bound = f"in {minimum}..{top}" if top is not None else f">= {minimum}"
        raise ModelValidationError(f"{name}: must be an integer {bound}, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class ReductionSettings:
    """Every option of :meth:`FixedStructureReductor.reduce` (the order is its argument).

    Attributes
    ----------
    structure : str, mapping or Structure
        A name of :data:`~lpv_reduction_ros.core.reduction.registry.STRUCTURES`, a mask mapping
        (:func:`~lpv_reduction_ros.core.reduction.structure.structure_from_mapping`) or a Structure.
    channels : int, optional
        Delta channels of the reduced model per parameter (default: the structure's).
    fixed_feedthrough : bool
        Fix the reduced model's feedthrough to the model's at the centre of the parameter box.
    method : {"auto", "riccati", "barrier", "hybrid"}
        Engine method (``FixedStructureSynthesis.optimise``; :mod:`.optimisers`); ``"auto"``: the
        joint barrier for small closed loops, the Riccati method for large ones (``choose_method``).
    tol, maxit : engine stopping rules (relative decrease of gamma; iterations per barrier stage).
    steps : {"auto", "newton", "newton-cg", "lbfgs"}
        Inner steps of the barrier methods.
    multiplier_cap : float or None
        Joint barrier method: trace caps on the multipliers (None: no caps).
    first_stage_factor : int
        Barrier methods: Newton budget of the first stage, in per-stage budgets.
    penalty : float or None
        Riccati method: weight of the linear terms bounding the multipliers (None: none).
    schedule : {"auto", "adaptive", "fixed"}
        Riccati method: the barrier schedule. ``"auto"`` (default) is ``"adaptive"`` where the path
        takes exact Newton steps or the model has several parameter blocks, and ``"fixed"`` where it
        takes truncated Newton steps with one block (large one-parameter models, where the adaptive
        schedule was not faster; ``resolve_schedule``). ``"adaptive"`` ends each stage once it is
        centred relative to the barrier weight, certifies every stage's end point and stops when the
        certified bound decreased by less than ``tol`` over a stage; ``"fixed"`` runs every stage
        to its decrement tolerance or budget (the schedule of engine revision 3).
    final_analysis : bool
        Analyse the final reduced model's error again (by the route ``analysis`` names) and report
        the lower of that and the optimiser's own verified certificate (default); ``false``: report
        the optimiser's own certificate (one analysis less; with the SDP of revision 5 on the N = 10
        chain, order 4, about 9 s of CPU time and a bound 0.02-0.2 % higher, docs/reduction.md).
    analysis : {"auto", "sdp", "riccati"}
        How the baseline and the final closed loop are analysed. ``"sdp"``: ``certified_l2_bound``'s
        automatic route, the SDP where it is affordable (engine revision 5); ``"riccati"``: the
        Riccati route, no SDP (the baseline from ``D = I``, the final closed loop started at the
        optimiser's own certificate); ``"auto"`` (default): ``"riccati"`` for ``method: riccati``
        unless ``schedule: fixed`` (which reproduces engine revision 3), ``"sdp"`` otherwise.
    stage_gain_tol : float
        Riccati method, adaptive schedule: stop once a stage, or the next one by extrapolation,
        gains less than this (relative) in the certified bound (``tol`` if larger). Default
        ``STAGE_GAIN_TOL`` (3e-3, engine revision 7); 1e-3 is revision 6's.
    gramians : {"auto", "sdp", "sdp-direct", "riccati"}
        How the structured Gramians of the balanced-truncation baseline are computed: an SDP
        through cvxpy (``"sdp"``), the same SDP given to Clarabel directly without its implied
        positivity constraints (``"sdp-direct"``, no cvxpy import), or Riccati equations with
        searched channel multipliers (:mod:`.gramians_riccati`); ``"auto"`` takes the SDP up to
        ``GRAMIAN_SDP_MAX_STATES`` states: ``"sdp-direct"`` where the analysis route is the
        Riccati one (engine revision 7), ``"sdp"`` otherwise (revision 6's Gramians).
    starts : int
        Number of starts: the structured baseline, then (affine models) frozen balancing
        projections, then seeded random perturbations of relative size ``perturbation``; the
        lowest verified bound is kept.
    starts_analysis : {"route", "sdp"}
        How the starts after the first are analysed before their optimisation: ``"route"`` (default,
        engine revision 11) by the reduction's analysis route (``analysis``; the Riccati route for
        ``method: riccati``, no SDP), ``"sdp"`` by ``certified_l2_bound``'s automatic route, the SDP
        where it is affordable (the revisions before 11; with ten parameters an SDP of more than 20 minutes).
    seed : int
        Seed of the perturbations.
    perturbation : float
        Relative size of the perturbed starts.
    polish : {"none", "other", "riccati", "barrier"}
        A second optimisation from the best start's result, at its verified certificate
        (:func:`~.starts.polish`): ``"none"`` (default), a method name, or ``"other"`` (the joint
        barrier after the Riccati method, the Riccati method after the joint barrier). The lower
        verified bound is kept (never worse than without it). On the N = 10 chain the two methods
        end in different local minima at order 8 (docs/reduction.md, "Second pass").
    frozen_points : int
        Points per parameter of the frozen-grid lower bound of the error.
    final_multipliers : str
        Multiplier class of the final certificate of ``G - G_red`` reported beside the D/G bound
        (a name of :data:`~lpv_reduction_ros.core.analysis.MULTIPLIER_CLASSES`): ``"dg"`` (the
        default: the D/G bound itself), ``"full-block"`` or ``"full-block-diagonal"`` (full-block
        S-procedure; one more SDP after the optimisation, never above the D/G bound).
    tv_max_steps : int
        The worst-case time-varying lower bound of ``G - G_red`` computed by the workflow after the
        reduction (:func:`~lpv_reduction_ros.core.tightness.time_varying_lower_bound`, default
        settings with this ``max_steps``: at most this many simulation steps); ``0`` switches it off.
        Default 2048: the setting of the quarter-car demo, about 1-3 s per order-4 error system.
    """

    structure: str | Mapping | Structure = "affine"
    channels: int | None = None
    fixed_feedthrough: bool = False
    method: str = field(default=DEFAULT_METHOD, metadata=ENGINE)
    tol: float = field(default=1e-4, metadata=ENGINE)
    maxit: int = field(default=40, metadata=ENGINE)
    steps: str = field(default="auto", metadata=ENGINE)
    multiplier_cap: float | None = field(default=MULTIPLIER_CAP, metadata=ENGINE)
    first_stage_factor: int = field(default=FIRST_STAGE_FACTOR, metadata=ENGINE)
    penalty: float | None = field(default=PENALTY, metadata=ENGINE)
    schedule: str = field(default=DEFAULT_SCHEDULE, metadata=ENGINE)
    final_analysis: bool = field(default=True, metadata=ENGINE)
    analysis: str = field(default="auto", metadata=ENGINE)
    stage_gain_tol: float = field(default=STAGE_GAIN_TOL, metadata=ENGINE)
    gramians: str = "auto"
    starts: int = 1
    starts_analysis: str = "route"
    seed: int = 0
    perturbation: float = 0.05
    polish: str = "none"
    frozen_points: int = 41
    final_multipliers: str = "dg"
    tv_max_steps: int = 2048

    def __post_init__(self) -> None:
        if isinstance(self.structure, str):
            if self.structure not in STRUCTURES:
                raise ModelValidationError(f"structure: must be one of {list(STRUCTURES)}, a mask mapping or a Structure, "
                                           f"got {self.structure!r}")
        elif not isinstance(self.structure, (Mapping, Structure)):
            raise ModelValidationError(f"structure: expected a name, a mask mapping or a Structure, got {self.structure!r}")
        if self.channels is not None:
            _positive_int("channels", self.channels)
        if not isinstance(self.fixed_feedthrough, bool):
            raise ModelValidationError(f"fixed_feedthrough: must be true or false, got {self.fixed_feedthrough!r}")
        if self.method != "auto" and self.method not in METHODS:
            raise ModelValidationError(f"method: must be 'auto' or one of {METHODS}, got {self.method!r}")
        if isinstance(self.tol, bool) or not isinstance(self.tol, (int, float)) or not 0 < self.tol < 1:
            raise ModelValidationError(f"tol: must be a number in (0, 1) (a relative decrease of gamma), got {self.tol!r}")
        _positive_int("maxit", self.maxit)
        if not isinstance(self.final_analysis, bool):
            raise ModelValidationError(f"final_analysis: must be true or false, got {self.final_analysis!r}")
        if self.analysis not in ANALYSIS_ROUTES:
            raise ModelValidationError(f"analysis: must be one of {ANALYSIS_ROUTES}, got {self.analysis!r}")
        if self.schedule not in SCHEDULES:
            raise ModelValidationError(f"schedule: must be one of {SCHEDULES}, got {self.schedule!r}")
        sgt = self.stage_gain_tol
        if isinstance(sgt, bool) or not isinstance(sgt, (int, float)) or not 0 < sgt < 1:
            raise ModelValidationError(f"stage_gain_tol: must be a number in (0, 1) (a relative gain), got {sgt!r}")
        if self.gramians != "auto":
            resolve_gramian_method(self.gramians, 0)
        _positive_int("starts", self.starts)
        if self.starts_analysis not in STARTS_ANALYSES:
            raise ModelValidationError(f"starts_analysis: must be one of {STARTS_ANALYSES}, got {self.starts_analysis!r}")
        _positive_int("seed", self.seed, 0)
        _positive_int("first_stage_factor", self.first_stage_factor)
        if not isinstance(self.polish, str) or self.polish not in POLISH_CHOICES:
            raise ModelValidationError(f"polish: must be one of {POLISH_CHOICES}, got {self.polish!r}")
        top = SETTINGS_LIMITS["perturbation"]
        if isinstance(self.perturbation, bool) or not isinstance(self.perturbation, (int, float)) or not 0 <= self.perturbation <= top:
            raise ModelValidationError(f"perturbation: must be a number in [0, {top:g}], got {self.perturbation!r}")
        if self.multiplier_cap is not None and (isinstance(self.multiplier_cap, bool) or not isinstance(self.multiplier_cap, (int, float))
                                                or not 0 < self.multiplier_cap < math.inf):
            raise ModelValidationError(f"multiplier_cap: must be a positive finite number or null (no caps), got {self.multiplier_cap!r}")
        # the frozen grid has frozen_points ** n_parameters points, at most 2000 (core.analysis.parameter_grid)
        _positive_int("frozen_points", self.frozen_points, 2)
        if not isinstance(self.final_multipliers, str) or self.final_multipliers not in MULTIPLIER_CLASSES:
            raise ModelValidationError(f"final_multipliers: must be one of {sorted(MULTIPLIER_CLASSES)}, got {self.final_multipliers!r}")
        if self.tv_max_steps != 0:
            _positive_int("tv_max_steps", self.tv_max_steps, 8)

    def engine_options(self) -> dict[str, Any]:
        """The keywords of ``FixedStructureSynthesis.optimise`` (fields marked :data:`ENGINE`)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.metadata.get("engine")}

    def to_dict(self) -> dict:
        return settings_data(self)


@dataclass(frozen=True, kw_only=True)
class ReductionConfig:
    """A reduction config file: the model to reduce, the order and the settings."""

    model: ModelSource
    order: int
    settings: ReductionSettings

    def __post_init__(self) -> None:
        _positive_int("order", self.order)


def _structure_value(value, base_dir: Path | None):
    """A structure name, mask mapping, or a path to a YAML file holding a mask mapping."""
    if isinstance(value, str) and value not in STRUCTURES:
        p = Path(value)
        p = p if p.is_absolute() or base_dir is None else base_dir / p
        if not p.is_file():
            raise ConfigError(f"reduction.structure: {value!r} is neither one of {list(STRUCTURES)} nor a readable mask file")
        value = read_config_file(p, what="reduction.structure: mask file")
        if not isinstance(value, dict):
            raise ConfigError(f"reduction.structure: mask file {p} must hold a mapping")
    return value


def reduction_config_from_mapping(data: Any, *, base_dir: Path | None = None) -> ReductionConfig:
    """Validate a parsed YAML mapping; every problem raises :class:`ConfigError` naming the key."""
    if not isinstance(data, dict):
        raise ConfigError("config: expected a mapping with 'model' and 'reduction'")
    unknown = set(data) - {"model", "reduction"}
    if unknown:
        raise ConfigError(f"config: unknown sections {sorted(unknown)}")
    model = (model_source_from_mapping(data["model"], base_dir=base_dir, where="model") if data.get("model")
             else BenchmarkSource.from_mapping({}, base_dir=None, where="model"))
    red = data.get("reduction")
    if not isinstance(red, dict):
        raise ConfigError("reduction: missing or not a mapping")
    red = dict(red)
    order = red.pop("order", None)
    if isinstance(order, bool) or not isinstance(order, int) or not 1 <= order <= SETTINGS_LIMITS["order"]:
        raise ConfigError(f"reduction.order: required, an integer in 1..{SETTINGS_LIMITS['order']}, got {order!r}")
    if "structure" in red:
        red["structure"] = _structure_value(red["structure"], base_dir)
    settings = settings_from_mapping(ReductionSettings, red, where="reduction")
    return ReductionConfig(model=model, order=order, settings=settings)


def load_reduction_config(path: str | Path) -> ReductionConfig:
    """The reduction config file ``path``, read strictly (core.config_limits) and validated completely."""
    path = Path(path)
    data = read_config_file(path, what="reduction config")
    try:
        return reduction_config_from_mapping(data, base_dir=path.parent)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
