"""``lpv-demo``: the one-command reproduction of the paper's experiment (``scripts/run-demo``).

Stages (progress on stderr as ``[demo] stage ...``)::

    benchmark     the paper's mass-spring-damper model G (N = 10, n_rho = 1, paper coupling):
                  certified L2 bound and frozen H-infinity maximum
    reductions    unstructured and modal order-4 reductions (lpv-reduce), reused from the cache
                  only when the cached result.json has the same settings_sha256
    figures       the paper's Figs. 3-5 (open-loop sigma, error sigma, step) and each
                  reduction's own error sigma plot
    synthesis     K, K_red, K_red_modal and their evaluation with the full G (paper Figs. 6-8),
                  when the controller synthesis module is available
    ros_loops     the three closed loops over ROS topics with the full plant node, one bag each,
                  compared with lpv-compare-bags (needs the three controllers)

The report folder (default ``results/demo``, written atomically, replaced on each run; any other
``--out`` must not exist unless ``--overwrite``) holds ``report.md``, ``summary.json``,
``timings.json``, the PNG figures and ``reductions/<name>/`` (the lpv-reduce result folders).
A stage that cannot run is reported with its reason in ``report.md`` and ``summary.json``;
the exit code is 0 when the benchmark and both reductions succeed, 1 when one of them fails,
2 for a bad option or config (one line ``error: ...`` on stderr).

``--quick`` runs the smaller variant of ``config/demo.yaml`` (N = 4, order 2, few iterations) for
CI and tests; its numbers are not the paper's.
"""

from __future__ import annotations

import json
import os
import shutil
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
from ..core.errors import ConfigError, LPVError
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
_VARIANT_KEYS = {"benchmark", "frozen_points", "reductions", "figures"}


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

    def to_dict(self) -> dict:
        return {"variant": self.variant, "benchmark": self.benchmark.to_dict(), "frozen_points": self.frozen_points,
                "reductions": {k: v.settings_dict() for k, v in self.reductions.items()},
                "figures": {"omega": list(self.omega), "step_time": self.step_time, "step_points": self.step_points}}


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
    return DemoConfig(variant=variant, benchmark=bench, frozen_points=fp, reductions=reductions, omega=omega,
                      step_time=step_time, step_points=step_points)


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


def _synthesis_available() -> str:
    """Empty string when the controller synthesis tool can be used, else the reason it cannot."""
    try:
        import importlib

        importlib.import_module("lpv_reduction_ros.tools.synthesise")
        importlib.import_module("lpv_reduction_ros.core.control_design.evaluation")
    except Exception as exc:  # noqa: BLE001 - an import failure of an optional stage is its reason
        return f"{type(exc).__name__}: {' '.join(str(exc).split())}"
    # The modules exist, but no public design/evaluation API is committed to call yet.
    return "the synthesis modules import, but lpv-demo does not yet call their (uncommitted) public API"


# ---------------------------------------------------------------------- report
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


def _report_md(cfg: DemoConfig, stages: _Stages, table: list[dict], figures: list[str], total: float) -> str:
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
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{f}]({f})" for f in figures]
    lines += ["", "Files: `summary.json` (all numbers), `timings.json` (every stage), `reductions/<name>/` (lpv-reduce result folders).", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------- CLI
def _parser() -> ArgumentParser:
    ap = ArgumentParser(prog="lpv-demo", description="Reproduce the paper's experiment end to end and write a report folder.")
    ap.add_argument("--config", default=str(DEFAULT_CONFIG), help="demo config YAML (default: config/demo.yaml)")
    ap.add_argument("--quick", action="store_true",
                    help="the smaller CI variant of the config (N = 4, order 2, few iterations; not the paper's numbers)")
    ap.add_argument("--out", default=None, help=f"report folder (default {DEFAULT_OUT}, replaced on each run)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out folder (once the new one is complete)")
    ap.add_argument("--cache-dir", default=str(DEFAULT_CACHE), help=f"reduction cache root (default {DEFAULT_CACHE})")
    ap.add_argument("--no-cache", action="store_true", help="always reduce, neither read nor write the cache")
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
        reason = _synthesis_available()
        if reductions is None:
            stages.skip("controller synthesis", "not run", "needs both reductions (failed above)")
        else:
            stages.skip("controller synthesis", "not available", reason)
        stages.skip("ros closed loops", "not run",
                    "needs the three controllers K, K_red, K_red_modal of stage 'controller synthesis' (not available)")
        total = time.perf_counter() - t_start
        table = _bound_table(bench, reductions)
        summary = {"variant": cfg.variant, "config": cfg.to_dict(), "paper_table_I": PAPER_TABLE_I,
                   "stages": stages.status, "bound_table": table,
                   "benchmark": None if bench is None else {k: v for k, v in bench.items() if k != "G"},
                   "reductions": None if reductions is None else {
                       n: {"summary": r["summary"], "settings_sha256": r["settings_sha256"], "cached": r["cached"]}
                       for n, r in reductions.items()},
                   "figures": figures, "exit_code": EXIT_STAGE_FAILED if failed else EXIT_OK}
        write_json(tmp / "summary.json", summary)
        write_json(tmp / "timings.json", {"stages": stages.timings, "total": total})
        atomic_write_text(tmp / "report.md", _report_md(cfg, stages, table, figures, total))
    _say(f"report written to {out} ({time.perf_counter() - t_start:.1f} s)")
    print(f"lpv-demo ({cfg.variant}): report {out / 'report.md'}" + ("; a required stage FAILED" if failed else ""))
    return EXIT_STAGE_FAILED if failed else EXIT_OK


def main(argv=None) -> int:
    """Entry point of ``lpv-demo``; see the module docstring."""
    return run_cli(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
