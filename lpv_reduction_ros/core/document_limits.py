"""Limits and strict JSON parsing of documents: the validation boundary (docs/document-format.md).

Every document text that enters the package (a file, a ROS message, a cache entry) is parsed by
:func:`parse_strict_json` with the :class:`DocumentLimits` in force, *before* anything that depends on
its content is allocated:

1. the size of the text is checked (``max_bytes``);
2. the nesting depth is counted by a linear scan of the text (``max_depth``), so the JSON parser
   never recurses deeply (Python's parser raised ``RecursionError`` at about 1000 levels);
3. the parser rejects duplicate object keys (the last one silently won before), keeps integers of
   more than ``max_integer_digits`` digits as :class:`OutOfRangeNumber` instead of building them
   (a 400-digit integer raised ``OverflowError`` later, when converted to a float), and reads
   ``NaN``/``Infinity`` as floats so that the field checks reject them with the field's name;
4. a walk of the parsed value rejects, naming the path, every string that is not valid Unicode
   text (lone surrogates such as ``"\\ud800"``: rclpy's logging raised ``TypeError`` on them), every
   out-of-range integer and every non-finite number.

The field checks of :mod:`lpv_reduction_ros.core.document` then compare the declared dimensions
with these limits before any matrix is allocated. Every failure is a
:class:`~lpv_reduction_ros.core.errors.DocumentError` whose message starts with the field's path.
"""

from __future__ import annotations

import json
import math
import re
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import DocumentError

__all__ = ["DocumentLimits", "DEFAULT_LIMITS", "OutOfRangeNumber", "parse_strict_json", "check_text",
           "nesting_depth", "bounded_text"]


def bounded_text(text, *, max_bytes: int, what: str, error: type[Exception]) -> str:
    """``text`` (str, or UTF-8 bytes) as a str of at most ``max_bytes``, checked before it is decoded.

    The one size-and-encoding gate of the strict JSON documents and the strict YAML configs
    (core/config_limits.py); ``error`` is the caller's typed error, its message starting with ``what``.
    """
    if isinstance(text, (bytes, bytearray, memoryview)):
        if len(text) > max_bytes:
            raise error(f"{what}: {len(text)} bytes exceed the limit of {max_bytes} bytes")
        try:
            text = bytes(text).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise error(f"{what}: not UTF-8 text (invalid byte at offset {exc.start})") from None
    if not isinstance(text, str):
        raise error(f"{what}: expected text, got {type(text).__name__}")
    if len(text) > max_bytes:
        raise error(f"{what}: {len(text)} characters exceed the limit of {max_bytes}")
    return text


@dataclass(frozen=True)
class DocumentLimits:
    """The limits a document must respect (docs/document-format.md, "Limits").

    The defaults admit every model of the project with a wide margin (the paper's benchmark has
    nx = 20, a dense nx = 1000 document is about 20 MB) and keep the work of reading any
    accepted document bounded (seconds, at most a few hundred MB).

    Attributes
    ----------
    max_bytes : int
        Size of the text (bytes of a file or of UTF-8 input; characters of a ``str``).
    max_depth : int
        Nesting depth of arrays and objects (a matrix is at depth 4; provenance may nest deeper).
    max_states, max_channels, max_signals, max_parameters : int
        Largest ``nx``; ``nw``; ``nu`` and ``ny``; number of scheduling parameters.
    max_name_length : int
        Longest name (document, parameter, signal) and ``kind``, in characters.
    max_abs_entry : float
        Largest magnitude of a matrix entry. By default every finite float (a document keeps any
        model bit for bit); the controller node reads with a much smaller bound (a gain of 1e300
        made it publish inf).
    max_abs_range : float
        Largest magnitude of a parameter bound; the range width must also exceed
        ``min_relative_width`` times the larger of 1 and the bounds' magnitudes.
    max_integer_digits : int
        Longest integer literal anywhere in the text.
    max_well_posed_work : float
        Bound on ``points * nw**3`` of the well-posedness check that a document with ``Dvw != 0``
        triggers (``points``: the parameter grid of ``LFTSystem.check_well_posed``).
    """

    max_bytes: int = 64 * 2 ** 20
    max_depth: int = 32
    max_states: int = 1000
    max_channels: int = 1000
    max_signals: int = 64
    max_parameters: int = 16
    max_name_length: int = 256
    max_abs_entry: float = sys.float_info.max
    max_abs_range: float = 1e12
    min_relative_width: float = 1e-12
    max_integer_digits: int = 18
    max_well_posed_work: float = 1e9

    def __post_init__(self) -> None:
        for name in ("max_bytes", "max_depth", "max_states", "max_channels", "max_signals", "max_parameters",
                     "max_name_length", "max_integer_digits"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise DocumentError(f"limits.{name}: expected a positive integer, got {value!r}")
        for name in ("max_abs_entry", "max_abs_range", "min_relative_width", "max_well_posed_work"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= sys.float_info.max:
                raise DocumentError(f"limits.{name}: expected a positive finite number, got {value!r}")


DEFAULT_LIMITS = DocumentLimits()


class OutOfRangeNumber(str):
    """An integer literal too long to be a number of a document (kept as its text, never built)."""

    def describe(self) -> str:
        digits = len(self.lstrip("-"))
        return f"integer of {digits} digits is out of range"


# A JSON string (with escapes). Strings are blanked as a whole, so brackets inside them do not
# count; the pattern is linear in the text.
_STRINGS = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_DEPTH_STEP = np.zeros(256, dtype=np.int8)
_DEPTH_STEP[[ord("["), ord("{")]] = 1
_DEPTH_STEP[[ord("]"), ord("}")]] = -1
_DEPTH_CHUNK = 1 << 20


def nesting_depth(text: str, limit: int) -> int:
    """Largest nesting depth of ``[``/``{`` in JSON ``text``, counting only up to ``limit + 1``.

    Vectorised over the bytes, a megabyte at a time: a hostile document of two million brackets
    (4 MB) is scanned in milliseconds, not the seconds of a token-by-token loop.
    """
    # brackets are ASCII, and no byte of a multi-byte UTF-8 character is one ("replace": lone surrogates)
    raw = np.frombuffer(_STRINGS.sub('""', text).encode("utf-8", "replace"), dtype=np.uint8)
    depth = deepest = 0
    for start in range(0, raw.size, _DEPTH_CHUNK):
        levels = np.cumsum(_DEPTH_STEP[raw[start:start + _DEPTH_CHUNK]], dtype=np.int64) + depth
        if levels.size:
            deepest = max(deepest, int(levels.max()))
            if deepest > limit:
                return deepest
            depth = int(levels[-1])
    return deepest


def check_text(value: str, where: str, *, max_length: int | None = None) -> str:
    """``value`` if it is valid Unicode text (encodable as UTF-8) not longer than ``max_length``."""
    try:
        value.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise DocumentError(f"{where}: not valid Unicode text (lone surrogate at position {exc.start})") from None
    if max_length is not None and len(value) > max_length:
        raise DocumentError(f"{where}: longer than {max_length} characters ({len(value)})")
    return value


def _pairs_without_duplicates(pairs: list[tuple[str, Any]]) -> dict:
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise DocumentError(f"{printable(key)}: duplicate key in a JSON object (a document never repeats a key)")
        out[key] = value
    return out


def printable(text: str, limit: int = 80) -> str:
    """``text`` made safe for logs: lone surrogates escaped, cut to ``limit`` characters."""
    safe = text.encode("utf-8", "backslashreplace").decode("utf-8")
    return safe if len(safe) <= limit else safe[:limit] + "..."


def _walk(value: Any, where: str) -> None:
    """Reject invalid text, out-of-range integers and non-finite numbers anywhere, naming the path."""
    stack = [(value, where)]
    while stack:
        item, path = stack.pop()
        if isinstance(item, OutOfRangeNumber):
            raise DocumentError(f"{path or 'document'}: {item.describe()}")
        if isinstance(item, str):
            check_text(item, path or "document")
        elif isinstance(item, float):
            if not math.isfinite(item):
                raise DocumentError(f"{path or 'document'}: non-finite value {item!r}")
        elif isinstance(item, dict):
            for key, sub in item.items():
                key_path = f"{path}.{printable(key)}" if path else printable(key)
                check_text(key, key_path)
                stack.append((sub, key_path))
        elif isinstance(item, list):
            # Rows of numbers are the bulk of a document: check them without a stack entry each; an
            # empty list or object holds nothing to check (a million empty rows cost no entries).
            for i, sub in enumerate(item):
                if isinstance(sub, float):
                    if not math.isfinite(sub):
                        raise DocumentError(f"{path}[{i}]: non-finite value {sub!r}")
                elif isinstance(sub, str) or (isinstance(sub, (dict, list)) and sub):
                    stack.append((sub, f"{path}[{i}]"))


def parse_strict_json(text: str | bytes, *, limits: DocumentLimits = DEFAULT_LIMITS, what: str = "document") -> Any:
    """Parse ``text`` as strict JSON within ``limits`` (module docstring).

    Non-finite numbers (``NaN``, ``Infinity``, ``1e999``) are *not* rejected inside containers
    here when they sit in a matrix row: the walk names their path, which is the field's name.

    Raises
    ------
    DocumentError
        Too large, too deep, not UTF-8, not JSON, a duplicate key, invalid text, an out-of-range
        integer or a non-finite number.
    """
    text = bounded_text(text, max_bytes=limits.max_bytes, what=what, error=DocumentError)
    depth = nesting_depth(text, limits.max_depth)
    if depth > limits.max_depth:
        raise DocumentError(f"{what}: nested deeper than the limit of {limits.max_depth} levels")

    def parse_int(token: str):
        if len(token) - token.startswith("-") > limits.max_integer_digits:
            return OutOfRangeNumber(token)
        return int(token)

    try:
        data = json.loads(text, object_pairs_hook=_pairs_without_duplicates, parse_int=parse_int,
                          parse_constant=float)
    except json.JSONDecodeError as exc:
        raise DocumentError(f"{what}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:  # the depth scan makes this unreachable; kept as the last guard
        raise DocumentError(f"{what}: nested too deeply") from None
    _walk(data, "")
    return data
