"""The paper's design chain in one call: (reduce) -> synthesise, for the reduction/synthesis node.

``design_controller(plant, design_model="full" | "reduced" | "modal", ...)`` reduces the plant with
the fixed-structure reductor when asked (``reduced``: unstructured affine model; ``modal``: 2x2
block-diagonal state matrix), designs the LPV controller on the design model with the
mixed-sensitivity weights, and returns the controller and design-model documents with the
certified bounds (all verified).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .document import SystemDocument
from .errors import ConfigError
from .lft import LFTSystem

__all__ = ["DESIGN_MODELS", "DesignOutcome", "design_controller"]

DESIGN_MODELS = ("full", "reduced", "modal")
_STRUCTURE_ALIASES = {"unstructured": "affine", "affine": "affine", "lft": "lft", "modal": "modal"}


@dataclass(frozen=True, eq=False)
class DesignOutcome:
    """Controller and design-model documents with their certified bounds."""

    controller: SystemDocument
    design_model: SystemDocument
    bounds: dict = field(default_factory=dict)


def _weights(weights_file: str):
    from .control_design import paper_weights, weights_from_config

    if not weights_file:
        return paper_weights(), "paper"
    path = Path(weights_file)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"weights_file {weights_file!r}: cannot read: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"weights_file {weights_file!r}: not valid YAML: {exc}") from exc
    if isinstance(data, dict) and "weights" in data:
        data = data["weights"]
    return weights_from_config(data), str(path)


def design_controller(plant: LFTSystem, *, design_model: str = "full", order: int = 4, structure: str = "unstructured",
                      weights_file: str = "", progress: Callable[[str], None] | None = None) -> DesignOutcome:
    """Design the LPV controller of the paper on the chosen design model.

    Parameters
    ----------
    plant : LFTSystem
        The full model (always the plant in closed loop).
    design_model : {"full", "reduced", "modal"}
    order : int
        Reduced order (for ``reduced`` and ``modal``).
    structure : str
        ``unstructured`` (= ``affine``) or ``lft`` for ``reduced``; ignored for ``modal``.
    weights_file : str
        Mixed-sensitivity weights YAML (see ``config/synthesis.yaml``); empty: the paper weights.
    progress : callable, optional
        Receives one-line progress messages.
    """
    from .control_design import mixed_sensitivity_plant, synthesise_lpv
    from .reduction import FixedStructureReductor

    say = progress or (lambda msg: None)
    if design_model not in DESIGN_MODELS:
        raise ConfigError(f"design_model: must be one of {DESIGN_MODELS}, got {design_model!r}")
    weights, weights_source = _weights(weights_file)
    bounds: dict = {"design_model": design_model}
    if design_model == "full":
        model = plant
        model_doc = SystemDocument(plant, kind="plant", name="full model",
                                   provenance={"producer": "lpv_reduction_ros.core.pipeline", "design_model": "full"})
    else:
        if design_model == "modal":
            struct = "modal"
        else:
            if structure not in _STRUCTURE_ALIASES or _STRUCTURE_ALIASES[structure] == "modal":
                raise ConfigError(f"structure: for design_model 'reduced' use 'unstructured' or 'lft', got {structure!r}")
            struct = _STRUCTURE_ALIASES[structure]
        say(f"reducing the plant to order {order} ({struct})")
        red = FixedStructureReductor(plant).reduce(
            order, structure=struct,
            progress=lambda r: say(f"reduction stage {r.stage}: bound {r.gamma:.6g} ({r.evaluations} evaluations, {r.elapsed:.1f} s)"))
        model = red.reduced
        bounds["reduction"] = {"certified_bound": red.bound.gamma, "frozen_lower_bound": red.frozen_error.max,
                               "baseline_bound": red.baseline_bound.gamma}
        model_doc = SystemDocument(model, kind="reduced_model", name=f"order-{order} {red.structure.name}",
                                   provenance={"producer": "lpv_reduction_ros.core.pipeline", "design_model": design_model,
                                               "certified_bound": red.bound.gamma, "summary": red.summary()})
        say(f"reduced model: certified error bound {red.bound.gamma:.6g}")
    say(f"synthesising the LPV controller on the {design_model} model")
    syn = synthesise_lpv(mixed_sensitivity_plant(model, weights), n_meas=1, n_ctrl=1)
    bounds["synthesis"] = {"certified_bound_on_design_model": syn.bound.gamma, "gamma_opt": syn.gamma_opt}
    say(f"controller: certified closed-loop bound {syn.bound.gamma:.6g} on the design model")
    ctrl_doc = SystemDocument(syn.controller, kind="controller", name=f"K ({design_model})",
                              provenance={"producer": "lpv_reduction_ros.core.pipeline", "design_model": design_model,
                                          "weights": weights_source, "bounds": bounds},
                              input_names=("e",), output_names=("F_u",))
    return DesignOutcome(controller=ctrl_doc, design_model=model_doc, bounds=bounds)
