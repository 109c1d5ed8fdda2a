#!/usr/bin/env python3
"""The lockstep protocol's own limit on this machine: bare three-process skeletons against the ping-pong.

The separate-process target of issue 14 is ">= 0.8x the two-process ping-pong rate measured in the
same run". This bench asks what the protocol itself allows, apart from the nodes' code: three bare
rclpy processes (EventsExecutor, raw CDR bytes, the QoS of the loop topics, no checks, no model,
no bookkeeping beyond the protocol) exchange the loop's messages in the loop's pattern, and each
pattern's rate is divided by the ping-pong's rate measured right before it (one ratio per
repetition, patterns in rotating order):

- ``pingpong+payload``: two processes, plant and controller, no scheduling process (each evaluates
  rho and r itself): the critical path alone, the best any lockstep design can do;
- ``nodes``: the nodes' pattern today: the plant ticks the scheduling process once per batch
  (lookahead 8, batch 4), which publishes rho_k (to the plant and the controller) and r_k (to the
  controller) per sample;
- ``rho-in-y``: the same, but the plant carries rho_k in y_k, so the controller takes no rho;
- ``batched``: rho and r for a whole batch of 4 samples in one message each (one take per batch).

Run: ``.venv/bin/python bench/bench_ros_protocol.py --repeat 5`` (about 2 minutes on an idle
machine); prints one line per run, the ratios, and writes ``bench/results/ros_protocol.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "bench"))

from bench_ros_loop import cpu_per_step, cpu_seconds, pingpong, uptime, wait_cpu  # noqa: E402

#: One script, three roles (plant, controller, scheduling), four patterns (module docstring).
SKELETON = r'''
import struct, sys, time, rclpy
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy, DurabilityPolicy
from sensor_msgs.msg import JointState
role, pattern, n, end = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
model = pattern.endswith("+model")  # the loop's arithmetic too: x+ = Phi x + Gamma u, y = C x (order 20; controller order 2)
pattern = pattern.removesuffix("+model")
if model:
    import numpy as np
    rng = np.random.default_rng(0)
    nx = 20 if role == "plant" else 2
    Phi, Gam, Cm = rng.standard_normal((nx, nx)) * 0.1, rng.standard_normal((nx, 1)), rng.standard_normal((1, nx))
    xs = np.zeros(nx)
def arithmetic(v):
    """The model step of the node (numpy, as in core/steppers.py), when the pattern says +model."""
    global xs
    if not model:
        return v
    w = np.frombuffer(struct.pack("<d", v), dtype=np.float64).copy()
    out = float((Cm @ xs)[0] + 0.5 * w[0])
    xs = Phi @ xs + Gam @ w
    return out if np.isfinite(out) else 0.0
LOOKAHEAD, BATCH = 8, 4
ctx = rclpy.Context(); rclpy.init(context=ctx)
node = rclpy.create_node(role, context=ctx)
qos = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)
HEAD = struct.Struct("<4siI")  # encapsulation, stamp (sec = k), nanosec
def template(names, n_values):
    """CDR of a JointState with frame_id "", these names and n_values positions (no velocity/effort)."""
    b = bytearray(b"\x00\x01\x00\x00" + struct.pack("<iI", 0, 0) + struct.pack("<I", 1) + b"\x00\x00\x00\x00")
    b += struct.pack("<I", len(names))
    for s in names:
        raw = s.encode() + b"\x00"
        b += struct.pack("<I", len(raw)) + raw
        b += b"\x00" * (-(len(b) - 4) % 4)
    b += struct.pack("<I", n_values)
    b += b"\x00" * (-(len(b) - 4) % 8)
    slot = len(b)
    b += b"\x00" * (8 * n_values) + struct.pack("<II", 0, 0)
    return b, slot
def writer(names, n_values):
    buf, slot = template(names, n_values)
    fmt = struct.Struct(f"<{n_values}d")
    def write(k, values):
        struct.pack_into("<i", buf, 4, k)
        fmt.pack_into(buf, slot, *values)
        return bytes(buf)
    return write
def read(data):
    """(k, first position value) of the bytes: what a node needs to match the sample."""
    return struct.unpack_from("<i", data, 4)[0]
state = {"k": 0, "t0": None, "rho_high": -1, "asked": -1, "max_ahead": 0, "published": -1}
def stop():
    rclpy.try_shutdown(context=ctx)
def rho_of(k):
    return 0.3
if role == "plant":
    with_rho = pattern == "rho-in-y"
    write_y = writer(["y", "rho_1"] if with_rho else ["y"], 2 if with_rho else 1)
    write_tick = writer([], 0)
    pub_y = node.create_publisher(JointState, "/y", qos)
    pub_tick = node.create_publisher(JointState, "/tick", qos)
    def publish_y():
        k = state["k"]
        state["published"] = k
        y = arithmetic(0.1 * k)
        pub_y.publish(write_y(k, (y, rho_of(k)) if with_rho else (y,)))
    def tick():
        pub_tick.publish(write_tick(state["k"], ()))
    def have_rho(k):
        return pattern == "pingpong+payload" or state["rho_high"] >= k
    def on_rho(data):
        k0 = read(data)
        count = BATCH if pattern == "batched" else 1
        state["rho_high"] = max(state["rho_high"], k0 + count - 1)
        state["max_ahead"] = max(state["max_ahead"], state["rho_high"] - state["k"])
        if state["published"] < state["k"] and have_rho(state["k"]):
            publish_y()
    def on_u(data):
        k = read(data)
        if k != state["k"] or state["published"] != k:
            return
        if k == 0:
            state["t0"] = time.perf_counter()
        state["k"] = k + 1
        if state["k"] > n:
            print(f"{n / (time.perf_counter() - state['t0']):.1f} steps/s", flush=True)
            stop()
            return
        if have_rho(state["k"]):
            publish_y()
            if pattern != "pingpong+payload" and 2 * (state["rho_high"] - state["k"]) <= state["max_ahead"] \
                    and state["rho_high"] > state["asked"]:
                state["asked"] = state["rho_high"]
                tick()
        else:
            tick()
    node.create_subscription(JointState, "/u", on_u, qos, raw=True)
    if pattern != "pingpong+payload":
        node.create_subscription(JointState, "/rho", on_rho, qos, raw=True)
elif role == "controller":
    write_u = writer(["F_u"], 1)
    pub_u = node.create_publisher(JointState, "/u", qos)
    need_rho = pattern in ("nodes", "batched")
    need_r = pattern != "pingpong+payload"
    highs = {"y": -1, "rho": -1 if need_rho else 1 << 40, "r": -1 if need_r else 1 << 40}
    state["done"] = -1
    def try_sample(k):
        if k == state["done"] + 1 and highs["y"] >= k and highs["rho"] >= k and highs["r"] >= k:
            state["done"] = k
            pub_u.publish(write_u(k, (arithmetic(-0.5 * k),)))
    def on_y(data):
        k = read(data)
        highs["y"] = k
        try_sample(k)
    def on_batch(what):
        count = BATCH if pattern == "batched" else 1
        def cb(data):
            highs[what] = max(highs[what], read(data) + count - 1)
            try_sample(highs["y"])
        return cb
    node.create_subscription(JointState, "/y", on_y, qos, raw=True)
    if need_rho:
        node.create_subscription(JointState, "/rho", on_batch("rho"), qos, raw=True)
    if need_r:
        node.create_subscription(JointState, "/r", on_batch("r"), qos, raw=True)
else:  # scheduling
    count = BATCH if pattern == "batched" else 1
    write_rho = writer(["rho_1"] * 1, count)
    write_r = writer(["r"] * 1, count)
    pub_rho = node.create_publisher(JointState, "/rho", qos)
    pub_r = node.create_publisher(JointState, "/r", qos)
    state["sent"] = -1
    state["last"] = -1
    def on_tick(data):
        k = read(data)
        # a tick at or before the last one is a re-sent request (start-up): answer it again
        first = k if k <= state["last"] else max(k, state["sent"] + 1)
        state["last"] = max(state["last"], k)
        if first > k and state["sent"] >= k + LOOKAHEAD - BATCH + 1:
            return
        for j in range(first, k + LOOKAHEAD + 1, count):
            pub_rho.publish(write_rho(j, [rho_of(j)] * count))
            pub_r.publish(write_r(j, [0.0] * count))
            state["sent"] = max(state["sent"], j + count - 1)
    node.create_subscription(JointState, "/tick", on_tick, qos, raw=True)
ex = EventsExecutor(context=ctx); ex.add_node(node)
last = 0.0
while ctx.ok():
    try:
        ex.spin_once(timeout_sec=0.1)
    except rclpy.executors.ExternalShutdownException:
        break
    if role == "plant" and state["t0"] is None and time.monotonic() - last > 0.3 and ctx.ok():
        last = time.monotonic()  # start (and re-send until the others are there)
        if pattern != "pingpong+payload":
            tick()
        if pattern == "pingpong+payload" or state["rho_high"] >= 0:
            publish_y()
    if role != "plant" and time.monotonic() > end:
        break
'''

PATTERNS = ("pingpong+payload", "nodes", "rho-in-y", "batched", "nodes+model")


def run_pattern(env: dict, workdir: Path, pattern: str, n: int) -> tuple[float, dict]:
    """Steps per second of one skeleton run of ``pattern``, and the CPU seconds of each process (start-up included)."""
    script = workdir / "skeleton.py"
    script.write_text(SKELETON)
    end = time.monotonic() + 120
    roles = ["controller"] + ([] if pattern.startswith("pingpong+payload") else ["scheduling"])
    others = [subprocess.Popen([sys.executable, str(script), role, pattern, str(n), str(end)], env=env, cwd=workdir,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for role in roles]
    try:
        plant = subprocess.Popen([sys.executable, str(script), "plant", pattern, str(n), str(end)], env=env, cwd=workdir,
                                 stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        code, plant_cpu = wait_cpu(plant, 120)
        cpu = {"plant": plant_cpu, **{role: cpu_seconds(p.pid) for role, p in zip(roles, others)}}
        out = plant.stdout.read()
        plant.stdout.close()
        if code != 0 or not out.strip():
            raise RuntimeError(f"skeleton {pattern}: plant exited {code} without a rate")
    finally:
        for p in others:
            p.send_signal(signal.SIGINT)
        for p in others:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
    return float(out.split()[0]), cpu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=3000, help="lockstep samples per run")
    ap.add_argument("--cpu-steps", type=int, default=500, help="samples of the short runs whose CPU is subtracted")
    ap.add_argument("--repeat", type=int, default=5, help="repetitions (a ping-pong, then each pattern)")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "78")))
    ap.add_argument("--patterns", default=",".join(PATTERNS), help=f"comma-separated, of {', '.join(PATTERNS)}")
    ap.add_argument("--note", default="")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "ros_protocol.json"))
    a = ap.parse_args(argv)
    patterns = tuple(p for p in a.patterns.split(",") if p)
    if not patterns or any(p not in PATTERNS for p in patterns):
        ap.error(f"--patterns: each one of {', '.join(PATTERNS)}")
    results = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "uptime_at_start": uptime(),
                           "note": a.note}, "steps": a.steps, "runs": []}
    print(f"uptime: {results['machine']['uptime_at_start']}", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench_ros_protocol-") as tmp:
        workdir = Path(tmp)
        env = {**os.environ, "ROS_DOMAIN_ID": str(a.domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
               "ROS_LOG_DIR": str(workdir / "roslog"), "PYTHONUNBUFFERED": "1"}
        for rep in range(a.repeat):
            order = patterns[rep % len(patterns):] + patterns[:rep % len(patterns)]
            for pattern in order:
                base = pingpong(env, workdir, a.steps)["round_trips_per_second"]
                rate, cpu = run_pattern(env, workdir, pattern, a.steps)
                row = {"repetition": rep + 1, "pattern": pattern, "pingpong": base, "steps_per_second": rate,
                       "ratio": rate / base, "load": os.getloadavg()[0]}
                if rep == 0:  # CPU per step: this run minus a short one (start-up and discovery)
                    short = run_pattern(env, workdir, pattern, a.cpu_steps)[1]
                    row["cpu_us_per_step"] = cpu_per_step(cpu, short, a.steps, a.cpu_steps)
                results["runs"].append(row)
                cpu_text = ", ".join(f"{k} {v:.0f}" for k, v in row.get("cpu_us_per_step", {}).items())
                print(f"rep {rep + 1} {pattern:17s} ping-pong {base:6.0f}/s  skeleton {rate:6.0f} steps/s  "
                      f"ratio {rate / base:.2f}  (load {row['load']:.2f}){'  CPU us/step ' + cpu_text if cpu_text else ''}",
                      flush=True)
    results["machine"]["uptime_at_end"] = uptime()
    medians = {p: statistics.median(r["ratio"] for r in results["runs"] if r["pattern"] == p) for p in patterns}
    results["median_ratio"] = medians
    print("median ratio to the ping-pong: " + ", ".join(f"{p} {m:.2f}" for p, m in medians.items()))
    out = Path(a.out)
    out.write_text(json.dumps(results, indent=1) + "\n")
    lines = ["# Lockstep protocol skeletons against the ping-pong (bench/bench_ros_protocol.py)", "",
             f"Python {platform.python_version()}, {os.cpu_count()} CPUs. Load: `{results['machine']['uptime_at_start']}` at "
             f"start, `{results['machine']['uptime_at_end']}` at end. {a.note}", "",
             "| repetition | pattern | ping-pong round trips/s | skeleton steps/s | ratio | CPU us per step | load |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['repetition']} | {r['pattern']} | {r['pingpong']:.0f} | {r['steps_per_second']:.0f} | {r['ratio']:.2f} | "
              + (", ".join(f"{k} {v:.0f}" for k, v in r["cpu_us_per_step"].items()) if "cpu_us_per_step" in r else "-")
              + f" | {r['load']:.2f} |" for r in results["runs"]]
    lines += ["", "Median ratio to the ping-pong of the same repetition: "
              + ", ".join(f"{p} {m:.2f}" for p, m in medians.items()), ""]
    out.with_suffix(".md").write_text("\n".join(lines))
    print(f"wrote {out} and {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
