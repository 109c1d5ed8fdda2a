"""Profile values per sample, evaluated a block of samples at a time (the scheduling node's hot path).

The scheduling node publishes ``rho(t_k)`` and ``r(t_k)`` one sample at a time. Evaluating a
profile (core/scheduling.py) on a one-element array costs 9-26 us of numpy call overhead per
profile, a fifth of a composed lockstep step (bench/results/ros_loop_perf.md); evaluated on a
block of :data:`BLOCK` consecutive samples it costs about the same once per block. The times are
those of :func:`~lpv_reduction_ros.core.scheduling.sample_times`, ``t_k = (k * Ts_ns) / 1e9``, and
the profiles are functions of ``t`` evaluated element by element, so every value is the one the
offline simulator computes on its whole time array (bit for bit; test/test_nodes_composed.py,
test/test_nodes_loop.py).
"""

from __future__ import annotations

import numpy as np

__all__ = ["BLOCK", "SampleBlocks"]

#: Samples evaluated at once (a repeated or out-of-block sample starts a new block at it).
BLOCK = 256


class SampleBlocks:
    """``profile`` at sample ``k`` (time ``t_k = (k * ts_ns) / 1e9``), from blocks of samples.

    Parameters
    ----------
    profile : callable
        A profile of core/scheduling.py: times (1-D array) -> values, 1-D (scalar profile) or
        2-D ``(n, width)`` (scheduling profile).
    ts_ns : int
        Sample time in nanoseconds.
    block : int
        Samples per evaluation.
    """

    def __init__(self, profile, ts_ns: int, *, block: int = BLOCK) -> None:
        if int(block) < 1 or int(ts_ns) < 1:
            raise ValueError(f"SampleBlocks: need block >= 1 and ts_ns >= 1, got {block}, {ts_ns}")
        self.profile = profile
        self.ts_ns = int(ts_ns)
        self.block = int(block)
        self.k0 = 0
        self.values = np.zeros((0, 0))

    def _fill(self, k: int) -> None:
        t = (np.arange(k, k + self.block, dtype=np.int64) * self.ts_ns) / 1e9
        values = np.asarray(self.profile(t), dtype=np.float64)
        self.values = values.reshape(self.block, -1)
        self.k0 = k

    def __call__(self, k: int) -> np.ndarray:
        """The values at sample ``k`` (a 1-D float64 row; do not modify it)."""
        i = k - self.k0
        if i < 0 or i >= self.values.shape[0]:
            self._fill(k)
            i = 0
        return self.values[i]
