"""The lockstep per-sample path between processes (nodes/hot_path.py), without DDS: the writer's bytes are the
encoder's for the same message, and the fused reader accepts, rejects and counts exactly what the checked path
(wire.decode_joint_state + common.read_loop_sample) does, on every single-byte change of a loop message."""

import array
import struct

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from lpv_reduction_ros.nodes.common import LockstepBuffer, read_loop_sample
from lpv_reduction_ros.nodes.hot_path import SampleReader, SampleWriter
from lpv_reduction_ros.nodes.wire import JointStateEncoder, WireError, decode_joint_state

TS_NS = 10_000_000


class _Logger:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def warning(self, text: str, **_kw) -> None:
        self.lines.append(text)


class _Node:
    """What the reader and read_loop_sample use of a node: its counts and a logger."""

    def __init__(self) -> None:
        self.counts = {"malformed": 0}
        self.logger = _Logger()

    def get_logger(self) -> _Logger:
        return self.logger


def _message(frame_id: str, names: list[str], k: int, **fields) -> JointState:
    msg = JointState()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * TS_NS, 1_000_000_000)
    msg.name = names
    for field, values in fields.items():
        setattr(msg, field, array.array("d", values))
    return msg


def _checked(data, field: str, names: list[str]):
    """What the checked path makes of ``data``: (k, value bytes, frame_id), or the malformed count it adds."""
    node = _Node()
    try:
        msg = decode_joint_state(data)
    except WireError:
        return "undecodable"
    got = read_loop_sample(node, msg, field, names, "measurement", TS_NS)
    return "rejected" if got is None else (got[0], got[1].tobytes(), msg.header.frame_id)


def _reader(field: str, names: list[str]):
    node, got = _Node(), []
    reader = SampleReader(node, "/t", field, names, "measurement", TS_NS, lambda k, v, f: got.append((k, v.tobytes(), f)))
    return node, reader, got


@pytest.mark.parametrize("frame_id,names,fields", [
    ("run01/inst02", ["F_u"], ("effort",)), ("abc", ["y"], ("position",)), ("", ["y_1", "y_2"], ("position",)),
    ("run", ["m_1", "m_2", "m_3"], ("position", "velocity")), ("scheduling/0123", ["k_s", "c_s"], ("position",))])
def test_writer_bytes_are_the_encoders(frame_id, names, fields):
    writer, encode = SampleWriter(names, fields, frame_id=frame_id), JointStateEncoder()
    for k in (0, 1, 12345, 10 ** 9):
        values = [np.linspace(-1.0, 2.0 + k, len(names)) for _ in fields]
        want = encode(_message(frame_id, names, k, **{f: v.tolist() for f, v in zip(fields, values)}))
        assert writer(k * TS_NS, *values) == want
    writer.set_frame_id(frame_id + "/x")
    assert writer(TS_NS, *values) == encode(_message(frame_id + "/x", names, 1, **{f: v.tolist() for f, v in zip(fields, values)}))
    longer = [np.arange(len(names) + 2, dtype=float) for _ in fields]  # another length: a new layout, as the encoder
    assert writer(TS_NS, *longer) == encode(_message(frame_id + "/x", names, 1, **{f: v.tolist() for f, v in zip(fields, longer)}))


@pytest.mark.parametrize("field,names,frame_id", [("position", ["y"], "0123456789ab"), ("effort", ["F_u"], "run/instance"),
                                                  ("position", ["r_a", "r_b"], "scheduling/x")])
def test_reader_accepts_rejects_and_counts_what_the_checked_path_does(field, names, frame_id):
    node, reader, got = _reader(field, names)
    good = [JointStateEncoder()(_message(frame_id, names, k, **{field: [0.25 * k - i for i in range(len(names))]}))
            for k in range(3)]
    for data in good:  # the first one teaches the layout, the next ones take the fast path
        reader(data)
        assert got.pop() == _checked(data, field, names)
    assert reader._length == len(good[0])
    assert got == [] and node.counts["malformed"] == 0
    # every single-byte change (stamp, frame_id, names, counts, padding, values): the same outcome and count
    malformed = 0
    for i in range(len(good[2])):
        for flip in (0x01, 0x80, 0xFF):
            data = good[2][:i] + bytes([good[2][i] ^ flip]) + good[2][i + 1:]
            want = _checked(data, field, names)
            reader(data)
            if isinstance(want, tuple):
                assert got.pop() == want, (i, flip)
            else:
                malformed += 1
                assert not got and node.counts["malformed"] == malformed, (i, flip, want)
            reader(good[1])  # the loop's layout again (an accepted changed byte may have become the remembered one)
            assert got.pop() == _checked(good[1], field, names)
    # NaN and infinite values, an off-grid stamp, rclpy's own bytes (padding garbage), a memoryview, other fields set
    nan = JointStateEncoder()(_message(frame_id, names, 5, **{field: [np.nan] * len(names)}))
    inf = JointStateEncoder()(_message(frame_id, names, 5, **{field: [np.inf] * len(names)}))
    off = good[1][:4] + struct.pack("<iI", 0, TS_NS + 1) + good[1][12:]
    for data in (nan, inf, off):
        reader(data)
        malformed += 1
        assert not got and node.counts["malformed"] == malformed
    other = "velocity" if field != "velocity" else "effort"
    for data in (bytes(serialize_message(_message(frame_id, names, 7, **{field: [1.5] * len(names)}))),
                 memoryview(good[2]),
                 JointStateEncoder()(_message(frame_id, names, 7, **{field: [1.5] * len(names), other: [2.0]}))):
        reader(data)
        assert got.pop() == _checked(data, field, names)
    assert node.logger.lines and all(line.startswith("ignoring") for line in node.logger.lines)


def test_fast_path_values_are_read_only_views_with_the_frame_id_object_of_the_layout():
    node, got = _Node(), []
    reader = SampleReader(node, "/t", "position", ["y"], "measurement", TS_NS, lambda k, v, f: got.append((k, v, f)))
    encode = JointStateEncoder()
    for k in range(3):
        reader(encode(_message("run", ["y"], k, position=[0.5 * k])))
    (_, _, f0), (k1, v1, f1), (k2, v2, f2) = got
    assert (k1, k2) == (1, 2) and v2.tolist() == [1.0] and v2.dtype == np.float64 and not v2.flags.writeable
    assert f1 is f2 and f0 is f1  # the checked path's string becomes the layout's


def test_lockstep_buffer_drop_before_removes_exactly_the_earlier_samples():
    buf = LockstepBuffer(capacity=8)
    for k in (3, 4, 5, 9):
        buf.put(k, k)
    buf.drop_before(5)
    assert sorted(buf) == [5, 9]
    for k in range(6, 9):
        buf.put(k, k)
        buf.drop_before(k)
        assert min(buf) == k
    buf.put(2, 2)  # an earlier sample again (a new plant run)
    buf.drop_before(1000)
    assert not buf
    buf.put(1, 1)
    buf.put(2000, 2000)
    buf.drop_before(2000)
    assert sorted(buf) == [2000]


def test_snapshot_reader_checks_what_read_loop_sample_checks():
    """In a composed process: the names list of a checked snapshot is not compared again, everything else is."""
    from lpv_reduction_ros.nodes.hot_path import _SnapshotReader
    from lpv_reduction_ros.nodes.local_bus import LocalJointState

    names = ["y_1", "y_2"]
    node, got = _Node(), []
    reader = _SnapshotReader(node, "position", names, "measurement", TS_NS, lambda k, v, f: got.append((k, v.tolist(), f)))
    own = list(names)  # the publisher's list: one object, snapshot after snapshot

    def snap(k, values, name_list=own, off_grid_ns=0):
        s = LocalJointState(_message("run", name_list, k, position=values))
        s.name = name_list
        s.header.stamp.nanosec += off_grid_ns
        return s

    cases = [(snap(1, [0.5, 1.5]), (1, [0.5, 1.5], "run")), (snap(2, [0.25, -1.0]), (2, [0.25, -1.0], "run")),
             (snap(3, [np.nan, 1.0]), None), (snap(3, [1.0]), None), (snap(3, [1.0, np.inf]), None),
             (snap(3, [1.0, 2.0], off_grid_ns=1), None), (snap(3, [1.0, 2.0], ["a", "b"]), None),
             (snap(3, [1.0, 2.0]), (3, [1.0, 2.0], "run"))]
    for i, (msg, want) in enumerate(cases):
        before = node.counts["malformed"]
        reader(msg)
        reference = read_loop_sample(_Node(), msg, "position", names, "measurement", TS_NS)
        if want is None:
            assert reference is None and not got and node.counts["malformed"] == before + 1, i
        else:
            assert got.pop() == want and reference[0] == want[0] and reference[1].tolist() == want[1], i
    assert reader._names_ok is own
