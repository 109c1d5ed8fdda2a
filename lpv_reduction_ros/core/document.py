"""The versioned document format for LFT systems (docs/document-format.md).

A document is a JSON object::

    {
      "format": "lpv-lft-system",
      "version": 1,
      "kind": "plant" | "reduced_model" | "controller" | "generalized_plant",
      "name": "...",                         # optional, free text
      "parameters": [{"name": "rho_1", "lo": -1.0, "hi": 1.0}, ...],
      "blocks": [{"parameter": "rho_1", "size": 10}, ...],
      "signals": {"inputs": ["F_u"], "outputs": ["y"]},    # optional names, lengths nu / ny
      "dimensions": {"nx": 20, "nw": 10, "nu": 1, "ny": 1},
      "matrices": {"A": [[...], ...], "Bw": ..., ..., "Dyu": ...},   # row-major nested lists
      "provenance": {...},                   # what produced it, settings, bounds (free JSON object)
      "integrity": {"sha256": "..."}         # content hash, optionally an HMAC (core/integrity.py)
    }

Floats are written with ``repr`` precision (17 significant digits), so a save/load round trip is
exact. Empty matrices are written as ``[]`` with their shape given by ``dimensions``.
The same text travels on the latched ROS topics (std_msgs/String).

Reading is the package's validation boundary for documents: the text is parsed strictly within
:class:`~lpv_reduction_ros.core.document_limits.DocumentLimits` (size, nesting, integer length,
duplicate keys, valid Unicode), then every field is checked against the same limits (dimensions,
parameter count, entry magnitudes, the cost of the well-posedness check) *before* a matrix is
allocated. Every failure is a :class:`DocumentError` naming the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .document_limits import DEFAULT_LIMITS, DocumentLimits, OutOfRangeNumber, check_text, parse_strict_json
from .errors import DocumentError, ModelValidationError
from .integrity import check_integrity, with_integrity
from .lft import MATRIX_NAMES, Block, LFTSystem, Parameter

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "KINDS",
    "SystemDocument",
    "system_to_dict",
    "system_from_dict",
    "dumps_system",
    "loads_system",
    "save_system",
    "load_system",
    "atomic_write_text",
    "DocumentLimits",
    "DEFAULT_LIMITS",
]

FORMAT_NAME = "lpv-lft-system"
FORMAT_VERSION = 1
KINDS = ("plant", "reduced_model", "controller", "generalized_plant", "error_system", "closed_loop")


@dataclass(frozen=True, eq=False)
class SystemDocument:
    """An LFT system with its kind, optional signal names and provenance."""

    system: LFTSystem
    kind: str = "plant"
    name: str = ""
    provenance: dict = field(default_factory=dict)
    input_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()
    #: names of the states (``signals.states``, ``nx`` names), optional
    state_names: tuple[str, ...] = ()
    #: sha256 (hex) of the document's content as read (core/integrity.py); empty if not read from text.
    content_sha256: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise DocumentError(f"kind: must be one of {KINDS}, got {self.kind!r}")
        if not isinstance(self.provenance, dict):
            raise DocumentError("provenance: must be a JSON object")
        for label, names, n in (("inputs", self.input_names, self.system.nu), ("outputs", self.output_names, self.system.ny),
                                ("states", self.state_names, self.system.nx)):
            if names and len(names) != n:
                raise DocumentError(f"signals.{label}: expected {n} names, got {len(names)}")

    def to_dict(self) -> dict:
        return system_to_dict(self.system, kind=self.kind, name=self.name, provenance=self.provenance,
                              input_names=self.input_names, output_names=self.output_names, state_names=self.state_names)

    def dumps(self, *, indent: int | None = None) -> str:
        return _dumps(self.to_dict(), indent=indent)


def _jsonable(value: Any, where: str) -> Any:
    """Convert numpy scalars/arrays inside provenance to plain JSON; reject non-finite floats."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist(), where)
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        if not math.isfinite(float(value)):
            raise DocumentError(f"{where}: non-finite number {value!r} cannot be stored")
        return float(value)
    if isinstance(value, OutOfRangeNumber):
        raise DocumentError(f"{where}: {value.describe()}")
    if value is None or isinstance(value, str):
        return value
    raise DocumentError(f"{where}: value of type {type(value).__name__} is not JSON data")


def system_to_dict(system: LFTSystem, *, kind: str = "plant", name: str = "", provenance: dict | None = None,
                   input_names=(), output_names=(), state_names=()) -> dict:
    """The document (a JSON-ready dict) of ``system``."""
    doc = SystemDocument(system, kind=kind, name=name, provenance=dict(provenance or {}),
                         input_names=tuple(input_names), output_names=tuple(output_names), state_names=tuple(state_names))
    out = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "kind": doc.kind,
        "name": doc.name,
        "parameters": [{"name": p.name, "lo": p.lo, "hi": p.hi} for p in system.parameters],
        "blocks": [{"parameter": b.parameter, "size": b.size} for b in system.blocks],
        "dimensions": {"nx": system.nx, "nw": system.nw, "nu": system.nu, "ny": system.ny},
        "matrices": {n: getattr(system, n).tolist() for n in MATRIX_NAMES},
        "provenance": _jsonable(doc.provenance, "provenance"),
    }
    if doc.input_names or doc.output_names or doc.state_names:
        out["signals"] = {"inputs": list(doc.input_names), "outputs": list(doc.output_names)}
        if doc.state_names:
            out["signals"]["states"] = list(doc.state_names)
    return with_integrity(out)


def _require(obj: dict, key: str, typ, where: str):
    if key not in obj:
        raise DocumentError(f"{where}{key}: missing")
    val = obj[key]
    if not isinstance(val, typ) or (isinstance(val, bool) and bool not in (typ if isinstance(typ, tuple) else (typ,))):
        tname = typ.__name__ if isinstance(typ, type) else "/".join(t.__name__ for t in typ)
        got = val.describe() if isinstance(val, OutOfRangeNumber) else type(val).__name__
        raise DocumentError(f"{where}{key}: expected {tname}, got {got}")
    return val


def _number(value, where: str, max_abs: float) -> float:
    """A finite JSON number of magnitude at most ``max_abs`` (booleans are not numbers)."""
    if isinstance(value, OutOfRangeNumber):
        raise DocumentError(f"{where}: {value.describe()}")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DocumentError(f"{where}: expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise DocumentError(f"{where}: non-finite value {value!r}")
    if abs(x) > max_abs:
        raise DocumentError(f"{where}: magnitude {abs(x):.3g} exceeds the limit {max_abs:.3g}")
    return x


def _matrix_from(value, shape: tuple[int, int], where: str, limits: DocumentLimits) -> np.ndarray:
    if not isinstance(value, list):
        raise DocumentError(f"{where}: expected a list of rows, got {type(value).__name__}")
    rows, cols = shape
    if rows == 0 or cols == 0:
        # An empty matrix is written as [] (or, with zero columns, as `rows` empty rows).
        empty_rows = len(value) == rows and all(r == [] for r in value)
        if value != [] and not (cols == 0 and empty_rows):
            raise DocumentError(f"{where}: expected an empty matrix of shape {shape}")
        return np.zeros(shape)
    if len(value) != rows:
        raise DocumentError(f"{where}: expected {rows} rows, got {len(value)}")
    # The shape of the nested lists is checked before the array is allocated.
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) != cols:
            got = len(row) if isinstance(row, list) else type(row).__name__
            raise DocumentError(f"{where}: row {i} must be a list of {cols} numbers, got {got}")
    out = np.empty(shape)
    bound = limits.max_abs_entry
    for i, row in enumerate(value):
        for j, x in enumerate(row):
            if type(x) is float and -bound <= x <= bound:  # the common case, without a call
                out[i, j] = x
            else:
                out[i, j] = _number(x, f"{where}[{i}][{j}]", bound)
    return out


def _well_posed_points(n_parameters: int) -> int:
    """Number of points of the grid of ``LFTSystem.check_well_posed`` (9 per parameter up to 3)."""
    if n_parameters <= 3:
        return 9 ** n_parameters
    return min(2 ** n_parameters, 4096)


def _parameter_from(p, i: int, limits: DocumentLimits) -> Parameter:
    where = f"parameters[{i}]."
    if not isinstance(p, dict):
        raise DocumentError(f"parameters[{i}]: expected an object")
    pname = check_text(_require(p, "name", str, where), f"{where}name", max_length=limits.max_name_length)
    for key in ("lo", "hi"):
        _require(p, key, (int, float), where)
    lo = _number(p["lo"], f"{where}lo", limits.max_abs_range)
    hi = _number(p["hi"], f"{where}hi", limits.max_abs_range)
    try:
        param = Parameter(pname, lo, hi)
    except ModelValidationError as exc:
        raise DocumentError(f"parameters[{i}]: {exc}") from exc
    # A range narrower than this cannot be normalised without losing every digit (hi = 5e-324
    # made the frozen evaluation raise LinAlgError).
    if hi - lo <= limits.min_relative_width * max(1.0, abs(lo), abs(hi)):
        raise DocumentError(f"parameters[{i}]: range [{lo!r}, {hi!r}] is too narrow (width must exceed "
                            f"{limits.min_relative_width:g} x max(1, |lo|, |hi|))")
    return param


def system_from_dict(data: Any, *, limits: DocumentLimits = DEFAULT_LIMITS) -> SystemDocument:
    """Parse and validate a document dict; every malformed field raises :class:`DocumentError`.

    The declared sizes are checked against ``limits`` before any matrix is allocated; the
    ``integrity`` field, when present, is checked last (after the fields, so that the error names
    the field that is wrong rather than the hash that no longer matches).
    """
    if not isinstance(data, dict):
        raise DocumentError(f"document: expected a JSON object, got {type(data).__name__}")
    fmt = data.get("format")
    if fmt != FORMAT_NAME:
        fmt_text = check_text(fmt, "format") if isinstance(fmt, str) else fmt
        raise DocumentError(f"format: expected {FORMAT_NAME!r}, got {fmt_text!r:.80}")
    version = data.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise DocumentError(f"version: expected an integer, got {version!r:.80}")
    if version != FORMAT_VERSION:
        raise DocumentError(f"version: unknown document version {version} (this software reads version {FORMAT_VERSION})")
    kind = check_text(_require(data, "kind", str, ""), "kind", max_length=limits.max_name_length)
    if kind not in KINDS:
        raise DocumentError(f"kind: must be one of {KINDS}, got {kind!r}")
    name = data.get("name", "")
    if not isinstance(name, str):
        raise DocumentError("name: expected a string")
    check_text(name, "name", max_length=limits.max_name_length)
    params_raw = _require(data, "parameters", list, "")
    if len(params_raw) > limits.max_parameters:
        raise DocumentError(f"parameters: {len(params_raw)} parameters exceed the limit of {limits.max_parameters}")
    params = [_parameter_from(p, i, limits) for i, p in enumerate(params_raw)]
    dims = _require(data, "dimensions", dict, "")
    sizes = {}
    for key, top, least in (("nx", limits.max_states, 0), ("nw", limits.max_channels, 0),
                            ("nu", limits.max_signals, 1), ("ny", limits.max_signals, 1)):
        v = _require(dims, key, int, "dimensions.")
        if v < least:
            raise DocumentError(f"dimensions.{key}: must be at least {least}, got {v}" if least else
                                f"dimensions.{key}: must be non-negative, got {v}")
        if v > top:
            raise DocumentError(f"dimensions.{key}: {v} exceeds the limit of {top}")
        sizes[key] = v
    nx, nw, nu, ny = sizes["nx"], sizes["nw"], sizes["nu"], sizes["ny"]
    blocks_raw = _require(data, "blocks", list, "")
    if len(blocks_raw) > limits.max_channels:
        raise DocumentError(f"blocks: {len(blocks_raw)} blocks exceed the limit of {limits.max_channels}")
    blocks = []
    for i, b in enumerate(blocks_raw):
        where = f"blocks[{i}]."
        if not isinstance(b, dict):
            raise DocumentError(f"blocks[{i}]: expected an object")
        try:
            blocks.append(Block(check_text(_require(b, "parameter", str, where), f"{where}parameter"),
                                _require(b, "size", int, where)))
        except ModelValidationError as exc:
            raise DocumentError(f"blocks[{i}]: {exc}") from exc
    if sum(b.size for b in blocks) != nw:
        raise DocumentError(f"blocks: sizes add up to {sum(b.size for b in blocks)} but dimensions.nw is {nw}")
    mats_raw = _require(data, "matrices", dict, "")
    shapes = {"A": (nx, nx), "Bw": (nx, nw), "Bu": (nx, nu), "Cv": (nw, nx), "Dvw": (nw, nw),
              "Dvu": (nw, nu), "Cy": (ny, nx), "Dyw": (ny, nw), "Dyu": (ny, nu)}
    unknown = sorted(set(mats_raw) - set(MATRIX_NAMES))
    if unknown:
        raise DocumentError(f"matrices: unknown entries {unknown} (expected {list(MATRIX_NAMES)})")
    mats = {}
    for n in MATRIX_NAMES:
        if n not in mats_raw:
            raise DocumentError(f"matrices.{n}: missing")
        mats[n] = _matrix_from(mats_raw[n], shapes[n], f"matrices.{n}", limits)
    if nw and np.any(mats["Dvw"] != 0.0):
        work = _well_posed_points(len(params)) * float(nw) ** 3
        if work > limits.max_well_posed_work:
            raise DocumentError(f"matrices.Dvw: the well-posedness check of nw={nw} channels over "
                                f"{len(params)} parameters needs {work:.2g} operations, over the limit "
                                f"{limits.max_well_posed_work:.2g}")
    prov = data.get("provenance", {})
    if not isinstance(prov, dict):
        raise DocumentError("provenance: expected a JSON object")
    prov = _jsonable(prov, "provenance")  # rejects non-finite numbers, naming where they are
    signals = data.get("signals", {})
    if not isinstance(signals, dict):
        raise DocumentError("signals: expected a JSON object")
    in_names = signals.get("inputs", [])
    out_names = signals.get("outputs", [])
    state_names = signals.get("states", [])
    for label, names, most in (("inputs", in_names, limits.max_signals), ("outputs", out_names, limits.max_signals),
                               ("states", state_names, limits.max_states)):
        if not isinstance(names, list) or not all(isinstance(s, str) for s in names):
            raise DocumentError(f"signals.{label}: expected a list of strings")
        if len(names) > most:
            raise DocumentError(f"signals.{label}: {len(names)} names exceed the limit of {most}")
        for i, s in enumerate(names):
            check_text(s, f"signals.{label}[{i}]", max_length=limits.max_name_length)
    try:
        system = LFTSystem(**mats, parameters=tuple(params), blocks=tuple(blocks))
    except ModelValidationError as exc:
        raise DocumentError(f"document does not describe a valid LFT system: {exc}") from exc
    except (ArithmeticError, np.linalg.LinAlgError, ValueError) as exc:  # numpy on extreme data
        raise DocumentError(f"document does not describe a usable LFT system: {type(exc).__name__}: {exc}") from exc
    doc = SystemDocument(system, kind=kind, name=name, provenance=prov,
                         input_names=tuple(in_names), output_names=tuple(out_names), state_names=tuple(state_names))
    return dataclasses.replace(doc, content_sha256=check_integrity(data))


def _dumps(obj: dict, *, indent: int | None) -> str:
    # allow_nan=False: a document never contains NaN/Infinity (not JSON).
    return json.dumps(obj, indent=indent, allow_nan=False)


def dumps_system(system: LFTSystem, *, kind: str = "plant", name: str = "", provenance: dict | None = None,
                 input_names=(), output_names=(), state_names=(), indent: int | None = None) -> str:
    """The document of ``system`` as JSON text."""
    return _dumps(system_to_dict(system, kind=kind, name=name, provenance=provenance, input_names=input_names,
                                 output_names=output_names, state_names=state_names), indent=indent)


def loads_system(text: str | bytes, *, limits: DocumentLimits = DEFAULT_LIMITS) -> SystemDocument:
    """Parse JSON document text (from a file or a ROS message) within ``limits``.

    Raises
    ------
    DocumentError
        For every malformed, oversized or non-JSON input (core/document_limits.py), naming the
        field; no other exception escapes for any input text.
    """
    return system_from_dict(parse_strict_json(text, limits=limits), limits=limits)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)  # mkstemp makes it 0600; result files are readable like the PNGs beside them
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def save_system(path: str | os.PathLike, system: LFTSystem, *, kind: str = "plant", name: str = "",
                provenance: dict | None = None, input_names=(), output_names=(), state_names=()) -> Path:
    """Save ``system`` as a document (atomic write). Returns the path."""
    text = dumps_system(system, kind=kind, name=name, provenance=provenance,
                        input_names=input_names, output_names=output_names, state_names=state_names, indent=1)
    return atomic_write_text(path, text + "\n")


def load_system(path: str | os.PathLike, *, limits: DocumentLimits = DEFAULT_LIMITS) -> SystemDocument:
    """Load a document file; a missing, unreadable or oversized file raises :class:`DocumentError`.

    The file's size is checked before it is read; at most ``limits.max_bytes + 1`` bytes are read.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > limits.max_bytes:
                raise DocumentError(f"{path}: {size} bytes exceed the limit of {limits.max_bytes} bytes")
            raw = fh.read(limits.max_bytes + 1)
    except FileNotFoundError as exc:
        raise DocumentError(f"document file not found: {path}") from exc
    except OSError as exc:
        raise DocumentError(f"document file {path} cannot be read: {exc}") from exc
    try:
        return loads_system(raw, limits=limits)
    except DocumentError as exc:
        raise DocumentError(f"{path}: {exc}") from exc
