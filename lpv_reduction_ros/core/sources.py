"""Model sources: where an LFT model comes from (the benchmark, or a model document), one resolver.

Every input that names a model (``model:`` of a reduction config, ``plant:`` of a synthesis
config, the nodes' ``model_file`` / ``benchmark.*`` parameters, the demo's benchmark) is resolved by
:func:`model_source_from_mapping` or :func:`model_source` into a :class:`ModelSource`. Its
:meth:`~ModelSource.load` gives the system; :func:`model_sha256` identifies a model by the hash of
its canonical document text, whatever source it came from (the cache keys use it).

YAML form: ``{benchmark: {n_masses: 10, n_rho: 1, coupling: paper}}`` or ``{file: path/to/model.json}``
(a relative path is relative to the file that names it).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from .benchmark import MassSpringDamperSpec, mass_spring_damper
from .document import dumps_system, load_system
from .errors import ConfigError, LPVError
from .lft import LFTSystem

__all__ = ["ModelSource", "BenchmarkSource", "DocumentSource", "MODEL_SOURCES", "model_source_from_mapping",
           "model_source", "model_document_text", "model_sha256"]


class ModelSource:
    """Base class of the model sources: ``load()`` the system, ``to_dict()`` for provenance."""

    kind = ""

    def load(self) -> LFTSystem:
        raise NotImplementedError

    def to_dict(self) -> dict:
        raise NotImplementedError


@dataclass(frozen=True)
class BenchmarkSource(ModelSource):
    """The paper's mass-spring-damper benchmark with the given settings."""

    spec: MassSpringDamperSpec
    kind = "benchmark"

    def load(self) -> LFTSystem:
        return mass_spring_damper(self.spec)

    def to_dict(self) -> dict:
        return {"benchmark": self.spec.to_dict()}

    @classmethod
    def from_mapping(cls, value, *, base_dir: Path | None, where: str) -> BenchmarkSource:
        if value is None:
            value = {}
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}.benchmark: expected a mapping of benchmark settings, got {value!r}")
        try:
            return cls(MassSpringDamperSpec(**value))
        except (TypeError, LPVError) as exc:
            raise ConfigError(f"{where}.benchmark: {exc}") from exc


@dataclass(frozen=True)
class DocumentSource(ModelSource):
    """A model document file (any kind holding an LFT system)."""

    path: str
    kind = "file"

    def load(self) -> LFTSystem:
        return load_system(self.path).system

    def to_dict(self) -> dict:
        return {"file": self.path}

    @classmethod
    def from_mapping(cls, value, *, base_dir: Path | None, where: str) -> DocumentSource:
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{where}.file: expected a model document path, got {value!r}")
        p = Path(value)
        if not p.is_absolute() and base_dir is not None:
            p = Path(base_dir) / p
        return cls(str(p))


#: Registry: the key of a model mapping -> its source class.
MODEL_SOURCES: Mapping[str, Callable[..., ModelSource]] = MappingProxyType({
    "benchmark": BenchmarkSource.from_mapping,
    "file": DocumentSource.from_mapping,
})


def model_source_from_mapping(data, *, base_dir: str | Path | None = None, where: str = "model") -> ModelSource:
    """The source of a model mapping with exactly one key of :data:`MODEL_SOURCES`."""
    if not isinstance(data, Mapping) or len(data) != 1 or next(iter(data)) not in MODEL_SOURCES:
        raise ConfigError(f"{where}: give exactly one of {list(MODEL_SOURCES)} "
                          "(a mapping of benchmark settings, or a model document path)")
    (key, value), = data.items()
    return MODEL_SOURCES[key](value, base_dir=None if base_dir is None else Path(base_dir), where=where)


def model_source(*, model_file: str = "", benchmark: MassSpringDamperSpec | None = None) -> ModelSource:
    """The source of the nodes' parameters: ``model_file`` when set, else the benchmark."""
    if model_file:
        return DocumentSource(str(model_file))
    return BenchmarkSource(benchmark if benchmark is not None else MassSpringDamperSpec())


def model_document_text(system: LFTSystem) -> str:
    """The canonical document text of a model (kind plant, no name or provenance): what the key hashes."""
    return dumps_system(system)


def model_sha256(system: LFTSystem) -> str:
    """sha256 of :func:`model_document_text`: the identity of a model, whatever its source."""
    return hashlib.sha256(model_document_text(system).encode("utf-8")).hexdigest()
