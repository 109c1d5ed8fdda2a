"""The controller node's accepted documents and the switch between them while the loop runs.

Every accepted controller document (topic, ``controller_files``, ``persist_file``) is kept under its
key: the ``design_model`` of its provenance (``full``, ``reduced``, ``modal``), else its content
hash. The parameter ``active_controller`` (not read-only) selects one: empty means the latest
accepted document (the behaviour without switching). A change while the loop runs takes effect at
the next sample the node computes (a sample boundary): the new controller's state is initialised
so that its output at that sample equals what the old one would have output
(:func:`~lpv_reduction_ros.core.simulation.bumpless_state`), the watchdog is cleared, and the switch
is logged, counted in the diagnostics and published on ``/lpv/controller_switch`` (std_msgs/String,
JSON ``{"k", "t", "from", "to", "from_sha256", "to_sha256"}``, RELIABLE, TRANSIENT_LOCAL, depth 10;
recorded by the recorder by default). ``simulate_switched_loop`` of core/simulation.py computes the
same run offline.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.steppers import bumpless_state
from .controller_guard import AcceptedController

__all__ = ["TOPIC_SWITCH", "SWITCH_QOS", "controller_key", "ControllerLibrary", "Switch"]

TOPIC_SWITCH = "/lpv/controller_switch"
SWITCH_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


def controller_key(accepted: AcceptedController) -> str:
    """The key of an accepted document: its provenance ``design_model``, else its content hash."""
    named = accepted.document.provenance.get("design_model")
    return named if isinstance(named, str) and named else accepted.sha256


@dataclass(frozen=True)
class Switch:
    """A switch done at sample ``k``: keys and content hashes of both documents."""

    k: int
    t_ns: int
    old: str
    new: str
    old_sha256: str
    new_sha256: str

    def to_json(self) -> str:
        return json.dumps({"k": self.k, "t": self.t_ns / 1e9, "from": self.old, "to": self.new,
                           "from_sha256": self.old_sha256, "to_sha256": self.new_sha256})


class ControllerLibrary:
    """Accepted documents by key, the selection, and a pending switch (module docstring)."""

    def __init__(self, selected: str = "") -> None:
        self.documents: dict[str, AcceptedController] = {}
        self.selected = selected
        self.pending: str = ""
        self.latest: str = ""
        self.switches: list[Switch] = []

    def add(self, accepted: AcceptedController) -> tuple[str, bool]:
        """Keep ``accepted``; ``(key, controls)``: whether it should control now (selected, or no selection)."""
        key = controller_key(accepted)
        self.documents[key] = accepted
        self.latest = key
        return key, not self.selected or self.selected == key

    def check(self, key: str) -> str:
        """Empty if ``key`` can be selected, else why not."""
        if key and key not in self.documents:
            return f"no accepted controller document {key!r} (have {sorted(self.documents)})"
        return ""

    def switch_state(self, old: AcceptedController | None, xk_old: np.ndarray, new: AcceptedController, e: np.ndarray,
                     rho: np.ndarray, *, tripped: bool) -> np.ndarray:
        """The new controller's state at the switch (bumpless; zero after a tripped watchdog or without an old one)."""
        if old is None or tripped:
            return np.zeros(new.document.system.nx)
        return bumpless_state(old.stepper, xk_old, new.stepper, e, rho)


class SwitchingMixin:
    """The controller node's part of switching (needs ``library``, ``active``, ``xk``, ``guard``,
    ``counts``, ``pub_switch``, ``ts_ns``; module docstring)."""

    def _on_parameters(self, params):
        from rcl_interfaces.msg import SetParametersResult

        for p in params:
            if p.name != "active_controller":
                continue
            key = str(p.value)
            reason = self.library.check(key)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            self.library.selected = key
            target = key or self.library.latest
            if not target or (self.active is not None and controller_key(self.active) == target):
                self.library.pending = ""
            elif not self.counts["samples"]:
                self._control_with(self.library.documents[target], how=f"selected ({target})")  # before the loop: zero state
            else:
                self.library.pending = target
                self.get_logger().info(f"switch to controller {target!r} requested: at the next sample")
        return SetParametersResult(successful=True)

    def _switch(self, k: int, e: np.ndarray, rho: np.ndarray) -> None:
        """The pending switch, at sample ``k`` (before its control is computed)."""
        key = self.library.pending
        self.library.pending = ""
        new = self.library.documents[key]
        old = self.active
        xk = self.library.switch_state(old, self.xk, new, e, rho, tripped=self.guard.tripped)
        switch = Switch(k=k, t_ns=k * self.ts_ns, old=controller_key(old) if old is not None else "",
                        new=key, old_sha256=old.sha256 if old is not None else "", new_sha256=new.sha256)
        self.active, self.xk = new, xk
        self.guard.reset()
        self.library.switches.append(switch)
        from std_msgs.msg import String

        msg = String()
        msg.data = switch.to_json()
        self.pub_switch.publish(msg)
        self.get_logger().info(f"switched controller {switch.old!r} -> {key!r} at k={k} (t={k * self.ts_ns / 1e9:.9g} s), "
                               f"bumpless: state of {new.document.system.nx} initialised to match the old output")
