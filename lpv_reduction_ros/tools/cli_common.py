"""Helpers shared by the command-line tools: error handling, benchmark options, JSON output.

The contract of every ``lpv-*`` tool: on success exit code 0; on any deliberate error of the
library (:class:`~lpv_reduction_ros.core.errors.LPVError`), a bad option, or an unreadable file,
exit code 2 with exactly one line ``error: <message>`` on stderr and no traceback. Unexpected
exceptions (bugs) are not caught, so they keep their traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

import yaml

from ..core.benchmark import COUPLINGS, MassSpringDamperSpec
from ..core.document import atomic_write_text
from ..core.errors import ConfigError, LPVError

__all__ = [
    "EXIT_OK",
    "EXIT_ERROR",
    "Terminated",
    "ArgumentParser",
    "run_cli",
    "one_line",
    "add_benchmark_options",
    "benchmark_options_given",
    "benchmark_spec_from_args",
    "dumps_json",
    "write_json",
    "stdout_to_stderr",
    "add_cache_options",
    "cache_from_args",
    "copy_result_files",
]

EXIT_OK = 0
EXIT_ERROR = 2
EXIT_INTERRUPTED = 130


class ArgumentParser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` whose usage errors raise :class:`ConfigError`.

    argparse's own handling prints the usage block and the message on several lines; raising
    lets :func:`run_cli` report it as the one-line ``error: ...`` every tool uses.
    ``--help`` still prints and exits 0.
    """

    def error(self, message: str):  # noqa: D401 - argparse hook
        raise ConfigError(f"{message} (see {self.prog} --help)")


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (never empty)."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


class Terminated(BaseException):
    """SIGTERM or SIGHUP arrived (``timeout``, ``kill``, a cancelled CI job, a closed terminal).

    A :class:`BaseException` like :class:`KeyboardInterrupt`, so that it unwinds through every
    ``finally`` and ``except Exception`` of the tools: child node processes are stopped
    (:class:`~lpv_reduction_ros.ros_processes.NodeGroup`), temporary folders removed
    (:func:`~lpv_reduction_ros.core.results.atomic_result_folder`), and the tool exits ``128 + signal``.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


class _OneShotSignals:
    """Handlers for SIGINT, SIGTERM, SIGHUP: the first raises (KeyboardInterrupt, :class:`Terminated`); later ones are
    ignored, so that a second signal cannot interrupt the cleanup the first one started."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.received: int | None = None
        self.previous: dict = {}

    def __call__(self, signum, _frame) -> None:
        if self.received is not None:
            return
        self.received = signum
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise Terminated(signum)

    def __enter__(self) -> "_OneShotSignals":
        if threading.current_thread() is threading.main_thread():
            self.previous = {sig: signal.signal(sig, self) for sig in self.SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)


def run_cli(main_fn: Callable[[Sequence[str] | None], int], argv: Sequence[str] | None = None) -> int:
    """Run ``main_fn(argv)`` and map expected failures to exit code :data:`EXIT_ERROR`.

    Parameters
    ----------
    main_fn : callable
        The tool's body; takes the argument list (``None`` means ``sys.argv[1:]``) and returns an
        exit code.
    argv : sequence of str, optional
        Arguments passed on to ``main_fn``.

    Returns
    -------
    int
        ``main_fn``'s exit code, :data:`EXIT_ERROR` after an :class:`LPVError`, :class:`OSError`
        or YAML error (reported as ``error: message`` on stderr), 130 after Ctrl-C (SIGINT), 143 after
        SIGTERM, 129 after SIGHUP: each after the cleanup it triggers (:class:`Terminated`).
    """
    with _OneShotSignals():
        try:
            return int(main_fn(argv) or EXIT_OK)
        except (LPVError, OSError, yaml.YAMLError) as exc:
            print(f"error: {one_line(exc)}", file=sys.stderr)
            return EXIT_ERROR
        except KeyboardInterrupt:
            print("error: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        except Terminated as exc:
            print(f"error: terminated by {signal.Signals(exc.signum).name}", file=sys.stderr)
            return 128 + exc.signum


# ---------------------------------------------------------------------- benchmark options
_SPEC_DEFAULTS = MassSpringDamperSpec()
# option destination -> MassSpringDamperSpec field (rho_range maps to two fields)
_BENCHMARK_DESTS = ("n_masses", "n_rho", "coupling", "mass", "damping", "k0", "k_rho", "rho_range")


def add_benchmark_options(parser: argparse.ArgumentParser) -> None:
    """Add the options of the paper's mass-spring-damper benchmark (defaults: the paper's).

    The options default to ``None`` so that a tool can tell whether any was given
    (:func:`benchmark_options_given`); :func:`benchmark_spec_from_args` fills in the defaults.
    """
    d = _SPEC_DEFAULTS
    g = parser.add_argument_group("benchmark model (paper Section IV)")
    g.add_argument("--n-masses", type=int, default=None, metavar="N", help=f"number of masses N (default {d.n_masses})")
    g.add_argument("--n-rho", type=int, default=None, metavar="K",
                   help=f"number of scheduling parameters, spring i uses rho_((i-1) mod K + 1) (default {d.n_rho})")
    g.add_argument("--coupling", choices=COUPLINGS, default=None,
                   help=f"'paper': coupling force uses the neighbour's stiffness as printed; 'symmetric': physical "
                        f"chain (default {d.coupling})")
    g.add_argument("--mass", type=float, default=None, help=f"mass m in kg (default {d.mass})")
    g.add_argument("--damping", type=float, default=None, help=f"damping d in Ns/m (default {d.damping})")
    g.add_argument("--k0", type=float, default=None, help=f"nominal stiffness k0 in N/m (default {d.k0})")
    g.add_argument("--k-rho", type=float, default=None, help=f"stiffness sensitivity k_rho in N/m (default {d.k_rho})")
    g.add_argument("--rho-range", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help=f"physical range of every rho_j (default {d.rho_lo} {d.rho_hi})")


def benchmark_options_given(args: argparse.Namespace) -> list[str]:
    """The benchmark options set on the command line, as option strings (``--n-masses``, ...)."""
    return ["--" + dest.replace("_", "-") for dest in _BENCHMARK_DESTS if getattr(args, dest, None) is not None]


def benchmark_spec_from_args(args: argparse.Namespace) -> MassSpringDamperSpec:
    """The :class:`MassSpringDamperSpec` of the benchmark options (unset ones take the defaults).

    Raises
    ------
    ModelValidationError
        If the values are not a valid benchmark (the message names the setting).
    """
    fields = {}
    for dest in _BENCHMARK_DESTS[:-1]:
        value = getattr(args, dest, None)
        if value is not None:
            fields[dest] = value
    rho_range = getattr(args, "rho_range", None)
    if rho_range is not None:
        fields["rho_lo"], fields["rho_hi"] = float(rho_range[0]), float(rho_range[1])
    return MassSpringDamperSpec(**fields)


# ---------------------------------------------------------------------- JSON output
def dumps_json(obj) -> str:
    """JSON text of a result (strict: NaN or infinity is a bug of the caller and raises ValueError)."""
    return json.dumps(obj, indent=2, allow_nan=False)


def write_json(path: str | Path, obj) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically (no partial file is ever visible)."""
    return atomic_write_text(path, dumps_json(obj) + "\n")


@contextlib.contextmanager
def stdout_to_stderr():
    """Within the block, send everything written to file descriptor 1 to stderr.

    Used while computing a result that is printed as JSON: some solvers (SCS) print from C code
    straight to file descriptor 1, which would corrupt the JSON on stdout.
    """
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no file descriptor 1 (detached process): nothing to protect
        yield
        return
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


# ---------------------------------------------------------------------- the cache
def add_cache_options(parser: argparse.ArgumentParser) -> None:
    """``--cache-dir`` and ``--no-cache`` (every tool that designs uses the one cache, core.cache)."""
    from ..core.cache import CACHE_ENV, default_cache_dir

    parser.add_argument("--cache-dir", default=None,
                        help=f"cache root (default ${CACHE_ENV} or {default_cache_dir()})")
    parser.add_argument("--no-cache", action="store_true", help="compute everything; neither read nor write the cache")


def cache_from_args(args: argparse.Namespace):
    """The :class:`~lpv_reduction_ros.core.cache.ResultCache` of the options, or None with ``--no-cache``.

    The folder is checked first (:func:`~lpv_reduction_ros.core.results.check_writable_folder`): a cache
    folder on a file or in a read-only folder is a :class:`ConfigError` before any computation.
    """
    from ..core.cache import ResultCache, default_cache_dir

    from ..core.results import check_writable_folder

    if args.no_cache:
        return None
    root = Path(args.cache_dir).expanduser() if args.cache_dir else default_cache_dir()
    return ResultCache(check_writable_folder(root, "--cache-dir"))


def copy_result_files(src: Path, dst: Path, names: Sequence[str]) -> None:
    """Copy the named files of a stage folder (e.g. a cache entry) into a result folder."""
    import shutil

    dst.mkdir(parents=True, exist_ok=True)
    for name in names:
        shutil.copyfile(src / name, dst / name)
