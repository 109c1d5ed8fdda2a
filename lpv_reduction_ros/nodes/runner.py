"""The nodes' one process runner: parameter files read strictly, signals, executor, teardown.

``run_node`` runs one node in its own process (every ``*_node`` console script); ``run_nodes``
runs several in one process on one executor (``loop_node``, composition). Both turn a
configuration error into one line and exit 2, SIGINT / SIGTERM / SIGHUP into a clean shutdown,
and bound the teardown with a watchdog (docs/reliability.md). Split from nodes/common.py, which
keeps topics, QoS, messages and parameter declarations.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from ..core.errors import LPVError
from .common import NodeConfigError
from .node_help import help_text, wants_help
from .realtime import merge_realtime, realtime_process, spin_ticking

__all__ = ["run_node", "run_nodes", "check_parameter_files", "teardown_watchdog", "TEARDOWN_TIMEOUT_S", "BUS_POLL_PERIOD_S"]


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
#: How often the spin loop asks whether the context is still ok [s] (not after every event: a lock and a
#: call into rclpy per event, on the lockstep loop's per-sample path; a shut-down context ends spin_once anyway).
CONTEXT_POLL_S = 0.05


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
        finished = dones[0].done if len(dones) == 1 else (lambda: any(d.done() for d in dones))
        context_checked = -1.0
        while stop.signal is None and not finished():
            if polled - context_checked >= CONTEXT_POLL_S:
                if not context.ok():
                    break
                context_checked = polled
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
