"""The optimisers of the fixed-structure engine, one strategy class per method (``method=``).

- ``"riccati"`` (:class:`.riccati.RiccatiOptimiser`): the Lyapunov matrix eliminated through the
  KYP lemma; Newton path following on the Riccati-gap barrier in ``(Theta, D, G, gamma)``. Scales to
  closed loops of 100-200 states.
- ``"barrier"`` (:class:`.joint_barrier.JointBarrierOptimiser`): Newton path following on the
  joint barrier in ``(Theta, X, D, G, gamma)``; the earlier default, kept so that its results stay
  reproducible.
- ``"hybrid"`` (:class:`.hybrid.HybridOptimiser`): the gradient-LMI method of the paper's
  reference, one SDP per trial point.
"""

from .base import STEP_CHOICES, EngineOptions, IterationRecord, Optimiser, OptimiserOutcome
from .hybrid import HybridOptimiser
from .joint_barrier import JointBarrierOptimiser
from .riccati import RiccatiOptimiser

__all__ = ["OPTIMISERS", "METHODS", "STEP_CHOICES", "EngineOptions", "IterationRecord", "Optimiser", "OptimiserOutcome",
           "HybridOptimiser", "JointBarrierOptimiser", "RiccatiOptimiser"]

#: ``method=`` name -> optimiser (a registry: a new method is one class and one entry).
OPTIMISERS: dict[str, Optimiser] = {o.name: o for o in (RiccatiOptimiser(), JointBarrierOptimiser(), HybridOptimiser())}
METHODS = tuple(OPTIMISERS)
