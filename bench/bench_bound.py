"""Time one certified-bound evaluation of the benchmark chain for N = 10, 25, 50 and n_rho = 1, 10.

Each case runs in its own child process (fresh interpreter, one SDP solve plus verification, as
``certified_l2_bound`` does it by default: Clarabel, SCS fallback, up to 3 rescaling passes). A
case that has not finished after the cutoff (default 300 s) is stopped and reported as not
completed, with its problem size but no time or bound. Prints a table and writes
``bench/results/bound_timing.json`` and ``bench/results/bound_timing.md``.

Usage::

    .venv/bin/python bench/bench_bound.py [--cutoff SECONDS] [--coupling paper|symmetric]
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))  # run from a source tree without installing

CASES = [(10, 1), (10, 10), (25, 1), (25, 10), (50, 1), (50, 10)]
RESULTS = REPO / "bench" / "results"


def run_case(n_masses: int, n_rho: int, coupling: str) -> dict:
    """Build the chain, evaluate the certified bound once, return sizes, times and the result."""
    from lpv_reduction_ros.core import mass_spring_damper
    from lpv_reduction_ros.core.analysis import certified_l2_bound
    from lpv_reduction_ros.tools.analyse import lmi_dimensions

    t0 = time.perf_counter()
    G = mass_spring_damper(n_masses=n_masses, n_rho=n_rho, coupling=coupling)
    t_build = time.perf_counter() - t0
    bound = certified_l2_bound(G)
    return {
        "n_masses": n_masses, "n_rho": n_rho, "coupling": coupling, **lmi_dimensions(G),
        "completed": True, "gamma": bound.gamma, "max_eigenvalue": bound.max_eigenvalue, "margin": bound.margin,
        "solver": bound.solver.solver, "status": bound.solver.status, "iterations": bound.solver.iterations,
        "passes": bound.solver.passes, "solve_time": bound.solver.solve_time, "wall_time": bound.wall_time,
        "build_time": t_build,
    }


def sizes_only(n_masses: int, n_rho: int, coupling: str) -> dict:
    from lpv_reduction_ros.core import mass_spring_damper
    from lpv_reduction_ros.tools.analyse import lmi_dimensions

    return {"n_masses": n_masses, "n_rho": n_rho, "coupling": coupling,
            **lmi_dimensions(mass_spring_damper(n_masses=n_masses, n_rho=n_rho, coupling=coupling))}


def run_in_child(n_masses: int, n_rho: int, coupling: str, cutoff: float, memory_gb: float) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--case", str(n_masses), str(n_rho), "--coupling", coupling]
    limit = int(memory_gb * 2 ** 30)

    def cap_memory():
        # The machine is shared: a case that needs more memory must fail in its own process
        # (MemoryError) instead of waking the kernel's OOM killer.
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    stamp = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    t0 = time.perf_counter()
    base = {**sizes_only(n_masses, n_rho, coupling), "completed": False, "measured_utc": stamp,
            "memory_limit_gb": memory_gb}
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=cutoff, cwd=REPO, preexec_fn=cap_memory)
    except subprocess.TimeoutExpired:
        # subprocess.run kills the child on timeout
        return {**base, "note": f"not completed within the {cutoff:g} s cutoff (stopped after "
                                f"{time.perf_counter() - t0:.0f} s)"}
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        if proc.returncode < 0:
            last = f"killed by signal {-proc.returncode} {last}"
        return {**base, "note": f"failed after {time.perf_counter() - t0:.0f} s with a {memory_gb:g} GB memory "
                                f"limit: {last}"}
    row = json.loads(proc.stdout.strip().splitlines()[-1])
    row["process_time"] = time.perf_counter() - t0  # includes interpreter start and imports
    row["measured_utc"] = stamp
    row["memory_limit_gb"] = memory_gb
    return row


def _fmt(row: dict, key: str, spec: str) -> str:
    value = row.get(key)
    return "-" if value is None else format(value, spec)


COLUMNS = [("N", "n_masses", "d"), ("n_rho", "n_rho", "d"), ("nx", "nx", "d"), ("q", "q", "d"),
           ("LMI size", "lmi_size", "d"), ("n variables", "n_variables", "d"), ("solve time [s]", "solve_time", ".2f"),
           ("wall time [s]", "wall_time", ".2f"), ("gamma", "gamma", ".6f"), ("status", "status", "s")]


def table_lines(rows: list[dict]) -> list[str]:
    header = "| " + " | ".join(c[0] for c in COLUMNS) + " |"
    sep = "|" + "|".join("---" for _ in COLUMNS) + "|"
    lines = [header, sep]
    for r in rows:
        cells = ["not completed" if key == "status" and not r.get("completed") else _fmt(r, key, spec)
                 for _, key, spec in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cutoff", type=float, default=300.0, help="seconds per case before it is stopped (300)")
    parser.add_argument("--coupling", choices=("paper", "symmetric"), default="paper")
    parser.add_argument("--memory-gb", type=float, default=6.0, help="address-space limit per case in GB (6)")
    parser.add_argument("--only", type=int, nargs=2, action="append", metavar=("N", "N_RHO"),
                        help="measure only these cases (repeatable) and update them in the existing results")
    parser.add_argument("--case", type=int, nargs=2, metavar=("N", "N_RHO"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.case is not None:
        print(json.dumps(run_case(args.case[0], args.case[1], args.coupling)))
        return 0

    from lpv_reduction_ros.core.document import atomic_write_text

    import clarabel
    import cvxpy

    started = _dt.datetime.now(_dt.timezone.utc)
    previous = {}
    if args.only:
        old = json.loads((RESULTS / "bound_timing.json").read_text())
        if old["coupling"] != args.coupling:
            parser.error(f"--only: the existing results are for coupling {old['coupling']!r}")
        previous = {(r["n_masses"], r["n_rho"]): r for r in old["rows"]}
        started = _dt.datetime.fromisoformat(old["started_utc"])
    todo = [tuple(c) for c in args.only] if args.only else CASES
    rows = []
    for n_masses, n_rho in CASES:
        if (n_masses, n_rho) not in todo:
            rows.append(previous[(n_masses, n_rho)])
            continue
        print(f"N={n_masses}, n_rho={n_rho} ...", file=sys.stderr, flush=True)
        rows.append(run_in_child(n_masses, n_rho, args.coupling, args.cutoff, args.memory_gb))
        r = rows[-1]
        print(f"  {'gamma %.6f, wall %.2f s' % (r['gamma'], r['wall_time']) if r['completed'] else r['note']}",
              file=sys.stderr, flush=True)
    machine = {
        "platform": platform.platform(), "python": platform.python_version(), "cpu_count": os.cpu_count(),
        "load_average_at_end": list(os.getloadavg()), "cvxpy": cvxpy.__version__, "clarabel": clarabel.__version__,
    }
    result = {
        "benchmark": "certified L2 bound, one evaluation (certified_l2_bound defaults)",
        "coupling": args.coupling, "cutoff_seconds": args.cutoff, "memory_limit_gb": args.memory_gb,
        "started_utc": started.isoformat(timespec="seconds"),
        "machine": machine, "rows": rows,
    }
    lines = table_lines(rows)
    notes = [r for r in rows if not r["completed"]]
    text = [
        "# Certified bound: timing of one evaluation",
        "",
        f"Generated by `bench/bench_bound.py` on {result['started_utc']} ({machine['platform']}, "
        f"{machine['cpu_count']} cores, load average at the end {machine['load_average_at_end'][0]:.1f}; "
        f"cvxpy {machine['cvxpy']}, Clarabel {machine['clarabel']}). Coupling variant: `{args.coupling}`.",
        "Solve time is Clarabel's own; wall time is the whole `certified_l2_bound` call (cvxpy "
        "compilation, solve, rescaling passes, numpy verification). The machine is shared, so times are "
        "indicative.",
        f"A case that did not finish within {args.cutoff:g} s was stopped (cutoff). "
        + ("Each case ran with an address-space limit of %g GB." % args.memory_gb
           if all(r.get("memory_limit_gb") == args.memory_gb for r in rows) else
           "Cases with `memory_limit_gb` in the JSON ran with that address-space limit, the others without one: "
           + ", ".join(f"N={r['n_masses']}/n_rho={r['n_rho']}: "
                       + (f"{r['memory_limit_gb']:g} GB" if r.get("memory_limit_gb") else "no limit") for r in rows)
           + "."),
        *(["Rows were measured in separate runs (`--only`); `measured_utc` in the JSON gives each row's time."]
          if args.only else []),
        "",
        *lines,
        "",
    ]
    for r in notes:
        text.append(f"- N={r['n_masses']}, n_rho={r['n_rho']}: {r['note']}.")
    RESULTS.mkdir(parents=True, exist_ok=True)
    atomic_write_text(RESULTS / "bound_timing.json", json.dumps(result, indent=2) + "\n")
    atomic_write_text(RESULTS / "bound_timing.md", "\n".join(text).rstrip() + "\n")
    print("\n".join(lines))
    for r in notes:
        print(f"N={r['n_masses']}, n_rho={r['n_rho']}: {r['note']}")
    print(f"wrote {RESULTS / 'bound_timing.json'} and {RESULTS / 'bound_timing.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
