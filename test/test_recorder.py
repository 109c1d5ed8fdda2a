"""The recorder node over real DDS: what it records is exactly what was published.

The recorder runs as a child process (``python -m lpv_reduction_ros.nodes.recorder_node``); the
test publishes synthetic JointState and String messages from an in-process rclpy node with its own
context on the test's private ROS_DOMAIN_ID. Bags are read back with rosbags and, independently,
with the ``mcap`` library and its ROS 2 decoder.
"""

from __future__ import annotations

import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from lpv_reduction_ros import ros_processes as rosproc
from lpv_reduction_ros.core.bags import read_bag
from lpv_reduction_ros.core.loop_runs import load_loop_run

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]

MODULE = "lpv_reduction_ros.nodes.recorder_node"
TS_NS = 10_000_000  # 10 ms samples
# A KEEP_LAST publisher overwrites samples the recorder has not acknowledged yet once its depth is
# exceeded; with depth 10 and 4 topics at 1 kHz on a loaded 2-core machine, 144 of 1001 messages
# were lost in one of three runs, with 1000 none. The recorder cannot recover what the publisher
# dropped, so the test publishes with the deep history that recorded runs need.
PUB_DEPTH = 1000
LOOP = ("/lpv/reference", "/lpv/scheduling", "/lpv/measurement", "/lpv/control")


class Publisher:
    """An in-process rclpy node on its own context, publishing the loop topics."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        self.rclpy = rclpy
        self.JointState, self.String = JointState, String
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("test_publisher", context=self.context)
        loop_qos = QoSProfile(depth=PUB_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pubs = {t: self.node.create_publisher(JointState, t, loop_qos) for t in LOOP}
        self.doc_pub = self.node.create_publisher(String, "/lpv/controller", latched)

    def wait_for_subscriber(self, topics, timeout=15.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(self.pubs[t].get_subscription_count() > 0 for t in topics):
                return
            time.sleep(0.02)
        raise AssertionError(f"the recorder did not subscribe to {topics} within {timeout} s")

    def joint_state(self, k, names, *, position=(), effort=()):
        msg = self.JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * TS_NS, 1_000_000_000)
        msg.name = list(names)
        msg.position = [float(v) for v in position]
        msg.effort = [float(v) for v in effort]
        return msg

    def publish_sample(self, k, sample):
        self.pubs["/lpv/reference"].publish(self.joint_state(k, ["r"], position=[sample["r"]]))
        self.pubs["/lpv/scheduling"].publish(self.joint_state(k, ["rho_1", "rho_2"], position=sample["rho"]))
        self.pubs["/lpv/measurement"].publish(self.joint_state(k, ["y"], position=[sample["y"]]))
        self.pubs["/lpv/control"].publish(self.joint_state(k, ["F_u"], effort=[sample["u"]]))

    def close(self):
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def sample(k):
    """Values of sample k: irrational-looking doubles, so that any corruption or swap shows."""
    t = k * TS_NS / 1e9
    return {"r": 1.0 if t >= 0.3 else 0.0, "y": np.sin(1.7 * t) + 1e-3 * k, "u": np.cos(2.3 * t) - 0.5,
            "rho": [0.5 + 0.25 * np.sin(t), -0.125 * k]}


@pytest.fixture
def publisher(ros_domain_id):
    pub = Publisher(ros_domain_id)
    try:
        yield pub
    finally:
        pub.close()


def start_recorder(start_node, repo_root, output, *extra):
    return start_node(rosproc.module_command(MODULE, "--ros-args", "-p", f"output:={output}",
                                             "-p", "status_period:=0.1", *extra), cwd=repo_root)


def wait_received(proc, total, timeout=20.0):
    rosproc.wait_for_output(proc, rf"status: received={total} ", timeout=timeout, regex=True)


def rosbags_messages(bag):
    """{topic: [decoded message, ...]} in bag order, read with rosbags' AnyReader."""
    from rosbags.highlevel import AnyReader

    out = {}
    with AnyReader([Path(bag)]) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return out


def mcap_messages(mcap_file):
    """{topic: [decoded message, ...]} read with the mcap library and mcap_ros2's decoder."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = {}
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, _, decoded in reader.iter_decoded_messages():
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            out.setdefault(channel.topic, []).append(decoded)
    return out


def check_loop_messages(messages, n):
    """The four loop topics hold exactly samples 0..n-1, in order, with the published values."""
    for topic in LOOP:
        assert len(messages[topic]) == n, topic
        stamps = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in messages[topic]]
        assert stamps == [k * TS_NS for k in range(n)], topic
    for k in range(n):
        s = sample(k)
        assert list(messages["/lpv/reference"][k].position) == [s["r"]]
        assert list(messages["/lpv/scheduling"][k].name) == ["rho_1", "rho_2"]
        assert list(messages["/lpv/scheduling"][k].position) == s["rho"]
        assert list(messages["/lpv/measurement"][k].name) == ["y"]
        assert list(messages["/lpv/measurement"][k].position) == [s["y"]]
        assert list(messages["/lpv/control"][k].effort) == [s["u"]]
        assert len(messages["/lpv/control"][k].position) == 0


def test_recorded_bag_equals_published_messages(tmp_path, publisher, start_node, repo_root):
    # The latched document is published before the recorder exists: TRANSIENT_LOCAL must bring it.
    doc = '{"format": "lpv-lft-system", "kind": "controller", "pi": 3.141592653589793}'
    publisher.doc_pub.publish(publisher.String(data=doc))
    bag = tmp_path / "run1"
    rec = start_recorder(start_node, repo_root, bag)
    publisher.wait_for_subscriber(LOOP)
    n = 250
    for k in range(n):
        publisher.publish_sample(k, sample(k))
        if k % 50 == 0:
            time.sleep(0.002)  # mostly a burst: the recorder's deep queue has to absorb it
    wait_received(rec, 4 * n + 1)
    assert rec.stop() == 0
    log = rec.output()
    assert f"closed: {4 * n + 1} messages" in log
    assert "Traceback" not in log

    via_rosbags = rosbags_messages(bag)
    check_loop_messages(via_rosbags, n)
    assert [m.data for m in via_rosbags["/lpv/controller"]] == [doc]

    via_mcap = mcap_messages(bag / "run1.mcap")
    check_loop_messages(via_mcap, n)
    assert [m.data for m in via_mcap["/lpv/controller"]] == [doc]

    # metadata.yaml: counts, and the type hashes rclpy reports on the wire.
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["version"] == 9
    by_topic = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    for topic in LOOP:
        assert by_topic[topic]["message_count"] == n
        wire = publisher.node.get_publishers_info_by_topic(topic)[0].topic_type_hash
        assert by_topic[topic]["topic_metadata"]["type_description_hash"] == str(wire)
    assert by_topic["/lpv/controller"]["message_count"] == 1
    assert "transient_local" in str(by_topic["/lpv/controller"]["topic_metadata"]["offered_qos_profiles"])
    # Topics in the default list that nobody published are present with zero messages.
    assert by_topic["/lpv/state"]["message_count"] == 0

    # And the project's own reader gives the same arrays.
    run = load_loop_run(bag)
    np.testing.assert_array_equal(run.y, [sample(k)["y"] for k in range(n)])
    np.testing.assert_array_equal(run.u, [sample(k)["u"] for k in range(n)])
    np.testing.assert_array_equal(run.rho, [sample(k)["rho"] for k in range(n)])
    assert read_bag(bag).strings["/lpv/controller"] == (doc,)


def test_sigint_mid_run_leaves_a_readable_prefix(tmp_path, publisher, start_node, repo_root):
    bag = tmp_path / "cut"
    rec = start_recorder(start_node, repo_root, bag, "-p", "topics:=['/lpv/measurement']")
    publisher.wait_for_subscriber(["/lpv/measurement"])
    n_total = 4000
    stop = threading.Event()

    def run():
        for k in range(n_total):
            if stop.is_set():
                return
            publisher.pubs["/lpv/measurement"].publish(publisher.joint_state(k, ["y"], position=[sample(k)["y"]]))
            time.sleep(0.0005)

    thread = threading.Thread(target=run)
    thread.start()
    try:
        rosproc.wait_for_output(rec, r"status: received=[1-9][0-9]{2,} ", timeout=20, regex=True)
        rec.send_signal(signal.SIGINT)  # while messages are still arriving
        assert rec.wait(timeout=20) == 0
    finally:
        stop.set()
        thread.join()
    log = rec.output()
    m = re.search(r"closed: (\d+) messages", log)
    assert m, log
    n = int(m.group(1))
    assert 100 <= n < n_total
    msgs = rosbags_messages(bag)["/lpv/measurement"]
    assert len(msgs) == n
    # A prefix: samples 0..n-1, none missing, none reordered, values intact.
    assert [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in msgs] == \
        [k * TS_NS for k in range(n)]
    assert [m.position[0] for m in msgs] == [sample(k)["y"] for k in range(n)]
    assert len(mcap_messages(bag / "cut.mcap")["/lpv/measurement"]) == n


def test_sigterm_sqlite3(tmp_path, publisher, start_node, repo_root):
    bag = tmp_path / "sq"
    rec = start_recorder(start_node, repo_root, bag, "-p", "storage:=sqlite3")
    publisher.wait_for_subscriber(LOOP)
    n = 60
    for k in range(n):
        publisher.publish_sample(k, sample(k))
    wait_received(rec, 4 * n)
    rec.send_signal(signal.SIGTERM)
    assert rec.wait(timeout=20) == 0
    assert (bag / "sq.db3").is_file()
    check_loop_messages(rosbags_messages(bag), n)
    assert read_bag(bag).info.storage == "sqlite3"


@pytest.mark.parametrize("extra,message", [
    ((), "exists already; the recorder never overwrites"),
    (("-p", "storage:=rosbag1"), "storage: must be one of"),
    (("-p", "topics:=['/not/a/loop/topic']"), "is not a loop topic"),
    (("-p", "topics:=['/x:no_such_pkg/msg/Foo']"), "message package 'no_such_pkg' is not allowed"),
    # issue 13, defect 13: the type named a module to import ("this" printed the Zen of Python)
    (("-p", "topics:=['/x:this/msg/Zen']"), "message package 'this' is not allowed"),
    (("-p", "topics:=['/x:std_msgs/msg/NoSuchType']"), "is not a ROS 2 Jazzy message type"),
    (("-p", "queue_depth:=10"), "queue_depth"),
])
def test_bad_configuration_exits_with_one_clear_line(tmp_path, ros_env, repo_root, extra, message):
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "keep.txt").write_text("precious")
    output = existing if not extra else tmp_path / "new"
    proc = rosproc.start_node(rosproc.module_command(MODULE, "--ros-args", "-p", f"output:={output}", *extra),
                              ros_env, cwd=repo_root)
    assert proc.wait(timeout=30) == 2
    proc.stop()
    text = proc.output()
    assert message in text, text
    assert "Traceback" not in text and "Beautiful is better than ugly" not in text
    assert (existing / "keep.txt").read_text() == "precious"
    assert not (tmp_path / "new").exists()
