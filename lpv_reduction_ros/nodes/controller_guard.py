"""The controller node's last line of defence (issue 13), in the manner of ros2_control's manager.

- :class:`ControllerContract` and :func:`validate_controller_text`: a document is accepted only if it
  is a valid document within the controller limits, carries a matching content hash (and, with a
  key, a valid HMAC signature), and is compatible with the loop: kind ``controller``, one input
  per measurement and one output per control (with the loop's names where it names them), the
  loop's scheduling names, parameter ranges that cover the scheduling ranges,
  and a discretisation at the sample time that is finite and stable (spectral radius at most
  ``1 + stability_margin``, so integrators are allowed) on a grid of the scheduling box, unless
  the contract allows open-loop unstable controllers.
- :class:`OutputGuard`: every output is checked before it is published (finite, within the output
  limit) and so is the next controller state (finite, norm within the state limit). The first
  violation trips the guard: from then on the safe output is published, the node says so once,
  and the guard stays tripped until a new controller is accepted or a new plant run starts.
- :func:`persist_document` / :func:`restore_document`: the last accepted document, written
  atomically, read back at start.

No rclpy here: the node (controller_node.py) owns topics and logging.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.document import SystemDocument, atomic_write_text, system_from_dict
from ..core.document_limits import DocumentLimits, parse_strict_json
from ..core.errors import DocumentError, LPVError
from ..core.integrity import check_integrity
from ..core.steppers import ControllerStepper

__all__ = ["ControllerContract", "validate_controller_text", "scheduling_grid", "OutputGuard",
           "persist_document", "restore_document", "AcceptedController"]

#: Grid of the stability check: this many points per parameter up to 3 parameters, else vertices.
GRID_POINTS = 5
MAX_GRID = 125


@dataclass(frozen=True)
class ControllerContract:
    """What the loop requires of a controller document (see the module docstring).

    Attributes
    ----------
    parameter_names : tuple of str
        Scheduling names, in the order of ``/lpv/scheduling``.
    scheduling_ranges : tuple of (float, float)
        Range of each scheduling parameter, in the same order.
    sample_time : float
        Ts [s] of the loop.
    allow_unstable : bool
        Accept a controller whose discretisation is not stable (e.g. a deliberately unstable
        compensator); the divergence watchdog still guards the loop.
    stability_margin : float
        Spectral radius limit ``1 + stability_margin`` (an integrator has radius exactly 1).
    max_states : int
        Largest controller order accepted online (bounds the work of this check).
    max_abs_entry : float
        Largest matrix entry magnitude.
    key : bytes, optional
        HMAC key; when set, documents must be signed with it.
    input_names, output_names : tuple of str
        The loop's measurements and controls (the controller's input and output counts). A
        document that names its outputs must name them so; one that names its inputs must name
        the measurements when ``controller_input`` is ``measurement`` (with ``error`` its inputs
        are errors, whatever their names).
    controller_input : str
        ``error`` or ``measurement`` (core/loop_signals.py).
    """

    parameter_names: tuple[str, ...]
    scheduling_ranges: tuple[tuple[float, float], ...]
    sample_time: float
    allow_unstable: bool = False
    stability_margin: float = 1e-6
    max_states: int = 200
    max_abs_entry: float = 1e12
    key: bytes | None = None
    input_names: tuple[str, ...] = ("y",)
    output_names: tuple[str, ...] = ("F_u",)
    controller_input: str = "error"

    def __post_init__(self) -> None:
        if len(self.scheduling_ranges) != len(self.parameter_names):
            raise ValueError("scheduling_ranges: one range per parameter name is needed")

    @property
    def limits(self) -> DocumentLimits:
        return DocumentLimits(max_bytes=16 * 2 ** 20, max_states=self.max_states, max_abs_entry=self.max_abs_entry)


def scheduling_grid(ranges: tuple[tuple[float, float], ...]) -> list[np.ndarray]:
    """Points of the scheduling box for the stability check (at most :data:`MAX_GRID`)."""
    k = len(ranges)
    if k == 0:
        return [np.zeros(0)]
    if GRID_POINTS ** k <= MAX_GRID:
        axes = [np.linspace(lo, hi, GRID_POINTS) for lo, hi in ranges]
        return [np.array(p) for p in itertools.product(*axes)]
    centre = np.array([0.5 * (lo + hi) for lo, hi in ranges])
    if 2 ** k < MAX_GRID:
        return [centre] + [np.array(p) for p in itertools.product(*ranges)]
    rng = np.random.default_rng(0)  # fixed: the same document gets the same verdict every time
    picks = rng.integers(0, 2, size=(MAX_GRID - 1, k))
    return [centre] + [np.array([ranges[j][b] for j, b in enumerate(row)]) for row in picks]


@dataclass(frozen=True)
class AcceptedController:
    """A validated controller: its document, its stepper, and the content hash it was checked with."""

    document: SystemDocument
    stepper: ControllerStepper
    sha256: str

    @property
    def label(self) -> str:
        return f"{self.document.name or 'unnamed'} (sha256 {self.sha256[:12]})"


def validate_controller_text(text, contract: ControllerContract, *, u_limits=None) -> AcceptedController:
    """Parse, check and prepare a controller document for this loop (module docstring).

    Raises
    ------
    DocumentError
        With a message naming the first problem found. Nothing else escapes for any text.
    """
    data = parse_strict_json(text, limits=contract.limits, what="controller document")
    doc = system_from_dict(data, limits=contract.limits)
    if not isinstance(data.get("integrity"), dict):
        raise DocumentError("integrity: missing; the controller node accepts only documents that carry their "
                            "content hash (every writer of this package adds it)")
    sha = check_integrity(data, key=contract.key)
    system = doc.system
    if doc.kind != "controller":
        raise DocumentError(f"kind: expected 'controller', got {doc.kind!r}")
    n_in, n_out = len(contract.input_names), len(contract.output_names)
    if system.nu != n_in or system.ny != n_out:
        what = "e = r - y" if contract.controller_input == "error" else "the measurements"
        raise DocumentError(f"dimensions: the loop needs a controller with {n_in} input(s) ({what} of "
                            f"{list(contract.input_names)}) and {n_out} output(s) ({list(contract.output_names)}), "
                            f"got nu={system.nu}, ny={system.ny}")
    if doc.output_names and tuple(doc.output_names) != tuple(contract.output_names):
        raise DocumentError(f"signals.outputs: the controller outputs {list(doc.output_names)}, the loop's controls are "
                            f"{list(contract.output_names)}")
    if (contract.controller_input == "measurement" and doc.input_names
            and tuple(doc.input_names) != tuple(contract.input_names)):
        raise DocumentError(f"signals.inputs: the controller reads {list(doc.input_names)}, the loop measures "
                            f"{list(contract.input_names)}")
    names = tuple(contract.parameter_names)
    if sorted(system.parameter_names) != sorted(names):
        raise DocumentError(f"parameters: the controller is scheduled by {list(system.parameter_names)}, "
                            f"the loop's scheduling names are {list(names)}")
    for i, p in enumerate(system.parameters):
        lo, hi = contract.scheduling_ranges[names.index(p.name)]
        tol = 1e-12 * max(1.0, abs(lo), abs(hi))
        if p.lo > lo + tol or p.hi < hi - tol:
            raise DocumentError(f"parameters[{i}]: the controller's range of {p.name!r} [{p.lo!r}, {p.hi!r}] does not "
                                f"cover the scheduling range [{lo!r}, {hi!r}] (it could not be evaluated there)")
    try:
        stepper = ControllerStepper(system, sample_time=contract.sample_time, scheduling_names=names,
                                    u_limits=u_limits)
        system.check_well_posed()
        worst = 0.0
        for rho in scheduling_grid(contract.scheduling_ranges):
            Ad, Bd, C, D = stepper.matrices(rho)
            if not all(np.all(np.isfinite(M)) for M in (Ad, Bd, C, D)):
                raise DocumentError(f"discretisation: non-finite matrices at rho={rho.tolist()} (Ts={contract.sample_time})")
            radius = float(np.max(np.abs(np.linalg.eigvals(Ad)))) if Ad.size else 0.0
            if radius > worst:
                worst, worst_rho = radius, rho
        if worst > 1.0 + contract.stability_margin and not contract.allow_unstable:
            raise DocumentError(
                f"discretisation: unstable at rho={worst_rho.tolist()} (spectral radius {worst:.6g} of Ad at "
                f"Ts={contract.sample_time} s exceeds 1 + {contract.stability_margin:g}); set allow_unstable to "
                "accept an open-loop unstable controller")
    except DocumentError:
        raise
    except (LPVError, ArithmeticError, np.linalg.LinAlgError, ValueError) as exc:
        raise DocumentError(f"controller cannot be evaluated on the scheduling range: {exc}") from exc
    return AcceptedController(document=doc, stepper=stepper, sha256=sha)


class OutputGuard:
    """Checks every output and next state; trips once to the safe output (module docstring).

    Parameters
    ----------
    output_limit, state_limit : float
        Largest ``|u|`` and ``||xk||`` (2-norm) of a healthy loop.
    safe_output : float
        What is published while tripped.
    """

    def __init__(self, *, output_limit: float, state_limit: float, safe_output: float, n_outputs: int = 1) -> None:
        for name, value in (("output_limit", output_limit), ("state_limit", state_limit)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a positive finite number, got {value}")
        if not (math.isfinite(safe_output) and abs(safe_output) <= output_limit):
            raise ValueError(f"safe_output: must be finite and within the output limit, got {safe_output}")
        self.output_limit = float(output_limit)
        self.state_limit = float(state_limit)
        self.safe = np.full(int(n_outputs), float(safe_output))
        self.reason = ""
        self._u2 = self.output_limit ** 2
        self._x2 = self.state_limit ** 2

    @property
    def tripped(self) -> bool:
        return bool(self.reason)

    def reset(self) -> None:
        self.reason = ""

    def fault(self, u: np.ndarray, x_next: np.ndarray) -> str:
        """Empty if ``u`` and ``x_next`` are healthy, else why not.

        On the loop's hot path: one dot product each decides (NaN and overflow fail the
        comparison; several times cheaper than isfinite + norm). Overflow in them needs entries
        beyond about 1e154, out of reach while the state was within its limit a sample before and
        the controller's entries are within 1e12. The reason is worked out only for a fault.
        """
        if float(u @ u) <= self._u2 and float(x_next @ x_next) <= self._x2:
            return ""
        with np.errstate(over="ignore", invalid="ignore"):
            return self._reason(u, x_next)

    def _reason(self, u: np.ndarray, x_next: np.ndarray) -> str:
        if not np.all(np.isfinite(u)):
            return f"non-finite output u={u.tolist()}"
        if np.max(np.abs(u)) > self.output_limit:
            return f"output |u|={float(np.max(np.abs(u))):.6g} beyond the output limit {self.output_limit:g}"
        if not np.all(np.isfinite(x_next)):
            return "non-finite controller state"
        norm = float(np.linalg.norm(x_next))
        if norm > self.state_limit:
            return f"controller state norm {norm:.6g} beyond the state limit {self.state_limit:g}"
        return ""

    def trip(self, reason: str) -> bool:
        """Record ``reason``; True the first time (the caller logs it once)."""
        first = not self.reason
        if first:
            self.reason = reason
        return first


def persist_document(path: str, text: str) -> None:
    """Write the accepted document atomically (temporary file, fsync, rename)."""
    atomic_write_text(path, text)


def restore_document(path: str) -> str | None:
    """The persisted document text, or None when there is none. Raises OSError if unreadable."""
    p = Path(path)
    if not p.exists():
        return None
    data = p.read_bytes()
    if len(data) > 16 * 2 ** 20:
        raise DocumentError(f"{path}: {len(data)} bytes exceed the controller document limit")
    return data.decode("utf-8", errors="strict")
