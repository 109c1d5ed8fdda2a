"""``lpv-reduce CONFIG.yaml --out DIR``: fixed-structure model reduction with a certified bound.

Reads a reduction config (:mod:`lpv_reduction_ros.core.reduction.config`), obtains the reduction
through the design workflow (:mod:`lpv_reduction_ros.core.workflow`: from the cache on an exact
key match, else computed with progress lines on stderr and stored), writes a result folder
atomically and prints a one-line summary::

    DIR/reduced_model.json     the reduced model (document format, provenance with the bound)
    DIR/baseline_model.json    the balanced-truncation model the optimiser started from
    DIR/result.json            settings, certified bound, verification, frozen lower bound, timings
    DIR/history.csv            the optimiser's history (stage, iteration, gamma, step, mu, ...)
    DIR/error_sigma.png        frozen sigma plot of G - G_r and G - G_bt on the rho grid
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..core.reduction.config import load_reduction_config
from ..core.results import atomic_result_folder, check_output_folder
from ..core.workflow import DesignWorkflow
from .cli_common import ArgumentParser, add_cache_options, cache_from_args, copy_result_files, run_cli
from .figures import reduction_error_figure

__all__ = ["main", "REDUCTION_FILES"]

#: The data files of a reduction (a cache entry, and the first files of an lpv-reduce folder).
REDUCTION_FILES = ("reduced_model.json", "baseline_model.json", "result.json", "history.csv")


def _main(argv=None) -> int:
    ap = ArgumentParser(prog="lpv-reduce", description="Fixed-structure LPV model reduction with a certified L2 error bound.")
    ap.add_argument("config", help="reduction config YAML (see config/reduction_affine.yaml)")
    ap.add_argument("--out", required=True, help="result folder to write (must not exist unless --overwrite)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing result folder (only once the new one is complete)")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    add_cache_options(ap)
    args = ap.parse_args(argv)
    # every setting, the output folder and the cache folder are checked before any computation
    cfg = load_reduction_config(args.config)
    out = check_output_folder(Path(args.out), overwrite=args.overwrite)
    cache = cache_from_args(args)
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"[lpv-reduce] {msg}", file=sys.stderr, flush=True)

    with DesignWorkflow(cache=cache, progress=say) as wf:
        plant = wf.plant(cfg.model)
        red = wf.reduce(plant, cfg.order, cfg.settings)
        with atomic_result_folder(out, overwrite=args.overwrite) as tmp:
            copy_result_files(red.folder, tmp, REDUCTION_FILES)
            reduction_error_figure(tmp / "error_sigma.png", plant.system, red)
    s = red.summary
    tv = s["time_varying_lower_bound"]
    tv_text = f", time-varying lower bound {tv:.6g}" if tv is not None else ", time-varying lower bound off"
    final = s.get("final_multipliers", "dg")
    final_text = f", {final} multipliers {s['final_certified_bound']:.6g}" if final != "dg" else ""
    print(f"order {s['order']} {s['structure']}: certified bound {s['certified_bound']:.6g}{final_text} "
          f"(baseline {s['baseline_bound']:.6g}, frozen lower bound {s['frozen_lower_bound']:.6g}{tv_text}), "
          f"{s['n_evaluations']} evaluations, {time.perf_counter() - t0:.1f} s{' (cached)' if red.cached else ''} -> {out}")
    return 0


def main(argv=None) -> int:
    return run_cli(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
