"""What limits the ten-parameter order-4 reduction (issue 11: certified bound <= 0.10): the model or the certificate.

For the chain with N = 10 masses and one parameter per spring (n_rho = 10) each variant (``--variants``;
ReductionSettings of the ``lft`` structure, order 4) is reduced by ``FixedStructureReductor`` (its certified
bound, verified in numpy, and CPU time), its model is saved as
``bench/results/models/N10_nrho10_order4_<variant>.json``, and the error system ``E = G - G_red`` is measured:

- ``channels``: the reduced model's Delta channels per parameter, and how many of them are used
  (a channel is used when both its input column ``[Bw; Dyw]`` and its output row ``[Cv, Dvu]`` are
  nonzero; an unused one is a bilinear pair at zero, where the optimiser's gradient vanishes);
- ``frozen``: the largest frozen H-infinity norm of ``E`` over all ``2^10`` vertices of the box and
  ``--interior`` random interior points (a lower bound of the induced L2 gain);
- ``time_varying``: ``core.tightness.time_varying_lower_bound`` (default settings: 64 candidate
  deltas, a random subset of the 1024 vertices) and with every vertex a candidate (``max_candidates
  = 1025``): lower bounds of the gain under arbitrarily fast variation;
- ``dg``: the reduction's certified D/G bound (the D/G multipliers are full blocks per parameter,
  ``D_j`` symmetric, ``G_j`` skew), its numpy check, and how far from diagonal its ``D_j`` are;
- ``one_parameter``: the certified D/G bound of ``E`` with the ten parameters made one
  (``delta_1 = ... = delta_10``, one repeated block of all channels). Any quadratic multiplier valid on
  the whole box (D/G, or the full-block S-procedure with couplings between parameters) is valid on
  that diagonal, and for one repeated real parameter D/G is the whole class (a matrix quadratic
  nonnegative on ``[-1, 1]`` is ``(1 - delta^2) D`` plus a sum of squares, and the squares only add
  a positive semidefinite term to the LMI), so with a constant Lyapunov matrix no multiplier class
  certifies this ``E`` below this value. A lower bound of the certificate, not of the gain.

Prints the figures and writes ``bench/results/nrho10_limit.json`` (keyed by variant; ``--merge`` keeps other
variants' rows) and ``bench/results/nrho10_limit.md``, with the load average.

Usage::

    nice -n 10 .venv/bin/python bench/bench_nrho10_limit.py [--variants NAME ...] [--interior 600] [--no-all-vertices] [--merge]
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

from lpv_reduction_ros.core import difference, mass_spring_damper  # noqa: E402
from lpv_reduction_ros.core.analysis import certified_l2_bound, frozen_hinf_grid  # noqa: E402
from lpv_reduction_ros.core.document import atomic_write_text  # noqa: E402
from lpv_reduction_ros.core.lft import Block, LFTSystem  # noqa: E402
from lpv_reduction_ros.core.tightness import TightnessSettings, time_varying_lower_bound  # noqa: E402

MODELS = REPO / "bench" / "results" / "models"
RESULTS = REPO / "bench" / "results"
#: bench_scale.py's lft4 settings, and variants of them (ReductionSettings overrides)
BASE = {"structure": "lft", "method": "riccati", "maxit": 60, "schedule": "adaptive"}
VARIANTS = {
    "lft_riccati": {},
    # the adaptive schedule run until a stage gains < 1e-5 (default stage_gain_tol 3e-3)
    "lft_riccati_long": {"stage_gain_tol": 1e-5, "tol": 1e-6},
    # a second start: the frozen balancing projection at delta = -1 (all parameters)
    "lft_riccati_starts2": {"starts": 2},
    # five channels per parameter (default 4 = the order)
    "lft5_riccati": {"channels": 5},
}


def channel_use(K: LFTSystem) -> list[dict]:
    """Per parameter: the reduced model's channels and how many are used (nonzero in and out)."""
    offs = np.cumsum([0] + [b.size for b in K.blocks])
    out = []
    for j, b in enumerate(K.blocks):
        s = slice(offs[j], offs[j + 1])
        col = np.linalg.norm(np.vstack([K.Bw[:, s], K.Dyw[:, s]]), axis=0)
        row = np.linalg.norm(np.hstack([K.Cv[s], K.Dvu[s]]), axis=1)
        out.append({"parameter": b.parameter, "channels": b.size, "used": int(np.sum((col > 0) & (row > 0))),
                    "gain": float(np.max(col * row, initial=0.0))})
    return out


def one_parameter(E: LFTSystem) -> LFTSystem:
    """``E`` (merged) with every parameter made the first one: one repeated block of all channels."""
    p0 = E.parameters[0]
    if any((p.center, p.half_width) != (p0.center, p0.half_width) for p in E.parameters):
        raise ValueError("the parameters have different boxes")
    return LFTSystem(A=E.A, Bw=E.Bw, Bu=E.Bu, Cv=E.Cv, Dvw=E.Dvw, Dvu=E.Dvu, Cy=E.Cy, Dyw=E.Dyw, Dyu=E.Dyu,
                     parameters=(p0,), blocks=(Block(p0.name, E.nw),))


def measure(name: str, *, interior: int, all_vertices: bool) -> dict:
    from lpv_reduction_ros.core.document import save_system
    from lpv_reduction_ros.core.reduction import ENGINE_REVISION, FixedStructureReductor, ReductionSettings

    G = mass_spring_damper(n_masses=10, n_rho=10)
    settings = ReductionSettings(**{**BASE, **VARIANTS[name]})
    row: dict = {"variant": name, "settings": {**BASE, **VARIANTS[name]}, "engine_revision": ENGINE_REVISION,
                 "load": [os.getloadavg()[0]]}
    t, w = time.process_time(), time.perf_counter()
    r = FixedStructureReductor(G).reduce(4, settings=settings)
    row["reduction"] = {"gamma": r.bound.gamma, "max_eigenvalue": r.bound.max_eigenvalue, "margin": r.bound.margin,
                        "verified": bool(r.bound.max_eigenvalue < -r.bound.margin), "baseline_bound": r.baseline_bound.gamma,
                        "starts": [{k: v for k, v in e.items() if k != "error"} for e in r.timings["starts"]],
                        "notes": list(r.synthesis.notes), "cpu": time.process_time() - t, "wall": time.perf_counter() - w}
    K = r.reduced
    save_system(MODELS / f"N10_nrho10_order4_{name}.json", K, kind="reduced_model", name=f"N10_nrho10_order4_{name}",
                provenance={"certified_bound": r.bound.gamma, "frozen_lower_bound": float(r.frozen_error.max),
                            "settings": row["settings"], "engine_revision": ENGINE_REVISION,
                            "written_by": "bench/bench_nrho10_limit.py"})
    E = difference(G, K).merged()
    P = E.parameters
    c = np.array([p.center for p in P])
    h = np.array([p.half_width for p in P])
    k = len(P)
    row["channels"] = channel_use(K)
    t = time.process_time()
    verts = np.array([[(i >> j) & 1 for j in range(k)] for i in range(2 ** k)]) * 2.0 - 1.0
    fv = frozen_hinf_grid(E, c + h * verts)
    pts = np.random.default_rng(1).uniform(-1.0, 1.0, (interior, k))
    fi = frozen_hinf_grid(E, c + h * pts)
    row["frozen"] = {"vertices_max": float(fv.values.max()), "at": verts[int(fv.values.argmax())].tolist(),
                     "interior_max": float(fi.values.max()), "interior_points": interior,
                     "reductor_grid": float(r.frozen_error.max), "cpu": time.process_time() - t}
    frozen = fv if fv.values.max() >= fi.values.max() else fi
    cert = r.bound.certificate
    offdiag = [float(np.linalg.norm(D - np.diag(np.diag(D))) / np.linalg.norm(D)) for D in cert.D]
    row["dg"] = {"gamma": r.bound.gamma, "block_sizes": [int(D.shape[0]) for D in cert.D],
                 "D_offdiagonal_fraction_max": max(offdiag), "G_nonzero_blocks": int(sum(np.any(Gj != 0) for Gj in cert.G))}
    t = time.process_time()
    one = certified_l2_bound(one_parameter(E), method="riccati")
    row["one_parameter"] = {"gamma": one.gamma, "max_eigenvalue": one.max_eigenvalue, "cpu": time.process_time() - t}
    tv = {}
    for label, cands in (("default", 64), ("all_vertices", 2 ** k + 1)) if all_vertices else (("default", 64),):
        t = time.process_time()
        res = time_varying_lower_bound(E, settings=TightnessSettings(max_candidates=cands), frozen=frozen)
        tv[label] = {"lower_bound": res.lower_bound, "candidates": cands, "cpu": time.process_time() - t}
    row["time_varying"] = tv
    row["load"].append(os.getloadavg()[0])
    best_lower = max(row["frozen"]["vertices_max"], row["frozen"]["interior_max"], *(v["lower_bound"] for v in tv.values()))
    if not best_lower <= r.bound.gamma * (1 + 1e-6) or not one.gamma <= r.bound.gamma * (1 + 1e-6):
        raise RuntimeError(f"{name}: lower bound {best_lower} or one-parameter certificate {one.gamma} above the D/G bound {r.bound.gamma}")
    row["date"] = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    return row


def table(rows: dict) -> str:
    lines = ["# The ten-parameter order-4 reduction: model or certificate (`bench/bench_nrho10_limit.py`)", "",
             "Chain N = 10, n_rho = 10, structure `lft`, order 4, `E = G - G_red`. certified: the reduction's D/G bound "
             "(verified in numpy; check = largest eigenvalue of the LMI, below -margin), its CPU time (reduction only); "
             "channels used: per parameter, of the reduced model's channels per parameter; frozen: largest frozen "
             "H-infinity norm over all 1024 vertices / random interior points; time-varying: "
             "`time_varying_lower_bound` with 64 candidate deltas (default) / all 1024 vertices; one parameter: the D/G "
             "bound of E with delta_1 = ... = delta_10 (no quadratic multiplier valid on the box certifies E below it with "
             "a constant Lyapunov matrix); load = 1-min load average at start/end (2 cores, shared).", "",
             "| variant | settings beyond bench_scale's lft4 | certified | check | CPU | channels used / per parameter "
             "| frozen (vertices / interior) | time-varying (64 / all vertices) | one parameter | certified / best lower "
             "| load | engine | date |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in sorted(rows.items()):
        used = ",".join(str(c["used"]) for c in r["channels"])
        tv = r["time_varying"]
        tvs = " / ".join(f"{tv[k]['lower_bound']:.5f}" for k in ("default", "all_vertices") if k in tv)
        best = max(r["frozen"]["vertices_max"], r["frozen"]["interior_max"], *(v["lower_bound"] for v in tv.values()))
        red = r["reduction"]
        extra = ", ".join(f"{k}={v}" for k, v in VARIANTS.get(name, {}).items()) or "-"
        lines.append(f"| {name} | {extra} | {red['gamma']:.7f} | {red['max_eigenvalue']:.1e} | {red['cpu']:.1f} s | "
                     f"{used} / {r['channels'][0]['channels']} | {r['frozen']['vertices_max']:.5f} / {r['frozen']['interior_max']:.5f} "
                     f"| {tvs} | {r['one_parameter']['gamma']:.5f} | {red['gamma'] / best:.2f} | "
                     f"{r['load'][0]:.1f}/{r['load'][1]:.1f} | {r['engine_revision']} | {r['date']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", default=["lft_riccati"], choices=list(VARIANTS), help="reduction settings (VARIANTS)")
    ap.add_argument("--interior", type=int, default=600, help="random interior points of the frozen search")
    ap.add_argument("--no-all-vertices", action="store_true", help="skip the time-varying search over all vertices")
    ap.add_argument("--merge", action="store_true", help="keep other models' rows of nrho10_limit.json")
    args = ap.parse_args(argv)
    path = RESULTS / "nrho10_limit.json"
    done = {}
    for name in args.variants:
        done[name] = r = measure(name, interior=args.interior, all_vertices=not args.no_all_vertices)
        print(json.dumps(r), flush=True)
    # read at the end: variants may run in processes of their own
    rows = {**(json.loads(path.read_text()) if args.merge and path.exists() else {}), **done}
    atomic_write_text(path, json.dumps(rows, indent=1, sort_keys=True) + "\n")
    atomic_write_text(RESULTS / "nrho10_limit.md", table(rows))
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
