"""Composed loop: plant, scheduling, controller (and optionally recorder, reduction) nodes in ONE process.

The same Node classes as the separate executables (``plant_node``, ``scheduling_node``,
``controller_node``, ``recorder_node``, ``reduction_node``), with the same node names, parameter
files, topics and messages, spun by one executor in one process (the ROS 2 answer to a fast loop:
composition; docs/topics.md, "Composed loop"). Between the nodes of the process the loop topics
are delivered in-process (nodes/local_bus.py, like rclcpp's intra-process communication), and
published on DDS whenever another subscriber is matched, so other processes can subscribe, record,
or replace one of the nodes (e.g. run ``loop_node`` without the controller and a
``controller_node`` elsewhere: the plant then subscribes ``/lpv/control`` over DDS).

Which nodes run is the parameter ``nodes`` of the ``loop_node`` section (or
``-p loop_node:nodes:=[...]``); every other parameter is read by each node from its own section
of the parameter files (``plant_node:``, ``scheduling_node:``, ...), exactly as for the separate
executables. A global ``-p name:=value`` reaches every node; ``-p plant_node:n_steps:=200``
reaches one. An override that no node of the loop declares is reported once.

The process ends when the plant has run ``n_steps`` samples (its exit code; ``n_steps: 0`` runs
for ever) or on SIGINT/SIGTERM, after every node's summary (the recorder closes its bag).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

from rclpy.exceptions import ParameterException
from rclpy.node import Node

from ..core.errors import LPVError

# Imported here, not when the loop is built: every numerical library (scipy's own OpenBLAS too) must
# be loaded before run_nodes limits BLAS to one thread (a library loaded later ignores the limit:
# one 21 x 21 expm then took 11 ms instead of 0.2 ms on the loaded 2-core machine).
from .common import (TOPIC_CLOCK, TOPIC_CONTROL, TOPIC_MEASUREMENT, TOPIC_REFERENCE, TOPIC_SCHEDULING, TOPIC_STATE, NodeConfigError)
from .runner import run_nodes
from .controller_node import ControllerNode
from .local_bus import LocalBus
from .node_help import help_text, wants_help
from .plant_node import PlantNode
from .recorder_node import RecorderNode
from .reduction_node import ReductionNode
from .scheduling_node import SchedulingNode

NODE_NAME = "loop_node"

__all__ = ["NODE_CLASSES", "LOOP_NODES", "DEFAULT_NODES", "LoopConfig", "loop_parameters", "build_loop", "main"]


#: Node name -> Node class of every node the composed loop can hold, in construction order: the
#: recorder first (its subscriptions exist before any loop message), the document producer, then
#: the loop; the plant last (it starts the samples).
NODE_CLASSES: dict[str, type[Node]] = {"recorder_node": RecorderNode, "reduction_node": ReductionNode,
                                       "scheduling_node": SchedulingNode, "controller_node": ControllerNode,
                                       "plant_node": PlantNode}
LOOP_NODES: tuple[str, ...] = tuple(NODE_CLASSES)
DEFAULT_NODES: tuple[str, ...] = ("scheduling_node", "controller_node", "plant_node")
#: The loop topics each node publishes (docs/topics.md): delivered in-process when the node is in the loop.
PUBLISHES: dict[str, tuple[str, ...]] = {
    "plant_node": (TOPIC_CLOCK, TOPIC_MEASUREMENT, TOPIC_STATE),
    "scheduling_node": (TOPIC_SCHEDULING, TOPIC_REFERENCE),
    "controller_node": (TOPIC_CONTROL,),
}


@dataclass(frozen=True)
class LoopConfig:
    """Frozen configuration of the composed loop: the nodes it runs (in construction order)."""

    nodes: tuple[str, ...]


def loop_parameters(node) -> LoopConfig:
    """Declare the ``loop_node`` parameters on ``node``; the validated :class:`LoopConfig`."""
    from rcl_interfaces.msg import ParameterDescriptor

    value = node.declare_parameter(
        "nodes", list(DEFAULT_NODES),
        ParameterDescriptor(description=f"nodes to run in this process, any of {list(LOOP_NODES)}; each reads its "
                                        "own section of the parameter files", read_only=True)).value
    names = list(value or [])
    unknown = [n for n in names if n not in LOOP_NODES]
    if unknown or not names or len(set(names)) != len(names):
        raise NodeConfigError(f"parameter nodes: need distinct names among {list(LOOP_NODES)}, got {names}")
    return LoopConfig(nodes=tuple(n for n in LOOP_NODES if n in names))


def _report_unknown(nodes: Sequence[Node]) -> None:
    """One warning for overrides that no node of the loop declares (a typo in a parameter file)."""
    for node in nodes:
        overrides = getattr(node, "_parameter_overrides", {}) or {}
        unknown = sorted(n for n in overrides if not any(other.has_parameter(n) for other in nodes))
        if unknown:
            node.get_logger().warning(f"ignoring parameters no node of this loop declares: {unknown}")


def build_loop(context, nodes: list, *, bus: LocalBus) -> None:
    """Create the loop's nodes in ``context`` (appending each to ``nodes``; :func:`.runner.run_nodes`).

    ``bus`` is configured with the loop topics of the chosen nodes first (nodes/local_bus.py).
    """
    config_node = Node(NODE_NAME, context=context)
    try:
        cfg = loop_parameters(config_node)
    finally:
        config_node.destroy_node()
    bus.configure(t for name in cfg.nodes for t in PUBLISHES.get(name, ()))
    for name in cfg.nodes:
        try:
            nodes.append(NODE_CLASSES[name](context=context, bus=bus))
        except (LPVError, ParameterException) as exc:  # name the node: several read the same files
            raise NodeConfigError(f"{name}: {exc}") from exc
    _report_unknown(nodes)
    first = nodes[0].get_logger()
    first.info(f"composed loop: {', '.join(cfg.nodes)} in one process on one executor; in-process delivery of "
               f"{sorted(bus.local_topics)} (also on DDS while another subscriber is matched)")


def main(args=None) -> int:
    """Entry point (``loop_node``); returns the process exit code."""
    if wants_help(args):
        sections = {name: cls.read_parameters for name, cls in NODE_CLASSES.items()}
        sys.stdout.write(help_text(NODE_NAME, __doc__.split("\n\n")[0], loop_parameters, sections=sections))
        return 0
    bus = LocalBus()
    return run_nodes(NODE_NAME, partial(build_loop, bus=bus), args, bus=bus)


if __name__ == "__main__":
    raise SystemExit(main())
