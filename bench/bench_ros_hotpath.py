"""Per-operation costs on the lockstep loop's hot path, in one process (prints figures; writes JSON).

What each node does per sample apart from the DDS transport: reading and checking a received
JointState (``read_joint_field``, and for comparison the same checks through ``np.array`` +
``np.isfinite``), building a message (``JointStateWriter``), publishing to no subscriber and
asking for the subscriber count (the plant's ``/lpv/state`` shortcut), taking and publishing a
measurement as a message (rclpy's conversion) against as its CDR bytes (nodes/wire.py), the plant and controller
steppers with a cached discretisation (constant rho) and with a new one per sample (sine rho:
LFT evaluation + matrix exponential). The transport itself is measured between processes by
``bench/bench_ros_loop.py``.

Usage: ``.venv/bin/python bench/bench_ros_hotpath.py``; results in ``bench/results/ros_hotpath.json``.
Numbers depend on the machine and its load (printed with them).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from bench_ros_loop import pid  # noqa: E402
from lpv_reduction_ros.core.benchmark import mass_spring_damper  # noqa: E402
from lpv_reduction_ros.core.document import atomic_write_text  # noqa: E402
from lpv_reduction_ros.core.steppers import ControllerStepper, PlantStepper  # noqa: E402
from lpv_reduction_ros.core.scheduling import ProfileSpec, scheduling_from_spec  # noqa: E402
from lpv_reduction_ros.nodes.common import LOOP_QOS, JointStateWriter, read_joint_field, read_loop_sample  # noqa: E402
from lpv_reduction_ros.nodes.local_bus import LocalJointState  # noqa: E402
from lpv_reduction_ros.nodes.wire import JointStateDecoder, JointStateEncoder, decode_joint_state  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from lpv_reduction_ros.nodes.sample_block import SampleBlocks  # noqa: E402


class _Counts:
    """Stands in for a node in read_loop_sample (its counts; never logs here: the message is valid)."""

    counts = {"malformed": 0}


def per_call_us(f, n: int, blocks: int = 5) -> float:
    """Wall time of ``f()`` in microseconds per call: the least mean of ``blocks`` blocks of ``n / blocks`` calls
    (after one warm-up call; the least block is the one the other jobs of a shared machine disturbed least)."""
    f()
    m = max(1, n // blocks)
    best = float("inf")
    for _ in range(blocks):
        t0 = time.perf_counter_ns()
        for _ in range(m):
            f()
        best = min(best, (time.perf_counter_ns() - t0) / m / 1e3)
    return best


def read_with_numpy(msg: JointState, field: str, names) -> np.ndarray:
    """The same checks as ``read_joint_field`` through numpy (its implementation before commit 48588af)."""
    if list(msg.name) != list(names):
        raise ValueError("names differ")
    values = np.array(getattr(msg, field), dtype=np.float64)
    if values.shape != (len(names),):
        raise ValueError("wrong length")
    if not np.all(np.isfinite(values)):
        raise ValueError("not finite")
    return values


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="calls per cheap operation")
    ap.add_argument("--n-uncached", type=int, default=2000, help="calls per new discretisation")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "ros_hotpath.json"))
    a = ap.parse_args(argv)
    threadpool_limits(limits=1, user_api="blas")  # as in every node (runner.run_node)
    n, nu = a.n, a.n_uncached
    G = mass_spring_damper()
    K = pid(G.parameters[0])
    plant = PlantStepper(G, sample_time=0.01)
    ctrl = ControllerStepper(K, sample_time=0.01)
    x = np.linspace(-1.0, 1.0, G.nx)
    xk = np.zeros(K.nx)
    rho, u, e = np.array([0.3]), np.array([0.1]), np.array([0.2])
    write_y = JointStateWriter(["y"])
    write_x = JointStateWriter([f"m_{i + 1}" for i in range(G.nx // 2)])
    msg_y = write_y(10_000_000, position=np.array([1.0]))
    half = G.nx // 2
    rows = {}
    rows["read_joint_field, 1 value"] = per_call_us(lambda: read_joint_field(msg_y, "position", ["y"]), n)
    rows["same checks through np.array + np.isfinite, 1 value"] = per_call_us(
        lambda: read_with_numpy(msg_y, "position", ["y"]), n)
    rows["JointStateWriter, y (1 value)"] = per_call_us(lambda: write_y(10_000_000, position=x[:1]), n)
    rows["JointStateWriter, state (2 x 10 values)"] = per_call_us(
        lambda: write_x(10_000_000, position=x[:half], velocity=x[half:]), n)
    rows["in-process snapshot of y (LocalJointState)"] = per_call_us(lambda: LocalJointState(msg_y), n)
    snap_y = LocalJointState(msg_y)
    rows["read_loop_sample of an in-process snapshot, 1 value"] = per_call_us(
        lambda: read_loop_sample(_Counts, snap_y, "position", ["y"], "measurement", 10_000_000), n)
    spec = ProfileSpec(kind="sine", amplitude=0.8, period=4.0)
    profile = scheduling_from_spec(G.parameters, spec)
    rows["sine rho profile at one sample (np.array([t]))"] = per_call_us(lambda: profile(np.array([0.01]))[0], n)
    blocks = SampleBlocks(profile, 10_000_000)
    counter = iter(range(10 ** 9))
    rows["sine rho profile per sample from blocks of 256 (SampleBlocks)"] = per_call_us(lambda: blocks(next(counter)), n)
    rows["plant output y = C x (cached)"] = per_call_us(lambda: plant.output(x, rho), n)
    rows["plant advance (cached)"] = per_call_us(lambda: plant.advance(x, u, rho), n)
    rows["controller step (cached)"] = per_call_us(lambda: ctrl.step(xk, e, rho), n)

    def plant_new():
        plant._cache.clear()
        plant.matrices(rho)

    def ctrl_new():
        ctrl._cache.clear()
        ctrl.matrices(rho)

    rows["plant discretisation at a new rho (nx=20)"] = per_call_us(plant_new, nu)
    rows["controller discretisation at a new rho (nx=2)"] = per_call_us(ctrl_new, nu)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "76")))
    try:
        node = rclpy.create_node("bench_ros_hotpath", context=ctx)
        pub_x = node.create_publisher(JointState, "/bench_hotpath/state", LOOP_QOS)
        pub_c = node.create_publisher(Clock, "/bench_hotpath/clock", LOOP_QOS)
        msg_x = write_x(10_000_000, position=x[:half], velocity=x[half:])
        clock = Clock()
        rows["publish state (20 values) to no subscriber"] = per_call_us(lambda: pub_x.publish(msg_x), n)
        rows["publish Clock to no subscriber"] = per_call_us(lambda: pub_c.publish(clock), n)
        rows["Publisher.get_subscription_count"] = per_call_us(pub_x.get_subscription_count, n)
        # between processes (issue 14): a loop message taken and published as a message (rclpy converts it
        # between Python and C) or as its CDR bytes (nodes/wire.py); the DDS transport itself is not in these
        pub_y = node.create_publisher(JointState, "/bench_hotpath/y", LOOP_QOS)
        msg_y.header.frame_id = "0123456789ab"
        encode = JointStateEncoder()
        data_y = encode(msg_y)
        rows["take y: rclpy's conversion of the bytes (deserialize_message) + read_loop_sample"] = per_call_us(
            lambda: read_loop_sample(_Counts, deserialize_message(data_y, JointState), "position", ["y"], "m", 10_000_000), n)
        rows["take y: wire.decode_joint_state + read_loop_sample"] = per_call_us(
            lambda: read_loop_sample(_Counts, decode_joint_state(data_y), "position", ["y"], "m", 10_000_000), n)
        decoder = JointStateDecoder()  # a subscription's decoder: the layout of the first message remembered
        rows["decode y: wire.decode_joint_state (every length checked)"] = per_call_us(lambda: decode_joint_state(data_y), n)
        rows["decode y: wire.JointStateDecoder (remembered layout)"] = per_call_us(lambda: decoder(data_y), n)
        rows["take y: wire.JointStateDecoder (remembered layout) + read_loop_sample"] = per_call_us(
            lambda: read_loop_sample(_Counts, decoder(data_y), "position", ["y"], "m", 10_000_000), n)
        rows["publish y to no subscriber as a message (rclpy converts and serialises)"] = per_call_us(
            lambda: pub_y.publish(msg_y), n)
        rows["publish y to no subscriber as CDR bytes (JointStateEncoder + publish_raw)"] = per_call_us(
            lambda: pub_y.publish(encode(msg_y)), n)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    load = list(os.getloadavg())
    for name, us in rows.items():
        print(f"{name:55s} {us:8.2f} us")
    print(f"load average (1/5/15 min): {load}")
    atomic_write_text(a.out, json.dumps({"load_average": load, "cpus": os.cpu_count(), "us_per_call": rows},
                                        indent=1) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
