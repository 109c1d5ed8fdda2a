"""Why the barrier method caps the multipliers: one barrier stage with and without the trace caps.

Usage::

    .venv/bin/python bench/bench_barrier_unbounded.py

On the modal start (real modal basis of ``A(0.1)`` of the balanced-truncation model, N=10,
n_rho=1, order 4) it runs Newton iterations of the barrier problem at ``mu = 1e-2`` in chunks of
100 and prints, after each chunk, the barrier value, gamma, the largest eigenvalues of ``X`` and
``D`` and the Newton decrement. Without caps ``X`` and ``D`` grow while gamma rises (the
barrier trades gamma for a larger log-det along an unbounded direction), then Newton stalls with a
large decrement; with the caps the decrement keeps falling. Writes
bench/results/barrier_unbounded.json.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lpv_reduction_ros.core import mass_spring_damper  # noqa: E402
from lpv_reduction_ros.core.analysis import certified_l2_bound  # noqa: E402
from lpv_reduction_ros.core.document import atomic_write_text  # noqa: E402
from lpv_reduction_ros.core.reduction import FixedStructureReductor, FixedStructureSynthesis  # noqa: E402
from lpv_reduction_ros.core.reduction.optimisers import joint_barrier as fs  # noqa: E402
from lpv_reduction_ros.core.reduction.optimisers import joint_barrier_terms as jbt  # noqa: E402
from lpv_reduction_ros.core.reduction.reductor import _modal_start, _refactor_affine, to_structure  # noqa: E402

MU = 1e-2
CHUNKS = 10
CHUNK = 100


def run(cap) -> list[dict]:
    G = mass_spring_damper(n_masses=10, n_rho=1)
    red = FixedStructureReductor(G)
    struct = to_structure(G, 4, "modal")
    start = _modal_start(_refactor_affine(red.baseline(4).reduced), struct, basis_delta=0.1)
    engine = FixedStructureSynthesis(red.plant, struct)
    b0 = certified_l2_bound(engine.closed_loop(start))
    m = engine.map
    # the engine's own start: preconditioned coordinates (X = I, D = I), caps, gamma raised
    packer, z, _ = fs.JointBarrierOptimiser().start(engine, struct.project(start.system_matrix()), b0, multiplier_cap=cap)
    fval = lambda zz: jbt.barrier_value(m, packer, zz, MU, b0.gamma)  # noqa: E731
    rows = []
    for k in range(1, CHUNKS + 1):
        z, _ = jbt.newton_stage(m, packer, z, MU, b0.gamma, maxit=CHUNK, fval=fval)
        _, Xc, Dc, _, gam = packer.unpack(z)
        _, g, H = jbt.barrier_parts(m, packer, z, MU, b0.gamma)
        # the decrement of the engine's step, at the smallest Levenberg-Marquardt weight
        decrement = jbt.shifted_newton_step(g, H, 1e-10)[1]
        row = {"multiplier_cap": cap, "iterations": k * CHUNK, "barrier_value": fval(z), "gamma": gam,
               "max_eig_X": float(np.linalg.eigvalsh(Xc)[-1]), "max_eig_D": float(max(np.linalg.eigvalsh(d)[-1] for d in Dc)),
               "newton_decrement": decrement}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def main() -> int:
    with threadpool_limits(limits=1, user_api="blas"):
        rows = run(None) + run(fs.MULTIPLIER_CAP)
    atomic_write_text(ROOT / "bench" / "results" / "barrier_unbounded.json", json.dumps({"mu": MU, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
