"""Settings objects: frozen, keyword-only dataclasses; their data form and their YAML form, from the fields.

Every settings object of the workflow (:class:`~lpv_reduction_ros.core.reduction.config.ReductionSettings`,
:class:`~lpv_reduction_ros.core.control_design.SynthesisSettings`,
:class:`~lpv_reduction_ros.core.control_design.EvaluationSettings`, and what they hold) is a frozen
dataclass validated in ``__post_init__``. Two functions derive everything else from the fields, so
that a new field needs no other code:

- :func:`settings_data`: canonical JSON-ready data of every field, recursively (result files and
  cache keys: a field cannot be forgotten in a key);
- :func:`settings_from_mapping`: the object from a YAML mapping, each value checked against the
  field's type annotation (bool, int, float, str, ``X | None``, tuples, nested settings dataclasses
  or a class with ``from_mapping``); unknown keys are a :class:`ConfigError` naming them. Booleans
  are not numbers, NaN is never a value; infinity is read (``.inf``, ``"inf"``) and rejected by the
  field checks of every field that gives it no meaning.

Config *files* are read by :func:`lpv_reduction_ros.core.config_limits.read_config_file` (strict
YAML, limits) before their mappings reach these functions.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping

import numpy as np

from .errors import ConfigError, LPVError

__all__ = ["settings_data", "settings_from_mapping", "settings_fields"]


def settings_data(value):
    """Canonical JSON-ready data of a settings value (dataclasses by field, recursively).

    Non-finite floats become the strings ``"inf"``, ``"-inf"``, ``"nan"`` (strict JSON has no such
    numbers); tuples become lists; mappings are sorted by key.
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: settings_data(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): settings_data(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, (list, tuple)):
        return [settings_data(v) for v in value]
    if isinstance(value, np.ndarray):
        return [settings_data(v) for v in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else repr(v)
    if value is None or isinstance(value, str):
        return value
    raise TypeError(f"settings value of type {type(value).__name__} has no data form")


def settings_fields(cls) -> dict[str, object]:
    """Field name -> resolved type annotation of a settings dataclass."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}


def _convert(value, typ, where: str):
    origin = typing.get_origin(typ)
    args = typing.get_args(typ)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        last = None
        for alt in (a for a in args if a is not type(None)):
            try:
                return _convert(value, alt, where)
            except ConfigError as exc:
                last = exc
        raise last or ConfigError(f"{where}: unexpected value {value!r}")
    if typ is typing.Any:
        return value
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if typ is float:
        if isinstance(value, str) and value.strip().lower() in ("inf", "+inf", ".inf", "infinity"):
            return math.inf
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        try:
            value = float(value)
        except OverflowError:
            raise ConfigError(f"{where}: {value!r:.40} is out of range") from None
        if math.isnan(value):
            raise ConfigError(f"{where}: NaN is not a value")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin in (dict, Mapping) or typ in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        return dict(value)
    if isinstance(typ, type) and isinstance(value, typ):
        return value
    if isinstance(typ, type) and hasattr(typ, "from_mapping"):
        return typ.from_mapping(value, where=where)
    if isinstance(typ, type) and dataclasses.is_dataclass(typ):
        return settings_from_mapping(typ, value, where=where)
    raise ConfigError(f"{where}: cannot read a value of type {typ} from {value!r}")


def settings_from_mapping(cls, data, *, where: str, **given):
    """An instance of the settings dataclass ``cls`` from a YAML mapping (module docstring).

    ``given`` are fields supplied by the caller (not read from ``data``). Fields missing from the
    mapping take their defaults. Validation errors of the dataclass become :class:`ConfigError`
    prefixed with ``where``.
    """
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    fields = settings_fields(cls)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown} (known: {sorted(fields)})")
    kwargs = dict(given)
    for name, value in data.items():
        kwargs[name] = _convert(value, fields[name], f"{where}.{name}")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (LPVError, TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc
