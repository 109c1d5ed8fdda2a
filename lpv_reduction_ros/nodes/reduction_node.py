"""Reduction/synthesis node: computes or loads the controller and publishes it, latched.

Publishes (RELIABLE, TRANSIENT_LOCAL, depth 1, docs/topics.md):

- ``/lpv/controller``: the controller document (kind ``controller``);
- ``/lpv/design_model``: the document of the model the controller was designed on;
- ``/lpv/bounds``: JSON text with the certified bounds (``{"design_model": ..., "bounds": {...}}``).

Two sources, chosen by parameters:

1. ``controller_file`` set: publish that precomputed controller document (and
   ``design_model_file`` / ``bounds_file`` if set). If the document's provenance names a
   ``design_model``, it must equal the ``design_model`` parameter (so a parameter file cannot
   silently publish the controller of another design model).
2. otherwise compute through the core with one call, :func:`compute_design`, in a worker thread
   (the node stays responsive to SIGINT/SIGTERM), with an optional cache: in
   ``cache_dir/<sha256>/`` the canonical JSON of the settings (``settings.json``) and its
   ``settings.sha256`` sit next to the results; a cached result is reused only when the stored
   settings text equals the current canonical settings exactly (plant and weights enter by the
   sha256 of their content, not by path).
"""

from __future__ import annotations

import hashlib
import json
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import String

import lpv_reduction_ros

from ..core.document import SystemDocument, atomic_write_text, load_system
from ..core.errors import ConfigError, DocumentError, LPVError
from ..core.lft import LFTSystem
from .common import (LATCHED_QOS, TOPIC_BOUNDS, TOPIC_CONTROLLER, TOPIC_DESIGN_MODEL, NodeConfigError, PlantSource,
                     declare, declare_plant_source, load_plant, run_node, warn_unknown_parameters)

NODE_NAME = "reduction_node"
DESIGN_MODELS = ("full", "reduced", "modal")

__all__ = ["DesignResult", "ReductionConfig", "compute_design", "canonical_settings", "settings_digest",
           "cache_load", "cache_store", "ReductionNode", "main"]


@dataclass(frozen=True, eq=False)
class DesignResult:
    """What the node publishes: controller and design-model documents, bounds (JSON object)."""

    controller: SystemDocument
    design_model: SystemDocument | None
    bounds: dict

    def __post_init__(self) -> None:
        if self.controller.kind != "controller":
            raise DocumentError(f"controller document: kind must be 'controller', got {self.controller.kind!r}")
        if not isinstance(self.bounds, dict):
            raise DocumentError("bounds: must be a JSON object")


@dataclass(frozen=True)
class ReductionConfig:
    """Frozen configuration of the reduction node."""

    plant: PlantSource
    design_model: str
    order: int
    structure: str
    weights_file: str
    cache_dir: str
    controller_file: str
    design_model_file: str
    bounds_file: str


def _file_sha256(path: str, what: str) -> str:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as exc:
        raise ConfigError(f"{what} {path!r} cannot be read: {exc}") from exc


def canonical_settings(cfg: ReductionConfig) -> str:
    """Canonical JSON text of everything the computed result depends on (sorted keys, no spaces)."""
    plant = ({"model_file_sha256": _file_sha256(cfg.plant.model_file, "model_file")} if cfg.plant.model_file
             else {"benchmark": cfg.plant.benchmark.to_dict()})
    settings = {
        "software": {"package": "lpv_reduction_ros", "version": lpv_reduction_ros.__version__},
        "plant": plant,
        "design_model": cfg.design_model,
        "order": cfg.order if cfg.design_model != "full" else None,
        "structure": cfg.structure if cfg.design_model != "full" else None,
        "weights": {"file_sha256": _file_sha256(cfg.weights_file, "weights_file")} if cfg.weights_file else "default",
    }
    return json.dumps(settings, sort_keys=True, separators=(",", ":"), allow_nan=False)


def settings_digest(settings_text: str) -> str:
    """sha256 (hex) of the canonical settings text."""
    return hashlib.sha256(settings_text.encode("utf-8")).hexdigest()


def _result_texts(result: DesignResult) -> dict[str, str]:
    out = {"controller.json": result.controller.dumps(indent=1) + "\n",
           "bounds.json": json.dumps(result.bounds, indent=1, sort_keys=True, allow_nan=False) + "\n"}
    if result.design_model is not None:
        out["design_model.json"] = result.design_model.dumps(indent=1) + "\n"
    return out


def cache_store(cache_dir: str | Path, settings_text: str, result: DesignResult) -> Path:
    """Store ``result`` under ``cache_dir/<digest>/``; the settings files are written last, so an
    interrupted store is never taken for a valid entry."""
    digest = settings_digest(settings_text)
    folder = Path(cache_dir) / digest
    for name, text in _result_texts(result).items():
        atomic_write_text(folder / name, text)
    atomic_write_text(folder / "settings.json", settings_text)
    atomic_write_text(folder / "settings.sha256", digest + "\n")
    return folder


def cache_load(cache_dir: str | Path, settings_text: str) -> DesignResult | None:
    """The cached result for exactly these settings, or ``None`` when there is none.

    An entry counts only if its ``settings.json`` equals ``settings_text`` byte for byte and its
    ``settings.sha256`` equals the digest; a damaged entry raises :class:`DocumentError`.
    """
    digest = settings_digest(settings_text)
    folder = Path(cache_dir) / digest
    try:
        stored = (folder / "settings.json").read_text(encoding="utf-8")
        stored_digest = (folder / "settings.sha256").read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        return None
    if stored != settings_text or stored_digest != digest:
        return None
    controller = load_system(folder / "controller.json")
    model_path = folder / "design_model.json"
    design_model = load_system(model_path) if model_path.exists() else None
    try:
        bounds = json.loads((folder / "bounds.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise DocumentError(f"cache entry {folder}: bounds.json unreadable: {exc}") from exc
    return DesignResult(controller=controller, design_model=design_model, bounds=bounds)


def compute_design(plant: LFTSystem, cfg: ReductionConfig, *, progress: Callable[[str], None]) -> DesignResult:
    """Reduce (for ``reduced``/``modal``) and synthesise through the core: the single call site.

    It calls ``lpv_reduction_ros.core.pipeline.design_controller(plant, *, design_model, order,
    structure, weights_file, progress)``, which must return an object with ``controller``
    (SystemDocument, kind ``controller``), ``design_model`` (SystemDocument) and ``bounds`` (dict).

    Raises
    ------
    ConfigError
        When that core function is not available in this installation.
    """
    try:
        from ..core.pipeline import design_controller
    except ImportError as exc:
        raise ConfigError(
            "computing the design is not available in this installation (lpv_reduction_ros.core.pipeline."
            f"design_controller: {exc}); set the parameter controller_file to publish a precomputed controller"
        ) from exc
    out = design_controller(plant, design_model=cfg.design_model, order=cfg.order, structure=cfg.structure,
                            weights_file=cfg.weights_file, progress=progress)
    return DesignResult(controller=out.controller, design_model=out.design_model, bounds=dict(out.bounds))


def load_precomputed(cfg: ReductionConfig) -> DesignResult:
    """The result from ``controller_file`` (+ ``design_model_file``, ``bounds_file``)."""
    controller = load_system(cfg.controller_file)
    if controller.kind != "controller":
        raise DocumentError(f"controller_file {cfg.controller_file}: kind is {controller.kind!r}, expected 'controller'")
    named = controller.provenance.get("design_model")
    if named is not None and named != cfg.design_model:
        raise ConfigError(f"controller_file {cfg.controller_file} was designed on the {named!r} model, but the "
                          f"parameter design_model is {cfg.design_model!r}")
    design_model = load_system(cfg.design_model_file) if cfg.design_model_file else None
    if cfg.bounds_file:
        try:
            bounds = json.loads(Path(cfg.bounds_file).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"bounds_file {cfg.bounds_file!r}: {exc}") from exc
        if not isinstance(bounds, dict):
            raise ConfigError(f"bounds_file {cfg.bounds_file!r}: expected a JSON object")
    else:
        # What is known: bounds stored in the controller's provenance, if any (null otherwise).
        bounds = {"source": "controller_file", "bounds": controller.provenance.get("bounds")}
    return DesignResult(controller=controller, design_model=design_model, bounds=bounds)


class ReductionNode(Node):
    """The reduction/synthesis node (module docstring)."""

    def __init__(self, *, context=None) -> None:
        super().__init__(NODE_NAME, context=context)
        cfg = ReductionConfig(
            plant=declare_plant_source(self),
            design_model=declare(self, "design_model", "full", f"model the controller is designed on: {list(DESIGN_MODELS)}"),
            order=declare(self, "order", 4, "order of the reduced model (reduced, modal)", min_value=0, max_value=10000),
            structure=declare(self, "structure", "unstructured", "structure of the reduced model (passed to the reduction)"),
            weights_file=declare(self, "weights_file", "", "mixed-sensitivity weights YAML; empty: the default weights"),
            cache_dir=declare(self, "cache_dir", "", "folder of cached results; empty: no cache"),
            controller_file=declare(self, "controller_file", "", "publish this precomputed controller document"),
            design_model_file=declare(self, "design_model_file", "", "with controller_file: its design model document"),
            bounds_file=declare(self, "bounds_file", "", "with controller_file: bounds JSON to publish"),
        )
        warn_unknown_parameters(self)
        if cfg.design_model not in DESIGN_MODELS:
            raise NodeConfigError(f"parameter design_model: must be one of {list(DESIGN_MODELS)}, got {cfg.design_model!r}")
        if cfg.design_model != "full" and cfg.order < 1 and not cfg.controller_file:
            raise NodeConfigError(f"parameter order: must be at least 1 for design_model {cfg.design_model!r}")
        if (cfg.design_model_file or cfg.bounds_file) and not cfg.controller_file:
            raise NodeConfigError("parameters design_model_file/bounds_file: only used together with controller_file")
        self.cfg = cfg
        self.done = Future()
        self.exit_code = 0
        self.pub_controller = self.create_publisher(String, TOPIC_CONTROLLER, LATCHED_QOS)
        self.pub_model = self.create_publisher(String, TOPIC_DESIGN_MODEL, LATCHED_QOS)
        self.pub_bounds = self.create_publisher(String, TOPIC_BOUNDS, LATCHED_QOS)
        if cfg.controller_file:
            self._publish(load_precomputed(cfg), "controller_file")
        else:
            self.plant = load_plant(cfg.plant)
            self.settings_text = canonical_settings(cfg)
            self.worker = threading.Thread(target=self._work, name="design", daemon=True)
            self.worker.start()

    def _publish(self, result: DesignResult, origin: str) -> None:
        for pub, text in ((self.pub_controller, result.controller.dumps()),
                          (self.pub_model, result.design_model.dumps() if result.design_model is not None else None),
                          (self.pub_bounds, json.dumps({"design_model": self.cfg.design_model, **result.bounds},
                                                       allow_nan=False))):
            if text is not None:
                msg = String()
                msg.data = text
                pub.publish(msg)
        model = "with" if result.design_model is not None else "without"
        self.get_logger().info(f"published controller ({self.cfg.design_model} design model, from {origin}, "
                               f"nx={result.controller.system.nx}) {model} design model document")

    def _work(self) -> None:
        log = self.get_logger()
        try:
            result = None
            if self.cfg.cache_dir:
                result = cache_load(self.cfg.cache_dir, self.settings_text)
                log.info("cache hit: reusing the stored result" if result is not None else
                         f"cache miss (settings {settings_digest(self.settings_text)[:12]})")
            origin = "cache"
            if result is None:
                origin = "computation"
                log.info(f"computing: design model {self.cfg.design_model}, order {self.cfg.order}, "
                         f"structure {self.cfg.structure}")
                result = compute_design(self.plant, self.cfg, progress=lambda text: log.info(text))
                if self.cfg.cache_dir:
                    folder = cache_store(self.cfg.cache_dir, self.settings_text, result)
                    log.info(f"stored the result in {folder}")
            self._publish(result, origin)
        except LPVError as exc:
            log.error(f"design failed: {exc}")
            self.exit_code = 1
            self.done.set_result(False)


def main(args=None) -> int:
    """Entry point (``reduction_node``); returns the process exit code."""
    return run_node(NODE_NAME, ReductionNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
