"""Health of every node: ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` and a periodic log line.

Each node gives a ``status()`` callable returning :class:`Health` (level, one-line message, what it
is waiting for, and its counters); :class:`NodeDiagnostics` adds the loop rate (the node's sample
counter over the last period), publishes one ``DiagnosticStatus`` named after the node about once
a second, and logs ``status: ...`` in one line every ``log_period`` seconds (about 10 s) while the
node runs. Keys are documented in docs/topics.md ("Diagnostics").
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["TOPIC_DIAGNOSTICS", "DIAGNOSTICS_QOS", "OK", "WARN", "ERROR", "Health", "NodeDiagnostics"]

TOPIC_DIAGNOSTICS = "/diagnostics"
DIAGNOSTICS_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
OK, WARN, ERROR = 0, 1, 2
_LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR"}


@dataclass(frozen=True)
class Health:
    """What a node reports: ``level`` (OK, WARN, ERROR), ``message``, ``waiting_for`` and ``values``."""

    level: int
    message: str
    waiting_for: str
    samples: int
    values: dict = field(default_factory=dict)


class NodeDiagnostics:
    """Publishes ``node``'s :class:`Health` on /diagnostics every ``period`` s; logs it every ``log_period`` s.

    Parameters
    ----------
    node : rclpy Node
    status : callable returning Health
        Called from the node's executor (no locking needed).
    period, log_period : float
        Seconds between diagnostics messages and between log lines (0: no log line).
    """

    def __init__(self, node: Node, status: Callable[[], Health], *, period: float = 1.0, log_period: float = 10.0) -> None:
        self.node = node
        self.status = status
        self.log_period = float(log_period)
        self.pub = node.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.hardware_id = socket.gethostname()
        self.name = node.get_fully_qualified_name().lstrip("/")
        now = time.monotonic()
        self._last = (now, 0)
        self._last_log = now
        self.published = 0
        node.create_timer(period, self.publish)

    def snapshot(self) -> tuple[Health, float]:
        """The node's health now and its sample rate since the previous call [1/s]."""
        health = self.status()
        now = time.monotonic()
        t0, n0 = self._last
        rate = (health.samples - n0) / (now - t0) if now > t0 else 0.0
        self._last = (now, health.samples)
        return health, rate

    def publish(self) -> None:
        health, rate = self.snapshot()
        values = {"loop rate [1/s]": f"{rate:.1f}", "samples": str(health.samples), "waiting for": health.waiting_for,
                  **{k: str(v) for k, v in health.values.items()}}
        status = DiagnosticStatus()
        status.level = bytes([health.level])
        status.name = self.name
        status.message = health.message
        status.hardware_id = self.hardware_id
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.status = [status]
        self.pub.publish(msg)
        self.published += 1
        now = time.monotonic()
        if self.log_period > 0 and now - self._last_log >= self.log_period:
            self._last_log = now
            text = ", ".join(f"{k}={v}" for k, v in values.items())
            self.node.get_logger().info(f"status {_LEVEL_NAMES.get(health.level, health.level)}: {health.message}; {text}")
