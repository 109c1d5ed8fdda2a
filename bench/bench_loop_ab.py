"""CPU per step and rate of the lockstep loop, this tree against an earlier tree, alternated (prints; writes JSON + md).

The composed loop's (``loop_node``) CPU per step is the plant's own figure: the process CPU time,
all threads, from the first to the last sample (``cpu_us_per_step`` of its summary; no start-up
in it; separate processes: the plant process's). On a shared machine one run varies by 10-20 %
(separate processes: 2x) with the load, so the variants are run
alternately ``--repeat`` times and the minimum and median are reported: the ratio of the minima
is the before/after figure least disturbed by the other jobs. Constant rho (the target row of
docs/topics.md, "Loop speed"). The earlier tree is a source tree with ``lpv_reduction_ros`` and
``config`` (``git archive <commit> lpv_reduction_ros config | tar -x -C DIR``), run with
``PYTHONPATH=DIR`` and its own parameter files; its plant must report ``cpu_us_per_step``.
``--form separate`` runs plant, scheduling and controller as three processes (bench_ros_loop.run_loop)
and adds a third variant, this tree with ``lookahead: 1, batch: 1`` (no batches of scheduling samples).

Usage: ``.venv/bin/python bench/bench_loop_ab.py --baseline-tree DIR [--form composed|separate] [--steps 15000]
[--repeat 5]``;
results in ``bench/results/<form>_ab.json`` and ``.md`` with ``uptime`` at start and end.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_ros_loop import pid, run_loop, uptime  # noqa: E402
from lpv_reduction_ros.core.benchmark import mass_spring_damper  # noqa: E402
from lpv_reduction_ros.core.document import atomic_write_text, dumps_system  # noqa: E402


def run(tree: Path, workdir: Path, steps: int, env: dict) -> dict:
    """One composed run of ``tree``: the plant's summary."""
    config = tree / "config"
    stats = workdir / f"stats-{os.urandom(4).hex()}.json"
    if tree != REPO:
        env = {**env, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, "-m", "lpv_reduction_ros.nodes.loop_node", "--ros-args",
           "--params-file", str(config / "plant.yaml"), "--params-file", str(config / "scheduling.yaml"),
           "--params-file", str(config / "full.yaml"), "-p", "rho.kind:=constant", "-p", "rho.value:=0.3",
           "-p", f"controller_node:controller_files:=[{workdir / 'K.json'}]", "-p", f"plant_node:n_steps:={steps}",
           "-p", f"plant_node:stats_file:={stats}"]
    # cwd: not the repository (``python -m`` puts the working directory before PYTHONPATH on sys.path)
    subprocess.run(cmd, env=env, cwd=workdir, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, timeout=900)
    return json.loads(stats.read_text())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-tree", required=True, help="source tree of the earlier commit")
    ap.add_argument("--form", choices=("composed", "separate"), default="composed")
    ap.add_argument("--steps", type=int, default=15000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "78")))
    ap.add_argument("--out", default="", help="default: bench/results/<form>_ab.json")
    a = ap.parse_args(argv)
    a.out = a.out or str(REPO / "bench" / "results" / f"{a.form}_ab.json")
    trees = {"this tree": REPO, "before": Path(a.baseline_tree).resolve()}
    if a.form == "separate":
        trees["this tree, batch 1"] = REPO
    with tempfile.TemporaryDirectory(prefix="bench_loop_ab-") as tmp:
        workdir = Path(tmp)
        G = mass_spring_damper()
        (workdir / "K.json").write_text(dumps_system(pid(G.parameters[0]), kind="controller",
                                                     provenance={"design_model": "full", "producer": "bench"}))
        env = {**os.environ, "ROS_DOMAIN_ID": str(a.domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
               "ROS_LOG_DIR": str(workdir / "roslog")}
        start = uptime()
        print(f"uptime: {start}", flush=True)
        runs: dict[str, list[dict]] = {name: [] for name in trees}
        for i in range(a.repeat):
            for name, tree in trees.items():
                if a.form == "composed":
                    s = run(tree, workdir, a.steps, env)
                else:
                    unbatched = ["-p", "lookahead:=1", "-p", "batch:=1"] if name.endswith("batch 1") else []
                    tree_env = env if tree == REPO else {**env, "PYTHONPATH": str(tree), "LPV_BENCH_TREE": str(tree)}
                    s = run_loop(tree_env, workdir, steps=a.steps, mode="lockstep", sample_time=0.01,
                                 rho=["-p", "rho.kind:=constant", "-p", "rho.value:=0.3", *unbatched])
                runs[name].append({"cpu_us_per_step": s["cpu_us_per_step"], "steps_per_second": s["steps_per_second"],
                                   "load_average_1min": os.getloadavg()[0]})
                print(f"{i + 1}/{a.repeat} {name:9s}: {s['cpu_us_per_step']:6.1f} us CPU per step, "
                      f"{s['steps_per_second']:6.0f} steps/s (load {os.getloadavg()[0]:.2f})", flush=True)
        end = uptime()
    summary = {}
    for name, rs in runs.items():
        cpu = sorted(r["cpu_us_per_step"] for r in rs)
        summary[name] = {"cpu_us_per_step_min": cpu[0], "cpu_us_per_step_median": cpu[len(cpu) // 2]}
    ratio = summary["this tree"]["cpu_us_per_step_min"] / summary["before"]["cpu_us_per_step_min"]
    rates = {name: sorted(r["steps_per_second"] for r in rs)[len(rs) // 2] for name, rs in runs.items()}
    results = {"uptime_at_start": start, "uptime_at_end": end, "steps": a.steps, "repeat": a.repeat, "runs": runs,
               "form": a.form, "summary": summary, "cpu_ratio_after_before_min": ratio, "median_steps_per_second": rates}
    lines = [f"# Lockstep loop ({a.form}), CPU per step: this tree against an earlier tree (bench/bench_loop_ab.py)", "",
             f"Load: `{start}` at start, `{end}` at end. {a.repeat} alternating runs of {a.steps} steps each, "
             "constant rho; CPU per step = the plant process's CPU time (all threads) from the first to the last sample "
             "(composed: the one process of the loop).",
             "", "| code | CPU us per step, min | median | all runs | steps/s (loaded machine) |", "|---|---|---|---|---|"]
    for name, rs in runs.items():
        lines.append(f"| {name} | {summary[name]['cpu_us_per_step_min']:.1f} | {summary[name]['cpu_us_per_step_median']:.1f} | "
                     + ", ".join(f"{r['cpu_us_per_step']:.1f}" for r in rs) + " | "
                     + ", ".join(f"{r['steps_per_second']:.0f}" for r in rs) + " |")
    lines += ["", f"Ratio of the minima, after / before: {ratio:.3f}; median steps/s: "
              + ", ".join(f"{name} {v:.0f}" for name, v in rates.items())]
    print(lines[-1])
    atomic_write_text(a.out, json.dumps(results, indent=1) + "\n")
    atomic_write_text(str(Path(a.out).with_suffix(".md")), "\n".join(lines) + "\n")
    print(f"wrote {a.out} and {Path(a.out).with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
