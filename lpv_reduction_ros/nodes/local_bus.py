"""In-process delivery between the nodes of one composed process (``loop_node``).

What rclcpp calls intra-process communication, for rclpy (which has none): a loop topic whose
publishing node runs in the same process is delivered to that process's subscribers directly,
without serialisation and DDS, and is published on DDS as well whenever another subscriber (another
process) is matched. A subscriber in the process (the recorder too: it gets the serialised bytes)
then has no DDS subscription for that topic, so it never receives a message twice; a topic
whose publisher is not in the process (a node replaced by a separate process) is subscribed over
DDS as usual. So topics, messages and QoS stay those of docs/topics.md for every other process.

Delivery is queued (first in, first out) and the queue is drained by the thread that spins the
executor (:func:`.runner.run_nodes`), between executor events: a callback never runs inside another
node's ``publish``. What is delivered is a snapshot (:class:`LocalJointState`, :class:`LocalClock`)
with the attributes the nodes read (stamp, frame_id, names, the float64 arrays), so a publisher may
reuse its message object at once; the float64 values are the ones DDS would carry, bit for bit.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable

from rclpy.node import Node
from .wire import DECODERS, ENCODERS, Header, Stamp, WireError

__all__ = ["LocalBus", "LocalPublisher", "WirePublisher", "LocalJointState", "LocalClock", "loop_publisher", "reject_malformed",
           "loop_subscription"]


#: How long a publisher trusts its last count of matched DDS subscriptions [s].
DDS_COUNT_PERIOD_S = 0.02


class LocalJointState:
    """Snapshot of a ``sensor_msgs/JointState`` for in-process delivery (the attributes the nodes read)."""

    __slots__ = ("header", "name", "position", "velocity", "effort")

    def __init__(self, msg) -> None:
        # The generated message classes keep their fields in ``_<field>`` slots (rosidl_generator_py);
        # read directly, a snapshot costs a third of the same through the Python properties.
        h = msg._header
        stamp = h._stamp
        self.header = Header(Stamp(stamp._sec, stamp._nanosec), h._frame_id)
        self.name = msg._name
        # The writers assign a new array per sample (nodes/common.py JointStateWriter): kept, not copied.
        self.position = msg._position
        self.velocity = msg._velocity
        self.effort = msg._effort


class LocalClock:
    """Snapshot of a ``rosgraph_msgs/Clock``."""

    __slots__ = ("clock",)

    def __init__(self, msg) -> None:
        clock = msg._clock
        self.clock = Stamp(clock._sec, clock._nanosec)


_SNAPSHOTS = {"JointState": LocalJointState, "Clock": LocalClock}


class LocalBus:
    """The in-process topics of one composed process and the queue of pending deliveries.

    Parameters
    ----------
    local_topics : iterable of str
        Topics whose publisher runs in this process (known before any node is made, so that a
        subscriber made before its publisher already subscribes locally; :meth:`configure`).
    """

    def __init__(self, local_topics: Iterable[str] = ()) -> None:
        self.local_topics: frozenset[str] = frozenset()
        self.subscribers: dict[str, list[Callable]] = {}
        self.raw_subscribers: dict[str, list[Callable]] = {}
        self.queue: deque = deque()
        self.delivered = 0
        self.configure(local_topics)

    def configure(self, local_topics: Iterable[str]) -> None:
        """Set the in-process topics (before any node of the process is made)."""
        if any(self.subscribers.values()) or any(self.raw_subscribers.values()):
            raise RuntimeError("LocalBus.configure: nodes are subscribed already")
        self.local_topics = frozenset(local_topics)
        self.subscribers = {t: [] for t in self.local_topics}
        self.raw_subscribers = {t: [] for t in self.local_topics}

    def subscribe(self, topic: str, callback: Callable, *, raw: bool = False) -> None:
        (self.raw_subscribers if raw else self.subscribers)[topic].append(callback)

    def post(self, topic: str, snapshot) -> None:
        for callback in self.subscribers[topic]:
            self.queue.append((callback, snapshot))

    def post_raw(self, topic: str, data: bytes) -> None:
        for callback in self.raw_subscribers[topic]:
            self.queue.append((callback, data))

    def drain(self, limit: int = 64) -> int:
        """Run up to ``limit`` pending deliveries (they may queue more); returns how many ran."""
        queue = self.queue
        n = 0
        while queue and n < limit:
            callback, snapshot = queue.popleft()
            callback(snapshot)
            n += 1
        self.delivered += n
        return n


class LocalPublisher:
    """A loop topic's publisher in a composed process: in-process delivery, DDS when matched."""

    def __init__(self, publisher, bus: LocalBus, topic: str, snapshot: Callable, encode: Callable) -> None:
        self.publisher = publisher
        self.bus = bus
        self.topic = topic
        self._snapshot = snapshot
        self._encode = encode
        self._local = bus.subscribers[topic]
        self._raw = bus.raw_subscribers[topic]
        self._dds = 0
        self._dds_checked = -1.0

    def _dds_subscribers(self) -> int:
        # Asked at most every DDS_COUNT_PERIOD_S (the call costs 3-4 us, a fifth of an in-process step);
        # DDS discovery of a new subscriber takes far longer than that anyway.
        now = time.monotonic()
        if now - self._dds_checked >= DDS_COUNT_PERIOD_S:
            self._dds = self.publisher.get_subscription_count()
            self._dds_checked = now
        return self._dds

    def publish(self, msg) -> None:
        self.publish_snapshot(self._snapshot(msg) if self._local else None, lambda: self._encode(msg))

    def publish_snapshot(self, snapshot, encode: Callable[[], bytes]) -> None:
        """Deliver ``snapshot`` in the process; ``encode()``: the message's CDR bytes, made only when needed."""
        if self._local:
            queue = self.bus.queue
            for callback in self._local:
                queue.append((callback, snapshot))
        dds = self._dds_subscribers()
        if self._raw or dds:
            # the CDR bytes DDS carries (nodes/wire.py): the in-process recorder's input, and what goes on DDS
            data = encode()
            if self._raw:
                self.bus.post_raw(self.topic, data)
            if dds:
                self.publisher.publish(data)

    def get_subscription_count(self) -> int:
        """Matched DDS subscriptions (as of at most :data:`DDS_COUNT_PERIOD_S` ago) plus the in-process subscribers.

        Cached like the count :meth:`publish` uses: the plant asks it every sample (``/lpv/state``
        is built only for someone), and a fresh count each time cost 3-4 us per step.
        """
        return self._dds_subscribers() + len(self._local) + len(self._raw)

    @property
    def topic_name(self) -> str:
        return self.publisher.topic_name


class WirePublisher:
    """A loop topic's publisher between processes: publishes the message's CDR bytes (nodes/wire.py).

    rclpy then copies the bytes to DDS instead of converting the Python message to C and
    serialising it. The matched-subscription count is cached like :class:`LocalPublisher`'s (the
    plant asks it every sample for ``/lpv/state``).
    """

    def __init__(self, publisher, encode: Callable) -> None:
        self.publisher = publisher
        self._encode = encode
        self._dds = 0
        self._dds_checked = -1.0

    def publish(self, msg) -> None:
        self.publisher.publish(self._encode(msg))

    def get_subscription_count(self) -> int:
        """Matched DDS subscriptions, as of at most :data:`DDS_COUNT_PERIOD_S` ago."""
        now = time.monotonic()
        if now - self._dds_checked >= DDS_COUNT_PERIOD_S:
            self._dds = self.publisher.get_subscription_count()
            self._dds_checked = now
        return self._dds

    @property
    def topic_name(self) -> str:
        return self.publisher.topic_name


def loop_publisher(node: Node, msg_type, topic: str, qos, bus: LocalBus | None):
    """``node.create_publisher`` wrapped: a :class:`LocalPublisher` in a composed process, else a :class:`WirePublisher`."""
    publisher = node.create_publisher(msg_type, topic, qos)
    encode = ENCODERS[msg_type.__name__]()
    if bus is None or topic not in bus.local_topics:
        return WirePublisher(publisher, encode)
    return LocalPublisher(publisher, bus, topic, _SNAPSHOTS[msg_type.__name__], encode)


def reject_malformed(node: Node, topic: str, exc: WireError) -> None:
    """Undecodable bytes on ``topic``: counted in the node's ``counts["malformed"]`` (if it keeps one), logged."""
    counts = getattr(node, "counts", None)
    if isinstance(counts, dict) and "malformed" in counts:
        counts["malformed"] += 1
    node.get_logger().warning(f"ignoring malformed message on {topic}: {exc}", throttle_duration_sec=1.0)


def _from_wire(node: Node, topic: str, decode: Callable, callback: Callable) -> Callable:
    """A raw subscription's callback: ``callback(decode(bytes))``; undecodable bytes are counted, logged, dropped."""
    def on_bytes(data: bytes) -> None:
        try:
            msg = decode(data)
        except WireError as exc:
            reject_malformed(node, topic, exc)
            return
        callback(msg)
    return on_bytes


def loop_subscription(node: Node, msg_type, topic: str, callback: Callable, qos, bus: LocalBus | None, *,
                      raw: bool = False) -> None:
    """The in-process subscription when the publisher is in the process, else a raw DDS subscription.

    ``raw``: the callback takes the serialised message (bytes), as with rclpy's ``raw=True``.
    Otherwise it takes the message decoded from its bytes by nodes/wire.py (attributes as a
    ``msg_type`` message; rclpy converts nothing), or, in-process, the publisher's snapshot.
    Bytes that do not decode count as ``malformed`` in ``node.counts`` and are dropped.
    """
    if bus is not None and topic in bus.local_topics:
        bus.subscribe(topic, callback, raw=raw)
    elif raw:
        node.create_subscription(msg_type, topic, callback, qos, raw=True)
    else:
        node.create_subscription(msg_type, topic, _from_wire(node, topic, DECODERS[msg_type.__name__](), callback), qos,
                                 raw=True)
