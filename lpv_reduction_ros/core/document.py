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
      "provenance": {...}                    # what produced it, settings, bounds (free JSON object)
    }

Floats are written with ``repr`` precision (17 significant digits), so a save/load round trip is
exact. Empty matrices are written as ``[]`` with their shape given by ``dimensions``.
The same text travels on the latched ROS topics (std_msgs/String).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DocumentError, ModelValidationError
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

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise DocumentError(f"kind: must be one of {KINDS}, got {self.kind!r}")
        if not isinstance(self.provenance, dict):
            raise DocumentError("provenance: must be a JSON object")
        for label, names, n in (("inputs", self.input_names, self.system.nu), ("outputs", self.output_names, self.system.ny)):
            if names and len(names) != n:
                raise DocumentError(f"signals.{label}: expected {n} names, got {len(names)}")

    def to_dict(self) -> dict:
        return system_to_dict(self.system, kind=self.kind, name=self.name, provenance=self.provenance,
                              input_names=self.input_names, output_names=self.output_names)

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
    if value is None or isinstance(value, str):
        return value
    raise DocumentError(f"{where}: value of type {type(value).__name__} is not JSON data")


def system_to_dict(system: LFTSystem, *, kind: str = "plant", name: str = "", provenance: dict | None = None,
                   input_names=(), output_names=()) -> dict:
    """The document (a JSON-ready dict) of ``system``."""
    doc = SystemDocument(system, kind=kind, name=name, provenance=dict(provenance or {}),
                         input_names=tuple(input_names), output_names=tuple(output_names))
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
    if doc.input_names or doc.output_names:
        out["signals"] = {"inputs": list(doc.input_names), "outputs": list(doc.output_names)}
    return out


def _require(obj: dict, key: str, typ, where: str):
    if key not in obj:
        raise DocumentError(f"{where}{key}: missing")
    val = obj[key]
    if not isinstance(val, typ) or (typ is int and isinstance(val, bool)):
        tname = typ.__name__ if isinstance(typ, type) else "/".join(t.__name__ for t in typ)
        raise DocumentError(f"{where}{key}: expected {tname}, got {type(val).__name__}")
    return val


def _matrix_from(value, shape: tuple[int, int], where: str) -> np.ndarray:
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
    out = np.empty(shape)
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) != cols:
            got = len(row) if isinstance(row, list) else type(row).__name__
            raise DocumentError(f"{where}: row {i} must be a list of {cols} numbers, got {got}")
        for j, x in enumerate(row):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise DocumentError(f"{where}[{i}][{j}]: expected a number, got {x!r}")
            if not math.isfinite(x):
                raise DocumentError(f"{where}[{i}][{j}]: non-finite value {x!r}")
            out[i, j] = x
    return out


def system_from_dict(data: Any) -> SystemDocument:
    """Parse and validate a document dict; every malformed field raises :class:`DocumentError`."""
    if not isinstance(data, dict):
        raise DocumentError(f"document: expected a JSON object, got {type(data).__name__}")
    fmt = data.get("format")
    if fmt != FORMAT_NAME:
        raise DocumentError(f"format: expected {FORMAT_NAME!r}, got {fmt!r}")
    version = data.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise DocumentError(f"version: expected an integer, got {version!r}")
    if version != FORMAT_VERSION:
        raise DocumentError(f"version: unknown document version {version} (this software reads version {FORMAT_VERSION})")
    kind = _require(data, "kind", str, "")
    name = data.get("name", "")
    if not isinstance(name, str):
        raise DocumentError("name: expected a string")
    params_raw = _require(data, "parameters", list, "")
    params = []
    for i, p in enumerate(params_raw):
        where = f"parameters[{i}]."
        if not isinstance(p, dict):
            raise DocumentError(f"parameters[{i}]: expected an object")
        pname = _require(p, "name", str, where)
        lo = _require(p, "lo", (int, float), where)
        hi = _require(p, "hi", (int, float), where)
        try:
            params.append(Parameter(pname, lo, hi))
        except ModelValidationError as exc:
            raise DocumentError(f"parameters[{i}]: {exc}") from exc
    blocks_raw = _require(data, "blocks", list, "")
    blocks = []
    for i, b in enumerate(blocks_raw):
        where = f"blocks[{i}]."
        if not isinstance(b, dict):
            raise DocumentError(f"blocks[{i}]: expected an object")
        try:
            blocks.append(Block(_require(b, "parameter", str, where), _require(b, "size", int, where)))
        except ModelValidationError as exc:
            raise DocumentError(f"blocks[{i}]: {exc}") from exc
    dims = _require(data, "dimensions", dict, "")
    nx, nw, nu, ny = (_require(dims, k, int, "dimensions.") for k in ("nx", "nw", "nu", "ny"))
    for k, v in (("nx", nx), ("nw", nw), ("nu", nu), ("ny", ny)):
        if v < 0:
            raise DocumentError(f"dimensions.{k}: must be non-negative, got {v}")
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
        mats[n] = _matrix_from(mats_raw[n], shapes[n], f"matrices.{n}")
    prov = data.get("provenance", {})
    if not isinstance(prov, dict):
        raise DocumentError("provenance: expected a JSON object")
    prov = _jsonable(prov, "provenance")  # rejects non-finite numbers, naming where they are
    signals = data.get("signals", {})
    if not isinstance(signals, dict):
        raise DocumentError("signals: expected a JSON object")
    in_names = signals.get("inputs", [])
    out_names = signals.get("outputs", [])
    for label, names in (("inputs", in_names), ("outputs", out_names)):
        if not isinstance(names, list) or not all(isinstance(s, str) for s in names):
            raise DocumentError(f"signals.{label}: expected a list of strings")
    try:
        system = LFTSystem(**mats, parameters=tuple(params), blocks=tuple(blocks))
    except ModelValidationError as exc:
        raise DocumentError(f"document does not describe a valid LFT system: {exc}") from exc
    return SystemDocument(system, kind=kind, name=name, provenance=prov,
                          input_names=tuple(in_names), output_names=tuple(out_names))


def _dumps(obj: dict, *, indent: int | None) -> str:
    # allow_nan=False: a document never contains NaN/Infinity (not JSON).
    return json.dumps(obj, indent=indent, allow_nan=False)


def dumps_system(system: LFTSystem, *, kind: str = "plant", name: str = "", provenance: dict | None = None,
                 input_names=(), output_names=(), indent: int | None = None) -> str:
    """The document of ``system`` as JSON text."""
    return _dumps(system_to_dict(system, kind=kind, name=name, provenance=provenance,
                                 input_names=input_names, output_names=output_names), indent=indent)


def _parse_constant(token: str) -> float:
    # NaN / Infinity are not JSON, but Python's parser accepts them; read them as floats so that
    # the field checks below reject them with the field's name (as they do for 1e999 -> inf).
    return float(token)


def loads_system(text: str | bytes) -> SystemDocument:
    """Parse JSON document text (from a file or a ROS message)."""
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise DocumentError(f"document: not UTF-8 text ({exc})") from exc
    if not isinstance(text, str):
        raise DocumentError(f"document: expected text, got {type(text).__name__}")
    try:
        data = json.loads(text, parse_constant=_parse_constant)
    except json.JSONDecodeError as exc:
        raise DocumentError(f"document: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from exc
    return system_from_dict(data)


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
                provenance: dict | None = None, input_names=(), output_names=()) -> Path:
    """Save ``system`` as a document (atomic write). Returns the path."""
    text = dumps_system(system, kind=kind, name=name, provenance=provenance,
                        input_names=input_names, output_names=output_names, indent=1)
    return atomic_write_text(path, text + "\n")


def load_system(path: str | os.PathLike) -> SystemDocument:
    """Load a document file; a missing or unreadable file raises :class:`DocumentError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise DocumentError(f"document file not found: {path}") from exc
    except OSError as exc:
        raise DocumentError(f"document file {path} cannot be read: {exc}") from exc
    try:
        return loads_system(text)
    except DocumentError as exc:
        raise DocumentError(f"{path}: {exc}") from exc
