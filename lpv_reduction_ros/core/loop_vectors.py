"""Recorded MIMO loops: every channel of the loop topics under the names the messages carry.

:func:`~.bags.load_loop_run` reads the paper's SISO loop (joints ``y``, ``F_u``, ``r``). A loop run
from a user's model document (docs/topics.md, core/loop_signals.py) carries vectors: the
measurement's positions under the measured outputs' names, the control's efforts under the
controls' names, the references' positions under the reference names. :func:`load_loop_vectors`
reads them all (paired by exact stamp, as the nodes stamp sample k with the same t_k);
:func:`check_same_channels` refuses two runs whose names differ (:class:`~.errors.ChannelNamesError`,
naming the topic and both name lists); :func:`channel_differences` gives the RMS and maximum
difference of every channel on the common stamps.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .bags import JOINT_STATE, LOOP_TOPICS, read_bag
from .errors import BagError, ChannelNamesError
from .metrics import align_on_stamps

__all__ = ["ROLES", "LoopVectors", "load_loop_vectors", "check_same_channels", "ChannelDifference",
           "channel_differences", "is_paper_loop"]

#: The vector roles of a loop run: (role, topic role, JointState field).
ROLES = (("y", "measurement", "position"), ("u", "control", "effort"), ("r", "reference", "position"))

#: The joint names of the paper's SISO loop.
PAPER_NAMES = {"y": ("y",), "u": ("F_u",), "r": ("r",)}


@dataclass(frozen=True, eq=False)
class LoopVectors:
    """One recorded loop with every channel: ``t`` (N,), ``y`` (N, ny), ``u`` (N, nu), ``r`` (N, nr),
    ``rho`` (N, p) and the names of every column (``names[role]``, role in y, u, r, rho)."""

    label: str
    source: str
    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    r: np.ndarray
    rho: np.ndarray
    names: Mapping[str, tuple[str, ...]]

    def __post_init__(self) -> None:
        n = self.t.shape[0]
        for role in ("y", "u", "r", "rho"):
            arr, names = getattr(self, role), self.names.get(role, ())
            if arr.ndim != 2 or arr.shape != (n, len(names)):
                raise BagError(f"run {self.label!r}: {role} has shape {arr.shape}, expected ({n}, {len(names)})")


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
    roles = dict(LOOP_TOPICS)
    if topics:
        unknown = set(topics) - set(roles)
        if unknown:
            raise BagError(f"topics: unknown role(s) {sorted(unknown)}; roles are {sorted(roles)}")
        roles.update(topics)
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
