"""Result folders that are written completely or not at all."""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from .errors import ConfigError

__all__ = ["atomic_result_folder"]


@contextmanager
def atomic_result_folder(path: str | os.PathLike, *, overwrite: bool = False):
    """Yield a temporary folder next to ``path``; on success it is renamed to ``path``.

    On any exception the temporary folder is removed and ``path`` is left as it was. An existing
    ``path`` is refused unless ``overwrite``; then it is replaced only after the new folder is
    complete. The folder is 0755 and the files written with
    :func:`~lpv_reduction_ros.core.document.atomic_write_text` 0644, like the figures.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise ConfigError(f"output folder {path} already exists (choose another, or allow overwriting)")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    os.chmod(tmp, 0o755)  # mkdtemp makes it 0700; a result folder is meant to be read by others
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if path.exists():
        old = path.with_name(f".{path.name}.old.{os.getpid()}")
        os.replace(path, old)
    os.replace(tmp, path)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
