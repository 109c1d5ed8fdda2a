"""Certified bounds with the Lyapunov matrix eliminated: Riccati solutions of the KYP inequality.

For fixed multipliers (and a fixed controller) the certified-bound LMI is a KYP inequality in the
Lyapunov matrix ``X``; whether it has a solution is decided by a Hamiltonian matrix in ``O(n^3)``,
and its extremal solutions give a smooth convex barrier of the remaining variables. This package
holds that machinery; :mod:`..analysis` and the fixed-structure engine use it (``method="riccati"``).
"""

from .barrier import BarrierState, GapBarrier
from .family import FamilyPoint, LMIFamily
from .riccati import LyapunovSolver, RiccatiPair, riccati_pair

__all__ = ["BarrierState", "GapBarrier", "FamilyPoint", "LMIFamily", "LyapunovSolver", "RiccatiPair", "riccati_pair"]
