"""Where an N = 10, order-4 reduction's time goes: CPU time and exact Hessians per phase (issue 11).

Wraps the phases of ``FixedStructureReductor.reduce`` on the Riccati route (the baseline's and the
start's analyses, the optimiser's path, the warm final analysis) and counts the exact Hessians of
the Riccati-gap barrier in each; prints the reduction's wall and CPU time (without the imports), the
bound, the baseline's bound (asked for after the timed call: from engine revision 10 the modal
reduction does not compute it itself) and the path's stages. Compare CPU times on a loaded machine.

Run::

    nice -n 10 .venv/bin/python bench/bench_reduction_phases.py modal
    nice -n 10 .venv/bin/python bench/bench_reduction_phases.py affine
"""

from __future__ import annotations

import sys
import time

from threadpoolctl import threadpool_limits

from lpv_reduction_ros.core import mass_spring_damper
from lpv_reduction_ros.core.reduction import FixedStructureReductor, ReductionSettings
import lpv_reduction_ros.core.kyp.barrier as kyp_barrier
import lpv_reduction_ros.core.reduction.fixed_structure as fixed_structure
import lpv_reduction_ros.core.reduction.optimisers.riccati as riccati_optimiser
import lpv_reduction_ros.core.reduction.reductor as reductor


def main(argv: list[str]) -> int:
    structure = argv[0] if argv else "modal"
    count = {"hessians": 0}
    hessian = kyp_barrier.Linearization.hessian

    def counted(self):
        count["hessians"] += 1
        return hessian(self)

    kyp_barrier.Linearization.hessian = counted
    phases = []

    def wrap(module, name, label):
        f = getattr(module, name)

        def timed(*args, **kwargs):
            c0, w0, h0 = time.process_time(), time.perf_counter(), count["hessians"]
            out = f(*args, **kwargs)
            phases.append((label, time.process_time() - c0, time.perf_counter() - w0, count["hessians"] - h0))
            return out

        setattr(module, name, timed)

    wrap(reductor, "baseline_bound", "analysis (baseline or start)")
    wrap(reductor, "start_bound", "start bound")
    wrap(riccati_optimiser, "follow_path", "optimiser path")
    wrap(fixed_structure, "warm_riccati_bound", "warm final analysis")
    G = mass_spring_damper(n_masses=10, n_rho=1)
    settings = ReductionSettings(structure=structure, method="riccati", maxit=60, schedule="auto")
    c0, w0 = time.process_time(), time.perf_counter()
    with threadpool_limits(limits=2, user_api="blas"):
        r = FixedStructureReductor(G).reduce(4, settings=settings)
    wall, cpu, hessians = time.perf_counter() - w0, time.process_time() - c0, count["hessians"]
    print(f"{structure}4: reduce wall {wall:.2f} s, CPU {cpu:.2f} s, {hessians} exact Hessians; bound {r.bound.gamma:.8g}")
    for label, c, w, h in phases:
        print(f"  {label:30s} CPU {c:5.2f} s  wall {w:5.2f} s  Hessians {h}")
    c1 = time.process_time()
    base = r.baseline_bound.gamma
    print(f"baseline bound {base:.8g} (CPU {time.process_time() - c1:.2f} s after the call; "
          f"timings {({k: round(v, 2) for k, v in r.timings.items() if isinstance(v, float)})})")
    print("stages (stage, Newton steps, certified):", [(h.stage, h.iteration, round(h.certified, 7)) for h in r.history])
    print("notes:", list(r.synthesis.notes))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
