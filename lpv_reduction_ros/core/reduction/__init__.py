"""Model reduction of LFT systems: balanced truncation baseline and fixed-structure synthesis.

``FixedStructureReductor(G).reduce(order, settings=ReductionSettings(...))`` (pyMOR style); the
structures are those of :data:`STRUCTURES` (the registry, :mod:`.registry`).
"""

from .balanced import BalancedTruncation, GeneralizedGramians, balanced_truncation, structured_gramians
from .closed_loop import ClosedLoopMap, ControllerShape, system_from_theta, theta_from_system
from .config import ENGINE, ReductionConfig, ReductionSettings, load_reduction_config, reduction_config_from_mapping
from .gramians_riccati import GRAMIAN_METHODS, riccati_gramians
from .fixed_structure import ENGINE_REVISION, METHODS, FixedStructureSynthesis, IterationRecord, SynthesisResult, choose_method
from .registry import STRUCTURES, StructureKind, to_structure
from .reductor import FixedStructureReductor, ReductionResult, reduction_generalized_plant
from .structure import Structure, block_diagonal_mask, modal, structure_from_mapping, unstructured

__all__ = [
    "BalancedTruncation", "GeneralizedGramians", "balanced_truncation", "structured_gramians",
    "ClosedLoopMap", "ControllerShape", "system_from_theta", "theta_from_system",
    "ENGINE", "ReductionConfig", "ReductionSettings", "load_reduction_config", "reduction_config_from_mapping",
    "GRAMIAN_METHODS", "riccati_gramians",
    "ENGINE_REVISION", "METHODS", "choose_method", "FixedStructureSynthesis", "IterationRecord", "SynthesisResult",
    "STRUCTURES", "StructureKind", "to_structure",
    "FixedStructureReductor", "ReductionResult", "reduction_generalized_plant",
    "Structure", "block_diagonal_mask", "modal", "structure_from_mapping", "unstructured",
]
