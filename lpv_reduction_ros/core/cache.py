"""The one content-addressed result cache, used by every entry point (nodes and tools).

A key is the sha256 of a canonical JSON document holding: the stage (``reduction``,
``controller``, ``evaluation``), the revision of the code that computes it (``ENGINE_REVISION``,
``SYNTHESIS_REVISION``, ``EVALUATION_REVISION``), the hashes of its input model documents, and the data of every field of
its settings objects (:func:`~lpv_reduction_ros.core.settings.settings_data`: a new field joins the
key by itself). An entry is the folder ``<root>/<stage>/<sha256>/``, written in a temporary folder
and renamed into place (complete or absent); its ``key.json`` holds the key document, and an entry
is used only when that text equals the computed one exactly.

The root is ``$LPV_REDUCTION_ROS_CACHE`` if set, else ``~/.cache/lpv_reduction_ros``; every entry
point has ``--no-cache`` (the nodes: ``use_cache: false``).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

from .document import atomic_write_text
from .results import atomic_result_folder

__all__ = ["CACHE_FORMAT", "CacheKey", "cache_key", "ResultCache", "default_cache_dir", "CACHE_ENV"]

CACHE_FORMAT = "lpv-reduction-ros-cache"
CACHE_VERSION = 1
CACHE_ENV = "LPV_REDUCTION_ROS_CACHE"
KEY_FILE = "key.json"
FAILURE_FILE = "failure.json"


def default_cache_dir() -> Path:
    """``$LPV_REDUCTION_ROS_CACHE``, else ``~/.cache/lpv_reduction_ros``."""
    env = os.environ.get(CACHE_ENV, "")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "lpv_reduction_ros"


@dataclass(frozen=True)
class CacheKey:
    """A stage's key: the canonical key document and its sha256."""

    stage: str
    document: str
    sha256: str

    @property
    def short(self) -> str:
        return self.sha256[:12]


def cache_key(stage: str, *, revision: dict, inputs: dict, settings: dict) -> CacheKey:
    """The key of a stage result (module docstring); ``inputs`` hold model document hashes."""
    doc = json.dumps({"format": CACHE_FORMAT, "version": CACHE_VERSION, "stage": stage, "revision": revision,
                      "inputs": inputs, "settings": settings}, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return CacheKey(stage=stage, document=doc, sha256=hashlib.sha256(doc.encode("utf-8")).hexdigest())


class ResultCache:
    """The cache folder (module docstring)."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root).expanduser()

    def entry(self, key: CacheKey) -> Path:
        return self.root / key.stage / key.sha256

    def _matches(self, folder: Path, key: CacheKey) -> bool:
        try:
            return (folder / KEY_FILE).read_text(encoding="utf-8") == key.document
        except OSError:
            return False

    def load(self, key: CacheKey) -> Path | None:
        """The entry folder of ``key`` when it holds a result for exactly that key (else ``None``: compute)."""
        folder = self.entry(key)
        if self._matches(folder, key) and not (folder / FAILURE_FILE).exists():
            return folder
        return None

    def store(self, key: CacheKey, write) -> Path:
        """Write an entry: ``write(folder)`` fills a temporary folder, which then replaces the entry."""
        folder = self.entry(key)
        with atomic_result_folder(folder, overwrite=True) as tmp:
            write(tmp)
            atomic_write_text(tmp / KEY_FILE, key.document)
        return folder

    def failure(self, key: CacheKey) -> str | None:
        """The error of a stage that failed before with exactly this key (the same inputs, settings and revision)."""
        folder = self.entry(key)
        if not self._matches(folder, key):
            return None
        try:
            data = json.loads((folder / FAILURE_FILE).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return str(data.get("error", "failed")) if isinstance(data, dict) else None

    def store_failure(self, key: CacheKey, error: str) -> Path:
        """Remember a failure: a failure is as deterministic as a success (same key, same revision)."""
        return self.store(key, lambda tmp: atomic_write_text(tmp / FAILURE_FILE, json.dumps({"error": error}) + "\n"))
