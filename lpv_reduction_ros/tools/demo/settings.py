"""The demo's settings: one variant (``default`` or ``quick``) of ``config/demo.yaml``, validated.

The designs are named by the reduction node's parameter files (``designs: {full: full.yaml,
reduced: reduced.yaml, modal: modal.yaml}``): their ``reduction_node`` section gives the
reduction config and the synthesis config of each design, and their ``controller_node`` section
the loop's controller settings. So the demo, ``lpv-synthesise`` and the reduction node read the
same files, and the demo's ROS stage runs the reduction node on exactly those files.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from ...core.benchmark import MassSpringDamperSpec
from ...core.config_limits import read_config_file
from ...core.control_design import EvaluationSettings, SynthesisSettings, load_synthesis_settings
from ...core.errors import ConfigError, LPVError
from ...core.reduction.config import ReductionConfig, load_reduction_config
from ...core.settings import settings_data
from ...core.workflow import DESIGN_MODELS
from ...resources import config_path, find_config
from ..synthesise import resolve_config_file

__all__ = ["DEFAULT_CONFIG", "CONTROLLER_NAMES", "MODEL_LABELS", "PAPER_TABLE_I", "DesignSpec", "FigureSettings",
           "RosLoopSettings", "DemoSettings", "load_demo_settings", "node_parameters"]

DEFAULT_CONFIG = config_path("demo.yaml")
#: design model -> controller name, and -> name of the model in tables and figures
CONTROLLER_NAMES = {"full": "K", "reduced": "K_red", "modal": "K_red_modal"}
MODEL_LABELS = {"full": "G", "reduced": "G_red", "modal": "G_red_modal"}
#: The paper's Table I (certified bounds of the error systems), typed as the published reference.
PAPER_TABLE_I = {"reduced": 0.3056, "modal": 7.6012}
_VARIANT_KEYS = {"kind", "benchmark", "frozen_points", "designs", "figures", "evaluation", "ros_loops"}


def node_parameters(path: Path, node: str) -> dict:
    """The ``<node>.ros__parameters`` mapping of a parameter file."""
    data = read_config_file(path, what="parameter file") or {}
    try:
        return dict(data[node]["ros__parameters"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ConfigError(f"{path}: no {node}.ros__parameters section") from exc


@dataclass(frozen=True, kw_only=True)
class DesignSpec:
    """One design: its node parameter file, reduction config (None for the full model) and synthesis settings."""

    design_model: str
    param_file: Path
    reduction_file: Path | None
    reduction: ReductionConfig | None
    synthesis_file: Path | None
    synthesis: SynthesisSettings

    @property
    def controller(self) -> str:
        return CONTROLLER_NAMES[self.design_model]

    @property
    def label(self) -> str:
        return MODEL_LABELS[self.design_model]

    def to_dict(self) -> dict:
        red = None if self.reduction is None else {"file": str(self.reduction_file), "order": self.reduction.order,
                                                   "settings": settings_data(self.reduction.settings)}
        return {"param_file": str(self.param_file), "reduction": red,
                "synthesis": {"file": str(self.synthesis_file) if self.synthesis_file else None,
                              "settings": self.synthesis.to_dict()}}


@dataclass(frozen=True, kw_only=True)
class FigureSettings:
    omega: tuple[float, float, int] = (1e-2, 1e1, 300)
    step_time: float = 60.0
    step_points: int = 601


@dataclass(frozen=True, kw_only=True)
class RosLoopSettings:
    """The ROS closed-loop stage: plant and scheduling parameter files, run length, timeout.

    ``composed`` (default true): the five nodes of a loop run in one ``loop_node`` process on one
    executor; false: each node is a process of its own.
    """

    n_steps: int
    plant_file: Path
    scheduling_file: Path
    timeout: float
    composed: bool = True

    def to_dict(self) -> dict:
        return {"n_steps": self.n_steps, "plant_file": str(self.plant_file), "scheduling_file": str(self.scheduling_file),
                "timeout": self.timeout, "composed": self.composed}


@dataclass(frozen=True, kw_only=True)
class DemoSettings:
    variant: str
    benchmark: MassSpringDamperSpec
    frozen_points: int
    designs: dict[str, DesignSpec]
    figures: FigureSettings
    evaluation: EvaluationSettings
    ros_loops: RosLoopSettings

    def to_dict(self) -> dict:
        return {"variant": self.variant, "benchmark": self.benchmark.to_dict(), "frozen_points": self.frozen_points,
                "designs": {k: d.to_dict() for k, d in self.designs.items()}, "figures": settings_data(self.figures),
                "evaluation": self.evaluation.to_dict(), "ros_loops": self.ros_loops.to_dict()}


def _design(name: str, value, base: Path, where: str) -> DesignSpec:
    param_file = resolve_config_file(value, base, where)
    params = node_parameters(param_file, "reduction_node")
    if params.get("design_model") != name:
        raise ConfigError(f"{where}: {param_file} designs on {params.get('design_model')!r}, not {name!r}")
    red_name = params.get("reduction_config") or ""
    if (name == "full") != (not red_name):
        raise ConfigError(f"{where}: {param_file}: reduction_config must be " + ("empty" if name == "full" else "set"))
    # found as the reduction node finds them (resources.find_config), so both read the same files
    red_file = find_config(red_name, f"{where} ({param_file}) reduction_config") if red_name else None
    reduction = load_reduction_config(red_file) if red_file else None
    syn_name = params.get("synthesis_config") or ""
    syn_file = find_config(syn_name, f"{where} ({param_file}) synthesis_config") if syn_name else None
    synthesis = load_synthesis_settings(syn_file) if syn_file else SynthesisSettings()
    return DesignSpec(design_model=name, param_file=param_file, reduction_file=red_file, reduction=reduction,
                      synthesis_file=syn_file, synthesis=synthesis)


def _number(sec: dict, key: str, default, typ, where: str, minimum, maximum):
    v = sec.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float) if typ is float else int) or not minimum <= v <= maximum:
        raise ConfigError(f"{where}.{key}: expected {'a number' if typ is float else 'an integer'} in [{minimum:g}, {maximum:g}], "
                          f"got {v!r}")
    return typ(v)


def _figures(fig, where: str) -> FigureSettings:
    if not isinstance(fig, dict) or set(fig) - {"omega", "step_time", "step_points"}:
        raise ConfigError(f"{where}: expected a mapping with keys among omega, step_time, step_points")
    w = fig.get("omega", [1e-2, 1e1, 300])
    if (not isinstance(w, list) or len(w) != 3 or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in w)
            or not isinstance(w[2], int) or not (0 < w[0] < w[1] < math.inf and 2 <= w[2] <= 10_000)):
        raise ConfigError(f"{where}.omega: expected [lo, hi, n] with 0 < lo < hi (finite) and n an integer in 2..10000, "
                          f"got {w!r:.80}")
    return FigureSettings(omega=(float(w[0]), float(w[1]), int(w[2])),
                          step_time=_number(fig, "step_time", 60.0, float, where, 1e-6, 1e6),
                          step_points=_number(fig, "step_points", 601, int, where, 2, 100_000))


def load_demo_settings(path: str | os.PathLike, *, variant: str) -> DemoSettings:
    """Read ``variant`` of a demo config; every problem raises :class:`ConfigError` naming the key."""
    path = Path(path)
    data = read_config_file(path, what="demo config")
    if not isinstance(data, dict) or not isinstance(data.get(variant), dict):
        raise ConfigError(f"demo config {path}: missing section {variant!r}")
    sec = data[variant]
    unknown = set(sec) - _VARIANT_KEYS
    if unknown:
        raise ConfigError(f"{variant}: unknown keys {sorted(unknown)} (known: {sorted(_VARIANT_KEYS)})")
    base = path.parent
    try:
        bench = MassSpringDamperSpec(**(sec.get("benchmark") or {}))
    except (TypeError, LPVError) as exc:
        raise ConfigError(f"{variant}.benchmark: {exc}") from exc
    designs = sec.get("designs")
    if not isinstance(designs, dict) or set(designs) != set(DESIGN_MODELS):
        raise ConfigError(f"{variant}.designs: expected the keys {list(DESIGN_MODELS)}, each a reduction node parameter file")
    specs = {name: _design(name, designs[name], base, f"{variant}.designs.{name}") for name in DESIGN_MODELS}
    figures = _figures(sec.get("figures") or {}, f"{variant}.figures")
    evaluation = EvaluationSettings.from_mapping(sec.get("evaluation") or {}, where=f"{variant}.evaluation")
    ros = sec.get("ros_loops") or {}
    known = {"n_steps", "plant", "scheduling", "timeout", "composed"}
    if not isinstance(ros, dict) or set(ros) - known:
        raise ConfigError(f"{variant}.ros_loops: expected a mapping with keys among {sorted(known)}")
    where = f"{variant}.ros_loops"
    composed = ros.get("composed", True)
    if not isinstance(composed, bool):
        raise ConfigError(f"{where}.composed: expected true or false, got {composed!r}")
    ros_loops = RosLoopSettings(
        composed=composed,
        n_steps=_number(ros, "n_steps", 2000, int, where, 10, 10_000_000),
        timeout=_number(ros, "timeout", 120.0, float, where, 1e-3, 1e6),
        plant_file=resolve_config_file(ros.get("plant", "plant.yaml"), base, f"{where}.plant"),
        scheduling_file=resolve_config_file(ros.get("scheduling", "scheduling.yaml"), base, f"{where}.scheduling"))
    return DemoSettings(variant=variant, benchmark=bench, frozen_points=_number(sec, "frozen_points", 41, int, variant, 2, 2000),
                        designs=specs, figures=figures, evaluation=evaluation, ros_loops=ros_loops)
