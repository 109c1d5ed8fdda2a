"""The loop messages' CDR bytes between processes (nodes/wire.py), without DDS: the encoder writes exactly the
bytes an independent serialiser (rosbags) writes, rclpy decodes them back to the message, and the decoder
rejects every malformed input with WireError before allocating anything."""

import array
import struct

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from lpv_reduction_ros.nodes.wire import (MAX_WIRE_BYTES, JointStateDecoder, JointStateEncoder, WireError, decode_clock, decode_joint_state,
                                          encode_clock)

STORE = get_typestore(Stores.ROS2_JAZZY)


def _message(n: int, frame_id: str, nv: int, ne: int) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 7, 10_000_000
    msg.header.frame_id = frame_id
    msg.name = ["x" * (i + 1) for i in range(n)]
    msg.position = array.array("d", [0.1 * i - 1.0 for i in range(n)])
    msg.velocity = array.array("d", [1.5 + i for i in range(nv)])
    msg.effort = array.array("d", [-2.5e-300] * ne)
    return msg


def _rosbags(msg: JointState):
    t = STORE.types
    return t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=msg.header.stamp.sec,
                                                                               nanosec=msg.header.stamp.nanosec),
                                        frame_id=msg.header.frame_id),
        name=list(msg.name), position=np.array(msg.position, dtype=np.float64),
        velocity=np.array(msg.velocity, dtype=np.float64), effort=np.array(msg.effort, dtype=np.float64))


def test_joint_state_bytes_are_the_cdr_of_the_message_and_decode_back():
    encode = JointStateEncoder()  # one encoder through changing layouts (its template is rebuilt per layout)
    for n in range(4):
        for frame_id in ("", "a", "abc", "run/abcdef012345", "\u00e4\u00f6"):
            for nv in (0, 1, 3):
                for ne in (0, 2):
                    msg = _message(n, frame_id, nv, ne)
                    data = encode(msg)
                    # rosbags writes zero padding, as the encoder does (rclpy's buffers carry garbage there)
                    assert data == bytes(STORE.serialize_cdr(_rosbags(msg), "sensor_msgs/msg/JointState"))
                    assert deserialize_message(data, JointState) == msg
                    out = decode_joint_state(data)
                    assert (out.header.stamp.sec, out.header.stamp.nanosec, out.header.frame_id) == (7, 10_000_000, frame_id)
                    assert out.name == list(msg.name)
                    for field in ("position", "velocity", "effort"):
                        got = getattr(out, field)
                        assert isinstance(got, array.array) and got.typecode == "d"
                        assert got.tobytes() == getattr(msg, field).tobytes()
                    # what rclpy serialises (padding garbage, a few bytes after the end) decodes the same
                    ref = decode_joint_state(bytes(serialize_message(msg)))
                    assert ref.name == out.name and ref.position == out.position and ref.effort == out.effort
    # the same layout again: only stamp and values change
    msg = _message(2, "run", 0, 0)
    first = encode(msg)
    msg.header.stamp.sec = 8
    msg.position = array.array("d", [np.nan, np.inf])  # the wire carries any value; read_loop_sample rejects these
    second = decode_joint_state(encode(msg))
    assert len(first) == len(encode(msg)) and second.header.stamp.sec == 8
    assert np.isnan(second.position[0]) and second.position[1] == np.inf


def test_big_endian_cdr_decodes_too():
    msg = _message(2, "run", 1, 0)
    be = (b"\x00\x00\x00\x00" + struct.pack(">iI", 7, 10_000_000) + struct.pack(">I", 4) + b"run\x00"
          + struct.pack(">I", 2) + struct.pack(">I", 2) + b"x\x00\x00\x00" + struct.pack(">I", 3) + b"xx\x00"
          + b"\x00" + struct.pack(">I", 2) + struct.pack(">2d", *msg.position)
          + struct.pack(">I", 1) + b"\x00" * 4 + struct.pack(">d", 1.5) + struct.pack(">I", 0))
    out = decode_joint_state(be)
    assert out.name == ["x", "xx"] and out.position.tolist() == list(msg.position) and out.velocity.tolist() == [1.5]


def test_clock_bytes():
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = 3, 999_999_999
    data = encode_clock(msg)
    assert data == bytes(serialize_message(msg))[:12] and deserialize_message(data, Clock) == msg
    out = decode_clock(data)
    assert (out.clock.sec, out.clock.nanosec) == (3, 999_999_999)
    with pytest.raises(WireError, match="clock"):
        decode_clock(data[:10])


def _hostile() -> list[tuple[bytes, str]]:
    good = JointStateEncoder()(_message(1, "run", 0, 0))
    names_at = 4 + 8 + 8  # the name count: after the stamp and frame_id "run"
    huge_names = good[:names_at] + struct.pack("<I", 0xFFFFFFFF) + good[names_at + 4:]
    pos_at = names_at + 4 + 4 + 4  # position count: after the one name "x"
    huge_values = good[:pos_at] + struct.pack("<I", 1 << 28) + good[pos_at + 4:]
    no_nul = good[:names_at + 8] + b"x\x01\x00\x00" + good[names_at + 12:]
    bad_utf8 = good[:12] + struct.pack("<I", 4) + b"\xff\xfe\xfd\x00" + good[20:]
    return [(b"", "bytes"), (b"\x00\x01\x00", "bytes"), (good[:20], "name"), (good[:-3], "effort"), (good[:-7], "velocity"),
            (b"\x01\x01\x00\x00" + good[4:], "encapsulation"), (b"\x00\x07\x00\x00" + good[4:], "encapsulation"),
            (huge_names, "cannot fit"), (huge_values, "cannot fit"), (no_nul, "NUL"), (bad_utf8, "UTF-8"),
            (good[:12] + struct.pack("<I", 0) + good[16:], "NUL"),
            (b"\x00\x01\x00\x00" + b"\x00" * MAX_WIRE_BYTES, "bytes")]


@pytest.mark.parametrize("data,reason", _hostile(), ids=[f"{i}-{r}" for i, (_, r) in enumerate(_hostile())])
def test_malformed_bytes_raise_wire_error_naming_the_problem(data, reason):
    with pytest.raises(WireError, match=reason):
        decode_joint_state(data)
    with pytest.raises(WireError):
        decode_joint_state(memoryview(data)[:3])
    with pytest.raises(WireError, match="expected bytes"):
        decode_joint_state("not bytes")


def _same(a, b) -> bool:
    return ((a.header.stamp.sec, a.header.stamp.nanosec, a.header.frame_id, a.name) ==
            (b.header.stamp.sec, b.header.stamp.nanosec, b.header.frame_id, b.name)
            and all(getattr(a, f).tobytes() == getattr(b, f).tobytes() for f in ("position", "velocity", "effort")))


def test_decoder_with_a_remembered_layout_equals_the_checked_decoder():
    """The remembered layout's fast path returns decode_joint_state's message; any other byte takes the checked path."""
    encode, decode = JointStateEncoder(), JointStateDecoder()
    for n, frame_id, nv, ne in ((1, "run/abc", 0, 0), (2, "", 2, 0), (3, "r", 3, 2), (1, "run/abc", 0, 0)):
        msg = _message(n, frame_id, nv, ne)
        for k in range(3):  # the first message teaches the layout, the next ones take the fast path
            msg.header.stamp.sec, msg.header.stamp.nanosec = -k, 999_999_999 - k
            msg.position = array.array("d", [np.nan if k == 2 else 0.5 * k - i for i in range(n)])
            data = encode(msg)
            out = decode(data)
            assert _same(out, decode_joint_state(data))
            assert out.name is not decode(data).name  # a list of its own: a callback may keep or change it
        assert decode._length == len(data)
    good = data
    # a changed byte anywhere but the stamp: the same message or the same WireError as the checked decoder
    for i in (i for i in range(len(good)) if not 4 <= i < 12):
        flipped = good[:i] + bytes([good[i] ^ 0x41]) + good[i + 1:]
        try:
            want = decode_joint_state(flipped)
        except WireError as exc:
            with pytest.raises(WireError) as got:
                decode(flipped)
            assert str(got.value) == str(exc)
            continue
        assert _same(decode(flipped), want)
        decode(good)  # the loop's layout again (a flipped name or frame_id byte made its own layout the remembered one)
    # rclpy's own bytes (padding garbage, trailing bytes) decode the same, through the checked path
    msg = _message(2, "run", 1, 0)
    assert _same(decode(bytes(serialize_message(msg))), decode_joint_state(bytes(serialize_message(msg))))
    for data, _ in _hostile():
        with pytest.raises(WireError):
            decode(data)
