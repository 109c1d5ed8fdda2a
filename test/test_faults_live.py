"""Live fault tests over DDS (issue 13, defects 1-7): hostile documents on a running loop, kill -9 and
restart of the controller, a plant restart, injected controls, a second publisher of the latched
controller topic, and a bad scheduling message to the free-running plant.

Every test here failed on the code before issue 13 (the controller died or crash-looped, the plant
deadlocked or applied the injected control, nothing was reported).
"""

from __future__ import annotations

import json
import re
import signal
import threading
import time

import numpy as np
import pytest

from lpv_reduction_ros import ros_processes as rosproc
from lpv_reduction_ros.core.benchmark import mass_spring_damper
from lpv_reduction_ros.core.lft import LFTSystem, Parameter
from nodes_helpers import CONFIG, assert_matches, controller_text, loop_reference, node_module, pid_controller

pytestmark = [pytest.mark.ros, pytest.mark.timeout(150)]

TS = 0.01


@pytest.fixture(scope="module")
def plant():
    return mass_spring_damper()


@pytest.fixture(scope="module")
def K(plant):
    return pid_controller(plant.parameters[0], kp=1.0, ki=0.6, kd=2.0, tau=0.05, kp_rho=0.3)


class Injector:
    """In-process node on the test's domain: records the loop by (run, k) and publishes anything."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        self.JointState, self.String = JointState, String
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("test_injector", context=self.ctx)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        loop = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_doc = self.node.create_publisher(String, "/lpv/controller", latched)
        self.pub_u = self.node.create_publisher(JointState, "/lpv/control", loop)
        self.pub_rho = self.node.create_publisher(JointState, "/lpv/scheduling", loop)
        self.lock = threading.RLock()
        self.y: dict[tuple[str, int], float] = {}
        self.u: dict[tuple[str, int], float] = {}
        self.runs: list[str] = []
        self.sub_y = self.node.create_subscription(JointState, "/lpv/measurement", self._on_y, deep)
        self.sub_u = self.node.create_subscription(JointState, "/lpv/control", self._on_u, deep)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    @staticmethod
    def _k(msg) -> int:
        return (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) // int(TS * 1e9)

    def _on_y(self, msg) -> None:
        with self.lock:
            run = msg.header.frame_id
            if run not in self.runs:
                self.runs.append(run)
            self.y[(run, self._k(msg))] = float(msg.position[0])

    def _on_u(self, msg) -> None:
        with self.lock:
            run = msg.header.frame_id.partition("/")[0]
            self.u.setdefault((run, self._k(msg)), float(msg.effort[0]))

    def _spin(self) -> None:
        try:
            while self.ctx.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # context shut down at teardown
            pass

    def publish_document(self, text: str) -> None:
        msg = self.String()
        msg.data = text
        self.pub_doc.publish(msg)

    def publish_control(self, k: int, effort: float, frame_id: str) -> None:
        msg = self.JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * int(TS * 1e9), 1_000_000_000)
        msg.header.frame_id = frame_id
        msg.name = ["F_u"]
        msg.effort = [effort]
        self.pub_u.publish(msg)

    def publish_rho(self, k: int, rho: float) -> None:
        msg = self.JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * int(TS * 1e9), 1_000_000_000)
        msg.name = ["rho_1"]
        msg.position = [rho]
        self.pub_rho.publish(msg)

    def samples(self, run: str, store: str = "y") -> dict[int, float]:
        with self.lock:
            return {k: v for (r, k), v in getattr(self, store).items() if r == run}

    def wait(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if predicate(self):
                    return
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def wait_matched(self, sub, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while sub.get_publisher_count() < 1:
            if time.monotonic() > deadline:
                raise AssertionError(f"no publisher matched {sub.topic_name} within {timeout} s")
            time.sleep(0.02)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()
        self.thread.join(timeout=2.0)

    def __enter__(self) -> "Injector":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _controller(start_node, *params):
    return start_node(rosproc.module_command(node_module("controller_node"), "--ros-args", "--params-file",
                                             str(CONFIG / "full.yaml"), *params))


def _scheduling(start_node):
    return start_node(rosproc.module_command(node_module("scheduling_node"), "--ros-args", "--params-file",
                                             str(CONFIG / "scheduling.yaml")))


def _plant(start_node, *params):
    return start_node(rosproc.module_command(node_module("plant_node"), "--ros-args", "--params-file",
                                             str(CONFIG / "plant.yaml"), "-p", "retransmit_period:=0.2",
                                             "-p", "wait_for_subscribers:=2", *params))


def _start_loop(start_node, inj: Injector, text: str, *controller_params):
    inj.publish_document(text)
    procs = {"scheduling": _scheduling(start_node), "controller": _controller(start_node, *controller_params)}
    rosproc.wait_for_output(procs["controller"], "controller accepted", timeout=30)
    inj.wait_matched(inj.sub_u)
    procs["plant"] = _plant(start_node)
    inj.wait(lambda i: i.runs, 30, "the plant's first measurement")
    return procs


def _wait_log(proc, needle: str, count: int, timeout: float = 30.0) -> str:
    deadline = time.monotonic() + timeout
    while proc.output().count(needle) < count:
        if proc.poll() is not None:
            raise AssertionError(f"process exited with {proc.returncode}:\n{proc.output()[-3000:]}")
        if time.monotonic() > deadline:
            raise AssertionError(f"{needle!r} {count}x not logged within {timeout} s:\n{proc.output()[-3000:]}")
        time.sleep(0.05)
    return proc.output()


def _hostile_documents(plant, K) -> dict[str, tuple[str, str]]:
    """label -> (document text, what the rejection names)."""
    good = json.loads(controller_text(K, "full"))
    good.pop("integrity", None)

    def variant(**changes):
        return json.dumps({**good, **changes})

    p = plant.parameters[0]
    narrow = controller_text(pid_controller(Parameter(p.name, 0.0, 0.5), kp=1, ki=0.5, kd=0, tau=1), "full")
    big_gain = controller_text(LFTSystem.from_lti([[-1.0]], [[1.0]], [[1e300]], [[0.0]]).replace(
        parameters=plant.parameters), "full")
    unstable = controller_text(LFTSystem.from_lti(np.diag([5.0, 3.0]), [[1.0], [1.0]], [[1.0, 1.0]], [[0.0]]).replace(
        parameters=plant.parameters), "full")
    million = dict(good, dimensions=dict(good["dimensions"], nx=1_000_000))
    million_text = json.dumps(million).replace(json.dumps(good["matrices"]["A"]),
                                               "[" + ",".join(["[]"] * 1_000_000) + "]", 1)
    huge_int = json.dumps(good).replace(json.dumps(good["matrices"]["Dyu"]), "[[" + "7" * 400 + "]]", 1)
    return {
        "deep provenance": (variant(provenance={"p": "@@"}).replace('"@@"', "[" * 1000 + "]" * 1000), "nested deeper"),
        "deep top level": ("[" * 600 + "]" * 600, "nested deeper"),
        "400-digit integer": (huge_int, "integer of 400 digits"),
        "400-digit range": (variant(parameters=[{"name": p.name, "lo": "@@", "hi": 1.0}]).replace(
            '"@@"', "-" + "9" * 400), "parameters[0].lo: integer of 400 digits"),
        "nx 1e6": (million_text, "dimensions.nx: 1000000 exceeds"),
        "lone surrogate": (variant(name="@@").replace('"@@"', '"\\ud800"'), "name: not valid Unicode"),
        "range not covering": (narrow, "does not cover the scheduling range"),
        "gain 1e300": (big_gain, "magnitude 1e+300 exceeds the limit"),
        "unstable": (unstable, "discretisation: unstable"),
        "truncated": (controller_text(K, "full")[:500], "invalid JSON"),
    }


def test_hostile_documents_never_stop_the_controller(plant, K, ros_domain_id, start_node):
    """Defects 1, 3, 4 (and 10 in the node): each document is rejected in one line, the node keeps
    running and the loop continues with the first controller, exactly as simulated."""
    hostile = _hostile_documents(plant, K)
    with Injector(ros_domain_id) as inj:
        procs = _start_loop(start_node, inj, controller_text(K, "full"))
        run = inj.runs[0]
        inj.wait(lambda i: len(i.samples(run, "u")) >= 30, 60, "30 controls")
        # one at a time: the latched topic keeps only the last document (depth 1)
        for i, (text, _) in enumerate(hostile.values(), start=1):
            inj.publish_document(text)
            log = _wait_log(procs["controller"], "rejected controller document", i, timeout=30)
        n_now = len(inj.samples(run, "u"))
        inj.wait(lambda i: len(i.samples(run, "u")) >= n_now + 30, 60, "30 more controls")
        assert procs["controller"].poll() is None
        for proc in procs.values():
            assert proc.stop() == 0, proc.output()[-3000:]
    for label, (_, needle) in hostile.items():
        assert needle in log, (label, log[-4000:])
    assert "Traceback" not in log
    assert log.count("controller accepted") == 1
    u = inj.samples(run, "u")
    y = inj.samples(run, "y")
    n = max(k for k in range(len(u) + 1) if all(j in u and j in y for j in range(k)))
    sim = loop_reference(plant, K, n)
    assert_matches(np.array([y[k] for k in range(n)]), sim.y[:, 0], what="y")
    assert_matches(np.array([u[k] for k in range(n)]), sim.u[:, 0], what="u (the first controller throughout)")


def test_divergence_watchdog_switches_to_the_safe_output_once(plant, ros_domain_id, start_node):
    """Defect 4: an open-loop unstable controller, explicitly allowed, diverges; the watchdog trips
    once, says so, and every later control is the safe output (the loop keeps running)."""
    unstable = LFTSystem.from_lti(np.diag([5.0, 3.0]), [[1.0], [1.0]], [[1.0, 1.0]], [[0.0]]).replace(
        parameters=plant.parameters)
    with Injector(ros_domain_id) as inj:
        procs = _start_loop(start_node, inj, controller_text(unstable, "full"), "-p", "allow_unstable:=true",
                            "-p", "state_limit:=1000.0", "-p", "safe_output:=0.0")
        run = inj.runs[0]
        inj.wait(lambda i: len(i.samples(run, "u")) >= 400, 90, "400 controls")
        log = procs["controller"].output()
        for proc in procs.values():
            assert proc.stop() == 0, proc.output()[-3000:]
    assert log.count("divergence watchdog") == 1, log[-3000:]
    k_trip = int(re.search(r"divergence watchdog at k=(\d+): controller state norm", log).group(1))
    u = inj.samples(run, "u")
    assert 10 < k_trip < 400
    assert all(u[k] == 0.0 for k in sorted(u) if k >= k_trip)
    assert any(abs(u[k]) > 10.0 for k in sorted(u) if k < k_trip)  # it did diverge before
    assert all(np.isfinite(v) and abs(v) < 1e4 for v in u.values())
    y = inj.samples(run, "y")
    assert all(np.isfinite(v) for v in y.values())


def test_last_accepted_controller_survives_kill_and_a_bad_latched_document(plant, K, tmp_path, ros_domain_id,
                                                                           start_node):
    """Defect 2: a valid document, then a truncated one latched, then kill -9 and restart of the
    controller: it restores the last accepted controller and the plant moves on."""
    persist = ["-p", f"persist_file:={tmp_path / 'controller.json'}"]
    with Injector(ros_domain_id) as inj:
        procs = _start_loop(start_node, inj, controller_text(K, "full"), *persist)
        run = inj.runs[0]
        inj.wait(lambda i: len(i.samples(run, "u")) >= 30, 60, "30 controls")
        inj.publish_document(controller_text(K, "full")[:-40])  # truncated: now the latched document
        _wait_log(procs["controller"], "rejected controller document", 1)
        procs["controller"].send_signal(signal.SIGKILL)
        procs["controller"].wait(timeout=10)
        time.sleep(0.5)
        k_stop = max(inj.samples(run, "u"))
        restarted = _controller(start_node, *persist)
        log = _wait_log(restarted, "controller restored from persist_file", 1)
        inj.wait(lambda i: max(i.samples(run, "u")) >= k_stop + 50, 60, "50 controls after the restart")
        log = _wait_log(restarted, "rejected controller document", 1)  # the latched truncated one
        for proc in (restarted, procs["plant"], procs["scheduling"]):
            assert proc.stop() == 0, proc.output()[-3000:]
    assert "Traceback" not in log


def test_plant_restart_is_a_new_run_and_the_controller_follows(plant, K, ros_domain_id, start_node):
    """Defect 5: a restarted plant starts at k = 0 with a new run id; the controller resets (logged)
    and the new run is the offline simulation from zero state, sample for sample."""
    with Injector(ros_domain_id) as inj:
        procs = _start_loop(start_node, inj, controller_text(K, "full"))
        first = inj.runs[0]
        inj.wait(lambda i: len(i.samples(first, "u")) >= 60, 60, "60 controls")
        procs["plant"].send_signal(signal.SIGKILL)  # no clean exit: its DDS endpoints linger for a while
        procs["plant"].wait(timeout=10)
        n = 80
        second_plant = _plant(start_node, "-p", f"n_steps:={n}")
        # before issue 13 the controller dropped the new run's k = 0.. as stale: it never finished
        assert second_plant.wait(timeout=40) == 0, second_plant.output()[-3000:]
        inj.wait(lambda i: len(i.runs) >= 2, 10, "a second plant run")
        second = inj.runs[1]
        inj.wait(lambda i: all(k in i.samples(second, "u") for k in range(n)), 10, f"{n} controls of the new run")
        y = inj.samples(second, "y")
        u = inj.samples(second, "u")
        log = procs["controller"].output()
        for proc in (procs["controller"], procs["scheduling"]):
            assert proc.stop() == 0, proc.output()[-3000:]
    assert second != first
    assert "new plant run" in log and "controller state reset to zero" in log
    sim = loop_reference(plant, K, n)
    assert_matches(np.array([u[k] for k in range(n)]), sim.u[:, 0], what="u of the new run")
    assert_matches(np.array([y[k] for k in range(n)]), sim.y[:, 0], what="y of the new run")


def test_injected_controls_and_a_second_document_publisher(plant, K, ros_domain_id, start_node):
    """Defect 7: controls stamped ahead, controls of a foreign run and of a second "controller" are
    rejected and counted; the loop is the simulation of the real controller. A second publisher on
    the latched controller topic is reported."""
    text = controller_text(K, "full")
    with Injector(ros_domain_id) as inj:
        procs = _start_loop(start_node, inj, text)
        run = inj.runs[0]
        inj.wait(lambda i: len(i.samples(run, "u")) >= 20, 60, "20 controls")
        # a second latched publisher of the same controller (another reduction node, say)
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        second = inj.node.create_publisher(inj.String, "/lpv/controller", QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        msg = inj.String()
        msg.data = text
        second.publish(msg)
        deadline = time.monotonic() + 4.0
        while time.monotonic() < deadline:
            k_now = max(inj.samples(run, "y"))
            for ahead in range(1, 6):
                inj.publish_control(k_now + ahead, 1e308, f"{run}/intruder")   # knows the run id
                inj.publish_control(k_now + ahead, 1e308, "")                  # blind
            inj.publish_control(k_now, -1e308, f"{run}/intruder")              # the current sample
            time.sleep(0.02)
        n_now = len(inj.samples(run, "y"))
        inj.wait(lambda i: len(i.samples(run, "y")) >= n_now + 20, 60, "20 more samples")
        ctrl_log = _wait_log(procs["controller"], "2 publishers on /lpv/controller", 1, timeout=10)
        plant_proc = procs["plant"]
        for proc in procs.values():
            assert proc.stop() == 0, proc.output()[-3000:]
    plant_log = plant_proc.output()
    assert "rejected unrequested control" in plant_log
    assert "rejected foreign control" in plant_log
    assert "taking controls from" in plant_log and "silent for" not in plant_log
    summary = [ln for ln in plant_log.splitlines() if "summary:" in ln][-1]
    counts = dict(item.split("=", 1) for item in summary.split("summary: ", 1)[1].split(", ") if "=" in item)
    assert int(counts["unrequested_control"]) > 0 and int(counts["foreign_control"]) > 0
    assert "2 publishers on /lpv/controller" in ctrl_log
    y = inj.samples(run, "y")
    u = inj.samples(run, "u")
    n = max(k for k in range(len(y) + 1) if all(j in y for j in range(k)))
    sim = loop_reference(plant, K, n)
    assert_matches(np.array([y[k] for k in range(n)]), sim.y[:, 0], what="y (no injected control applied)")
    assert all(abs(u[k] - sim.u[k, 0]) <= 1e-9 * max(1.0, abs(sim.u[k, 0])) for k in range(n - 1) if k in u and
               abs(u[k]) < 1e300)


def test_free_running_plant_survives_a_scheduling_value_out_of_range(ros_domain_id, start_node, tmp_path):
    """Defect 6: one rho outside the plant's range is logged and dropped; the plant keeps running
    with the last usable rho and finishes its n_steps."""
    stats = tmp_path / "stats.json"
    with Injector(ros_domain_id) as inj:
        plant_proc = start_node(rosproc.module_command(
            node_module("plant_node"), "--ros-args", "--params-file", str(CONFIG / "plant.yaml"),
            "-p", "mode:=free_running", "-p", "n_steps:=150", "-p", f"stats_file:={stats}"))
        rosproc.wait_for_output(plant_proc, "plant nx=20", timeout=30)
        deadline = time.monotonic() + 20
        while inj.pub_rho.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        for k in range(3):
            inj.publish_rho(k, 0.2)
            time.sleep(0.05)
        inj.publish_rho(3, 5.0)  # outside [-1, 1]
        for k in range(4, 8):
            time.sleep(0.05)
            inj.publish_rho(k, 0.3)
        code = plant_proc.wait(timeout=60)
    log = plant_proc.output()
    assert code == 0, log[-3000:]
    assert "Traceback" not in log
    assert "ignoring scheduling value [5.0]" in log
    summary = json.loads(stats.read_text())
    assert summary["samples"] == 150 and summary["malformed"] >= 1


def test_kill_9_of_the_scheduling_and_the_reduction_node(plant, K, tmp_path, ros_domain_id, start_node):
    """kill -9 and restart of the scheduling source (the plant waits and re-sends its request) and
    of the reduction node (the controller keeps its controller; the same document again is
    ignored): the loop is the uninterrupted offline simulation."""
    doc = tmp_path / "K.json"
    doc.write_text(controller_text(K, "full"))

    def reduction():
        return start_node(rosproc.module_command(node_module("reduction_node"), "--ros-args", "--params-file",
                                                 str(CONFIG / "full.yaml"), "-p", f"controller_file:={doc}"))

    with Injector(ros_domain_id) as inj:
        red = reduction()
        rosproc.wait_for_output(red, "published controller", timeout=30)
        sched = _scheduling(start_node)
        ctrl = _controller(start_node)
        rosproc.wait_for_output(ctrl, "controller accepted", timeout=30)
        inj.wait_matched(inj.sub_u)
        plant_proc = _plant(start_node)
        inj.wait(lambda i: i.runs, 30, "the plant's first measurement")
        run = inj.runs[0]
        inj.wait(lambda i: len(i.samples(run, "u")) >= 30, 60, "30 controls")
        for victim, restart, ready in ((sched, lambda: _scheduling(start_node), "scheduling ['rho_1']"),
                                       (red, reduction, "published controller")):
            victim.send_signal(signal.SIGKILL)
            victim.wait(timeout=10)
            n_before = len(inj.samples(run, "u"))
            rosproc.wait_for_output(restart(), ready, timeout=30)
            inj.wait(lambda i: len(i.samples(run, "u")) >= n_before + 30, 60, "30 controls after the restart")
        log = ctrl.output()
        for proc in (ctrl, plant_proc):
            assert proc.stop() == 0, proc.output()[-3000:]
    assert log.count("controller accepted") == 1 and "rejected controller document" not in log
    y, u = inj.samples(run, "y"), inj.samples(run, "u")
    n = max(k for k in range(len(u) + 1) if all(j in u and j in y for j in range(k)))
    sim = loop_reference(plant, K, n)
    assert_matches(np.array([y[k] for k in range(n)]), sim.y[:, 0], what="y")
    assert_matches(np.array([u[k] for k in range(n)]), sim.u[:, 0], what="u")


def test_stats_file_on_a_full_disk_is_one_log_line(ros_domain_id, start_node, tmp_path):
    """Issue 13 (smaller defects): the plant's stats_file on a full disk lost the summary with a
    traceback; now the summary line is logged and the write error is one line."""
    from test_recorder_faults import mount_small_disk

    with mount_small_disk(tmp_path) as disk:
        (disk / "filler").write_bytes(b"\0" * (1024 * 1024 - 4096))
        try:
            (disk / "filler2").write_bytes(b"\0" * 8192)
        except OSError:
            pass
        with Injector(ros_domain_id) as inj:
            plant_proc = start_node(rosproc.module_command(
                node_module("plant_node"), "--ros-args", "--params-file", str(CONFIG / "plant.yaml"),
                "-p", "mode:=free_running", "-p", "n_steps:=30", "-p", f"stats_file:={disk / 'stats.json'}"))
            rosproc.wait_for_output(plant_proc, "plant nx=20", timeout=30)
            deadline = time.monotonic() + 20
            while inj.pub_rho.get_subscription_count() < 1 and time.monotonic() < deadline:
                time.sleep(0.02)
            inj.publish_rho(0, 0.1)
            plant_proc.wait(timeout=60)
        log = plant_proc.output()
    assert "summary: mode=free_running" in log and "samples=30" in log
    assert "stats_file" in log and "cannot be written" in log and "Traceback" not in log, log[-3000:]


def test_signed_deployment_end_to_end(K, tmp_path, start_node):
    """The reduction node signs what it publishes with its key_file; a controller node with the same key accepts
    it, one with another key rejects it (one line) and keeps running without a controller."""
    doc = tmp_path / "K.json"
    doc.write_text(controller_text(K, "full"))
    key, other = tmp_path / "key", tmp_path / "other"
    key.write_text("a shared deployment key of enough bytes\n")
    other.write_text("another key, also long enough\n")
    red = start_node(rosproc.module_command(node_module("reduction_node"), "--ros-args", "--params-file",
                                            str(CONFIG / "full.yaml"), "-p", f"controller_file:={doc}", "-p", f"key_file:={key}"))
    rosproc.wait_for_output(red, "published controller", timeout=30)
    assert "signed)" in red.output(), red.output()
    same = _controller(start_node, "-p", f"key_file:={key}")
    wrong = _controller(start_node, "-p", f"key_file:={other}")
    rosproc.wait_for_output(same, "controller accepted", timeout=30)
    out = rosproc.wait_for_output(wrong, "rejected controller document", timeout=30)
    assert "integrity.hmac_sha256: the signature does not match" in out, out
    assert "controller accepted" not in wrong.output() and wrong.poll() is None
