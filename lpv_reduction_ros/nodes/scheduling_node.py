"""Scheduling source: publishes rho(t) and the reference r(t) from parameter-defined profiles.

Profiles (kinds ``constant``, ``steps``, ``sine``, ``ramps``, ``random``) come from
:mod:`lpv_reduction_ros.core.scheduling`, the same objects the offline simulator evaluates. The
parameter names and ranges are those of the plant (same ``model_file`` / ``benchmark.*``
parameters as the plant node); a profile that leaves a range is a configuration error at start.

Lockstep mode: each ``/clock`` tick ``t_k`` is answered with rho and r stamped ``t_k`` and, ahead of
time, for the next ``lookahead`` samples (so the plant has ``rho_{k+1}`` before it needs it and the
round trip through this node leaves the critical path). A repeated tick (the plant re-sending a
pending request) is answered again for ``t_k .. t_{k+lookahead}``.

Free-running mode: publishes at ``rate`` Hz (default ``1 / sample_time``), stamped with the sample
time ``t = round(elapsed / Ts) * Ts`` of the wall time elapsed since start.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ..core.sources import ModelSource
from ..core.errors import ConfigError
from ..core.scheduling import (PROFILE_KINDS, ProfileSpec, SchedulingProfile, reference_from_spec, sample_time_ns,
                               scheduling_from_spec)
from .common import (CLOCK_QOS, LOOP_QOS, MODES, TOPIC_CLOCK, TOPIC_REFERENCE, TOPIC_SCHEDULING, NodeConfigError, declare,
                     declare_float_array, declare_loop_channels, declare_plant_source, load_plant, loop_channels, ns_from_stamp,
                     warn_unknown_parameters)
from .runner import run_node
from .loop_identity import new_instance_id
from .diagnostics import OK, Health, NodeDiagnostics
from .realtime import RealtimeSettings, SampleCpu, Ticker, declare_realtime
from .local_bus import LocalBus, loop_publisher, loop_subscription
from .hot_path import sample_sender
from .sample_block import SampleBlocks

NODE_NAME = "scheduling_node"

DEFAULT_RHO = ProfileSpec(kind="constant", value=0.0)
DEFAULT_REFERENCE = ProfileSpec(kind="steps", initial=0.0, times=(0.0,), levels=(1.0,))


def declare_profile(node: Node, prefix: str, default: ProfileSpec, what: str) -> ProfileSpec:
    """Declare the ``<prefix>.*`` parameters of a profile; return the frozen :class:`ProfileSpec`."""
    d = default

    def p(name, value, text, **kw):
        return declare(node, f"{prefix}.{name}", value, f"{what}: {text}", **kw)

    kind = p("kind", d.kind, f"profile kind, one of {list(PROFILE_KINDS)}")
    return ProfileSpec(
        kind=kind,
        value=p("value", d.value, "constant: the value"),
        initial=p("initial", d.initial, "steps: value before the first step (NaN: the first level); "
                  "random: value at t=0 (NaN: middle of the range)"),
        times=declare_float_array(node, f"{prefix}.times", f"{what}: steps: step times / ramps: knot times [s]",
                                  default=d.times),
        levels=declare_float_array(node, f"{prefix}.levels", f"{what}: steps: levels after each step / ramps: knot values",
                                   default=d.levels),
        offset=p("offset", d.offset, "sine: offset"),
        amplitude=p("amplitude", d.amplitude, "sine: amplitude"),
        period=p("period", d.period, "sine: period [s]", min_value=1e-9),
        phase=p("phase", d.phase, "sine: phase [rad]"),
        lo=p("lo", d.lo, "random: lower bound (NaN: the parameter's range)"),
        hi=p("hi", d.hi, "random: upper bound (NaN: the parameter's range)"),
        rate_limit=p("rate_limit", d.rate_limit, "random: largest slope [1/s]", min_value=1e-12),
        knot_interval=p("knot_interval", d.knot_interval, "random: time between random knots [s]", min_value=1e-9),
        seed=p("seed", d.seed, "random: seed (component j uses seed + j)", min_value=0),
    )


@dataclass(frozen=True)
class SchedulingConfig:
    """Frozen configuration of the scheduling node."""

    sample_time: float
    mode: str
    rate: float
    lookahead: int
    rho: ProfileSpec
    reference: ProfileSpec
    rho_profiles: tuple[tuple[str, ProfileSpec], ...] = ()
    reference_profiles: tuple[tuple[str, ProfileSpec], ...] = ()
    control_inputs: tuple[str, ...] = ()
    measured_outputs: tuple[str, ...] = ()
    batch: int = 1
    realtime: RealtimeSettings = RealtimeSettings()


def declare_named_profiles(node, prefix: str, default: ProfileSpec, what: str) -> tuple[tuple[str, ProfileSpec], ...]:
    """The ``<prefix>.<name>.*`` profiles the parameter files give (each field defaults to ``default``'s)."""
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    names = sorted({k.split(".")[1] for k in overrides if k.startswith(prefix + ".") and k.count(".") >= 2})
    return tuple((n, declare_profile(node, f"{prefix}.{n}", default, f"{what} of {n}")) for n in names)


class SchedulingNode(Node):
    """The scheduling source (module docstring)."""

    @staticmethod
    def read_parameters(node) -> tuple[ModelSource, SchedulingConfig]:
        """Declare the parameters on ``node`` (or a ParameterRecorder, for --help); the plant source and config."""
        source = declare_plant_source(node)
        controls, measured = declare_loop_channels(node)  # the reference names: one per measured output
        rho = declare_profile(node, "rho", DEFAULT_RHO, "scheduling profile")
        reference = declare_profile(node, "reference", DEFAULT_REFERENCE, "reference profile")
        cfg = SchedulingConfig(
            control_inputs=controls, measured_outputs=measured, rho=rho, reference=reference,
            rho_profiles=declare_named_profiles(node, "rho_profiles", rho, "scheduling profile (rho_profiles.<parameter>.*; "
                                                "unset: rho.*)"),
            reference_profiles=declare_named_profiles(node, "reference_profiles", reference, "reference profile "
                                                      "(reference_profiles.<r name>.*; unset: reference.*)"),
            sample_time=declare(node, "sample_time", 0.01, "sample time Ts [s]; equal to the plant's",
                                min_value=1e-9, max_value=3600.0),
            mode=declare(node, "mode", "lockstep", f"loop mode, one of {list(MODES)}"),
            rate=declare(node, "rate", 0.0, "free-running publish rate [Hz]; 0: 1/sample_time", min_value=0.0,
                         max_value=1e6),
            lookahead=declare(node, "lookahead", 1, "lockstep: also answer this many future samples per tick",
                              min_value=0, max_value=1000),
            batch=declare(node, "batch", 1, "lockstep: send the samples ahead in batches of this many (a new tick is "
                          "answered only when fewer than lookahead - batch + 1 samples ahead are sent; fewer wakeups "
                          "per sample in the receivers); at most lookahead, 1: every tick", min_value=1, max_value=1000),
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
        if cfg.batch > max(1, cfg.lookahead):
            raise NodeConfigError(f"parameter batch: must be at most lookahead ({cfg.lookahead}), got {cfg.batch}")
        if cfg.mode == "lockstep" and cfg.lookahead + 1 > LOOP_QOS.depth:
            # a tick's answer (up to lookahead + 1 samples at once) beyond the depth loses samples between processes
            self.get_logger().warning(f"lookahead {cfg.lookahead}: a burst of {cfg.lookahead + 1} samples exceeds the "
                                      f"depth {LOOP_QOS.depth} of {TOPIC_SCHEDULING}; between processes samples are lost "
                                      "and re-sent after retransmit_period (use lookahead <= "
                                      f"{LOOP_QOS.depth - 1})")
        self.ts_ns = sample_time_ns(cfg.sample_time)
        plant = load_plant(source)
        self.cfg = cfg
        self.names = plant.parameter_names
        channels = loop_channels(source, cfg.control_inputs, cfg.measured_outputs)
        try:
            self.rho_profile: SchedulingProfile = scheduling_from_spec(plant.parameters, cfg.rho, dict(cfg.rho_profiles))
            self.ref_profile = reference_from_spec(channels.references, cfg.reference, dict(cfg.reference_profiles))
        except ConfigError as exc:
            raise NodeConfigError(f"parameter {exc}") from None
        self.rho_samples = SampleBlocks(self.rho_profile, self.ts_ns)
        self.ref_samples = SampleBlocks(self.ref_profile, self.ts_ns)
        # rho and r depend on t_k alone: they carry this source's identity, not a plant run (loop_identity.py).
        self.instance = new_instance_id()
        self.pub_rho = loop_publisher(self, JointState, TOPIC_SCHEDULING, LOOP_QOS, bus)
        self.pub_r = loop_publisher(self, JointState, TOPIC_REFERENCE, LOOP_QOS, bus)
        self.send_rho = sample_sender(self.pub_rho, self.names, ("position",), frame_id=f"scheduling/{self.instance}")
        self.send_r = sample_sender(self.pub_r, channels.references, ("position",), frame_id=f"scheduling/{self.instance}")
        self.sent_up_to = -1
        self.last_tick = -1
        self.n_published = 0
        self.n_ticks = 0
        self.n_rejected_ticks = 0
        self.counts = {"malformed": 0}  # undecodable /clock bytes (local_bus.loop_subscription)
        self.cpu = SampleCpu()
        self.realtime = cfg.mode == "free_running"
        self.realtime_settings = cfg.realtime
        if cfg.mode == "lockstep":
            loop_subscription(self, Clock, TOPIC_CLOCK, self._on_clock, CLOCK_QOS, bus)
        else:
            rate = cfg.rate if cfg.rate > 0 else 1.0 / cfg.sample_time
            self.t0 = time.monotonic()
            self.tickers = [Ticker(1.0 / rate, self._tick)]  # driven by the spin loop (realtime.spin_ticking)
        self.t_last_tick: float | None = None
        self.diagnostics = NodeDiagnostics(self, self.health)
        own = {n: spec.kind for n, spec in cfg.rho_profiles}
        kinds = ", ".join(f"{n} {own.get(n, cfg.rho.kind)}" for n in self.names)
        self.get_logger().info(f"scheduling {list(self.names)}: rho {kinds}, reference {cfg.reference.kind} on "
                               f"{list(channels.references)}, "
                               f"mode={cfg.mode}")

    def publish_sample(self, k: int) -> None:
        """Publish rho and r stamped ``t_k`` (``t_k = k * Ts_ns / 1e9``, as in the simulator)."""
        t_ns = k * self.ts_ns
        rho = self.rho_samples(k)  # evaluated a block of samples at a time (nodes/sample_block.py)
        r = self.ref_samples(k)
        self.send_rho(t_ns, rho)
        self.send_r(t_ns, r)
        self.n_published += 1
        self.cpu.mark()

    def _on_clock(self, msg: Clock) -> None:
        t_ns = ns_from_stamp(msg.clock)
        if t_ns % self.ts_ns:
            self.n_rejected_ticks += 1
            self.get_logger().error(
                f"ignoring /clock {t_ns} ns: not a multiple of the sample time {self.ts_ns} ns "
                "(is sample_time the same on every node?)", throttle_duration_sec=2.0)
            return
        k = t_ns // self.ts_ns
        self.n_ticks += 1
        self.t_last_tick = time.monotonic()
        last = k + self.cfg.lookahead
        # A tick at or before the last one is the plant re-sending a pending request: answer again.
        first = k if k <= self.last_tick else max(k, self.sent_up_to + 1)
        self.last_tick = max(self.last_tick, k)
        if first > k and self.sent_up_to >= k + self.cfg.lookahead - self.cfg.batch + 1:
            return  # enough samples ahead are out: the next batch goes with a later tick
        for j in range(first, last + 1):
            self.publish_sample(j)
        self.sent_up_to = max(self.sent_up_to, last)

    def _tick(self) -> None:
        elapsed = time.monotonic() - self.t0
        k = int(math.floor(elapsed / self.cfg.sample_time + 0.5))
        self.publish_sample(k)

    def health(self) -> Health:
        if self.cfg.mode == "free_running":
            waiting = "nothing (free running)"
        elif self.t_last_tick is None:
            waiting = f"the first tick on {TOPIC_CLOCK} (a plant)"
        else:
            waiting = f"the next tick on {TOPIC_CLOCK} (last {time.monotonic() - self.t_last_tick:.3f} s ago, k={self.last_tick})"
        return Health(level=OK, message="publishing" if self.n_published else "waiting for the plant",
                      waiting_for=waiting, samples=self.n_published,
                      values={"mode": self.cfg.mode, "lookahead": self.cfg.lookahead, "sent up to k": self.sent_up_to,
                              "deadline misses": 0, "dropped": 0,
                              "rejected": self.n_rejected_ticks + self.counts["malformed"]})

    def on_exit(self) -> None:
        self.get_logger().info(f"summary: published {self.n_published} samples, ticks {self.n_ticks}, rejected ticks "
                               f"{self.n_rejected_ticks}, malformed {self.counts['malformed']}, "
                               f"cpu_us_per_step={self.cpu.us_per_sample():.1f}")


def main(args=None) -> int:
    """Entry point (``scheduling_node``); returns the process exit code."""
    return run_node(NODE_NAME, SchedulingNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
