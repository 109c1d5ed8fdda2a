"""Shared pieces of the ROS 2 nodes: topics, QoS, message <-> numpy, parameters, the run wrapper.

Topic names, types and QoS are documented in docs/topics.md; keep both in sync.
"""

from __future__ import annotations

import array
import contextlib
import math
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState

from ..core.benchmark import COUPLINGS, MassSpringDamperSpec
from ..core.errors import LPVError
from ..core.lft import LFTSystem
from ..core.sources import ModelSource, model_source
from .node_help import help_text, wants_help
from .realtime import merge_realtime, realtime_process, spin_ticking

__all__ = [
    "TOPIC_CONTROLLER", "TOPIC_DESIGN_MODEL", "TOPIC_BOUNDS", "TOPIC_SCHEDULING", "TOPIC_REFERENCE",
    "TOPIC_MEASUREMENT", "TOPIC_STATE", "TOPIC_CONTROL", "TOPIC_CLOCK",
    "LATCHED_QOS", "LOOP_QOS", "CLOCK_QOS", "MODES",
    "stamp_from_ns", "ns_from_stamp", "joint_state", "float_array",
    "read_joint_field", "read_loop_sample", "JointStateWriter", "declare", "declare_float_array",
    "declare_string_array", "warn_unknown_parameters", "run_node",
    "run_nodes",
    "NodeConfigError", "declare_plant_source", "declare_loop_channels", "loop_channels", "load_plant",
    "LockstepBuffer", "LOCKSTEP_BUFFER", "check_parameter_files",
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

    def put(self, k: int, values) -> bool:
        """Keep ``values`` of sample ``k``; False when it was the one dropped."""
        if k not in self and len(self) >= self.capacity:
            farthest = max(self)
            self.dropped += 1
            if k >= farthest:
                return False
            del self[farthest]
        self[k] = values
        return True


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


def check_parameter_files(argv: Sequence[str]) -> None:
    """Read every ``--params-file`` of ``argv`` strictly (core.config_limits): a ``ConfigError`` naming it.

    A missing or unreadable file, invalid YAML, duplicate keys, or a file that is not a mapping of
    node names to ``{ros__parameters: {...}}`` is a configuration error (exit 2) before rclpy
    starts; rcl's own reader failed with exit 1 and kept the last of duplicate keys.
    """
    from ..core.config_limits import read_config_file
    from ..core.errors import ConfigError

    for i, arg in enumerate(argv):
        if arg != "--params-file":
            continue
        if i + 1 >= len(argv):
            raise ConfigError("--params-file: a file name must follow")
        path = argv[i + 1]
        data = read_config_file(path, what="parameter file")
        if not isinstance(data, dict) or not data:
            raise ConfigError(f"parameter file {path}: expected a mapping of node names to {{ros__parameters: {{...}}}}")
        stack = [(f"{node}", section) for node, section in data.items()]
        while stack:  # node names, possibly under namespaces: /ns: {node: {ros__parameters: ...}}
            where, section = stack.pop()
            if isinstance(section, dict) and "ros__parameters" in section:
                if not isinstance(section["ros__parameters"], dict) or len(section) != 1:
                    raise ConfigError(f"parameter file {path}: {where}: expected exactly {{ros__parameters: {{...}}}}")
            elif isinstance(section, dict) and section:
                stack.extend((f"{where}.{k}", v) for k, v in section.items())
            else:
                raise ConfigError(f"parameter file {path}: {where}: expected a mapping with 'ros__parameters'")


def _is_parameter_error(exc: BaseException) -> bool:
    from rclpy.exceptions import ParameterException
    return isinstance(exc, (ParameterException, LPVError))


def _make_executor(context):
    """The executor of every node: ``rclpy.experimental.EventsExecutor`` by default.

    ``LPV_ROS_EXECUTOR=single`` selects the SingleThreadedExecutor instead (used by
    bench/bench_ros_loop.py to compare the two; see docs/topics.md).
    """
    choice = os.environ.get("LPV_ROS_EXECUTOR", "events")
    if choice == "single":
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    if choice != "events":
        raise NodeConfigError(f"LPV_ROS_EXECUTOR: must be 'events' or 'single', got {choice!r}")
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


class _StopFlag:
    """Set by SIGINT/SIGTERM; the spin loop polls it (see :func:`run_node`)."""

    def __init__(self) -> None:
        self.signal: int | None = None

    def __call__(self, signum, _frame) -> None:
        self.signal = signum


TEARDOWN_TIMEOUT_S = 8.0
#: Composed processes: poll the executor at least this often while in-process deliveries run.
BUS_POLL_PERIOD_S = 0.02


@contextlib.contextmanager
def teardown_watchdog(node_name: str, code: int, timeout: float):
    """Ends the process with ``code`` if the enclosed ROS teardown outlasts ``timeout`` seconds."""
    def expire() -> None:
        sys.stderr.write(f"{node_name}: ROS teardown did not finish within {timeout:g} s; exiting with code {code} without it\n")
        sys.stderr.flush()
        sys.stdout.flush()
        os._exit(code)

    timer = threading.Timer(timeout, expire)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


def _spin(executor, context, stop, dones, bus, nodes, tickers=(), spin_margin: float = 0.0) -> None:
    """The spin loop of :func:`run_nodes` (until a signal, shutdown, or a node's ``done``).

    With ``tickers`` (free running, nodes/realtime.py) the ticks are driven by
    :func:`.realtime.spin_ticking` (hybrid sleep + spin, ``spin_margin``).
    """
    try:
        polled = time.monotonic()
        if tickers:
            spin_ticking(executor, list(tickers), lambda: stop.signal is None and context.ok()
                         and not any(d.done() for d in dones), bus, spin_margin)
        while stop.signal is None and context.ok() and not any(d.done() for d in dones):
            if bus is not None and bus.queue:
                bus.drain()
                now = time.monotonic()
                if now - polled < BUS_POLL_PERIOD_S:
                    continue
                executor.spin_once(timeout_sec=0.0)
                polled = now
            else:
                executor.spin_once(timeout_sec=0.1)
                polled = time.monotonic()
        linger = max([float(getattr(node, "linger_after_done", 0.0)) for node in nodes] + [0.0])
        end = time.monotonic() + linger
        while linger > 0 and stop.signal is None and context.ok() and time.monotonic() < end:
            if bus is not None:
                bus.drain()
            executor.spin_once(timeout_sec=0.02)
    except ExternalShutdownException:
        pass


def _spin_guarded(executor, context, stop, dones, bus, nodes, failure: list, tickers=(), spin_margin: float = 0.0) -> None:
    try:
        _spin(executor, context, stop, dones, bus, nodes, tickers, spin_margin)
    except BaseException as exc:  # noqa: BLE001 - re-raised in the main thread
        failure.append(exc)


def run_node(node_name: str, factory: Callable[..., Node], args: Sequence[str] | None = None) -> int:
    """Create the node with ``factory(context=...)``, spin it, and return the exit code.

    The one node of a process; :func:`run_nodes` (used by ``loop_node``) does the same for several
    nodes on one executor. ``--help`` (before any ``--ros-args``) prints the parameters the node
    class declares (``factory.read_parameters``, nodes/node_help.py) and returns 0 without
    starting ROS.
    """
    if wants_help(args):
        doc = sys.modules[factory.__module__].__doc__ or ""
        sys.stdout.write(help_text(node_name, doc.split("\n\n")[0], factory.read_parameters))
        return 0
    return run_nodes(node_name, lambda context, nodes: nodes.append(factory(context=context)), args)


def run_nodes(process_name: str, build: Callable[..., None], args: Sequence[str] | None = None, *, bus=None) -> int:
    """Create the nodes with ``build(context, nodes)``, spin them on ONE executor, return the exit code.

    ``build`` appends each node to the list ``nodes`` as soon as it exists, so that the nodes made
    before one that fails to start still get their exit work and teardown (a recorder closes its bag).
    ``bus`` (a :class:`.local_bus.LocalBus`, composed processes): its in-process deliveries are run
    by this thread between executor events; while deliveries are pending the executor is polled
    (``spin_once(0)``) every :data:`BUS_POLL_PERIOD_S`, so timers and DDS messages are served
    within that time while the loop runs. Not after every batch: measured here, a poll costs
    70 us on an idle core and 0.7-1.7 ms under load (the thread gives up the CPU).

    - Configuration errors at start (wrong-typed or out-of-range parameters, invalid files or
      profiles) print one clear line ``<node>: configuration error: ...`` to stderr and return 2.
    - SIGINT and SIGTERM return 0 after the nodes' ``on_exit`` (summary) and destruction.
    - A node that finishes on its own (e.g. the plant after ``n_steps``) completes its ``done``
      future (attribute, :class:`rclpy.task.Future`); the process then ends with the first
      non-zero ``node.exit_code`` (else 0). The executor first keeps spinning for the largest
      ``linger_after_done`` (seconds) of the nodes, so that an in-process recorder takes the
      last messages from DDS.
    - ``node.on_exit()`` (optional) runs after the executor stopped, unguarded (the recorder closes
      its bag there); a non-zero int it returns becomes the exit code. Every node, the recorder
      included, runs through this one function.

    Signals: rclpy's own handlers are disabled and plain Python handlers only set a flag that the
    loop polls between ``spin_once`` calls. Measured here (rclpy 7.1.6): with rclpy's handlers, a
    SIGINT arriving while the EventsExecutor converts a message raised ``RuntimeError: Unable to
    convert call argument`` out of ``spin_once`` (exit 1) in 2 of 8 stops; with the flag, no
    callback is ever interrupted half-way. ``spin_once(timeout)`` in a loop rather than ``spin()``:
    ``EventsExecutor.spin()`` ran no timers and did not return on SIGINT. The events executor: about
    twice the lockstep rate of the single-threaded one (docs/ros2-notes.md).
    """
    from rclpy.signals import SignalHandlerOptions
    from threadpoolctl import threadpool_limits

    # One BLAS thread per node: the loop's matrices are small (order 20), and measured here
    # (bench_ros_loop.py, sine rho) multi-threaded OpenBLAS in several node processes on 2 cores
    # cut the lockstep rate from about 400 to 58 steps/s (idle BLAS threads spin and steal the CPU
    # the next node in the loop needs).
    threadpool_limits(limits=1, user_api="blas")
    stop = _StopFlag()
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    context = rclpy.Context()
    try:
        argv = list(sys.argv if args is None else args)
        try:
            # parameter files are read strictly first (rcl's reader keeps the last of duplicate keys)
            check_parameter_files(argv)
        except LPVError as exc:
            print(f"{process_name}: configuration error: {' '.join(str(exc).split())}", file=sys.stderr)
            return 2
        try:
            rclpy.init(args=argv, context=context, signal_handler_options=SignalHandlerOptions.NO)
        except Exception as exc:  # bad --ros-args: a configuration error as well
            print(f"{process_name}: configuration error: cannot start ROS: {' '.join(str(exc).split())}", file=sys.stderr)
            return 2
        nodes: list[Node] = []
        executor = None
        code = 1  # an exception out of the loop
        try:
            try:
                executor = _make_executor(context)
                build(context, nodes)
                # again: a library loaded while the nodes were made (scipy's own OpenBLAS) ignores the first limit
                threadpool_limits(limits=1, user_api="blas")
            except Exception as exc:
                if _is_parameter_error(exc):
                    print(f"{process_name}: configuration error: {exc}", file=sys.stderr)
                    code = 2
                    return code
                print(f"{process_name}: failed to start: {exc}", file=sys.stderr)
                traceback.print_exc()
                return code
            for node in nodes:
                executor.add_node(node)
            dones = [d for d in (getattr(node, "done", None) for node in nodes) if d is not None]
            realtime = any(getattr(node, "realtime", False) for node in nodes)
            # opt-in SCHED_FIFO / mlockall / affinity (the realtime.* parameters) and the wall-clock ticks (realtime.py)
            settings = merge_realtime(getattr(node, "realtime_settings", None) for node in nodes)
            tickers = [t for node in nodes for t in getattr(node, "tickers", ())]
            with realtime_process(realtime, settings, log=nodes[0].get_logger().info if nodes else None):
                if realtime:
                    # a dedicated executor thread; this (main) thread only waits and takes the signals
                    failure: list[BaseException] = []
                    thread = threading.Thread(target=_spin_guarded, name="executor",
                                              args=(executor, context, stop, dones, bus, nodes, failure, tickers,
                                                    settings.spin_margin))
                    thread.start()
                    while thread.is_alive():
                        thread.join(0.1)
                    if failure:
                        raise failure[0]
                else:
                    _spin(executor, context, stop, dones, bus, nodes, tickers, settings.spin_margin)
            code = next((c for c in (int(getattr(node, "exit_code", 0)) for node in nodes) if c), 0)
        finally:
            # The nodes' own exit work (summary, files) runs unguarded; the ROS/DDS teardown around
            # it is guarded: a teardown that hangs (seen about once in ten demo runs: a node
            # needed SIGKILL 15 s after SIGINT; DDS teardown hangs are a known class of bug) must
            # not turn a finished node into a killed one.
            if executor is not None:
                with teardown_watchdog(process_name, code, TEARDOWN_TIMEOUT_S):
                    executor.shutdown()
            for node in nodes:
                on_exit = getattr(node, "on_exit", None)
                if on_exit is not None:
                    # an exit code from the exit work (the recorder's bag could not be closed) wins over 0
                    exit_work = on_exit()
                    if isinstance(exit_work, int) and exit_work and code == 0:
                        code = exit_work
            with teardown_watchdog(process_name, code, TEARDOWN_TIMEOUT_S):
                for node in reversed(nodes):
                    node.destroy_node()
                rclpy.try_shutdown(context=context)
        return code
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


# ---------------------------------------------------------------------- plant source (shared)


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

