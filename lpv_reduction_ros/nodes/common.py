"""Shared pieces of the ROS 2 nodes: topics, QoS, message <-> numpy, parameters (the runner: nodes/runner.py).

Topic names, types and QoS are documented in docs/topics.md; keep both in sync.
"""

from __future__ import annotations

import array
import math
import sys
from collections.abc import Sequence

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState

from ..core.benchmark import COUPLINGS, MassSpringDamperSpec
from ..core.errors import LPVError
from ..core.lft import LFTSystem
from ..core.sources import ModelSource, model_source

__all__ = [
    "TOPIC_CONTROLLER", "TOPIC_DESIGN_MODEL", "TOPIC_BOUNDS", "TOPIC_SCHEDULING", "TOPIC_REFERENCE",
    "TOPIC_MEASUREMENT", "TOPIC_STATE", "TOPIC_CONTROL", "TOPIC_CLOCK",
    "LATCHED_QOS", "LOOP_QOS", "CLOCK_QOS", "MODES",
    "stamp_from_ns", "ns_from_stamp", "joint_state", "float_array",
    "read_joint_field", "read_loop_sample", "JointStateWriter", "declare", "declare_float_array",
    "declare_string_array", "warn_unknown_parameters",
    "NodeConfigError", "declare_plant_source", "declare_loop_channels", "loop_channels", "load_plant",
    "LockstepBuffer", "LOCKSTEP_BUFFER",
]

TOPIC_CONTROLLER = "/lpv/controller"
TOPIC_DESIGN_MODEL = "/lpv/design_model"
TOPIC_BOUNDS = "/lpv/bounds"
TOPIC_SCHEDULING = "/lpv/scheduling"
TOPIC_REFERENCE = "/lpv/reference"
TOPIC_MEASUREMENT = "/lpv/measurement"
TOPIC_STATE = "/lpv/state"
TOPIC_CONTROL = "/lpv/control"
TOPIC_CLOCK = "/clock"

MODES = ("lockstep", "free_running")

# Documents: a late or restarted subscriber must still get the last one (like robot_description).
LATCHED_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Loop signals: reliable so that lockstep never loses a sample; small depth (one sample in flight).
LOOP_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
# /clock: reliable publisher; rclpy's own time source subscribes best effort, which is compatible.
CLOCK_QOS = LOOP_QOS


class NodeConfigError(LPVError, ValueError):
    """A node's parameters are inconsistent (beyond what the typed declarations catch)."""


def stamp_from_ns(ns: int) -> Time:
    """``builtin_interfaces/Time`` for ``ns`` nanoseconds (non-negative)."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def ns_from_stamp(stamp: Time) -> int:
    """Integer nanoseconds of a stamp (exact)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def float_array(values: np.ndarray) -> array.array:
    """``array.array('d')`` of a float64 vector (about 8x faster to assign than an ndarray; docs/ros2-notes.md)."""
    if type(values) is np.ndarray and values.dtype == np.float64:  # the hot path: tobytes() is C order anyway
        return array.array("d", values.tobytes())
    return array.array("d", np.ascontiguousarray(values, dtype=np.float64).tobytes())


def joint_state(names: Sequence[str], stamp_ns: int, *, position: np.ndarray | None = None,
                velocity: np.ndarray | None = None, effort: np.ndarray | None = None) -> JointState:
    """A new JointState with the given names, stamp and float64 arrays (missing fields stay empty)."""
    return JointStateWriter(names)(stamp_ns, position=position, velocity=velocity, effort=effort)


class JointStateWriter:
    """Builds the JointState of one topic again and again, reusing one message object.

    Names are set once (rclpy validates every string on assignment); per sample only the stamp and
    the arrays change. Measured here: 4 us instead of 23 us per 20-value state message. Safe
    because ``Publisher.publish`` serialises the message before it returns.
    """

    def __init__(self, names: Sequence[str], *, frame_id: str = "") -> None:
        self.msg = JointState()
        self.msg.name = list(names)
        # The loop's run identity (nodes/loop_identity.py); set once, like the names.
        self.msg.header.frame_id = frame_id
        self._stamp = self.msg.header.stamp  # the message's own stamp object (two attribute lookups less per sample)

    def __call__(self, stamp_ns: int, *, position: np.ndarray | None = None, velocity: np.ndarray | None = None,
                 effort: np.ndarray | None = None) -> JointState:
        msg = self.msg
        stamp = self._stamp
        stamp.sec, stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        if position is not None:
            msg.position = float_array(position)
        if velocity is not None:
            msg.velocity = float_array(velocity)
        if effort is not None:
            msg.effort = float_array(effort)
        return msg


def read_joint_field(msg: JointState, field: str, names: Sequence[str]) -> np.ndarray:
    """The ``field`` ('position', 'velocity' or 'effort') of ``msg`` as float64, checked.

    On the loop's hot path (every received sample): the checks are those of the docstring, done
    with plain list/``math`` operations on the message's ``array.array``, several times cheaper
    than ``np.array`` + ``np.isfinite`` for the loop's 1-value fields (bench/bench_ros_hotpath.py).

    Raises
    ------
    ValueError
        If the names differ from ``names``, the length is wrong, or a value is not finite. The
        nodes log and drop such a message (one bad message never stops a node).
    """
    got = msg.name
    expected = names if isinstance(names, list) else list(names)
    if got != expected:
        raise ValueError(f"names {list(got)} differ from the expected {expected}")
    raw = getattr(msg, field)
    if len(raw) != len(expected):
        raise ValueError(f"{field} has {len(raw)} values, expected {len(expected)}")
    if not all(map(math.isfinite, raw)):
        raise ValueError(f"{field} contains NaN or infinite values")
    if isinstance(raw, array.array) and raw.typecode == "d":
        return np.frombuffer(raw, dtype=np.float64).copy()
    return np.array(raw, dtype=np.float64)


def read_loop_sample(node: Node, msg: JointState, field: str, names: Sequence[str], what: str,
                     ts_ns: int) -> tuple[int, np.ndarray] | None:
    """``(k, values)`` of a loop message stamped ``t_k = k * Ts``, or None if it must be dropped.

    A malformed message (:func:`read_joint_field`) or a stamp off the node's sample grid is counted
    in ``node.counts["malformed"]``, logged as a warning and dropped: one bad message never stops a
    node (docs/topics.md).
    """
    try:
        values = read_joint_field(msg, field, names)
    except ValueError as exc:
        node.counts["malformed"] += 1
        node.get_logger().warning(f"ignoring malformed {what} message: {exc}")
        return None
    stamp = ns_from_stamp(msg.header.stamp)
    if stamp % ts_ns:
        node.counts["malformed"] += 1
        node.get_logger().warning(f"ignoring {what} stamped {stamp} ns: not a multiple of the sample time "
                                  f"{ts_ns} ns (is sample_time the same on every node?)")
        return None
    return stamp // ts_ns, values


#: Early lockstep samples a node keeps (per signal) before the sample they belong to starts.
LOCKSTEP_BUFFER = 64


class LockstepBuffer(dict):
    """Early samples of one lockstep signal, by sample index ``k``; the one overflow rule of the nodes.

    The samples needed soonest are kept: when the buffer is full, the one farthest ahead (largest
    ``k``, possibly the new one) is dropped and counted in :attr:`dropped`. Dropping the nearest one
    instead would lose the sample the loop waits for next; a far one is needed last and is sent
    again by the lockstep protocol (the plant re-sends a pending request) by the time it matters.
    """

    def __init__(self, capacity: int = LOCKSTEP_BUFFER) -> None:
        super().__init__()
        self.capacity = int(capacity)
        self.dropped = 0
        self.low = 0  # no key is below it (samples are added by put only)

    def put(self, k: int, values) -> bool:
        """Keep ``values`` of sample ``k``; False when it was the one dropped."""
        if k not in self and len(self) >= self.capacity:
            farthest = max(self)
            self.dropped += 1
            if k >= farthest:
                return False
            del self[farthest]
        self[k] = values
        if k < self.low:
            self.low = k
        return True

    def drop_before(self, k: int) -> None:
        """Remove every sample before ``k`` (a lockstep node at sample ``k``: one key to look at per sample)."""
        low = self.low
        if k - low > len(self):
            for j in [j for j in self if j < k]:
                del self[j]
        else:
            pop = self.pop
            while low < k:
                pop(low, None)
                low += 1
        if k > self.low:
            self.low = k


def declare(node: Node, name: str, default, description: str, *, min_value: float | int | None = None,
            max_value: float | int | None = None, read_only: bool = True):
    """Declare a typed, described parameter and return its value.

    The type is fixed by ``default`` (a wrong-typed override makes rclpy raise from here); a range
    (``min_value``/``max_value``, inclusive) is enforced by rclpy for integers and floats. Empty
    list defaults must be typed explicitly by the caller (rclpy would make them byte arrays), so
    this helper rejects them.
    """
    if isinstance(default, list) and not default:
        raise TypeError(f"parameter {name}: an empty list default has no type; give a typed default")
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if min_value is not None or max_value is not None:
        if isinstance(default, bool):
            raise TypeError(f"parameter {name}: a bool has no range")
        if isinstance(default, int):
            lo = int(min_value) if min_value is not None else -(2 ** 63)
            hi = int(max_value) if max_value is not None else 2 ** 63 - 1
            desc.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=0)]
        else:
            lo = float(min_value) if min_value is not None else -sys.float_info.max
            hi = float(max_value) if max_value is not None else sys.float_info.max
            desc.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    return node.declare_parameter(name, default, desc).value


def declare_float_array(node: Node, name: str, description: str, *, default: Sequence[float] | None = None):
    """Declare a DOUBLE_ARRAY parameter; returns a tuple of floats, or ``default`` when unset.

    Declared by type (not by an empty-list default, which rclpy would turn into a byte array), so
    an integer list such as ``[1, 2]`` is rejected by rclpy with a type error naming the parameter.
    """
    from rclpy.parameter import Parameter

    desc = ParameterDescriptor(description=description, read_only=True)
    value = node.declare_parameter(name, Parameter.Type.DOUBLE_ARRAY, desc).value
    if value is None:
        return None if default is None else tuple(float(v) for v in default)
    return tuple(float(v) for v in value)


def declare_string_array(node: Node, name: str, description: str) -> tuple[str, ...]:
    """Declare a STRING_ARRAY parameter (by type); a tuple of its strings, empty when unset."""
    from rclpy.parameter import Parameter

    desc = ParameterDescriptor(description=description, read_only=True)
    value = node.declare_parameter(name, Parameter.Type.STRING_ARRAY, desc).value
    return tuple(str(v) for v in value) if value else ()


def warn_unknown_parameters(node: Node) -> None:
    """Log a warning for every override in the parameter files that this node did not declare.

    A typo in a parameter file is otherwise silently ignored by rclpy. A warning (not an error),
    because one file with a ``/**`` section may legitimately serve several nodes.
    """
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    unknown = sorted(n for n in overrides if not node.has_parameter(n))
    if unknown:
        node.get_logger().warning(f"ignoring parameters this node does not declare: {unknown}")


def declare_plant_source(node: Node) -> ModelSource:
    """Declare ``model_file`` and the ``benchmark.*`` parameters; return the model source (core.sources)."""
    d = MassSpringDamperSpec()
    model_file = declare(node, "model_file", "", "plant model document (JSON); empty: the built-in benchmark")
    spec = MassSpringDamperSpec(
        n_masses=declare(node, "benchmark.n_masses", d.n_masses, "benchmark: number of masses", min_value=2, max_value=500),
        n_rho=declare(node, "benchmark.n_rho", d.n_rho, "benchmark: number of scheduling parameters", min_value=1, max_value=500),
        mass=declare(node, "benchmark.mass", d.mass, "benchmark: mass of each body [kg]", min_value=1e-9),
        damping=declare(node, "benchmark.damping", d.damping, "benchmark: damping coefficient d", min_value=0.0),
        k0=declare(node, "benchmark.k0", d.k0, "benchmark: nominal stiffness k0"),
        k_rho=declare(node, "benchmark.k_rho", d.k_rho, "benchmark: stiffness sensitivity k_rho"),
        rho_lo=declare(node, "benchmark.rho_lo", d.rho_lo, "benchmark: lower end of every rho range"),
        rho_hi=declare(node, "benchmark.rho_hi", d.rho_hi, "benchmark: upper end of every rho range"),
        coupling=declare(node, "benchmark.coupling", d.coupling, f"benchmark: coupling variant, one of {list(COUPLINGS)}"),
    )
    return model_source(model_file=model_file, benchmark=spec)


def declare_loop_channels(node: Node) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Declare ``control_inputs`` and ``measured_outputs`` (names; unset: all); their values."""
    controls = declare_string_array(node, "control_inputs", "names of the plant inputs the controller drives (on "
                                    "/lpv/control, plant order); the others are zero; unset: all (the same on every node)")
    measured = declare_string_array(node, "measured_outputs", "names of the plant outputs the loop measures (on "
                                    "/lpv/measurement, plant order); unset: all (the same on every node)")
    return controls, measured


def loop_channels(source: ModelSource, controls: Sequence[str], measured: Sequence[str], *,
                  controller_input: str = "error"):
    """The loop's :class:`~lpv_reduction_ros.core.loop_signals.LoopChannels` over the names of the plant source."""
    from ..core.errors import ConfigError
    from ..core.loop_signals import LoopChannels, source_signal_names

    try:
        return LoopChannels.select(source_signal_names(source), control_inputs=controls, measured_outputs=measured,
                                   controller_input=controller_input)
    except ConfigError as exc:
        raise NodeConfigError(f"parameter {exc}") from None


def load_plant(source: ModelSource) -> LFTSystem:
    """The plant of ``source`` (a document of any kind holding an LFT system, or the benchmark)."""
    return source.load()

