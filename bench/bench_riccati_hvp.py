"""CPU time of one Hessian-vector product of the analysis barrier: generic against factored form.

The Riccati route's truncated Newton steps spend most of their time in Hessian-vector products
(docs/analysis.md, "The Riccati route with several parameters"). For the benchmark chain with N
masses and n_rho parameters this builds the barrier at the route's starting point (after phase one
where needed, re-centred), checks that the generic product (``kyp.barrier.Linearization.hvp``) and
the factored one (``analysis.riccati_barrier.AnalysisLinearization.hvp``) agree, and times both in
the same process (one BLAS thread, CPU time, median of repeats), so their ratio is comparable on a
loaded machine. Prints a table and writes ``bench/results/riccati_hvp.json`` and ``.md``.

Usage::

    .venv/bin/python bench/bench_riccati_hvp.py [--n 25 50 100] [--n-rho 1 10] [--repeats 7]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
RESULTS = REPO / "bench" / "results"


def _start_point(N: int, n_rho: int):
    import numpy as np

    from lpv_reduction_ros.core import mass_spring_damper
    from lpv_reduction_ros.core.analysis import riccati as route
    from lpv_reduction_ros.core.analysis.certificate import Scaling
    from lpv_reduction_ros.core.kyp import LMIFamily

    msys = mass_spring_damper(n_masses=N, n_rho=n_rho).merged()
    settings = route.RiccatiSettings()
    fam, y, how = route._start(msys)
    if how == "phase_one":
        y, _ = route._phase_one(msys, settings)
        fam = LMIFamily.for_system(msys)
    y = np.array(y, dtype=float)
    y[fam.i_gamma] = route.START_GAMMA_FACTOR * route.minimal_gamma(fam, y, rel_tol=1e-3)
    scaling = Scaling(T=np.eye(msys.nx), S=[np.eye(b.size) for b in msys.blocks])
    _, fam, y, _ = route._recentre(msys, fam, y, scaling)
    return fam, y


def _cpu(f, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.process_time()
        f()
        times.append(time.process_time() - t)
    return sorted(times)[len(times) // 2]


def run_case(N: int, n_rho: int, repeats: int) -> dict:
    import numpy as np
    from threadpoolctl import threadpool_limits

    from lpv_reduction_ros.core.analysis.riccati_barrier import AnalysisBarrier
    from lpv_reduction_ros.core.kyp import GapBarrier

    with threadpool_limits(limits=1, user_api="blas"):
        fam, y = _start_point(N, n_rho)
        scale, mu = float(y[fam.i_gamma]), 1e-3
        generic = GapBarrier(fam, objective=fam.i_gamma, scale=scale, penalty=1.0).linearize(y, mu)
        factored = AnalysisBarrier(fam, objective=fam.i_gamma, scale=scale, penalty=1.0).linearize(y, mu)
        v = np.random.default_rng(0).standard_normal(fam.p)
        h1, h2, h3 = generic.hvp(v), factored.hvp_dense(v), factored.hvp_structured(v)
        rel = float(np.linalg.norm(h1 - h2) / np.linalg.norm(h1))
        rel_s = float(np.linalg.norm(h3 - h2) / np.linalg.norm(h2))
        t_generic = _cpu(lambda: generic.hvp(v), repeats)
        t_factored = _cpu(lambda: factored.hvp_dense(v), repeats)
        t_structured = _cpu(lambda: factored.hvp_structured(v), repeats)
    return {"N": N, "n_rho": n_rho, "nx": fam.nx, "q": fam.q, "variables": fam.p, "lmi_order": fam.NL,
            "generic_ms": 1e3 * t_generic, "factored_ms": 1e3 * t_factored, "ratio": t_generic / t_factored,
            "structured_ms": 1e3 * t_structured, "structured_ratio": t_factored / t_structured,
            "relative_difference": rel, "structured_difference": rel_s, "load": os.getloadavg()[0]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[25, 50, 100])
    ap.add_argument("--n-rho", type=int, nargs="+", default=[1, 10])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    print(f"bench_riccati_hvp: load {os.getloadavg()[0]:.2f}, {os.cpu_count()} cores", flush=True)
    rows = []
    for N in args.n:
        for n_rho in args.n_rho:
            r = run_case(N, n_rho, args.repeats)
            print(json.dumps(r), flush=True)
            rows.append(r)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "riccati_hvp.json").write_text(json.dumps(rows, indent=1) + "\n")
    lines = ["# One Hessian-vector product of the analysis barrier (`bench/bench_riccati_hvp.py`)", "",
             "CPU time (one BLAS thread, median of repeats) at the Riccati route's re-centred starting point; "
             "generic = `kyp.barrier.Linearization.hvp`, factored = `analysis.riccati_barrier.AnalysisLinearization.hvp_dense` "
             "(engine revision 8), structured = `AnalysisLinearization.hvp_structured` (revision 9's default), "
             "all in the same process; differences relative to the generic / the factored product; "
             "load = 1-min load average after the case (2 cores, shared machine).", "",
             "| N | n_rho | nx | q | variables | LMI order | generic | factored | ratio | rel. difference "
             "| structured | factored / structured | rel. difference | load |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['N']} | {r['n_rho']} | {r['nx']} | {r['q']} | {r['variables']} | {r['lmi_order']} | "
                     f"{r['generic_ms']:.1f} ms | {r['factored_ms']:.1f} ms | {r['ratio']:.2f} | "
                     f"{r['relative_difference']:.1e} | {r['structured_ms']:.1f} ms | {r['structured_ratio']:.2f} | "
                     f"{r['structured_difference']:.1e} | {r['load']:.1f} |")
    (RESULTS / "riccati_hvp.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
