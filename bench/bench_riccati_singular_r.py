"""The Riccati route where its path ends near a singular ``R`` (docs/analysis.md, "Limits"; issue 11).

For the error systems ``E = G - G_red`` of the saved ten-parameter order-4 lft models
(``bench/results/models/N10_nrho10_order4_<variant>.json``, N = 10, n_rho = 10) this runs

- ``certified_l2_bound(E, method="riccati")`` with the default settings and with engine revision 13's
  (``final_gamma_raises=()``, ``keep_failed_recentring=True``): the bound or the error, CPU seconds;
- the numpy re-check of the default run's certificate (``bound_from_certificate``);
- at the path's end point (recorded by wrapping the route's private ``_final_point``; the route
  itself is not changed) and at every stage's re-centring (wrapping ``recentre_step``): the
  smallest eigenvalue of ``-R`` and its condition number, the largest entry of the Hamiltonian,
  the asymmetry of the Riccati solutions against the tolerance of ``kyp.riccati``, before and
  after the re-centring;
- with ``--sdp``: the SDP route's bound (about 130 s CPU per variant); ``--sdp-only``: only that;
- ``--reduction-starts K``: instead, the ten-parameter order-4 lft reduction with bench_nrho10_limit.py's
  settings and ``starts=K`` (its bound, CPU and wall time, every start's log with its error, if any;
  key ``reduction_starts<K>``; 5-10 minutes of CPU).

Prints every figure with the load average and writes ``bench/results/riccati_singular_r.json``.

    nice -n 10 .venv/bin/python bench/bench_riccati_singular_r.py [--variants NAME ...] [--sdp | --sdp-only]
    nice -n 10 .venv/bin/python bench/bench_riccati_singular_r.py --reduction-starts 3
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from scipy.linalg import cho_solve, lapack, schur  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from lpv_reduction_ros.core import difference, mass_spring_damper  # noqa: E402
from lpv_reduction_ros.core.analysis import RiccatiSettings, bound_from_certificate, certified_l2_bound  # noqa: E402
from lpv_reduction_ros.core.analysis import riccati as route  # noqa: E402
from lpv_reduction_ros.core.document import atomic_write_text, load_system  # noqa: E402
from lpv_reduction_ros.core.errors import LPVError  # noqa: E402
from lpv_reduction_ros.core.kyp import GapBarrier, LMIFamily  # noqa: E402

MODELS = REPO / "bench" / "results" / "models"
OUT = REPO / "bench" / "results" / "riccati_singular_r.json"
VARIANTS = ("lft_riccati", "lft_riccati_long", "lft_riccati_starts2")
REVISION_13 = RiccatiSettings(final_gamma_raises=(), keep_failed_recentring=True)


def kyp_figures(sys_, y) -> dict:
    """``-R``'s smallest eigenvalue and condition, ``max |H|``, the asymmetry of both Riccati solutions."""
    fam = LMIFamily.for_system(sys_)
    pt = fam.evaluate(y)
    nx = fam.nx
    R = pt.Fc[nx:, nx:]
    w = np.linalg.eigvalsh(-R)
    # the Hamiltonian as kyp.riccati.riccati_pair forms it in the barrier (R^-1 from the Cholesky factor of -R,
    # the same products): the asymmetries are rounding, so another order of the products gives other figures
    Ri = -cho_solve((np.linalg.cholesky(-R), True), np.eye(R.shape[0]))
    S, Q = pt.Fc[:nx, nx:], pt.Fc[:nx, :nx]
    RiS = Ri @ S.T
    As = pt.A - pt.B @ RiS
    H = np.empty((2 * nx, 2 * nx))
    H[:nx, :nx], H[:nx, nx:], H[nx:, :nx], H[nx:, nx:] = As, -(pt.B @ Ri @ pt.B.T), -(Q - S @ RiS), -As.T
    T, Z = schur(H, output="real")
    left = np.diag(T) < 0.0
    out = {"gamma": float(y[fam.i_gamma]), "riccati_test": GapBarrier(fam, objective=fam.i_gamma).state(y, 1.0) is not None,
           "min_eig_minus_R": float(w[0]), "cond_minus_R": float(w[-1] / w[0]),
           "max_abs_H": float(np.max(np.abs(H))), "axis_distance": float(np.min(np.abs(np.diag(T)))) / float(np.max(np.abs(H)))}
    for name, sel in (("X_min", left), ("X_max", ~left)):
        _, qs, *_ = lapack.dtrsen(sel.astype(np.int32), T, Z, job="N")
        X = np.linalg.solve(qs[:nx, :nx].T, qs[nx:, :nx].T).T
        out[f"{name}_asymmetry"] = float(np.max(np.abs(X - X.T)))
        # kyp.riccati's check: asymmetry above 1e-6 max(1, max |X|) counts as inaccurate
        out[f"{name}_tolerance"] = 1e-6 * max(1.0, float(np.max(np.abs(X))))
    return out


def error_system(name: str):
    K = load_system(MODELS / f"N10_nrho10_order4_{name}.json").system
    return difference(mass_spring_damper(n_masses=10, n_rho=10), K)


def run_sdp(E) -> dict:
    t = time.process_time()
    load = os.getloadavg()[0]
    gamma = certified_l2_bound(E, method="sdp").gamma
    return {"gamma": gamma, "cpu_s": round(time.process_time() - t, 1), "load_start": load, "load_end": os.getloadavg()[0]}


def run_variant(name: str, sdp: bool) -> dict:
    E = error_system(name)
    row: dict = {"variant": name, "load_start": os.getloadavg()[0]}
    for label, settings in (("revision_13", REVISION_13), ("default", RiccatiSettings())):
        t = time.process_time()
        try:
            b = certified_l2_bound(E, method="riccati", riccati=settings)
            # objective: the smallest gamma of the Riccati test for the final multipliers (minimal_gamma)
            row[label] = {"gamma": b.gamma, "newton": b.solver.iterations, "objective": b.solver.objective}
            if label == "default":
                again = bound_from_certificate(E, b.certificate, margin=b.margin)
                row[label]["recheck_gamma"] = again.gamma
                row[label]["recheck_max_eigenvalue"] = again.max_eigenvalue
        except LPVError as exc:
            row[label] = {"error": f"{type(exc).__name__}: {exc}"[:200]}
        row[label]["cpu_s"] = round(time.process_time() - t, 1)
        print(json.dumps({"variant": name, label: row[label]}), flush=True)
    # the figures at the end point and the stage re-centrings (revision 13 settings: the path is the same
    # up to where it failed)
    seen: dict = {"stages": [], "in_final": False}
    final, step = route._final_point, route.recentre_step

    def final_rec(msys, fam, y, scaling, raises):
        seen["in_final"] = True
        seen["end"] = (msys, np.array(y))
        try:
            work, _, y2, _ = route._recentre(msys, fam, y, scaling)
            seen["end_recentred"] = (work, np.array(y2))
        except LPVError:
            pass
        return final(msys, fam, y, scaling, raises)

    def step_rec(msys, fam, y, scaling):
        out = step(msys, fam, y, scaling)
        if not seen["in_final"]:
            seen["stages"].append((msys, np.array(y), out[0], np.array(out[2])))
        return out

    route._final_point, route.recentre_step = final_rec, step_rec
    try:
        certified_l2_bound(E, method="riccati")
    finally:
        route._final_point, route.recentre_step = final, step
    with threadpool_limits(limits=1, user_api="blas"):
        if "end" in seen:
            row["end_point"] = kyp_figures(*seen["end"])
        if "end_recentred" in seen:
            row["end_point_recentred"] = kyp_figures(*seen["end_recentred"])
        row["stages"] = []
        for msys, y, work, y2 in seen["stages"][1:]:  # the first is the start's re-centring
            rec = {"before": kyp_figures(msys, y), "after": kyp_figures(work, y2)}
            row["stages"].append(rec)
    if sdp:
        row["sdp"] = run_sdp(E)
        print(json.dumps({"variant": name, "sdp": row["sdp"]}), flush=True)
    row["load_end"] = os.getloadavg()[0]
    return row


def run_reduction(starts: int) -> dict:
    from bench.bench_nrho10_limit import BASE
    from lpv_reduction_ros.core.reduction import ENGINE_REVISION, FixedStructureReductor, ReductionSettings

    G = mass_spring_damper(n_masses=10, n_rho=10)
    settings = {**BASE, "starts": int(starts)}
    row: dict = {"settings": settings, "engine_revision": ENGINE_REVISION, "load_start": os.getloadavg()[0]}
    t, w = time.process_time(), time.perf_counter()
    try:
        r = FixedStructureReductor(G).reduce(4, settings=ReductionSettings(**settings))
        row.update(gamma=r.bound.gamma, max_eigenvalue=r.bound.max_eigenvalue, margin=r.bound.margin,
                   starts=r.timings["starts"], notes=list(r.synthesis.notes))
    except LPVError as exc:
        row["error"] = f"{type(exc).__name__}: {exc}"[:300]
    row.update(cpu_s=round(time.process_time() - t, 1), wall_s=round(time.perf_counter() - w, 1), load_end=os.getloadavg()[0],
               date=_dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%MZ"))
    print(json.dumps(row, default=str), flush=True)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    ap.add_argument("--sdp", action="store_true", help="also the SDP route (about 130 s CPU per variant)")
    ap.add_argument("--sdp-only", action="store_true", help="only the SDP route, merged into the variants' rows")
    ap.add_argument("--reduction-starts", type=int, default=0, help="only the lft reduction with this many starts")
    args = ap.parse_args(argv)
    if args.reduction_starts:
        row = run_reduction(args.reduction_starts)
        rows = _read_rows()
        rows[f"reduction_starts{args.reduction_starts}"] = row
        _write_rows(rows)
        return 0
    if args.sdp_only:
        for name in args.variants:
            sdp = run_sdp(error_system(name))
            print(json.dumps({"variant": name, "sdp": sdp}), flush=True)
            rows = _read_rows()
            rows.setdefault(name, {"variant": name})["sdp"] = sdp
            _write_rows(rows)
        return 0
    for name in args.variants:
        row = run_variant(name, args.sdp)
        row["date"] = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%MZ")
        # merged when written: an --sdp-only run may have written in the meantime
        rows = _read_rows()
        if not args.sdp and "sdp" in rows.get(name, {}):
            row["sdp"] = rows[name]["sdp"]
        rows[name] = row
        _write_rows(rows)
        print(f"{name}: revision 13 {row['revision_13']}, default {row['default']}; load {row['load_start']:.2f}-"
              f"{row['load_end']:.2f}", flush=True)
        for where in ("end_point", "end_point_recentred"):
            e = row.get(where, {})
            print(f"  {where}: Riccati test {'passes' if e.get('riccati_test') else 'fails'}, "
                  f"-R min eig {e.get('min_eig_minus_R', float('nan')):.3e} (cond {e.get('cond_minus_R', float('nan')):.2e}), "
                  f"max |H| {e.get('max_abs_H', float('nan')):.2e}, X_max asymmetry {e.get('X_max_asymmetry', float('nan')):.2e} "
                  f"(tolerance {e.get('X_max_tolerance', float('nan')):.2e})", flush=True)
        for k, st in enumerate(row["stages"]):
            a, b = st["before"], st["after"]
            print(f"  re-centring {k + 1}: -R min eig {a['min_eig_minus_R']:.2e}, X_max asymmetry {a['X_max_asymmetry']:.2e} -> "
                  f"{b['X_max_asymmetry']:.2e} (tolerance {b['X_max_tolerance']:.2e}), Riccati test after: "
                  f"{'passes' if b['riccati_test'] else 'fails'}", flush=True)
    return 0


def _read_rows() -> dict:
    return dict(json.loads(OUT.read_text()).get("rows", {})) if OUT.exists() else {}


def _write_rows(rows: dict) -> None:
    atomic_write_text(OUT, json.dumps({"rows": rows}, indent=1) + "\n")
    print(f"wrote {OUT}", flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
