"""Where the Riccati route's time goes: Hessian-vector products, Newton steps and time per phase and stage.

``certified_l2_bound(G, method="riccati")`` of the benchmark chain (N masses, n_rho parameters) in
this process, with counters wrapped around the analysis barrier's products
(``AnalysisLinearization.hvp``), linearisations and values, attributed to the part of the route
running: phase one, the start (``minimal_gamma`` of the start point, re-centring, ``central_mu``),
each barrier stage of the gamma path (stage boundaries from the ``progress`` callback) and the
final certificate (bisection and numpy check). ``--variant`` selects ``RiccatiSettings``
(:data:`VARIANTS`: the default and the earlier ones, so old and new compare in one session).
CPU time (``time.process_time``) and wall time with the load; prints a table and, with ``--save``,
merges the run into ``bench/results/riccati_stages.json`` (keyed by case and variant).

Usage::

    nice -n 10 .venv/bin/python bench/bench_riccati_stages.py --n 50 --n-rho 10 --variant default revision8 [--save]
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

#: RiccatiSettings keyword arguments per variant name ("default": the package's defaults)
VARIANTS = {
    "default": {},
    "revision8": {"cg_carry": False, "structured_products": False},
    "revision6": {"cg_carry": False, "structured_products": False, "centring": None, "cg_memory": 0, "phase_one_depth": 1e-3},
}


def _run(N: int, n_rho: int, variant: str) -> dict:
    import numpy as np

    from lpv_reduction_ros.core import mass_spring_damper
    from lpv_reduction_ros.core.analysis import certified_l2_bound
    from lpv_reduction_ros.core.analysis import riccati as route
    from lpv_reduction_ros.core.analysis.riccati_barrier import AnalysisLinearization
    from lpv_reduction_ros.core.kyp.barrier import GapBarrier

    kwargs = VARIANTS[variant]
    settings = route.RiccatiSettings(**kwargs)
    rows: dict[str, dict] = {}
    where = ["setup"]

    def row(name: str) -> dict:
        return rows.setdefault(name, {"part": name, "products": 0, "products_cpu": 0.0, "linearizations": 0,
                                      "linearizations_cpu": 0.0, "values": 0, "values_cpu": 0.0, "newton_steps": 0,
                                      "cpu": 0.0, "mu": None})

    def counted(fn, key):
        def wrapper(*a, **k):
            r = row(where[0])
            r[key] += 1
            t = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                r[key + "_cpu"] += time.process_time() - t
        return wrapper

    def phase(fn, name):
        def wrapper(*a, **k):
            old = where[0]
            where[0] = name
            t = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                row(name)["cpu"] += time.process_time() - t
                where[0] = old
        return wrapper

    AnalysisLinearization.hvp = counted(AnalysisLinearization.hvp, "products")
    AnalysisLinearization.__init__ = counted(AnalysisLinearization.__init__, "linearizations")
    GapBarrier.value = counted(GapBarrier.value, "values")
    route._phase_one = phase(route._phase_one, "phase one")
    route.central_mu = phase(route.central_mu, "start (central_mu)")
    route.riccati_certificate = phase(route.riccati_certificate, "final certificate")
    stage_t = [None]
    orig_follow = route.follow_path

    def follow(*a, **k):
        if where[0] == "phase one":     # phase one's own path: counted as phase one
            return orig_follow(*a, **k)
        where[0] = "stage 0"
        stage_t[0] = time.process_time()
        try:
            return orig_follow(*a, **k)
        finally:
            where[0] = "after path"
    route.follow_path = follow

    def progress(rec):
        r = row(where[0])
        r["newton_steps"], r["mu"], r["objective"] = rec.iterations, rec.mu, rec.objective
        now = time.process_time()
        r["cpu"] = now - stage_t[0]
        stage_t[0] = now
        where[0] = f"stage {rec.stage + 1}"

    G = mass_spring_damper(n_masses=N, n_rho=n_rho)
    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    b = certified_l2_bound(G, method="riccati", riccati=settings, progress=progress)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    parts = list(rows.values())
    products = sum(r["products"] for r in parts)
    return {"N": N, "n_rho": n_rho, "variant": variant, "settings": kwargs, "gamma": float(b.gamma),
            "max_eigenvalue": float(b.max_eigenvalue), "margin": float(b.margin),
            "verified": bool(np.isfinite(b.max_eigenvalue) and b.max_eigenvalue < -b.margin),
            "newton_steps": int(b.solver.iterations), "products": products,
            "products_cpu": sum(r["products_cpu"] for r in parts), "wall": wall, "cpu": cpu,
            "load": [load0, os.getloadavg()[0]], "parts": parts}


def _print(res: dict) -> None:
    print(f"N = {res['N']}, n_rho = {res['n_rho']}, variant {res['variant']}: bound {res['gamma']:.7f} "
          f"(check {res['max_eigenvalue']:.2e}, verified {res['verified']}), {res['products']} products "
          f"({res['products_cpu']:.1f} s CPU in them), {res['newton_steps']} Newton steps, CPU {res['cpu']:.1f} s, "
          f"wall {res['wall']:.1f} s, load {res['load'][0]:.2f}-{res['load'][1]:.2f}")
    for r in res["parts"]:
        per = 1e3 * r["products_cpu"] / r["products"] if r["products"] else 0.0
        mu = f"{r['mu']:.2e}" if r["mu"] is not None else ""
        print(f"  {r['part']:<20} mu {mu:>9} steps {r['newton_steps']:>3} products {r['products']:>5} "
              f"({per:5.1f} ms) lin {r['linearizations']:>4} ({r['linearizations_cpu']:5.1f} s) "
              f"values {r['values']:>4} ({r['values_cpu']:5.1f} s) CPU {r['cpu']:6.1f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--n-rho", type=int, default=10)
    ap.add_argument("--variant", nargs="+", default=["default"], choices=sorted(VARIANTS))
    ap.add_argument("--save", action="store_true", help="merge into bench/results/riccati_stages.json")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(_run(args.n, args.n_rho, args.child)))
        return 0
    import subprocess
    for variant in args.variant:
        # one fresh process per variant (the counters patch the classes)
        out = subprocess.run([sys.executable, __file__, "--n", str(args.n), "--n-rho", str(args.n_rho), "--child", variant],
                             capture_output=True, text=True, env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
        if out.returncode != 0:
            print(out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"exit {out.returncode}")
            return 1
        res = json.loads(out.stdout.strip().splitlines()[-1])
        _print(res)
        if args.save:
            path = RESULTS / "riccati_stages.json"
            data = json.loads(path.read_text()) if path.exists() else {}
            data[f"N{args.n}_nrho{args.n_rho}_{variant}"] = res
            path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
