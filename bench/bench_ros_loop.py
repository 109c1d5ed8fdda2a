"""Benchmark of the ROS 2 loop between separate processes (prints figures; writes JSON).

1. Lockstep closed loop (plant + scheduling + controller nodes + reduction node publishing a
   precomputed controller): steps per second of the running loop (first to last sample, from the
   plant's summary), for the EventsExecutor (default) and the SingleThreadedExecutor
   (``LPV_ROS_EXECUTOR=single``), with a constant rho (transport-bound: discretisations cached)
   and a sine rho (one matrix exponential per sample in plant and controller).
   A minimal two-process ping-pong (one JointState each way) is measured first, under the same
   load, as the transport baseline.
   CPU time per step of each node process (user + system, all threads, from the kernel's
   accounting: ``wait4`` for the plant, ``/proc/<pid>/stat`` for the others, read when the plant
   has finished) is the difference between the run of ``--steps`` samples and a short run of
   ``--cpu-steps`` samples (which cancels start-up and discovery); the same for the ping-pong
   (CPU per round trip of each side). On a machine whose free cores are the bottleneck, the sum
   over the processes bounds the rate: ``steps/s <= free cores / sum of CPU per step``.
2. Free running at 1 kHz: p50/p99/max of the plant's loop period and missed deadlines.

Usage: ``.venv/bin/python bench/bench_ros_loop.py [--steps 3000] [--cpu-steps 500] [--domain 77]``; results in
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
# EventsExecutor on both sides, as in the table of docs/ros2-notes.md).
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


_TICKS = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a running process, all its threads (``/proc/<pid>/stat``)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICKS


def wait_cpu(proc: subprocess.Popen, timeout: float) -> tuple[int, float]:
    """Wait for ``proc`` (at most ``timeout`` s); return its exit code and user + system CPU time."""
    deadline = time.monotonic() + timeout
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            return proc.returncode, usage.ru_utime + usage.ru_stime
        if time.monotonic() > deadline:
            raise subprocess.TimeoutExpired(proc.args, timeout)
        time.sleep(0.01)


def pingpong(env: dict, workdir: Path, n: int) -> dict:
    """Round trips per second of the ping-pong, and the CPU seconds of each side."""
    script = workdir / "pingpong.py"
    script.write_text(PINGPONG)
    end = time.monotonic() + 120
    pong = subprocess.Popen([sys.executable, str(script), "pong", "0", str(end)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ping = subprocess.Popen([sys.executable, str(script), "ping", str(n)], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        _, ping_cpu = wait_cpu(ping, 120)
        out = ping.stdout.read()
        ping.stdout.close()
        pong_cpu = cpu_seconds(pong.pid)
    finally:
        pong.send_signal(signal.SIGINT)
        try:
            pong.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pong.kill()
    return {"round_trips_per_second": float(out.split()[0]), "cpu": {"ping": ping_cpu, "pong": pong_cpu}}


def cpu_per_step(long: dict, short: dict, n_long: int, n_short: int) -> dict:
    """CPU microseconds per step of each process: difference of a long and a short run."""
    return {name: (long[name] - short[name]) / (n_long - n_short) * 1e6 for name in long}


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
    """Run the four nodes until the plant has done ``steps`` samples.

    Returns the plant's summary with ``"cpu"``: CPU seconds of the plant, controller and
    scheduling processes (start-up included) when the plant has finished.
    """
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
        rc, plant_cpu = wait_cpu(plant, 600)
        cpu = {"plant": plant_cpu, "controller": cpu_seconds(procs[1].pid), "scheduling": cpu_seconds(procs[2].pid)}
        if rc != 0:
            raise RuntimeError(f"plant_node exited with {rc}; logs in {workdir}")
        return {**json.loads(stats.read_text()), "cpu": cpu}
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
    ap.add_argument("--cpu-steps", type=int, default=500,
                    help="samples of the short runs whose CPU time is subtracted (start-up, discovery)")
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
        if not 0 < a.cpu_steps < a.steps:
            ap.error("--cpu-steps must be positive and smaller than --steps")
        pp_short = pingpong(base_env, workdir, a.cpu_steps)
        pp = pingpong(base_env, workdir, a.steps)
        base = pp["round_trips_per_second"]
        pp_cpu = cpu_per_step(pp["cpu"], pp_short["cpu"], a.steps, a.cpu_steps)
        results["pingpong_round_trips_per_second"] = base
        results["pingpong_cpu_us_per_round_trip"] = pp_cpu
        print(f"baseline: minimal two-process ping-pong (EventsExecutor): {base:.0f} round trips/s, CPU per round "
              f"trip: ping {pp_cpu['ping']:.0f} us, pong {pp_cpu['pong']:.0f} us (load {os.getloadavg()[0]:.2f})",
              flush=True)
        for executor in a.executors.split(","):
            for label, rho in (("constant rho", constant), ("sine rho", sine)):
                env = {**base_env, "LPV_ROS_EXECUTOR": executor}
                short = run_loop(env, workdir, steps=a.cpu_steps, mode="lockstep", sample_time=0.01, rho=rho)
                s = run_loop(env, workdir, steps=a.steps, mode="lockstep", sample_time=0.01, rho=rho)
                cpu = cpu_per_step(s["cpu"], short["cpu"], a.steps, a.cpu_steps)
                row = {"executor": executor, "rho": label, "steps": s["samples"],
                       "steps_per_second": s["steps_per_second"], "loop_seconds": s["loop_seconds"],
                       "retransmits": s["retransmits"], "cpu_us_per_step": cpu,
                       "load_average_1min": os.getloadavg()[0]}
                results["lockstep"].append(row)
                print(f"lockstep  executor={executor:6s} {label:12s}: {row['steps_per_second']:8.0f} steps/s "
                      f"({row['steps']} steps in {row['loop_seconds']:.2f} s, retransmits {row['retransmits']}); "
                      f"CPU per step: plant {cpu['plant']:.0f} us, controller {cpu['controller']:.0f} us, "
                      f"scheduling {cpu['scheduling']:.0f} us, sum {sum(cpu.values()):.0f} us "
                      f"(load {row['load_average_1min']:.2f})", flush=True)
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
