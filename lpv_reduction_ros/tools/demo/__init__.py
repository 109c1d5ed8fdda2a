"""``lpv-demo``: the one-command reproduction of the paper's experiment (``scripts/run-demo``).

Stages (progress on stderr as ``[demo] stage ...``), all over the design workflow
(:mod:`lpv_reduction_ros.core.workflow`) and its one cache:

    benchmark     the paper's mass-spring-damper model G (N = 10, n_rho = 1, paper coupling):
                  certified L2 bound and frozen H-infinity maximum
    reductions    the reduced models of the designs ``reduced`` (affine) and ``modal``, from the
                  reduction configs their reduction-node parameter files name
    figures       the paper's Figs. 3-5 and each reduction's error plot
    controller synthesis
                  K, K_red, K_red_modal designed on G and the two reduced models (the synthesis
                  configs of the same parameter files), each evaluated with the full G; Figs. 6-8,
                  step metrics, the paper's qualitative check
    ros closed loops
                  per controller: recorder, reduction node (on the design's parameter file),
                  scheduling, controller and full plant node as real processes, lockstep for
                  ``ros_loops.n_steps`` samples, one MCAP bag each; compared with each other and
                  with the offline sampled-data loop

The settings are :mod:`.settings` (``config/demo.yaml``, found through
:mod:`lpv_reduction_ros.resources`), the stages :mod:`.stages` and :mod:`.ros_loops`, the report
:mod:`.report`. The report folder (default ``results/demo``; like any ``--out``, an existing one
is replaced only with ``--overwrite``, which ``scripts/run-demo`` passes) holds ``report.md``,
``summary.json``, ``timings.json``, the figures, ``reductions/<design model>/``, ``synthesis/``,
``bags/<controller>/``, ``bag_comparison/`` and ``ros_logs/``. A stage that cannot run is
reported with its reason; the exit code is 0 when the benchmark and both reductions succeed, 1
when one of them fails, 2 for a bad option or config (one line ``error: ...`` on stderr).

``--quick`` runs the smaller variant of ``config/demo.yaml`` (N = 4, order 2, few iterations; its
parameter files are in ``config/quick/``) for CI and tests; its numbers are not the paper's.

A config whose variant says ``kind: generalized_plant`` is the demo of a model document through the
generalized-plant route (:mod:`.model_demo`, :mod:`.model_run`): the second example, the quarter car,
``lpv-demo --config config/quarter_car/demo.yaml``. Registry: :data:`DEMO_KINDS` (default ``benchmark``).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ...core.document import atomic_write_text
from ...core.errors import ConfigError
from ...core.results import atomic_result_folder, check_output_folder
from ...core.workflow import DesignWorkflow
from ..cli_common import EXIT_OK, ArgumentParser, add_cache_options, cache_from_args, run_cli, write_json
from .model_demo import MODEL_DEMO_KIND, load_model_demo_settings, read_demo_config
from .report import bound_table, report_md
from .ros_loops import ros_stage
from .settings import DEFAULT_CONFIG, PAPER_TABLE_I, load_demo_settings
from .stages import (StageLog, benchmark_stage, figures_stage, json_ready, reductions_stage, say, synthesis_stage)

__all__ = ["main", "DEFAULT_CONFIG", "DEFAULT_OUT", "PAPER_TABLE_I", "load_demo_settings"]

DEFAULT_OUT = Path("results") / "demo"
EXIT_STAGE_FAILED = 1
NEEDS = "needs the benchmark and both reductions (failed above)"


def _parser() -> ArgumentParser:
    ap = ArgumentParser(prog="lpv-demo", description="Reproduce the paper's experiment end to end and write a report folder.")
    ap.add_argument("--config", default=str(DEFAULT_CONFIG), help=f"demo config YAML (default: {DEFAULT_CONFIG})")
    ap.add_argument("--quick", action="store_true",
                    help="the smaller CI variant of the config (N = 4, order 2, few iterations; not the paper's numbers)")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help=f"report folder (default {DEFAULT_OUT})")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out folder (once the new one is complete)")
    add_cache_options(ap)
    return ap


def _summary(cfg, stages, table, figures, total, failed, bench, reductions, synthesis, ros) -> dict:
    return {
        "variant": cfg.variant, "config": cfg.to_dict(), "paper_table_I": PAPER_TABLE_I, "stages": stages.status,
        "bound_table": table, "benchmark": None if bench is None else bench.to_dict(),
        "reductions": None if reductions is None else {
            n: {"summary": r.summary, "cache_key": r.key.sha256, "cached": r.cached, "folder": f"reductions/{n}"}
            for n, r in reductions.items()},
        "synthesis": None if synthesis is None else {
            "controllers": synthesis.rows, "comparison": synthesis.comparison, "failures": synthesis.failures,
            "timings": synthesis.timings, "files": {c: r.file for c, r in synthesis.controllers.items()},
            "cache_keys": {c: r.controller.key.sha256 for c, r in synthesis.controllers.items()}},
        "ros_loops": None if ros is None else {"loops": ros.loops, "bag_comparison": ros.comparison,
                                               "ros_vs_offline": ros.offline, "domain_id": ros.domain_id},
        "figures": [f for f, _ in figures], "timings": {"stages": stages.timings, "total": total},
        "exit_code": EXIT_STAGE_FAILED if failed else EXIT_OK}


def _model_demo(args, variant: str, data: dict) -> int:
    """The ``kind: generalized_plant`` demo (:mod:`.model_run`)."""
    from .model_run import run_model_demo

    cfg = load_model_demo_settings(args.config, data, variant=variant)
    out = check_output_folder(Path(args.out), overwrite=args.overwrite)
    cache = cache_from_args(args)
    t0 = time.perf_counter()
    with atomic_result_folder(out, overwrite=args.overwrite) as tmp:
        ok, _, _ = run_model_demo(cfg, tmp, cache=cache)
    say(f"report written to {out} ({time.perf_counter() - t0:.1f} s; cache {'off' if cache is None else cache.root})")
    print(f"lpv-demo ({cfg.model_file.name}, {variant}): report {out / 'report.md'}" + ("" if ok else "; a stage FAILED"))
    return EXIT_OK if ok else EXIT_STAGE_FAILED


def _main(argv=None) -> int:
    args = _parser().parse_args(argv)
    variant = "quick" if args.quick else "default"
    data = read_demo_config(args.config)
    kind = data[variant].get("kind", "benchmark") if isinstance(data.get(variant), dict) else "benchmark"
    if kind not in DEMO_KINDS:
        raise ConfigError(f"{variant}.kind: must be one of {list(DEMO_KINDS)}, got {kind!r}")
    return DEMO_KINDS[kind](args, variant, data)


def _benchmark_demo(args, variant: str, data: dict) -> int:
    """The paper's experiment (the stages of the module docstring)."""
    cfg = load_demo_settings(args.config, variant=variant)
    # the config, the report folder and the cache folder are checked before any computation
    out = check_output_folder(Path(args.out), overwrite=args.overwrite)
    cache = cache_from_args(args)
    t_start = time.perf_counter()
    stages = StageLog()
    figures: list = []
    with atomic_result_folder(out, overwrite=args.overwrite) as tmp, DesignWorkflow(cache=cache, progress=lambda m: say("  " + m)) as wf:
        ok, bench = stages.run("benchmark", benchmark_stage, cfg, wf, tmp)
        failed = not ok
        if ok:
            say(f"  G: nx {bench.G.nx}, certified bound {bench.certified_bound:.6g}, frozen max {bench.frozen_max:.6g}")
            ok, reductions = stages.run("reductions", reductions_stage, cfg, wf, bench, tmp)
            failed |= not ok
        else:
            reductions = None
            stages.skip("reductions", "not run", "needs the benchmark (failed above)")
        synthesis = ros = None
        if reductions is None:
            for name in ("figures", "controller synthesis"):
                stages.skip(name, "not run", NEEDS)
        else:
            ok, figs = stages.run("figures", figures_stage, cfg, bench, reductions, tmp)
            figures += figs if ok else []
            ok, synthesis = stages.run("controller synthesis", synthesis_stage, cfg, wf, bench, reductions, tmp)
            if ok:
                figures += synthesis.figures
                if synthesis.failures:
                    stages.mark("controller synthesis", "partial",
                                "; ".join(f"{c} failed: {r}" for c, r in synthesis.failures.items()))
        if synthesis is None:
            stages.skip("ros closed loops", "not run", "needs the controllers of stage 'controller synthesis' (failed above)")
        else:
            ok, ros = stages.run("ros closed loops", ros_stage, cfg, bench, synthesis, report_dir=tmp,
                                 cache_dir=None if cache is None else cache.root)
            if ok:
                figures += ros.figures
                if synthesis.failures:
                    stages.mark("ros closed loops", "partial", f"run for {list(synthesis.controllers)} only (the other "
                                                               "controllers failed in stage 'controller synthesis')")
        total = time.perf_counter() - t_start
        table = bound_table(cfg, bench, reductions)
        write_json(tmp / "summary.json", json_ready(_summary(cfg, stages, table, figures, total, failed, bench, reductions,
                                                             synthesis, ros)))
        write_json(tmp / "timings.json", {"stages": stages.timings, "total": total,
                                          "synthesis": None if synthesis is None else synthesis.timings,
                                          "ros_loops": None if ros is None else {
                                              c: {k: v for k, v in lp.items() if k.endswith("time")} for c, lp in ros.loops.items()}})
        atomic_write_text(tmp / "report.md", report_md(cfg, stages, table, figures, total, synthesis, ros))
    say(f"report written to {out} ({time.perf_counter() - t_start:.1f} s; cache "
        f"{'off' if cache is None else cache.root})")
    print(f"lpv-demo ({cfg.variant}): report {out / 'report.md'}" + ("; a required stage FAILED" if failed else ""))
    return EXIT_STAGE_FAILED if failed else EXIT_OK


#: Registry: a demo config variant's ``kind`` -> its run.
DEMO_KINDS = {"benchmark": _benchmark_demo, MODEL_DEMO_KIND: _model_demo}


def main(argv=None) -> int:
    """Entry point of ``lpv-demo``; see the module docstring."""
    return run_cli(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
