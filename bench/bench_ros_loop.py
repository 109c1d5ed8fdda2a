"""Benchmark of the ROS 2 loop between separate processes (prints figures; writes JSON).

1. Lockstep closed loop (plant + scheduling + controller nodes + reduction node publishing a
   precomputed controller): steps per second of the running loop (first to last sample, from the
   plant's summary), for the EventsExecutor (default) and the SingleThreadedExecutor
   (``LPV_ROS_EXECUTOR=single``), with a constant rho (transport-bound: discretisations cached)
   and a sine rho (one matrix exponential per sample in plant and controller).
   A minimal two-process ping-pong (one JointState each way) is measured first, under the same
   load, as the transport baseline.
2. Free running at 1 kHz: p50/p99/max of the plant's loop period and missed deadlines.

Usage: ``.venv/bin/python bench/bench_ros_loop.py [--steps 3000] [--domain 77]``; results in
``bench/results/ros_loop.json``. Numbers depend on the machine and its load (printed with them).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from lpv_reduction_ros.core.benchmark import mass_spring_damper  # noqa: E402
from lpv_reduction_ros.core.document import atomic_write_text, dumps_system  # noqa: E402
from lpv_reduction_ros.core.lft import LFTSystem  # noqa: E402

CONFIG = REPO / "config"

# Baseline under the same load: the smallest two-process lockstep (one JointState each way, the
# EventsExecutor on both sides, as in ros2-here.md's table).
PINGPONG = r'''
import sys, time, rclpy, array
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
role, n = sys.argv[1], int(sys.argv[2])
ctx = rclpy.Context(); rclpy.init(context=ctx)
node = rclpy.create_node(role, context=ctx)
qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
out_t, in_t = ("/ping", "/pong") if role == "ping" else ("/pong", "/ping")
pub = node.create_publisher(JointState, out_t, qos)
state = {"k": 0, "t0": None}
def make(k):
    m = JointState(); m.header.stamp.sec = k; m.name = ["y"]; m.position = array.array('d', [float(k)]); return m
def cb(msg):
    if role == "pong":
        pub.publish(make(msg.header.stamp.sec)); return
    k = msg.header.stamp.sec
    if k != state["k"]: return
    if k == 0: state["t0"] = time.perf_counter()
    state["k"] += 1
    if state["k"] > n:
        print(f"{n / (time.perf_counter() - state['t0']):.0f} round trips/s", flush=True); rclpy.try_shutdown(context=ctx); return
    pub.publish(make(state["k"]))
node.create_subscription(JointState, in_t, cb, qos)
ex = EventsExecutor(context=ctx); ex.add_node(node)
last = 0
while ctx.ok():
    try:
        ex.spin_once(timeout_sec=0.1)
    except rclpy.executors.ExternalShutdownException:
        break
    if role == "ping" and state["k"] == 0 and time.monotonic() - last > 0.3 and ctx.ok():
        last = time.monotonic(); pub.publish(make(0))
    if role == "pong" and time.monotonic() > float(sys.argv[3]): break
'''


def pingpong(env: dict, workdir: Path, n: int) -> float:
    script = workdir / "pingpong.py"
    script.write_text(PINGPONG)
    end = time.monotonic() + 120
    pong = subprocess.Popen([sys.executable, str(script), "pong", "0", str(end)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        out = subprocess.run([sys.executable, str(script), "ping", str(n)], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL, text=True, timeout=120).stdout
    finally:
        pong.send_signal(signal.SIGINT)
        try:
            pong.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pong.kill()
    return float(out.split()[0])


def pid(parameter) -> LFTSystem:
    """A gain-scheduled PID (filtered derivative) stabilising the benchmark."""
    kp, ki, kd, tau, kp_rho = 1.0, 0.6, 2.0, 0.05, 0.3
    return LFTSystem.from_affine(
        [np.array([[0.0, 0.0], [0.0, -1.0 / tau]]), np.zeros((2, 2))],
        [np.array([[1.0], [1.0 / tau]]), np.zeros((2, 1))],
        [np.array([[ki, -kd / tau]]), np.zeros((1, 2))],
        [np.array([[kp + kd / tau]]), np.array([[kp_rho]])], [parameter])


def node(name: str, *args: str) -> list[str]:
    return [sys.executable, "-m", f"lpv_reduction_ros.nodes.{name}", "--ros-args", *args]


def run_loop(env: dict, workdir: Path, *, steps: int, mode: str, sample_time: float, rho: list[str]) -> dict:
    stats = workdir / f"stats-{mode}-{time.monotonic_ns()}.json"
    common = ["-p", f"mode:={mode}", "-p", f"sample_time:={sample_time}"]
    procs = []
    logs = []

    def start(args):
        log = open(workdir / f"{args[2].rsplit('.', 1)[-1]}-{len(procs)}.log", "wb")
        logs.append(log)
        procs.append(subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
        return procs[-1]

    try:
        start(node("reduction_node", "--params-file", str(CONFIG / "full.yaml"), "-p",
                   f"controller_file:={workdir / 'K.json'}"))
        start(node("controller_node", "--params-file", str(CONFIG / "full.yaml"), *common))
        start(node("scheduling_node", "--params-file", str(CONFIG / "scheduling.yaml"), *common, *rho))
        plant = start(node("plant_node", "--params-file", str(CONFIG / "plant.yaml"), *common,
                           "-p", f"n_steps:={steps}", "-p", f"stats_file:={stats}"))
        rc = plant.wait(timeout=600)
        if rc != 0:
            raise RuntimeError(f"plant_node exited with {rc}; logs in {workdir}")
        return json.loads(stats.read_text())
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
        for log in logs:
            log.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="lockstep samples per run")
    ap.add_argument("--free-steps", type=int, default=3000, help="free-running samples at 1 kHz")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "77")))
    ap.add_argument("--only", choices=("all", "lockstep"), default="all")
    ap.add_argument("--executors", default="events,single")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "ros_loop.json"))
    a = ap.parse_args(argv)
    G = mass_spring_damper()
    with tempfile.TemporaryDirectory(prefix="bench_ros_loop-") as tmp:
        workdir = Path(tmp)
        (workdir / "K.json").write_text(dumps_system(pid(G.parameters[0]), kind="controller",
                                                     provenance={"design_model": "full", "producer": "bench"}))
        base_env = {**os.environ, "ROS_DOMAIN_ID": str(a.domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                    "ROS_LOG_DIR": str(workdir / "roslog"), "PYTHONUNBUFFERED": "1"}
        constant = ["-p", "rho.kind:=constant", "-p", "rho.value:=0.3"]
        sine = ["-p", "rho.kind:=sine", "-p", "rho.amplitude:=0.8", "-p", "rho.period:=4.0"]
        results = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                               "load_average_at_start": list(os.getloadavg())},
                   "lockstep": [], "free_running": None}
        base = pingpong(base_env, workdir, a.steps)
        results["pingpong_round_trips_per_second"] = base
        print(f"baseline: minimal two-process ping-pong (EventsExecutor): {base:.0f} round trips/s", flush=True)
        for executor in a.executors.split(","):
            for label, rho in (("constant rho", constant), ("sine rho", sine)):
                env = {**base_env, "LPV_ROS_EXECUTOR": executor}
                s = run_loop(env, workdir, steps=a.steps, mode="lockstep", sample_time=0.01, rho=rho)
                row = {"executor": executor, "rho": label, "steps": s["samples"],
                       "steps_per_second": s["steps_per_second"], "loop_seconds": s["loop_seconds"],
                       "retransmits": s["retransmits"]}
                results["lockstep"].append(row)
                print(f"lockstep  executor={executor:6s} {label:12s}: {row['steps_per_second']:8.0f} steps/s "
                      f"({row['steps']} steps in {row['loop_seconds']:.2f} s, retransmits {row['retransmits']})",
                      flush=True)
        if a.only == "lockstep":
            atomic_write_text(a.out, json.dumps(results, indent=1) + "\n")
            return 0
        s = run_loop({**base_env, "LPV_ROS_EXECUTOR": "events"}, workdir, steps=a.free_steps, mode="free_running",
                     sample_time=0.001, rho=constant)
        fr = {k: s[k] for k in ("samples", "missed_deadlines", "stale_control", "period_p50", "period_p99",
                                "period_max", "nominal_period")}
        results["free_running"] = fr
        print(f"free running 1 kHz: period p50 {fr['period_p50'] * 1e3:.3f} ms, p99 {fr['period_p99'] * 1e3:.3f} ms, "
              f"max {fr['period_max'] * 1e3:.3f} ms, missed deadlines {fr['missed_deadlines']} of {fr['samples']}, "
              f"stale controls {fr['stale_control']}", flush=True)
        results["machine"]["load_average_at_end"] = list(os.getloadavg())
        print(f"load average (1/5/15 min) at start {results['machine']['load_average_at_start']}, "
              f"at end {results['machine']['load_average_at_end']}")
    atomic_write_text(a.out, json.dumps(results, indent=1) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
