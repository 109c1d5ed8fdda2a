"""The registry of reduced-model structures: name -> mask factory and start heuristic.

A structure name in a config file, a node parameter or ``ReductionSettings(structure=...)`` is
looked up here, and only here. Each entry builds the :class:`~.structure.Structure` (free/fixed
masks) for a model and an order, and says how the optimiser's start is made from the
balanced-truncation baseline. A structure given as masks (``structure_from_mapping``, kind
``"custom"``) starts from the padded baseline.

==========  =================================================================================
name        structure
==========  =================================================================================
``affine``  every entry free but ``Dvw = 0``: affine in delta, ``order + min(nu, ny)`` channels
            per parameter (the paper's "unstructured" reduced model)
``lft``     every entry free (rational in delta), ``order`` channels per parameter
``modal``   ``A(delta)`` 2x2 block diagonal for every delta (one parameter), ``order`` channels
==========  =================================================================================

Adding a structure is adding an entry to :data:`STRUCTURES`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from ..errors import ModelValidationError
from ..lft import LFTSystem
from .starts import modal_start, padded_start
from .structure import Structure, modal, unstructured

__all__ = ["StructureKind", "STRUCTURES", "to_structure", "start_for"]


@dataclass(frozen=True)
class StructureKind:
    """A registry entry: ``mask(G, order, channels, fixed_feedthrough) -> Structure`` and
    ``start(affine_baseline, structure) -> LFTSystem``."""

    name: str
    mask: Callable[[LFTSystem, int, int | None, np.ndarray | None], Structure]
    start: Callable[[LFTSystem, Structure], LFTSystem]


def _unstructured(parameterization: str):
    def mask(G: LFTSystem, order: int, channels: int | None, Dfix: np.ndarray | None) -> Structure:
        default = order + min(G.nu, G.ny) if parameterization == "affine" else order
        k = default if channels is None else int(channels)
        used = [p for p in G.parameters if G.block_sizes_by_parameter()[p.name] > 0]
        return unstructured(order, parameters=used, channels={p.name: k for p in used}, n_meas=G.nu, n_ctrl=G.ny,
                            parameterization=parameterization, fixed_feedthrough=Dfix)
    return mask


def _modal(G: LFTSystem, order: int, channels: int | None, Dfix: np.ndarray | None) -> Structure:
    if G.n_parameters != 1:
        raise ModelValidationError("structure 'modal' is implemented for one scheduling parameter")
    return modal(order, parameter=G.parameters[0], n_meas=G.nu, n_ctrl=G.ny, fixed_feedthrough=Dfix)


STRUCTURES = MappingProxyType({
    "affine": StructureKind("affine", _unstructured("affine"), padded_start),
    "lft": StructureKind("lft", _unstructured("lft"), padded_start),
    "modal": StructureKind("modal", _modal, modal_start),
})


def to_structure(G: LFTSystem, order: int, structure: str, *, channels: int | None = None,
                 fixed_feedthrough: bool = False) -> Structure:
    """The :class:`Structure` of the registered structure ``structure`` for ``G`` and ``order``."""
    kind = STRUCTURES.get(structure) if isinstance(structure, str) else None
    if kind is None:
        raise ModelValidationError(f"structure: must be one of {list(STRUCTURES)} or a Structure, got {structure!r}")
    Dfix = G.frozen_matrices([p.center for p in G.parameters])[3] if fixed_feedthrough else None
    return kind.mask(G, order, channels, Dfix)


def start_for(affine: LFTSystem, struct: Structure) -> LFTSystem:
    """The start of ``struct`` from the affine baseline, by its registry entry (custom masks: padded)."""
    kind = STRUCTURES.get(struct.kind)
    return (kind.start if kind is not None else padded_start)(affine, struct)
