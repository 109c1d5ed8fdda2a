"""Recorded closed-loop runs: the paper's SISO loop (:class:`LoopRun`) and every channel of a MIMO loop
(:class:`LoopVectors`), from bags (:mod:`.bags`) or offline simulation traces.

:func:`load_loop_run` reads the paper's SISO loop (joints ``y``, ``F_u``, ``r``);
:func:`loop_run_from_trace` the same from ``LoopTrace.to_dict()`` of core/simulation.py. A loop run
from a user's model document (docs/topics.md, core/loop_signals.py) carries vectors: the
measurement's positions under the measured outputs' names, the control's efforts under the
controls' names, the references' positions under the reference names. :func:`load_loop_vectors`
reads them all; :func:`check_same_channels` refuses two runs whose names differ
(:class:`~.errors.ChannelNamesError`, naming the topic and both name lists);
:func:`channel_differences` gives the RMS and maximum difference of every channel on the common
stamps. Samples are paired by exact stamp: every node stamps sample k with the same t_k.
"""


from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .bags import JOINT_STATE, LOOP_TOPICS, JointStateSeries, read_bag
from .errors import BagError, ChannelNamesError
from .metrics import align_on_stamps

__all__ = ["LoopRun", "load_loop_run", "loop_run_from_trace", "ROLES", "LoopVectors", "load_loop_vectors",
           "check_same_channels", "ChannelDifference", "channel_differences", "is_paper_loop", "trace_array"]

#: The vector roles of a loop run: (role, topic role, JointState field).
ROLES = (("y", "measurement", "position"), ("u", "control", "effort"), ("r", "reference", "position"))

#: The joint names of the paper's SISO loop.
PAPER_NAMES = {"y": ("y",), "u": ("F_u",), "r": ("r",)}


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _check_rows(label: str, arrays: Mapping[str, tuple[np.ndarray, tuple]]) -> None:
    """Raise BagError unless every ``arrays[name] = (array, expected shape)`` has its shape."""
    for name, (arr, shape) in arrays.items():
        if arr.shape != shape:
            raise BagError(f"run {label!r}: {name} has shape {arr.shape}, expected {shape}")


def loop_roles(topics: Mapping[str, str] | None) -> dict:
    """The loop topics by role (:data:`~.bags.LOOP_TOPICS`) with the caller's overrides, unknown roles refused."""
    roles = dict(LOOP_TOPICS)
    if topics:
        unknown = set(topics) - set(roles)
        if unknown:
            raise BagError(f"topics: unknown role(s) {sorted(unknown)}; roles are {sorted(roles)}")
        roles.update(topics)
    return roles


# ------------------------------------------------------------------------------------------------
# The paper's SISO loop


@dataclass(frozen=True, eq=False)
class _SampledRun:
    """The arrays every recorded run has on its common stamps; subclasses give the expected shapes."""

    label: str
    source: str
    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    r: np.ndarray
    rho: np.ndarray

    def _shapes(self, n: int) -> dict:
        raise NotImplementedError

    def __post_init__(self) -> None:
        n = self.t.shape[0]
        _check_rows(self.label, {role: (getattr(self, role), shape) for role, shape in self._shapes(n).items()})


@dataclass(frozen=True, eq=False)
class LoopRun(_SampledRun):
    """One closed-loop run on common sample stamps.

    Attributes
    ----------
    label : str
        Name of the run in tables and plots.
    source : str
        Where it came from (bag path or trace file).
    t : ndarray, shape (N,)
        Sample times in seconds.
    y, u, r : ndarray, shape (N,)
        Output, control and reference at those times.
    rho : ndarray, shape (N, p)
        Scheduling parameters (p = 0 when the run has none recorded).
    rho_names : tuple of str
        Names of the columns of ``rho``.
    """

    rho_names: tuple[str, ...] = ()

    def _shapes(self, n: int) -> dict:
        return {"y": (n,), "u": (n,), "r": (n,), "rho": (n, len(self.rho_names))}

    @property
    def e(self) -> np.ndarray:
        """Tracking error ``r - y``."""
        return self.r - self.y


def load_loop_run(path, *, label: str | None = None, topics: Mapping[str, str] | None = None,
                  output_name: str = "y", control_name: str = "F_u", reference_name: str = "r") -> LoopRun:
    """A closed-loop run from a bag: y, u, r (and rho if recorded) on their common stamps.

    Parameters
    ----------
    path : str or os.PathLike
        The bag.
    label : str, optional
        Name of the run (default: the bag's file name).
    topics : mapping, optional
        Overrides of :data:`LOOP_TOPICS` by role ("measurement", "control", "reference",
        "scheduling").
    output_name, control_name, reference_name : str
        Joint names of y (measurement position), u (control effort) and r (reference position).

    Returns
    -------
    LoopRun

    Raises
    ------
    BagError
        If the bag cannot be read, lacks measurement, control or reference, or the three share no
        stamp.
    """
    roles = loop_roles(topics)
    need = [roles["measurement"], roles["control"], roles["reference"]]
    contents = read_bag(path, topics=[*need, roles["scheduling"]], require=need)
    for topic in need:
        if topic not in contents.joint_states:
            raise BagError(f"{path}: {topic} is of type {contents.info.types.get(topic)}, expected {JOINT_STATE}")
    meas = contents.joint_states[roles["measurement"]]
    ctrl = contents.joint_states[roles["control"]]
    ref = contents.joint_states[roles["reference"]]
    sched = contents.joint_states.get(roles["scheduling"])
    y_all = meas.column("position", output_name)
    u_all = ctrl.column("effort", control_name)
    r_all = ref.column("position", reference_name)

    # Samples are paired by exact stamp: every node stamps sample k with the same t_k.
    common = np.intersect1d(np.intersect1d(meas.stamps_ns, ctrl.stamps_ns), ref.stamps_ns)
    if sched is not None and len(sched):
        with_rho = np.intersect1d(common, sched.stamps_ns)
        # A scheduling topic that shares no stamp is ignored rather than emptying the run.
        if with_rho.size:
            common = with_rho
        else:
            sched = None
    if common.size == 0:
        raise BagError(f"{path}: measurement, control and reference share no stamp")

    def pick(series: JointStateSeries, values: np.ndarray) -> np.ndarray:
        return values[np.searchsorted(series.stamps_ns, common)]

    if sched is not None and len(sched) and sched.position.shape[1]:
        rho = pick(sched, sched.position)
        rho_names = sched.names
    else:
        rho = np.zeros((common.size, 0))
        rho_names = ()
    run = LoopRun(label=label if label is not None else Path(path).name, source=str(path),
                  t=_readonly(common / 1e9), y=_readonly(pick(meas, y_all)), u=_readonly(pick(ctrl, u_all)),
                  r=_readonly(pick(ref, r_all)), rho=_readonly(np.ascontiguousarray(rho)), rho_names=tuple(rho_names))
    for name in ("y", "u", "r"):
        values = getattr(run, name)
        if not np.all(np.isfinite(values)):
            k = int(np.flatnonzero(~np.isfinite(values))[0])
            raise BagError(f"{path}: {name} is not finite at t = {run.t[k]!r} s")
    return run


def trace_array(data: Mapping, key: str, source: str) -> np.ndarray:
    if key not in data:
        raise BagError(f"{source}: trace has no {key!r} (keys: {sorted(data)})")
    try:
        arr = np.asarray(data[key], dtype=float)
    except (TypeError, ValueError) as err:
        raise BagError(f"{source}: trace {key!r} is not numeric ({err})") from None
    if not np.all(np.isfinite(arr)):
        raise BagError(f"{source}: trace {key!r} has non-finite values")
    return arr


def loop_run_from_trace(data: Mapping, *, label: str, source: str) -> LoopRun:
    """A run from an offline simulation trace (``LoopTrace.to_dict()`` of core/simulation.py).

    Parameters
    ----------
    data : mapping
        Holds ``t`` (N,), ``y`` and ``u`` (N,) or (N, 1), ``r`` (N,) or (N, 1), and optionally
        ``rho`` (N, p) or (N,), and ``names`` or ``parameter_names`` (p scheduling names). A mapping with the trace under
        the key ``"trace"`` is accepted too.
    label, source : str
        Name of the run and where it came from (for messages).

    Returns
    -------
    LoopRun

    Raises
    ------
    BagError
        If a signal is missing, non-numeric, non-finite or of the wrong length.
    """
    if not isinstance(data, Mapping):
        raise BagError(f"{source}: a simulation trace must be a JSON object")
    if "t" not in data and isinstance(data.get("trace"), Mapping):
        data = data["trace"]
    t = trace_array(data, "t", source).reshape(-1)
    n = t.shape[0]
    if n == 0 or np.any(np.diff(t) <= 0.0):
        raise BagError(f"{source}: trace 't' must be non-empty and strictly increasing")

    def signal(key: str) -> np.ndarray:
        arr = trace_array(data, key, source)
        if arr.ndim == 2 and arr.shape[0] == n and arr.shape[1] >= 1:
            arr = arr[:, 0]  # the paper loop is SISO: first (only) channel
        if arr.shape != (n,):
            raise BagError(f"{source}: trace {key!r} has shape {arr.shape}, expected ({n},) like 't'")
        return arr

    y, u, r = signal("y"), signal("u"), signal("r")
    if "rho" in data:
        rho = trace_array(data, "rho", source)
        rho = rho.reshape(n, 1) if rho.ndim == 1 and rho.shape[0] == n else rho
        if rho.ndim != 2 or rho.shape[0] != n:
            raise BagError(f"{source}: trace 'rho' has shape {rho.shape}, expected ({n}, p)")
    else:
        rho = np.zeros((n, 0))
    # LoopTrace.to_dict() calls the scheduling names "names"; "parameter_names" is accepted too.
    names = data.get("parameter_names", data.get("names"))
    if names is None:
        names = [f"rho_{i + 1}" for i in range(rho.shape[1])]
    if not (isinstance(names, Sequence) and len(names) == rho.shape[1] and all(isinstance(x, str) for x in names)):
        raise BagError(f"{source}: 'parameter_names' must be {rho.shape[1]} strings")
    return LoopRun(label=label, source=source, t=_readonly(t.copy()), y=_readonly(y.copy()), u=_readonly(u.copy()),
                   r=_readonly(r.copy()), rho=_readonly(np.ascontiguousarray(rho, dtype=float)), rho_names=tuple(names))


# ------------------------------------------------------------------------------------------------
# Every channel of a MIMO loop


@dataclass(frozen=True, eq=False)
class LoopVectors(_SampledRun):
    """One recorded loop with every channel: ``t`` (N,), ``y`` (N, ny), ``u`` (N, nu), ``r`` (N, nr),
    ``rho`` (N, p) and the names of every column (``names[role]``, role in y, u, r, rho)."""

    names: Mapping[str, tuple[str, ...]]

    def _shapes(self, n: int) -> dict:
        return {role: (n, len(self.names.get(role, ()))) for role in ("y", "u", "r", "rho")}


def is_paper_loop(run: LoopVectors) -> bool:
    """Whether ``run`` is the paper's SISO loop (joints y, F_u, r): compared as before, with step metrics."""
    return all(tuple(run.names[role]) == names for role, names in PAPER_NAMES.items())


def load_loop_vectors(path, *, label: str | None = None, topics: Mapping[str, str] | None = None) -> LoopVectors:
    """Every channel of measurement, control, reference (and scheduling if recorded) on their common stamps.

    Raises
    ------
    BagError
        If the bag cannot be read, lacks a loop topic, a topic's field is empty, a value is not finite,
        or the topics share no stamp.
    """
    roles = loop_roles(topics)
    need = [roles[topic_role] for _, topic_role, _ in ROLES]
    contents = read_bag(path, topics=[*need, roles["scheduling"]], require=need)
    series = {}
    for role, topic_role, field_name in ROLES:
        topic = roles[topic_role]
        if topic not in contents.joint_states:
            raise BagError(f"{path}: {topic} is of type {contents.info.types.get(topic)}, expected {JOINT_STATE}")
        s = contents.joint_states[topic]
        if getattr(s, field_name).shape[1] != len(s.names):
            raise BagError(f"{path}: {topic} carries {getattr(s, field_name).shape[1]} {field_name} values for the "
                           f"joints {list(s.names)}")
        series[role] = (s, field_name)
    common = series["y"][0].stamps_ns
    for s, _ in series.values():
        common = np.intersect1d(common, s.stamps_ns)
    sched = contents.joint_states.get(roles["scheduling"])
    if sched is not None and len(sched) and sched.position.shape[1] == len(sched.names) and sched.names:
        with_rho = np.intersect1d(common, sched.stamps_ns)
        sched = sched if with_rho.size else None  # a scheduling topic sharing no stamp is ignored (as load_loop_run)
        common = with_rho if with_rho.size else common
    else:
        sched = None
    if common.size == 0:
        raise BagError(f"{path}: measurement, control and reference share no stamp")

    def pick(s, values):
        out = np.ascontiguousarray(values[np.searchsorted(s.stamps_ns, common)], dtype=float)
        out.setflags(write=False)
        return out

    arrays = {role: pick(s, getattr(s, f)) for role, (s, f) in series.items()}
    names = {role: tuple(s.names) for role, (s, _) in series.items()}
    t = common / 1e9
    t.setflags(write=False)
    for role, arr in arrays.items():
        bad = ~np.isfinite(arr)
        if bad.any():
            k, j = (int(i[0]) for i in np.nonzero(bad))
            raise BagError(f"{path}: {role} {names[role][j]!r} is not finite at t = {t[k]!r} s")
    rho = pick(sched, sched.position) if sched is not None else np.zeros((common.size, 0))
    names["rho"] = tuple(sched.names) if sched is not None else ()
    return LoopVectors(label=label if label is not None else Path(path).name, source=str(path), t=t, rho=rho,
                       names=names, **arrays)


def check_same_channels(runs) -> None:
    """Raise :class:`ChannelNamesError` unless every run has the first run's names on every topic
    (scheduling names only where both recorded scheduling)."""
    first = runs[0]
    for run in runs[1:]:
        for role, topic_role, _ in (*ROLES, ("rho", "scheduling", "position")):
            a, b = tuple(first.names[role]), tuple(run.names[role])
            if role == "rho" and not (a and b):
                continue
            if a != b:
                raise ChannelNamesError(f"runs {first.label!r} and {run.label!r} differ in their {topic_role} names: "
                                        f"{list(a)} against {list(b)} (only loops with the same signals compare)")


@dataclass(frozen=True)
class ChannelDifference:
    """RMS and maximum of ``b - a`` of one channel on the common stamps."""

    role: str
    name: str
    n_common: int
    rms: float
    max_abs: float

    def to_dict(self) -> dict:
        return {"role": self.role, "name": self.name, "n_common": self.n_common, "rms": self.rms, "max_abs": self.max_abs}


def channel_differences(a: LoopVectors, b: LoopVectors, *, tolerance: float = 1e-6) -> tuple[ChannelDifference, ...]:
    """Every output and control channel's difference ``b - a`` on the stamps both runs share (names checked first).

    Raises
    ------
    ChannelNamesError
        If the runs' names differ.
    MetricsError
        If they share no stamp.
    """
    check_same_channels([a, b])
    ia, ib = align_on_stamps(a.t, b.t, tolerance=tolerance)
    out = []
    for role in ("y", "u"):
        d = getattr(b, role)[ib] - getattr(a, role)[ia]
        for j, name in enumerate(a.names[role]):
            col = d[:, j]
            out.append(ChannelDifference(role=role, name=name, n_common=int(ia.size), rms=math.sqrt(float(np.mean(col * col))),
                                         max_abs=float(np.max(np.abs(col)))))
    return tuple(out)
