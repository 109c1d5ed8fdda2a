"""The loop messages on the wire between processes: their CDR bytes encoded and decoded here, not by rclpy.

Between processes every loop message (``sensor_msgs/JointState``, ``rosgraph_msgs/Clock``) is
published as its serialised CDR bytes (``Publisher.publish(bytes)``) and taken as bytes (a raw
subscription), so rclpy never converts a message between Python and C on the loop's hot path.
Measured here (docs/topics.md, "Loop speed"): that conversion was half of the CPU of a take (43
against 24 us with the checks); publishing costs the same either way; a two-process ping-pong of
JointState bytes needs 0.6-0.7x the CPU per round trip of the same ping-pong of messages.

The bytes are those rmw_fastrtps writes for the message (XCDR1, plain CDR with a 4-byte
encapsulation header; test/test_nodes_wire.py checks them against ``rclpy.serialization``), so every
other process (a recorder, ``ros2 topic echo``, a node of another language) sees the same messages
as before. Received bytes are hostile until decoded: every length is checked against the bytes
that are left before anything is allocated, the strings must be UTF-8, and anything else raises
:class:`WireError`; the nodes count such a message as malformed, log it and drop it. What a decoded
message carries (names, lengths, finite values, the stamp's grid) is then checked by
:func:`.common.read_loop_sample`, exactly as for an in-process snapshot.
"""

from __future__ import annotations

import array
import struct
import sys


__all__ = ["WireError", "Stamp", "Header", "WireJointState", "WireClock", "decode_joint_state", "decode_clock",
           "JointStateDecoder", "JointStateEncoder", "encode_clock", "MAX_WIRE_BYTES", "DECODERS", "ENCODERS"]

#: Largest loop message accepted from the wire [bytes] (a 1000-state plant's state is 16 kB).
MAX_WIRE_BYTES = 1 << 22
_LE_HEADER = b"\x00\x01\x00\x00"  # CDR, little endian, no options
_NATIVE_LE = sys.byteorder == "little"


class WireError(ValueError):
    """Bytes that are not a well-formed CDR message of the expected type (the reason in the text)."""


class Stamp:
    """A decoded stamp (builtin_interfaces/Time: sec, nanosec)."""

    __slots__ = ("sec", "nanosec")

    def __init__(self, sec: int, nanosec: int) -> None:
        self.sec = sec
        self.nanosec = nanosec


class Header:
    """A decoded std_msgs/Header (stamp, frame_id)."""

    __slots__ = ("stamp", "frame_id")

    def __init__(self, stamp: Stamp, frame_id: str) -> None:
        self.stamp = stamp
        self.frame_id = frame_id


class WireClock:
    """A decoded ``rosgraph_msgs/Clock``."""

    __slots__ = ("clock",)


class WireJointState:
    """A decoded ``sensor_msgs/JointState`` (the attributes the nodes read, as in :class:`.local_bus.LocalJointState`)."""

    __slots__ = ("header", "name", "position", "velocity", "effort")


_LITTLE = (struct.Struct("<I").unpack_from, struct.Struct("<iI").unpack_from)
_BIG = (struct.Struct(">I").unpack_from, struct.Struct(">iI").unpack_from)


class _Reader:
    """Bounds-checked reads of one CDR body (offsets relative to the end of the encapsulation header)."""

    __slots__ = ("data", "o", "end", "u32", "i32u32", "big")

    def __init__(self, data: bytes) -> None:
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise WireError(f"expected bytes, got {type(data).__name__}")
        n = len(data)
        if n < 4 or n > MAX_WIRE_BYTES:
            raise WireError(f"{n} bytes (a CDR message has 4 to {MAX_WIRE_BYTES})")
        if data[0] != 0 or data[1] not in (0, 1):
            raise WireError(f"unknown encapsulation {bytes(data[:2]).hex()} (expected CDR 0000 or 0001)")
        self.big = data[1] == 0
        self.u32, self.i32u32 = _BIG if self.big else _LITTLE
        self.data = data
        self.o = 0
        self.end = n - 4

    def need(self, n: int, what: str) -> None:
        if self.o + n > self.end:
            raise WireError(f"{what}: needs {n} bytes at offset {self.o}, {self.end - self.o} left")

    def count(self, what: str, item_bytes: int) -> int:
        self.o += -self.o % 4
        self.need(4, what)
        n = self.u32(self.data, 4 + self.o)[0]
        self.o += 4
        if n * item_bytes > self.end - self.o:  # before anything is allocated
            raise WireError(f"{what}: {n} elements cannot fit in the {self.end - self.o} bytes left")
        return n

    def string(self, what: str) -> str:
        n = self.count(what, 1)
        if n == 0:
            raise WireError(f"{what}: a string without its terminating NUL")
        start = 4 + self.o
        raw = self.data[start:start + n]
        if raw[-1] != 0:
            raise WireError(f"{what}: string not NUL-terminated")
        self.o += n
        try:
            return bytes(raw[:-1]).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise WireError(f"{what}: not UTF-8 ({exc.reason})") from None

    def doubles(self, what: str) -> array.array:
        n = self.count(what, 8)
        values = array.array("d")
        if n:
            self.o += -self.o % 8
            self.need(8 * n, what)
            start = 4 + self.o
            values.frombytes(self.data[start:start + 8 * n])
            self.o += 8 * n
            if self.big == _NATIVE_LE:
                values.byteswap()
        return values


def decode_joint_state(data: bytes) -> WireJointState:
    """The ``sensor_msgs/JointState`` of CDR ``data`` (trailing padding ignored, as by rmw); :class:`WireError` if malformed."""
    r = _Reader(data)
    r.need(8, "header.stamp")
    sec, nanosec = r.i32u32(data, 4)
    r.o = 8
    msg = WireJointState()
    msg.header = Header(Stamp(sec, nanosec), r.string("header.frame_id"))
    n = r.count("name", 5)  # each string: a 4-byte length and at least its NUL
    msg.name = [r.string("name") for _ in range(n)]
    msg.position = r.doubles("position")
    msg.velocity = r.doubles("velocity")
    msg.effort = r.doubles("effort")
    return msg


class JointStateDecoder:
    """:func:`decode_joint_state` of one subscription, with the last layout of its messages remembered.

    A loop topic carries the same layout sample after sample (frame_id, names, array lengths:
    :class:`JointStateEncoder`'s template); only the stamp and the float64 values change. Bytes of
    exactly the remembered layout's length whose every other byte (header, counts, strings,
    padding, all but the stamp and the value slots) equals the layout's are decoded by slicing the
    value slots: the message :func:`decode_joint_state` would return, for a fraction of its cost
    (bench/bench_ros_hotpath.py). Anything else (another layout, big-endian or rclpy-serialised
    bytes with non-zero padding, trailing bytes) goes through :func:`decode_joint_state` with all its
    checks, and a well-formed little-endian message becomes the remembered layout.
    """

    __slots__ = ("_length", "_fixed", "_slots", "_frame_id", "_names")

    def __init__(self) -> None:
        self._length = -1
        self._fixed: tuple[tuple[int, int, bytes], ...] = ()
        self._slots: tuple[tuple[str, int, int], ...] = ()
        self._frame_id = ""
        self._names: tuple[str, ...] = ()

    def __call__(self, data: bytes) -> WireJointState:
        if type(data) is bytes and len(data) == self._length:
            for start, end, part in self._fixed:
                if data[start:end] != part:
                    break
            else:
                msg = WireJointState()
                sec, nanosec = _STAMP.unpack_from(data, 4)
                msg.header = Header(Stamp(sec, nanosec), self._frame_id)
                msg.name = list(self._names)
                for field, start, end in self._slots:
                    values = array.array("d")
                    values.frombytes(data[start:end])
                    setattr(msg, field, values)
                return msg
        msg = decode_joint_state(data)
        if _NATIVE_LE and data[1] == 1:
            self._remember(bytes(data), msg)
        return msg

    def _remember(self, data: bytes, msg: WireJointState) -> None:
        """Make the layout of ``msg`` the remembered one if ``data`` is exactly its template's bytes."""
        encoder = JointStateEncoder()
        key = (msg.header.frame_id, tuple(msg.name), (len(msg.position), len(msg.velocity), len(msg.effort)))
        encoder._layout(key)
        template = encoder._template
        if len(template) != len(data):
            return  # trailing bytes (rmw's padding): always the checked path
        slots = tuple((field, slot, slot + 8 * n) for field, slot, n in zip(("position", "velocity", "effort"),
                                                                           encoder._slots, key[2]))
        bounds = [0, 4, 12] + [b for _, start, end in slots for b in (start, end)] + [len(template)]
        fixed = tuple((a, b, bytes(template[a:b])) for a, b in zip(bounds[::2], bounds[1::2]) if b > a)
        if any(data[a:b] != part for a, b, part in fixed):
            return  # non-zero padding (rclpy's serialiser): always the checked path
        self._length, self._fixed, self._slots = len(data), fixed, slots
        self._frame_id, self._names = msg.header.frame_id, tuple(msg.name)


def decode_clock(data: bytes) -> WireClock:
    """The ``rosgraph_msgs/Clock`` of CDR ``data``; :class:`WireError` if malformed."""
    r = _Reader(data)
    r.need(8, "clock")
    msg = WireClock()
    msg.clock = Stamp(*r.i32u32(data, 4))
    return msg


def _pad(buf: bytearray, align: int) -> None:
    buf.extend(b"\x00" * (-(len(buf) - 4) % align))


def _put_string(buf: bytearray, text: str) -> None:
    raw = text.encode("utf-8")
    _pad(buf, 4)
    buf.extend(struct.pack("<I", len(raw) + 1))
    buf.extend(raw + b"\x00")


_STAMP = struct.Struct("<iI")


class JointStateEncoder:
    """CDR bytes of a ``sensor_msgs/JointState`` (little endian), from a template per layout.

    A layout (frame_id, names, the three array lengths) is encoded once; per message only the
    stamp and the float64 values are written into a copy of it. The generated message class keeps
    its float64 sequences as ``array.array('d')``, copied in as they are.
    """

    def __init__(self) -> None:
        self._key = None
        self._template = bytearray()
        self._slots: tuple[int, int, int] = (0, 0, 0)

    def _layout(self, key) -> None:
        frame_id, names, lengths = key
        buf = bytearray(_LE_HEADER + b"\x00" * 8)
        _put_string(buf, frame_id)
        _pad(buf, 4)
        buf.extend(struct.pack("<I", len(names)))
        for name in names:
            _put_string(buf, name)
        slots = []
        for n in lengths:
            _pad(buf, 4)
            buf.extend(struct.pack("<I", n))
            if n:
                _pad(buf, 8)
            slots.append(len(buf))
            buf.extend(b"\x00" * (8 * n))
        self._key, self._template, self._slots = key, buf, tuple(slots)

    def __call__(self, msg) -> bytes:
        header = msg._header
        fields = (msg._position, msg._velocity, msg._effort)
        key = (header._frame_id, tuple(msg._name), tuple(len(f) for f in fields))
        if key != self._key:
            self._layout(key)
        buf = self._template
        stamp = header._stamp
        _STAMP.pack_into(buf, 4, stamp._sec, stamp._nanosec)
        for slot, values in zip(self._slots, fields):
            if values:
                if type(values) is not array.array or values.typecode != "d" or not _NATIVE_LE:
                    values = array.array("d", values)
                    if not _NATIVE_LE:
                        values.byteswap()
                buf[slot:slot + 8 * len(values)] = values.tobytes()
        return bytes(buf)


def encode_clock(msg) -> bytes:
    """CDR bytes of a ``rosgraph_msgs/Clock``."""
    clock = msg._clock
    return _LE_HEADER + _STAMP.pack(clock._sec, clock._nanosec)


#: Message type name -> factory of the decoder of one subscription's bytes / of its encoder (the loop's two message types).
DECODERS = {"JointState": JointStateDecoder, "Clock": lambda: decode_clock}
ENCODERS = {"JointState": JointStateEncoder, "Clock": lambda: encode_clock}
