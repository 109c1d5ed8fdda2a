"""ROS 2 nodes as child processes: domain lease, isolated environment, start, wait, stop (no rclpy here).

Used by ``lpv-demo`` (its ROS closed loops) and by the tests (the fixtures of test/conftest.py), so
both isolate and stop nodes the same way. Typical use in a test::

    def test_plant(ros_env, start_node):
        plant = start_node(node_command("plant_node", "--ros-args", "-p", "Ts:=0.01"))
        wait_for_output(plant, "ready", timeout=10)
        ...                                  # teardown: SIGINT, wait, then kill

or by hand::

    with NodeGroup() as nodes:
        proc = nodes.start(args, env)

Facts this relies on (docs/ros2-notes.md): isolate with a ROS_DOMAIN_ID in 1..100 and LOCALHOST
discovery, pass ``{**os.environ, ...}`` (never an empty env), stop nodes with SIGINT (SIGKILL leaves
Fast DDS shared-memory files in /dev/shm). Failures raise :class:`RosProcessError` with the log tail.
"""

from __future__ import annotations

import fcntl
import importlib.metadata
import itertools
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Mapping, Sequence

from .core.errors import LPVError

__all__ = ["RosProcessError", "DomainLease", "acquire_domain_id", "make_ros_env", "node_command", "module_command",
           "NodeProcess", "start_node", "stop_node", "wait_for_output", "NodeGroup"]

DOMAIN_MIN = 1
DOMAIN_MAX = 100
_LOCK_DIR = Path(tempfile.gettempdir()) / "lpv_reduction_ros-ros-domains"
_domain_counter = itertools.count()
_log_counter = itertools.count()


class RosProcessError(LPVError, RuntimeError):
    """A node process did not start, did not print what was awaited in time, or did not stop."""


# --------------------------------------------------------------------------------------------
# ROS_DOMAIN_ID allocation

class DomainLease:
    """An exclusively held ROS_DOMAIN_ID (an flock on a per-id file, released on release())."""

    def __init__(self, domain_id: int, fd: int):
        self.domain_id = domain_id
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> "DomainLease":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _worker_index() -> int:
    match = re.search(r"\d+", os.environ.get("PYTEST_XDIST_WORKER", ""))
    return int(match.group()) if match else 0


def acquire_domain_id() -> DomainLease:
    """A ROS_DOMAIN_ID in 1..100 that no other test using this helper holds right now.

    The starting point mixes pid, xdist worker and a per-process counter (so consecutive tests use
    different ids); a file lock per id then makes the choice collision-free across concurrent
    pytest processes on this machine.
    """
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    span = DOMAIN_MAX - DOMAIN_MIN + 1
    base = os.getpid() * 7 + _worker_index() * 13 + next(_domain_counter)
    for offset in range(span):
        domain_id = DOMAIN_MIN + (base + offset) % span
        fd = os.open(_LOCK_DIR / f"{domain_id}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        return DomainLease(domain_id, fd)
    raise RosProcessError(f"all ROS domain ids {DOMAIN_MIN}..{DOMAIN_MAX} are in use")


def make_ros_env(domain_id: int, log_dir: os.PathLike | str,
                 extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment for a child ROS process: the current one plus isolation settings."""
    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    env = {
        **os.environ,
        "ROS_DOMAIN_ID": str(int(domain_id)),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_LOG_DIR": str(log_dir),
        "AMENT_PREFIX_PATH": sys.prefix,
        "PYTHONUNBUFFERED": "1",
    }
    if extra:
        env.update(extra)
    return env


# --------------------------------------------------------------------------------------------
# Commands

def node_command(executable: str, *args: str) -> list[str]:
    """argv running console entry point ``executable`` (e.g. ``"plant_node"``) with this Python.

    Uses the entry point declared in setup.py (installed metadata), so it needs neither the
    script in .venv/bin nor a ``__main__`` block in the module.
    """
    matches = [ep for ep in importlib.metadata.entry_points(group="console_scripts")
               if ep.name == executable and ep.value.startswith("lpv_reduction_ros.")]
    if not matches:
        raise LookupError(f"no console entry point {executable!r} of lpv_reduction_ros is "
                          "installed (run scripts/bootstrap)")
    module, _, attr = matches[0].value.partition(":")
    code = (f"import sys; sys.argv[0] = {executable!r}; from {module} import {attr} as _main; "
            "sys.exit(_main())")
    return [sys.executable, "-c", code, *args]


def module_command(module: str, *args: str) -> list[str]:
    """argv for ``python -m module args...`` with this Python."""
    return [sys.executable, "-m", module, *args]


# --------------------------------------------------------------------------------------------
# Processes

class NodeProcess(subprocess.Popen):
    """Popen with the path of its combined stdout/stderr log (``log_path``, None if piped)."""

    log_path: Path | None = None
    _log_file = None

    def output(self) -> str:
        """Everything the process wrote so far (empty when its output is not logged)."""
        if self.log_path is None or not self.log_path.exists():
            return ""
        return self.log_path.read_text(errors="replace")

    def tail(self, lines: int = 5) -> str:
        """The last lines of the log on one line (for error messages)."""
        return " | ".join(self.output().strip().splitlines()[-lines:])

    def stop(self, timeout: float = 10.0) -> int:
        return stop_node(self, timeout=timeout)


def start_node(args: Sequence[str], env: Mapping[str, str], *, cwd: os.PathLike | str | None = None,
               log_path: os.PathLike | str | None = None, **popen_kwargs) -> NodeProcess:
    """Start ``args`` (a full argv) with ``env``; stdout+stderr go to a log file.

    The log file is ``log_path`` or a new file in ``env["ROS_LOG_DIR"]`` (else the temp dir); pass
    ``stdout=subprocess.PIPE`` to get a pipe instead (then read it, or the child may block).
    """
    args = [str(a) for a in args]
    log_file = None
    if "stdout" not in popen_kwargs:
        if log_path is None:
            directory = Path(env.get("ROS_LOG_DIR") or tempfile.gettempdir())
            directory.mkdir(parents=True, exist_ok=True)
            stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(args[0]).name)[:40]
            log_path = directory / f"proc-{os.getpid()}-{next(_log_counter)}-{stem}.out"
        log_path = Path(log_path)
        log_file = open(log_path, "wb")
        popen_kwargs["stdout"] = log_file
        popen_kwargs.setdefault("stderr", subprocess.STDOUT)
    popen_kwargs.setdefault("stdin", subprocess.DEVNULL)
    try:
        proc = NodeProcess(args, env=dict(env), cwd=cwd, **popen_kwargs)
    except BaseException:
        if log_file is not None:
            log_file.close()
        raise
    proc.log_path = Path(log_path) if log_file is not None else None
    proc._log_file = log_file
    return proc


def stop_node(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """Stop ``proc``: SIGINT, wait up to ``timeout`` s, then SIGTERM, then SIGKILL. Returns rc."""
    try:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.terminate()
                try:
                    proc.wait(timeout=3.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        return proc.returncode
    finally:
        log_file = getattr(proc, "_log_file", None)
        if log_file is not None and not log_file.closed:
            log_file.close()
        for stream in (proc.stdout, proc.stderr):
            if stream is not None and not stream.closed:
                stream.close()


def wait_for_output(proc: NodeProcess, pattern: str, timeout: float = 10.0,
                    *, regex: bool = False, poll: float = 0.05) -> str:
    """Wait until the process log contains ``pattern``; returns the log so far.

    Raises :class:`RosProcessError` (with the log) on timeout or when the process exits first.
    """
    if proc.log_path is None:
        raise ValueError("process output is not logged to a file")
    found = (lambda text: re.search(pattern, text) is not None) if regex else \
        (lambda text: pattern in text)
    deadline = time.monotonic() + timeout
    while True:
        text = proc.output()
        if found(text):
            return text
        if proc.poll() is not None:
            text = proc.output()
            if found(text):
                return text
            raise RosProcessError(f"{proc.args[0]} exited with {proc.returncode} before printing "
                                 f"{pattern!r}; output:\n{text}")
        if time.monotonic() > deadline:
            raise RosProcessError(f"{pattern!r} not printed within {timeout} s; output:\n{text}")
        time.sleep(poll)


class NodeGroup:
    """Starts processes and stops them all (reverse order) on exit / stop_all()."""

    def __init__(self, default_env: Mapping[str, str] | None = None, stop_timeout: float = 10.0):
        self.default_env = default_env
        self.stop_timeout = stop_timeout
        self.processes: list[NodeProcess] = []

    def start(self, args: Sequence[str], env: Mapping[str, str] | None = None,
              **kwargs) -> NodeProcess:
        env = env if env is not None else self.default_env
        if env is None:
            raise ValueError("no env given and no default_env")
        proc = start_node(args, env, **kwargs)
        self.processes.append(proc)
        return proc

    def stop_all(self) -> list[int]:
        """Stop every process (reverse order); returns their exit codes in start order.

        An exception while stopping (a signal: lpv-demo's SIGTERM or Ctrl-C arriving during the
        stop) does not leave the others running: each is stopped (after a second interruption,
        killed), then the first exception is raised again.
        """
        codes = []
        pending = None
        for proc in reversed(self.processes):
            for attempt in range(3):
                try:
                    if attempt == 2:
                        proc.kill()
                    codes.append(stop_node(proc, timeout=self.stop_timeout if attempt == 0 else 3.0))
                    break
                except BaseException as exc:  # noqa: BLE001 - re-raised below, once every process is stopped
                    pending = pending or exc
        self.processes.clear()
        if pending is not None:
            raise pending
        return codes[::-1]

    def __enter__(self) -> "NodeGroup":
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()
