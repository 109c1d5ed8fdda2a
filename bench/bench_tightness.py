"""Tightness of the certified bounds of the benchmark's order-4 reduced models.

For each committed order-4 model ``bench/results/models/N10_nrho*_order4_*.json`` the error system
``G - G_red`` (G: the chain of the same N and n_rho) is analysed three ways:

- frozen lower bound: largest frozen H-infinity norm on lpv-analyse's grid (21 points per
  parameter, at most 500 points, plus the diagonal);
- time-varying lower bound: ``core.tightness.time_varying_lower_bound`` with default settings
  (switching rho(t) and input found by search, exact simulated gain);
- D/G certified bound: ``core.analysis.certified_l2_bound``;
- full-block certified bound: ``certified_l2_bound(..., multipliers=...)`` with the least
  conservative class whose SDP is within the limits (``MAX_FULL_BLOCK_UNKNOWNS``): ``"full-block"``
  (all couplings), else ``"full-block-banded"``, else ``"full-block-diagonal"``; started from the
  D/G bound.

``--max-full-block-unknowns M`` changes the SDP size limit for this run (the coupled class of the
n_rho = 10 error system has 4957 unknowns). ``--merge`` keeps the rows of other models from an
earlier run (cases can run in separate processes). Cases: the committed order-4 models
``bench/results/models/N10_nrho*_order4_*.json`` that exist. Prints a table, writes
``bench/results/tightness.json`` and ``bench/results/tightness.md`` (with the load average).

Usage::

    nice -n 10 .venv/bin/python bench/bench_tightness.py [--cases NAME ...] [--max-full-block-unknowns M] [--merge]
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from lpv_reduction_ros.core import difference, load_system, mass_spring_damper  # noqa: E402
from lpv_reduction_ros.core.analysis import MULTIPLIER_CLASSES, certified_l2_bound, frozen_hinf_grid  # noqa: E402
from lpv_reduction_ros.core.analysis import fullblock as fullblock_route  # noqa: E402
from lpv_reduction_ros.core.document import atomic_write_text  # noqa: E402
from lpv_reduction_ros.core.tightness import TightnessSettings, time_varying_lower_bound  # noqa: E402
from lpv_reduction_ros.tools.analyse import frozen_grid  # noqa: E402

MODELS = REPO / "bench" / "results" / "models"
RESULTS = REPO / "bench" / "results"
CASES = ["N10_nrho1_order4_affine_barrier", "N10_nrho1_order4_modal_barrier", "N10_nrho1_order4_affine_hybrid",
         "N10_nrho2_order4_affine_barrier", "N10_nrho5_order4_affine_barrier", "N10_nrho10_order4_affine_barrier",
         "N10_nrho10_order4_affine_riccati"]


#: The full-block classes in order of preference: the first whose SDP is within the limits is run.
FULL_BLOCK_CLASSES = ("full-block", "full-block-banded", "full-block-diagonal")


def full_block(E, dg) -> dict:
    """The least conservative affordable full-block class from the D/G bound ``dg``: its bound, source,
    CPU and wall time; the classes above the size limits with the reason."""
    out = {"skipped": {}}
    for name in FULL_BLOCK_CLASSES:
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            MULTIPLIER_CLASSES[name].check(E.merged())
        except Exception as exc:  # noqa: BLE001 - the limit's message is the result
            out["skipped"][name] = str(exc)
            continue
        b = certified_l2_bound(E, multipliers=name, dg_bound=dg)
        out.update({"class": name, "gamma": b.gamma, "max_eigenvalue": b.max_eigenvalue, "source": b.certificate.source,
                    "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                    "pi_between_parameters_norm": b.certificate.summary()["Pi_between_parameters_norm"]})
        print(f"  {name}: {b.gamma:.6g} ({b.certificate.source}; {out['wall_s']:.1f} s wall, {out['cpu_s']:.1f} s CPU)", flush=True)
        return out
    raise RuntimeError(f"no full-block class within the limits: {out['skipped']}")


def run_case(name: str, settings: TightnessSettings) -> dict:
    doc = load_system(MODELS / f"{name}.json")
    row = doc.provenance["benchmark_row"]
    G = mass_spring_damper(n_masses=row["N"], n_rho=row["n_rho"], coupling=row["coupling"])
    E = difference(G, doc.system)
    t0 = time.perf_counter()
    grid, _ = frozen_grid(E, grid_points=21, max_grid_points=500)
    frozen = frozen_hinf_grid(E, grid)
    t_frozen = time.perf_counter() - t0
    tv = time_varying_lower_bound(E, settings=settings, frozen=frozen)
    t0 = time.perf_counter()
    bound = certified_l2_bound(E)
    t_bound = time.perf_counter() - t0
    load_fb = os.getloadavg()[0]
    fb = full_block(E, bound)
    return {
        "full_block": fb, "load_full_block": [round(load_fb, 2), round(os.getloadavg()[0], 2)],
        "dg_source": row.get("method"),
        "model": name, "N": row["N"], "n_rho": row["n_rho"], "structure": row["structure"], "method": row["method"],
        "nx": E.nx, "q": E.nw, "full_block_unknowns": fullblock_route.full_block_unknowns(E.merged(), "full"),
        "frozen_lower": frozen.max, "time_varying_lower": tv.lower_bound, "simulated_gain": tv.gamma,
        "dg_certified": bound.gamma, "ratio_certified_to_tv": bound.gamma / tv.lower_bound,
        "ratio_tv_to_frozen": tv.lower_bound / frozen.max,
        "tv": tv.to_dict(), "times_s": {"frozen": t_frozen, "time_varying": tv.wall_time, "certified": t_bound},
    }


def markdown(rows: list[dict], meta: dict) -> str:
    lines = [
        "# Tightness of the certified bounds of the order-4 reduced models (error systems G - G_red)",
        "",
        f"Generated by `bench/bench_tightness.py` on {meta['utc']} ({meta['platform']}, {meta['cores']} cores, "
        f"load average at the start {meta['load_start']}, at the end {meta['load_end']}).",
        "The time-varying lower bound is the exact induced-gain ratio of a simulated input and switching rho(t) "
        "found by search (core/tightness.py); the true worst-case gain under arbitrarily fast rho(t) lies between it "
        "and the D/G certificate. It is the larger of the simulated gain of the best witness and the frozen maximum "
        "(both valid lower bounds). Full-block certified: full-block S-procedure multipliers (vertex conditions, "
        "Q_jj <= 0), certified like every bound (numpy check of the LMI, of every vertex condition and of Q_jj <= 0) and "
        "started from the D/G bound; the class is the least conservative one whose SDP is within the size limit "
        f"({meta['max_full_block_unknowns']} unknowns in this run): full-block (all couplings), else full-block-banded "
        "(couplings between neighbouring parameters), else full-block-diagonal (the reasons in tightness.json). "
        "Rows may come from separate runs (`--merge`): the load is per row (1-min load average before/after the full-block step).",
        "",
        "| model | n_rho | nx | q | frozen lower | time-varying lower | D/G certified | full-block certified | class "
        "| full-block / D/G | full-block / tv lower | D/G / tv lower | full-block time [s] (CPU) | load |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        fb = r["full_block"]
        g = fb["gamma"]
        lines.append(f"| {r['model']} | {r['n_rho']} | {r['nx']} | {r['q']} | {r['frozen_lower']:.6g} | "
                     f"{r['time_varying_lower']:.6g} | {r['dg_certified']:.6g} | {g:.6g} | {fb['class']} | "
                     f"{g / r['dg_certified']:.4f} | {g / r['time_varying_lower']:.4f} | {r['ratio_certified_to_tv']:.4f} | "
                     f"{fb['wall_s']:.1f} ({fb['cpu_s']:.1f}) | {r['load_full_block'][0]}/{r['load_full_block'][1]} |")
    lines += ["", "Time-varying search (unchanged columns of the earlier table):", "",
              "| model | simulated gain | tv / frozen | switches | tv time [s] |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['model']} | {r['simulated_gain']:.6g} | {r['ratio_tv_to_frozen']:.4f} | {r['tv']['n_switches']} | "
                     f"{r['times_s']['time_varying']:.1f} |")
    return "\n".join(lines) + "\n"



def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=None, help="model names (default: every case whose model file exists)")
    ap.add_argument("--max-full-block-unknowns", type=int, default=fullblock_route.MAX_FULL_BLOCK_UNKNOWNS)
    ap.add_argument("--merge", action="store_true", help="keep the rows of other models already in tightness.json")
    args = ap.parse_args()
    # the bench's own run may go beyond the library's default size limit of the coupled full-block SDP
    fullblock_route.MAX_FULL_BLOCK_UNKNOWNS = args.max_full_block_unknowns
    settings = TightnessSettings()
    load_start = os.getloadavg()
    rows = []
    for name in args.cases or [c for c in CASES if (MODELS / f"{c}.json").is_file()]:
        r = run_case(name, settings)
        rows.append(r)
        write(rows, load_start, settings, args)  # after every case: a long run keeps what it has
        print(f"{name}: frozen {r['frozen_lower']:.6g}, tv {r['time_varying_lower']:.6g}, D/G {r['dg_certified']:.6g}, "
              f"{r['full_block']['class']} {r['full_block']['gamma']:.6g} "
              f"(ratio {r['ratio_certified_to_tv']:.4f}; tv {r['times_s']['time_varying']:.1f} s)", flush=True)
    print(write(rows, load_start, settings, args))
    return 0


def write(rows: list[dict], load_start, settings: TightnessSettings, args) -> str:
    """Write tightness.json and tightness.md (merged with earlier rows under ``--merge``); the markdown."""
    meta = {"utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "platform": platform.platform(),
            "cores": os.cpu_count(), "load_start": [round(x, 2) for x in load_start],
            "load_end": [round(x, 2) for x in os.getloadavg()], "settings": settings.to_dict(),
            "max_full_block_unknowns": args.max_full_block_unknowns}
    if args.merge and (RESULTS / "tightness.json").is_file():
        done = {r["model"] for r in rows}
        old = [r for r in json.loads((RESULTS / "tightness.json").read_text())["rows"] if r["model"] not in done and "full_block" in r]
        order = {c: i for i, c in enumerate(CASES)}
        rows = sorted(old + rows, key=lambda r: order.get(r["model"], len(order)))
    atomic_write_text(RESULTS / "tightness.json", json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    text = markdown(rows, meta)
    atomic_write_text(RESULTS / "tightness.md", text)
    return text


if __name__ == "__main__":
    sys.exit(main())
