"""LPV controller design (paper Section IV-B): weights, mixed-sensitivity plant, synthesis, evaluation.

- :mod:`.weights`: weights from YAML (gains or transfer functions) as LTI LFT systems;
- :mod:`.generalized_plant`: mixed-sensitivity generalized plant keeping the plant's delta channel;
- :mod:`.lpv_synthesis`: Apkarian-Gahinet (1995) Thm 5.1 synthesis, controller scheduled by a copy
  of Delta, with the certified closed-loop bound verified by :mod:`..analysis`;
- :mod:`.design`: :class:`SynthesisSettings` (weights + options) and :func:`design_controller`;
- :mod:`.evaluation`: closed-loop evaluation of any controller with the full plant.
"""

from .generalized_plant import N_CTRL, N_MEAS, loop_channels, mixed_sensitivity_plant, tracking_plant
from .evaluation import EVALUATION_REVISION, ControllerEvaluation, EvaluationSettings, evaluate_controller
from .lpv_synthesis import (SYNTHESIS_REVISION, LPVSynthesisResult, SynthesisOptions, SynthesisWarning, remove_feedthrough,
                            synthesise_lpv)
from .design import GeneralizedPlantSettings, SynthesisSettings, design_controller, load_synthesis_settings
from .weights import PAPER_WEIGHTS, MixedSensitivityWeights, WeightSpec, paper_weights, weight_from_spec, weights_from_config

__all__ = [
    "WeightSpec", "MixedSensitivityWeights", "weight_from_spec", "weights_from_config", "PAPER_WEIGHTS", "paper_weights",
    "mixed_sensitivity_plant", "tracking_plant", "loop_channels", "N_MEAS", "N_CTRL",
    "SYNTHESIS_REVISION", "SynthesisOptions", "LPVSynthesisResult", "SynthesisWarning", "synthesise_lpv", "remove_feedthrough",
    "SynthesisSettings", "GeneralizedPlantSettings", "design_controller", "load_synthesis_settings",
    "EVALUATION_REVISION", "EvaluationSettings", "ControllerEvaluation", "evaluate_controller",
]
