"""Plant node: integrates the full continuous-time LFT plant under received rho and force.

Lockstep mode (docs/topics.md, "Lockstep protocol"): once the scheduling value stamped ``t_k`` is
there the plant publishes ``y_k`` and the state ``x_k`` (stamped ``t_k``); when the control stamped
``t_k`` arrives it advances exactly to ``t_{k+1}`` (:class:`~lpv_reduction_ros.core.simulation.PlantStepper`)
and starts sample ``k+1``. It asks the scheduling node for samples with ``/clock = t_k``: at start,
when rho_k is missing, when the next batch is due (:meth:`PlantNode._tick_due`) and when re-sending;
``clock_every_sample`` ticks at every sample.
Messages are matched by stamp; early scheduling values are buffered, stale duplicates dropped,
malformed ones logged and dropped.

While waiting, the current request (clock tick, and measurement once known) is re-sent every
``retransmit_period`` seconds, so a node that starts late or restarts (e.g. the controller) picks
the loop up; all receivers treat repeated stamps idempotently.

Loop integrity (nodes/loop_identity.py, docs/reliability.md): every message the plant publishes
carries its run id (random per start) in ``header.frame_id``. A control is applied only if it
names this run, is stamped for the sample whose measurement was published (a control for a sample
not yet requested is rejected: nothing can have computed it), and comes from the controller
instance the plant locked onto (another instance takes over only after the locked one has been
silent for ``max(1 s, 2 retransmit_period)``: a killed and restarted controller). Rejected
controls are counted and reported (throttled); a second publisher on ``/lpv/control`` is reported
once per change.

Free-running mode: a wall-clock timer at ``rate`` Hz (default ``1 / sample_time``) advances one
sample per tick with the latest received rho and force (force 0 until the first control arrives;
the first tick waits for a first rho; a rho the plant cannot use, e.g. outside its range, is
logged and dropped, the last usable one stays). Ticks that start more than one period late are
missed deadlines, counted, logged, and summarised at exit with the loop period's p50/p99.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ..core.document import atomic_write_text
from ..core.errors import LPVError
from ..core.sources import ModelSource
from ..core.scheduling import sample_time_ns
from ..core.steppers import PlantStepper
from .common import (CLOCK_QOS, LOOP_QOS, MODES, TOPIC_CLOCK, TOPIC_CONTROL, TOPIC_MEASUREMENT, TOPIC_SCHEDULING, TOPIC_STATE,
                     LockstepBuffer, NodeConfigError, declare, declare_float_array, declare_loop_channels,
                     declare_plant_source, load_plant, loop_channels, warn_unknown_parameters)
from .runner import run_node
from .loop_identity import ControlSourceLock, PublisherWatch, Throttle, new_instance_id, split_control_frame_id
from .diagnostics import OK, WARN, Health, NodeDiagnostics
from .realtime import FreeRunStats, RealtimeSettings, Ticker, declare_realtime
from .local_bus import LocalBus, loop_publisher
from .hot_path import clock_sender, sample_sender, sample_subscription

NODE_NAME = "plant_node"


@dataclass(frozen=True)
class PlantConfig:
    """Frozen configuration of the plant node (from its parameters)."""

    sample_time: float
    mode: str
    rate: float
    n_steps: int
    publish_clock: bool
    clock_every_sample: bool
    retransmit_period: float
    initial_state: tuple[float, ...] | None
    stats_file: str
    wait_for_subscribers: int
    control_inputs: tuple[str, ...] = ()
    measured_outputs: tuple[str, ...] = ()
    realtime: RealtimeSettings = RealtimeSettings()


class PlantNode(Node):
    """The plant node (module docstring)."""

    @staticmethod
    def read_parameters(node) -> tuple[ModelSource, PlantConfig]:
        """Declare the parameters on ``node`` (or a ParameterRecorder, for --help); the plant source and config."""
        source = declare_plant_source(node)
        controls, measured = declare_loop_channels(node)
        cfg = PlantConfig(
            control_inputs=controls, measured_outputs=measured,
            sample_time=declare(node, "sample_time", 0.01, "sample time Ts [s] (a whole number of nanoseconds)",
                                min_value=1e-9, max_value=3600.0),
            mode=declare(node, "mode", "lockstep", f"loop mode, one of {list(MODES)}"),
            rate=declare(node, "rate", 0.0, "free-running wall-clock rate [Hz]; 0: 1/sample_time", min_value=0.0,
                         max_value=1e6),
            n_steps=declare(node, "n_steps", 0, "number of samples to run, then exit 0; 0: unlimited", min_value=0),
            publish_clock=declare(node, "publish_clock", True, "publish /clock (sample time t_k); required in lockstep"),
            clock_every_sample=declare(node, "clock_every_sample", False,
                                       "lockstep: publish /clock at every sample (for nodes on sim time); false: only "
                                       "when the scheduling node is to send the next batch, at start and when re-sending"),
            retransmit_period=declare(node, "retransmit_period", 0.5,
                                      "lockstep: re-send the pending request after this many seconds [s]",
                                      min_value=0.01, max_value=60.0),
            initial_state=declare_float_array(node, "initial_state", "initial plant state x(0) (nx values); unset: zero"),
            stats_file=declare(node, "stats_file", "", "write a JSON run summary to this file at exit; empty: none"),
            wait_for_subscribers=declare(
                node, "wait_for_subscribers", 0,
                f"start sample 0 only when {TOPIC_MEASUREMENT} has this many subscribers (e.g. controller + "
                "recorder, so a recorder misses nothing); 0: start at once", min_value=0, max_value=1000),
            realtime=declare_realtime(node),
        )
        return source, cfg

    def __init__(self, *, context=None, bus: LocalBus | None = None) -> None:
        super().__init__(NODE_NAME, context=context)
        source, cfg = self.read_parameters(self)
        if bus is None:  # composed in loop_node (a bus): the loop checks them against all its nodes
            warn_unknown_parameters(self)
        if cfg.mode not in MODES:
            raise NodeConfigError(f"parameter mode: must be one of {list(MODES)}, got {cfg.mode!r}")
        if cfg.mode == "lockstep" and not cfg.publish_clock:
            raise NodeConfigError("parameter publish_clock: must be true in lockstep mode (the clock drives the loop)")
        self.ts_ns = sample_time_ns(cfg.sample_time)
        plant = load_plant(source)
        # names from the model document (core/loop_signals.py); the loop's channels by name
        self.channels = ch = loop_channels(source, cfg.control_inputs, cfg.measured_outputs)
        self.plant = plant
        self.stepper = PlantStepper(plant, sample_time=cfg.sample_time, inputs=ch.control_index, outputs=ch.measurement_index)
        # Early check of feedthrough at the centre of the box (raises ModelValidationError).
        self.stepper.matrices(np.array([p.center for p in plant.parameters]))
        x0 = np.zeros(plant.nx) if cfg.initial_state is None else np.array(cfg.initial_state)
        if x0.shape != (plant.nx,) or not np.all(np.isfinite(x0)):
            raise NodeConfigError(f"parameter initial_state: expected {plant.nx} finite values, got {x0.tolist()}")
        self.cfg = cfg
        self.names = plant.parameter_names
        self.x = x0
        self.k = 0
        self.rho: np.ndarray | None = None
        self.matrices: tuple[np.ndarray, ...] = ()  # the stepper's matrices at self.rho
        self.early_rho = LockstepBuffer()  # k -> (rho_k, its matrices: empty if unusable)
        # lockstep ticks on demand: the highest sample of rho received, and the most samples ever held ahead
        self.rho_high = -1
        self.max_ahead = 0
        self.awaited_high = -1  # the last sample of the answer to the last due tick (one tick per whole answer)
        self.y: np.ndarray | None = None
        self.done = Future()
        self.exit_code = 0
        self.counts = {"samples": 0, "malformed": 0, "stale": 0, "retransmits": 0, "missed_deadlines": 0,
                       "stale_control": 0, "foreign_control": 0, "unrequested_control": 0}
        self.run = new_instance_id()
        # A restarted controller is taken over after the old one was silent this long (loop_identity.py).
        # free running: the process runs its executor in a dedicated thread with the gc frozen (realtime.py)
        self.realtime = cfg.mode == "free_running"
        self.realtime_settings = cfg.realtime
        self.control_lock = ControlSourceLock(takeover_after=max(1.0, 2.0 * cfg.retransmit_period))
        self.throttle = Throttle(2.0)
        self.t_first_sample: float | None = None
        self.t_last_sample: float | None = None
        self.cpu_first_sample = self.cpu_last_sample = None
        self.state_names = list(ch.names.states)
        self.split_state = ch.names.split_state
        self.control_names = list(ch.controls)

        # the per-sample path (nodes/hot_path.py): one writer per published topic, one fused callback per subscription
        self.pub_y = loop_publisher(self, JointState, TOPIC_MEASUREMENT, LOOP_QOS, bus)
        self.pub_x = loop_publisher(self, JointState, TOPIC_STATE, LOOP_QOS, bus)
        self.send_y = sample_sender(self.pub_y, ch.measurements, ("position",), frame_id=self.run)
        self.send_x = sample_sender(self.pub_x, self.state_names, ("position", "velocity") if self.split_state
                                    else ("position",), frame_id=self.run)
        self.pub_clock = loop_publisher(self, Clock, TOPIC_CLOCK, CLOCK_QOS, bus) if cfg.publish_clock else None
        self.send_clock = clock_sender(self.pub_clock) if self.pub_clock is not None else None
        # the frame_id object of the last accepted control (this run, the locked instance; its reader's while the
        # layout stays, hot_path.py): recognised by identity, parsed and checked once, not every sample
        self.accepted_frame: str | None = None
        self.accepted_instance = ""
        self.lockstep = cfg.mode == "lockstep"
        sample_subscription(self, TOPIC_SCHEDULING, LOOP_QOS, bus, field="position", names=self.names, what="scheduling",
                            ts_ns=self.ts_ns, callback=self._on_scheduling)
        sample_subscription(self, TOPIC_CONTROL, LOOP_QOS, bus, field="effort", names=self.control_names, what="control",
                            ts_ns=self.ts_ns, callback=self._on_control)
        self.t_start = time.monotonic()
        self.last_progress = time.monotonic()
        self.started = False
        self.said_waiting = False
        self.start_timer = self.create_timer(0.02, self._check_start)
        self.control_watch = PublisherWatch(self, TOPIC_CONTROL, what="controls are taken from one controller "
                                            "instance only; the others are rejected and counted")
        if cfg.mode == "lockstep":
            self.u_latest = None
            self.create_timer(cfg.retransmit_period, self._retransmit)
        else:
            self.u_latest = np.zeros(len(ch.control_index))
            rate = cfg.rate if cfg.rate > 0 else 1.0 / cfg.sample_time
            self.period = 1.0 / rate
            self.next_deadline: float | None = None
            self.last_tick: float | None = None
            self.stats = FreeRunStats(self.period)
            self.tickers = [Ticker(self.period, self._tick)]  # driven by the spin loop (realtime.spin_ticking)
        self.diagnostics = NodeDiagnostics(self, self.health)
        self.get_logger().info(
            f"plant nx={plant.nx}, parameters {list(self.names)}, controls {list(ch.controls)}, measurements "
            f"{list(ch.measurements)}, Ts={cfg.sample_time} s, mode={cfg.mode}, "
            f"n_steps={cfg.n_steps or 'unlimited'}, run {self.run}"
        )

    def _check_start(self) -> None:
        have = self.pub_y.get_subscription_count()
        if have < self.cfg.wait_for_subscribers:
            if not self.said_waiting:
                self.said_waiting = True
                self.get_logger().info(f"waiting for {self.cfg.wait_for_subscribers} subscribers of "
                                       f"{TOPIC_MEASUREMENT} (have {have})")
            return
        self.start_timer.cancel()
        self.started = True
        self.last_progress = time.monotonic()
        if self.cfg.mode == "lockstep":
            self._publish_clock()

    # ------------------------------------------------------------------ messages
    def _t_ns(self) -> int:
        return self.k * self.ts_ns

    def _publish_clock(self) -> None:
        if self.send_clock is not None:
            self.send_clock(self._t_ns())

    def _publish_measurement(self, *, then_clock: bool = False) -> None:
        t_ns = self._t_ns()
        self.send_y(t_ns, self.y)
        if then_clock:
            self._publish_clock()
        if not self.pub_x.get_subscription_count():
            return  # VOLATILE: nobody matched would get it, not even one matched later (bench_ros_hotpath.py)
        if self.split_state:
            n = self.plant.nx // 2
            self.send_x(t_ns, self.x[:n], self.x[n:])
        else:
            self.send_x(t_ns, self.x)

    def _on_scheduling(self, k: int, rho: np.ndarray, _frame_id: str) -> None:
        if self.done.done():
            return  # finished: in a composed loop the executor may still spin (a recorder drains)
        if self.cfg.mode == "free_running":
            try:
                self.stepper.matrices(rho)  # usable? (cached: the tick then reuses it)
            except (LPVError, ArithmeticError, ValueError) as exc:
                self.counts["malformed"] += 1
                if self.throttle("rho"):
                    self.get_logger().error(f"ignoring scheduling value {rho.tolist()} (k={k}): {exc}")
                return
            self.rho = rho
            return
        if k < self.k or (k == self.k and self.rho is not None):
            self.counts["stale"] += 1
            return
        if k > self.k:
            if self.early_rho.put(k, (rho, self._prepare(rho))):
                self.rho_high = max(self.rho_high, k)
                self.max_ahead = max(self.max_ahead, k - self.k)
            return
        self._start_sample(rho)

    def _prepare(self, rho: np.ndarray) -> tuple[np.ndarray, ...]:
        """The matrices at an early ``rho``, now: off the critical path u_k -> y_{k+1}; empty if unusable.

        The values are those :meth:`PlantStepper.matrices` computes at any time: results do not
        change. An unusable rho is reported when its sample starts.
        """
        try:
            return self.stepper.matrices(rho)
        except ValueError:
            return ()

    def _start_sample(self, rho: np.ndarray, matrices: tuple[np.ndarray, ...] = (), *, then_clock: bool = False) -> None:
        try:
            self.matrices = matrices or self.stepper.matrices(rho)  # kept for the step at the end of the sample
            self.y = self.stepper.output_at(self.matrices, self.x)
        except ValueError as exc:  # rho outside the plant's range, feedthrough: drop the message
            self.counts["malformed"] += 1
            self.get_logger().error(f"cannot use scheduling value {rho.tolist()} at t_k={self._t_ns()} ns: {exc}")
            if then_clock:
                self._publish_clock()
            return
        self.rho = rho
        self._publish_measurement(then_clock=then_clock)

    def _on_control(self, k: int, u: np.ndarray, frame_id: str) -> None:
        if self.done.done():
            return
        lock = self.control_lock
        if frame_id is self.accepted_frame and lock.instance == self.accepted_instance and self.lockstep:
            # The lockstep hot path: the frame_id object of the last accepted control (this run, the locked
            # instance: the checks below passed for it), so only the sample's own checks are left.
            now = time.monotonic()
            lock.last_heard = now  # what heard() and accept() record for the locked instance
            if k == self.k and self.rho is not None:
                self._finish_sample(u, now)
                return
        run, instance = split_control_frame_id(frame_id)
        if run != self.run:
            self._reject_control("foreign_control", f"control for run {run!r} (this run is {self.run!r}), k={k}")
            return
        now = time.monotonic()
        lock.heard(instance, now)
        if self.cfg.mode == "free_running":
            if not self._from_locked(instance, now, k):
                return
            self.stats.control(k, now)
            if k + 1 < self.k:
                self.counts["stale_control"] += 1
            self.u_latest = u
            return
        if k < self.k:
            self.counts["stale"] += 1
            return
        if k > self.k or self.rho is None:
            # Nothing can have computed u_k before y_k was published: an injected or confused control.
            self._reject_control("unrequested_control", f"control stamped for k={k}, not requested (the plant is "
                                 f"at k={self.k}, measurement {'published' if self.rho is not None else 'pending'})")
            return
        if not self._from_locked(instance, now, k):
            return
        self.accepted_frame, self.accepted_instance = frame_id, instance
        self._finish_sample(u, now)

    def _from_locked(self, instance: str, now: float, k: int) -> bool:
        accepted, note = self.control_lock.accept(instance, now)
        if note and self.counts["samples"]:
            self.get_logger().warning(note)  # a takeover in a running loop
        elif note:
            self.get_logger().info(note)
        if not accepted:
            self._reject_control("foreign_control", f"control from controller instance {instance!r} while "
                                 f"{self.control_lock.instance!r} is answering, k={k}")
        return accepted

    def _reject_control(self, what: str, detail: str) -> None:
        self.counts[what] += 1
        if self.throttle(what):
            self.get_logger().warning(f"rejected {what.replace('_', ' ')} ({self.counts[what]} so far): {detail}")

    def _finish_sample(self, u: np.ndarray, now: float) -> None:
        self.x = self.stepper.advance_at(self.matrices, self.x, u)  # those of self.rho
        self.k = k = self.k + 1
        self.rho = None
        self.y = None
        if self.cfg.n_steps and k >= self.cfg.n_steps:
            self._sample_done(k, now)
            self._finish()
            return
        early = self.early_rho.pop(k, None)
        if early is not None:
            # y_{k+1} first: it is on the critical path (controller), the tick is not (lookahead).
            self._start_sample(*early, then_clock=self._tick_due())
        else:
            self._publish_clock()
        self._sample_done(k, now)  # the bookkeeping after what the other nodes wait for

    def _sample_done(self, k: int, now: float) -> None:
        """Sample ``k - 1`` is complete: count it, keep its time, drop scheduling samples before ``k``."""
        self.counts["samples"] += 1
        self._mark_sample_time(now)
        self.last_progress = now
        self.early_rho.drop_before(k)

    def _tick_due(self) -> bool:
        """Whether to tick at sample k although rho_k is here: the scheduling node's next batch is due.

        When the plant holds at most half of the most samples it ever held ahead (``lookahead: 8,
        batch: 4``: every 4th sample; ``lookahead: 1``: every sample), once per answer (a lost one is
        asked for when rho_k is missing, and re-sent). The scheduling node's rule decides what it
        sends: the samples are the same (docs/topics.md, "Lockstep protocol").
        """
        if self.cfg.clock_every_sample:
            return True
        if 2 * (self.rho_high - self.k) > self.max_ahead or self.rho_high < self.awaited_high:
            return False
        # the answer reaches as far ahead as answers did (the scheduling node sends a batch as one message per
        # sample: asked again as soon as its first sample came, it was asked at most samples of the batch)
        self.awaited_high = max(self.rho_high + 1, self.k + self.max_ahead)
        return True

    def _retransmit(self) -> None:
        if not self.started or self.done.done() or time.monotonic() - self.last_progress < self.cfg.retransmit_period:
            return
        self.counts["retransmits"] += 1
        self._publish_clock()
        if self.y is not None:
            self._publish_measurement()
        waiting = "control" if self.rho is not None else "scheduling"
        if self.counts["retransmits"] % 10 == 1:
            self.get_logger().info(f"waiting for {waiting} at t_k={self._t_ns() / 1e9:.9g} s (k={self.k})")

    # ------------------------------------------------------------------ free running
    def _tick(self) -> None:
        now = time.monotonic()
        if self.rho is None or not self.started or self.done.done():
            return  # no scheduling value (or not all subscribers) yet: the loop has not started
        if self.next_deadline is None:
            self.next_deadline = now
        late = now - self.next_deadline
        if late < 0.0:
            # earlier than the grid anchored at the first tick (which was itself late): the grid is
            # the earliest phase seen, so that lateness and missed deadlines are not undercounted
            self.next_deadline, late = now, 0.0
        self.stats.tick(now, self.last_tick, late)
        self.last_tick = now
        if late > self.period:
            missed = int(late // self.period)
            self.counts["missed_deadlines"] += missed
            self.next_deadline += missed * self.period
            self.get_logger().warning(f"missed {missed} deadline(s) at k={self.k} ({late * 1e3:.3f} ms late)",
                                      throttle_duration_sec=1.0)
        self.next_deadline += self.period
        rho = self.rho
        try:
            self.y = self.stepper.output(self.x, rho)
        except (LPVError, ArithmeticError, ValueError) as exc:  # checked on receipt; kept as the last guard
            self.counts["malformed"] += 1
            if self.throttle("tick"):
                self.get_logger().error(f"cannot use scheduling value {rho.tolist()} at k={self.k}: {exc}")
            return
        self.stats.published(self.k, time.monotonic())
        self._publish_clock()
        self._publish_measurement()
        self.x = self.stepper.advance(self.x, self.u_latest, rho)
        self.k += 1
        self.counts["samples"] += 1
        self._mark_sample_time(time.monotonic())
        if self.cfg.n_steps and self.k >= self.cfg.n_steps:
            self._finish()

    def _mark_sample_time(self, now: float) -> None:
        if self.t_first_sample is None:
            self.t_first_sample = now
            self.cpu_first_sample = time.process_time()  # the process's CPU (all threads): the bench's CPU per step
        self.t_last_sample = now
        if self.cfg.n_steps and self.k >= self.cfg.n_steps:
            self.cpu_last_sample = time.process_time()

    # ------------------------------------------------------------------ health
    def waiting_for(self) -> str:
        """What the plant waits for now (diagnostics)."""
        if self.done.done():
            return "nothing (finished)"
        if not self.started:
            return (f"{self.cfg.wait_for_subscribers} subscribers of {TOPIC_MEASUREMENT} "
                    f"(have {self.pub_y.get_subscription_count()})")
        if self.cfg.mode == "free_running":
            return "a first scheduling value" if self.rho is None else "nothing (free running)"
        what = f"control u_k on {TOPIC_CONTROL}" if self.rho is not None else f"scheduling rho_k on {TOPIC_SCHEDULING}"
        return f"{what} (k={self.k}, {time.monotonic() - self.last_progress:.3f} s)"

    def health(self) -> Health:
        c = self.counts
        rejected = c["foreign_control"] + c["unrequested_control"]
        stalled = (self.started and not self.done.done() and self.cfg.mode == "lockstep"
                   and time.monotonic() - self.last_progress > self.cfg.retransmit_period)
        level = WARN if stalled else OK
        message = ("finished" if self.done.done() else "stalled: re-sending the pending request" if stalled
                   else "running" if self.started else "waiting to start")
        return Health(level=level, message=message, waiting_for=self.waiting_for(), samples=c["samples"],
                      values={"step k": self.k, "mode": self.cfg.mode, "deadline misses": c["missed_deadlines"],
                              "dropped": c["stale"] + c["stale_control"] + self.early_rho.dropped,
                              "rejected": rejected, "malformed": c["malformed"], "retransmits": c["retransmits"],
                              "run": self.run, "controller instance": self.control_lock.instance or "none"})

    # ------------------------------------------------------------------ end
    def _finish(self) -> None:
        if not self.done.done():
            self.done.set_result(True)

    def summary(self) -> dict:
        wall = time.monotonic() - self.t_start
        out = {"mode": self.cfg.mode, "sample_time": self.cfg.sample_time, "wall_time": wall, **self.counts,
               "final_step": self.k, "final_state": self.x.tolist()}
        if self.t_first_sample is not None and self.counts["samples"] > 1:
            # Rate of the running loop (first to last completed sample), without start-up/discovery.
            loop = self.t_last_sample - self.t_first_sample
            out.update(loop_seconds=loop, steps_per_second=(self.counts["samples"] - 1) / loop if loop > 0 else 0.0)
            if self.cpu_last_sample is not None:  # CPU time of this process per sample of the running loop
                out["cpu_us_per_step"] = (self.cpu_last_sample - self.cpu_first_sample) / (self.counts["samples"] - 1) * 1e6
        if self.cfg.mode == "free_running":
            out.update(self.stats.summary())
        return out

    def on_exit(self) -> None:
        s = self.summary()
        text = ", ".join(f"{k}={v}" for k, v in s.items() if k != "final_state")
        self.get_logger().info(f"summary: {text}")
        if self.cfg.stats_file:
            try:
                atomic_write_text(self.cfg.stats_file, json.dumps(s, indent=1) + "\n")
            except OSError as exc:  # a full disk: the summary line above is the record (issue 13)
                self.get_logger().error(f"stats_file {self.cfg.stats_file}: cannot be written "
                                        f"({exc.strerror or exc}); the summary is only in this log")


def main(args=None) -> int:
    """Entry point (``plant_node``); returns the process exit code."""
    return run_node(NODE_NAME, PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
