"""Reduction settings from YAML: the model, the structure and the optimiser options.

::

    model:
      benchmark: {n_masses: 10, n_rho: 1, coupling: paper}   # or  file: path/to/model.json
    reduction:
      order: 4
      structure: affine        # affine | lft | modal | a mapping (see structure_from_mapping)
                               #   or a path to a YAML file holding that mapping
      channels: null           # delta channels of the reduced model per parameter
      fixed_feedthrough: false
      method: barrier          # barrier | hybrid
      tol: 1.0e-4
      maxit: 40
      frozen_points: 41
      starts: 1                # 1 + number of seeded perturbed restarts
      seed: 0
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ..benchmark import MassSpringDamperSpec, mass_spring_damper
from ..document import load_system
from ..errors import ConfigError, LPVError
from ..lft import LFTSystem
from .fixed_structure import ENGINE_REVISION, METHODS
from .reductor import STRUCTURES
from .structure import Structure, structure_from_mapping

__all__ = ["ReductionConfig", "load_reduction_config", "reduction_config_from_mapping"]

_REDUCTION_KEYS = {"order", "structure", "channels", "fixed_feedthrough", "method", "tol", "maxit", "frozen_points",
                   "starts", "seed"}


@dataclass(frozen=True)
class ReductionConfig:
    """Validated reduction settings. ``settings_dict()`` is canonical (used for cache keys)."""

    benchmark: MassSpringDamperSpec | None
    model_file: str | None
    order: int
    structure: Any  # str or mapping
    channels: int | None = None
    fixed_feedthrough: bool = False
    method: str = "barrier"
    tol: float = 1e-4
    maxit: int = 40
    frozen_points: int = 41
    starts: int = 1
    seed: int = 0

    def model(self) -> LFTSystem:
        if self.benchmark is not None:
            return mass_spring_damper(self.benchmark)
        return load_system(self.model_file).system

    def structure_for(self, G: LFTSystem) -> str | Structure:
        if isinstance(self.structure, str):
            return self.structure
        return structure_from_mapping(self.structure, parameters=G.parameters, n_meas=G.nu, n_ctrl=G.ny)

    def settings_dict(self) -> dict:
        return {
            "model": {"benchmark": self.benchmark.to_dict()} if self.benchmark is not None else {"file": self.model_file,
                                                                                                   "sha256": _file_hash(self.model_file)},
            "reduction": {"order": self.order, "structure": self.structure, "channels": self.channels,
                          "fixed_feedthrough": self.fixed_feedthrough, "method": self.method, "tol": self.tol,
                          "maxit": self.maxit, "frozen_points": self.frozen_points, "starts": self.starts, "seed": self.seed,
                          "engine_revision": ENGINE_REVISION},
        }

    def settings_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.settings_dict(), sort_keys=True).encode()).hexdigest()


def _file_hash(path: str | None) -> str | None:
    if path is None:
        return None
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as exc:
        raise ConfigError(f"model.file: cannot read {path}: {exc}") from exc


def _typed(section: dict, key: str, types, default, where: str):
    if key not in section or section[key] is None:
        return default
    v = section[key]
    if isinstance(v, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        raise ConfigError(f"{where}.{key}: expected {types}, got {v!r}")
    if not isinstance(v, types):
        raise ConfigError(f"{where}.{key}: expected {getattr(types, '__name__', types)}, got {v!r}")
    return v


def reduction_config_from_mapping(data: Any, *, base_dir: Path | None = None) -> ReductionConfig:
    """Validate a parsed YAML mapping; every problem raises :class:`ConfigError` naming the key."""
    if not isinstance(data, dict):
        raise ConfigError("config: expected a mapping with 'model' and 'reduction'")
    unknown = set(data) - {"model", "reduction"}
    if unknown:
        raise ConfigError(f"config: unknown sections {sorted(unknown)}")
    model = data.get("model") or {"benchmark": {}}
    if not isinstance(model, dict) or len(set(model) & {"benchmark", "file"}) != 1 or set(model) - {"benchmark", "file"}:
        raise ConfigError("model: give exactly one of 'benchmark' (a mapping) or 'file' (a model document path)")
    bench = None
    mfile = None
    if "benchmark" in model:
        spec = model["benchmark"] or {}
        if not isinstance(spec, dict):
            raise ConfigError("model.benchmark: expected a mapping of benchmark settings")
        try:
            bench = MassSpringDamperSpec(**spec)
        except TypeError as exc:
            raise ConfigError(f"model.benchmark: {exc}") from exc
        except LPVError as exc:
            raise ConfigError(f"model.benchmark: {exc}") from exc
    else:
        if not isinstance(model["file"], str):
            raise ConfigError("model.file: expected a path")
        p = Path(model["file"])
        mfile = str(p if p.is_absolute() or base_dir is None else (base_dir / p))
    red = data.get("reduction")
    if not isinstance(red, dict):
        raise ConfigError("reduction: missing or not a mapping")
    unknown = set(red) - _REDUCTION_KEYS
    if unknown:
        raise ConfigError(f"reduction: unknown keys {sorted(unknown)} (known: {sorted(_REDUCTION_KEYS)})")
    order = _typed(red, "order", int, None, "reduction")
    if order is None:
        raise ConfigError("reduction.order: missing")
    structure = red.get("structure", "affine")
    if isinstance(structure, str) and structure not in STRUCTURES:
        p = Path(structure)
        p = p if p.is_absolute() or base_dir is None else base_dir / p
        try:
            structure = yaml.safe_load(p.read_text())
        except OSError as exc:
            raise ConfigError(f"reduction.structure: {structure!r} is neither one of {STRUCTURES} nor a readable mask file ({exc})") from exc
        except yaml.YAMLError as exc:
            raise ConfigError(f"reduction.structure: mask file {p} is not valid YAML: {exc}") from exc
        if not isinstance(structure, dict):
            raise ConfigError(f"reduction.structure: mask file {p} must hold a mapping")
    elif not isinstance(structure, (str, dict)):
        raise ConfigError("reduction.structure: expected a name, a mapping or a file path")
    method = _typed(red, "method", str, "barrier", "reduction")
    if method not in METHODS:
        raise ConfigError(f"reduction.method: must be one of {METHODS}, got {method!r}")
    tol = float(_typed(red, "tol", (int, float), 1e-4, "reduction"))
    if not tol > 0:
        raise ConfigError(f"reduction.tol: must be positive, got {tol}")
    maxit = _typed(red, "maxit", int, 40, "reduction")
    if maxit < 1:
        raise ConfigError(f"reduction.maxit: must be at least 1, got {maxit}")
    channels = _typed(red, "channels", int, None, "reduction")
    if channels is not None and channels < 1:
        raise ConfigError(f"reduction.channels: must be at least 1, got {channels}")
    fp = _typed(red, "frozen_points", int, 41, "reduction")
    if fp < 2:
        raise ConfigError(f"reduction.frozen_points: must be at least 2, got {fp}")
    ff = _typed(red, "fixed_feedthrough", bool, False, "reduction")
    starts = _typed(red, "starts", int, 1, "reduction")
    if starts < 1:
        raise ConfigError(f"reduction.starts: must be at least 1, got {starts}")
    seed = _typed(red, "seed", int, 0, "reduction")
    return ReductionConfig(benchmark=bench, model_file=mfile, order=order, structure=structure, channels=channels,
                           fixed_feedthrough=ff, method=method, tol=tol, maxit=maxit, frozen_points=fp, starts=starts, seed=seed)


def load_reduction_config(path: str | Path) -> ReductionConfig:
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"config file not found: {path}") from exc
    except OSError as exc:
        raise ConfigError(f"config file {path} cannot be read: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {exc}") from exc
    return reduction_config_from_mapping(data, base_dir=path.parent)
