"""Wall time of every lpv-demo stage on the built-in default (target: < 3 min with cached reductions and controllers).

Runs ``python -m lpv_reduction_ros.tools.demo`` twice as a subprocess with the same cache folder:
the first run fills the cache when needed (cold), the second must reuse both reductions and the three
controllers (warm). The synthesis and ROS-loop stages are broken down per controller.
Prints the stage timings of both and writes them to ``bench/results/demo.json``.

Usage: ``.venv/bin/python bench/bench_demo.py [--quick] [--cache-dir DIR] [--warm-only]``
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from lpv_reduction_ros.core.document import atomic_write_text  # noqa: E402
from lpv_reduction_ros.core.cache import default_cache_dir  # noqa: E402


def run_demo(out: Path, cache_dir: Path, quick: bool) -> dict:
    cmd = [sys.executable, "-m", "lpv_reduction_ros.tools.demo", "--out", str(out), "--cache-dir", str(cache_dir)]
    if quick:
        cmd.append("--quick")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"demo failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    timings = json.loads((out / "timings.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    syn = summary.get("synthesis") or {}
    return {"wall_time_process": wall, "stages": timings["stages"], "total_in_process": timings["total"],
            "cached": {n: r["cached"] for n, r in summary["reductions"].items()},
            "controllers_cached": {n: r["cached"] for n, r in (syn.get("controllers") or {}).items()},
            "synthesis_timings": timings.get("synthesis"), "ros_loop_timings": timings.get("ros_loops"),
            "stage_status": {n: s["status"] for n, s in summary["stages"].items()},
            "stage_reasons": {n: s.get("reason", "") for n, s in summary["stages"].items() if s["status"] != "ok"},
            # loops that had to be run again (incomplete recording, a node that did not stop)
            "ros_loop_retries": {c: loop["incomplete_recordings"] for c, loop in
                                 ((summary.get("ros_loops") or {}).get("loops") or {}).items() if loop.get("incomplete_recordings")}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="bench the --quick variant instead of the default")
    ap.add_argument("--cache-dir", default=str(default_cache_dir()), help="cache root (default: the one of every entry point)")
    ap.add_argument("--warm-only", action="store_true", help="skip the first (cache-filling) run")
    args = ap.parse_args()
    runs = {}
    with tempfile.TemporaryDirectory(prefix="bench-demo-") as tmp:
        for label in (("warm",) if args.warm_only else ("cold", "warm")):
            r = run_demo(Path(tmp) / label, Path(args.cache_dir), args.quick)
            runs[label] = r
            print(f"{label}: process wall time {r['wall_time_process']:.1f} s (reductions cached: {r['cached']}, "
                  f"controllers cached: {r['controllers_cached']})")
            for stage, sec in r["stages"].items():
                print(f"  {stage:24s} {sec:8.2f} s  {r['stage_status'][stage]}  {r['stage_reasons'].get(stage, '')}")
            for c, t in (r["synthesis_timings"] or {}).items():
                print(f"    {c:12s} design/cache {t['synthesis_or_cache']:7.2f} s  evaluation {t['evaluation']:7.2f} s")
            for c, t in (r["ros_loop_timings"] or {}).items():
                print(f"    {c:12s} ROS loop {t['wall_time']:7.2f} s (plant run {t['loop_wall_time']:.2f} s)")
            for c, problems in r["ros_loop_retries"].items():
                print(f"    {c:12s} ROS loop run again: {problems}")
    warm = runs["warm"]
    target = 180.0
    failed = {label: r["stage_reasons"] for label, r in runs.items() if r["stage_reasons"]}
    print(f"warm run {warm['wall_time_process']:.1f} s vs target {target:.0f} s: "
          f"{'within' if warm['wall_time_process'] <= target else 'OVER'}"
          + (f"; FAILED stages (the times are not of a complete run): {failed}" if failed else ""))
    result = {"variant": "quick" if args.quick else "default", "runs": runs, "target_seconds_cached": target,
              "machine": {"python": platform.python_version(), "platform": platform.platform()},
              "date": time.strftime("%Y-%m-%dT%H:%M:%S")}
    out = REPO / "bench" / "results" / "demo.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(result, indent=2) + "\n")
    print(f"-> {out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
