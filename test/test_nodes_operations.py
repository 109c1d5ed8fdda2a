"""Operating the nodes: ``--help`` of every executable without ROS, and /diagnostics of real nodes."""

from __future__ import annotations

import json
import subprocess
import threading
import time

import pytest

from lpv_reduction_ros import ros_processes as rosproc
from lpv_reduction_ros.core.benchmark import mass_spring_damper
from lpv_reduction_ros.core.integrity import check_integrity
from nodes_helpers import CONFIG, controller_text, node_module, test_controllers

# Parameters each --help must list (with "default"), and the summary line it starts from.
HELP = {
    "plant_node": ["sample_time", "mode", "n_steps (integer, default 0, range [0,", "wait_for_subscribers", "model_file",
                   "benchmark.n_masses", "initial_state (double_array, default unset)"],
    "scheduling_node": ["sample_time", "lookahead", "rho.kind", "reference.times"],
    "controller_node": ["parameter_names", "controller_files", "output_limit", "persist_file", "key_file"],
    "reduction_node": ["design_model", "reduction_config", "synthesis_config", "controller_file", "use_cache"],
    "recorder_node": ["output", "topics", "storage", "queue_depth", "flush_period"],
    "loop_node": ["nodes (string array, default ['scheduling_node', 'controller_node', 'plant_node']",
                  "Parameters of plant_node", "Parameters of recorder_node", "Parameters of reduction_node"],
}


@pytest.mark.parametrize("executable", sorted(HELP))
def test_help_prints_every_parameter_and_exits_0_without_starting_ros(executable, tmp_path):
    log_dir = tmp_path / "roslog"
    log_dir.mkdir()
    # Domain 300 cannot be joined (port number too high): a node that started ROS would fail.
    env = {**rosproc.make_ros_env(1, log_dir), "ROS_DOMAIN_ID": "300"}
    proc = subprocess.run(rosproc.node_command(executable, "--help"), env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert out.startswith(f"usage: {executable} [--help] [--ros-args")
    for needle in HELP[executable]:
        assert needle in out, f"{executable} --help does not mention {needle!r}:\n{out}"
    params = [ln for ln in out.splitlines() if ln.startswith("  ") and "default" in ln]
    assert len(params) >= len(HELP[executable])
    # every parameter has a type, a default and a description
    assert all("(" in ln and ", default " in ln and "): " in ln and ln.split("): ", 1)[1].strip() for ln in params), out
    assert list(log_dir.iterdir()) == [], "ROS was started (it wrote a log file)"


class DiagnosticsProbe:
    """Collects the last DiagnosticStatus per node name from /diagnostics (own context, own thread)."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("diagnostics_probe", context=self.ctx)
        self.lock = threading.Lock()
        self.last: dict[str, dict] = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on, 50)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on(self, msg) -> None:
        with self.lock:
            for st in msg.status:
                self.last[st.name] = {"level": st.level[0] if isinstance(st.level, bytes) else int(st.level),
                                      "message": st.message, **{kv.key: kv.value for kv in st.values}}

    def _spin(self) -> None:
        try:
            while self.ctx.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # context shut down at teardown
            pass

    def wait_for(self, predicate, timeout: float, what: str) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                snap = dict(self.last)
            if predicate(snap):
                return snap
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what}; have {json.dumps(snap, indent=1)[:3000]}")

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()
        self.thread.join(timeout=2.0)


@pytest.mark.ros
@pytest.mark.timeout(90)
def test_every_node_publishes_its_diagnostics(tmp_path, ros_domain_id, start_node):
    """A composed loop (reduction node with controller_file, scheduling, controller, plant running for
    ever) and a controller process without a document: each reports rate, counters, what it waits
    for and the accepted controller's content hash on /diagnostics, and logs a status line."""
    K = test_controllers(mass_spring_damper())["full"]
    doc = tmp_path / "K.json"
    doc.write_text(controller_text(K, "full"))
    sha = check_integrity(json.loads(doc.read_text()))
    probe = DiagnosticsProbe(ros_domain_id)
    try:
        loop = start_node(rosproc.module_command(
            node_module("loop_node"), "--ros-args", "--params-file", str(CONFIG / "plant.yaml"), "--params-file",
            str(CONFIG / "scheduling.yaml"), "--params-file", str(CONFIG / "full.yaml"),
            "-p", "loop_node:nodes:=[reduction_node, scheduling_node, controller_node, plant_node]",
            "-p", f"reduction_node:controller_file:={doc}", "-p", "plant_node:n_steps:=0"))
        idle = start_node(rosproc.module_command(node_module("controller_node"), "--ros-args", "--params-file",
                                                 str(CONFIG / "full.yaml"), "-r", "__node:=controller_idle",
                                                 "-r", "/lpv/controller:=/lpv/no_controller"))
        names = {"plant_node", "scheduling_node", "controller_node", "reduction_node", "controller_idle"}
        snap = probe.wait_for(lambda s: names <= set(s) and float(s["plant_node"]["loop rate [1/s]"]) > 0
                              and int(s["controller_node"]["samples"]) > 0, 40, "diagnostics of every node")
        plant, ctrl, red, sched, other = (snap[n] for n in ("plant_node", "controller_node", "reduction_node",
                                                             "scheduling_node", "controller_idle"))
        for status in (plant, ctrl, red, sched, other):
            assert {"loop rate [1/s]", "samples", "waiting for", "deadline misses", "dropped", "rejected"} <= set(status)
        assert plant["level"] == 0 and plant["mode"] == "lockstep" and int(plant["step k"]) > 0
        assert plant["waiting for"].startswith(("control u_k", "scheduling rho_k")), plant
        assert ctrl["level"] == 0 and ctrl["controller sha256"] == sha and red["controller sha256"] == sha
        assert float(sched["loop rate [1/s]"]) > 0 and red["waiting for"] == "nothing (latched)"
        assert other["level"] == 1 and other["waiting for"] == "a valid controller document on /lpv/controller"
        assert other["controller sha256"] == "none" and other["samples"] == "0"
        # the one-line status summary, about every 10 s of running
        rosproc.wait_for_output(loop, "[plant_node]: status OK: running; loop rate [1/s]=", timeout=20)
        out = rosproc.wait_for_output(loop, "[controller_node]: status OK: controlling with", timeout=5)
        assert f"controller sha256={sha}" in out
        assert loop.stop() == 0 and idle.stop() == 0
    finally:
        probe.close()
