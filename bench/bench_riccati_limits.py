"""The Riccati route's limits (docs/analysis.md, "Limits"), measured against the SDP route.

1. A small-gain error system: the balanced-truncation error of order 8 of the N = 10 chain
   (28 states). The Riccati route with its default 50 Newton iterations per stage and with 400,
   against the SDP.
2. A badly controllable model: a dense random 60-state, three-parameter MIMO model
   (test/test_riccati_route.py's generator): the Riccati route cannot start, and the condition
   number of its controllability Gramian.

Writes bench/results/riccati_limits.json and prints every figure with the machine load.

    .venv/bin/python bench/bench_riccati_limits.py
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import scipy.linalg as sla

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "test"))

from lpv_reduction_ros.core import mass_spring_damper  # noqa: E402
from lpv_reduction_ros.core.analysis import certified_l2_bound  # noqa: E402
from lpv_reduction_ros.core.analysis.riccati import RiccatiSettings  # noqa: E402
from lpv_reduction_ros.core.errors import LPVError  # noqa: E402
from lpv_reduction_ros.core.interconnections import difference  # noqa: E402
from lpv_reduction_ros.core.reduction import balanced_truncation  # noqa: E402
from lpv_reduction_ros.core.reduction.starts import refactor_affine  # noqa: E402


def _timed(label, fn, rows):
    t = time.perf_counter()
    try:
        value = f"{fn().gamma:.4g}"
    except LPVError as exc:
        value = f"{type(exc).__name__}: {exc}"[:160]
    row = {"case": label, "result": value, "time_s": round(time.perf_counter() - t, 1), "load": os.getloadavg()[0]}
    print(json.dumps(row), flush=True)
    rows.append(row)


def main() -> int:
    from test_riccati_route import random_mimo_lft

    rows: list[dict] = []
    print(f"load {os.getloadavg()[0]:.2f}", flush=True)
    G = mass_spring_damper(n_masses=10, n_rho=1).merged()
    E = difference(G, refactor_affine(balanced_truncation(G, 8).reduced)).merged()
    _timed("BT order-8 error, riccati (default: 50 Newton iterations per stage)", lambda: certified_l2_bound(E, method="riccati"), rows)
    _timed("BT order-8 error, riccati (400 Newton iterations per stage)",
           lambda: certified_l2_bound(E, method="riccati", riccati=RiccatiSettings(newton_iterations=400)), rows)
    _timed("BT order-8 error, sdp", lambda: certified_l2_bound(E, method="sdp"), rows)
    M = random_mimo_lft(np.random.default_rng(5), 60).merged()
    W = sla.solve_continuous_lyapunov(M.A, -np.hstack([M.Bw, M.Bu]) @ np.hstack([M.Bw, M.Bu]).T)
    rows.append({"case": "random 60-state MIMO: controllability Gramian condition", "result": f"{np.linalg.cond(W):.2g}"})
    print(json.dumps(rows[-1]), flush=True)
    _timed("random 60-state MIMO, riccati", lambda: certified_l2_bound(M, method="riccati"), rows)
    out = ROOT / "bench" / "results" / "riccati_limits.json"
    out.write_text(json.dumps({"rows": rows}, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
