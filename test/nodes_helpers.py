"""Helpers of the node-suite tests: test controllers, and an in-process probe node.

The probe runs in the test process with its own rclpy context (docs/ros2-notes.md) on the test's
ROS_DOMAIN_ID: it publishes controller documents on the latched topic and records the loop
signals (measurement, control, state) by sample index.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import yaml

from lpv_reduction_ros.core.document import dumps_system
from lpv_reduction_ros.core.lft import LFTSystem, Parameter
from lpv_reduction_ros.core.scheduling import profile_spec_from_mapping, profile_from_spec, scheduling_from_spec

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "config"


def pid_controller(parameter: Parameter, *, kp: float, ki: float, kd: float, tau: float,
                   kp_rho: float = 0.0, kd_rho: float = 0.0) -> LFTSystem:
    """A gain-scheduled PID with filtered derivative, ``e -> u``, as an LFT in ``parameter``.

    ``u = (kp + kp_rho rho) e + ki int(e) + (kd + kd_rho rho) (e - x_f)/tau``, ``tau x_f' = e - x_f``.
    """
    A = [np.array([[0.0, 0.0], [0.0, -1.0 / tau]]), np.zeros((2, 2))]
    B = [np.array([[1.0], [1.0 / tau]]), np.zeros((2, 1))]
    C = [np.array([[ki, -kd / tau]]), np.array([[0.0, -kd_rho / tau]])]
    D = [np.array([[kp + kd / tau]]), np.array([[kp_rho + kd_rho / tau]])]
    return LFTSystem.from_affine(A, B, C, D, [parameter])


def observer_controller(plant: LFTSystem, *, rho_nominal, order: int = 4, q: float = 1.0) -> LFTSystem:
    """An LQG-style controller with integral action designed on a balanced truncation of the plant
    frozen at ``rho_nominal``; LTI, but declared over the plant's parameters (no blocks)."""
    import control
    import scipy.linalg

    G = control.balred(plant.freeze(rho_nominal), order)
    A, B, C = np.asarray(G.A), np.asarray(G.B), np.asarray(G.C)
    n = A.shape[0]
    # Augment with the integral of e = r - y (state xi' = -C x for r = 0 design).
    Aa = np.block([[A, np.zeros((n, 1))], [-C, np.zeros((1, 1))]])
    Ba = np.vstack([B, [[0.0]]])
    Qa = np.diag([q] * n + [2.0])
    P = scipy.linalg.solve_continuous_are(Aa, Ba, Qa, np.eye(1))
    F = Ba.T @ P  # u = -F [x; xi]
    Lt = scipy.linalg.solve_continuous_are(A.T, C.T, np.eye(n), np.eye(1))
    L = Lt @ C.T
    Fx, Fi = F[:, :n], F[:, n:]
    # Controller input e = r - y; the observer uses y = -e (r enters through the integrator only).
    Ak = np.block([[A - B @ Fx - L @ C, -B @ Fi], [np.zeros((1, n)), np.zeros((1, 1))]])
    Bk = np.vstack([-L, [[1.0]]])
    Ck = np.hstack([-Fx, -Fi])
    Dk = np.zeros((1, 1))
    return LFTSystem(A=Ak, Bw=np.zeros((n + 1, 0)), Bu=Bk, Cv=np.zeros((0, n + 1)), Dvw=np.zeros((0, 0)),
                     Dvu=np.zeros((0, 1)), Cy=Ck, Dyw=np.zeros((1, 0)), Dyu=Dk,
                     parameters=plant.parameters, blocks=())


def test_controllers(plant: LFTSystem) -> dict[str, LFTSystem]:
    """Three different stabilising controllers standing in for K, K_red and K_red_modal."""
    p = plant.parameters[0]
    return {
        "full": pid_controller(p, kp=1.0, ki=0.6, kd=2.0, tau=0.05, kp_rho=0.3),
        "reduced": pid_controller(p, kp=0.8, ki=0.5, kd=1.5, tau=0.05, kd_rho=0.4),
        "modal": observer_controller(plant, rho_nominal=[p.center], order=4),
    }


test_controllers.__test__ = False  # a helper, not a pytest test


def controller_text(system: LFTSystem, design_model: str, *, name: str = "") -> str:
    return dumps_system(system, kind="controller", name=name or f"test controller ({design_model})",
                        provenance={"design_model": design_model, "producer": "test/nodes_helpers.py"})


def node_parameters(path: Path, node: str) -> dict:
    """The ``ros__parameters`` of ``node`` in a parameter file, nested as in the YAML."""
    data = yaml.safe_load(Path(path).read_text())
    return data[node]["ros__parameters"]


def profiles_from_config(path: Path, parameters):
    """The scheduling and reference profiles a scheduling node builds from ``path``."""
    params = node_parameters(path, "scheduling_node")
    rho = scheduling_from_spec(parameters, profile_spec_from_mapping(params.get("rho", {}), where="rho"))
    ref = profile_from_spec(profile_spec_from_mapping(params.get("reference", {}), where="reference"))
    return rho, ref, params


class Probe:
    """In-process rclpy node: publishes controller documents, records y, u, state by sample index."""

    def __init__(self, domain_id: int, sample_time: float):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        self.ts_ns = int(round(sample_time * 1e9))
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("test_probe", context=self.ctx)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_doc = self.node.create_publisher(String, "/lpv/controller", latched)
        self.lock = threading.Lock()
        self.y: dict[int, float] = {}
        self.u: dict[int, float] = {}
        self.x: dict[int, np.ndarray] = {}
        self.u_count = 0
        self.subs = {
            "/lpv/measurement": self.node.create_subscription(JointState, "/lpv/measurement", self._on_y, deep),
            "/lpv/control": self.node.create_subscription(JointState, "/lpv/control", self._on_u, deep),
            "/lpv/state": self.node.create_subscription(JointState, "/lpv/state", self._on_x, deep),
        }
        self.String = String
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _k(self, msg) -> int:
        return (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) // self.ts_ns

    def _on_y(self, msg) -> None:
        with self.lock:
            self.y[self._k(msg)] = float(msg.position[0])

    def _on_u(self, msg) -> None:
        with self.lock:
            self.u[self._k(msg)] = float(msg.effort[0])
            self.u_count += 1

    def _on_x(self, msg) -> None:
        with self.lock:
            self.x[self._k(msg)] = np.concatenate([np.array(msg.position), np.array(msg.velocity)])

    def _spin(self) -> None:
        try:
            while self.ctx.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # context shut down during spin_once at teardown
            pass

    def publish_document(self, text: str) -> None:
        msg = self.String()
        msg.data = text
        self.pub_doc.publish(msg)

    def wait_until(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if predicate(self):
                    return
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout} s waiting for {what} "
                             f"(have {len(self.y)} y, {len(self.u)} u samples)")

    def wait_matched(self, topic: str, timeout: float = 20.0) -> None:
        """Wait until the probe's subscription to ``topic`` is matched with a publisher (DDS
        discovery is per endpoint: messages sent before the match are not received)."""
        sub = self.subs[topic]
        deadline = time.monotonic() + timeout
        while sub.get_publisher_count() < 1:
            if time.monotonic() > deadline:
                raise AssertionError(f"no publisher matched the probe's {topic} within {timeout} s")
            time.sleep(0.02)

    def arrays(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        with self.lock:
            missing = [k for k in range(n) if k not in self.y or k not in self.u]
            if missing:
                raise AssertionError(f"samples missing from the recording: {missing[:10]}...")
            return np.array([self.y[k] for k in range(n)]), np.array([self.u[k] for k in range(n)])

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()
        self.thread.join(timeout=2.0)

    def __enter__(self) -> "Probe":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def node_module(name: str) -> str:
    return f"lpv_reduction_ros.nodes.{name}"


def loop_reference(plant: LFTSystem, controller: LFTSystem, n: int, *, scheduling_file: Path = CONFIG / "scheduling.yaml",
                   **kw):
    """The offline simulation of the loop configured by ``scheduling_file`` (Ts from the file)."""
    from lpv_reduction_ros.core.simulation import simulate_sampled_loop

    rho, ref, params = profiles_from_config(scheduling_file, plant.parameters)
    return simulate_sampled_loop(plant, controller, sample_time=params["sample_time"], n_steps=n,
                                 scheduling=rho, reference=ref, **kw)


def assert_matches(measured: np.ndarray, reference: np.ndarray, *, rtol: float = 1e-9, what: str = "") -> None:
    """Equality within ``rtol`` relative to the signal's scale (max |reference|)."""
    scale = max(float(np.max(np.abs(reference))), 1e-300)
    err = float(np.max(np.abs(measured - reference)))
    assert err <= rtol * scale, f"{what}: max deviation {err:.3e} exceeds {rtol:g} x scale {scale:.3e}"


def receive_latched(domain_id: int, topics: list[str], timeout: float = 20.0) -> dict[str, str]:
    """Text of the latched std_msgs/String on each topic, read by a subscriber joining now."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.wait_for_message import wait_for_message
    from std_msgs.msg import String

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        node = rclpy.create_node("test_latched_reader", context=ctx)
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        out = {}
        for topic in topics:
            ok, msg = wait_for_message(String, node, topic, qos_profile=qos, time_to_wait=timeout)
            if not ok:
                raise AssertionError(f"no latched message on {topic} within {timeout} s")
            out[topic] = msg.data
        node.destroy_node()
        return out
    finally:
        ctx.try_shutdown()
