"""Benchmark of the LPV synthesis (paper case, N = 10) and of the sampled-data closed-loop simulation.

Prints, and writes bench/results/synthesis.json:
- wall time of each synthesis phase for K (full model), K_red and K_red_modal (by default the
  committed order-4 models bench/results/models/N10_nrho1_order4_{affine,modal}_barrier.json;
  ``--reduced bt`` uses an LPV balanced-truncation stand-in);
- with ``--compare-raw`` (default on), K_red and K_red_modal are also designed with
  ``balance=False`` (the construction in the given coordinates, as before the balancing was
  added) and the outcome, success or the error, is recorded beside the balanced one;
- speed of a closed-loop simulation of the full G with K (simulated seconds per wall second) for
  a constant and a random rate-limited rho(t).

    .venv/bin/python bench/bench_synthesis.py [--n-masses 10] [--reduced DOC|bt] [--modal DOC] [--no-compare-raw]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from lpv_reduction_ros.core import load_system, mass_spring_damper  # noqa: E402
from lpv_reduction_ros.core.control_design import (SynthesisOptions, mixed_sensitivity_plant,  # noqa: E402
                                                   paper_weights, synthesise_lpv)
from lpv_reduction_ros.core.errors import LPVError  # noqa: E402
from lpv_reduction_ros.core.document import atomic_write_text  # noqa: E402
from lpv_reduction_ros.core.scheduling import ConstantProfile, ProfileSpec, StepProfile, scheduling_from_spec, SchedulingProfile  # noqa: E402
from lpv_reduction_ros.core.simulation import simulate_sampled_loop  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-masses", type=int, default=10)
    models_dir = ROOT / "bench" / "results" / "models"
    ap.add_argument("--reduced", default=str(models_dir / "N10_nrho1_order4_affine_barrier.json"),
                    help="reduced model document, or 'bt' for an LPV balanced truncation of order 4")
    ap.add_argument("--modal", default=str(models_dir / "N10_nrho1_order4_modal_barrier.json"),
                    help="modal reduced model document ('' skips K_red_modal)")
    ap.add_argument("--no-compare-raw", dest="compare_raw", action="store_false",
                    help="do not also design K_red and K_red_modal with balance=False")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "synthesis.json"))
    ns = ap.parse_args()
    G = mass_spring_damper(n_masses=ns.n_masses)
    W = paper_weights()
    models = {"K": G}
    if ns.reduced != "bt":
        models["K_red"] = load_system(ns.reduced).system
    else:
        from lpv_reduction_ros.core.reduction import balanced_truncation
        t0 = time.perf_counter()
        models["K_red"] = balanced_truncation(G, 4).reduced
        print(f"balanced truncation stand-in: {time.perf_counter() - t0:.1f} s", flush=True)
    if ns.modal:
        models["K_red_modal"] = load_system(ns.modal).system
    out = {"machine": platform.platform(), "python": platform.python_version(), "n_masses": ns.n_masses,
           "load_average_at_start": list(os.getloadavg()),
           "weights": W.to_dict(), "synthesis": {}, "simulation": {}}
    controllers = {}
    runs = [(name, m, True) for name, m in models.items()]
    if ns.compare_raw:
        runs += [(name, m, False) for name, m in models.items() if name != "K"]
    for name, m, balance in runs:
        key = name if balance else f"{name} (balance=False)"
        t0 = time.perf_counter()
        try:
            res = synthesise_lpv(mixed_sensitivity_plant(m, W), n_meas=m.ny, n_ctrl=m.nu,
                                 options=SynthesisOptions(balance=balance))
        except LPVError as exc:
            wall = time.perf_counter() - t0
            out["synthesis"][key] = {"wall_time": wall, "design_order": m.nx, "failed": f"{type(exc).__name__}: {exc}"}
            print(f"{key}: order {m.nx}, FAILED after {wall:.1f} s: {type(exc).__name__}: {str(exc)[:300]}", flush=True)
            continue
        wall = time.perf_counter() - t0
        if balance:
            controllers[name] = res.controller
        out["synthesis"][key] = {"wall_time": wall, "timings": res.timings, "gamma_opt": res.gamma_opt,
                                 "gamma_design": res.gamma_design, "certified_bound_design": res.bound.gamma,
                                 "design_order": m.nx, "stats": {k: dict(v.__dict__) for k, v in res.stats.items()}}
        print(f"{key}: order {m.nx}, synthesis {wall:.1f} s {({k: round(v, 2) for k, v in res.timings.items()})}, "
              f"gamma_opt {res.gamma_opt:.4f}, certified {res.bound.gamma:.4f}, "
              f"step two by {res.stats['step2_controller'].solver}", flush=True)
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
