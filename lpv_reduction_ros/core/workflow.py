"""The one design workflow: model source -> reduction -> controller synthesis -> evaluation.

Every entry point (``reduction_node``, ``lpv-reduce``, ``lpv-synthesise``, ``lpv-demo``) builds its
settings objects from its own inputs and calls :class:`DesignWorkflow`; the stages look up and
fill the one :class:`~lpv_reduction_ros.core.cache.ResultCache`, so the same settings give the
same (bit-identical) reduced model and controller everywhere, computed once.

==============  ====================================================  ===========================
stage           input                                                 typed result
==============  ====================================================  ===========================
plant           a :class:`~.sources.ModelSource`                      :class:`PlantModel`
reduction       plant, order, :class:`ReductionSettings`              :class:`ReducedModel`
synthesis       design model document, :class:`SynthesisSettings`     :class:`DesignedController`
evaluation      plant, controller, weights, :class:`EvaluationSettings` ``ControllerEvaluation``
==============  ====================================================  ===========================

Designs are synthesised on the model parsed from its canonical document text, so a reduced model
computed now and the same model read from the cache give the same controller. The stages compute
with BLAS pinned to :data:`BLAS_THREADS` threads, whatever the process had set: the rounding of
the multi-threaded kernels changes the optimiser's path (measured here: the affine order-4
reduction ends at 0.00336374 with 2 threads and at 0.00336386 with 1, and the controller then
designed on it has gamma_opt 0.574 against 2.6), and the nodes run with one BLAS thread for their
loop. Pinned, the reduction node computes what the tools compute.

Examples
--------
>>> from lpv_reduction_ros.core.sources import model_source
>>> from lpv_reduction_ros.core.benchmark import MassSpringDamperSpec
>>> with DesignWorkflow(cache=None) as wf:                                        # doctest: +SKIP
...     plant = wf.plant(model_source(benchmark=MassSpringDamperSpec(n_masses=3)))
...     red = wf.reduce(plant, 2, ReductionSettings(maxit=8))
...     K = wf.synthesise(red.document_text, SynthesisSettings())
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .analysis import BoundCertificate, certificate_arrays, certificate_from_arrays
from .cache import CacheKey, ResultCache, cache_key
from .control_design import (EVALUATION_REVISION, SYNTHESIS_REVISION, ControllerEvaluation, EvaluationSettings,
                             GeneralizedPlantSettings, SynthesisSettings, evaluate_controller)
from .document import SystemDocument, atomic_write_text, dumps_system, load_system, loads_system
from .errors import CacheMissError, ConfigError, LPVError, SolverError
from .lft import LFTSystem
from .reduction import ENGINE_REVISION, FixedStructureReductor, ReductionConfig, ReductionResult, ReductionSettings
from .reduction.reductor import error_time_varying_bound
from .tightness import TimeVaryingLowerBound
from .settings import settings_data
from .sources import ModelSource, model_document_text, model_sha256

__all__ = ["BLAS_THREADS", "DESIGN_MODELS", "PlantModel", "ReducedModel", "DesignedController", "ControllerDesign", "DesignWorkflow",
           "reduction_key", "controller_key", "evaluation_key", "check_reduction_model"]

#: BLAS threads of every computing stage (module docstring); part of every cache key. 2: what the
#: tools used on the 2-core machines the committed results were measured on.
BLAS_THREADS = 2


@contextlib.contextmanager
def _pinned_blas():
    """BLAS at :data:`BLAS_THREADS` threads within the block (checked: OpenBLAS ignores a thread count set
    from any thread but the main one, so a worker thread must find it set already, see reduction_node)."""
    from threadpoolctl import threadpool_info, threadpool_limits

    with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
        # (a library built single-threaded, as SCS's bundled OpenBLAS, stays at 1; a machine with fewer
        # cores cannot reach the count; no library at the count means the setting did not take effect)
        got = [i["num_threads"] for i in threadpool_info() if i.get("user_api") == "blas"]
        want = min(BLAS_THREADS, os.cpu_count() or 1)
        if got and max(got) < want:
            raise ConfigError(f"the design workflow computes with {BLAS_THREADS} BLAS threads, but this thread has {sorted(got)} "
                              "(OpenBLAS takes a thread count only from a process's main thread; see DesignProcess)")
        yield


#: The design models of the paper's experiment: the controller is designed on the full model, on
#: the affine ("unstructured") reduced model, or on the modal reduced model.
DESIGN_MODELS = ("full", "reduced", "modal")

_JSON = {"indent": 1}


@dataclass(frozen=True, eq=False)
class PlantModel:
    """The model of a source, with its canonical document text and its sha256."""

    system: LFTSystem
    document_text: str
    sha256: str
    source: ModelSource


@dataclass(frozen=True, eq=False)
class ReducedModel:
    """A reduction stage result: the reduced model document and the data folder of the reduction.

    ``folder`` (the cache entry, or a scratch folder without cache) holds ``reduced_model.json``,
    ``baseline_model.json``, ``result.json`` (settings, summary, bounds) and ``history.csv``.
    """

    document: SystemDocument
    summary: dict
    folder: Path
    key: CacheKey
    cached: bool

    @property
    def document_text(self) -> str:
        return model_document_text(self.document.system)


@dataclass(frozen=True, eq=False)
class DesignedController:
    """A synthesis stage result: the controller document, the synthesis summary and its certificate.

    ``certificate`` is the synthesis's certificate of the closed loop on the design model (a hint
    for the evaluation, which verifies it in numpy; ``None`` if a cached one could not be read).
    """

    document: SystemDocument
    summary: dict
    certificate: BoundCertificate | None
    key: CacheKey
    cached: bool

    @property
    def system(self) -> LFTSystem:
        return self.document.system


@dataclass(frozen=True, eq=False)
class ControllerDesign:
    """The result of :meth:`DesignWorkflow.design`: plant, reduction (none for the full model), controller."""

    plant: PlantModel
    reduction: ReducedModel | None
    controller: DesignedController

    @property
    def design_model(self) -> SystemDocument:
        if self.reduction is not None:
            return self.reduction.document
        return SystemDocument(self.plant.system, kind="plant", name="full model",
                              provenance={"model": self.plant.source.to_dict()})

    def bounds(self) -> dict:
        """The certified bounds (JSON-ready): of the reduction error and of the designed closed loop."""
        out: dict = {}
        if self.reduction is not None:
            s = self.reduction.summary
            out["reduction"] = {"certified_bound": s["certified_bound"], "frozen_lower_bound": s["frozen_lower_bound"],
                                "time_varying_lower_bound": s["time_varying_lower_bound"], "baseline_bound": s["baseline_bound"]}
        c = self.controller.summary
        out["synthesis"] = {"certified_bound_on_design_model": c["certified_bound"]["gamma"], "gamma_opt": c["gamma_opt"]}
        return out


def reduction_key(plant_sha256: str, order: int, settings: ReductionSettings) -> CacheKey:
    """The cache key of a reduction of the model with document hash ``plant_sha256``."""
    return cache_key("reduction", revision={"engine": ENGINE_REVISION, "blas_threads": BLAS_THREADS}, inputs={"model_sha256": plant_sha256},
                     settings={"order": int(order), "reduction": settings_data(settings)})


def controller_key(design_model_sha256: str, settings: SynthesisSettings | GeneralizedPlantSettings) -> CacheKey:
    """The cache key of a controller designed on the model with document hash ``design_model_sha256``."""
    section = "generalized_plant" if isinstance(settings, GeneralizedPlantSettings) else "synthesis"
    return cache_key("controller", revision={"synthesis": SYNTHESIS_REVISION, "blas_threads": BLAS_THREADS},
                     inputs={"design_model_sha256": design_model_sha256}, settings={section: settings_data(settings)})


def evaluation_key(plant_sha256: str, controller_sha256: str, settings: SynthesisSettings,
                   evaluation: EvaluationSettings, *, certificate_hint: bool = False) -> CacheKey:
    """The cache key of an evaluation of a controller with the plant (only the weights of ``settings`` enter);
    ``certificate_hint``: the synthesis certificate was offered (it may give the bound without an SDP)."""
    return cache_key("evaluation", revision={"evaluation": EVALUATION_REVISION, "blas_threads": BLAS_THREADS},
                     inputs={"model_sha256": plant_sha256, "controller_sha256": controller_sha256,
                             "certificate_hint": bool(certificate_hint)},
                     settings={"weights": {"W_S": settings_data(settings.W_S), "W_KS": settings_data(settings.W_KS)},
                               "evaluation": settings_data(evaluation)})


def _history_csv(result: ReductionResult) -> str:
    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=["stage", "iteration", "gamma", "step", "mu", "evaluations", "elapsed", "certified"])
    wr.writeheader()
    for rec in result.history:
        wr.writerow(rec.to_dict())
    return buf.getvalue()


def _write_reduction(folder: Path, key: CacheKey, order: int, settings: ReductionSettings, plant: PlantModel,
                     result: ReductionResult, tv: TimeVaryingLowerBound | None) -> None:
    import json

    # the time-varying lower bound of G - G_red: null when switched off (tv_max_steps 0)
    summary = {**result.summary(), "time_varying_lower_bound": tv.lower_bound if tv is not None else None}
    tv_data = tv.to_dict() if tv is not None else {"skipped": True}
    provenance = {"producer": "lpv_reduction_ros workflow (fixed-structure reduction)", "model": plant.source.to_dict(),
                  "model_sha256": plant.sha256, "order": order, "settings": settings_data(settings),
                  "cache_key": key.sha256, "certified_bound": result.bound.gamma,
                  "frozen_lower_bound": result.frozen_error.max, "time_varying_lower_bound": summary["time_varying_lower_bound"],
                  "certificate": result.bound.certificate.summary(),
                  "final_multipliers": result.final_multipliers, "final_certified_bound": result.final_bound.gamma}
    atomic_write_text(folder / "reduced_model.json", dumps_system(
        result.reduced, kind="reduced_model", name=f"order-{order} {result.structure.name}", provenance=provenance, **_JSON) + "\n")
    atomic_write_text(folder / "baseline_model.json", dumps_system(
        result.baseline.reduced, kind="reduced_model", name=f"order-{order} balanced truncation",
        provenance={"producer": "LPV balanced truncation (structured Gramians)", "certified_bound": result.baseline_bound.gamma,
                    "a_priori_bound": result.baseline.a_priori_bound}, **_JSON) + "\n")
    atomic_write_text(folder / "result.json", json.dumps(
        {"model": plant.source.to_dict(), "model_sha256": plant.sha256, "order": order, "settings": settings_data(settings),
         "cache_key": key.sha256, "summary": summary, "bound": result.bound.to_dict(), "baseline": result.baseline.to_dict(),
         "baseline_bound": result.baseline_bound.to_dict(), "frozen_error": result.frozen_error.to_dict(),
         "time_varying": tv_data},
        indent=2, allow_nan=False) + "\n")
    atomic_write_text(folder / "history.csv", _history_csv(result))


def _read_reduction(folder: Path, key: CacheKey, cached: bool) -> ReducedModel:
    import json

    data = json.loads((folder / "result.json").read_text(encoding="utf-8"))
    return ReducedModel(document=load_system(folder / "reduced_model.json"), summary=data["summary"], folder=folder,
                        key=key, cached=cached)


class DesignWorkflow:
    """The stages of the design (module docstring), with the cache and progress lines.

    Parameters
    ----------
    cache : ResultCache or None
        ``None``: compute everything, store nothing (``--no-cache``); data folders of reductions
        then go to a scratch folder removed by :meth:`close` (use the workflow as a context manager).
    progress : callable, optional
        Receives one-line progress messages.
    cache_only : bool
        Read the cache, never compute: a reduction or controller not in it raises
        :class:`~lpv_reduction_ros.core.errors.CacheMissError` (needs a cache).
    """

    def __init__(self, *, cache: ResultCache | None, progress: Callable[[str], None] | None = None,
                 cache_only: bool = False) -> None:
        if cache_only and cache is None:
            raise ConfigError("DesignWorkflow: cache_only needs a cache")
        self.cache = cache
        self.cache_only = cache_only
        self.say = progress or (lambda msg: None)
        self._scratch: Path | None = None

    def __enter__(self) -> DesignWorkflow:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._scratch is not None:
            shutil.rmtree(self._scratch, ignore_errors=True)
            self._scratch = None

    def _scratch_folder(self, key: CacheKey) -> Path:
        if self._scratch is None:
            self._scratch = Path(tempfile.mkdtemp(prefix="lpv-workflow-"))
        folder = self._scratch / key.stage / key.sha256
        folder.mkdir(parents=True, exist_ok=True)
        return folder

    def _computing(self, name: str, key: CacheKey) -> None:
        if self.cache_only:
            raise CacheMissError(f"{name}: {key.stage} {key.short} is not in the cache")

    # ------------------------------------------------------------------ stages
    def plant(self, source: ModelSource) -> PlantModel:
        """The model of ``source`` with its canonical document and hash."""
        system = source.load()
        text = model_document_text(system)
        return PlantModel(system=loads_system(text).system, document_text=text, sha256=model_sha256(system), source=source)

    def reduce(self, plant: PlantModel, order: int, settings: ReductionSettings, *, label: str = "") -> ReducedModel:
        """The reduced model of ``plant`` (from the cache on an exact key match, else computed and stored)."""
        key = reduction_key(plant.sha256, order, settings)
        name = label or f"order-{order} reduction"
        if self.cache is not None:
            folder = self.cache.load(key)
            if folder is not None:
                self.say(f"{name}: cache hit {key.short} ({folder})")
                return _read_reduction(folder, key, cached=True)
            self._computing(name, key)
            self.say(f"{name}: cache miss {key.short}; reducing")

        def progress(rec):
            self.say(f"{name}: stage {rec.stage} it {rec.iteration} bound {rec.gamma:.6g} "
                     f"({rec.evaluations} evaluations, {rec.elapsed:.1f} s)")

        with _pinned_blas():
            result = FixedStructureReductor(plant.system).reduce(order, settings=settings, progress=progress)
            tv = error_time_varying_bound(plant.system, result, max_steps=settings.tv_max_steps) if settings.tv_max_steps else None
        beside = (f", {result.final_multipliers} multipliers {result.final_bound.gamma:.6g}" if result.final_multipliers != "dg" else "")
        self.say(f"{name}: certified error bound {result.bound.gamma:.6g}{beside} ({result.wall_time:.1f} s)")
        if tv is not None:
            self.say(f"{name}: time-varying lower bound of the error {tv.lower_bound:.6g} ({tv.wall_time:.1f} s)")
        if self.cache is None:
            folder = self._scratch_folder(key)
            _write_reduction(folder, key, order, settings, plant, result, tv)
        else:
            folder = self.cache.store(key, lambda tmp: _write_reduction(tmp, key, order, settings, plant, result, tv))
        return _read_reduction(folder, key, cached=False)

    def synthesise(self, design_model_text: str, settings: SynthesisSettings | GeneralizedPlantSettings, *,
                   label: str = "") -> DesignedController:
        """The controller designed on the model of ``design_model_text`` (cache on an exact key match).

        With :class:`SynthesisSettings` the model is a plant (mixed-sensitivity design), with
        :class:`GeneralizedPlantSettings` it is a user's generalized plant.
        """
        model = loads_system(design_model_text).system
        text = model_document_text(model)
        key = controller_key(model_sha256(model), settings)
        name = label or "controller"
        if self.cache is not None:
            folder = self.cache.load(key)
            if folder is not None:
                try:
                    doc = load_system(folder / "controller.json")
                    self.say(f"{name}: cache hit {key.short} ({folder})")
                    return DesignedController(document=doc, summary=doc.provenance["synthesis"],
                                              certificate=_load_certificate(folder / "certificate.npz"), key=key, cached=True)
                except (LPVError, KeyError) as exc:
                    self._computing(name, key)
                    self.say(f"{name}: damaged cache entry {folder} ({exc}); synthesising again")
            failure = self.cache.failure(key)
            if failure is not None:
                raise SolverError(f"{failure} (cached failure of the same key {key.short}; delete "
                                  f"{self.cache.entry(key)} to retry)")
            self._computing(name, key)
            self.say(f"{name}: cache miss {key.short}; synthesising on a design model of order {model.nx}")
        t0 = time.perf_counter()
        try:
            with _pinned_blas():
                res = settings.design(loads_system(text).system)
        except LPVError as exc:
            if self.cache is not None:
                self.cache.store_failure(key, f"{type(exc).__name__}: {exc}")
            raise
        summary = {**res.to_dict(), "synthesis_time": time.perf_counter() - t0}
        self.say(f"{name}: gamma_opt {res.gamma_opt:.4g}, certified bound on the design model {res.bound.gamma:.4g} "
                 f"({summary['synthesis_time']:.1f} s)")
        prov = {"producer": "lpv_reduction_ros workflow (LPV synthesis)", "design_model_sha256": model_sha256(model),
                "cache_key": key.sha256, "synthesis": summary, "settings": settings_data(settings),
                "bounds": {"certified_bound_design_model": res.bound.gamma}}
        inputs, outputs = settings.signal_names(model)
        ctext = dumps_system(res.controller, kind="controller", name="LPV controller", provenance=prov, input_names=inputs,
                             output_names=outputs, **_JSON) + "\n"
        if self.cache is not None:
            def write(tmp: Path) -> None:
                atomic_write_text(tmp / "controller.json", ctext)
                np.savez(tmp / "certificate.npz", **certificate_arrays(res.bound.certificate))
            self.cache.store(key, write)
        return DesignedController(document=loads_system(ctext), summary=summary, certificate=res.bound.certificate,
                                  key=key, cached=False)

    def evaluate(self, plant: PlantModel, controller: DesignedController, settings: SynthesisSettings,
                 evaluation: EvaluationSettings, *, designed_on_plant: bool = False, label: str = "") -> ControllerEvaluation:
        """The controller in closed loop with the full plant, from the cache on an exact key match (the
        synthesis certificate is reused when the controller was designed on the plant itself: verified in
        numpy instead of solving that SDP again)."""
        hint = controller.certificate if designed_on_plant else None
        key = evaluation_key(plant.sha256, model_sha256(controller.system), settings, evaluation,
                             certificate_hint=hint is not None)
        name = label or "evaluation"
        if self.cache is not None:
            folder = self.cache.load(key)
            if folder is not None:
                try:
                    ev = ControllerEvaluation.load(folder)
                    self.say(f"{name}: cache hit {key.short}")
                    return ev
                except (OSError, ValueError, KeyError, TypeError, LPVError) as exc:
                    self.say(f"{name}: damaged cache entry {folder} ({exc}); evaluating again")
        with _pinned_blas():
            ev = evaluate_controller(plant.system, controller.system, weights=settings.weights, settings=evaluation,
                                     certificate=hint)
        if self.cache is not None:
            self.cache.store(key, ev.save)
        return ev

    def design(self, source: ModelSource, *, reduction: ReductionConfig | None, synthesis: SynthesisSettings,
               label: str = "") -> ControllerDesign:
        """Plant -> (reduction) -> controller: what the reduction node publishes.

        ``reduction`` is a reduction config (None: design on the full model); its model must be the plant.
        """
        plant = self.plant(source)
        red = None
        if reduction is not None:
            check_reduction_model(plant, reduction.model, where="reduction config")
            red = self.reduce(plant, reduction.order, reduction.settings, label=f"{label} reduction".strip())
        text = red.document_text if red is not None else plant.document_text
        ctrl = self.synthesise(text, synthesis, label=f"{label} controller".strip())
        return ControllerDesign(plant=plant, reduction=red, controller=ctrl)


def check_reduction_model(plant: PlantModel, config_model: ModelSource, *, where: str) -> None:
    """A reduction config names the model it reduces; it must be the plant's (same document hash)."""
    if model_sha256(config_model.load()) != plant.sha256:
        raise ConfigError(f"{where}: the config reduces the model {config_model.to_dict()}, which is not the plant "
                          f"{plant.source.to_dict()} (the model documents differ)")


def _load_certificate(path: Path) -> BoundCertificate | None:
    try:
        with np.load(path, allow_pickle=False) as arrays:
            return certificate_from_arrays(arrays)
    except (OSError, ValueError, LPVError):
        return None
