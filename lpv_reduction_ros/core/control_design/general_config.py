"""The ``generalized_plant`` section of a synthesis config, read in one place.

``lpv-synthesise`` (tools/synthesise_general.py) and the reduction node
(nodes/reduction_node.py) read a config of this form::

    generalized_plant: {file: my_plant.json, n_meas: 2, n_ctrl: 2}   # document relative to the config
    synthesis: {backoff: 1.05}                                        # SynthesisOptions
    evaluation: {...}                                                 # lpv-synthesise's evaluation only

into a :class:`GeneralizedPlantDesign`: the document's source and the
:class:`~.design.GeneralizedPlantSettings` (part of the controller's cache key), so both give the
same controller from the same cache entry.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from ..errors import ConfigError
from .design import GeneralizedPlantSettings

__all__ = ["GENERAL_KEYS", "GeneralizedPlantDesign", "generalized_plant_from_mapping", "is_generalized_plant_config"]

#: The top-level sections of a generalized-plant synthesis config.
GENERAL_KEYS = frozenset({"generalized_plant", "synthesis", "evaluation"})


@dataclass(frozen=True)
class GeneralizedPlantDesign:
    """A user's generalized plant to design on: its document source and the synthesis settings."""

    source: object  # a core.sources.DocumentSource
    settings: GeneralizedPlantSettings

    def names(self) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
        """``(plant inputs, plant outputs, controller inputs, controller outputs)`` from the document
        (controller names: its measurement and control names, or ``y_i`` / ``u_j`` without names)."""
        from ..document import load_system

        doc = load_system(self.source.path)
        ins, outs = self.settings.signal_names(doc.system, input_names=doc.input_names, output_names=doc.output_names)
        return tuple(doc.input_names), tuple(doc.output_names), ins, outs


def is_generalized_plant_config(data) -> bool:
    """Whether a parsed synthesis config takes the generalized-plant route."""
    return isinstance(data, Mapping) and "generalized_plant" in data


def generalized_plant_from_mapping(data: Mapping, *, base_dir: str | Path, where: str = "config") -> GeneralizedPlantDesign:
    """The design of a parsed generalized-plant config (relative document paths from ``base_dir``)."""
    from ..sources import model_source_from_mapping

    unknown = {k for k in data if not str(k).startswith("_")} - GENERAL_KEYS
    if unknown:
        raise ConfigError(f"{where}: with generalized_plant, sections {sorted(unknown)} do not apply "
                          f"(known: {sorted(GENERAL_KEYS)})")
    gp = data["generalized_plant"]
    if not isinstance(gp, Mapping) or set(gp) != {"file", "n_meas", "n_ctrl"}:
        raise ConfigError(f"{where} generalized_plant: expected exactly the keys file, n_meas, n_ctrl")
    for key in ("synthesis", "evaluation"):
        if data.get(key) is not None and not isinstance(data[key], Mapping):
            raise ConfigError(f"{where}: section {key!r} must be a mapping")
    settings = GeneralizedPlantSettings.from_mapping({"n_meas": gp["n_meas"], "n_ctrl": gp["n_ctrl"],
                                                      "synthesis": data.get("synthesis")})
    source = model_source_from_mapping({"file": gp["file"]}, base_dir=Path(base_dir), where=f"{where} generalized_plant")
    settings.check(source.load())
    return GeneralizedPlantDesign(source=source, settings=settings)
