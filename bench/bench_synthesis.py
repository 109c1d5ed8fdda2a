"""Benchmark of the LPV synthesis (paper case, N = 10) and of the sampled-data closed-loop simulation.

Prints, and writes bench/results/synthesis.json:
- wall time of each synthesis phase for K (full model), K_red (balanced-truncation stand-in of
  order 4, or the document given by --reduced) and K_red_modal (only with --modal DOC);
- speed of a closed-loop simulation of the full G with K (simulated seconds per wall second) for
  a constant and a random rate-limited rho(t).

    .venv/bin/python bench/bench_synthesis.py [--n-masses 10] [--reduced DOC] [--modal DOC]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from lpv_reduction_ros.core import load_system, mass_spring_damper  # noqa: E402
from lpv_reduction_ros.core.control_design import (mixed_sensitivity_plant, paper_weights,  # noqa: E402
                                                   synthesise_lpv)
from lpv_reduction_ros.core.document import atomic_write_text  # noqa: E402
from lpv_reduction_ros.core.scheduling import ConstantProfile, ProfileSpec, StepProfile, scheduling_from_spec, SchedulingProfile  # noqa: E402
from lpv_reduction_ros.core.simulation import simulate_sampled_loop  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-masses", type=int, default=10)
    ap.add_argument("--reduced", help="reduced model document (default: balanced truncation, order 4)")
    ap.add_argument("--modal", help="modal reduced model document (K_red_modal is skipped without it)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "synthesis.json"))
    ns = ap.parse_args()
    G = mass_spring_damper(n_masses=ns.n_masses)
    W = paper_weights()
    models = {"K": G}
    if ns.reduced:
        models["K_red"] = load_system(ns.reduced).system
    else:
        from lpv_reduction_ros.core.reduction import balanced_truncation
        t0 = time.perf_counter()
        models["K_red"] = balanced_truncation(G, 4).reduced
        print(f"balanced truncation stand-in: {time.perf_counter() - t0:.1f} s", flush=True)
    if ns.modal:
        models["K_red_modal"] = load_system(ns.modal).system
    out = {"machine": platform.platform(), "python": platform.python_version(), "n_masses": ns.n_masses,
           "weights": W.to_dict(), "synthesis": {}, "simulation": {}}
    controllers = {}
    for name, m in models.items():
        t0 = time.perf_counter()
        res = synthesise_lpv(mixed_sensitivity_plant(m, W), n_meas=1, n_ctrl=1)
        wall = time.perf_counter() - t0
        controllers[name] = res.controller
        out["synthesis"][name] = {"wall_time": wall, "timings": res.timings, "gamma_opt": res.gamma_opt,
                                  "certified_bound_design": res.bound.gamma, "design_order": m.nx,
                                  "stats": {k: dict(v.__dict__) for k, v in res.stats.items()}}
        print(f"{name}: order {m.nx}, synthesis {wall:.1f} s {({k: round(v, 2) for k, v in res.timings.items()})}, "
              f"gamma_opt {res.gamma_opt:.4f}, certified {res.bound.gamma:.4f}", flush=True)
    K = controllers["K"]
    ts, t_sim = 0.01, 50.0
    n = int(t_sim / ts)
    ref = StepProfile(initial=1.0, times=(0.0,), levels=(1.0,))
    for label, sched in (("constant_rho", SchedulingProfile(G.parameters, (ConstantProfile(0.3),))),
                         ("random_rho", scheduling_from_spec(G.parameters, ProfileSpec(kind="random", rate_limit=0.5,
                                                                                        knot_interval=0.5, seed=1)))):
        t0 = time.perf_counter()
        tr = simulate_sampled_loop(G, K, sample_time=ts, n_steps=n, scheduling=sched, reference=ref)
        wall = time.perf_counter() - t0
        out["simulation"][label] = {"sample_time": ts, "n_steps": n, "simulated_seconds": n * ts, "wall_time": wall,
                                    "simulated_seconds_per_wall_second": n * ts / wall, "y_final": float(tr.y[-1, 0])}
        print(f"simulation ({label}, full G + K, Ts={ts}): {n * ts / wall:.1f} simulated s per wall s", flush=True)
    Path(ns.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(ns.out, json.dumps(out, indent=2, default=float) + "\n")
    print(f"wrote {ns.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
