"""Numerical core of lpv_reduction_ros: LFT models, certified analysis, reduction, synthesis.

This package never imports rclpy; the ROS 2 nodes are thin layers over it.
"""

from .benchmark import COUPLINGS, MassSpringDamperSpec, mass_spring_damper
from .document import SystemDocument, dumps_system, load_system, loads_system, save_system
from .errors import (ConfigError, DocumentError, IllPosedError, InfeasibleError, LPVError, ModelValidationError,
                     SolverError, UnstableSystemError, VerificationError)
from .lft import Block, LFTSystem, Parameter
from .interconnections import difference, lower_lft, series

__all__ = [
    "Block", "LFTSystem", "Parameter", "difference", "lower_lft", "series",
    "MassSpringDamperSpec", "mass_spring_damper", "COUPLINGS",
    "SystemDocument", "dumps_system", "loads_system", "save_system", "load_system",
    "LPVError", "ModelValidationError", "IllPosedError", "UnstableSystemError", "InfeasibleError",
    "SolverError", "VerificationError", "DocumentError", "ConfigError",
]
