"""``lpv-demo``: the one-command reproduction of the paper's experiment (``scripts/run-demo``).

Stages (progress on stderr as ``[demo] stage ...``)::

    benchmark     the paper's mass-spring-damper model G (N = 10, n_rho = 1, paper coupling):
                  certified L2 bound and frozen H-infinity maximum
    reductions    unstructured and modal order-4 reductions (lpv-reduce), reused from the cache
                  only when the cached result.json has the same settings_sha256
    figures       the paper's Figs. 3-5 (open-loop sigma, error sigma, step) and each
                  reduction's own error sigma plot
    controller synthesis
                  K, K_red, K_red_modal designed on G and on the two reduced model documents
                  (core.control_design, weights/options of config/synthesis.yaml), each evaluated
                  with the full G; paper Figs. 6-8, step metrics, the paper's qualitative check.
                  A controller is reused from ``<cache-dir>/controllers/<sha256>/`` only when the
                  canonical JSON of (design model document text, weights, synthesis options) is
                  exactly the stored one
    ros closed loops
                  for each controller: recorder, reduction (publishes the controller document),
                  scheduling, controller and full plant node as real processes on a private
                  ROS_DOMAIN_ID, lockstep for ``ros_loops.n_steps`` samples, one MCAP bag each;
                  the three bags compared with lpv-compare-bags (``bag_comparison/``) and each
                  bag with the offline simulate_sampled_loop of the same loop (max |dy|, |du|)

The report folder (default ``results/demo``, written atomically, replaced on each run; any other
``--out`` must not exist unless ``--overwrite``) holds ``report.md``, ``summary.json``,
``timings.json``, the PNG figures, ``reductions/<name>/`` (the lpv-reduce result folders),
``synthesis/`` (controller documents, metrics, all synthesis figures), ``bags/<controller>/``,
``bag_comparison/`` and ``ros_logs/``.
A stage that cannot run is reported with its reason in ``report.md`` and ``summary.json``;
the exit code is 0 when the benchmark and both reductions succeed, 1 when one of them fails,
2 for a bad option or config (one line ``error: ...`` on stderr).

``--quick`` runs the smaller variant of ``config/demo.yaml`` (N = 4, order 2, few iterations) for
CI and tests; its numbers are not the paper's.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..core.benchmark import MassSpringDamperSpec
from ..core.document import atomic_write_text
from ..core.errors import BagError, ConfigError, LPVError, SolverError
from ..core.reduction.config import ReductionConfig, load_reduction_config, reduction_config_from_mapping
from ..core.results import atomic_result_folder
from .cli_common import EXIT_OK, ArgumentParser, run_cli, write_json

__all__ = ["DemoConfig", "load_demo_config", "main", "obtain_reduction", "DEFAULT_CONFIG", "DEFAULT_OUT",
           "PAPER_TABLE_I"]

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "demo.yaml"
DEFAULT_OUT = Path("results") / "demo"
DEFAULT_CACHE = Path.home() / ".cache" / "lpv_reduction_ros" / "reductions"
EXIT_STAGE_FAILED = 1
# The paper's Table I (certified bounds of the error systems), typed as the published reference.
PAPER_TABLE_I = {"unstructured": 0.3056, "modal": 7.6012}
REDUCTION_NAMES = ("unstructured", "modal")
_VARIANT_KEYS = {"benchmark", "frozen_points", "reductions", "figures", "synthesis", "ros_loops"}
# controller -> (reduction it is designed on (None: the full G), design_model name of the node parameter files)
CONTROLLERS = {"K": (None, "full"), "K_red": ("unstructured", "reduced"), "K_red_modal": ("modal", "modal")}
CONTROLLER_CACHE_FORMAT = "lpv-demo-controller-cache"


@dataclass(frozen=True)
class SynthesisSettings:
    """Weights, synthesis and evaluation options of the controller stage (from an lpv-synthesise config)."""

    source: str
    weights: Any
    synthesis: Any
    evaluation: Any

    def to_dict(self) -> dict:
        return {"source": self.source, "weights": self.weights.to_dict(), "synthesis": self.synthesis.to_dict(),
                "evaluation": self.evaluation.to_dict()}


@dataclass(frozen=True)
class RosLoopSettings:
    """The ROS closed-loop stage: parameter files of the nodes and the run length."""

    n_steps: int
    plant_file: Path
    scheduling_file: Path
    controller_files: dict
    timeout: float

    def to_dict(self) -> dict:
        return {"n_steps": self.n_steps, "plant_file": str(self.plant_file), "scheduling_file": str(self.scheduling_file),
                "controller_files": {k: str(v) for k, v in self.controller_files.items()}, "timeout": self.timeout}


@dataclass(frozen=True)
class DemoConfig:
    """One variant (``default`` or ``quick``) of ``config/demo.yaml``, validated."""

    variant: str
    benchmark: MassSpringDamperSpec
    frozen_points: int
    reductions: dict[str, ReductionConfig]
    omega: tuple[float, float, int]
    step_time: float
    step_points: int
    synthesis: SynthesisSettings
    ros_loops: RosLoopSettings

    def to_dict(self) -> dict:
        return {"variant": self.variant, "benchmark": self.benchmark.to_dict(), "frozen_points": self.frozen_points,
                "reductions": {k: v.settings_dict() for k, v in self.reductions.items()},
                "figures": {"omega": list(self.omega), "step_time": self.step_time, "step_points": self.step_points},
                "synthesis": self.synthesis.to_dict(), "ros_loops": self.ros_loops.to_dict()}


def _resolve(base: Path, value, where: str) -> Path:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where}: expected a file path, got {value!r}")
    p = Path(value)
    p = p if p.is_absolute() else base / p
    if not p.is_file():
        raise ConfigError(f"{where}: file {p} does not exist")
    return p


def _synthesis_settings(sec, base: Path, where: str) -> SynthesisSettings:
    """Weights and options from the lpv-synthesise config named by ``config``, with ``evaluation`` overrides.

    The config's ``controllers`` and ``plant`` sections are not used: the demo designs on its own
    benchmark and reductions.
    """
    # The parsing of lpv-synthesise is reused (one definition of the options' YAML form).
    from ..core.control_design import weights_from_config
    from .synthesise import evaluation_options_from_config, load_config, synthesis_options_from_config

    if not isinstance(sec, dict) or set(sec) - {"config", "evaluation", "synthesis"}:
        raise ConfigError(f"{where}: expected a mapping with 'config' and optional 'evaluation', 'synthesis' overrides")
    path = _resolve(base, sec.get("config"), f"{where}.config")
    cfg = load_config(path)
    for key in ("evaluation", "synthesis"):
        over = sec.get(key) or {}
        if not isinstance(over, dict):
            raise ConfigError(f"{where}.{key}: expected a mapping of overrides")
        cfg[key] = {**(cfg.get(key) or {}), **over}
    try:
        weights = weights_from_config(cfg["weights"])
        return SynthesisSettings(source=str(path), weights=weights, synthesis=synthesis_options_from_config(cfg),
                                 evaluation=evaluation_options_from_config(cfg))
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    except (TypeError, ValueError, LPVError) as exc:
        raise ConfigError(f"{where}: {type(exc).__name__}: {exc}") from exc


def _ros_settings(sec, base: Path, where: str) -> RosLoopSettings:
    known = {"n_steps", "plant", "scheduling", "controllers", "timeout"}
    if not isinstance(sec, dict) or set(sec) - known:
        raise ConfigError(f"{where}: expected a mapping with keys among {sorted(known)}")
    n = sec.get("n_steps", 2000)
    if isinstance(n, bool) or not isinstance(n, int) or n < 10:
        raise ConfigError(f"{where}.n_steps: expected an integer >= 10, got {n!r}")
    timeout = sec.get("timeout", 120.0)
    if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not timeout > 0:
        raise ConfigError(f"{where}.timeout: expected a positive number of seconds, got {timeout!r}")
    ctrl = sec.get("controllers") or {k: f"{v[1]}.yaml" for k, v in CONTROLLERS.items()}
    if not isinstance(ctrl, dict) or set(ctrl) != set(CONTROLLERS):
        raise ConfigError(f"{where}.controllers: expected exactly the keys {list(CONTROLLERS)}")
    return RosLoopSettings(n_steps=n, plant_file=_resolve(base, sec.get("plant", "plant.yaml"), f"{where}.plant"),
                           scheduling_file=_resolve(base, sec.get("scheduling", "scheduling.yaml"), f"{where}.scheduling"),
                           controller_files={k: _resolve(base, v, f"{where}.controllers.{k}") for k, v in ctrl.items()},
                           timeout=float(timeout))


def load_demo_config(path: str | os.PathLike, *, variant: str) -> DemoConfig:
    """Read ``variant`` of a demo config; every problem raises :class:`ConfigError` naming the key."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"demo config not found: {path}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"demo config {path} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get(variant), dict):
        raise ConfigError(f"demo config {path}: missing section {variant!r}")
    sec = data[variant]
    unknown = set(sec) - _VARIANT_KEYS
    if unknown:
        raise ConfigError(f"{variant}: unknown keys {sorted(unknown)} (known: {sorted(_VARIANT_KEYS)})")
    try:
        bench = MassSpringDamperSpec(**(sec.get("benchmark") or {}))
    except (TypeError, LPVError) as exc:
        raise ConfigError(f"{variant}.benchmark: {exc}") from exc
    fp = sec.get("frozen_points", 41)
    if isinstance(fp, bool) or not isinstance(fp, int) or fp < 2:
        raise ConfigError(f"{variant}.frozen_points: expected an integer >= 2, got {fp!r}")
    reds = sec.get("reductions")
    if not isinstance(reds, dict) or set(reds) != set(REDUCTION_NAMES):
        raise ConfigError(f"{variant}.reductions: expected exactly the keys {list(REDUCTION_NAMES)}")
    reductions = {}
    for name in REDUCTION_NAMES:
        entry = reds[name]
        try:
            if isinstance(entry, str):
                p = Path(entry)
                reductions[name] = load_reduction_config(p if p.is_absolute() else path.parent / p)
            else:
                reductions[name] = reduction_config_from_mapping(entry, base_dir=path.parent)
        except ConfigError as exc:
            raise ConfigError(f"{variant}.reductions.{name}: {exc}") from exc
        if reductions[name].benchmark != bench:
            raise ConfigError(f"{variant}.reductions.{name}: its model must be the demo's benchmark {bench.to_dict()}")
    fig = sec.get("figures") or {}
    try:
        w = fig.get("omega", [1e-2, 1e1, 300])
        omega = (float(w[0]), float(w[1]), int(w[2]))
        step_time = float(fig.get("step_time", 60.0))
        step_points = int(fig.get("step_points", 601))
    except (TypeError, ValueError, IndexError, AttributeError) as exc:
        raise ConfigError(f"{variant}.figures: expected omega [lo, hi, n], step_time, step_points ({exc})") from exc
    if not (0 < omega[0] < omega[1] and omega[2] >= 2 and step_time > 0 and step_points >= 2):
        raise ConfigError(f"{variant}.figures: need 0 < omega lo < hi, n >= 2, step_time > 0, step_points >= 2")
    synthesis = _synthesis_settings(sec.get("synthesis"), path.parent, f"{variant}.synthesis")
    ros_loops = _ros_settings(sec.get("ros_loops") or {}, path.parent, f"{variant}.ros_loops")
    return DemoConfig(variant=variant, benchmark=bench, frozen_points=fp, reductions=reductions, omega=omega,
                      step_time=step_time, step_points=step_points, synthesis=synthesis, ros_loops=ros_loops)


# ---------------------------------------------------------------------- stages
def _say(msg: str) -> None:
    print(f"[demo] {msg}", file=sys.stderr, flush=True)


@dataclass
class _Stages:
    """Status, reason and wall time of every stage, in run order."""

    status: dict[str, dict] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)

    def run(self, name: str, fn, *args, **kwargs):
        """Run ``fn``; record ok/failed with the reason. Returns ``(ok, value)``."""
        _say(f"stage {name} ...")
        t0 = time.perf_counter()
        try:
            value = fn(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - every failure is reported in the report, not lost
            self.timings[name] = time.perf_counter() - t0
            reason = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
            self.status[name] = {"status": "failed", "reason": reason}
            if not isinstance(exc, LPVError):
                traceback.print_exc(file=sys.stderr)
            _say(f"stage {name}: failed: {reason}")
            return False, None
        self.timings[name] = time.perf_counter() - t0
        self.status[name] = {"status": "ok", "reason": ""}
        _say(f"stage {name}: ok ({self.timings[name]:.1f} s)")
        return True, value

    def skip(self, name: str, status: str, reason: str) -> None:
        self.status[name] = {"status": status, "reason": reason}
        self.timings[name] = 0.0
        _say(f"stage {name}: {status}: {reason}")


def _benchmark_stage(cfg: DemoConfig) -> dict:
    from ..core.analysis import certified_l2_bound, frozen_hinf_grid
    from ..core.benchmark import mass_spring_damper

    G = mass_spring_damper(cfg.benchmark)
    bound = certified_l2_bound(G)
    frozen = frozen_hinf_grid(G, points_per_parameter=cfg.frozen_points)
    return {"G": G, "certified_bound": bound.gamma, "frozen_max": frozen.max, "frozen_argmax": frozen.argmax.tolist(),
            "nx": G.nx, "blocks": [{"parameter": b.parameter, "size": b.size} for b in G.blocks],
            "bound_wall_time": bound.wall_time}


def _cached_ok(folder: Path, cfg: ReductionConfig) -> bool:
    """A cached folder is reused only if complete and made with exactly these settings."""
    try:
        data = json.loads((folder / "result.json").read_text())
    except (OSError, ValueError):
        return False
    return (isinstance(data, dict) and data.get("settings_sha256") == cfg.settings_hash()
            and (folder / "reduced_model.json").is_file())


def obtain_reduction(cfg: ReductionConfig, *, cache_dir: Path | None, scratch: Path, label: str) -> tuple[Path, bool]:
    """The lpv-reduce result folder for ``cfg``: from the cache when valid, else computed.

    Parameters
    ----------
    cfg : ReductionConfig
    cache_dir : Path or None
        Cache root (``<cache_dir>/<settings_hash>/``); ``None`` disables the cache.
    scratch : Path
        Where to write the result folder when the cache is disabled (must not exist).
    label : str
        Name used in progress lines.

    Returns
    -------
    (Path, bool)
        The result folder and whether it was reused from the cache.
    """
    from .reduce import run_reduction, write_reduction_folder

    target = scratch if cache_dir is None else cache_dir / cfg.settings_hash()
    if cache_dir is not None and _cached_ok(target, cfg):
        _say(f"  {label}: reusing cached result {target} (settings_sha256 matches)")
        return target, True
    if cache_dir is not None:
        _say(f"  {label}: no valid cache entry at {target}; reducing (about a minute at order 4)")

    def progress(rec):
        _say(f"  {label}: stage {rec.stage} it {rec.iteration} bound {rec.gamma:.6g} t {rec.elapsed:.1f}s")

    result = run_reduction(cfg, progress=progress)
    write_reduction_folder(target, cfg, result, overwrite=True)
    return target, False


def _load_reduction(folder: Path) -> dict:
    from ..core.document import load_system

    data = json.loads((folder / "result.json").read_text())
    return {"model": load_system(folder / "reduced_model.json").system, "summary": data["summary"],
            "settings_sha256": data["settings_sha256"]}


def _reductions_stage(cfg: DemoConfig, *, cache_dir: Path | None, scratch: Path, report_dir: Path) -> dict:
    out = {}
    for name in REDUCTION_NAMES:
        folder, reused = obtain_reduction(cfg.reductions[name], cache_dir=cache_dir, scratch=scratch / name, label=name)
        info = _load_reduction(folder)
        shutil.copytree(folder, report_dir / "reductions" / name)
        info["cached"] = reused
        out[name] = info
    return out


def _figures_stage(cfg: DemoConfig, G, reductions: dict, report_dir: Path) -> list[str]:
    """The paper's Figs. 3-5 from the models, and each reduction's error sigma plot (copied)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..core.analysis import frozen_sigma, frozen_step
    from ..core.lft import difference

    p = G.parameters[0]
    grid = np.array([[p.denormalise(d)] * G.n_parameters for d in (-1.0, 0.0, 1.0)])
    w = np.logspace(np.log10(cfg.omega[0]), np.log10(cfg.omega[1]), cfg.omega[2])
    models = [("G", G, "k"), ("G_red", reductions["unstructured"]["model"], "C3"),
              ("G_red-modal", reductions["modal"]["model"], "C2")]
    files = []

    def sigma_plot(fname, title, systems):
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for label, sysm, color in systems:
            s = frozen_sigma(sysm, grid, w)
            for i in range(len(grid)):
                ax.loglog(w, s[i, :, 0], color=color, lw=1.0, alpha=0.5 + 0.25 * i, label=label if i == 0 else None)
        ax.set_xlabel("frequency (rad/s)")
        ax.set_ylabel("max singular value")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(report_dir / fname, dpi=120)
        plt.close(fig)
        files.append(fname)

    rho_txt = ", ".join(f"{r[0]:g}" for r in grid)
    sigma_plot("fig3_sigma_open_loop.png", f"Fig. 3: sigma plots of G, G_red, G_red-modal (rho = {rho_txt})", models)
    sigma_plot("fig4_sigma_error.png", f"Fig. 4: sigma plots of the error systems (rho = {rho_txt})",
               [("G - G_red", difference(G, reductions["unstructured"]["model"]), "C3"),
                ("G - G_red-modal", difference(G, reductions["modal"]["model"]), "C2")])
    t = np.linspace(0.0, cfg.step_time, cfg.step_points)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for label, sysm, color in models:
        y = frozen_step(sysm, grid, t)
        for i in range(len(grid)):
            ax.plot(t, y[i, 0, 0], color=color, lw=1.0, alpha=0.5 + 0.25 * i, label=label if i == 0 else None)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("y")
    ax.set_title(f"Fig. 5: frozen step responses (rho = {rho_txt})", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(report_dir / "fig5_step.png", dpi=120)
    plt.close(fig)
    files.append("fig5_step.png")
    for name in REDUCTION_NAMES:
        src = report_dir / "reductions" / name / "error_sigma.png"
        if src.is_file():
            fname = f"error_sigma_{name}.png"
            shutil.copyfile(src, report_dir / fname)
            files.append(fname)
    return files


def controller_cache_key(design_model_text: str, settings: SynthesisSettings) -> tuple[str, str]:
    """The canonical JSON of what determines a controller, and its sha256 (the cache key).

    The design model enters as its document text, the weights and synthesis options as their
    dictionaries; the evaluation options do not change the controller and are not part of it.
    """
    canon = json.dumps({"format": CONTROLLER_CACHE_FORMAT, "version": 1, "design_model_document": design_model_text,
                        "weights": settings.weights.to_dict(), "synthesis": settings.synthesis.to_dict()},
                       sort_keys=True, separators=(",", ":"), default=float)
    return canon, hashlib.sha256(canon.encode("utf-8")).hexdigest()


def _synthesis_code_hash() -> str:
    from ..core.control_design import lpv_synthesis

    return hashlib.sha256(Path(lpv_synthesis.__file__).read_bytes()).hexdigest()


def _cached_failure(entry: Path, canon: str) -> str | None:
    """The error text of a cached failed synthesis with the same key and synthesis code, else None."""
    try:
        if (entry / "key.json").read_text(encoding="utf-8") != canon:
            return None
        data = json.loads((entry / "failure.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict) or data.get("synthesis_code_sha256") != _synthesis_code_hash():
        return None
    return str(data.get("error", "synthesis failed"))


def obtain_controller(name: str, design_model_text: str, *, design_model: str, settings: SynthesisSettings,
                      cache_dir: Path | None) -> tuple[Any, dict, bool]:
    """The controller document designed on ``design_model_text``: from the cache on an exact key match, else synthesised.

    Parameters
    ----------
    name : str
        Controller name (``K``, ``K_red``, ``K_red_modal``), used in the document and progress lines.
    design_model_text : str
        The design model's document text (JSON); its exact text is part of the cache key.
    design_model : str
        ``full``, ``reduced`` or ``modal`` (recorded in the provenance; the reduction node checks it).
    settings : SynthesisSettings
    cache_dir : Path or None
        Cache root; the entry is ``<cache_dir>/controllers/<sha256>/``. ``None`` disables the cache.

    Returns
    -------
    (SystemDocument, dict, bool, BoundCertificate or None)
        The controller document, the synthesis summary (``SynthesisResult.to_dict()`` plus
        ``synthesis_time``), whether it came from the cache, and the synthesis's certificate of
        its closed loop on the design model (stored beside a cached controller; ``None`` if lost).
    """
    from ..core.control_design import mixed_sensitivity_plant, synthesise_lpv
    from ..core.document import dumps_system, loads_system

    canon, key = controller_cache_key(design_model_text, settings)
    entry = None if cache_dir is None else cache_dir / "controllers" / key
    if entry is not None:
        try:
            if (entry / "key.json").read_text(encoding="utf-8") == canon:
                doc = loads_system((entry / "controller.json").read_text(encoding="utf-8"))
                if doc.kind == "controller" and doc.provenance.get("cache_key") == key:
                    _say(f"  {name}: reusing cached controller {entry} (key matches)")
                    return doc, doc.provenance["synthesis"], True, _load_certificate(entry / "certificate.npz")
        except (OSError, LPVError, KeyError):
            pass  # missing or damaged entry: synthesise again and replace it
        failure = _cached_failure(entry, canon)
        if failure is not None:
            _say(f"  {name}: the same synthesis failed before with this code (cached failure at {entry})")
            raise SolverError(f"{failure} (cached failure: same key and synthesis code; delete {entry} to retry)")
        _say(f"  {name}: no valid cached controller at {entry}; synthesising")
    model = loads_system(design_model_text).system
    _say(f"  {name}: synthesising on a design model of order {model.nx} "
         f"({'about 1-3 minutes' if model.nx > 8 else 'seconds'})")
    t0 = time.perf_counter()
    try:
        res = synthesise_lpv(mixed_sensitivity_plant(model, settings.weights), n_meas=1, n_ctrl=1, options=settings.synthesis)
    except LPVError as exc:
        if entry is not None:
            # A failure is as deterministic as a success: remember it under the same exact key and
            # the hash of the synthesis code, so an improved synthesis is tried again.
            with atomic_result_folder(entry, overwrite=True) as tmp:
                atomic_write_text(tmp / "key.json", canon)
                atomic_write_text(tmp / "failure.json", json.dumps(
                    {"error": f"{type(exc).__name__}: {exc}", "synthesis_code_sha256": _synthesis_code_hash()}))
        raise
    info = {**res.to_dict(), "synthesis_time": time.perf_counter() - t0}
    _say(f"  {name}: gamma_opt {res.gamma_opt:.4g}, certified bound on the design model {res.bound.gamma:.4g} "
         f"({info['synthesis_time']:.1f} s)")
    prov = {"tool": "lpv-demo", "design_model": design_model, "cache_key": key, "synthesis": info,
            "weights": settings.weights.to_dict(), "bounds": {"certified_bound_design_model": res.bound.gamma}}
    text = dumps_system(res.controller, kind="controller", name=name, provenance=prov, indent=1) + "\n"
    doc = loads_system(text)
    if entry is not None:
        import numpy as np

        from ..core.analysis import certificate_arrays

        with atomic_result_folder(entry, overwrite=True) as tmp:
            atomic_write_text(tmp / "key.json", canon)
            atomic_write_text(tmp / "controller.json", text)
            np.savez(tmp / "certificate.npz", **certificate_arrays(res.bound.certificate))
    return doc, info, False, res.bound.certificate


def _load_certificate(path: Path):
    """The synthesis certificate stored with a cached controller, or None if absent or unreadable.

    Only a hint: the evaluation verifies it in numpy and solves the SDP if it does not verify.
    """
    import numpy as np

    from ..core.analysis import certificate_from_arrays

    try:
        with np.load(path, allow_pickle=False) as arrays:
            return certificate_from_arrays(arrays)
    except (OSError, ValueError, LPVError):
        return None


def _synthesis_stage(cfg: DemoConfig, G, reductions: dict, *, cache_dir: Path | None, report_dir: Path) -> dict:
    """K, K_red, K_red_modal designed (or reused), evaluated with the full G; Figs. 6-8 and the metrics table."""
    from ..core.control_design import evaluate_controller
    from ..core.document import dumps_system, save_system
    from .synthesise import compare_controllers, markdown_page, write_figures

    settings = cfg.synthesis
    out_dir = report_dir / "synthesis"
    for sub in ("controllers", "figures"):
        (out_dir / sub).mkdir(parents=True)
    g_text = dumps_system(G, kind="plant", name="G (full benchmark)",
                          provenance={"benchmark": cfg.benchmark.to_dict()}, indent=1) + "\n"
    atomic_write_text(report_dir / "G.json", g_text)
    design_texts = {"K": g_text}
    for cname, (red, _) in CONTROLLERS.items():
        if red is not None:
            design_texts[cname] = (report_dir / "reductions" / red / "reduced_model.json").read_text(encoding="utf-8")
    docs, rows, evals, models, timings, failures = {}, {}, {}, {}, {}, {}
    for i, (cname, (red, dm)) in enumerate(CONTROLLERS.items(), start=1):
        _say(f"  [{i}/3] {cname} (design model {'G' if red is None else 'G_red ' + red})")
        t0 = time.perf_counter()
        try:
            doc, info, cached, certificate = obtain_controller(cname, design_texts[cname], design_model=dm,
                                                               settings=settings, cache_dir=cache_dir)
            t_syn = time.perf_counter() - t0
            model = G if red is None else reductions[red]["model"]
            _say(f"  [{i}/3] {cname}: evaluating with the full G")
            t1 = time.perf_counter()
            # K's design model is G itself: the synthesis's certificate of F_l(P_G, K) is verified in
            # numpy instead of solving that SDP (the most expensive step of the evaluation) again.
            ev = evaluate_controller(G, doc.system, weights=settings.weights, options=settings.evaluation,
                                     certificate=certificate if red is None else None)
        except LPVError as exc:
            # One controller that cannot be designed (e.g. the SDP solver gives up) does not hide the
            # others: it is reported with its reason, the remaining ones go on to the ROS loops.
            failures[cname] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
            timings[cname] = {"synthesis_or_cache": time.perf_counter() - t0, "evaluation": 0.0}
            _say(f"  [{i}/3] {cname}: FAILED: {failures[cname]}")
            continue
        timings[cname] = {"synthesis_or_cache": t_syn, "evaluation": time.perf_counter() - t1}
        save_system(out_dir / "controllers" / f"{cname}.json", doc.system, kind="controller", name=cname,
                    provenance={**doc.provenance, "evaluation_full_G": ev.to_dict()})
        row = {"design_order": model.nx, "design_blocks": sum(b.size for b in model.blocks),
               "controller_order": doc.system.nx, "gamma_opt": info["gamma_opt"], "gamma_design": info["gamma_design"],
               "certified_bound_design": info["certified_bound"]["gamma"], "synthesis_time": info["synthesis_time"],
               "cached": cached}
        row.update(ev.summary())
        _say(f"  [{i}/3] {cname}: stable on grid {row['stable_on_grid']}, certified bound with full G "
             f"{_fmt(row['certified_bound_full_G'])}, rise {row['rise_time_mean']:.3g} s, "
             f"settling {row['settling_time_mean']:.3g} s ({sum(timings[cname].values()):.1f} s)")
        docs[cname], rows[cname], evals[cname], models[cname] = doc, row, ev, model
    if not rows:
        raise failures_error(failures)
    comparison = compare_controllers(rows)
    figs = write_figures(out_dir, G, models, evals, settings.evaluation)
    atomic_write_text(out_dir / "README.md", markdown_page(rows, comparison, figs, "lpv-demo", {"benchmark": cfg.benchmark.to_dict()}))
    write_json(out_dir / "metrics.json", _json_ready({"controllers": rows, "comparison": comparison, "settings": settings.to_dict(),
                                         "timings": timings}))
    files = []
    for fname in ("fig6_closed_loop_sigma.png", "fig7_closed_loop_step.png", "fig8_controller_sigma.png"):
        shutil.copyfile(out_dir / "figures" / fname, report_dir / fname)
        files.append(fname)
    return {"docs": docs, "rows": rows, "comparison": comparison, "figures": files, "timings": timings,
            "failures": failures, "controller_files": {c: out_dir / "controllers" / f"{c}.json" for c in docs}}


def failures_error(failures: dict) -> LPVError:
    """The error of a synthesis stage in which no controller could be designed."""
    return LPVError("no controller could be designed: " + "; ".join(f"{c}: {r}" for c, r in failures.items()))


class RosLoopError(LPVError, RuntimeError):
    """A node of the ROS closed loop did not start, did not finish in time, or exited with an error."""


_DOMAIN_LOCK_DIR = Path(tempfile.gettempdir()) / "lpv_reduction_ros-ros-domains"


def _lease_domain_id() -> tuple[int, int]:
    """An exclusively held ROS_DOMAIN_ID in 1..100 and its lock fd.

    The same per-id lock files as test/rosproc.py, so a demo run beside the ROS tests never shares
    their domain.
    """
    import fcntl

    _DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
    base = os.getpid() * 11
    for offset in range(100):
        domain_id = 1 + (base + offset) % 100
        fd = os.open(_DOMAIN_LOCK_DIR / f"{domain_id}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        return domain_id, fd
    raise RosLoopError("all ROS domain ids 1..100 are in use on this machine")


class _Node:
    """One node as a child process (``python -m lpv_reduction_ros.nodes.<module>``), output to a log file."""

    def __init__(self, module: str, ros_args: list[str], *, env: dict, log_path: Path) -> None:
        self.module = module
        self.log_path = log_path
        self._log = open(log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen([sys.executable, "-m", f"lpv_reduction_ros.nodes.{module}", "--ros-args", *ros_args],
                                     env=env, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def output(self) -> str:
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    def _tail(self) -> str:
        return " | ".join(self.output().strip().splitlines()[-5:])

    def wait_for(self, needle: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if needle in self.output():
                return
            if self.proc.poll() is not None:
                raise RosLoopError(f"{self.module} exited with {self.proc.returncode} before logging {needle!r}: {self._tail()}")
            time.sleep(0.05)
        raise RosLoopError(f"{self.module} did not log {needle!r} within {timeout:g} s: {self._tail()}")

    def wait_exit(self, timeout: float) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise RosLoopError(f"{self.module} did not finish within {timeout:g} s: {self._tail()}") from None

    def stop(self, timeout: float = 15.0) -> int:
        """SIGINT (the nodes exit 0 on it), then SIGKILL after ``timeout``; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        self._log.close()
        return self.proc.returncode


def _node_params(path: Path, node: str) -> dict:
    data = yaml.safe_load(path.read_text()) or {}
    try:
        return dict(data[node]["ros__parameters"])
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"{path}: no {node}.ros__parameters section") from exc


def _run_ros_loop(cname: str, *, settings: RosLoopSettings, controller_file: Path, design_model_file: Path,
                  model_file: Path, bag: Path, env: dict, log_dir: Path) -> dict:
    """One lockstep loop: reduction node publishes the controller, the full plant runs n_steps; one bag."""
    log_dir.mkdir(parents=True)
    model = ["-p", f"model_file:={model_file}"]
    cfile = str(settings.controller_files[cname])
    nodes: list[_Node] = []

    def start(module, *args):
        node = _Node(module, list(args), env=env, log_path=log_dir / f"{module}.log")
        nodes.append(node)
        return node

    t0 = time.perf_counter()
    codes = {}
    try:
        # The recorder first, so its subscriptions exist before any loop message is published.
        rec = start("recorder_node", "-p", f"output:={bag}", "-p", "status_period:=0.0")
        red = start("reduction_node", "--params-file", cfile, *model, "-p", f"controller_file:={controller_file}",
                    "-p", f"design_model_file:={design_model_file}")
        sched = start("scheduling_node", "--params-file", str(settings.scheduling_file), *model)
        ctrl = start("controller_node", "--params-file", cfile)
        rec.wait_for("recording", settings.timeout)
        red.wait_for("published controller", settings.timeout)
        ctrl.wait_for("controller accepted", settings.timeout)
        t_loop = time.perf_counter()
        # Sample 0 only once the controller AND the recorder are matched on the measurement topic:
        # "recording" means the recorder's subscriptions exist, not that DDS has matched them with
        # the plant's publishers (a recorder matched late lost the first 150 samples once).
        plant = start("plant_node", "--params-file", str(settings.plant_file), *model, "-p", f"n_steps:={settings.n_steps}",
                      "-p", "wait_for_subscribers:=2")
        code = plant.wait_exit(settings.timeout)
        loop_time = time.perf_counter() - t_loop
        if code != 0:
            raise RosLoopError(f"plant_node exited with {code}: {plant._tail()}")
        summary = [ln for ln in plant.output().splitlines() if "summary:" in ln]
    finally:
        # The recorder last: it drains its queue and closes the bag on SIGINT.
        for node in sorted(nodes, key=lambda n: n.module == "recorder_node"):
            codes[node.module] = node.stop()
    bad = {m: c for m, c in codes.items() if c != 0}
    if bad:
        tails = "; ".join(f"{n.module}: {n._tail()}" for n in nodes if n.module in bad)
        raise RosLoopError(f"{cname}: nodes exited with non-zero codes {bad} (a negative code is the signal that "
                           f"ended it; SIGKILL follows 15 s after an unanswered SIGINT); logs in {log_dir}: {tails}")
    return {"bag": str(bag), "wall_time": time.perf_counter() - t0, "loop_wall_time": loop_time,
            "steps_per_second": settings.n_steps / loop_time, "plant_summary": summary[-1].split("summary:", 1)[1].strip()
            if summary else "", "exit_codes": codes}


def _offline_loop(G, K, settings: RosLoopSettings, cname: str):
    """The offline sampled-data simulation of the same loop (profiles from the scheduling file)."""
    from ..core.scheduling import profile_from_spec, profile_spec_from_mapping, scheduling_from_spec
    from ..core.simulation import simulate_sampled_loop

    sp = _node_params(settings.scheduling_file, "scheduling_node")
    pp = _node_params(settings.plant_file, "plant_node")
    cp = _node_params(settings.controller_files[cname], "controller_node")
    rho = scheduling_from_spec(G.parameters, profile_spec_from_mapping(sp.get("rho", {}), where="rho"))
    ref = profile_from_spec(profile_spec_from_mapping(sp.get("reference", {}), where="reference"))
    limits = (float(cp["u_min"]), float(cp["u_max"])) if cp.get("saturate") else None
    return simulate_sampled_loop(G, K, sample_time=float(pp.get("sample_time", 0.01)), n_steps=settings.n_steps,
                                 scheduling=rho, reference=ref, u_limits=limits)


def _ros_stage(cfg: DemoConfig, G, synthesis: dict, *, report_dir: Path) -> dict:
    """The three lockstep loops over DDS with the full plant node, their bags, and the comparisons."""
    from ..core.bags import load_loop_run
    from ..core.metrics import run_difference
    from .compare_bags import compare_runs, write_results

    settings = cfg.ros_loops
    ts = {float(_node_params(f, n).get("sample_time", 0.01)) for f, n in
          [(settings.plant_file, "plant_node"), (settings.scheduling_file, "scheduling_node")]
          + [(f, "controller_node") for f in settings.controller_files.values()]}
    if len(ts) != 1:
        raise ConfigError(f"ros_loops: the parameter files disagree on sample_time ({sorted(ts)})")
    log_root = report_dir / "ros_logs"
    (report_dir / "bags").mkdir()
    domain_id, lock_fd = _lease_domain_id()
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "ROS_LOG_DIR": str(log_root), "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[2]), os.environ.get("PYTHONPATH", "")])}
    loops, runs, offline = {}, [], {}
    try:
        for i, cname in enumerate(synthesis["docs"], start=1):
            _say(f"  [{i}/{len(synthesis['docs'])}] {cname}: lockstep loop over ROS, {settings.n_steps} steps (ROS_DOMAIN_ID {domain_id})")
            bag = report_dir / "bags" / cname
            # DDS discovery between five fresh processes is not guaranteed to have matched every
            # recorder subscription when the plant starts (seen in CI: a bag without /lpv/control).
            # The loop is deterministic, so an incomplete recording is detected and recorded again.
            problems = []
            for attempt in range(1, 4):
                if bag.exists():
                    shutil.rmtree(bag)
                try:
                    loops[cname] = _run_ros_loop(
                        cname, settings=settings, controller_file=synthesis["controller_files"][cname],
                        design_model_file=report_dir / ("G.json" if cname == "K" else
                                                        f"reductions/{CONTROLLERS[cname][0]}/reduced_model.json"),
                        model_file=report_dir / "G.json", bag=bag, env=env,
                        log_dir=log_root / (cname if attempt == 1 else f"{cname}-attempt{attempt}"))
                except RosLoopError as exc:
                    # A loop whose processes did not all start or stop cleanly (seen once in about
                    # ten demo runs: a node needed SIGKILL after SIGINT) is run again like an
                    # incomplete recording; the reason stays in the report.
                    problems.append(f"attempt {attempt}: {exc}")
                    _say(f"  [{i}/{len(synthesis['docs'])}] {cname}: {exc}; running the loop again")
                    continue
                try:
                    run = load_loop_run(bag, label=cname)
                    if run.t.size == settings.n_steps:
                        break
                    problems.append(f"attempt {attempt}: {run.t.size} of {settings.n_steps} samples recorded")
                except BagError as exc:
                    problems.append(f"attempt {attempt}: {exc}")
                _say(f"  [{i}/{len(synthesis['docs'])}] {cname}: incomplete recording ({problems[-1]}); recording again")
            else:
                raise RosLoopError(f"{cname}: no complete recording in 3 attempts: " + "; ".join(problems))
            loops[cname]["recording_attempts"] = attempt
            loops[cname]["incomplete_recordings"] = problems
            runs.append((run, "bag"))
            sim = _offline_loop(G, synthesis["docs"][cname].system, settings, cname)
            d = run_difference(sim.t, sim.y[:, 0], sim.u[:, 0], run.t, run.y, run.u)
            offline[cname] = {"n_bag": int(run.t.size), "n_offline": int(sim.t.size), **d.to_dict(),
                              "max_abs_y_offline": float(np.max(np.abs(sim.y))),
                              "max_abs_u_offline": float(np.max(np.abs(sim.u)))}
            _say(f"  [{i}/{len(synthesis['docs'])}] {cname}: {run.t.size} samples in the bag, {loops[cname]['steps_per_second']:.0f} steps/s; "
                 f"vs offline max |dy| {d.max_y:.3g}, max |du| {d.max_u:.3g}")
    finally:
        os.close(lock_fd)
    comparison = compare_runs(runs)
    write_results(comparison, report_dir / "bag_comparison")
    files = []
    for src, dst in (("y.png", "bag_overlay_y.png"), ("u.png", "bag_overlay_u.png")):
        if (report_dir / "bag_comparison" / src).is_file():
            shutil.copyfile(report_dir / "bag_comparison" / src, report_dir / dst)
            files.append(dst)
    return {"loops": loops, "comparison": comparison.to_dict(), "offline": offline, "figures": files,
            "domain_id": domain_id}


# ---------------------------------------------------------------------- report
def _json_ready(obj):
    """``obj`` with non-finite floats as the strings "nan", "inf", "-inf" (strict JSON has no such numbers;
    they occur in option dictionaries, e.g. ``gamma_max = inf`` or an unset profile bound)."""
    if isinstance(obj, dict):
        return {k: _json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_ready(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    return obj


def _fmt(v, digits: int = 6) -> str:
    return "n/a" if v is None else f"{v:.{digits}g}"


def _bound_table(bench: dict | None, reductions: dict | None) -> list[dict]:
    rows = []
    if bench is not None:
        rows.append({"system": "G", "certified_bound": bench["certified_bound"], "frozen_lower_bound": bench["frozen_max"],
                     "paper_table_I": None, "consistent": bench["certified_bound"] >= bench["frozen_max"]})
    for name in REDUCTION_NAMES:
        if reductions and name in reductions:
            s = reductions[name]["summary"]
            label = "G - G_red" if name == "unstructured" else "G - G_red-modal"
            rows.append({"system": label, "reduction": name, "order": s["order"], "structure": s["structure"],
                         "certified_bound": s["certified_bound"], "frozen_lower_bound": s["frozen_lower_bound"],
                         "baseline_bound": s["baseline_bound"], "paper_table_I": PAPER_TABLE_I[name],
                         "consistent": s["certified_bound"] >= s["frozen_lower_bound"],
                         "cached": reductions[name]["cached"]})
    return rows


_METRIC_ROWS = ("design_order", "controller_order", "gamma_opt", "certified_bound_design", "certified_bound_full_G",
                "stable_on_grid", "steady_state_error_max", "rise_time_mean", "settling_time_mean",
                "overshoot_percent_max", "iae_mean", "peak_control_max", "synthesis_time", "cached")


def _cell(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return "n/a" if v is None else str(v)


def _synthesis_md(syn: dict) -> list[str]:
    rows, comp = syn["rows"], syn["comparison"]
    lines = ["", "## Controllers K, K_red, K_red_modal with the full G (paper Section IV-B)", "",
             "Designed on G, G_red (unstructured) and G_red-modal; every number is of the closed loop with the full G. "
             "Step metrics at frozen rho are averaged (rise, settling, IAE) or maximised (overshoot, control) over "
             "the plot grid. `cached`: controller reused from the cache (exact key match).", "",
             "| metric | " + " | ".join(rows) + " |", "|---|" + "---|" * len(rows)]
    for k in _METRIC_ROWS:
        lines.append(f"| {k} | " + " | ".join(_cell(r.get(k)) for r in rows.values()) + " |")
    for c, reason in syn.get("failures", {}).items():
        lines += ["", f"**{c} could not be designed**: {reason}"]
    lines += ["", "### The paper's qualitative check", ""]
    if "K_vs_K_red" not in comp:
        lines.append("- K vs K_red: not available (both controllers are needed).")
    if "K_vs_K_red" in comp:
        c = comp["K_vs_K_red"]
        lines.append(f"- K vs K_red: rise time differs by {100 * c['rise_time_rel_diff']:.2f} %, settling time by "
                     f"{100 * c['settling_time_rel_diff']:.2f} %: "
                     + ("**match within 10 %** (as in the paper)." if c["match_within_10_percent"]
                        else "**NOT within 10 %** (the paper reports matching transients)."))
    if "K_vs_K_red_modal" in comp:
        c = comp["K_vs_K_red_modal"]
        lines.append(f"- K_red_modal vs K (as measured): rise time {100 * c['rise_time_rel_diff']:+.2f} %, settling time "
                     f"{100 * c['settling_time_rel_diff']:+.2f} %, overshoot {c['overshoot_diff_percent_points']:+.2f} points.")
    lines += ["", "Wall time per controller: " + ", ".join(
        f"{c} {t['synthesis_or_cache']:.1f} s design "
        f"({'failed' if c not in rows else 'cached' if rows[c]['cached'] else 'synthesised'}) + "
        f"{t['evaluation']:.1f} s evaluation" for c, t in syn["timings"].items()) + ".",
              "", "Controller documents, metrics.json and all synthesis figures: `synthesis/`."]
    return lines


def _ros_md(ros: dict) -> list[str]:
    cmp_ = ros["comparison"]
    lines = ["", "## Closed loops over ROS topics (lockstep, full plant node)", "",
             f"One bag per controller in `bags/` (MCAP, recorder_node), ROS_DOMAIN_ID {ros['domain_id']}; "
             "node logs in `ros_logs/`; comparison folder `bag_comparison/` (lpv-compare-bags).", "",
             "| run | samples | rise time (s) | settling time (s) | overshoot (%) | steady-state error | IAE | peak control | loop steps/s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in cmp_["runs"]:
        m = r["metrics"]
        lines.append(f"| {r['label']} | {r['n_samples']} | {_cell(m.get('rise_time'))} | {_cell(m.get('settling_time'))} | "
                     f"{_cell(m.get('overshoot_percent'))} | {_cell(m.get('steady_state_error'))} | {_cell(m.get('iae'))} | "
                     f"{_cell(m.get('peak_control'))} | {ros['loops'][r['label']]['steps_per_second']:.0f} |")
    lines += ["", "Differences between runs (b - a, on common stamps):", "",
              "| a | b | common samples | RMS y | max y | RMS u | max u |", "|---|---|---|---|---|---|---|"]
    for d in cmp_["differences"]:
        lines.append(f"| {d['a']} | {d['b']} | {d['n_common']} | {_cell(d['rms_y'])} | {_cell(d['max_y'])} | "
                     f"{_cell(d['rms_u'])} | {_cell(d['max_u'])} |")
    lines += ["", "Wall time per loop (all five nodes started, run, stopped): " + ", ".join(
        f"{c} {lp['wall_time']:.1f} s" for c, lp in ros["loops"].items()) + "; loop steps/s counts from the plant "
        "node's start to its exit (process start-up included).", "",
              "ROS bag vs the offline sampled-data simulation of the same loop (`simulate_sampled_loop`):", "",
              "| controller | bag samples | offline samples | common | max abs y difference | max abs u difference | max abs y | max abs u |",
              "|---|---|---|---|---|---|---|---|"]
    for c, o in ros["offline"].items():
        lines.append(f"| {c} | {o['n_bag']} | {o['n_offline']} | {o['n_common']} | {o['max_y']:.3e} | {o['max_u']:.3e} | "
                     f"{o['max_abs_y_offline']:.4g} | {o['max_abs_u_offline']:.4g} |")
    return lines


def _report_md(cfg: DemoConfig, stages: _Stages, table: list[dict], figures: list[str], total: float,
               synthesis: dict | None = None, ros: dict | None = None) -> str:
    b = cfg.benchmark
    lines = ["# lpv-demo report", "",
             f"Variant: `{cfg.variant}`" + (" (smaller CI variant: the numbers are not the paper's)" if cfg.variant != "default" else ""),
             f"Benchmark: N = {b.n_masses} masses, n_rho = {b.n_rho}, coupling `{b.coupling}`, rho in [{b.rho_lo:g}, {b.rho_hi:g}].",
             f"Total wall time: {total:.1f} s.", "", "## Stages", "", "| stage | status | time (s) | reason |", "|---|---|---|---|"]
    for name, st in stages.status.items():
        lines.append(f"| {name} | {st['status']} | {stages.timings.get(name, 0.0):.1f} | {st['reason']} |")
    lines += ["", "## Certified bounds (beside the paper's Table I)", "",
              "Certified induced-L2 bound (arbitrarily fast rho) and the frozen-parameter H-infinity maximum on the rho grid "
              "(a lower bound); the paper's Table I column is the published reference for the N = 10, order-4 case.", "",
              "| system | order | structure | certified bound | frozen lower bound | balanced-truncation bound | paper Table I | bound >= lower bound | cached |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in table:
        lines.append(f"| {r['system']} | {r.get('order', '')} | {r.get('structure', '')} | {_fmt(r['certified_bound'])} | "
                     f"{_fmt(r['frozen_lower_bound'])} | {_fmt(r.get('baseline_bound'))} | {_fmt(r['paper_table_I'], 5)} | "
                     f"{'yes' if r['consistent'] else 'NO'} | {'yes' if r.get('cached') else ('no' if 'cached' in r else '')} |")
    if synthesis is not None:
        lines += _synthesis_md(synthesis)
    if ros is not None:
        lines += _ros_md(ros)
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{f}]({f})" for f in figures]
    lines += ["", "Files: `summary.json` (all numbers), `timings.json` (every stage), `reductions/<name>/` (lpv-reduce result "
              "folders), `synthesis/` (controllers, metrics, Figs. 3-8), `bags/`, `bag_comparison/`, `ros_logs/`.", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------- CLI
def _parser() -> ArgumentParser:
    ap = ArgumentParser(prog="lpv-demo", description="Reproduce the paper's experiment end to end and write a report folder.")
    ap.add_argument("--config", default=str(DEFAULT_CONFIG), help="demo config YAML (default: config/demo.yaml)")
    ap.add_argument("--quick", action="store_true",
                    help="the smaller CI variant of the config (N = 4, order 2, few iterations; not the paper's numbers)")
    ap.add_argument("--out", default=None, help=f"report folder (default {DEFAULT_OUT}, replaced on each run)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out folder (once the new one is complete)")
    ap.add_argument("--cache-dir", default=str(DEFAULT_CACHE), help=f"cache root of reductions and controllers/ (default {DEFAULT_CACHE})")
    ap.add_argument("--no-cache", action="store_true", help="always reduce and synthesise, neither read nor write the cache")
    return ap


def _main(argv=None) -> int:
    args = _parser().parse_args(argv)
    cfg = load_demo_config(args.config, variant="quick" if args.quick else "default")
    out = Path(args.out) if args.out is not None else DEFAULT_OUT
    overwrite = args.overwrite or args.out is None
    if out.exists() and not overwrite:
        raise ConfigError(f"output folder {out} already exists (choose another, or pass --overwrite)")
    cache_dir = None if args.no_cache else Path(args.cache_dir).expanduser()
    t_start = time.perf_counter()
    stages = _Stages()
    failed = False
    figures: list[str] = []
    with atomic_result_folder(out, overwrite=overwrite) as tmp, tempfile.TemporaryDirectory(prefix="lpv-demo-") as scratch:
        ok, bench = stages.run("benchmark", _benchmark_stage, cfg)
        failed |= not ok
        if ok:
            _say(f"  G: nx {bench['nx']}, certified bound {bench['certified_bound']:.6g}, frozen max {bench['frozen_max']:.6g}")
        ok, reductions = stages.run("reductions", _reductions_stage, cfg, cache_dir=cache_dir, scratch=Path(scratch),
                                    report_dir=tmp)
        failed |= not ok
        if ok:
            for name, r in reductions.items():
                s = r["summary"]
                _say(f"  {name}: certified bound {s['certified_bound']:.6g}, frozen lower bound {s['frozen_lower_bound']:.6g}"
                     f"{' (cached)' if r['cached'] else ''}")
        if bench is not None and reductions is not None:
            ok, figs = stages.run("figures", _figures_stage, cfg, bench["G"], reductions, tmp)
            figures = figs if ok else []
        else:
            stages.skip("figures", "not run", "needs the benchmark and both reductions (failed above)")
        synthesis = None
        if bench is None or reductions is None:
            stages.skip("controller synthesis", "not run", "needs the benchmark and both reductions (failed above)")
        else:
            ok, synthesis = stages.run("controller synthesis", _synthesis_stage, cfg, bench["G"], reductions,
                                       cache_dir=cache_dir, report_dir=tmp)
            if ok:
                figures += synthesis["figures"]
                if synthesis["failures"]:
                    stages.status["controller synthesis"] = {
                        "status": "partial", "reason": "; ".join(f"{c} failed: {r}" for c, r in synthesis["failures"].items())}
        ros = None
        if synthesis is None:
            stages.skip("ros closed loops", "not run",
                        "needs the three controllers K, K_red, K_red_modal of stage 'controller synthesis' (failed above)")
        else:
            ok, ros = stages.run("ros closed loops", _ros_stage, cfg, bench["G"], synthesis, report_dir=tmp)
            if ok:
                figures += ros["figures"]
                if synthesis["failures"]:
                    stages.status["ros closed loops"] = {
                        "status": "partial", "reason": f"run for {list(synthesis['docs'])} only (the other controllers "
                                                       "failed in stage 'controller synthesis')"}
        total = time.perf_counter() - t_start
        table = _bound_table(bench, reductions)
        summary = {"variant": cfg.variant, "config": cfg.to_dict(), "paper_table_I": PAPER_TABLE_I,
                   "stages": stages.status, "bound_table": table,
                   "benchmark": None if bench is None else {k: v for k, v in bench.items() if k != "G"},
                   "reductions": None if reductions is None else {
                       n: {"summary": r["summary"], "settings_sha256": r["settings_sha256"], "cached": r["cached"]}
                       for n, r in reductions.items()},
                   "synthesis": None if synthesis is None else {
                       "controllers": synthesis["rows"], "comparison": synthesis["comparison"],
                       "failures": synthesis["failures"],
                       "timings": synthesis["timings"]},
                   "ros_loops": None if ros is None else {
                       "loops": ros["loops"], "bag_comparison": ros["comparison"], "ros_vs_offline": ros["offline"],
                       "domain_id": ros["domain_id"]},
                   "figures": figures, "timings": {"stages": stages.timings, "total": total},
                   "exit_code": EXIT_STAGE_FAILED if failed else EXIT_OK}
        write_json(tmp / "summary.json", _json_ready(summary))
        write_json(tmp / "timings.json", {"stages": stages.timings, "total": total,
                                          "synthesis": None if synthesis is None else synthesis["timings"],
                                          "ros_loops": None if ros is None else {
                                              c: {k: v for k, v in lp.items() if k.endswith("time")}
                                              for c, lp in ros["loops"].items()}})
        atomic_write_text(tmp / "report.md", _report_md(cfg, stages, table, figures, total, synthesis, ros))
    _say(f"report written to {out} ({time.perf_counter() - t_start:.1f} s)")
    print(f"lpv-demo ({cfg.variant}): report {out / 'report.md'}" + ("; a required stage FAILED" if failed else ""))
    return EXIT_STAGE_FAILED if failed else EXIT_OK


def main(argv=None) -> int:
    """Entry point of ``lpv-demo``; see the module docstring."""
    return run_cli(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
