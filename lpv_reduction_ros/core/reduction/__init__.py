"""Model reduction of LFT systems: balanced truncation baseline and fixed-structure synthesis."""

from .balanced import BalancedTruncation, GeneralizedGramians, balanced_truncation, structured_gramians
from .closed_loop import ClosedLoopMap, ControllerShape, system_from_theta, theta_from_system
from .fixed_structure import METHODS, FixedStructureSynthesis, IterationRecord, SynthesisResult
from .reductor import STRUCTURES, FixedStructureReductor, ReductionResult, reduction_generalized_plant, to_structure
from .structure import Structure, block_diagonal_mask, modal, structure_from_mapping, unstructured

__all__ = [
    "BalancedTruncation", "GeneralizedGramians", "balanced_truncation", "structured_gramians",
    "ClosedLoopMap", "ControllerShape", "system_from_theta", "theta_from_system",
    "METHODS", "FixedStructureSynthesis", "IterationRecord", "SynthesisResult",
    "STRUCTURES", "FixedStructureReductor", "ReductionResult", "reduction_generalized_plant", "to_structure",
    "Structure", "block_diagonal_mask", "modal", "structure_from_mapping", "unstructured",
]
