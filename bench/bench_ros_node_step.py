"""CPU per lockstep step of each node's own callbacks, in one process, without the transport (prints; writes JSON).

The separate-process loop's per-step work apart from DDS (docs/topics.md, "Loop speed"): the plant,
controller and scheduling nodes are made in this process (no bus: their loop topics are raw DDS
subscriptions, as between processes) and their subscription callbacks are called directly with the
CDR bytes a step brings, in the loop's pattern (``lookahead: 8, batch: 4``): per step the plant takes
rho (a batch of 4 every 4th step) and u_k, the controller rho, r and y_k, the scheduling node a tick
every 4th step. What the nodes publish goes to DDS with no subscriber matched (``publish_raw`` costs
about the same either way). ``time.process_time`` over ``--steps`` steps, the least of ``--blocks``
blocks, per step.

``--tree DIR`` runs the nodes of another source tree (``git archive <commit> lpv_reduction_ros | tar -x -C
DIR``); ``--compare DIR --repeat N`` runs ``--tree`` (label ``this tree``) and ``DIR`` (``before``) in turn, N times,
each in its own process, and writes all rows and the medians. Usage: ``.venv/bin/python
bench/bench_ros_node_step.py [--tree DIR] [--compare DIR --repeat 3] [--steps 3000] [--blocks 5] [--note ...]
[--out FILE]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", default=str(REPO), help="source tree whose nodes are measured")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--blocks", type=int, default=5)
    ap.add_argument("--label", default="")
    ap.add_argument("--out", default="")
    ap.add_argument("--compare", default="", help="another source tree, run in turn with --tree (label 'before')")
    ap.add_argument("--repeat", type=int, default=3, help="with --compare: runs of each tree")
    ap.add_argument("--note", default="")
    a = ap.parse_args(argv)
    if a.compare:
        return compare(a)
    sys.path.insert(0, str(Path(a.tree).resolve()))
    sys.path.insert(1, str(REPO / "bench"))
    import rclpy
    from threadpoolctl import threadpool_limits
    from lpv_reduction_ros.core.benchmark import mass_spring_damper
    from lpv_reduction_ros.core.document import dumps_system
    from lpv_reduction_ros.nodes.controller_node import ControllerNode
    from lpv_reduction_ros.nodes.plant_node import PlantNode
    from lpv_reduction_ros.nodes.scheduling_node import SchedulingNode
    from lpv_reduction_ros.nodes.wire import JointStateEncoder, encode_clock
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    import lpv_reduction_ros
    from bench_ros_loop import pid  # after the tree's package (it puts this repository first on sys.path)
    threadpool_limits(limits=1, user_api="blas")

    G = mass_spring_damper()
    ts_ns = 10_000_000
    with tempfile.TemporaryDirectory() as tmp:
        k_file = Path(tmp) / "K.json"
        k_file.write_text(dumps_system(pid(G.parameters[0]), kind="controller", provenance={"design_model": "full"}))
        ctx = rclpy.Context()
        args = ["--ros-args", "-p", "sample_time:=0.01", "-p", "n_steps:=0", "-p", f"controller_files:=[{k_file}]",
                "-p", "lookahead:=8", "-p", "batch:=4", "-p", "rho.kind:=constant", "-p", "rho.value:=0.3",
                "-p", "retransmit_period:=60.0"]
        rclpy.init(context=ctx, args=args, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "93")))
        try:
            plant, ctrl, sched = PlantNode(context=ctx), ControllerNode(context=ctx), SchedulingNode(context=ctx)

            def callbacks(node):
                return {s.topic_name: s.callback for s in node.subscriptions if s.raw}

            pc, cc, sc = callbacks(plant), callbacks(ctrl), callbacks(sched)
            enc = JointStateEncoder()

            def js(frame, names, k, **fields):
                m = JointState()
                m.header.frame_id = frame
                m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * ts_ns, 1_000_000_000)
                m.name = names
                for f, v in fields.items():
                    setattr(m, f, v)
                return enc(m)

            n = a.steps * (a.blocks + 1) + 16
            rho = [js("scheduling/abc", ["rho_1"], k, position=[0.3]) for k in range(n + 8)]
            ref = [js("scheduling/abc", ["r"], k, position=[1.0]) for k in range(n + 8)]
            u = [js(f"{plant.run}/0123456789ab", ["F_u"], k, effort=[0.01 * ((k % 7) - 3)]) for k in range(n)]
            y = [js(plant.run, ["y"], k, position=[0.001 * (k % 5)]) for k in range(n)]
            ticks = []
            for k in range(n):
                c = Clock()
                c.clock.sec, c.clock.nanosec = divmod(k * ts_ns, 1_000_000_000)
                ticks.append(encode_clock(c))
            plant._check_start()
            on_rho_p, on_u = pc["/lpv/scheduling"], pc["/lpv/control"]
            on_rho_c, on_r, on_y = cc["/lpv/scheduling"], cc["/lpv/reference"], cc["/lpv/measurement"]
            on_tick = sc["/clock"]
            for k in range(9):
                on_rho_p(rho[k])
                on_rho_c(rho[k])
                on_r(ref[k])
            results = {"plant": [], "controller": [], "scheduling": []}
            k = 0
            for _ in range(a.blocks + 1):
                t0 = time.process_time()
                for k in range(k, k + a.steps):
                    if k % 4 == 0:
                        for j in range(k + 9, k + 13):
                            on_rho_p(rho[j])
                    on_u(u[k])
                t1 = time.process_time()
                k0 = k - a.steps + 1
                for k in range(k0, k0 + a.steps):
                    if k % 4 == 0:
                        for j in range(k + 9, k + 13):
                            on_rho_c(rho[j])
                            on_r(ref[j])
                    on_y(y[k])
                t2 = time.process_time()
                for k in range(k0, k0 + a.steps):
                    if k % 4 == 0:
                        on_tick(ticks[k])
                t3 = time.process_time()
                k += 1
                for name, dt in (("plant", t1 - t0), ("controller", t2 - t1), ("scheduling", t3 - t2)):
                    results[name].append(dt / a.steps * 1e6)
            checks = {"plant step": plant.k, "controller samples": ctrl.counts["samples"],
                      "plant malformed": plant.counts["malformed"], "controller malformed": ctrl.counts["malformed"]}
            for node in (plant, ctrl, sched):
                node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)
    best = {name: min(v[1:]) for name, v in results.items()}  # the first block warms up
    load = os.getloadavg()
    print(f"tree {Path(lpv_reduction_ros.__file__).parent.parent} ({a.label}): CPU us per step, least of {a.blocks} blocks of "
          f"{a.steps}: " + ", ".join(f"{k} {v:.1f}" for k, v in best.items()) + f" (sum {sum(best.values()):.1f}); {checks}; "
          f"load {load[0]:.2f}")
    if a.out:
        Path(a.out).write_text(json.dumps({"tree": a.tree, "label": a.label, "us_per_step": best, "blocks": results,
                                           "checks": checks, "load_average": list(load)}, indent=1) + "\n")
    return 0


def compare(a) -> int:
    """Both trees in turn, each run in its own process; rows, medians and the load into ``--out``."""
    rows = []
    start = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(a.repeat):
            order = [(a.tree, "this tree"), (a.compare, "before")]
            for tree, label in order if rep % 2 == 0 else order[::-1]:
                out = Path(tmp) / f"{rep}-{label}.json"
                subprocess.run([sys.executable, __file__, "--tree", tree, "--label", label, "--steps", str(a.steps),
                                "--blocks", str(a.blocks), "--out", str(out)], check=True, stderr=subprocess.DEVNULL)
                rows.append({"repetition": rep + 1, **json.loads(out.read_text())})
    medians = {label: {name: statistics.median(r["us_per_step"][name] for r in rows if r["label"] == label)
                       for name in ("plant", "controller", "scheduling")} for label in ("this tree", "before")}
    for label, m in medians.items():
        print(f"median {label}: " + ", ".join(f"{k} {v:.1f}" for k, v in m.items()) + f" (sum {sum(m.values()):.1f}) us per step")
    result = {"note": a.note, "uptime_at_start": start,
              "uptime_at_end": subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip(),
              "steps": a.steps, "blocks": a.blocks, "rows": rows, "median_us_per_step": medians}
    if a.out:
        Path(a.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
