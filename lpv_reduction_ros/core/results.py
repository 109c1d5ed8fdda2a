"""Result folders that are written completely or not at all, checked before any computation.

A result folder ``DIR`` is written in a hidden temporary folder ``.DIR.tmp-<pid>-<random>`` next to
it and renamed into place when complete. The process id in the name lets the next writer of the
same folder remove what a killed writer left (:func:`clean_stale_folders`: a temporary or
set-aside folder whose process is gone); a running writer's folders are never touched.

Replacing an existing ``DIR`` (``overwrite``) exchanges the two folders in one ``renameat2(...,
RENAME_EXCHANGE)`` system call on Linux, so ``DIR`` always exists, holding the old or the new
result; elsewhere (or on a file system without it) the old folder is renamed aside first, the new
one renamed in, and the old one removed.
"""

from __future__ import annotations

import ctypes
import errno
import os
import re
import secrets
import shutil
from contextlib import contextmanager
from pathlib import Path

from .errors import ConfigError

__all__ = ["atomic_result_folder", "check_output_folder", "check_writable_folder", "clean_stale_folders", "exchange_paths"]

_STALE = re.compile(r"\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)-[0-9a-f]+")


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def clean_stale_folders(path: str | os.PathLike) -> list[Path]:
    """Remove the temporary and set-aside folders of ``path`` left by processes that are gone; returns them."""
    path = Path(path)
    removed = []
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return removed
    for entry in entries:
        match = _STALE.fullmatch(entry.name)
        if match is None or match.group("name") != path.name or _pid_alive(int(match.group("pid"))):
            continue
        try:
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
                removed.append(Path(entry.path))
        except OSError:
            pass  # another process cleans it at the same time, or it is not ours to remove
    return removed


def check_writable_folder(folder: str | os.PathLike, where: str) -> Path:
    """``folder`` if it is, or can be created as, a folder this process can write into (nothing is created).

    Raises
    ------
    ConfigError
        Naming ``where``: an existing non-folder on the way, or a read-only ancestor.
    """
    folder = Path(folder).expanduser()
    probe = folder
    while True:
        if probe.exists():
            if not probe.is_dir():
                raise ConfigError(f"{where}: {probe} is not a folder" + ("" if probe == folder else f" (on the way to {folder})"))
            if not os.access(probe, os.W_OK | os.X_OK):
                raise ConfigError(f"{where}: cannot write in {probe} (permission denied)")
            return folder
        if probe.parent == probe:
            raise ConfigError(f"{where}: no existing folder on the way to {folder}")
        probe = probe.parent


def check_output_folder(path: str | os.PathLike, *, overwrite: bool, where: str = "--out") -> Path:
    """Check a result folder before any computation: absent (or ``overwrite``), its parent writable.

    Stale temporary folders of killed writers of ``path`` are removed here (module docstring).
    """
    path = Path(path)
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise ConfigError(f"output folder {path} already exists (choose another, or allow overwriting)")
        if not path.is_dir():
            raise ConfigError(f"{where}: {path} exists and is not a folder")
    check_writable_folder(path.parent, where)
    clean_stale_folders(path)
    return path


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _renameat2():
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


def exchange_paths(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Swap ``a`` and ``b`` atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False where unsupported."""
    fn = _renameat2()
    if fn is None:
        return False
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(a))


@contextmanager
def atomic_result_folder(path: str | os.PathLike, *, overwrite: bool = False):
    """Yield a temporary folder next to ``path``; on success it becomes ``path`` (module docstring).

    On any exception the temporary folder is removed and ``path`` is left as it was. An existing
    ``path`` is refused unless ``overwrite``; then it is replaced only after the new folder is
    complete, and atomically where the system allows. The folder is 0755 and the files written with
    :func:`~lpv_reduction_ros.core.document.atomic_write_text` 0644, like the figures.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise ConfigError(f"output folder {path} already exists (choose another, or allow overwriting)")
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_folders(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}")
    tmp.mkdir(mode=0o755)
    os.chmod(tmp, 0o755)  # whatever the umask: a result folder is meant to be read by others
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if path.is_dir() and not path.is_symlink() and exchange_paths(tmp, path):
        shutil.rmtree(tmp, ignore_errors=True)  # it holds the old result now
        return
    old = None
    if path.exists():
        old = path.with_name(f".{path.name}.old-{os.getpid()}-{secrets.token_hex(4)}")
        os.replace(path, old)
    os.replace(tmp, path)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
