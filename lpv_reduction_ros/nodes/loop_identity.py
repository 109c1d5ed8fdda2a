"""Loop integrity: run identities in ``header.frame_id``, control-source locking, publisher watch.

Without DDS security (Fast DDS in these wheels is built without it) anyone on the domain can
publish on any topic; these checks make the loop robust against mistakes (a second reduction node,
a stale controller of an earlier plant run, a test publisher) and against blind injection, not
against an attacker who reads the topics and imitates them (docs/reliability.md; the route to that
is SROS2 in a full ROS 2 install).

Identities (``header.frame_id`` of every loop message):

- plant: ``<run>``, a random id drawn at start; a restarted plant is a new run;
- controller: ``<run>/<instance>``: the plant run it answers and its own random instance id;
- scheduling source: ``scheduling/<instance>`` (rho and r are functions of ``t_k`` alone, so they
  need no plant run).
"""

from __future__ import annotations

import time
import uuid

from rclpy.node import Node

__all__ = ["new_instance_id", "control_frame_id", "split_control_frame_id", "ControlSourceLock", "PublisherWatch"]


def new_instance_id() -> str:
    """A random 12-hex-digit id (run or instance)."""
    return uuid.uuid4().hex[:12]


def control_frame_id(run: str, instance: str) -> str:
    return f"{run}/{instance}"


def split_control_frame_id(frame_id: str) -> tuple[str, str]:
    """``(run, instance)`` of a control message's frame_id (empty strings when malformed)."""
    run, sep, instance = frame_id.partition("/")
    return (run, instance) if sep else ("", "")


class ControlSourceLock:
    """Which controller instance the plant takes controls from.

    The first instance whose control for a requested sample arrives is locked in. Another
    instance takes over only when the locked one has been silent (no control of any sample) for
    ``takeover_after`` seconds while the plant waits (it was killed or restarted); until then
    the other instance's controls are rejected. A second publisher next to a live controller is
    therefore never applied.
    """

    def __init__(self, takeover_after: float) -> None:
        self.takeover_after = float(takeover_after)
        self.instance = ""
        self.last_heard = 0.0

    def heard(self, instance: str, now: float) -> None:
        """A control of any sample arrived from ``instance`` (called for stale ones too)."""
        if instance and instance == self.instance:
            self.last_heard = now

    def accept(self, instance: str, now: float) -> tuple[bool, str]:
        """``(accepted, note)`` for a control of the requested sample; ``note`` (to be logged) is
        non-empty when the lock changed."""
        if not instance:
            return False, ""
        if not self.instance:
            self.instance, self.last_heard = instance, now
            return True, f"taking controls from controller instance {instance}"
        if instance == self.instance:
            self.last_heard = now
            return True, ""
        silent = now - self.last_heard
        if silent >= self.takeover_after:
            old, self.instance, self.last_heard = self.instance, instance, now
            return True, (f"controller instance {old} silent for {silent:.2f} s; taking controls from "
                          f"instance {instance}")
        return False, ""

    def reset(self) -> None:
        self.instance = ""


class PublisherWatch:
    """Reports, once per change, when a topic has more than one publisher (a timer on ``node``).

    DDS keeps a killed process's endpoints until their lease expires, so a restart can show two
    publishers for a while; the report says so.
    """

    def __init__(self, node: Node, topic: str, *, period: float = 1.0, what: str = "") -> None:
        self.node = node
        self.topic = topic
        self.what = what or topic
        self.last: tuple[str, ...] = ()
        self.reports = 0
        self.max_seen = 0
        node.create_timer(period, self.check)

    def check(self) -> None:
        try:
            infos = self.node.get_publishers_info_by_topic(self.topic)
        except Exception:  # noqa: BLE001 - the graph is unavailable during shutdown
            return
        names = tuple(sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos))
        self.max_seen = max(self.max_seen, len(names))
        if len(names) > 1 and names != self.last:
            self.reports += 1
            self.node.get_logger().warning(
                f"{len(names)} publishers on {self.topic} ({', '.join(names)}): {self.what} "
                "(a killed publisher stays listed until its DDS lease expires)")
        elif len(names) <= 1 < len(self.last):
            self.node.get_logger().info(f"one publisher on {self.topic} again")
        self.last = names


class Throttle:
    """At most one log line per ``period`` seconds per key (counts are kept by the caller)."""

    def __init__(self, period: float = 2.0) -> None:
        self.period = period
        self.last: dict[str, float] = {}

    def __call__(self, key: str) -> bool:
        now = time.monotonic()
        if now - self.last.get(key, -1e18) >= self.period:
            self.last[key] = now
            return True
        return False
