"""Recorder: writes the loop topics to a rosbag2 bag (MCAP or SQLite3) with rosbags.

There is no rosbag2 on these machines (docs/ros2-notes.md), so this node is the package's recorder.

* Subscriptions take the raw CDR bytes (``raw=True``) and those bytes go into the bag unchanged;
  nothing is decoded, so a malformed message can never stop the recorder.
* Every subscription is RELIABLE with a deep queue (``queue_depth`` >= 1000): with depth 10 a
  Python recorder lost 15 of 50 messages, with 1000 none (docs/ros2-notes.md). The latched documents
  (``/lpv/controller``, ``/lpv/design_model``, ``/lpv/bounds``) are subscribed TRANSIENT_LOCAL, so a
  recorder started after their publisher still records them.
* Callbacks only stamp the message with the receive time and put it on an unbounded thread-safe
  queue; a writer thread owns the rosbags Writer. The executor therefore never waits for the disk.
* The message definitions and RIHS01 type hashes come from rosbags' Jazzy typestore, which
  matches what rclpy reports on the wire (docs/ros2-notes.md), so rosbag2 tools accept the bag.
* Crash safety: every ``flush_period`` seconds (default 1 s) the writer thread closes the pending
  MCAP chunk (SQLite3: commits) and flushes and fsyncs the file, so a ``kill -9``, a power cut or a
  full disk loses at most the messages of the last period. The counts the recorder reports are
  those of flushed chunks (``durable``); after a write error (e.g. a full disk) it stops writing
  and reports how many messages the file really holds.
  :func:`lpv_reduction_ros.core.bags.read_bag` reads such an unclosed bag up to its last complete
  chunk, with a warning.
* SIGINT or SIGTERM stops the executor, the queue is drained, the bag is closed (MCAP summary and
  footer, metadata.yaml), per-topic counts are logged, and the process exits 0.
* Message types come from an allow-list (:data:`ALLOWED_PACKAGES`, and the type must be in the
  rosbags Jazzy typestore) checked before anything is imported: a ``topics`` entry can never make
  the recorder import an arbitrary module.

Parameters: ``output`` (bag directory, must not exist), ``topics`` (names; ``name:pkg/msg/Type``
for a topic outside the loop table), ``latched_topics``, ``storage`` (``mcap`` | ``sqlite3``),
``queue_depth``, ``status_period``, ``flush_period``.
"""

from __future__ import annotations

import importlib
import os
import queue
import re
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.bags import DOCUMENT_TOPICS, JOINT_STATE, LOOP_TOPICS, STRING
from ..core.errors import ConfigError
from .common import declare, warn_unknown_parameters
from .runner import run_node
from .diagnostics import ERROR, OK, Health, NodeDiagnostics
from .local_bus import LocalBus, loop_subscription

NODE_NAME = "recorder_node"

#: Topic -> message type of the loop (docs/architecture.md).
#: The controller node's switch events (nodes/controller_switch.py), latched like the documents.
TOPIC_SWITCH = "/lpv/controller_switch"
KNOWN_TYPES: dict[str, str] = {**{t: JOINT_STATE for t in LOOP_TOPICS.values()}, **{t: STRING for t in DOCUMENT_TOPICS},
                               TOPIC_SWITCH: STRING}
DEFAULT_TOPICS: tuple[str, ...] = (*LOOP_TOPICS.values(), *DOCUMENT_TOPICS, TOPIC_SWITCH)
LATCHED_TOPICS: tuple[str, ...] = (*DOCUMENT_TOPICS, TOPIC_SWITCH)
STORAGES = ("mcap", "sqlite3")
MIN_QUEUE_DEPTH = 1000
#: Message packages a recorded topic may use (common_interfaces and the ROS core message packages).
ALLOWED_PACKAGES = frozenset({
    "std_msgs", "sensor_msgs", "geometry_msgs", "nav_msgs", "diagnostic_msgs", "rosgraph_msgs",
    "builtin_interfaces", "trajectory_msgs", "visualization_msgs", "shape_msgs", "stereo_msgs",
    "actionlib_msgs", "std_srvs", "rcl_interfaces", "tf2_msgs", "statistics_msgs",
})
_TYPE_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*/msg/[A-Z][A-Za-z0-9]*")

# rosbag2's spelling of an infinite duration in offered_qos_profiles.
_INFINITE = (9223372036, 854775807)
#: While messages arrive, the writer thread takes them in batches this often [s].
BATCH_WAIT_S = 0.02
BATCH_MAX = 2000


@dataclass(frozen=True)
class TopicSpec:
    """A recorded topic: name, message type ("pkg/msg/Type"), and whether it is latched."""

    name: str
    msgtype: str
    latched: bool


@dataclass(frozen=True)
class RecorderConfig:
    """Validated recorder settings (see the module docstring)."""

    output: str
    topics: tuple[TopicSpec, ...]
    storage: str
    queue_depth: int
    status_period: float
    flush_period: float = 1.0

    def __post_init__(self) -> None:
        if not self.output:
            raise ConfigError("output: the bag path is required (e.g. -p output:=/tmp/run1)")
        if Path(self.output).exists():
            raise ConfigError(f"output: {self.output} exists already; the recorder never overwrites a bag")
        if not Path(self.output).absolute().parent.is_dir():
            raise ConfigError(f"output: the parent directory of {self.output} does not exist")
        if self.storage not in STORAGES:
            raise ConfigError(f"storage: must be one of {list(STORAGES)}, got {self.storage!r}")
        if not self.topics:
            raise ConfigError("topics: at least one topic is needed")
        names = [t.name for t in self.topics]
        if len(set(names)) != len(names):
            raise ConfigError(f"topics: listed twice: {sorted({n for n in names if names.count(n) > 1})}")
        if self.queue_depth < MIN_QUEUE_DEPTH:
            raise ConfigError(f"queue_depth: must be >= {MIN_QUEUE_DEPTH} (a shallow queue loses messages)")
        if not 0.01 <= self.flush_period <= 60.0:
            raise ConfigError(f"flush_period: must be in [0.01, 60] s, got {self.flush_period}")


def parse_topics(entries: Sequence[str], latched: Sequence[str]) -> tuple[TopicSpec, ...]:
    """Topic specs from ``topics`` entries (``name`` or ``name:pkg/msg/Type``).

    Raises
    ------
    ConfigError
        For an entry without a type whose topic is not in the loop table, or a malformed one.
    """
    specs = []
    for entry in entries:
        name, sep, msgtype = str(entry).strip().partition(":")
        name, msgtype = name.strip(), msgtype.strip()
        if not name.startswith("/") or not name[1:]:
            raise ConfigError(f"topics: {entry!r} is not an absolute topic name")
        if not sep:
            if name not in KNOWN_TYPES:
                raise ConfigError(f"topics: {name!r} is not a loop topic; give its type as '{name}:pkg/msg/Type'")
            msgtype = KNOWN_TYPES[name]
        if not _TYPE_NAME.fullmatch(msgtype):
            raise ConfigError(f"topics: {entry!r}: the type must look like pkg/msg/Type")
        check_message_type(msgtype)
        specs.append(TopicSpec(name=name, msgtype=msgtype, latched=name in set(latched)))
    return tuple(specs)


def check_message_type(msgtype: str) -> None:
    """Raise :class:`ConfigError` unless ``msgtype`` is an allowed, known message type.

    Checked against :data:`ALLOWED_PACKAGES` and the rosbags Jazzy typestore (plain data, nothing
    imported): ``this/msg/Zen`` once made the recorder import ``this`` and print the Zen of Python.
    """
    if not _TYPE_NAME.fullmatch(msgtype):
        raise ConfigError(f"topics: {msgtype!r}: the type must look like pkg/msg/Type")
    pkg = msgtype.split("/")[0]
    if pkg not in ALLOWED_PACKAGES:
        raise ConfigError(f"topics: message package {pkg!r} is not allowed (allowed: {sorted(ALLOWED_PACKAGES)})")
    from rosbags.typesys import Stores, get_typestore

    if msgtype not in get_typestore(Stores.ROS2_JAZZY).fielddefs:
        raise ConfigError(f"topics: {msgtype} is not a ROS 2 Jazzy message type")


def message_class(msgtype: str):
    """The rclpy message class of ``pkg/msg/Type`` (an allowed type, :func:`check_message_type`)."""
    check_message_type(msgtype)
    pkg, kind, cls = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), cls)
    except (ImportError, AttributeError) as err:
        raise ConfigError(f"topics: message type {msgtype} is not installed ({err})") from None


def subscription_qos(spec: TopicSpec, depth: int) -> QoSProfile:
    """RELIABLE with a deep queue; TRANSIENT_LOCAL for latched documents (else VOLATILE)."""
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.latched else DurabilityPolicy.VOLATILE)


def offered_qos(spec: TopicSpec):
    """The publisher QoS of the topic table, stored in the bag for replay (rosbags Qos)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    inf = QosTime(*_INFINITE)
    return Qos(history=QosHistory.KEEP_LAST, depth=1 if spec.latched else 10, reliability=QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL if spec.latched else QosDurability.VOLATILE,
               deadline=inf, lifespan=inf, liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=inf,
               avoid_ros_namespace_conventions=False)


class BagWriterThread:
    """Owns a rosbags Writer; messages arrive through an unbounded queue from any thread.

    Parameters
    ----------
    config : RecorderConfig
        Where and how to write.
    logger
        An rclpy logger (for the one error message if the disk fails).
    """

    _STOP = object()

    def __init__(self, config: RecorderConfig, logger) -> None:
        self._config = config
        self._logger = logger
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self.received = {spec.name: 0 for spec in config.topics}
        self.written = {spec.name: 0 for spec in config.topics}
        # What the file holds for sure: the counts at the last successful flush (or close).
        self.durable = {spec.name: 0 for spec in config.topics}
        self.flushes = 0
        self.error: str = ""
        self._setup_error: BaseException | None = None
        self._ready = threading.Event()
        # The thread creates, fills and closes the Writer itself: SQLite3 connections may only be
        # used by the thread that opened them.
        self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._setup_error is not None:
            self._thread.join()
            raise self._setup_error

    def _open(self):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.errors import WriterError
        from rosbags.typesys import Stores, get_typestore

        config = self._config
        typestore = get_typestore(Stores.ROS2_JAZZY)
        for spec in config.topics:
            if spec.msgtype not in typestore.fielddefs:
                raise ConfigError(f"topics: {spec.msgtype} is not in the ROS 2 Jazzy typestore of rosbags")
        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[config.storage]
        writer = Writer(Path(config.output), version=9, storage_plugin=plugin)
        try:
            writer.open()
        except (WriterError, OSError) as err:
            raise ConfigError(f"output: cannot create the bag: {err}") from None
        connections = {}
        for spec in config.topics:
            connections[spec.name] = writer.add_connection(
                spec.name, spec.msgtype, typestore=typestore, offered_qos_profiles=[offered_qos(spec)])
        return writer, connections

    def put(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        """Queue one message (called from executor callbacks; never blocks)."""
        self.received[topic] += 1
        self._queue.put((topic, timestamp_ns, data))

    @property
    def pending(self) -> int:
        """Messages queued but not yet written."""
        return self._queue.qsize()

    def _run(self) -> None:
        try:
            writer, connections = self._open()
        except BaseException as err:
            self._setup_error = err
            self._ready.set()
            return
        self._ready.set()
        period = self._config.flush_period
        next_flush = time.monotonic() + period
        closed = False
        try:
            busy = False
            while True:
                if busy:
                    # Messages are arriving: take them in batches, one wake-up per batch. Woken per
                    # message, this thread and a loop in the same process (loop_node) handed the GIL
                    # back and forth for every message: 60 instead of thousands of steps/s.
                    time.sleep(BATCH_WAIT_S)
                try:
                    item = self._queue.get(timeout=max(0.0, next_flush - time.monotonic()))
                    busy = True
                except queue.Empty:
                    item = None
                    busy = False
                if item is self._STOP:
                    break
                stop = False
                taken = 0
                while item is not None:
                    taken += 1
                    if not self.error:
                        topic, stamp, data = item
                        try:
                            writer.write(connections[topic], stamp, data)
                            self.written[topic] += 1
                        except Exception as err:  # disk full, I/O error: stop writing, report at close
                            self._fail(f"writing {topic} failed: {err}")
                    if taken >= BATCH_MAX:
                        break  # the flush below stays on time under a backlog
                    try:
                        item = self._queue.get_nowait()
                    except queue.Empty:
                        item = None
                    if item is self._STOP:
                        stop = True
                        break
                if stop:
                    break
                if time.monotonic() >= next_flush:
                    next_flush = time.monotonic() + period
                    if not self.error and self.written != self.durable:
                        self._flush(writer)
            if not self.error:
                writer.close()
                closed = True
                self.durable = dict(self.written)
        except Exception as err:
            self._fail(f"closing the bag failed: {err}")
        finally:
            if not closed:
                try:
                    # After a failed write no summary is written: the file stays as the last flush
                    # left it (read_bag reads it up to its last complete chunk).
                    writer.abort()
                except Exception:  # noqa: BLE001 - the disk that failed may fail again here
                    pass

    def _fail(self, message: str) -> None:
        if not self.error:
            self.error = message
            self._logger.error(f"{message}; no further messages are written (the bag holds the "
                               f"{sum(self.durable.values())} messages flushed before)")

    def _flush(self, writer) -> None:
        """Close the pending chunk (SQLite3: commit), flush and fsync; then the counts are durable."""
        storage = writer.storage
        try:
            if hasattr(storage, "close_chunk"):  # rosbags McapWriter
                if storage.chunk.bio.tell():
                    storage.close_chunk()
                storage.bio.flush()
                os.fsync(storage.bio.fileno())
            else:  # rosbags Sqlite3Writer
                storage.conn.commit()
        except Exception as err:  # disk full
            self._fail(f"flushing the bag failed: {err}")
            return
        self.durable = dict(self.written)
        self.flushes += 1

    def close(self) -> None:
        """Write everything queued so far, then close the bag (summary, footer, metadata.yaml)."""
        self._queue.put(self._STOP)
        self._thread.join()


class RecorderNode(Node):
    """rclpy node: raw deep-queue subscriptions feeding a :class:`BagWriterThread`."""

    #: In a composed loop (loop_node) the process keeps spinning this long after the plant has
    #: finished, so that the last messages reach the bag (:func:`.runner.run_nodes`).
    linger_after_done = 0.5

    @staticmethod
    def read_parameters(node) -> dict:
        """Declare the parameters on ``node`` (or a ParameterRecorder, for --help); their values by name."""
        return {
            "topics": declare(node, "topics", list(DEFAULT_TOPICS),
                              "topics to record; 'name' for loop topics, 'name:pkg/msg/Type' for others"),
            "latched": declare(node, "latched_topics", list(LATCHED_TOPICS),
                               "topics subscribed TRANSIENT_LOCAL (latched documents)"),
            "flush_period": declare(node, "flush_period", 1.0, "seconds between flushes to disk: at most this much is "
                                    "lost on kill -9 or a full disk", min_value=0.01, max_value=60.0),
            "output": declare(node, "output", "", "bag directory to create (must not exist)"),
            "storage": declare(node, "storage", "mcap", f"bag storage, one of {list(STORAGES)}"),
            "queue_depth": declare(node, "queue_depth", MIN_QUEUE_DEPTH,
                                   f"subscription queue depth (>= {MIN_QUEUE_DEPTH})", min_value=MIN_QUEUE_DEPTH),
            "status_period": declare(node, "status_period", 5.0, "seconds between progress logs (0: none)",
                                     min_value=0.0),
        }

    def __init__(self, *, context=None, bus: LocalBus | None = None) -> None:
        # No /rosout: the final counts are logged after the context is shut down, when a rosout
        # publisher could only fail; the console log is the recorder's report.
        super().__init__(NODE_NAME, context=context, enable_rosout=False)
        p = self.read_parameters(self)
        self.config = RecorderConfig(flush_period=p["flush_period"], output=p["output"],
                                     topics=parse_topics(p["topics"], p["latched"]), storage=p["storage"],
                                     queue_depth=p["queue_depth"], status_period=p["status_period"])
        if bus is None:  # composed in loop_node (a bus): the loop checks them against all its nodes
            warn_unknown_parameters(self)
        classes = {spec.name: message_class(spec.msgtype) for spec in self.config.topics}
        self.writer = BagWriterThread(self.config, self.get_logger())
        self._closed = False
        try:
            for spec in self.config.topics:
                loop_subscription(self, classes[spec.name], spec.name, self._callback(spec.name),
                                  subscription_qos(spec, self.config.queue_depth), bus, raw=True)
        except BaseException:
            self.finish()  # leave a closed (empty) bag rather than one without metadata
            raise
        if self.config.status_period > 0.0:
            self.create_timer(self.config.status_period, self._status)
        # the recorder's own progress line (status_period) is its periodic log: no second one
        self.diagnostics = NodeDiagnostics(self, self.health, log_period=0.0)
        self.get_logger().info(f"recording {len(self.config.topics)} topics to {self.config.output} "
                               f"({self.config.storage}): {[s.name for s in self.config.topics]}")

    def _callback(self, topic: str):
        put = self.writer.put

        def on_message(data: bytes) -> None:
            put(topic, time.time_ns(), data)

        return on_message

    def _status(self) -> None:
        self.get_logger().info(f"status: received={sum(self.writer.received.values())} "
                               f"written={sum(self.writer.written.values())} "
                               f"on_disk={sum(self.writer.durable.values())} pending={self.writer.pending}")

    def health(self) -> Health:
        w = self.writer
        received = sum(w.received.values())
        level, message = (ERROR, f"not writing: {w.error}") if w.error else (OK, f"recording to {self.config.output}")
        return Health(level=level, message=message, waiting_for="messages" if not received else "nothing",
                      samples=received, values={"written": sum(w.written.values()), "on disk": sum(w.durable.values()),
                                                "pending": w.pending, "flushes": w.flushes, "deadline misses": 0,
                                                "dropped": 0, "rejected": 0})

    def on_exit(self) -> int:
        """The runner's exit hook: close the bag (:meth:`finish`)."""
        return self.finish()

    def finish(self) -> int:
        """Flush and close the bag, log the counts; returns the exit code (0, or 1 on write errors)."""
        if self._closed:
            return 1 if self.writer.error else 0
        self._closed = True
        self.writer.close()
        counts = ", ".join(f"{t}: {n}" for t, n in self.writer.durable.items())
        total = sum(self.writer.durable.values())
        if self.writer.error:
            lost = sum(self.writer.received.values()) - total
            self.get_logger().error(f"bag {self.config.output} not closed after an error ({self.writer.error}); "
                                    f"the file holds the {total} messages flushed before it ({counts}), "
                                    f"{lost} received messages are not in it; read_bag reads it as a partial bag")
            return 1
        self.get_logger().info(f"bag {self.config.output} closed: {total} messages ({counts})")
        return 0


def main(args=None) -> int:
    """Entry point (``recorder_node``); returns the process exit code.

    0 after SIGINT/SIGTERM with the bag closed, 1 on a write error, 2 on a configuration error
    (one line on stderr, no traceback). Run by the nodes' one runner (:func:`.runner.run_node`):
    signals only set a flag, so nothing interrupts the draining of the queue and the closing of
    the bag (``on_exit``), and a hanging DDS teardown afterwards is cut short by its watchdog.
    """
    return run_node(NODE_NAME, RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
