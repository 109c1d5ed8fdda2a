"""Scheduled controller node: evaluates the latched LFT controller at the received rho.

The controller document arrives on ``/lpv/controller`` (RELIABLE, TRANSIENT_LOCAL, depth 1, so a
node started late or restarted still receives it). The node is the loop's last line of defence
(nodes/controller_guard.py, docs/reliability.md): a new document replaces the current controller
only after :func:`~lpv_reduction_ros.nodes.controller_guard.validate_controller_text` accepts it
(a valid document within the controller limits with a matching content hash, and an HMAC
signature when ``key_file`` is set; kind ``controller``, one input per measurement and one output per control, the scheduling
names, parameter ranges covering the scheduling ranges of the plant source, a stable
discretisation on a grid of the scheduling box unless ``allow_unstable``). Anything else, whatever
the text, is logged in one line and ignored; no exception from a document ever reaches the
executor. The identical text received again is ignored. The accepted text is written atomically
to ``persist_file`` (if set) and restored from it at start, so a restarted node controls at once
even when the latched document is now invalid.

Until the first valid controller arrives, the node publishes nothing: there is no control law to
evaluate, and inventing one (e.g. zero force) would make a run depend on arrival timing. In
lockstep the plant simply waits (re-sending its request), so the loop starts deterministically
with the first valid controller.

Controller state: zero at start, and reset to zero whenever a new controller replaces the old one
or a new plant run starts (``header.frame_id``, nodes/loop_identity.py; logged). A restarted node
resumes with zero controller state at the sample where the plant is waiting; the offline simulator
reproduces such a run with ``start_step``/``x0``/``xk0 = 0``.

Per sample (lockstep): with rho_k, r_k and y_k (all stamped t_k) it computes
``u_k = C_K xk + D_K e_k`` (``e_k = r_k - y_k``, or ``y_k - r_k`` with ``controller_input:
measurement``) and ``xk_{k+1}`` by ZOH at frozen rho_k
(:class:`~lpv_reduction_ros.core.simulation.ControllerStepper`), saturates to the configured
limits, checks ``u_k`` (finite, ``|u_k| <= output_limit``) and ``xk_{k+1}`` (finite,
``||xk|| <= state_limit``), and publishes u_k stamped t_k. A failed check (or a controller that
cannot be evaluated) trips the divergence watchdog: the node says so once and publishes
``safe_output`` for every sample until a new controller is accepted or a new plant run starts. A
repeated y_k (plant re-sending) is answered with the same u_k without stepping the state again.
Free running: each y uses the latest rho and r.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..core.document_limits import printable
from ..core.errors import DocumentError, LPVError
from ..core.integrity import read_key_file
from ..core.scheduling import sample_time_ns
from .common import (LATCHED_QOS, LOOP_QOS, MODES, TOPIC_CONTROL, TOPIC_CONTROLLER, TOPIC_MEASUREMENT, TOPIC_REFERENCE, TOPIC_SCHEDULING,
                     LOCKSTEP_BUFFER, LockstepBuffer, NodeConfigError, declare, declare_loop_channels,
                     declare_plant_source, declare_string_array, load_plant, loop_channels, warn_unknown_parameters)
from .runner import run_node
from ..core.loop_signals import CONTROLLER_INPUTS
from .controller_guard import (AcceptedController, ControllerContract, OutputGuard, persist_document,
                               restore_document, validate_controller_text)
from .loop_identity import PublisherWatch, control_frame_id, new_instance_id
from .controller_switch import SWITCH_QOS, TOPIC_SWITCH, ControllerLibrary, SwitchingMixin, controller_key
from .diagnostics import ERROR, OK, WARN, Health, NodeDiagnostics
from .local_bus import LocalBus, loop_publisher
from .hot_path import sample_sender, sample_subscription
from .realtime import SampleCpu, declare_realtime

NODE_NAME = "controller_node"

__all__ = ["validate_controller_text", "ControllerContract", "ControllerNode", "main"]


@dataclass(frozen=True)
class ControllerConfig:
    """Frozen configuration of the controller node."""

    sample_time: float
    mode: str
    parameter_names: tuple[str, ...]
    u_limits: tuple[float, float] | None
    output_limit: float
    state_limit: float
    safe_output: float
    persist_file: str
    contract: ControllerContract
    controller_files: tuple[str, ...] = ()


class ControllerNode(SwitchingMixin, Node):
    """The controller node (module docstring)."""

    @staticmethod
    def read_parameters(node) -> dict:
        """Declare the parameters on ``node`` (or a ParameterRecorder, for --help); their values by name."""
        from rcl_interfaces.msg import ParameterDescriptor

        names = node.declare_parameter(
            "parameter_names", ["rho_1"],
            ParameterDescriptor(description="scheduling parameter names (as on /lpv/scheduling)", read_only=True)).value
        source = declare_plant_source(node)  # the scheduling ranges are the plant's parameter ranges
        controls, measured = declare_loop_channels(node)  # the loop's names: the plant document's (loop_signals.py)
        controller_input = declare(node, "controller_input", "error", "the controller's input, one of "
                                   f"{list(CONTROLLER_INPUTS)}: error e = r - y (tracking loop), measurement e = y - r "
                                   "(generalized-plant controllers u = K y, r = setpoint)")
        saturate = declare(node, "saturate", False, "saturate the force to [u_min, u_max]")
        u_min = declare(node, "u_min", -1.0, "lower force limit (used when saturate is true)")
        u_max = declare(node, "u_max", 1.0, "upper force limit (used when saturate is true)")
        sample_time = declare(node, "sample_time", 0.01, "sample time Ts [s]; equal to the plant's",
                              min_value=1e-9, max_value=3600.0)
        mode = declare(node, "mode", "lockstep", f"loop mode, one of {list(MODES)}")
        allow_unstable = declare(node, "allow_unstable", False,
                                 "accept controllers whose discretisation is not stable on the scheduling grid")
        output_limit = declare(node, "output_limit", 1e6, "watchdog: largest |u| of a healthy loop",
                               min_value=1e-300)
        state_limit = declare(node, "state_limit", 1e6, "watchdog: largest controller state norm of a healthy loop",
                              min_value=1e-300)
        safe_output = declare(node, "safe_output", 0.0, "force published once the watchdog has tripped")
        persist_file = declare(node, "persist_file", "",
                               "keep the last accepted controller document in this file and restore it at start; "
                               "empty: none")
        key_file = declare(node, "key_file", "", "HMAC key file; set: documents must be signed with this key")
        max_states = declare(node, "max_controller_states", 200, "largest controller order accepted", min_value=0,
                             max_value=1000)
        active_controller = declare(node, "active_controller", "", "key (design_model: full, reduced, modal) of the "
                                    "accepted document that controls; empty: the latest accepted. Settable while "
                                    "running: the switch is bumpless, at the next sample (nodes/controller_switch.py)",
                                    read_only=False)
        controller_files = declare_string_array(
            node, "controller_files", "controller documents loaded at start and checked as those of the topic (the "
            "last one controls); unset: wait for the topic")
        return {"names": names, "source": source, "saturate": saturate, "u_min": u_min, "u_max": u_max,
                "sample_time": sample_time, "mode": mode, "allow_unstable": allow_unstable,
                "output_limit": output_limit, "state_limit": state_limit, "safe_output": safe_output,
                "persist_file": persist_file, "key_file": key_file, "max_states": max_states,
                "controller_files": controller_files, "active_controller": active_controller, "controls": controls,
                "measured": measured, "controller_input": controller_input, "realtime": declare_realtime(node)}

    def __init__(self, *, context=None, bus: LocalBus | None = None) -> None:
        super().__init__(NODE_NAME, context=context)
        p = self.read_parameters(self)
        names, source, saturate, u_min, u_max = p["names"], p["source"], p["saturate"], p["u_min"], p["u_max"]
        sample_time, mode, allow_unstable = p["sample_time"], p["mode"], p["allow_unstable"]
        output_limit, state_limit, safe_output = p["output_limit"], p["state_limit"], p["safe_output"]
        persist_file, key_file, max_states = p["persist_file"], p["key_file"], p["max_states"]
        controller_files = p["controller_files"]
        self.library = ControllerLibrary(p["active_controller"])
        if bus is None:  # composed in loop_node (a bus): the loop checks them against all its nodes
            warn_unknown_parameters(self)
        if mode not in MODES:
            raise NodeConfigError(f"parameter mode: must be one of {list(MODES)}, got {mode!r}")
        if not names or len(set(names)) != len(names) or not all(isinstance(n, str) and n for n in names):
            raise NodeConfigError(f"parameter parameter_names: need distinct non-empty names, got {list(names)}")
        if saturate and not (np.isfinite(u_min) and np.isfinite(u_max) and u_min < u_max):
            raise NodeConfigError(f"parameters u_min/u_max: need finite u_min < u_max, got {u_min}, {u_max}")
        u_limits = (u_min, u_max) if saturate else None
        if u_limits is not None and not u_min <= safe_output <= u_max:
            raise NodeConfigError(f"parameter safe_output: {safe_output} is outside [u_min, u_max] = [{u_min}, {u_max}]")
        plant = load_plant(source)
        ranges = {p.name: (p.lo, p.hi) for p in plant.parameters}
        missing = [n for n in names if n not in ranges]
        if missing:
            raise NodeConfigError(f"parameter parameter_names: {missing} are not parameters of the plant source "
                                  f"(model_file / benchmark.*), which has {list(ranges)}")
        key = read_key_file(key_file) if key_file else None
        self.channels = ch = loop_channels(source, p["controls"], p["measured"], controller_input=p["controller_input"])
        self.feedback = CONTROLLER_INPUTS[ch.controller_input]
        contract = ControllerContract(parameter_names=tuple(names), scheduling_ranges=tuple(ranges[n] for n in names),
                                      sample_time=sample_time, allow_unstable=allow_unstable, max_states=max_states,
                                      key=key, input_names=ch.measurements, output_names=ch.controls,
                                      controller_input=ch.controller_input)
        try:
            guard = OutputGuard(output_limit=output_limit, state_limit=state_limit, safe_output=safe_output,
                                n_outputs=len(ch.controls))
        except ValueError as exc:
            raise NodeConfigError(f"parameter {exc}") from None
        cfg = ControllerConfig(sample_time=sample_time, mode=mode, parameter_names=tuple(names), u_limits=u_limits,
                               output_limit=output_limit, state_limit=state_limit, safe_output=safe_output,
                               persist_file=persist_file, contract=contract, controller_files=controller_files)
        self.ts_ns = sample_time_ns(cfg.sample_time)
        self.realtime = self.free_running = cfg.mode == "free_running"  # dedicated executor thread, gc frozen (realtime.py)
        self.realtime_settings = p["realtime"]  # opt-in SCHED_FIFO / mlockall / affinity (realtime.py)
        self.cfg = cfg
        self.names = cfg.parameter_names
        self.guard = guard
        self.active: AcceptedController | None = None
        self.doc_text: str | None = None
        self.xk = np.zeros(0)
        self.rho = LockstepBuffer()
        self.ref = LockstepBuffer()
        self.meas = LockstepBuffer()
        # Recent rho/r the loop had passed already: a new plant run starts at k = 0 again, and
        # rho_k, r_k depend on t_k only, so these serve it without waiting for a re-send.
        self.past_rho: dict[int, np.ndarray] = {}
        self.past_ref: dict[int, np.ndarray] = {}
        self.last_k = -1
        self.last_u: np.ndarray | None = None
        self.latest_rho: np.ndarray | None = None
        self.latest_r: np.ndarray | None = None
        self.instance = new_instance_id()
        self.run: str | None = None
        self.counts = {"samples": 0, "saturated": 0, "malformed": 0, "stale": 0, "rejected_documents": 0,
                       "accepted_documents": 0, "repeats": 0, "safe_outputs": 0, "new_runs": 0}
        self.cpu = SampleCpu()
        self.measurement_names = list(ch.measurements)
        self.reference_names = list(ch.references)
        self.pub_u = loop_publisher(self, JointState, TOPIC_CONTROL, LOOP_QOS, bus)
        self.send_u = sample_sender(self.pub_u, ch.controls, ("effort",))  # nodes/hot_path.py
        self.pub_switch = self.create_publisher(String, TOPIC_SWITCH, SWITCH_QOS)
        if cfg.persist_file:
            self._restore()
        for path in cfg.controller_files:
            self._load_file(path)
        self.create_subscription(String, TOPIC_CONTROLLER, self._on_document, LATCHED_QOS)
        self.add_on_set_parameters_callback(self._on_parameters)  # active_controller (controller_switch.py)
        for topic, names, what, callback in ((TOPIC_SCHEDULING, self.names, "scheduling", self._on_scheduling),
                                             (TOPIC_REFERENCE, self.reference_names, "reference", self._on_reference),
                                             (TOPIC_MEASUREMENT, self.measurement_names, "measurement", self._on_measurement)):
            sample_subscription(self, topic, LOOP_QOS, bus, field="position", names=names, what=what, ts_ns=self.ts_ns,
                                callback=callback)
        self.doc_watch = PublisherWatch(self, TOPIC_CONTROLLER, what="the last document to arrive replaces the "
                                        "controller; run one producer")
        self.diagnostics = NodeDiagnostics(self, self.health)
        limits = "none" if cfg.u_limits is None else f"[{cfg.u_limits[0]}, {cfg.u_limits[1]}]"
        self.get_logger().info(
            f"controller node {self.instance}: scheduling {list(self.names)} over {list(contract.scheduling_ranges)}, "
            f"measurements {list(ch.measurements)} ({ch.controller_input}), controls {list(ch.controls)}, "
            f"Ts={cfg.sample_time} s, mode={cfg.mode}, output limits {limits}, watchdog |u|<={output_limit:g} "
            f"||xk||<={state_limit:g} (safe output {safe_output:g}), signed documents "
            f"{'required' if key else 'not required'}; waiting for {TOPIC_CONTROLLER}")

    # ------------------------------------------------------------------ controller document
    def _restore(self) -> None:
        try:
            text = restore_document(self.cfg.persist_file)
            if text is None:
                return
            accepted = validate_controller_text(text, self.cfg.contract, u_limits=self.cfg.u_limits)
        except (LPVError, OSError, ValueError) as exc:
            self.get_logger().error(f"persist_file {self.cfg.persist_file}: not restored ({printable(str(exc), 300)})")
            return
        self._activate(accepted, text, how="restored from persist_file")

    def _load_file(self, path: str) -> None:
        """A document of ``controller_files``: one the node would not accept is a configuration error."""
        try:
            text = restore_document(path)
            if text is None:
                raise NodeConfigError(f"parameter controller_files: {path} does not exist")
            accepted = validate_controller_text(text, self.cfg.contract, u_limits=self.cfg.u_limits)
        except (DocumentError, OSError, UnicodeDecodeError) as exc:
            raise NodeConfigError(f"parameter controller_files: {path}: {printable(str(exc), 300)}") from None
        self._activate(accepted, text, how=f"loaded from {path}")

    def _on_document(self, msg: String) -> None:
        # The last line of defence: nothing a document contains may stop the node (issue 13).
        try:
            text = msg.data
            if text == self.doc_text:
                return
            try:
                accepted = validate_controller_text(text, self.cfg.contract, u_limits=self.cfg.u_limits)
            except DocumentError as exc:
                self._reject(str(exc))
                return
            self._activate(accepted, text, how="accepted")
            if self.cfg.persist_file:
                try:
                    persist_document(self.cfg.persist_file, text)
                except OSError as exc:
                    self.get_logger().error(f"persist_file {self.cfg.persist_file}: cannot write the accepted "
                                            f"controller ({exc.strerror or exc}); it will not survive a restart")
            pending = sorted(self.meas)
            if pending:
                self._try_sample(pending[0])
        except Exception as exc:  # noqa: BLE001 - a bug or an unforeseen input must not kill the loop
            self._reject(f"unexpected {type(exc).__name__}: {exc}")

    def _reject(self, reason: str) -> None:
        self.counts["rejected_documents"] += 1
        keep = "keeping the current controller" if self.active is not None else "no controller yet"
        self.get_logger().error(f"rejected controller document ({keep}): {printable(reason, 400)}")

    def _activate(self, accepted: AcceptedController, text: str, *, how: str) -> None:
        self.doc_text = text
        self.counts["accepted_documents"] += 1
        key, controls = self.library.add(accepted)
        if not controls:
            self.get_logger().info(f"controller {how}: {printable(accepted.label)} kept as {key!r} (active_controller is "
                                   f"{self.library.selected!r})")
            return
        self._control_with(accepted, how=how)

    def _control_with(self, accepted: AcceptedController, *, how: str) -> None:
        self.active = accepted
        self.xk = np.zeros(accepted.document.system.nx)
        self.guard.reset()
        self.last_u = None
        system = accepted.document.system
        self.get_logger().info(f"controller {how}: {printable(accepted.label)}, nx={system.nx}, nw={system.nw}; "
                               "controller state reset to zero")

    # ------------------------------------------------------------------ loop signals
    def _store(self, buf: dict, k: int, values: np.ndarray, past: dict | None = None) -> bool:
        if k <= self.last_k:
            self.counts["stale"] += 1
            if past is not None:
                # the recent past, for a new plant run: the oldest sample goes first
                if len(past) >= LOCKSTEP_BUFFER:
                    del past[min(past)]
                past[k] = values
            return False
        return buf.put(k, values)

    def _on_scheduling(self, k: int, rho: np.ndarray, _frame_id: str) -> None:
        if self.free_running:
            self.latest_rho = rho
        elif self._store(self.rho, k, rho, self.past_rho):
            if k not in self.meas:
                self._prepare(rho)
            self._try_sample(k)

    def _prepare(self, rho: np.ndarray) -> None:
        """Discretise at ``rho`` now, before ``y_k`` arrives (rho_k comes one sample ahead).

        Takes the matrix exponential off the critical path y_k -> u_k: the stepper caches
        ``Ad, Bd, C_K, D_K`` by the exact bytes of rho, and these are the values it computes at
        any time, so results do not change. An unusable rho is reported when its sample is
        computed.
        """
        if self.active is not None:
            try:
                self.active.stepper.matrices(rho)
            except (LPVError, ArithmeticError, ValueError):
                pass

    def _on_reference(self, k: int, r: np.ndarray, _frame_id: str) -> None:
        if self.free_running:
            self.latest_r = r
        elif self._store(self.ref, k, r, self.past_ref):
            self._try_sample(k)

    def _new_run(self, run: str) -> None:
        """A measurement of another plant run: start over at its samples (logged)."""
        old = self.run
        self.run = run
        self.send_u.set_frame_id(control_frame_id(run, self.instance))
        if old is None:
            return
        self.counts["new_runs"] += 1
        self.get_logger().warning(f"new plant run {printable(run, 40)!r} (was {printable(old, 40)!r}): controller "
                                  "state reset to zero, buffered samples cleared"
                                  + (", watchdog cleared" if self.guard.tripped else ""))
        self.last_k = -1
        self.last_u = None
        self.meas.clear()
        self.rho, self.ref = LockstepBuffer(), LockstepBuffer()
        for k in sorted(self.past_rho):
            self.rho.put(k, self.past_rho[k])
        for k in sorted(self.past_ref):
            self.ref.put(k, self.past_ref[k])
        self.past_rho.clear()
        self.past_ref.clear()
        if self.active is not None:
            self.xk = np.zeros(self.active.document.system.nx)
        self.guard.reset()

    def _on_measurement(self, k: int, y: np.ndarray, run: str) -> None:
        if run != self.run:
            self._new_run(run)
        if self.free_running:
            if self.latest_rho is not None and self.latest_r is not None:
                self._compute(k, self.latest_rho, self.latest_r, y)
            return
        if k == self.last_k and self.last_u is not None:
            # The plant re-sent y_k: it did not get u_k. Answer again, without stepping the state.
            self.counts["repeats"] += 1
            self.send_u(k * self.ts_ns, self.last_u)
            return
        if self._store(self.meas, k, y):
            self._try_sample(k)

    def _try_sample(self, k: int) -> None:
        if self.active is None or k not in self.meas or k not in self.rho or k not in self.ref:
            return
        if self._compute(k, self.rho[k], self.ref[k], self.meas[k]):
            self.rho.drop_before(k + 1)
            self.ref.drop_before(k + 1)
            self.meas.drop_before(k + 1)

    def _compute(self, k: int, rho: np.ndarray, r: np.ndarray, y: np.ndarray) -> bool:
        if self.active is None:
            return False
        e = self.feedback(r, y)
        if self.library.pending:
            self._switch(k, e, rho)
        stepper = self.active.stepper
        x_next = self.xk
        fault = self.guard.reason
        saturated = False
        if not fault:
            try:
                matrices = stepper.matrices(rho)  # once per sample (output and update need the same)
                u, saturated = stepper.output_at(matrices, self.xk, e)
                x_next = stepper.update_at(matrices, self.xk, e)
                fault = self.guard.fault(u, x_next)
            except (LPVError, ArithmeticError, ValueError) as exc:  # e.g. rho outside the controller's range
                fault = f"cannot evaluate the controller at rho={rho.tolist()}: {exc}"
        if fault:
            if self.guard.trip(fault):
                self.get_logger().error(
                    f"divergence watchdog at k={k}: {printable(fault, 300)}; publishing the safe output "
                    f"u={self.guard.safe[0]:g} until a new controller is accepted or a new plant run starts")
            u, x_next = self.guard.safe, self.xk
            self.counts["safe_outputs"] += 1
        # Publish first (the plant waits for it), then keep the state: same arithmetic as step().
        self.send_u(k * self.ts_ns, u)
        self.xk = x_next
        self.last_k = max(self.last_k, k)
        self.last_u = u
        self.counts["samples"] += 1
        self.counts["saturated"] += int(saturated)
        self.cpu.mark()
        return True

    # ------------------------------------------------------------------ health
    def waiting_for(self) -> str:
        """What the controller waits for now (diagnostics)."""
        if self.active is None:
            return f"a valid controller document on {TOPIC_CONTROLLER}"
        if self.cfg.mode == "free_running":
            return "nothing (free running)"
        k = min(self.meas) if self.meas else self.last_k + 1
        missing = [what for what, buf in (("measurement y_k", self.meas), ("scheduling rho_k", self.rho),
                                          ("reference r_k", self.ref)) if k not in buf]
        return f"{', '.join(missing)} (k={k})" if missing else f"nothing (k={k})"

    def health(self) -> Health:
        c = self.counts
        active = self.active
        if self.guard.tripped:
            level, message = ERROR, f"watchdog tripped: {printable(self.guard.reason, 120)}; publishing the safe output"
        elif active is None:
            level, message = WARN, "no controller yet"
        else:
            level, message = OK, f"controlling with {printable(active.label, 80)}"
        dropped = c["stale"] + sum(b.dropped for b in (self.rho, self.ref, self.meas))
        return Health(level=level, message=message, waiting_for=self.waiting_for(), samples=c["samples"],
                      values={"controller sha256": active.sha256 if active is not None else "none",
                              "controller": printable(active.label, 80) if active is not None else "none",
                              "deadline misses": 0, "dropped": dropped, "rejected": c["rejected_documents"] + c["malformed"],
                              "rejected documents": c["rejected_documents"], "malformed": c["malformed"],
                              "repeats": c["repeats"], "safe outputs": c["safe_outputs"], "saturated": c["saturated"],
                              "plant run": self.run or "none", "instance": self.instance,
                              "active controller": controller_key(active) if active is not None else "none",
                              "switches": len(self.library.switches),
                              "last switch": self.library.switches[-1].to_json() if self.library.switches else "none"})

    def on_exit(self) -> None:
        text = ", ".join(f"{k}={v}" for k, v in self.counts.items())
        self.get_logger().info(f"summary: {text}, publishers_seen_on_{TOPIC_CONTROLLER.strip('/').replace('/', '_')}="
                               f"{self.doc_watch.max_seen}, cpu_us_per_step={self.cpu.us_per_sample():.1f}")


def main(args=None) -> int:
    """Entry point (``controller_node``); returns the process exit code."""
    return run_node(NODE_NAME, ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
