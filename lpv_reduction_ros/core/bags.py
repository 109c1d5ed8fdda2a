"""Reading rosbag2 bags of the loop topics into numpy arrays (no rclpy).

Bags are read with rosbags' :class:`~rosbags.highlevel.AnyReader` (MCAP and SQLite3 storage, a
bag directory or a bare ``.mcap`` / ``.db3`` file), with the ROS 2 Jazzy typestore as the fallback
for bags without embedded message definitions. Every way a bag can be unusable (missing, not
closed, truncated, corrupted, lacking a topic or a signal) raises :class:`BagError` with a message
that names the bag and the problem; no library exception escapes. A bag that was never closed or
whose file ends early (a killed recorder, a full disk) is read up to its last complete chunk with a
:class:`~lpv_reduction_ros.core.bag_salvage.PartialBagWarning` instead (``BagInfo.partial``).

All loop signals are sensor_msgs/JointState stamped with the sample time ``t_k`` (see
docs/architecture.md); :mod:`.loop_runs` pairs measurement, control, reference and scheduling
samples by that stamp.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .bag_salvage import PartialBagWarning, salvage_bag
from .errors import BagError

__all__ = [
    "JOINT_STATE",
    "STRING",
    "LOOP_TOPICS",
    "DOCUMENT_TOPICS",
    "JointStateSeries",
    "BagInfo",
    "BagContents",
    "read_bag",
    "PartialBagWarning",
]

JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"

#: Loop topics by role (docs/architecture.md).
LOOP_TOPICS: Mapping[str, str] = {
    "measurement": "/lpv/measurement",
    "control": "/lpv/control",
    "scheduling": "/lpv/scheduling",
    "reference": "/lpv/reference",
    "state": "/lpv/state",
}
#: Latched JSON documents (std_msgs/String).
DOCUMENT_TOPICS: tuple[str, ...] = ("/lpv/controller", "/lpv/design_model", "/lpv/bounds")

_FIELDS = ("position", "velocity", "effort")


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class JointStateSeries:
    """The messages of one sensor_msgs/JointState topic, ordered by header stamp.

    Attributes
    ----------
    topic : str
        Topic name.
    names : tuple of str
        Joint names (the same in every message).
    stamps_ns : ndarray of int64, shape (N,)
        Header stamps in nanoseconds, strictly increasing.
    log_times_ns : ndarray of int64, shape (N,)
        Bag (receive) timestamps of the same messages.
    position, velocity, effort : ndarray, shape (N, len(names)) or (N, 0)
        The arrays of every message; a field empty in every message has zero columns.
    """

    topic: str
    names: tuple[str, ...]
    stamps_ns: np.ndarray
    log_times_ns: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])

    @property
    def t(self) -> np.ndarray:
        """Header stamps in seconds."""
        return self.stamps_ns / 1e9

    def column(self, field_name: str, name: str | None = None) -> np.ndarray:
        """One joint's values of ``field_name`` ("position", "velocity" or "effort").

        Parameters
        ----------
        field_name : str
            Which array of the message.
        name : str, optional
            Joint name; may be omitted when the topic has exactly one joint.

        Raises
        ------
        BagError
            If the field is empty on this topic or the joint is not there.
        """
        if field_name not in _FIELDS:
            raise BagError(f"{self.topic}: unknown JointState field {field_name!r}")
        values = getattr(self, field_name)
        if values.shape[1] == 0:
            raise BagError(f"{self.topic}: the messages carry no {field_name} values")
        if name is None:
            if len(self.names) != 1:
                raise BagError(f"{self.topic}: has joints {list(self.names)}, name the one to use")
            return values[:, 0]
        if name not in self.names:
            if len(self.names) == 1:
                # Another tool may name the single signal differently; one joint is unambiguous.
                return values[:, 0]
            raise BagError(f"{self.topic}: no joint {name!r} (joints: {list(self.names)})")
        return values[:, self.names.index(name)]


@dataclass(frozen=True)
class BagInfo:
    """What a bag holds (from its metadata and from what was actually read).

    Attributes
    ----------
    path : str
        The bag as given.
    storage : str
        "mcap" or "sqlite3".
    types : dict
        Topic -> message type.
    message_counts : dict
        Topic -> number of messages read.
    start_ns, end_ns : int
        First and last bag timestamp (0 for an empty bag).
    partial : str
        Empty for a closed bag; otherwise why it was read without its index (a recorder killed, a
        full disk) and where the readable part ends (core/bag_salvage.py).
    """

    path: str
    storage: str
    types: dict
    message_counts: dict
    start_ns: int
    end_ns: int
    partial: str = ""


@dataclass(frozen=True, eq=False)
class BagContents:
    """Decoded contents of a bag: JointState topics as arrays, String topics as texts."""

    info: BagInfo
    joint_states: dict = field(default_factory=dict)
    strings: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------------------
# Reading


def _storage_of(path: Path) -> str:
    if path.is_file():
        suffix = path.suffix
    else:
        suffixes = {p.suffix for p in path.iterdir() if p.suffix in (".mcap", ".db3")}
        suffix = suffixes.pop() if len(suffixes) == 1 else ""
    return {".mcap": "mcap", ".db3": "sqlite3"}.get(suffix, "unknown")


def _explain(path: Path, err: Exception) -> str:
    """A one-line reason for a failure of rosbags, with the likely cause where it is known."""
    text = str(err) or type(err).__name__
    if isinstance(err, FileNotFoundError) and "metadata" in text:
        return ("metadata.yaml is missing: the bag was never closed (was the recorder killed "
                "instead of stopped with SIGINT/SIGTERM?) or it is not a rosbag2 directory")
    if "end magic" in text or "footer" in text.lower():
        return f"the MCAP file is truncated or was not closed (no valid footer: {text})"
    if "malformed" in text or "not a database" in text:
        return f"the SQLite3 file is truncated or corrupted ({text})"
    return f"unreadable ({type(err).__name__}: {text})"


def _not_closed(path: Path, err: Exception) -> bool:
    """Whether ``err`` says the bag was never closed or its MCAP file ends early (not corruption).

    Such a bag is read record by record (core/bag_salvage.py). A damaged database or a closed
    file with a bad index stays an error.
    """
    text = str(err)
    has_data = path.is_file() or any(path.glob("*.mcap")) or any(path.glob("*.db3"))
    if isinstance(err, FileNotFoundError) and "metadata" in text:
        return has_data
    is_mcap = path.suffix == ".mcap" or (path.is_dir() and any(path.glob("*.mcap")))
    return is_mcap and ("end magic" in text or "footer" in text.lower())


def _stamp_ns(msg, topic: str, index: int) -> int:
    stamp = msg.header.stamp
    sec, nsec = int(stamp.sec), int(stamp.nanosec)
    if not 0 <= nsec < 1_000_000_000:
        raise BagError(f"{topic}: message {index} has an invalid stamp ({sec} s, {nsec} ns)")
    return sec * 1_000_000_000 + nsec


def _series(topic: str, rows: list) -> JointStateSeries:
    """Build a series from (log_time, stamp, names, position, velocity, effort) rows."""
    names = rows[0][2]
    for i, row in enumerate(rows):
        if row[2] != names:
            raise BagError(f"{topic}: message {i} has joints {list(row[2])}, the first had {list(names)}")
    arrays = {}
    for j, fname in enumerate(_FIELDS):
        lengths = {len(row[3 + j]) for row in rows}
        if lengths == {0}:
            arrays[fname] = np.zeros((len(rows), 0))
            continue
        if lengths != {len(names)}:
            raise BagError(f"{topic}: {fname} lengths {sorted(lengths)} do not match the {len(names)} joints "
                           f"in every message")
        arrays[fname] = np.array([row[3 + j] for row in rows], dtype=float).reshape(len(rows), len(names))
    log_times = np.array([row[0] for row in rows], dtype=np.int64)
    stamps = np.array([row[1] for row in rows], dtype=np.int64)
    order = np.argsort(stamps, kind="stable")
    stamps, log_times = stamps[order], log_times[order]
    arrays = {k: v[order] for k, v in arrays.items()}
    # A stamp received twice with the same values is one sample sent twice (a restart or a
    # re-publication); with different values the data are ambiguous and no alignment is right.
    dup = np.flatnonzero(np.diff(stamps) == 0)
    if dup.size:
        for k in dup:
            if any(not np.array_equal(arrays[f][k], arrays[f][k + 1], equal_nan=True) for f in _FIELDS):
                raise BagError(f"{topic}: two messages with stamp {stamps[k] / 1e9!r} s carry different values")
        keep = np.ones(stamps.shape[0], dtype=bool)
        keep[dup + 1] = False
        stamps, log_times = stamps[keep], log_times[keep]
        arrays = {k: v[keep] for k, v in arrays.items()}
    return JointStateSeries(topic=topic, names=tuple(names), stamps_ns=_readonly(stamps),
                            log_times_ns=_readonly(log_times), position=_readonly(arrays["position"]),
                            velocity=_readonly(arrays["velocity"]), effort=_readonly(arrays["effort"]))


def read_bag(path, *, topics: Sequence[str] | None = None, require: Sequence[str] = ()) -> BagContents:
    """Read a rosbag2 bag and decode its JointState and String topics.

    Parameters
    ----------
    path : str or os.PathLike
        A bag directory (with metadata.yaml) or a bare ``.mcap`` / ``.db3`` file.
    topics : sequence of str, optional
        Only these topics are decoded (default: every JointState and String topic).
    require : sequence of str
        Topics that must be present with at least one message.

    Returns
    -------
    BagContents

    Raises
    ------
    BagError
        If the bag is missing, not closed, truncated or corrupted, a message cannot be decoded,
        a required topic is absent or empty, or a JointState topic is inconsistent.
    """
    # rosbags is imported here so that importing the core does not pay for it.
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    p = Path(path)
    if not p.exists():
        raise BagError(f"{path}: no such bag")
    if p.is_dir() and not (p / "metadata.yaml").exists() and not any(p.glob("*.mcap")) and not any(p.glob("*.db3")):
        raise BagError(f"{path}: not a rosbag2 bag (no metadata.yaml and no .mcap/.db3 file)")
    wanted = None if topics is None else set(topics)
    rows: dict[str, list] = {}
    strings: dict[str, list[str]] = {}
    types: dict[str, str] = {}
    counts: dict[str, int] = {}
    expected: dict[str, int] = {}
    start_ns, end_ns = 0, 0
    partial = ""

    def decode(topic: str, msgtype: str, log_time: int, raw, deserialize) -> None:
        index = counts[topic]
        counts[topic] = index + 1
        try:
            msg = deserialize(raw, msgtype)
        except Exception as err:  # rosbags raises several types for bad CDR
            raise BagError(f"{path}: {topic}: message {index} cannot be decoded ({err})") from None
        if msgtype == STRING:
            strings.setdefault(topic, []).append(str(msg.data))
        else:
            rows.setdefault(topic, []).append((
                int(log_time), _stamp_ns(msg, topic, index), tuple(msg.name),
                np.asarray(msg.position, dtype=float), np.asarray(msg.velocity, dtype=float),
                np.asarray(msg.effort, dtype=float)))

    try:
        with AnyReader([p], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            for conn in reader.connections:
                types[conn.topic] = conn.msgtype
                counts.setdefault(conn.topic, 0)
            selected = [c for c in reader.connections
                        if c.msgtype in (JOINT_STATE, STRING) and (wanted is None or c.topic in wanted)]
            if reader.message_count:
                start_ns, end_ns = int(reader.start_time), int(reader.end_time) - 1
            for conn in selected:
                expected[conn.topic] = expected.get(conn.topic, 0) + int(conn.msgcount)
            for conn, log_time, raw in reader.messages(connections=selected):
                decode(conn.topic, conn.msgtype, log_time, raw, reader.deserialize)
    except BagError:
        raise
    except Exception as err:  # noqa: BLE001 - rosbags, apsw, zstd and struct all raise their own types
        if not _not_closed(p, err):
            raise BagError(f"{path}: {_explain(p, err)}") from None
        partial = _explain(p, err)
        salvaged = salvage_bag(p, partial)
        typestore = get_typestore(Stores.ROS2_JAZZY)
        rows.clear(), strings.clear(), expected.clear()
        types = dict(salvaged.types)
        counts = {topic: 0 for topic in types}
        for topic, log_time, raw in salvaged.messages:
            msgtype = types[topic]
            if msgtype in (JOINT_STATE, STRING) and (wanted is None or topic in wanted):
                decode(topic, msgtype, log_time, raw, typestore.deserialize_cdr)
            else:
                counts[topic] += 1
        if salvaged.messages:
            start_ns = min(m[1] for m in salvaged.messages)
            end_ns = max(m[1] for m in salvaged.messages)
        partial = f"{partial}; {salvaged.end}"
    for topic, n_expected in expected.items():
        if counts.get(topic, 0) < n_expected:
            raise BagError(f"{path}: truncated or corrupted: {topic} has {counts.get(topic, 0)} readable messages, "
                           f"the index lists {n_expected}")
    missing = [t for t in require if counts.get(t, 0) == 0]
    if missing:
        present = {t: counts[t] for t in sorted(counts)}
        raise BagError(f"{path}: required topic(s) {missing} missing or empty (topics: {present})")
    info = BagInfo(path=str(path), storage=_storage_of(p), types=types, message_counts=counts,
                   start_ns=start_ns, end_ns=end_ns, partial=partial)
    series = {topic: _series(topic, topic_rows) for topic, topic_rows in rows.items()}
    return BagContents(info=info, joint_states=series, strings={k: tuple(v) for k, v in strings.items()})
