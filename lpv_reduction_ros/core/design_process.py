"""The design workflow in a child process, for a caller that must not compute in its own thread.

The reduction node runs its design beside the executor, in a worker thread; a design computed there
would not compute as the tools do (:class:`DesignProcess`). A design already in the cache is read in
the caller's process (nothing is computed, so nothing depends on the thread).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from .cache import ResultCache
from .control_design import SynthesisSettings
from .errors import CacheMissError, LPVError
from .reduction import ReductionConfig
from .sources import ModelSource
from .workflow import ControllerDesign, DesignWorkflow

__all__ = ["DesignProcess"]


class DesignProcess:
    """:meth:`DesignWorkflow.design` in a fresh process, for a caller that must not compute in its own
    (the reduction node: its design runs beside the executor, in a worker thread).

    Why a process: the results depend on the BLAS thread count (module docstring), and OpenBLAS takes
    a thread count only from a process's main thread, so neither the node's one BLAS thread nor the
    engine's own single-thread setting for its barrier would hold in a worker thread (measured: a
    worker-thread design took 210 s instead of 30 s and ended at another bound). The child (spawned,
    no ROS) computes in its main thread exactly as the tools do and stores the results in the cache
    at ``cache_root``; :meth:`run` then reads them from there (cache hits) and returns the design.
    """

    def __init__(self, cache_root: str | Path, source: ModelSource, *, reduction: ReductionConfig | None,
                 synthesis: SynthesisSettings, label: str = "") -> None:
        self.cache_root = Path(cache_root)
        self.args = (source, reduction, synthesis, label)
        self._process = None
        self.computed = False  # whether the child computed a stage (False: everything was in the cache)

    def run(self, progress: Callable[[str], None]) -> ControllerDesign:
        """The design read from the cache; if a stage is missing, start the child, forward its progress
        lines, wait, then read it (typed errors re-raised)."""
        import multiprocessing
        import queue

        from . import errors

        # Everything cached: read it here, without the child (whose start and imports cost seconds);
        # reading computes nothing, so the BLAS threads do not matter. Its lines are said only then.
        lines: list[str] = []
        try:
            with DesignWorkflow(cache=ResultCache(self.cache_root), progress=lines.append, cache_only=True) as wf:
                design = wf.design(self.args[0], reduction=self.args[1], synthesis=self.args[2], label=self.args[3])
        except CacheMissError:
            pass
        else:
            for line in lines:
                progress(line)
            return design
        ctx = multiprocessing.get_context("spawn")
        messages = ctx.Queue()
        self._process = ctx.Process(target=_design_job, args=(str(self.cache_root), *self.args, messages),
                                    name="lpv-design", daemon=True)
        self._process.start()
        failure = None
        while True:
            try:
                kind, text = messages.get(timeout=0.2)
            except queue.Empty:
                if self._process.is_alive():
                    continue
                break
            if kind == "done":
                self.computed = bool(text)
                break
            if kind == "error":
                failure = text
            else:
                progress(text)
        self._process.join()
        if failure is not None:
            name, message = failure
            cls = getattr(errors, name, None)
            raise (cls if isinstance(cls, type) and issubclass(cls, LPVError) else LPVError)(message)
        if self._process.exitcode != 0:
            raise LPVError(f"the design process ended with exit code {self._process.exitcode}")
        source, reduction, synthesis, label = self.args
        with DesignWorkflow(cache=ResultCache(self.cache_root), cache_only=True) as wf:  # read back, silent
            return wf.design(source, reduction=reduction, synthesis=synthesis, label=label)

    def stop(self) -> None:
        """End the child (SIGTERM) if it still runs."""
        if self._process is not None and self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout=10.0)


def _design_job(cache_root: str, source, reduction, synthesis, label, messages) -> None:
    """The child of :class:`DesignProcess`: the design into the cache, progress and errors as messages."""
    computed = False
    try:
        with DesignWorkflow(cache=ResultCache(cache_root), progress=lambda m: messages.put(("progress", m))) as wf:
            d = wf.design(source, reduction=reduction, synthesis=synthesis, label=label)
        computed = not (d.controller.cached and (d.reduction is None or d.reduction.cached))
    except LPVError as exc:
        messages.put(("error", (type(exc).__name__, str(exc))))
    messages.put(("done", computed))
