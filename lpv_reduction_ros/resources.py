"""Locate the package's data files (default configuration YAML) without importing ROS.

Search order for the config directory:

1. the ament share directory ``<prefix>/share/lpv_reduction_ros/config`` of every prefix that
   registers the package in the ament resource index: the prefixes in ``AMENT_PREFIX_PATH``
   (colcon ``install/`` after ``source install/setup.bash``), then ``sys.prefix`` (a
   non-editable ``pip install`` into a venv), then the prefix this module is installed under;
2. the source tree ``<repo>/config`` next to this package (a checkout or an editable install,
   where pip does not install ``data_files``).

Only the standard library is used, so :mod:`lpv_reduction_ros.core` may import this module.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE_NAME = "lpv_reduction_ros"

__all__ = ["PACKAGE_NAME", "config_dir", "config_path", "config_search_path", "list_configs", "find_config"]


def _candidate_prefixes() -> list[Path]:
    prefixes: list[Path] = []
    for entry in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if entry:
            prefixes.append(Path(entry))
    prefixes.append(Path(sys.prefix))
    # <prefix>/lib/pythonX.Y/site-packages/lpv_reduction_ros/resources.py -> <prefix>
    here = Path(__file__).resolve().parent
    if here.parent.name in ("site-packages", "dist-packages") and len(here.parents) >= 4:
        prefixes.append(here.parents[3])
    unique: list[Path] = []
    for prefix in prefixes:
        if prefix not in unique:
            unique.append(prefix)
    return unique


def _source_config_dir() -> Path:
    return Path(__file__).resolve().parent.parent / "config"


def config_search_path() -> list[Path]:
    """Candidate config directories in search order (existing or not)."""
    dirs: list[Path] = []
    for prefix in _candidate_prefixes():
        marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE_NAME
        share_config = prefix / "share" / PACKAGE_NAME / "config"
        if marker.is_file() or share_config.is_dir():
            dirs.append(share_config)
    dirs.append(_source_config_dir())
    return dirs


def config_dir() -> Path:
    """The first existing config directory in :func:`config_search_path`."""
    searched = config_search_path()
    for candidate in searched:
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(
        f"no config directory of {PACKAGE_NAME} found; searched: "
        + ", ".join(str(p) for p in searched)
    )


def config_path(name: str) -> Path:
    """Path of the config file ``name`` (e.g. ``"benchmark.yaml"``), first match in search order.

    An absolute or relative path to an existing file is returned unchanged (resolved), so a user
    may pass either a bundled config name or their own file.
    """
    given = Path(name)
    if given.is_file() and (given.is_absolute() or len(given.parts) > 1):
        return given.resolve()
    searched = config_search_path()
    for directory in searched:
        candidate = directory / name
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        f"config file {name!r} not found; searched: " + ", ".join(str(p) for p in searched)
    )


def list_configs() -> list[str]:
    """Names of the ``*.yaml`` files in :func:`config_dir`, sorted."""
    return sorted(p.name for p in config_dir().glob("*.yaml"))


def find_config(name: str, what: str) -> Path:
    """:func:`config_path` for a config file named by a parameter or a config entry: a missing file
    raises :class:`~lpv_reduction_ros.core.errors.ConfigError` naming ``what``.

    The one rule by which the reduction node and the tools find the reduction and synthesis configs
    named in a node parameter file: an absolute path, a relative path with a folder (from the
    working directory), or a file name in the config directory.
    """
    from .core.errors import ConfigError

    try:
        return config_path(name)
    except FileNotFoundError as exc:
        raise ConfigError(f"{what}: {exc}") from None
