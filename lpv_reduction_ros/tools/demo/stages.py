"""The demo's offline stages over the design workflow: benchmark, reductions, figures, controllers.

Each stage returns a typed result; the report (:mod:`.report`) is written from them.
"""

from __future__ import annotations

import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...core.analysis import certified_l2_bound, frozen_hinf_grid
from ...core.control_design import ControllerEvaluation
from ...core.document import atomic_write_text, dumps_system, loads_system
from ...core.errors import LPVError
from ...core.lft import LFTSystem
from ...core.sources import BenchmarkSource
from ...core.workflow import DesignedController, DesignWorkflow, PlantModel, ReducedModel, check_reduction_model
from ..cli_common import copy_result_files, write_json
from ..figures import closed_loop_figures, paper_figures, reduction_error_figure
from ..reduce import REDUCTION_FILES
from ..synthesise import compare_controllers, markdown_page, metric_row
from .settings import DemoSettings

__all__ = ["say", "StageLog", "BenchmarkResult", "ControllerResult", "SynthesisStageResult", "benchmark_stage",
           "reductions_stage", "figures_stage", "synthesis_stage"]


def say(msg: str) -> None:
    print(f"[demo] {msg}", file=sys.stderr, flush=True)


@dataclass
class StageLog:
    """Status, reason and wall time of every stage, in run order."""

    status: dict[str, dict] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)

    def run(self, name: str, fn, *args, **kwargs):
        """Run ``fn``; record ok/failed with the reason. Returns ``(ok, value)``."""
        say(f"stage {name} ...")
        t0 = time.perf_counter()
        try:
            value = fn(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - every failure is reported in the report, not lost
            self.timings[name] = time.perf_counter() - t0
            reason = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
            self.status[name] = {"status": "failed", "reason": reason}
            if not isinstance(exc, LPVError):
                traceback.print_exc(file=sys.stderr)
            say(f"stage {name}: failed: {reason}")
            return False, None
        self.timings[name] = time.perf_counter() - t0
        self.status[name] = {"status": "ok", "reason": ""}
        say(f"stage {name}: ok ({self.timings[name]:.1f} s)")
        return True, value

    def skip(self, name: str, status: str, reason: str) -> None:
        self.status[name] = {"status": status, "reason": reason}
        self.timings[name] = 0.0
        say(f"stage {name}: {status}: {reason}")

    def mark(self, name: str, status: str, reason: str) -> None:
        self.status[name] = {"status": status, "reason": reason}


@dataclass(frozen=True, eq=False)
class BenchmarkResult:
    plant: PlantModel
    certified_bound: float
    frozen_max: float
    frozen_argmax: list
    bound_wall_time: float

    @property
    def G(self) -> LFTSystem:
        return self.plant.system

    def to_dict(self) -> dict:
        return {"certified_bound": self.certified_bound, "frozen_max": self.frozen_max, "frozen_argmax": self.frozen_argmax,
                "nx": self.G.nx, "blocks": [{"parameter": b.parameter, "size": b.size} for b in self.G.blocks],
                "bound_wall_time": self.bound_wall_time, "model_sha256": self.plant.sha256}


def benchmark_stage(cfg: DemoSettings, wf: DesignWorkflow, report_dir: Path) -> BenchmarkResult:
    plant = wf.plant(BenchmarkSource(cfg.benchmark))
    bound = certified_l2_bound(plant.system)
    frozen = frozen_hinf_grid(plant.system, points_per_parameter=cfg.frozen_points)
    atomic_write_text(report_dir / "G.json", dumps_system(plant.system, kind="plant", name="G (full benchmark)",
                                                          provenance={"benchmark": cfg.benchmark.to_dict()}, indent=1) + "\n")
    return BenchmarkResult(plant=plant, certified_bound=bound.gamma, frozen_max=frozen.max,
                           frozen_argmax=frozen.argmax.tolist(), bound_wall_time=bound.wall_time)


def reductions_stage(cfg: DemoSettings, wf: DesignWorkflow, bench: BenchmarkResult, report_dir: Path) -> dict[str, ReducedModel]:
    """The reduced models of the designs (design model -> ReducedModel), their folders under ``reductions/``."""
    out = {}
    for name, spec in cfg.designs.items():
        if spec.reduction is None:
            continue
        check_reduction_model(bench.plant, spec.reduction.model, where=f"designs.{name} ({spec.reduction_file})")
        red = wf.reduce(bench.plant, spec.reduction.order, spec.reduction.settings, label=spec.label)
        folder = report_dir / "reductions" / name
        copy_result_files(red.folder, folder, REDUCTION_FILES)
        reduction_error_figure(folder / "error_sigma.png", bench.G, red)
        out[name] = red
    return out


def figures_stage(cfg: DemoSettings, bench: BenchmarkResult, reductions: dict, report_dir: Path,
                  rho_normalised=(-1.0, 0.0, 1.0)) -> list[tuple[str, str]]:
    """The paper's Figs. 3-5 from the models, and each reduction's error plot (copied from its folder)."""
    models = {"G": bench.G, **{cfg.designs[n].label: r.document.system for n, r in reductions.items()}}
    lo, hi, n = cfg.figures.omega
    files = paper_figures(report_dir, bench.G, models, rho_normalised=rho_normalised,
                          omega=np.logspace(np.log10(lo), np.log10(hi), n),
                          t=np.linspace(0.0, cfg.figures.step_time, cfg.figures.step_points))
    for name, red in reductions.items():
        fname = f"error_sigma_{name}.png"
        (report_dir / fname).write_bytes((report_dir / "reductions" / name / "error_sigma.png").read_bytes())
        s = red.summary
        files.append((fname, f"Error system G - {cfg.designs[name].label} (order {s['order']}, {s['structure']}) and of "
                             f"its balanced-truncation start at five frozen rho; dashed: the certified bound "
                             f"{s['certified_bound']:.3g}."))
    return files


@dataclass(frozen=True, eq=False)
class ControllerResult:
    design_model: str
    controller: DesignedController
    evaluation: ControllerEvaluation
    row: dict
    timings: dict
    file: str  # relative to the report folder


@dataclass(frozen=True, eq=False)
class SynthesisStageResult:
    controllers: dict[str, ControllerResult]  # controller name -> result
    failures: dict[str, str]
    comparison: dict
    figures: list
    timings: dict

    @property
    def rows(self) -> dict:
        return {c: r.row for c, r in self.controllers.items()}


def synthesis_stage(cfg: DemoSettings, wf: DesignWorkflow, bench: BenchmarkResult, reductions: dict,
                    report_dir: Path) -> SynthesisStageResult:
    """K, K_red, K_red_modal designed (or from the cache) and evaluated with the full G; Figs. 6-8 and the table."""
    out_dir = report_dir / "synthesis"
    for sub in ("controllers", "figures"):
        (out_dir / sub).mkdir(parents=True)
    results, failures, timings = {}, {}, {}
    n = len(cfg.designs)
    for i, (name, spec) in enumerate(cfg.designs.items(), start=1):
        cname = spec.controller
        red = reductions.get(name)
        text = bench.plant.document_text if red is None else red.document_text
        say(f"  [{i}/{n}] {cname} (design model {spec.label})")
        t0 = time.perf_counter()
        try:
            K = wf.synthesise(text, spec.synthesis, label=cname)
            t1 = time.perf_counter()
            say(f"  [{i}/{n}] {cname}: evaluating with the full G")
            # K's design model is G itself: the synthesis's certificate of F_l(P_G, K) is verified in
            # numpy instead of solving that SDP (the most expensive step of the evaluation) again.
            ev = wf.evaluate(bench.plant, K, spec.synthesis, cfg.evaluation, designed_on_plant=red is None, label=cname)
        except LPVError as exc:
            # One controller that cannot be designed does not hide the others: it is reported with its
            # reason, the remaining ones go on to the ROS loops.
            failures[cname] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
            timings[cname] = {"synthesis_or_cache": time.perf_counter() - t0, "evaluation": 0.0}
            say(f"  [{i}/{n}] {cname}: FAILED: {failures[cname]}")
            continue
        timings[cname] = {"synthesis_or_cache": t1 - t0, "evaluation": time.perf_counter() - t1}
        rel = f"synthesis/controllers/{cname}.json"
        atomic_write_text(report_dir / rel, dumps_system(
            K.system, kind="controller", name=cname, indent=1,
            provenance={**K.document.provenance, "design_model": name, "evaluation_full_G": ev.to_dict()}) + "\n")
        row = metric_row(loads_system(text).system, K, ev)
        say(f"  [{i}/{n}] {cname}: stable on grid {row['stable_on_grid']}, certified bound with full G "
            f"{row['certified_bound_full_G']:.4g}, rise {row['rise_time_mean']:.3g} s, settling "
            f"{row['settling_time_mean']:.3g} s ({sum(timings[cname].values()):.1f} s)")
        results[cname] = ControllerResult(design_model=name, controller=K, evaluation=ev, row=row,
                                          timings=timings[cname], file=rel)
    if not results:
        raise LPVError("no controller could be designed: " + "; ".join(f"{c}: {r}" for c, r in failures.items()))
    rows = {c: r.row for c, r in results.items()}
    comparison = compare_controllers(rows)
    figs = closed_loop_figures(out_dir / "figures", {c: r.evaluation for c, r in results.items()},
                               rho_normalised=cfg.evaluation.plot_rho)
    atomic_write_text(out_dir / "README.md", markdown_page(rows, comparison, figs, "lpv-demo", {"benchmark": cfg.benchmark.to_dict()}))
    write_json(out_dir / "metrics.json", json_ready({"controllers": rows, "comparison": comparison, "timings": timings,
                                                     "files": {c: r.file for c, r in results.items()},
                                                     "settings": {n: s.to_dict() for n, s in cfg.designs.items()},
                                                     "evaluation_settings": cfg.evaluation.to_dict()}))
    files = []
    for fname, caption in figs:
        if fname.startswith(("fig6", "fig7", "fig8")):
            (report_dir / fname).write_bytes((out_dir / "figures" / fname).read_bytes())
            files.append((fname, caption))
    return SynthesisStageResult(controllers=results, failures=failures, comparison=comparison, figures=files, timings=timings)


def json_ready(obj):
    """``obj`` with non-finite floats as the strings "nan", "inf", "-inf" (strict JSON has no such numbers)."""
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    return obj
