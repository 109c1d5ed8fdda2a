"""Barrier method settings: multiplier caps and the first-stage budget, from several starts.

Usage::

    .venv/bin/python bench/bench_barrier_settings.py            # N=10, n_rho=1, order 4
    .venv/bin/python bench/bench_barrier_settings.py --jobs 1   # one run at a time

For the modal structure, starts in the real modal basis of ``A(delta_b)`` of the balanced-truncation
model for several ``delta_b``; for the unstructured (affine) case, the default start. Each start is
optimised with the barrier method under five settings: with or without the trace caps on the
multipliers (``multiplier_cap``), and a first barrier stage of 1x, 5x or 10x the per-stage Newton
budget (``first_stage_factor``). The engine's defaults are the column marked "(default)". Writes
bench/results/barrier_settings.json and .md and prints each run as it completes. The bounds are
the figures of interest (wall times are printed, but runs share the two cores with ``--jobs 2``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lpv_reduction_ros.core import mass_spring_damper  # noqa: E402
from lpv_reduction_ros.core.analysis import certified_l2_bound  # noqa: E402
from lpv_reduction_ros.core.document import atomic_write_text  # noqa: E402
from lpv_reduction_ros.core.reduction import FixedStructureReductor, FixedStructureSynthesis  # noqa: E402
from lpv_reduction_ros.core.reduction.optimisers.joint_barrier import FIRST_STAGE_FACTOR, MULTIPLIER_CAP  # noqa: E402
from lpv_reduction_ros.core.reduction.reductor import _modal_start, _refactor_affine, to_structure  # noqa: E402

SETTINGS = [  # (label, multiplier_cap, first_stage_factor)
    ("no caps, 1x first stage", None, 1),
    ("caps, 1x first stage", MULTIPLIER_CAP, 1),
    ("no caps, 5x first stage", None, FIRST_STAGE_FACTOR),
    ("caps, 5x first stage (default)", MULTIPLIER_CAP, FIRST_STAGE_FACTOR),
    ("caps, 10x first stage", MULTIPLIER_CAP, 10),
]
MODAL_BASES = (0.0, 0.1, 0.5)
MAXIT = {"modal": 60, "affine": 40}   # as in config/reduction_*.yaml


def run_case(structure: str, basis_delta: float | None, cap, factor) -> dict:
    G = mass_spring_damper(n_masses=10, n_rho=1)
    red = FixedStructureReductor(G)
    struct = to_structure(G, 4, structure)
    affine_bt = _refactor_affine(red.baseline(4).reduced)
    start = _modal_start(affine_bt, struct, basis_delta=basis_delta) if structure == "modal" else red._start(affine_bt, struct)
    engine = FixedStructureSynthesis(red.plant, struct)
    b0 = certified_l2_bound(engine.closed_loop(start))
    t0 = time.perf_counter()
    res = engine.optimise(start, initial_bound=b0, maxit=MAXIT[structure], multiplier_cap=cap, first_stage_factor=factor)
    return {"structure": structure, "basis_delta": basis_delta, "multiplier_cap": cap, "first_stage_factor": factor,
            "start_bound": b0.gamma, "certified_bound": res.bound.gamma, "optimise_s": time.perf_counter() - t0,
            "n_evaluations": res.n_evaluations}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    cases = [("modal", d) for d in MODAL_BASES] + [("affine", None)]
    jobs = [(s, d, cap, f) for s, d in cases for _, cap, f in SETTINGS]
    rows = []
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for row in pool.map(run_case, *zip(*jobs)):
            rows.append(row)
            print(json.dumps(row), flush=True)
    out = ROOT / "bench" / "results"
    atomic_write_text(out / "barrier_settings.json", json.dumps({"rows": rows}, indent=1) + "\n")
    lines = ["| structure | start (modal basis at delta) | start bound | " + " | ".join(label for label, _, _ in SETTINGS) + " |",
             "|---|---|---|" + "---|" * len(SETTINGS)]
    for s, d in cases:
        sel = [r for r in rows if r["structure"] == s and r["basis_delta"] == d]
        cells = [f"{r['certified_bound']:.6f} ({r['optimise_s']:.0f} s)" for r in sel]
        lines.append(f"| {s} | {'-' if d is None else f'{d:+.1f}'} | {sel[0]['start_bound']:.4f} | " + " | ".join(cells) + " |")
    text = ("Certified bound after the barrier optimisation (N=10, n_rho=1, order 4) and the optimiser's wall time "
            f"(runs {args.jobs} at a time on this machine).\n\n" + "\n".join(lines) + "\n")
    atomic_write_text(out / "barrier_settings.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
