"""Free-running (wall-clock) operation: steady-clock timers, timing statistics, the run's gc policy.

What the ROS 2 real-time guidance allows from Python, and what the nodes do in ``free_running``:

- timers on the steady clock (``ClockType.STEADY_TIME``: a system-time step never moves a tick);
- the executor spun by a dedicated thread (the main thread only waits for signals);
- the garbage collector frozen (everything allocated at start moves to the permanent generation)
  and disabled while the loop runs, so no collection pause lands in a sample; collected again at
  exit. The loop's per-sample objects are freed by reference counting;
- the hot path reuses its messages (nodes/common.py ``JointStateWriter``).

Not possible from Python: allocation-free callbacks (every float is an object), a GIL-free hot
path, or memory locking of the interpreter's heap; the timings measured in bench/bench_ros_loop.py
show what remains (docs/topics.md, "Real time").
"""

from __future__ import annotations

import gc
from collections.abc import Callable
from contextlib import contextmanager

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

__all__ = ["steady_timer", "FreeRunStats", "realtime_process"]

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


@contextmanager
def realtime_process(enabled: bool):
    """While the loop runs: gc frozen and disabled (``enabled``); restored and collected afterwards."""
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
