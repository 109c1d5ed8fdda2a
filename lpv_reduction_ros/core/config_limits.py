"""Strict reading of configuration files: the validation boundary of configs (docs/configuration.md).

Every configuration file the package reads (reduction configs, synthesis configs, structure mask
files, the demo config, node parameter files) is read by :func:`read_config_file` (or its text by
:func:`parse_config_text`) with the :class:`ConfigLimits` in force, *before* any value is used:

1. the size of the file is checked before it is read (``max_bytes``), and it must be UTF-8 text;
2. the YAML is parsed by a safe loader that rejects duplicate mapping keys (PyYAML silently kept
   the last one), aliases and anchors (``&a``/``*a``: a few hundred bytes of nested aliases expand
   to a walk of billions of nodes), and documents nested deeper than ``max_depth``;
3. a walk of the parsed value rejects, naming the path, every ``.nan``, every integer beyond
   ``max_abs_int``, every string longer than ``max_string`` and every non-string mapping key.

Infinity (``.inf``) passes this boundary, because some fields give it a meaning (``gamma_max:
.inf``: no required bound); the field checks of the settings objects reject it everywhere else.
Booleans are never numbers there (:func:`~lpv_reduction_ros.core.settings.settings_from_mapping`).
Every failure is a :class:`~lpv_reduction_ros.core.errors.ConfigError` naming the file and the field.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .document_limits import bounded_text
from .errors import ConfigError

__all__ = ["ConfigLimits", "DEFAULT_CONFIG_LIMITS", "parse_config_text", "read_config_file", "check_output_name"]


@dataclass(frozen=True)
class ConfigLimits:
    """The limits a configuration file must respect (docs/configuration.md, "Limits").

    Attributes
    ----------
    max_bytes : int
        Size of the file (the bundled configs are below 4 kB).
    max_depth : int
        Nesting depth of mappings and lists.
    max_nodes : int
        Number of values (scalars, lists, mappings) in the file.
    max_string : int
        Longest string (a path, a name), in characters.
    max_abs_int : int
        Largest magnitude of an integer (a 400-digit integer is not a setting).
    """

    max_bytes: int = 1 * 2 ** 20
    max_depth: int = 16
    max_nodes: int = 100_000
    max_string: int = 4096
    max_abs_int: int = 2 ** 63 - 1


DEFAULT_CONFIG_LIMITS = ConfigLimits()


class _StrictLoader(yaml.SafeLoader):
    """A SafeLoader without duplicate keys, aliases, or deep nesting (module docstring)."""

    max_depth = DEFAULT_CONFIG_LIMITS.max_depth
    _depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise ConfigError(f"line {event.start_mark.line + 1}: YAML aliases (*{event.anchor}) are not allowed in a config")
        event = self.peek_event()
        if getattr(event, "anchor", None):
            raise ConfigError(f"line {event.start_mark.line + 1}: YAML anchors (&{event.anchor}) are not allowed in a config")
        if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            self._depth += 1
            if self._depth > self.max_depth:
                raise ConfigError(f"line {event.start_mark.line + 1}: nested deeper than the limit of {self.max_depth} levels")
            try:
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    duplicate = key in seen
                except TypeError:  # an unhashable key: the base class reports it
                    break
                if duplicate:
                    raise ConfigError(f"line {key_node.start_mark.line + 1}: duplicate key {key!r} (a config never repeats a key)")
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _walk(value: Any, limits: ConfigLimits) -> None:
    """Reject NaN, huge integers, long strings and non-string keys anywhere, naming the path."""
    stack = [(value, "")]
    count = 0
    while stack:
        item, path = stack.pop()
        count += 1
        if count > limits.max_nodes:
            raise ConfigError(f"more than {limits.max_nodes} values (limit)")
        where = path or "config"
        if isinstance(item, bool) or item is None:
            continue
        if isinstance(item, int):
            if abs(item) > limits.max_abs_int:
                raise ConfigError(f"{where}: integer of {len(str(abs(item)))} digits is out of range")
        elif isinstance(item, float):
            if math.isnan(item):
                raise ConfigError(f"{where}: NaN is not a value")
        elif isinstance(item, str):
            if len(item) > limits.max_string:
                raise ConfigError(f"{where}: longer than {limits.max_string} characters ({len(item)})")
            try:
                item.encode("utf-8")
            except UnicodeEncodeError:
                raise ConfigError(f"{where}: not valid Unicode text") from None
        elif isinstance(item, dict):
            for key, sub in item.items():
                if not isinstance(key, str):
                    raise ConfigError(f"{where}: keys must be strings, got {key!r}")
                stack.append((key, f"{path}.{key}" if path else key))
                stack.append((sub, f"{path}.{key}" if path else key))
        elif isinstance(item, list):
            stack.extend((sub, f"{where}[{i}]") for i, sub in enumerate(item))
        else:  # dates, binary: not a setting of this package
            raise ConfigError(f"{where}: unsupported value of type {type(item).__name__} ({item!r:.40})")


def parse_config_text(text: str | bytes, *, what: str = "config", limits: ConfigLimits = DEFAULT_CONFIG_LIMITS) -> Any:
    """Parse YAML (or JSON, a subset) strictly within ``limits``; an empty text is ``None``.

    Raises
    ------
    ConfigError
        Too large, not UTF-8, not YAML, a duplicate key, an alias, too deep, or a value out of range;
        the message starts with ``what``.
    """
    text = bounded_text(text, max_bytes=limits.max_bytes, what=what, error=ConfigError)
    loader = None
    try:
        loader = _StrictLoader(text)  # its reader rejects control characters here already
        loader.max_depth = limits.max_depth
        data = loader.get_single_data()
    except ConfigError as exc:
        raise ConfigError(f"{what}: {exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{what}: malformed YAML ({' '.join(str(exc).split())})") from None
    except (RecursionError, ValueError, TypeError, OverflowError) as exc:  # constructors of odd scalars
        raise ConfigError(f"{what}: unreadable value ({type(exc).__name__}: {exc})") from None
    finally:
        if loader is not None:
            loader.dispose()
    try:
        _walk(data, limits)
    except ConfigError as exc:
        raise ConfigError(f"{what}: {exc}") from None
    return data


def read_config_file(path: str | os.PathLike, *, what: str = "config", limits: ConfigLimits = DEFAULT_CONFIG_LIMITS) -> Any:
    """:func:`parse_config_text` of the file ``path``; its size is checked before it is read.

    A missing, unreadable or non-regular file is a :class:`ConfigError` naming it.
    """
    path = Path(path)
    label = f"{what} {path}"
    try:
        with open(path, "rb") as fh:
            st = os.fstat(fh.fileno())
            if not _is_regular(st.st_mode):
                raise ConfigError(f"{label}: not a regular file")
            if st.st_size > limits.max_bytes:
                raise ConfigError(f"{label}: {st.st_size} bytes exceed the limit of {limits.max_bytes} bytes")
            raw = fh.read(limits.max_bytes + 1)
    except FileNotFoundError:
        raise ConfigError(f"{label}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{label}: is a folder, not a file") from None
    except OSError as exc:
        raise ConfigError(f"{label}: cannot read ({exc.strerror or exc})") from None
    return parse_config_text(raw, what=label, limits=limits)


def _is_regular(mode: int) -> bool:
    import stat

    return stat.S_ISREG(mode)


#: Longest name of an output file or folder derived from a config (a controller name).
MAX_OUTPUT_NAME = 100


def check_output_name(name: Any, where: str) -> str:
    """``name`` if it can name a file inside an output folder, else :class:`ConfigError` naming ``where``.

    Letters, digits, ``_``, ``-``, ``.`` and ``+``, not starting with ``.`` or ``-``, at most
    :data:`MAX_OUTPUT_NAME` characters: no separator, no ``..``, no absolute path, nothing hidden,
    so a name from a config never writes outside ``--out`` (``../../x`` and ``/tmp/x`` did).
    """
    import re

    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_+][A-Za-z0-9_.+-]*", name) or len(name) > MAX_OUTPUT_NAME:
        raise ConfigError(f"{where}: {name!r} is not a valid name (letters, digits, '_', '-', '.', '+'; not starting with "
                          f"'.' or '-'; at most {MAX_OUTPUT_NAME} characters): it names files inside the output folder")
    return name
