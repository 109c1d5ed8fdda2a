"""The composed loop's hot-path helpers without DDS: profile values by blocks of samples
(nodes/sample_block.py) equal the offline simulator's evaluation on its whole time array, bit for bit."""

import numpy as np
import pytest

from lpv_reduction_ros.core.lft import Parameter
from lpv_reduction_ros.core.scheduling import ProfileSpec, profile_from_spec, sample_time_ns, sample_times, scheduling_from_spec
from lpv_reduction_ros.nodes.sample_block import SampleBlocks

SPECS = [ProfileSpec(kind="sine", offset=0.1, amplitude=0.8, period=0.37, phase=0.3),
         ProfileSpec(kind="random", lo=-0.9, hi=0.9, rate_limit=3.0, knot_interval=0.013, seed=4),
         ProfileSpec(kind="steps", initial=0.0, times=(0.05, 0.1), levels=(1.0, -0.5)),
         ProfileSpec(kind="ramps", times=(0.0, 0.2, 0.5), levels=(-0.5, 0.7, 0.1))]


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.kind)
def test_blocks_equal_the_offline_array_evaluation_in_any_order(spec):
    ts = 0.003
    n = 700
    params = (Parameter("a", -1.0, 1.0), Parameter("b", -1.0, 1.0))
    rho = scheduling_from_spec(params, spec)
    ref = profile_from_spec(spec)
    offline_rho = scheduling_from_spec(params, spec)(sample_times(ts, n))
    offline_ref = profile_from_spec(spec)(sample_times(ts, n))
    blocks_rho = SampleBlocks(rho, sample_time_ns(ts), block=64)
    blocks_ref = SampleBlocks(ref, sample_time_ns(ts), block=64)
    # forward, a repeat of an earlier sample (a re-sent request), jumps beyond the block, then forward again
    order = list(range(0, 150)) + [3, 4, 5] + list(range(400, 470)) + list(range(150, 700))
    for k in order:
        assert blocks_rho(k).tobytes() == offline_rho[k].tobytes(), k
        assert blocks_ref(k).tobytes() == offline_ref[k:k + 1].tobytes(), k


def test_block_rows_are_float64_vectors_of_the_profile_width():
    params = (Parameter("a", -1.0, 1.0), Parameter("b", -2.0, 2.0), Parameter("c", 0.0, 1.0))
    rho = scheduling_from_spec(params, ProfileSpec(kind="constant", value=0.5))
    row = SampleBlocks(rho, 1_000_000)(10)
    assert row.dtype == np.float64 and row.shape == (3,) and row.tolist() == [0.5, 0.5, 0.5]
    with pytest.raises(ValueError):
        SampleBlocks(rho, 1_000_000, block=0)


def test_ticker_keeps_its_phase_and_skips_overrun_periods():
    from lpv_reduction_ros.nodes.realtime import Ticker

    calls = []
    t = Ticker(0.001, lambda: calls.append(1))
    t.start(10.0)
    assert t.due == pytest.approx(10.001)
    t.fire(10.0012)  # on time: the next tick one period later
    assert t.due == pytest.approx(10.002) and len(calls) == 1
    t.fire(10.0055)  # 3.5 periods late: run once, the overrun ticks 10.003 .. 10.005 are skipped
    assert t.due == pytest.approx(10.006) and len(calls) == 2
    with pytest.raises(ValueError):
        Ticker(0.0, lambda: None)


def _apply_in_child(settings, *, unprivileged: bool) -> tuple[list[str], str, str]:
    """apply_realtime in a forked child (optionally as user nobody): its notes, and the policy during and after."""
    import json
    import os

    from lpv_reduction_ros.nodes.realtime import apply_realtime

    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child
        try:
            os.close(r)
            if unprivileged:
                import resource

                resource.setrlimit(resource.RLIMIT_MEMLOCK, (0, 0))  # whatever the limits of the test's user
                resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
                os.setgid(65534)
                os.setuid(65534)
            notes, restore = apply_realtime(settings)
            during = os.sched_getscheduler(0)
            restore()
            out = json.dumps([notes, during == os.SCHED_FIFO, os.sched_getscheduler(0) == os.SCHED_OTHER])
            os.write(w, out.encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r) as f:
        data = f.read()
    os.waitpid(pid, 0)
    return tuple(__import__("json").loads(data))


def test_realtime_measures_applied_or_refused_with_the_reason():
    import os

    from lpv_reduction_ros.nodes.realtime import RealtimeSettings

    settings = RealtimeSettings(priority=5, lock_memory=True, cpus=(0,))
    if os.geteuid() == 0:
        notes, fifo, restored = _apply_in_child(settings, unprivileged=False)
        assert any(n.startswith("SCHED_FIFO priority 5 on") for n in notes), notes
        assert "memory locked (mlockall)" in notes and any(n.startswith("CPU affinity [0] on") for n in notes)
        assert fifo and restored
        notes, fifo, _ = _apply_in_child(settings, unprivileged=True)  # without the capabilities: named, not fatal
    else:
        notes, fifo, _ = _apply_in_child(settings, unprivileged=False)
    assert not fifo
    assert any("SCHED_FIFO priority 5 not permitted (PermissionError" in n for n in notes), notes
    assert any(n.startswith("memory not locked: mlockall failed") for n in notes), notes
    assert RealtimeSettings().any is False


def test_in_process_snapshots_carry_the_published_fields():
    """LocalJointState / LocalClock read the generated messages' slots: the same values as the properties."""
    from rosgraph_msgs.msg import Clock

    from lpv_reduction_ros.nodes.common import JointStateWriter
    from lpv_reduction_ros.nodes.local_bus import LocalClock, LocalJointState

    msg = JointStateWriter(["m_1", "m_2"], frame_id="run/ctrl")(3_010_000_000, position=np.array([1.5, -2.0]),
                                                                 velocity=np.array([0.25, 0.0]))
    snap = LocalJointState(msg)
    assert (snap.header.stamp.sec, snap.header.stamp.nanosec, snap.header.frame_id) == (3, 10_000_000, "run/ctrl")
    assert snap.name == ["m_1", "m_2"] and list(snap.position) == [1.5, -2.0] and list(snap.velocity) == [0.25, 0.0]
    assert len(snap.effort) == 0
    clock = Clock()
    clock.clock.sec, clock.clock.nanosec = 7, 5
    assert (LocalClock(clock).clock.sec, LocalClock(clock).clock.nanosec) == (7, 5)
