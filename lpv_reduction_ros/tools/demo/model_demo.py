"""``lpv-demo`` for a model document through the generalized-plant route (demo config ``kind: generalized_plant``).

The second example, the quarter car (``lpv-demo --config config/quarter_car/demo.yaml``), runs this.
Stages (over the one workflow and cache, :mod:`lpv_reduction_ros.core.workflow`):

    plant         certified L2 bound, frozen-grid and time-varying lower bounds of the model (lpv-analyse's)
    reduction     the reduced model of the reduction config (lpv-reduce's), and the three bounds of its error system
    controller synthesis
                  the controller of the generalized-plant config (lpv-synthesise's route: gamma_opt, the certified
                  bound of the closed loop and its lower bounds, frozen sigma and step figures)
    ros closed loops
                  the loop of the node parameter files (plant, scheduling, controller) over DDS, composed
                  (loop_node) and as five processes, one bag each; the bags compared with each other and with
                  the offline sampled-data simulation of the same files (:func:`offline_loop`)
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path


from ...core.analysis import frozen_hinf_grid
from ...core.config_limits import read_config_file
from ...core.document import load_system
from ...core.errors import ConfigError, LPVError
from ...core.lft import LFTSystem
from ...core.interconnections import difference
from ...core.loop_signals import LoopChannels, source_signal_names
from ...core.reduction.config import load_reduction_config
from ...core.scheduling import profile_spec_from_mapping, reference_from_spec, scheduling_from_spec
from ...core.simulation import LoopTrace, simulate_sampled_loop
from ...core.sources import DocumentSource
from ...core.tightness import TightnessSettings
from ...core.workflow import check_reduction_model
from ..analyse import analyse_system, frozen_grid
from ..cli_common import copy_result_files
from ..figures import reduction_error_figure
from ..reduce import REDUCTION_FILES
from .settings import node_parameters

__all__ = ["ModelDemoSettings", "load_model_demo_settings", "offline_loop", "loop_channels_of_files", "MODEL_DEMO_KIND"]

MODEL_DEMO_KIND = "generalized_plant"
_KEYS = {"kind", "model", "frozen_points", "tv_max_steps", "reduction", "synthesis", "ros_loop"}
_ROS_KEYS = {"n_steps", "plant", "scheduling", "controller", "timeout"}


@dataclass(frozen=True, kw_only=True)
class ModelDemoSettings:
    """One variant of a ``kind: generalized_plant`` demo config (files resolved against the config's folder)."""

    variant: str
    config_file: Path
    model_file: Path
    frozen_points: int
    tv_max_steps: int
    reduction_file: Path
    synthesis_file: Path
    plant_file: Path
    scheduling_file: Path
    controller_file: Path
    n_steps: int
    timeout: float

    def to_dict(self) -> dict:
        return {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(self).items()}


def _file(base: Path, value, where: str) -> Path:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where}: expected a file name, got {value!r}")
    p = Path(value) if Path(value).is_absolute() else base / value
    if not p.is_file():
        raise ConfigError(f"{where}: {p} is not a file")
    return p.resolve()


def _int(sec: dict, key: str, default: int, lo: int, hi: int, where: str) -> int:
    v = sec.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ConfigError(f"{where}.{key}: expected an integer in [{lo}, {hi}], got {v!r}")
    return v


def load_model_demo_settings(path: str | Path, data: dict, *, variant: str) -> ModelDemoSettings:
    """The ``variant`` section of a read demo config ``data`` (``kind: generalized_plant``); ConfigError naming the key."""
    path = Path(path)
    sec = data[variant]
    unknown = set(sec) - _KEYS
    if unknown:
        raise ConfigError(f"{variant}: unknown keys {sorted(unknown)} (known: {sorted(_KEYS)})")
    base = path.resolve().parent
    model = sec.get("model")
    if not isinstance(model, dict) or set(model) != {"file"}:
        raise ConfigError(f"{variant}.model: expected {{file: <model document>}}")
    ros = sec.get("ros_loop")
    if not isinstance(ros, dict) or set(ros) - _ROS_KEYS or not {"plant", "scheduling", "controller"} <= set(ros):
        raise ConfigError(f"{variant}.ros_loop: expected a mapping with plant, scheduling, controller (and n_steps, timeout)")
    timeout = ros.get("timeout", 120.0)
    if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not 1.0 <= timeout <= 1e5:
        raise ConfigError(f"{variant}.ros_loop.timeout: expected a number of seconds in [1, 1e5], got {timeout!r}")
    return ModelDemoSettings(
        variant=variant, config_file=path.resolve(), model_file=_file(base, model["file"], f"{variant}.model.file"),
        frozen_points=_int(sec, "frozen_points", 9, 2, 101, variant), tv_max_steps=_int(sec, "tv_max_steps", 2048, 16, 100_000, variant),
        reduction_file=_file(base, sec.get("reduction"), f"{variant}.reduction"),
        synthesis_file=_file(base, sec.get("synthesis"), f"{variant}.synthesis"),
        plant_file=_file(base, ros["plant"], f"{variant}.ros_loop.plant"),
        scheduling_file=_file(base, ros["scheduling"], f"{variant}.ros_loop.scheduling"),
        controller_file=_file(base, ros["controller"], f"{variant}.ros_loop.controller"),
        n_steps=_int(ros, "n_steps", 2000, 10, 10_000_000, f"{variant}.ros_loop"), timeout=float(timeout))


# ---------------------------------------------------------------------------- the loop of the parameter files
def _spec_over(common, given, where: str):
    """A profile spec: the fields ``given`` over ``common`` (as the scheduling node declares them)."""
    parsed = profile_spec_from_mapping(given, where=where)
    return dataclasses.replace(common, **{k: getattr(parsed, k) for k in given})


def loop_channels_of_files(model_file: Path, plant_file: Path, scheduling_file: Path, controller_file: Path) -> LoopChannels:
    """The loop's channels as the nodes read them; the three files must agree (ConfigError)."""
    names = source_signal_names(DocumentSource(str(model_file)))
    sections = {"plant_node": node_parameters(plant_file, "plant_node"),
                "scheduling_node": node_parameters(scheduling_file, "scheduling_node"),
                "controller_node": node_parameters(controller_file, "controller_node")}
    picks = {n: (tuple(p.get("control_inputs", ())), tuple(p.get("measured_outputs", ()))) for n, p in sections.items()}
    if len(set(picks.values())) != 1:
        raise ConfigError(f"ros_loop: control_inputs / measured_outputs differ between the node files: {picks}")
    controls, measured = picks["plant_node"]
    return LoopChannels.select(names, control_inputs=controls, measured_outputs=measured,
                               controller_input=sections["controller_node"].get("controller_input", "error"))


def offline_loop(G: LFTSystem, K: LFTSystem, *, model_file: Path, plant_file: Path, scheduling_file: Path,
                 controller_file: Path, n_steps: int) -> tuple[LoopTrace, LoopChannels]:
    """The offline sampled-data simulation of the loop the node files configure (what the ROS loop must equal)."""
    ch = loop_channels_of_files(model_file, plant_file, scheduling_file, controller_file)
    pp = node_parameters(plant_file, "plant_node")
    sp = node_parameters(scheduling_file, "scheduling_node")
    cp = node_parameters(controller_file, "controller_node")
    for key in ("rho", "reference"):
        if key not in sp:
            raise ConfigError(f"{scheduling_file}: scheduling_node needs its {key} profile")
    rho = profile_spec_from_mapping(sp["rho"], where="rho")
    ref = profile_spec_from_mapping(sp["reference"], where="reference")
    scheduling = scheduling_from_spec(G.parameters, rho, {n: _spec_over(rho, v, f"rho_profiles.{n}")
                                                          for n, v in (sp.get("rho_profiles") or {}).items()})
    reference = reference_from_spec(ch.references, ref, {n: _spec_over(ref, v, f"reference_profiles.{n}")
                                                         for n, v in (sp.get("reference_profiles") or {}).items()})
    limits = (float(cp["u_min"]), float(cp["u_max"])) if cp.get("saturate") else None
    trace = simulate_sampled_loop(G, K, sample_time=float(pp.get("sample_time", 0.01)), n_steps=n_steps,
                                  scheduling=scheduling, reference=reference, x0=pp.get("initial_state"), u_limits=limits,
                                  inputs=ch.control_index, outputs=ch.measurement_index,
                                  controller_input=ch.controller_input)
    return trace, ch


# ---------------------------------------------------------------------------- offline stages
def plant_stage(cfg: ModelDemoSettings, G: LFTSystem) -> dict:
    """lpv-analyse's report of the model: certified bound, frozen-grid and time-varying lower bounds."""
    return analyse_system(G, grid_points=cfg.frozen_points, tightness=TightnessSettings(max_steps=cfg.tv_max_steps))


def reduction_stage(cfg: ModelDemoSettings, wf, plant, report_dir: Path) -> tuple:
    """The reduced model (cache), its folder under ``reduction/`` and the lower bounds of its error system."""
    rc = load_reduction_config(cfg.reduction_file)
    check_reduction_model(plant, rc.model, where=f"{cfg.variant}.reduction ({cfg.reduction_file})")
    red = wf.reduce(plant, rc.order, rc.settings, label="G_red")
    copy_result_files(red.folder, report_dir / "reduction", REDUCTION_FILES)
    caption = reduction_error_figure(report_dir / "reduction_error.png", plant.system, red, omega=(1e-1, 1e4))
    E = difference(plant.system, red.document.system)
    grid, _ = frozen_grid(E, grid_points=cfg.frozen_points, max_grid_points=500)
    frozen = frozen_hinf_grid(E, grid)
    s = red.summary  # its time-varying lower bound of E: computed by the workflow (reduction setting tv_max_steps)
    row = {"order": s["order"], "structure": s["structure"], "certified_bound": s["certified_bound"],
           "baseline_bound": s["baseline_bound"], "frozen_lower_bound": frozen.max,
           "time_varying_lower_bound": s["time_varying_lower_bound"],
           "wall_time": s["wall_time"], "cached": red.cached, "figure": caption}
    return red, row


def synthesis_stage(cfg: ModelDemoSettings, report_dir: Path, cache, progress) -> dict:
    """lpv-synthesise's generalized-plant route on the synthesis config, into ``synthesis/``."""
    from ..synthesise import load_config
    from ..synthesise_general import run_generalized

    sc = load_config(cfg.synthesis_file)
    if "generalized_plant" not in sc:
        raise ConfigError(f"{cfg.synthesis_file}: a kind {MODEL_DEMO_KIND!r} demo needs a generalized_plant config")
    run_generalized(sc, cfg.synthesis_file, report_dir / "synthesis", cache=cache, progress=progress)
    metrics = json.loads((report_dir / "synthesis" / "metrics.json").read_text())
    return metrics["controllers"]["K"]


def check_model(cfg: ModelDemoSettings) -> LFTSystem:
    """The model document of the demo (a DocumentError names what is wrong)."""
    try:
        return load_system(cfg.model_file).system
    except LPVError as exc:
        raise ConfigError(f"{cfg.variant}.model.file: {exc}") from None


def read_demo_config(path: str | Path) -> dict:
    data = read_config_file(Path(path), what="demo config")
    if not isinstance(data, dict):
        raise ConfigError(f"demo config {path}: expected a mapping of variants")
    return data

