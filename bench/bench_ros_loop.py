"""Benchmark of the ROS 2 loop: composed (one process) and separate processes (prints figures; writes JSON).

1. Lockstep closed loop (plant + scheduling + controller nodes; the controller from
   ``controller_files``): steps per second of the running loop (first to last sample, from the
   plant's summary), composed (``loop_node``: one process, one executor, in-process delivery) and
   as separate processes, for the EventsExecutor (default) and, separate only, the
   SingleThreadedExecutor (``LPV_ROS_EXECUTOR=single``), with a constant rho (transport-bound:
   discretisations cached) and a sine rho (one matrix exponential per sample in plant and
   controller). A minimal two-process ping-pong (one JointState each way) is measured first, in
   the same run, as the transport baseline, and the same ping-pong of the messages' CDR bytes
   (``publish_raw``, raw subscriptions: how the nodes send loop messages between processes,
   nodes/wire.py); the ratios composed / separate and separate / ping-pong are printed.
   CPU time per step of each node process (user + system, all threads, from the kernel's
   accounting: ``wait4`` for the plant, ``/proc/<pid>/stat`` for the others, read when the plant
   has finished) is the difference between the run of ``--steps`` samples and a short run of
   ``--cpu-steps`` samples (which cancels start-up and discovery); the same for the ping-pong
   (CPU per round trip of each side). On a machine whose free cores are the bottleneck, the sum
   over the processes bounds the rate: ``steps/s <= free cores / sum of CPU per step``.
2. Free running at 100 Hz and 1 kHz, composed and separate, for ``--rt-seconds`` (60) each:
   latency from publishing the measurement y_k (stamped t_k) to receiving the control stamped t_k
   (plant's steady clock; p50/p99/max), missed deadlines (periods skipped because a tick started
   more than one period late, of all deadlines: samples + missed), late
   controls (arriving after the next tick), tick lateness (jitter) p50/p99/max and the period's
   standard deviation. The nodes run their executor in a dedicated thread with the gc frozen and
   disabled, on steady-clock timers (nodes/realtime.py).

   ``--realtime "realtime.priority:=20,realtime.lock_memory:=true,realtime.spin_margin:=0.0002"`` runs each
   free-running row again with these parameters (SCHED_FIFO, mlockall, hybrid sleep + spin; nodes/realtime.py).
3. Before/after in one run: ``--baseline-tree DIR`` (a source tree of an earlier commit, e.g. ``git archive
   <commit> lpv_reduction_ros config | tar -x -C DIR``) runs the same rows with ``PYTHONPATH=DIR`` and that
   tree's parameter files, interleaved with this tree's, and prints the ratios after / before.

CPU per step of each node process (the composed loop's one process) is the node's own figure where the
code reports it (``cpu_us_per_step``: process CPU time, all threads, first to last sample; the plant's in its
``stats_file``, the controller's and the scheduling node's in their summary lines), otherwise the long-minus-short
difference above (which varies by +-30 us per step and more with the start-up CPU on a loaded machine).

``--repeat N``: the ping-pong and the separate-process rows (constant rho, EventsExecutor) N times in turn, one
ratio per repetition and their median (on a shared machine one pair of rows varies by 2x with the load); with
``--baseline-tree`` the two codes alternate which runs first.

Usage: ``.venv/bin/python bench/bench_ros_loop.py [--steps 3000] [--composed-steps 30000] [--rt-seconds 60] [--repeat 1]
[--domain 77] [--only all|lockstep|composed|separate|free] [--rhos constant,sine] [--forms composed,separate]
[--realtime ...] [--baseline-tree DIR]``; results in ``bench/results/ros_loop.json`` and ``.md``. Numbers depend
on the machine and its load: ``uptime`` is recorded at start and end.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import signal
import statistics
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


# Baseline under the same load: the smallest two-process lockstep (one JointState each way, the
# EventsExecutor on both sides, as in the table of docs/ros2-notes.md).
PINGPONG = r'''
import sys, time, rclpy, array
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
role, n = sys.argv[1], int(sys.argv[2])
raw = len(sys.argv) > 4 and sys.argv[4] == "raw"  # the same messages as CDR bytes (publish_raw, raw=True)
ctx = rclpy.Context(); rclpy.init(context=ctx)
node = rclpy.create_node(role, context=ctx)
qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
out_t, in_t = ("/ping", "/pong") if role == "ping" else ("/pong", "/ping")
pub = node.create_publisher(JointState, out_t, qos)
state = {"k": 0, "t0": None}
if raw:
    import struct
    # CDR of the same JointState: header, stamp, frame_id "", name ["y"], position [k] (at byte 36), no velocity/effort
    tmpl = bytearray(b"\x00\x01\x00\x00" + struct.pack("<iIII", 0, 0, 1, 0) + struct.pack("<II", 1, 2) + b"y\x00\x00\x00"
                     + struct.pack("<I", 1) + struct.pack("<d", 0.0) + struct.pack("<II", 0, 0))
def make(k):
    if raw:
        struct.pack_into("<i", tmpl, 4, k); struct.pack_into("<d", tmpl, 36, float(k)); return bytes(tmpl)
    m = JointState(); m.header.stamp.sec = k; m.name = ["y"]; m.position = array.array('d', [float(k)]); return m
def stamp(msg):
    return struct.unpack_from("<i", msg, 4)[0] if raw else msg.header.stamp.sec
def cb(msg):
    if role == "pong":
        pub.publish(make(stamp(msg))); return
    k = stamp(msg)
    if k != state["k"]: return
    if k == 0: state["t0"] = time.perf_counter()
    state["k"] += 1
    if state["k"] > n:
        print(f"{n / (time.perf_counter() - state['t0']):.0f} round trips/s", flush=True); rclpy.try_shutdown(context=ctx); return
    pub.publish(make(state["k"]))
node.create_subscription(JointState, in_t, cb, qos, raw=raw)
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


def pingpong(env: dict, workdir: Path, n: int, *, raw: bool = False) -> dict:
    """Round trips per second of the ping-pong, and the CPU seconds of each side (``raw``: of CDR bytes)."""
    script = workdir / "pingpong.py"
    script.write_text(PINGPONG)
    end = time.monotonic() + 120
    mode = ["raw"] if raw else []
    pong = subprocess.Popen([sys.executable, str(script), "pong", "0", str(end), *mode], env=env, cwd=workdir,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ping = subprocess.Popen([sys.executable, str(script), "ping", str(n), "0", *mode], env=env, cwd=workdir,
                                stdout=subprocess.PIPE,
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


def own_cpu_per_step(log_path: str) -> float | None:
    """The ``cpu_us_per_step=`` of a node's summary line (controller, scheduling: CPU first to last sample), if any."""
    found = re.findall(r"cpu_us_per_step=([0-9.]+)", Path(log_path).read_text(errors="replace"))
    return float(found[-1]) if found else None


def _start(workdir: Path, env: dict, procs: list, logs: list, args: list[str]) -> subprocess.Popen:
    log = open(workdir / f"{args[2].rsplit('.', 1)[-1]}-{len(procs)}-{time.monotonic_ns()}.log", "wb")
    logs.append(log)
    # cwd: the temporary folder, not the repository: ``python -m`` puts the working directory first on sys.path,
    # before PYTHONPATH, so a --baseline-tree run started from the repository imported this tree's code
    procs.append(subprocess.Popen(args, env=env, cwd=workdir, stdout=log, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL))
    return procs[-1]


def _stop(procs: list, logs: list) -> None:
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


def run_loop(env: dict, workdir: Path, *, steps: int, mode: str, sample_time: float, rho: list[str],
             composed: bool = False, extra: tuple[str, ...] = ()) -> dict:
    """Run the loop until the plant has done ``steps`` samples (composed: one loop_node process).

    Returns the plant's summary with ``"cpu"``: CPU seconds of each process (start-up included)
    when the plant has finished (composed: ``{"loop": ...}``).
    """
    stats = workdir / f"stats-{mode}-{time.monotonic_ns()}.json"
    # the parameter files of the code under test (a --baseline-tree run uses that tree's files)
    config = Path(env.get("LPV_BENCH_TREE", str(REPO))) / "config"
    common = ["-p", f"mode:={mode}", "-p", f"sample_time:={sample_time}", *extra]
    ctrl = ["-p", f"controller_files:=[{workdir / 'K.json'}]"]
    procs: list = []
    logs: list = []
    try:
        if composed:
            loop = _start(workdir, env, procs, logs, node(
                "loop_node", "--params-file", str(config / "plant.yaml"), "--params-file", str(config / "scheduling.yaml"),
                "--params-file", str(config / "full.yaml"), *common, *rho,
                "-p", f"controller_node:controller_files:=[{workdir / 'K.json'}]",
                "-p", f"plant_node:n_steps:={steps}", "-p", f"plant_node:stats_file:={stats}"))
            rc, cpu_loop = wait_cpu(loop, 900)
            cpu = {"loop": cpu_loop}
        else:
            c = _start(workdir, env, procs, logs, node("controller_node", "--params-file", str(config / "full.yaml"), *common, *ctrl))
            sch = _start(workdir, env, procs, logs, node("scheduling_node", "--params-file", str(config / "scheduling.yaml"),
                                                        *common, *rho))
            plant = _start(workdir, env, procs, logs, node("plant_node", "--params-file", str(config / "plant.yaml"), *common,
                                                          "-p", f"n_steps:={steps}", "-p", f"stats_file:={stats}",
                                                          "-p", "wait_for_subscribers:=1"))
            rc, plant_cpu = wait_cpu(plant, 900)
            cpu = {"plant": plant_cpu, "controller": cpu_seconds(c.pid), "scheduling": cpu_seconds(sch.pid)}
        if rc != 0:
            raise RuntimeError(f"the plant exited with {rc}; logs in {workdir}")
        out = {**json.loads(stats.read_text()), "cpu": cpu}
    finally:
        _stop(procs, logs)
    if not composed:  # the nodes' own figures, from their summary lines (written at SIGINT)
        own = {name: own_cpu_per_step(log.name) for name, log in (("controller", logs[0]), ("scheduling", logs[1]))}
        out["own_cpu_us_per_step"] = {k: v for k, v in own.items() if v is not None}
        ticks = re.findall(r"published \d+ samples, ticks (\d+)", Path(logs[1].name).read_text(errors="replace"))
        if ticks:  # /clock ticks the scheduling node received (codes that count them)
            out["ticks"] = int(ticks[-1])
    return out


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def lockstep_row(env, workdir, a, *, executor: str, label: str, rho: list[str], composed: bool, code: str = "") -> dict:
    env = {**env, "LPV_ROS_EXECUTOR": executor}
    steps = a.composed_steps if composed else a.steps
    short = run_loop(env, workdir, steps=a.cpu_steps, mode="lockstep", sample_time=0.01, rho=rho, composed=composed)
    s = run_loop(env, workdir, steps=steps, mode="lockstep", sample_time=0.01, rho=rho, composed=composed)
    cpu = cpu_per_step(s["cpu"], short["cpu"], steps, a.cpu_steps)
    if "cpu_us_per_step" in s:
        # the plant's own figure: its process's CPU time from the first to the last sample (no start-up in it;
        # the difference of two runs varies by +-30 us per step with the start-up CPU under load)
        cpu["loop" if composed else "plant"] = s["cpu_us_per_step"]
    cpu.update(s.get("own_cpu_us_per_step", {}))  # the same figure of the controller and scheduling nodes
    row = {"form": "composed" if composed else "separate", "executor": executor, "rho": label, "steps": s["samples"],
           "steps_per_second": s["steps_per_second"], "loop_seconds": s["loop_seconds"], "retransmits": s["retransmits"],
           "cpu_us_per_step": cpu, "load_average_1min": os.getloadavg()[0]}
    if "ticks" in s:
        row["ticks"] = s["ticks"]
    print(f"lockstep  [{code}] {row['form']:8s} executor={executor:6s} {label:12s}: {row['steps_per_second']:8.0f} steps/s "
          f"({row['steps']} steps in {row['loop_seconds']:.2f} s, retransmits {row['retransmits']}"
          + (f", /clock ticks {row['ticks']}" if "ticks" in row else "") + "); CPU per step: "
          + ", ".join(f"{k} {v:.0f} us" for k, v in cpu.items()) + f" (load {row['load_average_1min']:.2f})", flush=True)
    return row


def free_running_row(env, workdir, a, *, rate: float, composed: bool, rho: list[str], realtime: str = "") -> dict:
    steps = int(round(a.rt_seconds * rate))
    extra = tuple(x for p in realtime.split(",") if p for x in ("-p", p))
    s = run_loop({**env, "LPV_ROS_EXECUTOR": "events"}, workdir, steps=steps, mode="free_running",
                 sample_time=1.0 / rate, rho=rho, composed=composed, extra=extra)
    keys = ("samples", "missed_deadlines", "stale_control", "latency_p50", "latency_p99", "latency_max", "latency_count",
            "lateness_p50", "lateness_p99", "lateness_max", "period_p50", "period_p99", "period_max", "jitter_std",
            "nominal_period")
    row = {"form": "composed" if composed else "separate", "rate_hz": rate, "seconds": a.rt_seconds,
           "realtime": realtime or "none",
           **{k: s.get(k) for k in keys}, "load_average_1min": os.getloadavg()[0]}
    ms = 1e3
    print(f"free running {rate:6.0f} Hz {row['form']:8s} (real time: {row['realtime']}): latency p50 {row['latency_p50'] * ms:.3f} ms, p99 "
          f"{row['latency_p99'] * ms:.3f} ms, max {row['latency_max'] * ms:.3f} ms; missed deadlines {row['missed_deadlines']} "
          f"of {row['samples'] + row['missed_deadlines']} deadlines "
          f"({100 * row['missed_deadlines'] / max(1, row['samples'] + row['missed_deadlines']):.2f} %), late controls "
          f"{row['stale_control']}; tick lateness p99 {row['lateness_p99'] * ms:.3f} ms, max {row['lateness_max'] * ms:.3f} ms, "
          f"period std {row['jitter_std'] * ms:.3f} ms (load {row['load_average_1min']:.2f})", flush=True)
    return row


def markdown(results: dict) -> str:
    m = results["machine"]
    lines = ["# ROS loop benchmark (bench/bench_ros_loop.py)", "",
             f"Python {m['python']}, {m['cpus']} CPUs. Load: `{m['uptime_at_start']}` at start, `{m.get('uptime_at_end', '')}` "
             f"at end. {m.get('note', '')}", "",
             f"Ping-pong baseline (two processes, one JointState each way, EventsExecutor): "
             f"{results['pingpong_round_trips_per_second']:.0f} round trips/s, CPU per round trip "
             + ", ".join(f"{k} {v:.0f} us" for k, v in results["pingpong_cpu_us_per_round_trip"].items())
             + f"; the same of CDR bytes (publish_raw, raw subscriptions): {results['pingpong_raw_round_trips_per_second']:.0f} "
             "round trips/s, " + ", ".join(f"{k} {v:.0f} us" for k, v in results["pingpong_raw_cpu_us_per_round_trip"].items())
             + ".", "",
             "| code | loop | executor | rho | steps/s | CPU us per step |", "|---|---|---|---|---|---|"]
    for r in results["lockstep"]:
        lines.append(f"| {r.get('code', 'this tree')} | {r['form']} | {r['executor']} | {r['rho']} | {r['steps_per_second']:.0f} | "
                     + ", ".join(f"{k} {v:.0f}" for k, v in r["cpu_us_per_step"].items()) + " |")
    if len(results.get("repetitions", [])) > 1:
        lines += ["", "| repetition | code | ping-pong round trips/s (messages / CDR bytes) | separate steps/s | ratio to each "
                  "| CPU us per step | load |", "|---|---|---|---|---|---|---|"]
        for r in results["repetitions"]:
            lines.append(f"| {r['repetition']} | {r['code']} | {r['pingpong']:.0f} / {r['pingpong_raw']:.0f} | "
                         f"{r['steps_per_second']:.0f} | {r['ratio']:.2f} / {r['ratio_raw']:.2f} | "
                         + ", ".join(f"{k} {v:.0f}" for k, v in r["cpu_us_per_step"].items())
                         + f" (sum {sum(r['cpu_us_per_step'].values()):.0f})"
                         + (f"; {r['ticks']} ticks" if r.get("ticks") is not None else "") + f" | {r['load_average_1min']:.2f} |")
    lines += ["", "Ratios (same run): " + ", ".join(f"{k} {v:.2f}" for k, v in results["ratios"].items()), "",
              "| free running | rate | latency p50 / p99 / max (ms) | missed deadlines | late controls | "
              "tick lateness p99 / max (ms) | period std (ms) |",
              "|---|---|---|---|---|---|---|"]
    for r in results["free_running"]:
        lines.append(f"| {r.get('code', 'this tree')}: {r['form']}, real time: {r.get('realtime', 'none')} | "
                     f"{r['rate_hz']:.0f} Hz, {r['seconds']:g} s | "
                     f"{r['latency_p50'] * 1e3:.3f} / "
                     f"{r['latency_p99'] * 1e3:.3f} / {r['latency_max'] * 1e3:.3f} | {r['missed_deadlines']} of "
                     f"{r['samples'] + r['missed_deadlines']} "
                     f"({100 * r['missed_deadlines'] / max(1, r['samples'] + r['missed_deadlines']):.2f} %) | "
                     f"{r['stale_control']} | "
                     f"{r['lateness_p99'] * 1e3:.3f} / {r['lateness_max'] * 1e3:.3f} | {r['jitter_std'] * 1e3:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="lockstep samples per separate-process run")
    ap.add_argument("--composed-steps", type=int, default=30000, help="lockstep samples per composed run")
    ap.add_argument("--cpu-steps", type=int, default=500,
                    help="samples of the short runs whose CPU time is subtracted (start-up, discovery)")
    ap.add_argument("--rt-seconds", type=float, default=60.0, help="seconds of each free-running run")
    ap.add_argument("--rates", default="100,1000", help="free-running rates [Hz]")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "77")))
    ap.add_argument("--only", choices=("all", "lockstep", "free", "composed", "separate"), default="all",
                    help="free: the ping-pong and the free-running runs only (a rerun of those); composed: the ping-pong "
                         "and the composed lockstep rows only; separate: the ping-pong and the separate-process lockstep rows")
    ap.add_argument("--realtime", default="",
                    help="comma-separated realtime.* parameters (e.g. realtime.priority:=20,realtime.lock_memory:=true,"
                         "realtime.spin_margin:=0.0002): each free-running row is run without and with them")
    ap.add_argument("--rhos", default="constant,sine", help="lockstep rho profiles to run (constant, sine)")
    ap.add_argument("--forms", default="composed,separate", help="free-running forms to run")
    ap.add_argument("--baseline-tree", default="",
                    help="a source tree of an earlier commit (e.g. from git archive): its lockstep rows are run in the "
                         "same bench run (PYTHONPATH), labelled 'before', for before/after ratios under the same load")
    ap.add_argument("--executors", default="events,single", help="executors of the separate-process runs")
    ap.add_argument("--repeat", type=int, default=1,
                    help="repetitions of the ping-pong followed by the separate-process rows (constant rho, EventsExecutor): "
                         "one ratio separate / ping-pong per repetition, rows minutes apart at most")
    ap.add_argument("--note", default="", help="a remark stored with the results (e.g. what else ran)")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "ros_loop.json"))
    a = ap.parse_args(argv)
    G = mass_spring_damper()
    if not 0 < a.cpu_steps < min(a.steps, a.composed_steps):
        ap.error("--cpu-steps must be positive and smaller than --steps and --composed-steps")
    with tempfile.TemporaryDirectory(prefix="bench_ros_loop-") as tmp:
        workdir = Path(tmp)
        (workdir / "K.json").write_text(dumps_system(pid(G.parameters[0]), kind="controller",
                                                     provenance={"design_model": "full", "producer": "bench"}))
        base_env = {**os.environ, "ROS_DOMAIN_ID": str(a.domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                    "ROS_LOG_DIR": str(workdir / "roslog"), "PYTHONUNBUFFERED": "1"}
        constant = ["-p", "rho.kind:=constant", "-p", "rho.value:=0.3"]
        sine = ["-p", "rho.kind:=sine", "-p", "rho.amplitude:=0.8", "-p", "rho.period:=4.0"]
        results = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                               "load_average_at_start": list(os.getloadavg()), "uptime_at_start": uptime(), "note": a.note},
                   "lockstep": [], "free_running": []}
        print(f"uptime: {results['machine']['uptime_at_start']}", flush=True)
        pp_short = pingpong(base_env, workdir, a.cpu_steps)
        pp = pingpong(base_env, workdir, a.steps)
        base = pp["round_trips_per_second"]
        pp_cpu = cpu_per_step(pp["cpu"], pp_short["cpu"], a.steps, a.cpu_steps)
        results["pingpong_round_trips_per_second"] = base
        results["pingpong_cpu_us_per_round_trip"] = pp_cpu
        print(f"baseline: minimal two-process ping-pong (EventsExecutor): {base:.0f} round trips/s, CPU per round "
              f"trip: ping {pp_cpu['ping']:.0f} us, pong {pp_cpu['pong']:.0f} us (load {os.getloadavg()[0]:.2f})",
              flush=True)
        # the same ping-pong of CDR bytes (publish_raw, raw subscriptions): the transport's floor for nodes/wire.py
        raw_short = pingpong(base_env, workdir, a.cpu_steps, raw=True)
        raw = pingpong(base_env, workdir, a.steps, raw=True)
        raw_cpu = cpu_per_step(raw["cpu"], raw_short["cpu"], a.steps, a.cpu_steps)
        results["pingpong_raw_round_trips_per_second"] = raw["round_trips_per_second"]
        results["pingpong_raw_cpu_us_per_round_trip"] = raw_cpu
        print(f"the same ping-pong of CDR bytes: {raw['round_trips_per_second']:.0f} round trips/s, CPU per round trip: "
              f"ping {raw_cpu['ping']:.0f} us, pong {raw_cpu['pong']:.0f} us (load {os.getloadavg()[0]:.2f})", flush=True)
        codes = [("this tree", base_env)]
        if a.baseline_tree:
            tree = str(Path(a.baseline_tree).resolve())
            codes.append(("before", {**base_env, "PYTHONPATH": tree, "LPV_BENCH_TREE": tree}))
        separate = a.only in ("all", "lockstep", "separate")
        composed = a.only in ("all", "lockstep", "composed")
        rhos = [(label, rho) for label, rho in (("constant rho", constant), ("sine rho", sine))
                 if label.split()[0] in a.rhos.split(",")]
        for label, rho in rhos:
            for code, env in codes if composed else ():
                results["lockstep"].append({"code": code, **lockstep_row(env, workdir, a, executor="events", label=label,
                                                                         rho=rho, composed=True, code=code)})
        results["repetitions"] = []
        for rep in range(a.repeat if separate else 0):
            if rep:  # again the baseline, then the rows: each repetition's ratio compares rows minutes apart, not more
                pp_rep = pingpong(base_env, workdir, a.steps)["round_trips_per_second"]
                raw_rep = pingpong(base_env, workdir, a.steps, raw=True)["round_trips_per_second"]
                print(f"repetition {rep + 1}/{a.repeat}: ping-pong {pp_rep:.0f} round trips/s, of CDR bytes {raw_rep:.0f} "
                      f"(load {os.getloadavg()[0]:.2f})", flush=True)
            else:
                pp_rep, raw_rep = base, raw["round_trips_per_second"]
            rows = []
            for executor in a.executors.split(",") if rep == 0 else ["events"]:
                for label, rho in rhos if rep == 0 else [r for r in rhos if r[0] == "constant rho"]:
                    # the codes in turn first (ABBA...): the row right after the ping-pongs ran 5-15 % more CPU per
                    # step in both orders tried (docs/topics.md, "Loop speed"), so no code always gets that place
                    for code, env in codes if rep % 2 == 0 else codes[::-1]:
                        rows.append({"code": code, "repetition": rep + 1, **lockstep_row(
                            env, workdir, a, executor=executor, label=label, rho=rho, composed=False, code=code)})
            if rep == 0:
                results["lockstep"].extend(rows)
            for r in rows:
                if r["executor"] == "events" and r["rho"] == "constant rho":
                    results["repetitions"].append({"repetition": rep + 1, "code": r["code"], "pingpong": pp_rep,
                                                   "pingpong_raw": raw_rep, "steps_per_second": r["steps_per_second"],
                                                   "ratio": r["steps_per_second"] / pp_rep,
                                                   "ratio_raw": r["steps_per_second"] / raw_rep,
                                                   "cpu_us_per_step": r["cpu_us_per_step"], "ticks": r.get("ticks"),
                                                   "load_average_1min": r["load_average_1min"]})
        def rate(form, label, code="this tree"):
            return next(r["steps_per_second"] for r in results["lockstep"]
                        if r["form"] == form and r["executor"] == "events" and r["rho"] == label and r["code"] == code)

        def cpu(form, label, code="this tree"):
            return next(sum(r["cpu_us_per_step"].values()) for r in results["lockstep"]
                        if r["form"] == form and r["executor"] == "events" and r["rho"] == label and r["code"] == code)

        results["ratios"] = {}
        for code, _ in codes:
            tag = "" if code == "this tree" else f" [{code}]"
            if separate and composed:
                for label, _ in rhos:
                    results["ratios"][f"composed / separate ({label}){tag}"] = (rate("composed", label, code)
                                                                                / rate("separate", label, code))
            if separate:
                results["ratios"][f"separate / ping-pong (constant rho){tag}"] = rate("separate", "constant rho", code) / base
                results["ratios"][f"separate / ping-pong of CDR bytes (constant rho){tag}"] = (
                    rate("separate", "constant rho", code) / results["pingpong_raw_round_trips_per_second"])
                reps = [r["ratio"] for r in results["repetitions"] if r["code"] == code]
                if len(reps) > 1:
                    results["ratios"][f"separate / ping-pong (constant rho), median of {len(reps)} repetitions{tag}"] = \
                        statistics.median(reps)
        if a.baseline_tree:
            for form in [f for f, on in (("composed", composed), ("separate", separate)) if on]:
                for label, _ in rhos:
                    results["ratios"][f"{form} {label}: CPU per step after / before"] = (
                        cpu(form, label) / cpu(form, label, "before"))
                    results["ratios"][f"{form} {label}: steps/s after / before"] = (
                        rate(form, label) / rate(form, label, "before"))
        print("ratios: " + ", ".join(f"{k} {v:.2f}" for k, v in results["ratios"].items()), flush=True)
        if a.only in ("all", "free"):
            for hz in (float(r) for r in a.rates.split(",")):
                for composed in (f == "composed" for f in a.forms.split(",")):
                    # the earlier tree (no realtime.* parameters there) first, then this tree without and with them
                    runs = [(code, env, "") for code, env in codes[1:]] + [(codes[0][0], base_env, rt) for rt in
                                                                           ("", *([a.realtime] if a.realtime else []))]
                    for code, env, realtime in runs:
                        results["free_running"].append({"code": code, **free_running_row(
                            env, workdir, a, rate=hz, composed=composed, rho=constant, realtime=realtime)})
        results["machine"]["load_average_at_end"] = list(os.getloadavg())
        results["machine"]["uptime_at_end"] = uptime()
        print(f"uptime at end: {results['machine']['uptime_at_end']}")
    atomic_write_text(a.out, json.dumps(results, indent=1) + "\n")
    atomic_write_text(str(Path(a.out).with_suffix(".md")), markdown(results))
    print(f"wrote {a.out} and {Path(a.out).with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
