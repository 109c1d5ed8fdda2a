"""Reduction table: certified bound, frozen lower bound, baseline bound, wall time, evaluations.

Usage::

    .venv/bin/python bench/bench_reduction.py            # the paper's two cases (N=10, order 4, n_rho=1)
                                                         # + the hybrid gradient-LMI method for comparison
    .venv/bin/python bench/bench_reduction.py --full     # + n_rho in {2, 5, 10} and orders 2, 6, 8

Writes bench/results/reduction.json and reduction.md (reduction_full.* with --full) and the
reduced models (bench/results/models/*.json). Prints each row as it completes. Run it on an
otherwise idle machine: the wall times are the figures of interest.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lpv_reduction_ros.core import mass_spring_damper, save_system  # noqa: E402
from lpv_reduction_ros.core.document import atomic_write_text  # noqa: E402
from lpv_reduction_ros.core.reduction import FixedStructureReductor  # noqa: E402

PAPER = {"affine": 0.3056, "modal": 7.6012}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--maxit", type=int, default=40)
    ap.add_argument("--hybrid-maxit", type=int, default=8, help="gradient steps of the hybrid method row")
    args = ap.parse_args()
    cases = [(1, 4, "affine", "barrier"), (1, 4, "modal", "barrier"), (1, 4, "affine", "hybrid")]
    if args.full:
        cases += [(n, 4, "affine", "barrier") for n in (2, 5, 10)] + [(1, o, "affine", "barrier") for o in (2, 6, 8)]
    out = ROOT / "bench" / "results"
    (out / "models").mkdir(parents=True, exist_ok=True)
    rows = []
    for n_rho, order, structure, method in cases:
        G = mass_spring_damper(n_masses=10, n_rho=n_rho)
        t0 = time.perf_counter()
        maxit = args.hybrid_maxit if method == "hybrid" else (60 if structure == "modal" else args.maxit)
        # With many parameters the full affine parameterisation (order + 1 channels per
        # parameter) makes the LMI large; two channels per parameter keep the Newton steps cheap.
        channels = 2 if n_rho >= 5 else None
        if n_rho >= 5:
            maxit = min(maxit, 20)
        res = FixedStructureReductor(G).reduce(order, structure=structure, method=method, maxit=maxit, channels=channels)
        wall = time.perf_counter() - t0
        s = res.summary()
        row = {"N": 10, "n_rho": n_rho, "coupling": "paper", "order": order, "structure": s["structure"], "method": method,
               "channels_per_parameter": res.reduced.blocks[0].size if res.reduced.blocks else 0,
               "certified_bound": s["certified_bound"], "frozen_lower_bound": s["frozen_lower_bound"],
               "baseline_bound": s["baseline_bound"], "baseline_a_priori": s["baseline_a_priori_bound"],
               "wall_time_s": wall, "n_evaluations": s["n_evaluations"], "n_sdp": s["n_sdp"],
               "time_per_evaluation_ms": 1e3 * s["timings"]["optimisation"] / max(1, s["n_evaluations"]),
               "paper_table_I": PAPER.get(structure) if (n_rho, order) == (1, 4) else None,
               "optimisation_s": s["timings"]["optimisation"]}
        rows.append(row)
        name = f"N10_nrho{n_rho}_order{order}_{structure}_{method}.json"
        save_system(out / "models" / name, res.reduced, kind="reduced_model", provenance={"benchmark_row": row})
        print(json.dumps(row), flush=True)
    stem = "reduction_full" if args.full else "reduction"
    atomic_write_text(out / f"{stem}.json", json.dumps({"rows": rows}, indent=1) + "\n")
    lines = ["| N | n_rho | order | structure | method | certified bound | frozen lower bound | baseline (BT) bound | "
             "paper Table I | wall time (s) | evaluations | SDP solves |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = f"{r['paper_table_I']}" if r["paper_table_I"] is not None else ""
        lines.append(f"| {r['N']} | {r['n_rho']} | {r['order']} | {r['structure']} | {r['method']} | {r['certified_bound']:.5f} | "
                     f"{r['frozen_lower_bound']:.5f} | {r['baseline_bound']:.5f} | {paper} | {r['wall_time_s']:.0f} | "
                     f"{r['n_evaluations']} | {r['n_sdp']} |")
    atomic_write_text(out / f"{stem}.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
