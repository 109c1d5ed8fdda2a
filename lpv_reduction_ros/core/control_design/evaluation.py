"""Closed-loop evaluation of an LPV controller with the full plant G (paper Section IV-B, Figs. 6-8).

For any controller ``K`` (input ``e = r - y`` with ``G.ny`` channels, output ``u`` with ``G.nu``;
any order and parameter blocks whose parameters are among G's), :func:`evaluate_controller`
reports, for SISO and MIMO tracking loops alike:

- the certified induced-L2 bound of the true weighted closed loop ``F_l(P_G, K)`` (r -> z, full G),
  verified by :func:`~lpv_reduction_ros.core.analysis.certified_l2_bound`;
- stability of the frozen closed loop ``F_l(P_track(G), K)`` on a fine parameter grid (largest
  real part of the closed-loop poles), with K scheduled by the same rho as G;
- the steady-state error ``||I - T(0)||_2`` at every grid point (exact DC gain; ``|1 - T(0)|`` for
  SISO);
- the largest singular values of the frozen closed loop T = y/r, S = e/r and of the controller
  on a rho grid (the magnitudes for SISO);
- step responses at frozen rho from every reference channel to every output and control
  (``y_steps``, ``u_steps``), and under time-varying rho(t) (sine, ramps, random rate-limited) from
  the sampled-data simulator :func:`~lpv_reduction_ros.core.simulation.simulate_sampled_loop`, one
  run per profile and reference channel;
- step metrics of each reference channel's own output (:func:`~lpv_reduction_ros.core.metrics.step_metrics`;
  the control is the one with the largest peak) and the largest cross-coupling peak
  ``max |y_i|`` for a unit step on ``r_j``, ``i != j`` (0 for SISO).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..analysis import (BoundCertificate, L2Bound, bound_from_certificate, certified_l2_bound, frozen_sigma, frozen_stability,
                        frozen_step, parameter_grid)
from ..errors import ModelValidationError, UnstableSystemError, VerificationError
from ..lft import LFTSystem
from ..interconnections import lower_lft
from ..metrics import StepMetrics, step_metrics
from ..scheduling import ProfileSpec, StepProfile, scheduling_from_spec
from ..simulation import LoopTrace, simulate_sampled_loop
from .generalized_plant import loop_channels, mixed_sensitivity_plant, tracking_plant
from .weights import MixedSensitivityWeights

__all__ = ["EVALUATION_REVISION", "EvaluationSettings", "ControllerEvaluation", "TimeVaryingRun", "evaluate_controller",
           "default_profiles", "closed_loop_tracking", "steady_state_errors"]


#: Limits of the evaluation settings (docs/configuration.md): frequencies, figure grid, grid points, time steps.
MAX_OMEGA = 10_000
MAX_PLOT_RHO = 101
MAX_GRID_POINTS = 2000
MAX_TIME_STEPS = 1_000_000

#: Bumped whenever a change of the evaluation changes its results (part of its cache key, core.cache).
EVALUATION_REVISION = 2


def default_profiles() -> tuple[tuple[str, ProfileSpec], ...]:
    """The three time-varying scheduling cases: a sine, ramps end to end, a random rate-limited signal."""
    return (
        ("sine", ProfileSpec(kind="sine", offset=0.0, amplitude=1.0, period=10.0)),
        ("ramps", ProfileSpec(kind="ramps", times=(0.0, 10.0, 20.0, 30.0), levels=(-1.0, 1.0, -1.0, 1.0))),
        ("random", ProfileSpec(kind="random", rate_limit=0.5, knot_interval=0.5, seed=1)),
    )


@dataclass(frozen=True, kw_only=True)
class EvaluationSettings:
    """Settings of :func:`evaluate_controller` (all times in seconds).

    ``stability_points`` points per parameter for the stability grid; ``plot_rho`` the frozen grid
    of the figures (the paper's {-1, -0.5, 0, 0.5, 1} for a range [-1, 1]: given as normalised
    values and mapped to each parameter's range); ``omega`` in rad/s; ``t_final``/``dt`` for the
    frozen step responses; ``sample_time`` and ``profiles`` for the time-varying runs;
    ``certify`` computes the certified bound of the true closed loop.
    """

    stability_points: int = 101
    plot_rho: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)
    omega: tuple[float, ...] = tuple(np.logspace(-3, 2, 251).tolist())
    t_final: float = 40.0
    dt: float = 0.05
    sample_time: float = 0.02
    profiles: tuple[tuple[str, ProfileSpec], ...] = field(default_factory=default_profiles)
    certify: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.stability_points, bool) or not isinstance(self.stability_points, int) or self.stability_points < 2:
            raise ModelValidationError(f"evaluation: stability_points must be an integer >= 2, got {self.stability_points!r}")
        for name in ("t_final", "dt", "sample_time"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ModelValidationError(f"evaluation: {name} must be a positive number, got {v!r}")
        if self.dt >= self.t_final or self.sample_time >= self.t_final:
            raise ModelValidationError("evaluation: dt and sample_time must be smaller than t_final")
        if not 1 <= len(self.plot_rho) <= MAX_PLOT_RHO or not all(isinstance(v, (int, float)) and abs(v) <= 1.0 for v in self.plot_rho):
            raise ModelValidationError(f"evaluation: plot_rho must be 1 to {MAX_PLOT_RHO} normalised values in [-1, 1], "
                                       f"got {self.plot_rho}")
        if self.stability_points > MAX_GRID_POINTS:
            raise ModelValidationError(f"evaluation: stability_points must be at most {MAX_GRID_POINTS}, got {self.stability_points}")
        w = self.omega
        if not 2 <= len(w) <= MAX_OMEGA or not all(isinstance(v, (int, float)) and 0 < v < math.inf for v in w):
            raise ModelValidationError(f"evaluation: omega must be 2 to {MAX_OMEGA} positive finite frequencies, got "
                                       f"{len(w)} values" + ("" if len(w) > 8 else f" {w}"))
        if self.t_final / self.dt > MAX_TIME_STEPS or self.t_final / self.sample_time > MAX_TIME_STEPS:
            raise ModelValidationError(f"evaluation: t_final / dt and t_final / sample_time must be at most {MAX_TIME_STEPS}")

    def to_dict(self) -> dict:
        return {"stability_points": self.stability_points, "plot_rho": list(self.plot_rho),
                "omega_range": [min(self.omega), max(self.omega), len(self.omega)], "t_final": self.t_final,
                "dt": self.dt, "sample_time": self.sample_time,
                "profiles": {n: s.to_dict() for n, s in self.profiles}, "certify": self.certify}

    @classmethod
    def from_mapping(cls, data, *, where: str = "evaluation") -> EvaluationSettings:
        """From YAML: the fields, with ``omega: [lo, hi, n]`` (log-spaced) and ``profiles: {name: spec}``."""
        from ..errors import ConfigError
        from ..settings import settings_from_mapping

        if data is not None and not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
        sec = dict(data or {})
        given = {}
        if "profiles" in sec:
            profiles = sec.pop("profiles")
            if not isinstance(profiles, dict):
                raise ConfigError(f"{where}.profiles: expected a mapping name -> profile spec")
            try:
                given["profiles"] = tuple((str(n), ProfileSpec(**spec)) for n, spec in profiles.items())
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"{where}.profiles: {exc}") from exc
        if "omega" in sec:
            w = sec.pop("omega")
            if (not isinstance(w, (list, tuple)) or len(w) != 3 or any(isinstance(v, bool) for v in w)
                    or not all(isinstance(v, (int, float)) for v in w) or not isinstance(w[2], int)):
                raise ConfigError(f"{where}.omega: expected [lo, hi, n] (two numbers and an integer), got {w!r:.80}")
            lo, hi, n = float(w[0]), float(w[1]), int(w[2])
            if not (0 < lo < hi < math.inf and 2 <= n <= MAX_OMEGA):
                raise ConfigError(f"{where}.omega: need 0 < lo < hi (finite) and 2 <= n <= {MAX_OMEGA}, got {w!r}")
            given["omega"] = tuple(np.logspace(math.log10(lo), math.log10(hi), n).tolist())
        return settings_from_mapping(cls, sec, where=where, **given)


@dataclass(frozen=True, eq=False)
class TimeVaryingRun:
    """One sampled-data step response under a time-varying rho(t).

    ``name`` is the profile's name for a SISO loop and ``<profile>_r<j>`` (unit step on reference
    channel ``j``, counted from 1) for a MIMO one; ``metrics`` are those of output ``j``;
    ``channel`` is ``j`` counted from 0.
    """

    name: str
    trace: LoopTrace
    metrics: StepMetrics
    channel: int = 0


@dataclass(frozen=True, eq=False)
class ControllerEvaluation:
    """Everything :func:`evaluate_controller` measured (arrays over ``rho_plot`` / ``omega`` / ``t``).

    ``sigma_T``, ``sigma_S``, ``sigma_K``: largest singular values, shape ``(n_rho, n_omega)``.
    ``y_steps`` ``(n_rho, ny, ny, n_t)`` and ``u_steps`` ``(n_rho, nu, ny, n_t)``: output / control
    ``i`` for a unit step on reference ``j`` (index ``[:, i, j]``); ``y_step`` and ``u_step``
    ``(n_rho, n_t)`` are ``y_1`` and ``u_1`` for a step on ``r_1`` (the SISO responses).
    ``frozen_metrics``: one per plot point and reference channel (point-major order), each of the
    reference channel's own output. ``coupling_peak``: the largest ``|y_i|``, ``i != j``, for a unit
    step on ``r_j`` over the plot points (0 for SISO).
    """

    bound: L2Bound | None
    stable: bool
    max_real_part: float
    worst_rho: np.ndarray
    n_stability_points: int
    steady_state_error_max: float
    rho_plot: np.ndarray
    steady_state_error: np.ndarray
    omega: np.ndarray
    sigma_T: np.ndarray
    sigma_S: np.ndarray
    sigma_K: np.ndarray
    t: np.ndarray
    y_step: np.ndarray
    u_step: np.ndarray
    y_steps: np.ndarray
    u_steps: np.ndarray
    coupling_peak: float
    frozen_metrics: tuple[StepMetrics, ...]
    time_varying: tuple[TimeVaryingRun, ...]
    timings: dict

    def summary(self) -> dict:
        """Scalars for the metrics table (JSON-ready)."""
        fm = self.frozen_metrics
        out = {
            "certified_bound_full_G": self.bound.gamma if self.bound is not None else None,
            "stable_on_grid": bool(self.stable),
            "max_closed_loop_real_part": self.max_real_part,
            "n_stability_points": self.n_stability_points,
            "steady_state_error_max": self.steady_state_error_max,
            "rise_time_mean": float(np.mean([m.rise_time for m in fm])),
            "settling_time_mean": float(np.mean([m.settling_time for m in fm])),
            "overshoot_percent_max": float(np.max([m.overshoot_percent for m in fm])),
            "iae_mean": float(np.mean([m.iae for m in fm])),
            "peak_control_max": float(np.max([m.peak_control for m in fm])),
            "n_reference_channels": int(self.y_steps.shape[2]),
            "coupling_peak_max": float(self.coupling_peak),
        }
        for run in self.time_varying:
            m = run.metrics
            out[f"tv_{run.name}_rise_time"] = m.rise_time
            out[f"tv_{run.name}_settling_time"] = m.settling_time
            out[f"tv_{run.name}_overshoot_percent"] = m.overshoot_percent
            out[f"tv_{run.name}_steady_state_error"] = m.steady_state_error
            out[f"tv_{run.name}_iae"] = m.iae
            out[f"tv_{run.name}_peak_control"] = m.peak_control
        return out

    # ------------------------------------------------------------------ files (the result cache)
    _ARRAYS = ("worst_rho", "rho_plot", "steady_state_error", "omega", "sigma_T", "sigma_S", "sigma_K", "t", "y_step", "u_step",
               "y_steps", "u_steps")
    _TRACE = ("t", "rho", "r", "y", "u", "e", "x", "xk", "x_final", "xk_final")

    def save(self, folder) -> None:
        """Write ``evaluation.json`` (scalars) and ``evaluation.npz`` (arrays) into ``folder``; :meth:`load` reads them."""
        import json
        from pathlib import Path

        from ..analysis import certificate_arrays
        from ..document import atomic_write_text

        arrays = {name: np.asarray(getattr(self, name)) for name in self._ARRAYS}
        for i, run in enumerate(self.time_varying):
            arrays.update({f"tv{i}_{name}": np.asarray(getattr(run.trace, name)) for name in self._TRACE})
        if self.bound is not None:
            arrays.update({f"cert_{k}": v for k, v in certificate_arrays(self.bound.certificate).items()})
        bound = None if self.bound is None else {
            "gamma": self.bound.gamma, "max_eigenvalue": self.bound.max_eigenvalue, "margin": self.bound.margin,
            "solver": dict(self.bound.solver.__dict__), "wall_time": self.bound.wall_time}
        data = {"bound": bound, "stable": self.stable, "max_real_part": self.max_real_part, "coupling_peak": self.coupling_peak,
                "n_stability_points": self.n_stability_points, "steady_state_error_max": self.steady_state_error_max,
                "frozen_metrics": [m.to_dict() for m in self.frozen_metrics], "timings": dict(self.timings),
                "time_varying": [{"name": r.name, "channel": r.channel, "metrics": r.metrics.to_dict(), "sample_time": r.trace.sample_time,
                                  "names": list(r.trace.names), "n_saturated": r.trace.n_saturated} for r in self.time_varying]}
        folder = Path(folder)
        np.savez(folder / "evaluation.npz", **arrays)
        atomic_write_text(folder / "evaluation.json", json.dumps(data, allow_nan=True) + "\n")

    @classmethod
    def load(cls, folder) -> ControllerEvaluation:
        """The evaluation written by :meth:`save` (the same numbers, bit for bit)."""
        import json
        from pathlib import Path

        from ..analysis import SolverStats, certificate_from_arrays

        folder = Path(folder)
        data = json.loads((folder / "evaluation.json").read_text(encoding="utf-8"))
        with np.load(folder / "evaluation.npz", allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        bound = None
        if data["bound"] is not None:
            b = data["bound"]
            cert = certificate_from_arrays({k[5:]: v for k, v in arrays.items() if k.startswith("cert_")})
            bound = L2Bound(gamma=b["gamma"], certificate=cert, max_eigenvalue=b["max_eigenvalue"], margin=b["margin"],
                            solver=SolverStats(**b["solver"]), wall_time=b["wall_time"])
        runs = tuple(TimeVaryingRun(name=r["name"], channel=r["channel"], metrics=StepMetrics(**r["metrics"]), trace=LoopTrace(
            **{n: arrays[f"tv{i}_{n}"] for n in cls._TRACE}, sample_time=r["sample_time"], names=tuple(r["names"]),
            n_saturated=r["n_saturated"])) for i, r in enumerate(data["time_varying"]))
        return cls(bound=bound, stable=data["stable"], max_real_part=data["max_real_part"],
                   n_stability_points=data["n_stability_points"], steady_state_error_max=data["steady_state_error_max"],
                   coupling_peak=data["coupling_peak"],
                   frozen_metrics=tuple(StepMetrics(**m) for m in data["frozen_metrics"]), time_varying=runs,
                   timings=data["timings"], **{name: arrays[name] for name in cls._ARRAYS})

    def to_dict(self) -> dict:
        return {
            "summary": self.summary(),
            "bound": self.bound.to_dict() if self.bound is not None else None,
            "worst_rho": np.asarray(self.worst_rho).tolist(),
            "rho_plot": self.rho_plot.tolist(),
            "steady_state_error": self.steady_state_error.tolist(),
            "frozen_metrics": [m.to_dict() for m in self.frozen_metrics],
            "time_varying": {r.name: r.metrics.to_dict() for r in self.time_varying},
            "timings": dict(self.timings),
        }


def closed_loop_tracking(G: LFTSystem, K: LFTSystem) -> LFTSystem:
    """``F_l(P_track(G), K)``: r -> [y, u, e] with G's and K's delta channels."""
    _check_controller(G, K)
    n_meas, n_ctrl = loop_channels(G)
    return lower_lft(tracking_plant(G), K, n_meas=n_meas, n_ctrl=n_ctrl)


def _check_controller(G: LFTSystem, K: LFTSystem) -> None:
    if not isinstance(G, LFTSystem):
        raise ModelValidationError(f"plant: expected an LFTSystem, got {type(G).__name__}")
    if not isinstance(K, LFTSystem):
        raise ModelValidationError(f"controller: expected an LFTSystem, got {type(K).__name__}")
    if G.nu < 1 or G.ny < 1:
        raise ModelValidationError(f"plant: the tracking loop needs at least one input and one output, got {G.ny}x{G.nu}")
    if K.nu != G.ny or K.ny != G.nu:
        raise ModelValidationError(f"controller: must map the plant's {G.ny} tracking error(s) to its {G.nu} input(s), "
                                   f"got {K.ny} output(s) x {K.nu} input(s)")
    unknown = [n for n in K.parameter_names if n not in G.parameter_names]
    if unknown:
        raise ModelValidationError(f"controller: parameters {unknown} are not parameters of the plant {list(G.parameter_names)}")


def steady_state_errors(CL: LFTSystem, rho_grid: np.ndarray) -> np.ndarray:
    """``||I - T(0)||_2`` (T = r -> y, the first ``CL.nu`` outputs of CL) at each grid point (exact DC gain).

    For a SISO loop this is ``|1 - T(0)|``.
    """
    n = CL.nu
    out = []
    for rho in np.atleast_2d(rho_grid):
        A, B, C, D = CL.frozen_matrices(rho)
        dc = D[:n] - C[:n] @ np.linalg.solve(A, B)
        out.append(float(np.linalg.norm(np.eye(n) - dc, 2)))
    return np.array(out)


def _plot_grid(G: LFTSystem, plot_rho) -> np.ndarray:
    """Physical points: the normalised values applied to every parameter at once (a diagonal sweep)."""
    d = np.asarray(plot_rho, dtype=float)
    return np.stack([p.denormalise(d) for p in G.parameters], axis=1) if G.parameters else np.zeros((len(d), 0))


def evaluate_controller(G: LFTSystem, K: LFTSystem, *, weights: MixedSensitivityWeights,
                        settings: EvaluationSettings | None = None,
                        certificate: BoundCertificate | None = None) -> ControllerEvaluation:
    """Evaluate controller ``K`` in closed loop with the full plant ``G`` (see module docstring).

    Parameters
    ----------
    G : LFTSystem
        The full plant (any numbers of inputs and outputs; strictly proper at frozen rho for the
        sampled-data runs).
    K : LFTSystem
        Controller, input e (``G.ny`` channels), output u (``G.nu``); parameters among G's (matched
        by name).
    weights : MixedSensitivityWeights
        The design weights; used for the certified bound of the weighted true closed loop.
    settings : EvaluationSettings, optional
    certificate : BoundCertificate, optional
        A certificate for the weighted true closed loop ``F_l(P_G, K)`` computed before (the
        synthesis's own, when K was designed on G itself). It is verified in numpy
        (:func:`~lpv_reduction_ros.core.analysis.bound_from_certificate`) instead of solving the SDP
        again; if it does not verify, the SDP is solved as without it.

    Returns
    -------
    ControllerEvaluation

    Raises
    ------
    ModelValidationError
        Incompatible controller (its channel counts must be the plant's ``ny`` inputs, ``nu`` outputs).
    UnstableSystemError
        If the closed loop is unstable at a grid point (no bound, no step responses).
    """
    opts = settings or EvaluationSettings()
    timings = {}
    t0 = time.perf_counter()
    CL = closed_loop_tracking(G, K)
    grid = parameter_grid(CL, points_per_parameter=opts.stability_points, max_points=max(2000, opts.stability_points))
    stable, worst, where = frozen_stability(CL, grid)
    timings["stability"] = time.perf_counter() - t0
    if not stable:
        raise UnstableSystemError(
            f"closed loop with the full plant is unstable at rho={np.round(where, 6).tolist()} "
            f"(closed-loop pole with real part {worst:.3e})"
        )
    sse_grid = steady_state_errors(CL, grid)
    bound = None
    if opts.certify:
        t0 = time.perf_counter()
        n_meas, n_ctrl = loop_channels(G)
        CLw = lower_lft(mixed_sensitivity_plant(G, weights), K, n_meas=n_meas, n_ctrl=n_ctrl)
        if certificate is not None:
            try:
                bound = bound_from_certificate(CLw, certificate)
            except VerificationError:
                bound = None  # not a certificate of this loop: certify from scratch
        if bound is None:
            bound = certified_l2_bound(CLw)
        timings["certified_bound"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    rho_plot = _plot_grid(G, opts.plot_rho)
    omega = np.asarray(opts.omega, dtype=float)
    ny, nu = G.ny, G.nu
    # largest singular values: T = r->y (outputs 0..ny-1), S = r->e (the last ny outputs)
    sigma_T = _sigma_max(CL, rho_plot, omega, rows=slice(0, ny))
    sigma_S = _sigma_max(CL, rho_plot, omega, rows=slice(ny + nu, 2 * ny + nu))
    Kp = K.with_parameters(G.parameters) if K.parameters != G.parameters else K
    sigma_K = frozen_sigma(Kp, rho_plot, omega)[:, :, 0]
    timings["frequency"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    n_t = int(round(opts.t_final / opts.dt)) + 1
    t = np.arange(n_t) * opts.dt
    resp = frozen_step(CL, rho_plot, t)  # (n_rho, 2 ny + nu, ny, n_t)
    y_steps, u_steps = resp[:, :ny], resp[:, ny:ny + nu]
    ones = np.ones_like(t)
    frozen_metrics = tuple(step_metrics(t, y_steps[i, j, j], ones, _largest(u_steps[i, :, j]), step_time=0.0,
                                        step_amplitude=1.0) for i in range(len(rho_plot)) for j in range(ny))
    off = ~np.eye(ny, dtype=bool)
    coupling = float(np.max(np.abs(y_steps[:, off]))) if ny > 1 else 0.0
    timings["frozen_steps"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    runs = []
    n_steps = int(round(opts.t_final / opts.sample_time)) + 1
    for name, spec in opts.profiles:
        sched = scheduling_from_spec(G.parameters, spec)
        for j in range(ny):
            trace = simulate_sampled_loop(G, K, sample_time=opts.sample_time, n_steps=n_steps, scheduling=sched,
                                          reference=_unit_step_on(j, ny))
            m = step_metrics(trace.t, trace.y[:, j], trace.r[:, j], _largest(trace.u.T), step_time=0.0, step_amplitude=1.0)
            runs.append(TimeVaryingRun(name=name if ny == 1 else f"{name}_r{j + 1}", trace=trace, metrics=m, channel=j))
    timings["time_varying"] = time.perf_counter() - t0
    return ControllerEvaluation(
        bound=bound, stable=bool(stable), max_real_part=float(worst), worst_rho=np.asarray(where),
        n_stability_points=int(len(grid)), steady_state_error_max=float(np.max(sse_grid)),
        rho_plot=rho_plot, steady_state_error=steady_state_errors(CL, rho_plot), omega=omega,
        sigma_T=sigma_T, sigma_S=sigma_S, sigma_K=sigma_K, t=t, y_step=y_steps[:, 0, 0], u_step=u_steps[:, 0, 0],
        y_steps=y_steps, u_steps=u_steps, coupling_peak=coupling,
        frozen_metrics=frozen_metrics, time_varying=tuple(runs), timings=timings,
    )


def _largest(signals: np.ndarray) -> np.ndarray:
    """The row of ``signals`` (channels x samples) with the largest peak magnitude."""
    return signals[int(np.argmax(np.max(np.abs(signals), axis=1)))]


def _unit_step_on(j: int, n: int):
    """A reference profile: a unit step at t = 0 on channel ``j`` of ``n``, zero on the others."""
    step = StepProfile(initial=1.0, times=(0.0,), levels=(1.0,))

    def profile(t):
        out = np.zeros((np.size(t), n))
        out[:, j] = np.asarray(step(t), dtype=float).reshape(-1)
        return out
    return profile


def _sigma_max(sys: LFTSystem, rho_grid: np.ndarray, omega: np.ndarray, *, rows: slice) -> np.ndarray:
    """Largest singular value of the frozen response from every input to outputs ``rows``, shape (n_rho, n_omega)."""
    res = np.empty((len(rho_grid), len(omega)))
    for i, rho in enumerate(rho_grid):
        A, B, C, D = sys.frozen_matrices(rho)
        C, D = C[rows], D[rows]
        eye = np.eye(A.shape[0])
        for k, w in enumerate(omega):
            res[i, k] = np.linalg.norm(D + C @ np.linalg.solve(1j * w * eye - A, B), 2)
    return res
