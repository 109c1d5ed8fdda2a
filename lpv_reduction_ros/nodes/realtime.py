"""Free-running (wall-clock) operation: steady-clock timers, timing statistics, the run's gc policy.

What the ROS 2 real-time guidance allows from Python, and what the nodes do in ``free_running``:

- timers on the steady clock (``ClockType.STEADY_TIME``: a system-time step never moves a tick);
- the executor spun by a dedicated thread (the main thread only waits for signals);
- the garbage collector frozen (everything allocated at start moves to the permanent generation)
  and disabled while the loop runs, so no collection pause lands in a sample; collected again at
  exit. The loop's per-sample objects are freed by reference counting;
- the hot path reuses its messages (nodes/common.py ``JointStateWriter``).

Opt-in (parameters ``realtime.*``, :func:`declare_realtime`; off by default on a shared machine):

- ``realtime.priority``: SCHED_FIFO at this priority for every thread of the process (the
  executor thread, the timer and DDS threads), so that no normal process preempts the loop;
- ``realtime.lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)`` (no page fault on the hot path);
- ``realtime.cpus``: CPU affinity of every thread of the process;
- ``realtime.spin_margin``: the wall-clock ticks (:class:`Ticker`) are driven by the spin loop
  (:func:`spin_ticking`): it sleeps in the executor (serving messages) until ``spin_margin``
  before the tick, then busy-waits for the last ``spin_margin`` seconds (hybrid sleep + spin).

Each is applied where permitted; otherwise the node logs the reason (e.g. ``PermissionError`` without
CAP_SYS_NICE) and runs without it. Not possible from Python: allocation-free callbacks (every
float is an object) or a GIL-free hot path; the timings measured in bench/bench_ros_loop.py show
what remains (docs/topics.md, "Free-running mode").
"""

from __future__ import annotations

import ctypes
import gc
import os
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

__all__ = ["steady_timer", "FreeRunStats", "realtime_process", "RealtimeSettings", "declare_realtime", "merge_realtime",
           "apply_realtime", "Ticker", "spin_ticking"]

#: Timing samples kept for the statistics (a run for ever keeps the most recent ones).
MAX_TIMING_SAMPLES = 1_000_000


def steady_timer(node: Node, period: float, callback: Callable):
    """A timer of ``node`` on the steady clock (immune to system-time steps)."""
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


class _Ring:
    """Float samples in a preallocated array (no growth on the hot path); the latest ``capacity`` kept."""

    def __init__(self, capacity: int = MAX_TIMING_SAMPLES) -> None:
        self.data = np.empty(capacity)
        self.n = 0

    def add(self, value: float) -> None:
        self.data[self.n % self.data.size] = value
        self.n += 1

    def values(self) -> np.ndarray:
        return self.data[:min(self.n, self.data.size)]


class FreeRunStats:
    """Timing of a free-running plant: tick periods and lateness, measurement -> control latency.

    ``latency`` of sample k is the steady-clock time from publishing ``y_k`` (stamped ``t_k``) to
    receiving the control stamped ``t_k``; ``lateness`` of a tick is its start minus its nominal
    time on the ideal grid (the jitter), ``period`` the time between consecutive ticks.
    """

    def __init__(self, period: float) -> None:
        self.nominal = float(period)
        self.periods = _Ring()
        self.lateness = _Ring()
        self.latency = _Ring()
        self._sent = np.full(4096, np.nan)  # publish time of y_k at k % 4096

    def tick(self, now: float, last_tick: float | None, late: float) -> None:
        if last_tick is not None:
            self.periods.add(now - last_tick)
        self.lateness.add(late)

    def published(self, k: int, now: float) -> None:
        self._sent[k % self._sent.size] = now

    def control(self, k: int, now: float) -> None:
        """The control of sample ``k`` arrived at ``now`` (the first one for k counts)."""
        i = k % self._sent.size
        sent = self._sent[i]
        if sent == sent:  # not NaN: published, and no control counted for it yet
            self.latency.add(now - sent)
            self._sent[i] = np.nan

    def summary(self) -> dict:
        out = {"nominal_period": self.nominal}
        for name, ring in (("period", self.periods), ("lateness", self.lateness), ("latency", self.latency)):
            v = ring.values()
            if v.size:
                out.update({f"{name}_p50": float(np.percentile(v, 50)), f"{name}_p99": float(np.percentile(v, 99)),
                            f"{name}_max": float(v.max()), f"{name}_count": int(ring.n)})
        p = self.periods.values()
        if p.size:
            out["jitter_std"] = float(np.std(p - self.nominal))
        return out


class SampleCpu:
    """Process CPU time (all threads) from a node's first sample on, per sample (the bench's CPU per step).

    ``time.process_time`` (a system call, 2.3 us here) at the first sample and at every
    :attr:`EVERY`-th one after it, not at every sample; reported as ``cpu_us_per_step`` in the exit
    summary of the controller and scheduling nodes (the plant: its ``stats_file``), so that
    bench/bench_ros_loop.py gets each process's CPU per step of the running loop, without start-up.
    """

    __slots__ = ("n", "first", "last", "n_last")

    #: Samples between two readings of the process's CPU time.
    EVERY = 64

    def __init__(self) -> None:
        self.n = 0
        self.n_last = 0
        self.first = self.last = 0.0

    def mark(self) -> None:
        n = self.n = self.n + 1
        if n % self.EVERY == 1:
            now = time.process_time()
            if n == 1:
                self.first = now
            self.last, self.n_last = now, n

    def us_per_sample(self) -> float:
        """Microseconds of CPU per sample between the first and the last reading (0 before two readings)."""
        return (self.last - self.first) / (self.n_last - 1) * 1e6 if self.n_last > 1 else 0.0


@dataclass(frozen=True)
class RealtimeSettings:
    """Opt-in real-time measures of a process (module docstring); the defaults change nothing."""

    priority: int = 0
    lock_memory: bool = False
    cpus: tuple[int, ...] = ()
    spin_margin: float = 0.0

    @property
    def any(self) -> bool:
        return bool(self.priority or self.lock_memory or self.cpus)


def declare_realtime(node) -> RealtimeSettings:
    """Declare the ``realtime.*`` parameters on ``node`` (or a ParameterRecorder); the settings."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.parameter import Parameter

    from .common import declare

    priority = declare(node, "realtime.priority", 0, "SCHED_FIFO priority of every thread of the process while the "
                       "loop runs (1-98, needs CAP_SYS_NICE; not permitted: logged, run without); 0: normal "
                       "scheduling", min_value=0, max_value=98)
    lock = declare(node, "realtime.lock_memory", False, "mlockall(MCL_CURRENT | MCL_FUTURE) while the loop runs "
                   "(not permitted: logged, run without)")
    cpus = node.declare_parameter("realtime.cpus", Parameter.Type.INTEGER_ARRAY, ParameterDescriptor(
        description="CPU affinity of every thread of the process while the loop runs; unset: all CPUs",
        read_only=True)).value
    margin = declare(node, "realtime.spin_margin", 0.0, "free running: busy-wait this long before each tick after "
                     "sleeping in the executor (hybrid sleep + spin) [s]; 0: sleep only", min_value=0.0, max_value=0.01)
    cpus = tuple(int(c) for c in cpus) if cpus else ()
    if any(c < 0 for c in cpus):
        from .common import NodeConfigError
        raise NodeConfigError(f"parameter realtime.cpus: CPU numbers are non-negative, got {list(cpus)}")
    return RealtimeSettings(priority=priority, lock_memory=lock, cpus=cpus, spin_margin=margin)


def merge_realtime(settings) -> RealtimeSettings:
    """One process's settings from its nodes' (the highest priority, any lock, the first CPU set, the largest margin)."""
    settings = [s for s in settings if s is not None]
    return RealtimeSettings(priority=max([s.priority for s in settings] + [0]),
                            lock_memory=any(s.lock_memory for s in settings),
                            cpus=next((s.cpus for s in settings if s.cpus), ()),
                            spin_margin=max([s.spin_margin for s in settings] + [0.0]))


_MCL_CURRENT, _MCL_FUTURE = 1, 2


def _threads() -> list[int]:
    try:
        return sorted(int(t) for t in os.listdir("/proc/self/task"))
    except OSError:
        return [0]


def _each_thread(apply: Callable[[int], None]) -> None:
    for tid in _threads():
        try:
            apply(tid)
        except ProcessLookupError:  # the thread ended meanwhile
            pass


def apply_realtime(settings: RealtimeSettings) -> tuple[list[str], Callable[[], None]]:
    """Apply ``settings`` to every thread of this process where permitted.

    Returns the notes to log (what was applied, or why not) and a function that undoes what was
    applied (normal scheduling, memory unlocked, all CPUs).
    """
    notes: list[str] = []
    undo: list[Callable[[], None]] = []
    if settings.cpus:
        before = os.sched_getaffinity(0)
        try:
            _each_thread(lambda tid: os.sched_setaffinity(tid, set(settings.cpus)))
            notes.append(f"CPU affinity {sorted(settings.cpus)} on {len(_threads())} threads")
            undo.append(lambda: _each_thread(lambda tid: os.sched_setaffinity(tid, before)))
        except (OSError, ValueError) as exc:
            notes.append(f"CPU affinity {sorted(settings.cpus)} not applied ({type(exc).__name__}: {exc}); running on "
                         f"CPUs {sorted(before)}")
    if settings.lock_memory:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            notes.append("memory locked (mlockall)")
            undo.append(libc.munlockall)
        else:
            err = ctypes.get_errno()
            notes.append(f"memory not locked: mlockall failed ({os.strerror(err)}; needs CAP_IPC_LOCK or a large "
                         "RLIMIT_MEMLOCK)")
    if settings.priority:
        try:
            _each_thread(lambda tid: os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(settings.priority)))
            notes.append(f"SCHED_FIFO priority {settings.priority} on {len(_threads())} threads")
            undo.append(lambda: _each_thread(lambda tid: os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))))
        except (OSError, AttributeError) as exc:
            notes.append(f"SCHED_FIFO priority {settings.priority} not permitted ({type(exc).__name__}: {exc}); running "
                         "with normal scheduling")
            try:  # a partial success: back to normal everywhere
                _each_thread(lambda tid: os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0)))
            except OSError:
                pass

    def restore() -> None:
        for step in reversed(undo):
            try:
                step()
            except OSError:
                pass

    return notes, restore


@contextmanager
def realtime_process(enabled: bool, settings: RealtimeSettings | None = None,
                     log: Callable[[str], None] | None = None):
    """While the loop runs: gc frozen and disabled (``enabled``), the opt-in ``settings``; restored afterwards."""
    restore = None
    if settings is not None and settings.any:
        notes, restore = apply_realtime(settings)
        if log is not None:
            log("real time: " + "; ".join(notes))
    try:
        if not enabled:
            yield
            return
        was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            yield
        finally:
            gc.unfreeze()
            if was_enabled:
                gc.enable()
            gc.collect()
    finally:
        if restore is not None:
            restore()


class Ticker:
    """A callback every ``period`` seconds of the steady clock, driven by :func:`spin_ticking`.

    Like an rcl timer: the ticks keep their phase (``start + n * period``); a tick that comes
    late is run once, and the periods it overran are skipped (the node counts them as missed).
    """

    def __init__(self, period: float, callback: Callable[[], None]) -> None:
        if not period > 0:
            raise ValueError(f"Ticker: the period must be positive, got {period}")
        self.period = float(period)
        self.callback = callback
        self.due = 0.0

    def start(self, now: float) -> None:
        self.due = now + self.period

    def fire(self, now: float) -> None:
        self.due += self.period
        if self.due <= now:
            self.due += (int((now - self.due) // self.period) + 1) * self.period
        self.callback()


def spin_ticking(executor, tickers: list[Ticker], running: Callable[[], bool], bus=None, spin_margin: float = 0.0) -> None:
    """The free-running spin loop: ticks on time, messages (DDS and in-process) in between.

    Until ``spin_margin`` before the next tick the thread sleeps in ``executor.spin_once`` (which
    returns on a message, a timer or the timeout); then it busy-waits for the tick, so that the
    tick does not depend on the wakeup latency of a sleeping thread. In-process deliveries
    (``bus``, nodes/local_bus.py) run between events, as in lockstep.
    """
    now = time.monotonic()
    for ticker in tickers:
        ticker.start(now)
    clock = time.monotonic
    while running():
        now = clock()
        due = min(t.due for t in tickers)
        if now >= due:
            for ticker in tickers:
                if ticker.due <= now:
                    ticker.fire(now)
            continue
        if bus is not None and bus.queue:
            bus.drain()
            continue
        wait = due - now - spin_margin
        if wait > 0.0:
            executor.spin_once(timeout_sec=min(wait, 0.1))
            continue
        while clock() < due:
            pass
