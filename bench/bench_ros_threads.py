"""Where the CPU of a lockstep step goes, per process and per thread: the separate loop and the ping-pong (prints; writes md).

Runs the two-process ping-pong (bench_ros_loop.PINGPONG, messages and CDR bytes) and the separate
lockstep loop (plant, scheduling, controller; constant rho), and samples ``/proc/<pid>/task/*``
(``schedstat``: the time each thread ran on a CPU: the Python thread that runs the executor and the callbacks,
Fast DDS's shared-memory receive thread ``dds.shm.*``, its event thread ``dds.ev.*``, ...) and the
context switches of each process twice while the loop runs. The steps in between are the running
loop's rate (the plant's summary; the ping-pong's own figure) times the time between the samples,
so a rate that changes during the run makes the figures approximate: compare the processes and
threads of one run, and the figures with bench_ros_loop.py's per-process ones.

Usage: ``.venv/bin/python bench/bench_ros_threads.py [--steps 20000] [--out bench/results/ros_loop_threads.md]``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

import bench_ros_loop as b  # noqa: E402
from lpv_reduction_ros.core.benchmark import mass_spring_damper  # noqa: E402
from lpv_reduction_ros.core.document import atomic_write_text, dumps_system  # noqa: E402

def threads(pid: int) -> dict[str, float]:
    """CPU seconds of each thread of ``pid`` (``/proc/<pid>/task/<tid>/schedstat``: time on a CPU, ns), keyed ``name:tid``."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                name = f.read().strip()
            with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                out[f"{name}:{tid}"] = int(f.read().split()[0]) / 1e9
        except (FileNotFoundError, ProcessLookupError):
            continue
    return out


def switches(pid: int) -> int:
    """Voluntary + involuntary context switches of all threads of ``pid``."""
    n = 0
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            for line in open(f"/proc/{pid}/task/{tid}/status"):
                if line.startswith(("voluntary_ctxt_switches", "nonvoluntary_ctxt_switches")):
                    n += int(line.split()[1])
        except FileNotFoundError:
            pass
    return n


def sample(procs: dict) -> dict:
    return {name: (threads(p.pid), switches(p.pid)) for name, p in procs.items()}


def per_step(first: dict, second: dict, steps: float) -> dict:
    """Microseconds of CPU per step of each process and its threads between two samples."""
    out = {}
    for name, (t2, c2) in second.items():
        t1, c1 = first[name]
        merged: dict[str, float] = {}  # threads of one name summed (dds.shm.<port> -> dds.shm)
        for key, v in t2.items():
            name_of = key.split(":")[0].rstrip("0123456789").rstrip(".") or key.split(":")[0]
            merged[name_of] = merged.get(name_of, 0.0) + (v - t1.get(key, 0.0)) / steps * 1e6
        out[name] = {"total": sum(merged.values()), "threads": {k: v for k, v in merged.items() if v > 0.5},
                     "context_switches": (c2 - c1) / steps}
    return out


def pingpong_threads(env: dict, workdir: Path, steps: int, raw: bool) -> tuple[float, dict]:
    script = workdir / "pingpong.py"
    script.write_text(b.PINGPONG)
    mode = ["raw"] if raw else []
    pong = subprocess.Popen([sys.executable, str(script), "pong", "0", str(time.monotonic() + 300), *mode], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ping = subprocess.Popen([sys.executable, str(script), "ping", str(steps), "0", *mode], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        time.sleep(3.0)
        procs = {"ping": ping, "pong": pong}
        s1, t1 = sample(procs), time.monotonic()
        time.sleep(2.0)
        s2, t2 = sample(procs), time.monotonic()
        rate = float(ping.communicate(timeout=300)[0].split()[0])
    finally:
        pong.send_signal(signal.SIGINT)
        pong.wait(timeout=10)
    return rate, per_step(s1, s2, rate * (t2 - t1))


def loop_threads(env: dict, workdir: Path, steps: int) -> tuple[float, dict]:
    config = REPO / "config"
    common = ["-p", "mode:=lockstep", "-p", "sample_time:=0.01", "-p", "rho.kind:=constant", "-p", "rho.value:=0.3"]
    stats = workdir / "stats.json"
    procs: list = []
    logs: list = []
    try:
        c = b._start(workdir, env, procs, logs, b.node("controller_node", "--params-file", str(config / "full.yaml"), *common,
                                                       "-p", f"controller_files:=[{workdir / 'K.json'}]"))
        sch = b._start(workdir, env, procs, logs, b.node("scheduling_node", "--params-file", str(config / "scheduling.yaml"),
                                                         *common))
        plant = b._start(workdir, env, procs, logs, b.node("plant_node", "--params-file", str(config / "plant.yaml"), *common,
                                                           "-p", f"n_steps:={steps}", "-p", f"stats_file:={stats}",
                                                           "-p", "wait_for_subscribers:=1"))
        named = {"plant": plant, "controller": c, "scheduling": sch}
        time.sleep(5.0)
        s1, t1 = sample(named), time.monotonic()
        time.sleep(3.0)
        s2, t2 = sample(named), time.monotonic()
        plant.wait(timeout=600)
        rate = json.loads(stats.read_text())["steps_per_second"]
    finally:
        b._stop(procs, logs)
    return rate, per_step(s1, s2, rate * (t2 - t1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="steps (round trips) of each run; the samples are taken "
                    "3-5 s and 5-8 s after the start, so the run must last longer")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "79")))
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "ros_loop_threads.md"))
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_ros_threads-") as tmp:
        workdir = Path(tmp)
        (workdir / "K.json").write_text(dumps_system(b.pid(mass_spring_damper().parameters[0]), kind="controller",
                                                     provenance={"design_model": "full", "producer": "bench"}))
        env = {**os.environ, "ROS_DOMAIN_ID": str(a.domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
               "ROS_LOG_DIR": str(workdir / "roslog"), "PYTHONUNBUFFERED": "1"}
        start = b.uptime()
        runs = [("ping-pong, messages", *pingpong_threads(env, workdir, a.steps, raw=False)),
                ("ping-pong, CDR bytes", *pingpong_threads(env, workdir, a.steps, raw=True)),
                ("separate lockstep loop", *loop_threads(env, workdir, a.steps))]
        end = b.uptime()
    lines = ["# CPU per step by process and thread (bench/bench_ros_threads.py)", "",
             f"Load: `{start}` at start, `{end}` at end. CPU microseconds per step (round trip) between two samples of "
             "/proc while the run was going; approximate (module docstring).", "",
             "| run | rate | process | CPU us per step | by thread | context switches per step |", "|---|---|---|---|---|---|"]
    for label, rate, procs in runs:
        for name, p in procs.items():
            lines.append(f"| {label} | {rate:.0f}/s | {name} | {p['total']:.0f} | "
                         + ", ".join(f"{k} {v:.0f}" for k, v in sorted(p["threads"].items(), key=lambda kv: -kv[1]))
                         + f" | {p['context_switches']:.1f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    atomic_write_text(a.out, text)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
