"""Crash-safe recording (issue 13, defect 8): kill -9 of a live recorder and a full disk.

Before issue 13 a recorder killed after ~25 s left a 0-byte .mcap, after 60 s a file that neither
read_bag nor lpv-compare-bags opened, and on a full disk it reported thousands of messages while
the file held only its header.
"""

from __future__ import annotations

import contextlib
import re
import signal
import subprocess
import time
import uuid
import warnings

import pytest

from lpv_reduction_ros import ros_processes as rosproc
from lpv_reduction_ros.core.bags import read_bag
from lpv_reduction_ros.core.loop_runs import load_loop_run
from test_recorder import LOOP, Publisher, check_loop_messages, sample, start_recorder, wait_received

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]


@pytest.fixture
def publisher(ros_domain_id):
    pub = Publisher(ros_domain_id)
    try:
        yield pub
    finally:
        pub.close()


def _wait_on_disk(rec, total: int, timeout: float = 20.0) -> None:
    """Wait until the recorder's status says ``total`` messages are on disk (flushed).

    A recorder whose status has no ``on_disk`` (before issue 13) gets the same time; the file's
    content then decides the test.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if re.search(rf"on_disk={total} ", rec.output()):
            return
        time.sleep(0.05)


def _read_partial(bag):
    """read_bag of a bag that was never closed: returns (contents, the warnings it gave)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        contents = read_bag(bag)
    return contents, [str(w.message) for w in caught]


def _messages(contents) -> dict:
    """{topic: [(stamp_ns, values), ...]} of a read bag, for check_loop_messages-like checks."""
    return {t: s for t, s in contents.joint_states.items()}


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_kill_9_keeps_everything_flushed(tmp_path, publisher, start_node, repo_root, storage):
    bag = tmp_path / "killed"
    rec = start_recorder(start_node, repo_root, bag, "-p", f"storage:={storage}", "-p", "flush_period:=0.5")
    rosproc.wait_for_output(rec, "recording", timeout=30)
    publisher.wait_for_subscriber(LOOP)
    n = 300
    for k in range(n):
        publisher.publish_sample(k, sample(k))
    wait_received(rec, 4 * n)
    # Every flush period the pending chunk reaches the disk: wait until the status says so.
    _wait_on_disk(rec, 4 * n)
    for k in range(n, n + 50):  # these may or may not be flushed when the kill comes
        publisher.publish_sample(k, sample(k))
    rec.send_signal(signal.SIGKILL)
    rec.wait(timeout=10)
    assert not (bag / "metadata.yaml").exists()
    contents, caught = _read_partial(bag)
    assert any("partial bag" in w and "metadata.yaml is missing" in w for w in caught), caught
    got = contents.info.message_counts
    for topic in LOOP:
        assert n <= got[topic] <= n + 50, (topic, got)
        series = contents.joint_states[topic]
        assert list(series.stamps_ns[:n]) == [k * 10_000_000 for k in range(n)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert len(load_loop_run(bag).t) >= n
    # lpv-compare-bags compares the partial bag with itself (one warning line per bag, exit 0)
    out = tmp_path / "cmp"
    proc = subprocess.run([*rosproc.module_command("lpv_reduction_ros.tools.compare_bags"), str(bag), str(bag),
                           "--labels", "a", "b", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("warning: ") == 2 and "partial bag" in proc.stderr
    assert (out / "metrics.json").is_file()


@contextlib.contextmanager
def mount_small_disk(tmp_path, size: str = "1m"):
    """A small tmpfs (root only); the test is skipped, with the reason, when mounting is refused."""
    mount_point = tmp_path / f"disk-{uuid.uuid4().hex[:6]}"
    mount_point.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mount_point)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs to fill ({proc.stderr.strip() or proc.returncode}): "
                    "the full-disk test needs root and mount permission")
    try:
        yield mount_point
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], capture_output=True)


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB tmpfs (see mount_small_disk)."""
    with mount_small_disk(tmp_path) as mount_point:
        yield mount_point


def test_full_disk_reports_what_the_file_really_holds(small_disk, publisher, start_node, repo_root):
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    bag = small_disk / "bag"
    rec = start_recorder(start_node, repo_root, bag, "-p", "flush_period:=0.2",
                         "-p", "topics:=['/lpv/measurement', '/lpv/control', '/lpv/reference', '/lpv/scheduling', "
                         "'/fill:std_msgs/msg/String']")
    rosproc.wait_for_output(rec, "recording", timeout=30)
    fill = publisher.node.create_publisher(publisher.String, "/fill", QoSProfile(
        depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    publisher.wait_for_subscriber(LOOP)
    deadline = time.monotonic() + 20
    while fill.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.02)
    n = 200
    for k in range(n):
        publisher.publish_sample(k, sample(k))
    _wait_on_disk(rec, 4 * n)
    blob = publisher.String()
    blob.data = "x" * 60_000
    for _ in range(40):  # 2.4 MB into a 1 MiB disk
        fill.publish(blob)
        time.sleep(0.02)
    rosproc.wait_for_output(rec, "no further messages are written", timeout=30)
    assert rec.stop() == 1  # a write error: exit 1 after SIGINT
    log = rec.output()
    assert "Traceback" not in log
    line = next(ln for ln in log.splitlines() if "after an error" in ln)
    reported = int(re.search(r"holds (?:the )?(\d+) messages", line).group(1))
    contents, caught = _read_partial(bag)
    assert any("partial bag" in w for w in caught), caught
    held = sum(contents.info.message_counts.values())
    assert held == reported, (held, reported, line)
    assert "not closed after an error" in line and "flushed before it" in line, line
    assert held >= 4 * n  # the loop messages flushed before the disk filled are all there
    check_loop_messages({t: [_Msg(s, i) for i in range(len(s))] for t, s in _messages(contents).items()}, n)


class _Msg:
    """Adapter: one sample of a JointStateSeries with the attributes check_loop_messages reads."""

    def __init__(self, series, i):
        ns = int(series.stamps_ns[i])

        class Stamp:
            sec, nanosec = divmod(ns, 1_000_000_000)

        class Header:
            stamp = Stamp

        self.header = Header
        self.name = list(series.names)
        self.position = list(series.position[i]) if series.position.shape[1] else []
        self.effort = list(series.effort[i]) if series.effort.shape[1] else []
