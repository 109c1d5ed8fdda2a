"""The lockstep loop's per-sample path: one loop sample read from a subscription, one written to a topic.

Between processes a node's step is a few messages taken and published (docs/topics.md, "Lockstep
protocol"); the Python work around them was most of what a step cost beyond the transport (bench
runs of "Loop speed"). So each loop topic of a node gets one fused callback, and each published
loop topic one writer:

- :class:`SampleReader`: the CDR bytes of one subscription to ``callback(k, values, frame_id)``.
  A message is checked exactly as before (nodes/wire.py's decoder with every length bounded, then
  :func:`.common.read_loop_sample`: names, length, finite values, the stamp on the sample grid;
  a message that fails is counted as ``malformed`` in ``node.counts``, logged and dropped, the node
  keeps running). The first well-formed message whose names and length are the expected ones
  teaches the reader its layout (frame_id, names, the counts and padding: every byte but the stamp
  and the values); bytes of exactly that layout then need only the checks that can still fail, the
  stamp's grid and finite values, on the values read in place (a read-only float64 view of the
  bytes, no copy). Anything else, and any failed check, takes the checked path, which decides and
  reports. The frame_id of a remembered layout is the same string object every time, so a node can
  recognise a sender it has checked already by identity.
- :class:`SampleWriter`: the bytes :class:`.wire.JointStateEncoder` writes for the message the
  nodes built before (a template per layout, only the stamp and the float64 values written per
  sample), without building a message.

In a composed process (``loop_node``) an in-process topic stays what nodes/local_bus.py delivers
(:func:`sample_subscription`, :func:`sample_sender` choose), so the composed loop is unchanged.
"""

from __future__ import annotations

import array
import math
import struct
import sys
from collections.abc import Callable, Sequence

import numpy as np

from .common import read_loop_sample
from .local_bus import LocalBus, LocalJointState, LocalPublisher, reject_malformed
from .wire import Header, JointStateEncoder, Stamp, WireError, decode_joint_state

__all__ = ["SampleReader", "SampleWriter", "sample_subscription", "sample_sender", "clock_sender", "FIELDS"]

#: The float64 fields of a JointState, in their CDR order.
FIELDS = ("position", "velocity", "effort")
_F64 = np.dtype("<f8")
_STAMP = struct.Struct("<iI")
_NATIVE_LE = sys.byteorder == "little"
_LE_HEADER = b"\x00\x01\x00\x00"


class SampleReader:
    """One loop subscription's bytes -> ``callback(k, values, frame_id)`` (module docstring).

    Parameters
    ----------
    node : rclpy Node
        Has ``counts["malformed"]`` and a logger (what :func:`.common.read_loop_sample` uses).
    topic, field, names, what, ts_ns
        The topic (for the log line of undecodable bytes), the float64 field read, the expected
        names, what the message is (log lines) and the sample time [ns].
    callback : callable
        ``callback(k, values, frame_id)`` for every accepted message; ``values`` is a float64
        vector (read-only: a view of the received bytes on the fast path).
    """

    __slots__ = ("node", "topic", "field", "names", "what", "ts_ns", "callback", "_length", "_mid", "_tail",
                 "_start", "_end", "_n", "_unpack", "_frame_id")

    def __init__(self, node, topic: str, field: str, names: Sequence[str], what: str, ts_ns: int,
                 callback: Callable) -> None:
        if field not in FIELDS:
            raise ValueError(f"SampleReader: field must be one of {FIELDS}, got {field!r}")
        self.node = node
        self.topic = topic
        self.field = field
        self.names = list(names)
        self.what = what
        self.ts_ns = int(ts_ns)
        self.callback = callback
        self._length = -1  # no layout remembered yet: no bytes have this length
        self._mid = self._tail = b""
        self._start = self._end = self._n = 0
        self._unpack = struct.Struct("<0d").unpack_from
        self._frame_id = ""

    def __call__(self, data: bytes) -> None:
        if type(data) is bytes and len(data) == self._length:
            start, end = self._start, self._end
            if data[12:start] == self._mid and data[end:] == self._tail and data[:4] == _LE_HEADER:
                sec, nanosec = _STAMP.unpack_from(data, 4)
                t_ns = sec * 1_000_000_000 + nanosec
                if not t_ns % self.ts_ns and all(map(math.isfinite, self._unpack(data, start))):
                    self.callback(t_ns // self.ts_ns, np.frombuffer(data, _F64, self._n, start), self._frame_id)
                    return
        self._checked(data)

    def _checked(self, data) -> None:
        """Every check, in full (wire.decode_joint_state, read_loop_sample); remembers a good layout."""
        node = self.node
        try:
            msg = decode_joint_state(data)
        except WireError as exc:
            reject_malformed(node, self.topic, exc)
            return
        got = read_loop_sample(node, msg, self.field, self.names, self.what, self.ts_ns)
        if got is None:
            return
        if _NATIVE_LE:
            self._remember(data, msg)
        self.callback(got[0], got[1], msg.header.frame_id)

    def _remember(self, data, msg) -> None:
        """Make the layout of ``msg`` the remembered one if ``data`` is exactly its template with only our field set."""
        lengths = tuple(len(getattr(msg, f)) for f in FIELDS)
        n = lengths[FIELDS.index(self.field)]
        if type(data) is not bytes or sum(lengths) != n:
            return  # another field carries values too: always the checked path
        encoder = JointStateEncoder()
        encoder._layout((msg.header.frame_id, tuple(msg.name), lengths))
        template = bytes(encoder._template)
        start = encoder._slots[FIELDS.index(self.field)]
        end = start + 8 * n
        if len(template) != len(data) or template[:4] != data[:4] or template[12:start] != data[12:start] \
                or template[end:] != data[end:]:
            return  # trailing bytes or non-zero padding (rclpy's serialiser), big endian: always the checked path
        self._mid, self._tail, self._start, self._end, self._n = template[12:start], template[end:], start, end, n
        self._unpack = struct.Struct(f"<{n}d").unpack_from
        self._frame_id = msg.header.frame_id
        self._length = len(data)


class SampleWriter:
    """The CDR bytes of one loop topic's JointState (frame_id, names, float64 fields), one sample at a time.

    The bytes :class:`.wire.JointStateEncoder` writes for the JointState with these names and
    frame_id and the given values in ``fields`` (the other fields empty): the layout's template is
    the encoder's, and per sample only the stamp and the values are written into it.

    Parameters
    ----------
    names : sequence of str
    fields : sequence of str
        The fields carrying values, in :data:`FIELDS` order (e.g. ``("position",)``,
        ``("position", "velocity")``).
    frame_id : str
    """

    __slots__ = ("names", "fields", "frame_id", "_buf", "_spans")

    def __init__(self, names: Sequence[str], fields: Sequence[str], *, frame_id: str = "") -> None:
        if not fields or any(f not in FIELDS for f in fields) or list(fields) != sorted(fields, key=FIELDS.index):
            raise ValueError(f"SampleWriter: fields must be distinct, of {FIELDS} in that order, got {list(fields)}")
        self.names = tuple(names)
        self.fields = tuple(fields)
        self.frame_id = frame_id
        self._layout(tuple(len(self.names) for _ in self.fields))

    def _layout(self, lengths: tuple[int, ...]) -> None:
        per_field = dict(zip(self.fields, lengths))
        encoder = JointStateEncoder()
        encoder._layout((self.frame_id, self.names, tuple(per_field.get(f, 0) for f in FIELDS)))
        self._buf = encoder._template
        slots = dict(zip(FIELDS, encoder._slots))
        self._spans = tuple((slots[f], slots[f] + 8 * per_field[f]) for f in self.fields)

    def set_frame_id(self, frame_id: str) -> None:
        """Another frame_id from now on (the controller's, per plant run)."""
        self.frame_id = frame_id
        self._layout(tuple(end - start >> 3 for start, end in self._spans))

    def __call__(self, t_ns: int, *values) -> bytes:
        """The bytes of the message stamped ``t_ns`` with ``values`` (one float64 vector per field)."""
        buf = self._buf
        sec, nanosec = divmod(t_ns, 1_000_000_000)
        _STAMP.pack_into(buf, 4, sec, nanosec)
        for (start, end), v in zip(self._spans, values):
            raw = v.tobytes() if _NATIVE_LE and type(v) is np.ndarray and v.dtype.char == "d" else np.asarray(v, _F64).tobytes()
            if len(raw) != end - start:  # another length than the layout's: a new layout, as the encoder does
                self._layout(tuple(np.asarray(w).size for w in values))
                return self(t_ns, *values)
            buf[start:end] = raw
        return bytes(buf)


class _WireSender:
    """Publishes the :class:`SampleWriter` bytes of each sample (a topic between processes)."""

    __slots__ = ("writer", "_publish")

    def __init__(self, publisher, writer: SampleWriter) -> None:
        self.writer = writer
        self._publish = publisher.publisher.publish  # rclpy's Publisher: bytes are published as they are

    def __call__(self, t_ns: int, *values) -> None:
        self._publish(self.writer(t_ns, *values))

    def set_frame_id(self, frame_id: str) -> None:
        self.writer.set_frame_id(frame_id)


class _LocalSender:
    """Delivers each sample in a composed process (:class:`.local_bus.LocalPublisher`), as DDS bytes when matched.

    The in-process snapshot (:class:`.local_bus.LocalJointState`: the fields a JointState written
    with these values has) is made directly, without a message; the bytes, when someone outside the
    process (or the in-process recorder) takes them, are the :class:`SampleWriter`'s.
    """

    __slots__ = ("publisher", "writer", "_names", "_empty", "_index")

    def __init__(self, publisher: LocalPublisher, names: Sequence[str], fields: Sequence[str], frame_id: str) -> None:
        self.publisher = publisher
        self.writer = SampleWriter(names, fields, frame_id=frame_id)
        self._names = list(names)  # shared by the snapshots, as a reused message's name list was
        self._empty = array.array("d")
        self._index = tuple(FIELDS.index(f) for f in fields)

    def __call__(self, t_ns: int, *values) -> None:
        snap = LocalJointState.__new__(LocalJointState)
        snap.header = Header(Stamp(*divmod(t_ns, 1_000_000_000)), self.writer.frame_id)
        snap.name = self._names
        arrays = [self._empty, self._empty, self._empty]
        for i, v in zip(self._index, values):
            arrays[i] = array.array("d", np.asarray(v, _F64).tobytes())
        snap.position, snap.velocity, snap.effort = arrays
        self.publisher.publish_snapshot(snap, lambda: self.writer(t_ns, *values))

    def set_frame_id(self, frame_id: str) -> None:
        self.writer.set_frame_id(frame_id)


def sample_sender(publisher, names: Sequence[str], fields: Sequence[str], *, frame_id: str = ""):
    """``send(t_ns, *values)`` on a publisher of :func:`.local_bus.loop_publisher` (bytes between processes)."""
    if isinstance(publisher, LocalPublisher):
        return _LocalSender(publisher, names, fields, frame_id)
    return _WireSender(publisher, SampleWriter(names, fields, frame_id=frame_id))


def clock_sender(publisher) -> Callable[[int], None]:
    """``send(t_ns)``: ``rosgraph_msgs/Clock`` stamped ``t_ns`` on a publisher of :func:`.local_bus.loop_publisher`."""
    if isinstance(publisher, LocalPublisher):
        from rosgraph_msgs.msg import Clock
        msg = Clock()  # reused: only the stamp changes (publish takes its snapshot or bytes before returning)

        def send_message(t_ns: int) -> None:
            msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
            publisher.publish(msg)
        return send_message
    publish = publisher.publisher.publish
    pack = _STAMP.pack

    def send_bytes(t_ns: int) -> None:
        publish(_LE_HEADER + pack(*divmod(t_ns, 1_000_000_000)))  # wire.encode_clock's bytes
    return send_bytes


class _SnapshotReader:
    """An in-process snapshot (nodes/local_bus.py) -> ``callback(k, values, frame_id)``, read_loop_sample's checks.

    The snapshots come from the process's own publishers, whose names list is one object per
    topic: once a snapshot with that list passed every check, the names are not compared again
    (the length, finite values and the stamp's grid still are); anything else takes
    :func:`.common.read_loop_sample` in full.
    """

    __slots__ = ("node", "field", "names", "what", "ts_ns", "callback", "_names_ok", "_n")

    def __init__(self, node, field: str, names: Sequence[str], what: str, ts_ns: int, callback: Callable) -> None:
        self.node, self.field, self.names, self.what = node, field, list(names), what
        self.ts_ns, self.callback = int(ts_ns), callback
        self._names_ok: list | None = None
        self._n = len(self.names)

    def __call__(self, msg) -> None:
        if msg.name is self._names_ok:
            raw = getattr(msg, self.field)
            if type(raw) is array.array and raw.typecode == "d" and len(raw) == self._n and all(map(math.isfinite, raw)):
                stamp = msg.header.stamp
                t_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
                if not t_ns % self.ts_ns:
                    self.callback(t_ns // self.ts_ns, np.frombuffer(raw, np.float64).copy(), msg.header.frame_id)
                    return
        got = read_loop_sample(self.node, msg, self.field, self.names, self.what, self.ts_ns)
        if got is None:
            return
        if type(msg.name) is list:
            self._names_ok = msg.name
        self.callback(got[0], got[1], msg.header.frame_id)


def sample_subscription(node, topic: str, qos, bus: LocalBus | None, *, field: str, names: Sequence[str], what: str,
                        ts_ns: int, callback: Callable) -> None:
    """Subscribe ``callback(k, values, frame_id)`` to a JointState loop topic, every message checked.

    Between processes: a raw subscription with a :class:`SampleReader`. In a composed process, for a
    topic published in the process: the in-process snapshot, checked by :func:`.common.read_loop_sample`.
    """
    from sensor_msgs.msg import JointState

    if bus is not None and topic in bus.local_topics:
        bus.subscribe(topic, _SnapshotReader(node, field, names, what, ts_ns, callback))
        return
    node.create_subscription(JointState, topic, SampleReader(node, topic, field, names, what, ts_ns, callback), qos,
                             raw=True)
