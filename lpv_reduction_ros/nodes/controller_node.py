"""Scheduled controller node: evaluates the latched LFT controller at the received rho.

The controller document arrives on ``/lpv/controller`` (RELIABLE, TRANSIENT_LOCAL, depth 1, so a
node started late or restarted still receives it). A new document replaces the current controller
only after :func:`validate_controller_text` accepts it (format and version, kind ``controller``,
one input and one output, parameter names equal to the scheduling names, finite values, well-posed
and evaluable at the centre of the parameter box). An invalid one is logged as an error and
ignored; the loop continues with the last valid controller. The identical text received again
(e.g. a republishing reduction node) is ignored.

Until the first valid controller arrives, the node publishes nothing: there is no control law to
evaluate, and inventing one (e.g. zero force) would make a run depend on arrival timing. In
lockstep the plant simply waits (re-sending its request), so the loop starts deterministically
with the first valid controller.

Controller state: zero at start, and reset to zero whenever a new controller replaces the old one
(the old realisation's state has no meaning for a different realisation; no bumpless transfer).
A restarted node therefore resumes with zero controller state at the sample where the plant is
waiting; the offline simulator reproduces such a run with ``start_step``/``x0``/``xk0 = 0``.

Per sample (lockstep): with rho_k, r_k and y_k (all stamped t_k) it computes
``u_k = C_K xk + D_K (r_k - y_k)`` and ``xk_{k+1}`` by ZOH at frozen rho_k
(:class:`~lpv_reduction_ros.core.simulation.ControllerStepper`), saturates to the configured
limits, and publishes u_k stamped t_k. A repeated y_k (plant re-sending) is answered with the same
u_k without stepping the state again. Free running: each y uses the latest rho and r.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..core.document import SystemDocument, loads_system
from ..core.errors import DocumentError, LPVError
from ..core.scheduling import sample_time_ns
from ..core.simulation import ControllerStepper
from .common import (LATCHED_QOS, LOOP_QOS, MODES, TOPIC_CONTROL, TOPIC_CONTROLLER, TOPIC_MEASUREMENT,
                     TOPIC_REFERENCE, TOPIC_SCHEDULING, JointStateWriter, LockstepBuffer, NodeConfigError, declare,
                     read_loop_sample, run_node, warn_unknown_parameters)

NODE_NAME = "controller_node"

__all__ = ["validate_controller_text", "ControllerNode", "main"]


def validate_controller_text(text: str, *, parameter_names) -> SystemDocument:
    """Parse and check a controller document for this loop (one error input, one force output).

    Raises
    ------
    DocumentError
        With a message naming the first problem found.
    """
    doc = loads_system(text)
    system = doc.system
    if doc.kind != "controller":
        raise DocumentError(f"kind: expected 'controller', got {doc.kind!r}")
    if system.nu != 1 or system.ny != 1:
        raise DocumentError(f"dimensions: the loop needs a controller with 1 input (e = r - y) and 1 output (force), "
                            f"got nu={system.nu}, ny={system.ny}")
    names = tuple(parameter_names)
    if sorted(system.parameter_names) != sorted(names):
        raise DocumentError(f"parameters: the controller is scheduled by {list(system.parameter_names)}, "
                            f"the loop's scheduling names are {list(names)}")
    try:
        system.check_well_posed()
        system.frozen_matrices([p.center for p in system.parameters])
    except LPVError as exc:
        raise DocumentError(f"controller cannot be evaluated: {exc}") from exc
    return doc


@dataclass(frozen=True)
class ControllerConfig:
    """Frozen configuration of the controller node."""

    sample_time: float
    mode: str
    parameter_names: tuple[str, ...]
    u_limits: tuple[float, float] | None


class ControllerNode(Node):
    """The controller node (module docstring)."""

    def __init__(self, *, context=None) -> None:
        super().__init__(NODE_NAME, context=context)
        from rcl_interfaces.msg import ParameterDescriptor

        names = self.declare_parameter(
            "parameter_names", ["rho_1"],
            ParameterDescriptor(description="scheduling parameter names (as on /lpv/scheduling)", read_only=True)).value
        saturate = declare(self, "saturate", False, "saturate the force to [u_min, u_max]")
        u_min = declare(self, "u_min", -1.0, "lower force limit (used when saturate is true)")
        u_max = declare(self, "u_max", 1.0, "upper force limit (used when saturate is true)")
        cfg = ControllerConfig(
            sample_time=declare(self, "sample_time", 0.01, "sample time Ts [s]; equal to the plant's",
                                min_value=1e-9, max_value=3600.0),
            mode=declare(self, "mode", "lockstep", f"loop mode, one of {list(MODES)}"),
            parameter_names=tuple(names),
            u_limits=(u_min, u_max) if saturate else None,
        )
        warn_unknown_parameters(self)
        if cfg.mode not in MODES:
            raise NodeConfigError(f"parameter mode: must be one of {list(MODES)}, got {cfg.mode!r}")
        if not cfg.parameter_names or len(set(cfg.parameter_names)) != len(cfg.parameter_names) or not all(
                isinstance(n, str) and n for n in cfg.parameter_names):
            raise NodeConfigError(f"parameter parameter_names: need distinct non-empty names, got {list(names)}")
        if cfg.u_limits is not None and not (np.isfinite(u_min) and np.isfinite(u_max) and u_min < u_max):
            raise NodeConfigError(f"parameters u_min/u_max: need finite u_min < u_max, got {u_min}, {u_max}")
        self.ts_ns = sample_time_ns(cfg.sample_time)
        self.cfg = cfg
        self.names = cfg.parameter_names
        self.stepper: ControllerStepper | None = None
        self.doc_text: str | None = None
        self.xk = np.zeros(0)
        self.rho = LockstepBuffer()
        self.ref = LockstepBuffer()
        self.meas = LockstepBuffer()
        self.last_k = -1
        self.last_u: np.ndarray | None = None
        self.latest_rho: np.ndarray | None = None
        self.latest_r: np.ndarray | None = None
        self.counts = {"samples": 0, "saturated": 0, "malformed": 0, "stale": 0, "rejected_documents": 0,
                       "accepted_documents": 0, "repeats": 0}
        self.write_u = JointStateWriter(["F_u"])
        self.pub_u = self.create_publisher(JointState, TOPIC_CONTROL, LOOP_QOS)
        self.create_subscription(String, TOPIC_CONTROLLER, self._on_document, LATCHED_QOS)
        self.create_subscription(JointState, TOPIC_SCHEDULING, self._on_scheduling, LOOP_QOS)
        self.create_subscription(JointState, TOPIC_REFERENCE, self._on_reference, LOOP_QOS)
        self.create_subscription(JointState, TOPIC_MEASUREMENT, self._on_measurement, LOOP_QOS)
        limits = "none" if cfg.u_limits is None else f"[{cfg.u_limits[0]}, {cfg.u_limits[1]}]"
        self.get_logger().info(f"controller node: scheduling {list(self.names)}, Ts={cfg.sample_time} s, "
                               f"mode={cfg.mode}, output limits {limits}; waiting for {TOPIC_CONTROLLER}")

    # ------------------------------------------------------------------ controller document
    def _on_document(self, msg: String) -> None:
        text = msg.data
        if text == self.doc_text:
            return
        try:
            doc = validate_controller_text(text, parameter_names=self.names)
            stepper = ControllerStepper(doc.system, sample_time=self.cfg.sample_time, scheduling_names=self.names,
                                        u_limits=self.cfg.u_limits)
        except LPVError as exc:
            self.counts["rejected_documents"] += 1
            keep = "keeping the current controller" if self.stepper is not None else "no controller yet"
            self.get_logger().error(f"rejected controller document ({keep}): {exc}")
            return
        self.stepper = stepper
        self.doc_text = text
        self.xk = np.zeros(doc.system.nx)
        self.counts["accepted_documents"] += 1
        self.get_logger().info(f"controller accepted: {doc.name or 'unnamed'}, nx={doc.system.nx}, "
                               f"nw={doc.system.nw}; controller state reset to zero")
        pending = sorted(self.meas)
        if pending:
            self._try_sample(pending[0])

    # ------------------------------------------------------------------ loop signals
    def _store(self, buf: dict, k: int, values: np.ndarray) -> bool:
        if k <= self.last_k:
            self.counts["stale"] += 1
            return False
        return buf.put(k, values)

    def _on_scheduling(self, msg: JointState) -> None:
        got = read_loop_sample(self, msg, "position", self.names, "scheduling", self.ts_ns)
        if got is None:
            return
        if self.cfg.mode == "free_running":
            self.latest_rho = got[1]
        elif self._store(self.rho, *got):
            if got[0] not in self.meas:
                self._prepare(got[1])
            self._try_sample(got[0])

    def _prepare(self, rho: np.ndarray) -> None:
        """Discretise at ``rho`` now, before ``y_k`` arrives (rho_k comes one sample ahead).

        Takes the matrix exponential off the critical path y_k -> u_k: the stepper caches
        ``Ad, Bd, C_K, D_K`` by the exact bytes of rho, and these are the values it computes at
        any time, so results do not change. An unusable rho is reported when its sample is
        computed.
        """
        if self.stepper is not None:
            try:
                self.stepper.matrices(rho)
            except LPVError:
                pass

    def _on_reference(self, msg: JointState) -> None:
        got = read_loop_sample(self, msg, "position", ["r"], "reference", self.ts_ns)
        if got is None:
            return
        if self.cfg.mode == "free_running":
            self.latest_r = got[1]
        elif self._store(self.ref, *got):
            self._try_sample(got[0])

    def _on_measurement(self, msg: JointState) -> None:
        got = read_loop_sample(self, msg, "position", ["y"], "measurement", self.ts_ns)
        if got is None:
            return
        k, y = got
        if self.cfg.mode == "free_running":
            if self.latest_rho is not None and self.latest_r is not None:
                self._compute(k, self.latest_rho, self.latest_r, y)
            return
        if k == self.last_k and self.last_u is not None:
            # The plant re-sent y_k: it did not get u_k. Answer again, without stepping the state.
            self.counts["repeats"] += 1
            self.pub_u.publish(self.write_u(k * self.ts_ns, effort=self.last_u))
            return
        if self._store(self.meas, k, y):
            self._try_sample(k)

    def _try_sample(self, k: int) -> None:
        if self.stepper is None or k not in self.meas or k not in self.rho or k not in self.ref:
            return
        if self._compute(k, self.rho[k], self.ref[k], self.meas[k]):
            for buf in (self.rho, self.ref, self.meas):
                for j in [j for j in buf if j <= k]:
                    del buf[j]

    def _compute(self, k: int, rho: np.ndarray, r: np.ndarray, y: np.ndarray) -> bool:
        if self.stepper is None:
            return False
        e = r - y
        try:
            u, saturated = self.stepper.output(self.xk, e, rho)
        except LPVError as exc:  # e.g. rho outside the controller's parameter range
            self.counts["malformed"] += 1
            self.get_logger().error(f"cannot evaluate the controller at rho={rho.tolist()} (k={k}): {exc}")
            return False
        # Publish first (the plant waits for it), then step the state: same arithmetic as step().
        self.pub_u.publish(self.write_u(k * self.ts_ns, effort=u))
        self.xk = self.stepper.update(self.xk, e, rho)
        self.last_k = k
        self.last_u = u
        self.counts["samples"] += 1
        self.counts["saturated"] += int(saturated)
        return True

    def on_exit(self) -> None:
        text = ", ".join(f"{k}={v}" for k, v in self.counts.items())
        self.get_logger().info(f"summary: {text}")


def main(args=None) -> int:
    """Entry point (``controller_node``); returns the process exit code."""
    return run_node(NODE_NAME, ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
