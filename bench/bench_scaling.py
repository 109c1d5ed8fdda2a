"""Automatic scaling of the reduction (docs/reduction.md, "Badly scaled models"), measured.

1. Whether :func:`equilibrate` leaves the benchmark alone (the identity) for N = 3 ... 100 and
   n_rho = 1, 2, 10, and the quarter car (it does not).
2. Eight badly scaled three-state one-parameter models (input gain, output gain, state units,
   channel units far from 1; test/test_reduction_rational.py's generator): the structured Gramians'
   solver statuses and an order-2 affine reduction (maxit 5): certified bound, frozen lower bound,
   wall and CPU time, or the error. On the main branch before the scaling, five of the eight failed
   (docs/reduction.md lists which).

Writes bench/results/scaling.json and prints every figure with the machine load.

    .venv/bin/python bench/bench_scaling.py
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "test"))

from lpv_reduction_ros.core import mass_spring_damper  # noqa: E402
from lpv_reduction_ros.core.errors import LPVError  # noqa: E402
from lpv_reduction_ros.core.quarter_car import quarter_car  # noqa: E402
from lpv_reduction_ros.core.reduction import FixedStructureReductor  # noqa: E402
from lpv_reduction_ros.core.reduction.balanced import structured_gramians  # noqa: E402
from lpv_reduction_ros.core.reduction.scaling import equilibrate  # noqa: E402
from test_reduction_rational import badly_scaled  # noqa: E402

#: (input gain, output gain, state units, channel unit)
CASES = [(1e3, 1.0, (1, 1, 1), 1.0), (1e4, 1.0, (1, 1, 1), 1.0), (100, 100, (1, 1, 1), 1.0), (1, 1, (1e-3, 1, 1e3), 1.0),
         (100, 1, (1, 1, 1), 1e4), (100, 1, (1, 1, 1), 1e-4), (1, 1e-4, (1, 1, 1), 1e3), (100, 1, (1e3, 1, 1e-3), 1.0)]


def _model(gain, out, states, channel):
    G = badly_scaled(gain, states)
    G = G.replace(Cy=out * G.Cy, Dyw=out * G.Dyw, Dyu=out * G.Dyu)
    return G.change_coordinates(np.eye(G.nx), channel * np.eye(G.nw))


def main() -> None:
    load = os.getloadavg()
    out = {"load_start": load, "benchmark_identity": {}, "cases": []}
    for n in (3, 10, 25, 50, 100):
        for r in (1, 2, 10):
            if r <= n:
                out["benchmark_identity"][f"N={n},n_rho={r}"] = equilibrate(mass_spring_damper(n_masses=n, n_rho=r)).is_identity()
    out["quarter_car_identity"] = equilibrate(quarter_car()).is_identity()
    print("benchmark identity:", all(out["benchmark_identity"].values()), "quarter car identity:", out["quarter_car_identity"])
    for gain, og, states, ch in CASES:
        G = _model(gain, og, states, ch)
        row = {"input_gain": gain, "output_gain": og, "state_units": list(states), "channel_unit": ch}
        t, c = time.perf_counter(), time.process_time()
        try:
            row["gramian_status"] = list(structured_gramians(G).solver_status)
            r = FixedStructureReductor(G).reduce(2, structure="affine", maxit=5, frozen_points=11)
            row.update(bound=r.bound.gamma, frozen_lower=r.frozen_error.max, status=r.bound.solver.status)
        except LPVError as exc:
            row["error"] = f"{type(exc).__name__}: {str(exc)[:300]}"
        row.update(wall=time.perf_counter() - t, cpu=time.process_time() - c, load=os.getloadavg()[0])
        out["cases"].append(row)
        print({k: v for k, v in row.items() if k != "gramian_status"})
    out["load_end"] = os.getloadavg()
    path = ROOT / "bench" / "results" / "scaling.json"
    path.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    print("wrote", path, "load", out["load_start"], "->", out["load_end"])


if __name__ == "__main__":
    main()
