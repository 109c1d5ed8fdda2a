"""Reading what a bag that was never closed holds (a recorder killed, a disk that filled up).

A bag recorded by this package's recorder is flushed chunk by chunk (nodes/recorder_node.py,
``flush_period``): every message up to the last flushed chunk is on disk, but the file lacks its
summary and footer (MCAP) and the folder its ``metadata.yaml``. rosbags refuses such a bag; these
functions read it record by record instead:

- MCAP: the ``mcap`` library's :class:`~mcap.stream_reader.StreamReader` walks the records from
  the start (schemas and channels come first, inside the first chunk) and stops at the first
  incomplete record: a chunk cut by the crash is lost, the complete ones before it are read.
- SQLite3: the database is opened read-only; its committed transactions are what the crash left.

The result is what :func:`lpv_reduction_ros.core.bags.read_bag` decodes, with a warning that says
the bag is partial and why.
"""

from __future__ import annotations

import sqlite3
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from .errors import BagError

__all__ = ["PartialBagWarning", "SalvagedBag", "salvage_bag", "data_file_of"]


class PartialBagWarning(UserWarning):
    """A bag was read without its index: what it holds up to where it ends (see the message)."""


@dataclass
class SalvagedBag:
    """Connections and messages read from an unclosed bag, in file order."""

    types: dict[str, str] = field(default_factory=dict)
    messages: list[tuple[str, int, bytes]] = field(default_factory=list)  # (topic, log time ns, CDR)
    end: str = ""  # how the readable part ends


def data_file_of(path: Path) -> Path:
    """The one ``.mcap`` / ``.db3`` file of a bag folder (or ``path`` itself if it is a file)."""
    if path.is_file():
        return path
    files = sorted(p for p in path.iterdir() if p.suffix in (".mcap", ".db3"))
    if len(files) != 1:
        raise BagError(f"{path}: expected one .mcap or .db3 file in the bag folder, found {[p.name for p in files]}")
    return files[0]


def _salvage_mcap(path: Path) -> SalvagedBag:
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    out = SalvagedBag()
    size = path.stat().st_size
    schemas: dict[int, str] = {}
    channels: dict[int, str] = {}
    with open(path, "rb") as fh:
        # A corrupted length can at most claim the rest of the file: never allocate more.
        reader = StreamReader(fh, record_size_limit=max(size, 1))
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                    out.types[record.topic] = schemas.get(record.schema_id, "")
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is None:
                        raise BagError(f"{path}: message on unknown channel {record.channel_id} at log time "
                                       f"{record.log_time}")
                    out.messages.append((topic, int(record.log_time), bytes(record.data)))
                elif isinstance(record, Footer):
                    out.end = "the file is complete (footer present)"
                    break
        except BagError:
            raise
        except (McapError, EOFError, ValueError, KeyError, OverflowError, MemoryError) as err:
            at = fh.tell()
            out.end = (f"the file ends in an incomplete or unreadable record near byte {at} of {size} "
                       f"({type(err).__name__}); messages after it are lost")
        except Exception as err:  # noqa: BLE001 - zstd/lz4 and struct raise their own types
            out.end = f"the file ends in an unreadable record ({type(err).__name__}: {err}); messages after it are lost"
    if not out.end:
        out.end = "the file ends after a complete record, without summary or footer"
    if not channels:
        raise BagError(f"{path}: truncated before its first complete chunk, nothing is readable (did the recorder "
                       f"stop before its first flush?): {out.end}")
    return out


def _salvage_sqlite(path: Path) -> SalvagedBag:
    out = SalvagedBag()
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            topics = {tid: (name, typ) for tid, name, typ in conn.execute("SELECT id, name, type FROM topics")}
            for tid, (name, typ) in topics.items():
                out.types[name] = typ
            rows = conn.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id")
            for tid, stamp, data in rows:
                if tid not in topics:
                    raise BagError(f"{path}: message of unknown topic id {tid}")
                out.messages.append((topics[tid][0], int(stamp), bytes(data)))
        finally:
            conn.close()
    except sqlite3.Error as err:
        raise BagError(f"{path}: the SQLite3 file is truncated or corrupted ({err})") from None
    out.end = "the committed transactions of the database"
    return out


def salvage_bag(path: Path, reason: str) -> SalvagedBag:
    """Read an unclosed bag record by record; warns :class:`PartialBagWarning` with ``reason``.

    Raises
    ------
    BagError
        Nothing readable (no complete chunk, an unreadable database, not a bag).
    """
    data = data_file_of(path)
    if data.suffix == ".mcap":
        salvaged = _salvage_mcap(data)
    elif data.suffix == ".db3":
        salvaged = _salvage_sqlite(data)
    else:
        raise BagError(f"{path}: unknown storage {data.suffix!r}")
    warnings.warn(PartialBagWarning(f"{path}: partial bag ({reason}); read {len(salvaged.messages)} messages "
                                    f"without the index: {salvaged.end}"), stacklevel=3)
    return salvaged
