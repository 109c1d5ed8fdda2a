"""``lpv-reduce CONFIG.yaml --out DIR``: fixed-structure model reduction with a certified bound.

Reads a reduction config (see :mod:`lpv_reduction_ros.core.reduction.config`), shows progress on
stderr (one line per barrier stage or gradient step, with the current bound), writes a result
folder atomically and prints a one-line summary::

    DIR/reduced_model.json     the reduced model (document format, provenance with the bound)
    DIR/baseline_model.json    the balanced-truncation model the optimiser started from
    DIR/result.json            settings, certified bound, verification, frozen lower bound, timings
    DIR/history.csv            the optimiser's history (stage, iteration, gamma, step, mu, ...)
    DIR/error_sigma.png        frozen sigma plot of G - G_r and G - G_bt on the rho grid
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path

import numpy as np

from ..core.document import save_system
from ..core.lft import difference
from ..core.reduction import FixedStructureReductor, ReductionResult
from ..core.reduction.config import ReductionConfig, load_reduction_config
from ..core.results import atomic_result_folder
from .cli_common import ArgumentParser, run_cli, write_json

__all__ = ["main", "run_reduction", "write_reduction_folder"]


def run_reduction(cfg: ReductionConfig, *, progress=None) -> ReductionResult:
    """Run the reduction described by ``cfg``."""
    G = cfg.model()
    reductor = FixedStructureReductor(G)
    return reductor.reduce(cfg.order, structure=cfg.structure_for(reductor.G), channels=cfg.channels,
                           fixed_feedthrough=cfg.fixed_feedthrough, method=cfg.method, tol=cfg.tol, maxit=cfg.maxit,
                           starts=cfg.starts, seed=cfg.seed, frozen_points=cfg.frozen_points, progress=progress)


def _plot_error(folder: Path, cfg: ReductionConfig, result: ReductionResult) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..core.analysis import frozen_sigma

    G = cfg.model()
    p = G.parameters[0]
    grid = np.array([[p.denormalise(d)] * G.n_parameters for d in (-1, -0.5, 0, 0.5, 1)])
    w = np.logspace(-2, 1, 300)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for label, model, style in (("G - G_r (optimised)", result.reduced, "-"), ("G - G_bt (baseline)", result.baseline.reduced, ":")):
        s = frozen_sigma(difference(G, model), grid, w)
        for i in range(len(grid)):
            ax.loglog(w, s[i, :, 0], style, color="C0" if style == "-" else "C1", label=label if i == 0 else None)
    ax.axhline(result.bound.gamma, color="C0", lw=0.8, ls="--", label=f"certified bound {result.bound.gamma:.3g}")
    ax.set_xlabel("frequency (rad/s)")
    ax.set_ylabel("max singular value")
    ax.set_title(f"error system, order {cfg.order}, {result.structure.name}; rho in {{-1,-0.5,0,0.5,1}}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(folder / "error_sigma.png", dpi=120)
    plt.close(fig)


def write_reduction_folder(out: Path, cfg: ReductionConfig, result: ReductionResult, *, overwrite: bool = False) -> Path:
    """Write the result folder atomically (complete or not at all)."""
    summary = result.summary()
    bench = cfg.benchmark.to_dict() if cfg.benchmark is not None else None
    provenance = {"producer": "lpv-reduce (fixed-structure reduction)", "settings": cfg.settings_dict(),
                  "settings_sha256": cfg.settings_hash(), "certified_bound": result.bound.gamma,
                  "frozen_lower_bound": result.frozen_error.max, "certificate": result.bound.certificate.summary(),
                  "coupling": bench["coupling"] if bench else None}
    with atomic_result_folder(out, overwrite=overwrite) as tmp:
        save_system(tmp / "reduced_model.json", result.reduced, kind="reduced_model", name=f"order-{cfg.order} {result.structure.name}",
                    provenance=provenance)
        save_system(tmp / "baseline_model.json", result.baseline.reduced, kind="reduced_model", name=f"order-{cfg.order} balanced truncation",
                    provenance={"producer": "LPV balanced truncation (structured Gramians)", "certified_bound": result.baseline_bound.gamma,
                                "a_priori_bound": result.baseline.a_priori_bound})
        write_json(tmp / "result.json", {"settings": cfg.settings_dict(), "settings_sha256": cfg.settings_hash(), "summary": summary,
                                        "bound": result.bound.to_dict(), "baseline": result.baseline.to_dict(),
                                        "baseline_bound": result.baseline_bound.to_dict(), "frozen_error": result.frozen_error.to_dict()})
        with open(tmp / "history.csv", "w", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=["stage", "iteration", "gamma", "step", "mu", "evaluations", "elapsed"])
            wr.writeheader()
            for rec in result.history:
                wr.writerow(rec.to_dict())
        _plot_error(tmp, cfg, result)
    return out


def _main(argv=None) -> int:
    ap = ArgumentParser(prog="lpv-reduce", description="Fixed-structure LPV model reduction with a certified L2 error bound.")
    ap.add_argument("config", help="reduction config YAML (see config/reduction_unstructured.yaml)")
    ap.add_argument("--out", required=True, help="result folder to write (must not exist unless --overwrite)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing result folder (only once the new one is complete)")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    args = ap.parse_args(argv)
    cfg = load_reduction_config(args.config)
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        ap.error(f"output folder {out} already exists")
    t0 = time.perf_counter()

    def progress(rec):
        if not args.quiet:
            print(f"[lpv-reduce] stage {rec.stage} it {rec.iteration} bound {rec.gamma:.6g} step {rec.step:.3g} "
                  f"mu {rec.mu:.2g} evals {rec.evaluations} t {rec.elapsed:.1f}s", file=sys.stderr, flush=True)

    result = run_reduction(cfg, progress=progress)
    write_reduction_folder(out, cfg, result, overwrite=args.overwrite)
    s = result.summary()
    print(f"order {s['order']} {s['structure']}: certified bound {s['certified_bound']:.6g} "
          f"(baseline {s['baseline_bound']:.6g}, frozen lower bound {s['frozen_lower_bound']:.6g}), "
          f"{s['n_evaluations']} evaluations, {time.perf_counter() - t0:.1f} s -> {out}")
    return 0


def main(argv=None) -> int:
    return run_cli(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
