"""Names and channels of a closed loop: which plant inputs the controller drives, which outputs it measures.

Names come from the plant's model document (``signals.inputs``, ``signals.outputs``,
``signals.states``, ``parameters[i].name``; docs/document-format.md). A document without them gets
the defaults of :func:`default_names`: one input ``F_u`` and one output ``y`` (the loop's names
since the first release), otherwise ``u_1..u_nu`` and ``y_1..y_ny``; states ``x_1..x_nx``. The
built-in benchmark keeps its names: ``F_u``, ``y`` and the masses ``m_1..m_N`` (position and
velocity of each).

A loop (:class:`LoopChannels`) measures some of the plant's outputs (``measured_outputs``; default
all) and drives some of its inputs (``control_inputs``; default all); the other inputs are held at
zero (e.g. the road and noise inputs of the quarter car, whose road step is started as an initial
state). The controller's input is, per measured channel (registry :data:`CONTROLLER_INPUTS`):

- ``error``: ``e = r - y`` (the paper's tracking loop, the mixed-sensitivity route);
- ``measurement``: ``e = y - r``, i.e. the measurement itself about the setpoint ``r`` (controllers
  of the generalized-plant route, ``u = K y`` as in ``hinfsyn``; with ``r = 0`` exactly the loop
  the controller was designed for).

Reference names: ``r`` for one measured output, else ``r_<output name>`` per measured output.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from .errors import ConfigError
from .sources import BenchmarkSource, ModelSource

__all__ = ["CONTROLLER_INPUTS", "SignalNames", "LoopChannels", "default_names", "source_signal_names"]


def _error(r: np.ndarray, y: np.ndarray) -> np.ndarray:
    return r - y


def _measurement(r: np.ndarray, y: np.ndarray) -> np.ndarray:
    return y - r


#: Registry: what the controller's input is, from the reference r_k and the measurement y_k.
CONTROLLER_INPUTS: Mapping[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = MappingProxyType(
    {"error": _error, "measurement": _measurement})


@dataclass(frozen=True)
class SignalNames:
    """The plant's names: inputs, outputs, states, scheduling parameters.

    ``split_state``: the benchmark's states are positions and velocities of the masses named in
    ``states`` (``/lpv/state`` carries ``position`` and ``velocity``); otherwise one name per state.
    """

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    states: tuple[str, ...]
    parameters: tuple[str, ...]
    split_state: bool = False


def default_names(nu: int, ny: int, nx: int) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """Input, output and state names of a document that has none (module docstring)."""
    inputs = ("F_u",) if nu == 1 else tuple(f"u_{i + 1}" for i in range(nu))
    outputs = ("y",) if ny == 1 else tuple(f"y_{i + 1}" for i in range(ny))
    return inputs, outputs, tuple(f"x_{i + 1}" for i in range(nx))


def source_signal_names(source: ModelSource) -> SignalNames:
    """The names of the plant of ``source`` (the benchmark's, or its document's with defaults)."""
    if isinstance(source, BenchmarkSource):
        system = source.load()
        return SignalNames(inputs=("F_u",), outputs=("y",), states=tuple(f"m_{i + 1}" for i in range(system.nx // 2)),
                           parameters=system.parameter_names, split_state=True)
    from .document import load_system

    doc = load_system(source.path)
    s = doc.system
    inputs, outputs, states = default_names(s.nu, s.ny, s.nx)
    return SignalNames(inputs=doc.input_names or inputs, outputs=doc.output_names or outputs,
                       states=doc.state_names or states, parameters=s.parameter_names)


def _select(what: str, chosen: Sequence[str], names: tuple[str, ...]) -> tuple[int, ...]:
    if not chosen:
        return tuple(range(len(names)))
    chosen = tuple(chosen)
    unknown = [c for c in chosen if c not in names]
    if unknown or len(set(chosen)) != len(chosen):
        raise ConfigError(f"{what}: {list(chosen)} must be distinct names among the plant's {list(names)}"
                          + (f" (unknown: {unknown})" if unknown else ""))
    return tuple(sorted(names.index(c) for c in chosen))  # the plant's order


@dataclass(frozen=True)
class LoopChannels:
    """The loop's channels over a plant's names (module docstring); built by :meth:`select`."""

    names: SignalNames
    control_index: tuple[int, ...]
    measurement_index: tuple[int, ...]
    controller_input: str = "error"

    @classmethod
    def select(cls, names: SignalNames, *, control_inputs: Sequence[str] = (), measured_outputs: Sequence[str] = (),
               controller_input: str = "error") -> LoopChannels:
        """Channels by name (empty: all); a :class:`ConfigError` naming the parameter otherwise."""
        if controller_input not in CONTROLLER_INPUTS:
            raise ConfigError(f"controller_input: must be one of {list(CONTROLLER_INPUTS)}, got {controller_input!r}")
        return cls(names=names, control_index=_select("control_inputs", control_inputs, names.inputs),
                   measurement_index=_select("measured_outputs", measured_outputs, names.outputs),
                   controller_input=controller_input)

    @property
    def controls(self) -> tuple[str, ...]:
        """Names of the inputs on ``/lpv/control`` (plant order)."""
        return tuple(self.names.inputs[i] for i in self.control_index)

    @property
    def measurements(self) -> tuple[str, ...]:
        """Names of the outputs on ``/lpv/measurement`` (plant order)."""
        return tuple(self.names.outputs[i] for i in self.measurement_index)

    @property
    def references(self) -> tuple[str, ...]:
        """Names on ``/lpv/reference``: ``r``, or ``r_<output>`` per measured output."""
        m = self.measurements
        return ("r",) if len(m) == 1 else tuple(f"r_{n}" for n in m)

    @property
    def all_inputs(self) -> bool:
        return len(self.control_index) == len(self.names.inputs)

    @property
    def all_outputs(self) -> bool:
        return len(self.measurement_index) == len(self.names.outputs)

    def to_dict(self) -> dict:
        return {"controls": list(self.controls), "measurements": list(self.measurements),
                "references": list(self.references), "controller_input": self.controller_input}
