"""Reduction/synthesis node: designs (or loads) the controller and publishes it, latched.

Publishes (RELIABLE, TRANSIENT_LOCAL, depth 1, docs/topics.md):

- ``/lpv/controller``: the controller document (kind ``controller``);
- ``/lpv/design_model``: the document of the model the controller was designed on;
- ``/lpv/bounds``: JSON text with the certified bounds (``{"design_model": ..., "reduction": ..., "synthesis": ...}``).

Three sources, chosen by parameters:

1. ``controller_file`` set: publish that precomputed controller document (and
   ``design_model_file`` / ``bounds_file`` if set). If the document's provenance names a
   ``design_model``, it must equal the ``design_model`` parameter (so a parameter file cannot
   silently publish the controller of another design model).
2. otherwise the design workflow of the core (:class:`~lpv_reduction_ros.core.workflow.DesignWorkflow`):
   a design found complete in the cache is read in the node's process; one to compute runs in a child
   process (:class:`~lpv_reduction_ros.core.design_process.DesignProcess`: its main thread computes
   exactly as the tools do; the node waits in a worker thread and stays responsive to SIGINT/SIGTERM,
   which end the child too), with the settings of the same
   YAML files the tools read: ``reduction_config`` (an ``lpv-reduce`` config; not for the full
   model) and ``synthesis_config`` (the ``weights`` and ``synthesis`` sections of an
   ``lpv-synthesise`` config). A bare file name is looked up in the package's config directory
   (:mod:`lpv_reduction_ros.resources`). Results come from and go to the one cache
   (``cache_dir``, empty: the default one; ``use_cache: false`` computes without it), so the same
   files give the same controller here as in ``lpv-demo`` and ``lpv-synthesise``.
3. ``synthesis_config`` an ``lpv-synthesise`` config of the generalized-plant route
   (``generalized_plant: {file, n_meas, n_ctrl}`` and ``synthesis``; read by
   :func:`~lpv_reduction_ros.core.control_design.general_config.generalized_plant_from_mapping`, as
   ``lpv-synthesise`` reads it): the controller is designed on that user's generalized plant by the
   same workflow and cache (``design_model: full``, no ``reduction_config``); the controller's signal
   names are the generalized plant's measurement and control names, the design model published is
   the generalized plant's document, and its scheduling parameters must be the plant's (``model_file``).

With ``key_file`` the controller document is published signed (``integrity.hmac_sha256``,
:func:`~lpv_reduction_ros.core.integrity.sign_document`), for a controller node that requires
signed documents (its own ``key_file``).
"""

from __future__ import annotations

import contextlib
import json
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import String

from ..core.cache import ResultCache, default_cache_dir
from ..core.config_limits import read_config_file
from ..core.control_design import SynthesisSettings, load_synthesis_settings
from ..core.control_design.general_config import (GeneralizedPlantDesign, generalized_plant_from_mapping,
                                                  is_generalized_plant_config)
from ..core.document import SystemDocument, load_system
from ..core.document_limits import parse_strict_json
from ..core.errors import ConfigError, DocumentError, LPVError
from ..core.integrity import check_integrity, read_key_file, sign_document
from ..core.reduction.config import ReductionConfig, load_reduction_config
from ..core.results import check_writable_folder
from ..core.sources import ModelSource
from ..core.design_process import DesignProcess
from ..core.workflow import DESIGN_MODELS
from ..resources import find_config
from .common import (LATCHED_QOS, TOPIC_BOUNDS, TOPIC_CONTROLLER, TOPIC_DESIGN_MODEL, NodeConfigError, declare, declare_plant_source,
                     warn_unknown_parameters)
from .runner import run_node
from .diagnostics import ERROR, OK, Health, NodeDiagnostics
from .local_bus import LocalBus

NODE_NAME = "reduction_node"

__all__ = ["Publication", "ReductionNodeConfig", "load_precomputed", "ReductionNode", "main"]


@dataclass(frozen=True, eq=False)
class Publication:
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
class ReductionNodeConfig:
    """Frozen configuration of the reduction node (its declared parameters)."""

    plant: ModelSource
    design_model: str
    reduction_config: str
    synthesis_config: str
    cache_dir: str
    use_cache: bool
    controller_file: str
    design_model_file: str
    bounds_file: str
    key_file: str = ""


def load_precomputed(cfg: ReductionNodeConfig) -> Publication:
    """The publication from ``controller_file`` (+ ``design_model_file``, ``bounds_file``)."""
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
            bounds = parse_strict_json(Path(cfg.bounds_file).read_bytes(), what=f"bounds_file {cfg.bounds_file!r}")
        except OSError as exc:
            raise ConfigError(f"bounds_file {cfg.bounds_file!r}: {exc}") from exc
        if not isinstance(bounds, dict):
            raise ConfigError(f"bounds_file {cfg.bounds_file!r}: expected a JSON object")
    else:
        # What is known: bounds stored in the controller's provenance, if any (null otherwise).
        bounds = {"source": "controller_file", "bounds": controller.provenance.get("bounds")}
    return Publication(controller=controller, design_model=design_model, bounds=bounds)


class ReductionNode(Node):
    """The reduction/synthesis node (module docstring)."""

    @staticmethod
    def read_parameters(node) -> ReductionNodeConfig:
        """Declare the parameters on ``node`` (or a ParameterRecorder, for --help); the config."""
        cfg = ReductionNodeConfig(
            plant=declare_plant_source(node),
            design_model=declare(node, "design_model", "full", f"model the controller is designed on: {list(DESIGN_MODELS)}"),
            reduction_config=declare(node, "reduction_config", "",
                                     "lpv-reduce config of the design model (reduced, modal); a path or a bundled config name"),
            synthesis_config=declare(node, "synthesis_config", "",
                                     "lpv-synthesise config: its weights and synthesis options, or its generalized_plant "
                                     "(file, n_meas, n_ctrl) and synthesis options; empty: the default weights"),
            cache_dir=declare(node, "cache_dir", "", f"result cache folder; empty: the default ({default_cache_dir()})"),
            use_cache=declare(node, "use_cache", True, "read and write the result cache"),
            controller_file=declare(node, "controller_file", "", "publish this precomputed controller document"),
            design_model_file=declare(node, "design_model_file", "", "with controller_file: its design model document"),
            bounds_file=declare(node, "bounds_file", "", "with controller_file: bounds JSON to publish"),
            key_file=declare(node, "key_file", "", "HMAC key file; set: the published controller document is signed with "
                                                   "this key (integrity.hmac_sha256, checked by the controller node's key_file)"),
        )
        return cfg

    def __init__(self, *, context=None, bus: LocalBus | None = None) -> None:
        super().__init__(NODE_NAME, context=context)
        cfg = self.read_parameters(self)
        if bus is None:  # composed in loop_node (a bus): the loop checks them against all its nodes
            warn_unknown_parameters(self)
        if cfg.design_model not in DESIGN_MODELS:
            raise NodeConfigError(f"parameter design_model: must be one of {list(DESIGN_MODELS)}, got {cfg.design_model!r}")
        if (cfg.design_model_file or cfg.bounds_file) and not cfg.controller_file:
            raise NodeConfigError("parameters design_model_file/bounds_file: only used together with controller_file")
        self.cfg = cfg
        self.key = read_key_file(cfg.key_file) if cfg.key_file else None
        self.job: DesignProcess | None = None  # the child process computing the design, if any
        self.done = Future()
        self.exit_code = 0
        self.pub_controller = self.create_publisher(String, TOPIC_CONTROLLER, LATCHED_QOS)
        self.pub_model = self.create_publisher(String, TOPIC_DESIGN_MODEL, LATCHED_QOS)
        self.pub_bounds = self.create_publisher(String, TOPIC_BOUNDS, LATCHED_QOS)
        self.published: str = ""  # sha256 of the published controller document
        self.failed = ""
        self.diagnostics = NodeDiagnostics(self, self.health)
        if cfg.controller_file:
            self._publish(load_precomputed(cfg), "controller_file")
            return
        # every setting is read and checked at start (a bad file is a configuration error, exit 2)
        self.general = self._generalized_plant(cfg)
        self.reduction = self._reduction_settings(cfg) if self.general is None else None
        if self.general is not None:
            self.synthesis = self.general.settings
        else:
            self.synthesis = (load_synthesis_settings(find_config(cfg.synthesis_config, "parameter synthesis_config"))
                              if cfg.synthesis_config else SynthesisSettings())
        if cfg.use_cache:  # a cache folder on a file or in a read-only folder: exit 2 now, not a dead worker later
            check_writable_folder(Path(cfg.cache_dir).expanduser() if cfg.cache_dir else default_cache_dir(), "parameter cache_dir")
        self.worker = threading.Thread(target=self._work, name="design", daemon=True)
        self.worker.start()

    @staticmethod
    def _generalized_plant(cfg: ReductionNodeConfig) -> GeneralizedPlantDesign | None:
        """The generalized plant of a ``synthesis_config`` of that route (checked against the plant), else None."""
        if not cfg.synthesis_config:
            return None
        path = find_config(cfg.synthesis_config, "parameter synthesis_config")
        data = read_config_file(path, what=f"parameter synthesis_config {path}")
        if not is_generalized_plant_config(data):
            return None
        where = f"parameter synthesis_config {path}"
        if cfg.design_model != "full" or cfg.reduction_config:
            raise NodeConfigError(f"{where}: a generalized plant is designed on as it is (design_model 'full', "
                                  f"no reduction_config; got {cfg.design_model!r}, {cfg.reduction_config!r})")
        general = generalized_plant_from_mapping(data, base_dir=path.resolve().parent, where=where)
        ours = [p.name for p in general.source.load().parameters]
        plants = [p.name for p in cfg.plant.load().parameters]
        if ours != plants:
            raise NodeConfigError(f"{where}: the generalized plant is scheduled by {ours}, the plant "
                                  f"{cfg.plant.to_dict()} by {plants}")
        return general

    @staticmethod
    def _reduction_settings(cfg: ReductionNodeConfig) -> ReductionConfig | None:
        if cfg.design_model == "full":
            if cfg.reduction_config:
                raise NodeConfigError("parameter reduction_config: not used with design_model 'full' (leave it empty)")
            return None
        if not cfg.reduction_config:
            raise NodeConfigError(f"parameter reduction_config: required for design_model {cfg.design_model!r} "
                                  "(an lpv-reduce config, e.g. reduction_affine.yaml)")
        return load_reduction_config(find_config(cfg.reduction_config, "parameter reduction_config"))

    def _publish(self, result: Publication, origin: str) -> None:
        controller_text = result.controller.dumps()
        if self.key is not None:
            controller_text = sign_document(controller_text, self.key)
        for pub, text in ((self.pub_controller, controller_text),
                          (self.pub_model, result.design_model.dumps() if result.design_model is not None else None),
                          (self.pub_bounds, json.dumps({"design_model": self.cfg.design_model, **result.bounds},
                                                       allow_nan=False))):
            if text is not None:
                msg = String()
                msg.data = text
                pub.publish(msg)
        # the content hash the controller node checks and reports (core/integrity.py)
        self.published = check_integrity(json.loads(controller_text))
        model = "with" if result.design_model is not None else "without"
        signed = ", signed" if self.key is not None else ""
        self.get_logger().info(f"published controller ({self.cfg.design_model} design model, from {origin}, "
                               f"nx={result.controller.system.nx}{signed}) {model} design model document")

    def health(self) -> Health:
        if self.failed:
            level, message, waiting = ERROR, f"design failed: {self.failed[:120]}", "nothing"
        elif self.published:
            level, message, waiting = OK, f"published the {self.cfg.design_model} controller", "nothing (latched)"
        else:
            level, message, waiting = OK, f"designing the {self.cfg.design_model} controller", "the design computation"
        return Health(level=level, message=message, waiting_for=waiting, samples=int(bool(self.published)),
                      values={"controller sha256": self.published or "none", "design model": self.cfg.design_model,
                              "deadline misses": 0, "dropped": 0, "rejected": 0})

    def on_exit(self) -> None:
        """The runner's exit hook: a design still computing in its child process is ended."""
        if self.job is not None:
            self.job.stop()

    def _work(self) -> None:
        log = self.get_logger()
        cfg = self.cfg
        cache = (ResultCache(Path(cfg.cache_dir).expanduser() if cfg.cache_dir else default_cache_dir())
                 if cfg.use_cache else None)
        try:
            # The design is computed in a child process (DesignProcess: its main thread computes as the
            # tools do) into the cache, or into a scratch cache without use_cache; the node reads it back.
            with contextlib.ExitStack() as stack:
                root = cache.root if cache is not None else stack.enter_context(tempfile.TemporaryDirectory(prefix="lpv-design-"))
                source = cfg.plant if self.general is None else self.general.source
                self.job = DesignProcess(root, source, reduction=self.reduction, synthesis=self.synthesis,
                                         label=cfg.design_model)
                design = self.job.run(progress=lambda text: log.info(text))
            self._publish(self._publication(design), "computation" if self.job.computed else "cache")
        except Exception as exc:  # noqa: BLE001 - the node must not stay up publishing nothing (a dead worker did)
            log.error(f"design failed: {exc}" if isinstance(exc, LPVError) else f"design failed: {type(exc).__name__}: {exc}")
            self.failed = str(exc)
            self.exit_code = 1
            self.done.set_result(False)


    def _publication(self, design) -> Publication:
        """The controller document under the design's signal names, its design model and bounds."""
        ctrl, cfg = design.controller, self.cfg
        prov = {**ctrl.document.provenance, "design_model": cfg.design_model}
        if self.general is None:
            names = ctrl.document.input_names, ctrl.document.output_names
            model = design.design_model
        else:
            gp_in, gp_out, *names = self.general.names()
            prov["generalized_plant"] = {**self.general.source.to_dict(), "n_meas": self.synthesis.n_meas,
                                         "n_ctrl": self.synthesis.n_ctrl}
            model = SystemDocument(design.plant.system, kind="generalized_plant", name="generalized plant",
                                   provenance={"model": self.general.source.to_dict()}, input_names=gp_in, output_names=gp_out)
        controller = SystemDocument(ctrl.system, kind="controller", name=f"K ({cfg.design_model})", provenance=prov,
                                    input_names=tuple(names[0]), output_names=tuple(names[1]))
        return Publication(controller=controller, design_model=model, bounds=design.bounds())


def main(args=None) -> int:
    """Entry point (``reduction_node``); returns the process exit code."""
    return run_node(NODE_NAME, ReductionNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
