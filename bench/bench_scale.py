"""Scale bench: certified bounds and reductions of the benchmark chain for N = 10..100 masses.

For each case (N masses = 2N states, n_rho parameters) and task it runs the new (Riccati) route
and, where asked, the SDP route on the same case, each in a child process of its own with a time
limit, and records the wall time, the child's peak resident memory, the certified bound, the
verification margin of the certificate (largest eigenvalue of the bound LMI in numpy, which must
be below ``-margin``) and the ratio of the times. Tasks:

- ``bound``: ``certified_l2_bound(G)`` (``method="riccati"`` vs ``"sdp"``);
- ``affine4``, ``affine8``, ``modal4``, ``modal8``: reduction to order 4 / 8 (``method="riccati"``
  vs the joint barrier ``method="barrier"``, whose Newton system is over all of X); modal only for
  one parameter.

``lft4``, ``lft8``: the same with the rational structure ``lft`` (``Dvw_K`` free); ``--polish other``
(or a method name) adds the second pass ``ReductionSettings.polish`` to the new route's reductions, keyed and
shown apart (task ``affine8 (polish: other)``).

A reduction's reported bound is its final certificate's (``ReductionResult.final_bound``: the D/G bound unless
``final_multipliers`` is set through ``--settings``; the D/G bound is then kept as ``dg_bound`` in the results).

``--settings JSON`` adds further ``ReductionSettings`` fields to the new route's reductions (e.g.
``'{"stage_gain_tol": 1e-5, "tol": 1e-6}'``), keyed and shown apart (task ``lft4 (adaptive schedule, stage_gain_tol=1e-05,
tol=1e-06)``).

``--schedule fixed`` runs the reductions' new route with the Riccati method's fixed barrier schedule
(engine revision 3) instead of the default adaptive one; those rows are keyed and shown apart
(task ``affine4 (fixed schedule)``), so that both can be compared from one run. ``--schedule auto``
is ``ReductionSettings``' default (adaptive with exact Newton steps, fixed with truncated Newton
steps; task ``affine4 (auto schedule, default)``); the bench's own default is ``adaptive`` (task
``affine4 (adaptive schedule)``). Every case records the ``ENGINE_REVISION`` it ran with (the table's
column ``engine``; rows recorded before that say ``not recorded``).

Every finished case is merged into ``bench/results/scale.json`` (keyed by case, so runs of subsets
accumulate) and the table ``bench/results/scale.md`` is rewritten from it (``--table``: only that,
no case run, e.g. after merging results). The machine load is
recorded with every case (1-minute load average at start and end).

Run::

    .venv/bin/python bench/bench_scale.py                          # every case, default limits
    .venv/bin/python bench/bench_scale.py --n 10 25 --n-rho 1 --tasks bound affine4 --sdp
    .venv/bin/python bench/bench_scale.py --n 10 --n-rho 1 --tasks affine4 modal4 --schedule fixed adaptive
    .venv/bin/python bench/bench_scale.py --n 25 --n-rho 1 --tasks modal4 --schedule auto --timeout 900
    .venv/bin/python bench/bench_scale.py --table                  # rewrite scale.md from scale.json
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
TASKS = ("bound", "affine4", "affine8", "modal4", "modal8", "lft4", "lft8")
NEW_ROUTE = {"bound": "riccati", "reduction": "riccati"}
SDP_ROUTE = {"bound": "sdp", "reduction": "barrier"}
#: table labels of the reductions' barrier schedules ("": bound rows, which have none), in table order
SCHEDULE_LABELS = {"": "", "fixed": "fixed schedule", "adaptive": "adaptive schedule", "auto": "auto schedule, default"}
SCHEDULE_ORDER = tuple(SCHEDULE_LABELS)


def _child(spec: dict) -> dict:
    """Run one case in this (child) process; the result as a dict."""
    import numpy as np
    from threadpoolctl import threadpool_limits

    from lpv_reduction_ros.core import mass_spring_damper
    from lpv_reduction_ros.core.analysis import certified_l2_bound
    from lpv_reduction_ros.core.reduction import FixedStructureReductor, ReductionSettings

    G = mass_spring_damper(n_masses=spec["N"], n_rho=spec["n_rho"])
    task, route = spec["task"], spec["route"]
    t0, cpu0 = time.perf_counter(), time.process_time()
    with threadpool_limits(limits=2, user_api="blas"):
        if task == "bound":
            b = certified_l2_bound(G, method=NEW_ROUTE["bound"] if route == "new" else SDP_ROUTE["bound"])
            extra = {"solver": b.solver.solver}
        else:
            structure, order = task[:-1], int(task[-1])
            method = NEW_ROUTE["reduction"] if route == "new" else SDP_ROUTE["reduction"]
            settings = ReductionSettings(structure=structure, method=method, maxit=60,
                                         schedule=spec.get("schedule", "adaptive"), polish=spec.get("polish", "none"),
                                         **spec.get("settings", {}))
            r = FixedStructureReductor(G).reduce(order, settings=settings)
            # the reduce() call; where it did not need the baseline's certificate (a start that is not
            # the baseline: modal), that is computed when first asked for, here, after the timed call
            wall_reduce, cpu_reduce = time.perf_counter() - t0, time.process_time() - cpu0
            deferred = not r.baseline_certificate.computed
            # the reported bound: the final certificate's (ReductionSettings.final_multipliers; r.bound for dg)
            b = r.final_bound
            extra = {"dg_bound": r.bound.gamma, "final_multipliers": r.final_multipliers,
                     "baseline_bound": r.baseline_bound.gamma, "frozen_lower_bound": r.frozen_error.max,
                     "baseline_deferred": deferred,
                     "starts": [{k: v for k, v in e.items() if k != "error"} for e in r.timings["starts"]],
                     "notes": list(r.synthesis.notes),
                     "timings": {k: v for k, v in r.timings.items() if isinstance(v, float)},
                     "gramians": r.baseline.gramians.solver_status[0] or "sdp"}
    wall = time.perf_counter() - t0
    extra["cpu_time"] = time.process_time() - cpu0
    if task != "bound":
        # "time"/"cpu_time": the reduce() call; "*_with_baseline": and the baseline's certificate after it
        extra.update(time_with_baseline=wall, cpu_time_with_baseline=extra["cpu_time"], cpu_time=cpu_reduce)
        wall = wall_reduce
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"gamma": float(b.gamma), "max_eigenvalue": float(b.max_eigenvalue), "margin": float(b.margin),
            "time": wall, "peak_mb": peak_mb, "states": 2 * spec["N"], "verified": bool(b.max_eigenvalue < -b.margin)
            if np.isfinite(b.max_eigenvalue) else False, **extra}


def _run(spec: dict, timeout: float) -> dict:
    load0 = os.getloadavg()[0]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="2", OMP_NUM_THREADS="2")
    t0 = time.perf_counter()
    try:
        out = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True, text=True,
                             timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"status": "timeout", "time_limit": timeout, "load": [load0, os.getloadavg()[0]]}
    if out.returncode != 0:
        # a negative code is a signal: -9 with no message is the kernel's out-of-memory killer
        default = f"killed by signal {-out.returncode}" if out.returncode < 0 else f"exit {out.returncode}"
        tail = (out.stderr.strip().splitlines() or [default])[-1]
        return {"status": "error", "error": tail[:300], "time": time.perf_counter() - t0, "load": [load0, os.getloadavg()[0]]}
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res.update(status="ok", load=[load0, os.getloadavg()[0]])
    return res


def _migrate(results: dict) -> dict:
    """Reductions on the new route recorded before the ``schedule`` setting ran the fixed schedule."""
    out = {}
    for v in results.values():
        spec = v["spec"]
        if spec["route"] == "new" and spec["task"] != "bound" and "schedule" not in spec:
            v = dict(v, spec=dict(spec, schedule="fixed"))
        out[_key(v["spec"])] = v
    return out


def _key(spec: dict) -> str:
    extra = f" schedule={spec['schedule']}" if "schedule" in spec else ""
    extra += f" polish={spec['polish']}" if spec.get("polish", "none") != "none" else ""
    extra += f" settings={_settings_label(spec)}" if spec.get("settings") else ""
    return f"N={spec['N']} n_rho={spec['n_rho']} {spec['task']} {spec['route']}{extra}"


def _settings_label(spec: dict) -> str:
    """``--settings`` of a case as ``key=value, ...`` (sorted; empty for none)."""
    return ", ".join(f"{k}={v}" for k, v in sorted(spec.get("settings", {}).items()))


def _fmt(r: dict | None, what: str) -> str:
    if r is None:
        return "-"
    if r["status"] == "timeout":
        return f"> {r['time_limit']:.0f} s" if what == "time" else "(limit)"
    if r["status"] == "error":
        return f"failed after {r['time']:.0f} s" if what == "time" else r["error"][:80]
    if what == "time":
        cpu = f" (CPU {r['cpu_time']:.1f} s)" if "cpu_time" in r else ""
        return f"{r['time']:.1f} s{cpu}"
    if what == "gamma":
        return f"{r['gamma']:.6g}"
    if what == "peak":
        return f"{r['peak_mb']:.0f} MB"
    if what == "check":
        return f"{r['max_eigenvalue']:.1e}" if r["verified"] else "NOT VERIFIED"
    raise ValueError(what)


def _engine(record: dict) -> str:
    """The engine revision a case ran with and its date (``not recorded`` for rows older than the field)."""
    rev = record.get("engine_revision")
    date = record.get("date", "")
    return f"rev. {rev}, {date}" if rev is not None else f"not recorded, {date}"


def _table(results: dict) -> str:
    lines = ["# Scale bench (`bench/bench_scale.py`)", "",
             "Benchmark chain with N masses (2N states), n_rho parameters. New route: Riccati (X eliminated by KYP); SDP "
             "route: cvxpy/Clarabel SDP for the bound, the joint barrier (Newton over all of X) for reductions. Each case ran "
             "in a child process with a time limit; peak = the child's peak resident memory; check = largest eigenvalue of the "
             "bound LMI at the reported bound in numpy (negative beyond a margin of 1e-9 relative to the LMI's norm: "
             "verified); load = 1-min load average at start/end of the new-route case (2 cores, shared machine); CPU = the "
             "child's process time, where recorded; for a reduction the time of the `reduce()` call: from engine revision 10 a "
             "reduction whose start is not the baseline (modal) certifies the baseline when first asked for, which the bench "
             "does after the timed call (scale.json: `baseline_deferred`, `time_with_baseline`). Reductions on the new route: "
             "the Riccati method; the task names the barrier schedule it ran with (`--schedule`): \"auto schedule, default\" "
             "is `ReductionSettings`' default (adaptive where the path takes exact Newton steps, at most "
             "`NEWTON_MAX_VARIABLES` = 600 unknowns, fixed where it takes truncated ones on one parameter block; engine "
             "revision 5 on; with several blocks adaptive from revision 10), \"adaptive schedule\" the adaptive one throughout "
             "(the bench's "
             "`--schedule` default), \"fixed schedule\" engine revision 3's schedule; the SDP-route columns of these rows are "
             "the same joint-barrier run, and the time ratio is shown only where both routes ran in the same bench run (rows "
             "recorded before runs were tagged count as one run). Tasks lft4/lft8: the rational structure `lft`; \"(polish: "
             "other)\": the new route's reduction followed by a second pass by the joint barrier from its certificate "
             "(`ReductionSettings.polish`; the first pass's bound is in the row's `starts` log in scale.json); modal tasks "
             "only for n_rho = 1 (the modal structure has one parameter). engine: the `ENGINE_REVISION` the new-route case ran "
             "with and its date; \"not recorded\": a row from before the bench recorded it (its figures may come from an older "
             "engine than the current one).", "",
             "| N | states | n_rho | task | new route: time | peak | bound | check | SDP route: time | SDP bound | "
             "bound rel. diff | time ratio SDP/new | load | engine |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    specs = sorted({(v["spec"]["N"], v["spec"]["n_rho"], v["spec"]["task"], v["spec"].get("schedule", ""),
                     v["spec"].get("polish", "none"), json.dumps(v["spec"].get("settings", {}), sort_keys=True))
                    for v in results.values()},
                   key=lambda t: (t[1], t[0], TASKS.index(t[2]), SCHEDULE_ORDER.index(t[3]), t[4] != "none", t[4], t[5] != "{}", t[5]))
    for N, n_rho, task, schedule, polish, extra in specs:
        sched = {"schedule": schedule} if schedule else {}
        if polish != "none":
            sched["polish"] = polish
        if json.loads(extra):
            sched["settings"] = json.loads(extra)
        new = results.get(_key({"N": N, "n_rho": n_rho, "task": task, "route": "new", **sched}))
        old = results.get(_key({"N": N, "n_rho": n_rho, "task": task, "route": "sdp"}))
        if new is None:
            continue
        new_r = new["result"] if new else None
        old_r = old["result"] if old else None
        diff = ratio = "-"
        same_run = bool(new and old and new.get("run") == old.get("run"))
        if new_r and old_r and new_r["status"] == "ok" and old_r["status"] == "ok":
            diff = f"{(new_r['gamma'] - old_r['gamma']) / old_r['gamma']:+.2%}"
            ratio = f"{old_r['time'] / new_r['time']:.1f}" if same_run else "-"
        elif new_r and old_r and new_r["status"] == "ok" and old_r["status"] == "timeout" and same_run:
            ratio = f"> {old_r['time_limit'] / new_r['time']:.1f}"
        load = f"{new_r['load'][0]:.1f}/{new_r['load'][1]:.1f}" if new_r else "-"
        ok = bool(new_r and new_r["status"] == "ok")
        peak, gamma, check = (_fmt(new_r, "peak"), _fmt(new_r, "gamma"), _fmt(new_r, "check")) if ok else ("-", "-", "-")
        old_gamma = _fmt(old_r, "gamma") if old_r and old_r["status"] == "ok" else (
            _fmt(old_r, "gamma") if old_r and old_r["status"] == "error" else "-")
        notes = [SCHEDULE_LABELS[schedule]] if schedule else []
        notes += [f"polish: {polish}"] if polish != "none" else []
        notes += [_settings_label(sched)] if sched.get("settings") else []
        label = f"{task} ({', '.join(notes)})" if notes else task
        lines.append(f"| {N} | {2 * N} | {n_rho} | {label} | {_fmt(new_r, 'time')} | {peak} | {gamma} | {check} | "
                     f"{_fmt(old_r, 'time')} | {old_gamma} | {diff} | {ratio} | {load} | {_engine(new)} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, nargs="+", default=[10, 25, 50, 100], help="numbers of masses")
    ap.add_argument("--n-rho", type=int, nargs="+", default=[1, 10], help="numbers of parameters")
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    ap.add_argument("--sdp", action="store_true", help="also run the SDP route on each case")
    ap.add_argument("--timeout", type=float, default=1200.0, help="time limit per new-route case [s]")
    ap.add_argument("--sdp-timeout", type=float, default=300.0, help="time limit per SDP-route case [s]")
    ap.add_argument("--schedule", nargs="+", default=["adaptive"], choices=("adaptive", "fixed", "auto"),
                    help="barrier schedules of the Riccati method for the reductions' new route (both: one after the other)")
    ap.add_argument("--polish", default="none", choices=("none", "other", "riccati", "barrier"),
                    help="ReductionSettings.polish of the new route's reductions (a second pass from the best result)")
    ap.add_argument("--settings", type=json.loads, default={},
                    help="further ReductionSettings fields of the new route's reductions, as JSON (keyed and shown apart)")
    ap.add_argument("--results", type=Path, default=RESULTS / "scale.json")
    ap.add_argument("--table", action="store_true", help="only rewrite the table (scale.md) from the results; run no case")
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(_child(json.loads(args.child))))
        return 0
    if args.table:
        args.results.with_suffix(".md").write_text(_table(_migrate(json.loads(args.results.read_text()))))
        return 0
    from lpv_reduction_ros.core.reduction import ENGINE_REVISION  # recorded with every case (not in the child: timeouts too)

    results = _migrate(json.loads(args.results.read_text())) if args.results.exists() else {}
    print(f"bench_scale: load {os.getloadavg()[0]:.2f}, {os.cpu_count()} cores", flush=True)
    run = time.strftime("%Y-%m-%d %H:%M:%S")  # the time ratio compares only cases of one run
    for n_rho in args.n_rho:
        for N in args.n:
            for task in args.tasks:
                if task.startswith("modal") and n_rho != 1:
                    continue
                if task != "bound" and int(task[-1]) >= 2 * N:
                    continue
                runs = [("new", sched) for sched in (args.schedule if task != "bound" else ["adaptive"])]
                runs += [("sdp", "adaptive")] if args.sdp else []
                for route, sched in runs:
                    spec = {"N": N, "n_rho": n_rho, "task": task, "route": route}
                    if route == "new" and task != "bound":
                        spec["schedule"] = sched
                        if args.polish != "none":
                            spec["polish"] = args.polish
                        if args.settings:
                            spec["settings"] = dict(args.settings)
                    res = _run(spec, args.timeout if route == "new" else args.sdp_timeout)
                    results[_key(spec)] = {"spec": spec, "result": res, "date": time.strftime("%Y-%m-%d %H:%M"), "run": run,
                                           "engine_revision": ENGINE_REVISION}
                    shown = {k: (round(v, 7) if isinstance(v, float) else v) for k, v in res.items() if k != "timings"}
                    print(_key(spec), json.dumps(shown), flush=True)
                    args.results.parent.mkdir(parents=True, exist_ok=True)
                    args.results.write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")
                    (args.results.with_suffix(".md")).write_text(_table(results))
    print(_table(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
