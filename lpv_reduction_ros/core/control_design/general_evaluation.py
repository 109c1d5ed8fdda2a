"""Evaluation of a controller on a user's generalized plant (any numbers of channels, MIMO).

For a generalized plant ``P`` (inputs ``[w, d, u]``, outputs ``[v, z, y]``, the last ``n_ctrl``
inputs and ``n_meas`` outputs being controls and measurements) and a controller ``K`` (``y -> u``),
:func:`evaluate_generalized` reports for the closed loop ``F_l(P, K)`` (``d -> z``):

- its certified induced-L2 bound (D/G multipliers; from a given certificate when it verifies);
- its frozen-grid lower bound and worst-case time-varying lower bound (:mod:`..tightness`);
- stability of the frozen closed loop on the grid (largest real part of its poles);
- the largest singular value of its frozen frequency response on a rho grid;
- its frozen step responses from every ``d_j`` to every ``z_i`` (exact discretisation), with the
  peak and final value of each.

This is the evaluation of the ``generalized_plant`` route of ``lpv-synthesise``; the paper's
SISO tracking loop has its own (:mod:`.evaluation`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..analysis import (BoundCertificate, FrozenNorms, L2Bound, bound_from_certificate, certified_l2_bound, frozen_hinf_grid,
                        frozen_sigma, frozen_stability, frozen_step, parameter_grid)
from ..errors import ConfigError, ModelValidationError, UnstableSystemError, VerificationError
from ..lft import LFTSystem
from ..interconnections import lower_lft
from ..settings import settings_data, settings_from_mapping
from ..tightness import TightnessSettings, TimeVaryingLowerBound, time_varying_lower_bound

__all__ = ["GeneralEvaluationSettings", "GeneralizedEvaluation", "evaluate_generalized"]


@dataclass(frozen=True, kw_only=True)
class GeneralEvaluationSettings:
    """Settings of :func:`evaluate_generalized` (times in seconds, frequencies in rad/s).

    ``grid_points`` per parameter for stability and the frozen lower bound; ``plot_rho``
    normalised values applied to every parameter at once (the sigma and step grid); ``omega`` the
    frequencies; ``t_final``/``dt`` the step responses; ``tv_max_steps`` limits the time-varying
    lower bound's horizon.
    """

    grid_points: int = 5
    plot_rho: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)
    omega: tuple[float, ...] = tuple(float(w) for w in np.logspace(-3, 3, 61))
    t_final: float = 20.0
    dt: float = 0.05
    tv_max_steps: int = 4000

    def __post_init__(self) -> None:
        if isinstance(self.grid_points, bool) or not isinstance(self.grid_points, int) or not 2 <= self.grid_points <= 50:
            raise ConfigError(f"evaluation: grid_points must be an integer in 2..50, got {self.grid_points!r}")
        for name in ("plot_rho", "omega"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or not v or not all(isinstance(x, (int, float)) and np.isfinite(x) for x in v):
                raise ConfigError(f"evaluation: {name} must be a non-empty list of numbers, got {v!r}")
        if any(abs(x) > 1.0 for x in self.plot_rho):
            raise ConfigError("evaluation: plot_rho values are normalised, in [-1, 1]")
        if any(x <= 0.0 for x in self.omega):
            raise ConfigError("evaluation: omega values must be positive")
        if not (0.0 < self.dt < self.t_final <= 1e5) or self.t_final / self.dt > 100_000:
            raise ConfigError(f"evaluation: need 0 < dt < t_final <= 1e5 and at most 1e5 steps, got dt={self.dt}, "
                              f"t_final={self.t_final}")
        if isinstance(self.tv_max_steps, bool) or not isinstance(self.tv_max_steps, int) or not 8 <= self.tv_max_steps <= 200_000:
            raise ConfigError(f"evaluation: tv_max_steps must be an integer in 8..200000, got {self.tv_max_steps!r}")

    def to_dict(self) -> dict:
        return settings_data(self)

    @classmethod
    def from_mapping(cls, data: Mapping, *, where: str = "config evaluation") -> GeneralEvaluationSettings:
        return settings_from_mapping(cls, dict(data or {}), where=where)


@dataclass(frozen=True, eq=False)
class GeneralizedEvaluation:
    """The outcome of :func:`evaluate_generalized` (arrays over the plot grid ``rho_plot``)."""

    bound: L2Bound
    frozen: FrozenNorms
    time_varying: TimeVaryingLowerBound
    stable: bool
    max_real_part: float
    rho_plot: np.ndarray
    omega: np.ndarray
    sigma: np.ndarray      # (n_rho, n_omega, min(nz, nd)) singular values of d -> z
    t: np.ndarray
    step: np.ndarray       # (n_rho, nz, nd, n_t) step responses d_j -> z_i
    timings: dict

    def summary(self) -> dict:
        final = self.step[..., -1]
        return {
            "certified_bound": self.bound.gamma,
            "frozen_lower_bound": self.frozen.max,
            "time_varying_lower_bound": self.time_varying.lower_bound,
            "certified_over_tv_lower": self.bound.gamma / self.time_varying.lower_bound if self.time_varying.lower_bound > 0 else None,
            "stable_on_grid": self.stable,
            "max_closed_loop_real_part": self.max_real_part,
            "peak_sigma_on_plot_grid": float(self.sigma.max()),
            "step_peak_max": float(np.abs(self.step).max()),
            "step_final_abs_max": float(np.abs(final).max()),
        }

    def to_dict(self) -> dict:
        return {"summary": self.summary(), "bound": self.bound.to_dict(), "time_varying": self.time_varying.to_dict(),
                "frozen": self.frozen.to_dict(), "rho_plot": self.rho_plot.tolist(),
                "step_peak": np.abs(self.step).max(axis=3).tolist(), "step_final": self.step[..., -1].tolist(),
                "timings": dict(self.timings)}


def _plot_grid(P: LFTSystem, plot_rho) -> np.ndarray:
    d = np.asarray(plot_rho, dtype=float)
    return np.stack([p.denormalise(d) for p in P.parameters], axis=1) if P.parameters else np.zeros((1, 0))


def evaluate_generalized(P: LFTSystem, K: LFTSystem, *, n_meas: int, n_ctrl: int,
                         settings: GeneralEvaluationSettings | None = None,
                         certificate: BoundCertificate | None = None) -> GeneralizedEvaluation:
    """Evaluate ``K`` on the generalized plant ``P`` (module docstring).

    Raises
    ------
    ModelValidationError
        ``K`` does not have ``n_meas`` inputs and ``n_ctrl`` outputs, or has parameters P lacks.
    UnstableSystemError
        The frozen closed loop is unstable at a grid point.
    """
    opts = settings or GeneralEvaluationSettings()
    if K.nu != n_meas or K.ny != n_ctrl:
        raise ModelValidationError(f"controller: expected {n_meas} inputs and {n_ctrl} outputs, got {K.nu} and {K.ny}")
    unknown = [n for n in K.parameter_names if n not in P.parameter_names]
    if unknown:
        raise ModelValidationError(f"controller: parameters {unknown} are not parameters of the plant {list(P.parameter_names)}")
    timings = {}
    t0 = time.perf_counter()
    CL = lower_lft(P, K, n_meas=n_meas, n_ctrl=n_ctrl)
    grid = parameter_grid(CL, points_per_parameter=opts.grid_points, max_points=max(500, opts.grid_points))
    stable, worst, where = frozen_stability(CL, grid)
    if not stable:
        raise UnstableSystemError(f"closed loop is unstable at rho={np.round(where, 6).tolist()} "
                                  f"(closed-loop pole with real part {worst:.3e})")
    timings["stability"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    bound = None
    if certificate is not None:
        try:
            bound = bound_from_certificate(CL, certificate)
        except VerificationError:
            bound = None  # not a certificate of this loop
    if bound is None:
        bound = certified_l2_bound(CL)
    timings["certified_bound"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    frozen = frozen_hinf_grid(CL, grid)
    tv = time_varying_lower_bound(CL, settings=TightnessSettings(max_steps=opts.tv_max_steps), frozen=frozen)
    timings["lower_bounds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    rho_plot = _plot_grid(CL, opts.plot_rho)
    omega = np.asarray(opts.omega, dtype=float)
    sigma = frozen_sigma(CL, rho_plot, omega)
    n_t = int(round(opts.t_final / opts.dt)) + 1
    t = np.arange(n_t) * opts.dt
    step = frozen_step(CL, rho_plot, t)
    timings["responses"] = time.perf_counter() - t0
    return GeneralizedEvaluation(bound=bound, frozen=frozen, time_varying=tv, stable=bool(stable), max_real_part=float(worst),
                                 rho_plot=rho_plot, omega=omega, sigma=sigma, t=t, step=step, timings=timings)
