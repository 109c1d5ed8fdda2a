"""The controller design of the workflow: mixed-sensitivity weights + LPV synthesis, one call.

:class:`SynthesisSettings` holds everything a designed controller depends on besides its design
model (the weights and :class:`~.lpv_synthesis.SynthesisOptions`); :func:`design_controller` is
the one place where the generalized plant is built and synthesised on.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

from ..errors import ConfigError
from ..lft import LFTSystem
from ..settings import settings_data, settings_from_mapping
from .generalized_plant import loop_channels, mixed_sensitivity_plant
from .lpv_synthesis import LPVSynthesisResult, SynthesisOptions, synthesise_lpv
from .weights import PAPER_WEIGHTS, MixedSensitivityWeights, WeightSpec, _parse_spec, weight_from_spec

__all__ = ["SynthesisSettings", "GeneralizedPlantSettings", "design_controller", "load_synthesis_settings"]


@dataclass(frozen=True, kw_only=True)
class SynthesisSettings:
    """Weights and options of the controller synthesis (every field is part of the controller's cache key).

    Attributes
    ----------
    W_S, W_KS : WeightSpec
        The mixed-sensitivity weights on e and on u (default: the paper's, :data:`PAPER_WEIGHTS`).
    options : SynthesisOptions
        Options of :func:`~.lpv_synthesis.synthesise_lpv`.

    Examples
    --------
    >>> s = SynthesisSettings.from_mapping({"weights": {"W_S": {"num": [0.5, 0.3], "den": [1.0, 3e-4]},
    ...                                                 "W_KS": {"gain": 0.1}}, "synthesis": {"backoff": 1.05}})
    >>> s.options.backoff, s.weights.W_KS.Dyu[0, 0]
    (1.05, 0.1)
    """

    W_S: WeightSpec = _parse_spec(PAPER_WEIGHTS["W_S"], "W_S")
    W_KS: WeightSpec = _parse_spec(PAPER_WEIGHTS["W_KS"], "W_KS")
    options: SynthesisOptions = SynthesisOptions()

    def __post_init__(self) -> None:
        for name in ("W_S", "W_KS"):
            if not isinstance(getattr(self, name), WeightSpec):
                raise ConfigError(f"synthesis: {name} must be a WeightSpec, got {getattr(self, name)!r}")
        if not isinstance(self.options, SynthesisOptions):
            raise ConfigError(f"synthesis: options must be SynthesisOptions, got {self.options!r}")
        _ = self.weights  # a weight that is not proper and stable fails here, not at the first design

    @cached_property
    def weights(self) -> MixedSensitivityWeights:
        return MixedSensitivityWeights(W_S=weight_from_spec(self.W_S, name="W_S"), W_KS=weight_from_spec(self.W_KS, name="W_KS"),
                                       spec_S=self.W_S, spec_KS=self.W_KS)

    def to_dict(self) -> dict:
        return settings_data(self)

    @classmethod
    def from_mapping(cls, data: Mapping, *, where: str = "synthesis config") -> SynthesisSettings:
        """From the ``weights:`` and ``synthesis:`` sections of a synthesis config (other keys are ignored)."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: expected a mapping")
        weights = data.get("weights") or PAPER_WEIGHTS
        if not isinstance(weights, Mapping) or set(weights) != {"W_S", "W_KS"}:
            raise ConfigError(f"{where}.weights: expected exactly the keys W_S and W_KS")
        sec = dict(data.get("synthesis") or {})
        if "gamma_max" in sec and sec["gamma_max"] is None:
            sec.pop("gamma_max")
        options = settings_from_mapping(SynthesisOptions, sec, where=f"{where}.synthesis")
        return cls(W_S=_parse_spec(weights["W_S"], "W_S"), W_KS=_parse_spec(weights["W_KS"], "W_KS"), options=options)


    def design(self, model: LFTSystem) -> LPVSynthesisResult:
        """The controller of ``model`` (a plant) on its mixed-sensitivity generalized plant (:func:`design_controller`)."""
        return design_controller(model, self)

    def signal_names(self, model: LFTSystem) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """Controller input and output names: ``e`` / ``F_u`` for the paper's SISO loop, else ``e_i`` / ``u_j``."""
        if (model.ny, model.nu) == (1, 1):
            return ("e",), ("F_u",)
        return tuple(f"e_{i + 1}" for i in range(model.ny)), tuple(f"u_{j + 1}" for j in range(model.nu))


@dataclass(frozen=True, kw_only=True)
class GeneralizedPlantSettings:
    """A controller designed on a user's own generalized plant (every field is part of the cache key).

    The model is the generalized plant itself, inputs ``[w, d, u]`` and outputs ``[v, z, y]``
    (docs/synthesis.md): its last ``n_ctrl`` inputs are the controls, its last ``n_meas`` outputs
    the measurements, the others the performance channels (``d -> z``), as in python-control's
    ``hinfsyn(P, nmeas, ncon)``.
    """

    n_meas: int
    n_ctrl: int
    options: SynthesisOptions = SynthesisOptions()

    def __post_init__(self) -> None:
        for name in ("n_meas", "n_ctrl"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"generalized plant: {name} must be a positive integer, got {v!r}")
        if not isinstance(self.options, SynthesisOptions):
            raise ConfigError(f"generalized plant: options must be SynthesisOptions, got {self.options!r}")

    def check(self, model: LFTSystem) -> None:
        """Raise :class:`ConfigError` unless ``model`` has performance channels besides the counts."""
        if self.n_meas >= model.ny or self.n_ctrl >= model.nu:
            raise ConfigError(f"generalized plant: n_meas={self.n_meas} and n_ctrl={self.n_ctrl} must leave performance "
                              f"channels (the plant has {model.ny} outputs and {model.nu} inputs)")

    def design(self, model: LFTSystem) -> LPVSynthesisResult:
        self.check(model)
        return synthesise_lpv(model, n_meas=self.n_meas, n_ctrl=self.n_ctrl, options=self.options)

    def signal_names(self, model: LFTSystem, *, input_names=(), output_names=()) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """Controller input and output names: the generalized plant's measurement and control names
        (its last ``n_meas`` outputs, last ``n_ctrl`` inputs) when given, else ``y_i`` / ``u_j``."""
        ins = tuple(output_names[-self.n_meas:]) if output_names else tuple(f"y_{i + 1}" for i in range(self.n_meas))
        outs = tuple(input_names[-self.n_ctrl:]) if input_names else tuple(f"u_{j + 1}" for j in range(self.n_ctrl))
        return ins, outs

    def to_dict(self) -> dict:
        return settings_data(self)

    @classmethod
    def from_mapping(cls, data: Mapping, *, where: str = "config generalized_plant") -> GeneralizedPlantSettings:
        """From ``{n_meas: N, n_ctrl: M}`` and the ``synthesis:`` options."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: expected a mapping")
        sec = dict(data.get("synthesis") or {})
        if "gamma_max" in sec and sec["gamma_max"] is None:
            sec.pop("gamma_max")
        options = settings_from_mapping(SynthesisOptions, sec, where=f"{where}.synthesis")
        return cls(n_meas=data.get("n_meas"), n_ctrl=data.get("n_ctrl"), options=options)


def design_controller(model: LFTSystem, settings: SynthesisSettings) -> LPVSynthesisResult:
    """The LPV controller of ``model`` with the mixed-sensitivity weights of ``settings`` (paper IV-B).

    ``model`` may be MIMO: the loop has ``model.ny`` measurements and ``model.nu`` controls.
    """
    n_meas, n_ctrl = loop_channels(model)
    return synthesise_lpv(mixed_sensitivity_plant(model, settings.weights), n_meas=n_meas, n_ctrl=n_ctrl,
                          options=settings.options)


def load_synthesis_settings(path) -> SynthesisSettings:
    """The settings of the ``weights`` and ``synthesis`` sections of a synthesis config file (lpv-synthesise's)."""
    from ..config_limits import read_config_file

    data = read_config_file(path, what="synthesis config")
    return SynthesisSettings.from_mapping(data if data is not None else {}, where=f"synthesis config {path}")
