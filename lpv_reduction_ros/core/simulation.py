"""The sampled-data loop: continuous LFT plant, LFT controller at sample time Ts, held signals.

This is the reference that the ROS 2 node loop reproduces in lockstep mode (docs/topics.md); the
nodes use the very same :class:`~.steppers.PlantStepper` and :class:`~.steppers.ControllerStepper`
(core/steppers.py: steps 2, 4, 5 and 6 below), so both give the same numbers up to message
transport (which is exact for float64).

Contract, for samples ``k = 0, 1, ...`` at ``t_k = (k * Ts_ns) / 1e9`` (``Ts_ns`` = the sample time
in whole nanoseconds, see :func:`~lpv_reduction_ros.core.scheduling.sample_times`):

1. ``rho_k = rho(t_k)`` and ``r_k = r(t_k)`` from the profiles, held over ``[t_k, t_{k+1})``.
2. Measurement ``y_k = C(rho_k) x(t_k)``. The plant must be strictly proper at every frozen
   ``rho`` (``D(rho) = 0``): its output may not depend on ``u_k`` of the same sample, otherwise
   the loop would be algebraic. A plant with a non-zero frozen ``D`` raises
   :class:`~lpv_reduction_ros.core.errors.ModelValidationError` (entries up to
   ``1e-12 * max(1, |C|_max)`` count as zero: they are rounding residue of the LFT evaluation).
3. Error ``e_k = r_k - y_k`` (``controller_input="error"``; ``"measurement"``: ``e_k = y_k - r_k``, the
   measurement about the setpoint, for controllers ``u = K y`` of the generalized-plant route;
   core/loop_signals.py). A loop may measure some outputs and drive some inputs of the plant
   (``outputs``/``inputs``: indices; the other inputs are zero); only the measured outputs need to
   be strictly proper with respect to the driven inputs.
4. Controller (continuous LFT ``K``, input ``e``, output ``u``), exact zero-order-hold
   discretisation at frozen ``rho_k`` with ``e_k`` held: ``u_k = C_K(rho_k) xk_k + D_K(rho_k) e_k``,
   ``xk_{k+1} = Ad xk_k + Bd e_k`` with ``[[Ad, Bd], [0, I]] = expm([[A_K, B_K], [0, 0]] Ts)``.
5. Output limits (explicit configuration): ``u_k`` is saturated to ``[u_min, u_max]`` and the
   number of saturated samples is reported. The controller state is updated with ``e_k`` as in
   step 4 whether or not ``u_k`` saturated (no anti-windup).
6. Plant, exact for held ``u_k`` and frozen ``rho_k``:
   ``x_{k+1} = Phi x_k + Gamma u_k`` with ``[[Phi, Gamma], [0, I]] = expm([[A, B], [0, 0]] Ts)``.

Discretisations are cached by the exact bytes of ``rho`` (constant or step profiles reuse them).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from .errors import ConfigError, ModelValidationError
from .lft import LFTSystem
from .loop_signals import CONTROLLER_INPUTS
from .scheduling import SchedulingProfile, ScalarProfile, sample_times
from .steppers import ControllerStepper, PlantStepper, bumpless_state

__all__ = [
    "LoopTrace",
    "OpenLoopTrace",
    "simulate_sampled_loop",
    "simulate_switched_loop",
    "simulate_open_loop",
]


def _check_steps(n_steps) -> int:
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ConfigError(f"n_steps: must be a positive integer, got {n_steps!r}")
    return int(n_steps)


def _initial(name: str, value, n: int) -> np.ndarray:
    if value is None:
        return np.zeros(n)
    arr = np.asarray(value, dtype=float).ravel()
    if arr.size != n:
        raise ConfigError(f"{name}: expected {n} values, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name}: contains NaN or infinite values")
    return arr.copy()


def _profile_matrix(name: str, profile, t: np.ndarray, width: int) -> np.ndarray:
    if not callable(profile):
        raise ConfigError(f"{name}: expected a profile (callable on an array of times), got {type(profile).__name__}")
    vals = np.asarray(profile(t), dtype=float)
    vals = vals.reshape(t.size, -1) if vals.size else np.zeros((t.size, width))
    if vals.shape != (t.size, width):
        raise ConfigError(f"{name}: expected {width} value(s) per sample, got shape {vals.shape}")
    if not np.all(np.isfinite(vals)):
        raise ConfigError(f"{name}: the profile produced NaN or infinite values")
    return vals


def _scheduling_names(scheduling, plant: LFTSystem) -> tuple[str, ...]:
    if isinstance(scheduling, SchedulingProfile):
        return scheduling.names
    return plant.parameter_names


@dataclass(frozen=True, eq=False)
class LoopTrace:
    """Signals of a sampled-data closed loop, one row per sample ``k``.

    Attributes
    ----------
    t : (n,) sample times. rho : (n, n_rho) scheduling values (``names`` order). r, y, e : (n, ny).
    u : (n, nu) applied (possibly saturated) control. x : (n, nx_plant) plant state at ``t_k``.
    xk : (n, nx_controller) controller state at ``t_k``. x_final, xk_final : states at ``t_n``.
    n_saturated : number of samples where a limit was active. names : scheduling parameter names.
    """

    t: np.ndarray
    rho: np.ndarray
    r: np.ndarray
    y: np.ndarray
    u: np.ndarray
    e: np.ndarray
    x: np.ndarray
    xk: np.ndarray
    x_final: np.ndarray
    xk_final: np.ndarray
    sample_time: float
    names: tuple[str, ...]
    n_saturated: int

    def __post_init__(self) -> None:
        for name in ("t", "rho", "r", "y", "u", "e", "x", "xk", "x_final", "xk_final"):
            getattr(self, name).setflags(write=False)

    def to_dict(self) -> dict:
        """Plain JSON-ready data (lists of floats)."""
        out = {name: getattr(self, name).tolist() for name in
               ("t", "rho", "r", "y", "u", "e", "x", "xk", "x_final", "xk_final")}
        out.update(sample_time=self.sample_time, names=list(self.names), n_saturated=self.n_saturated)
        return out


@dataclass(frozen=True, eq=False)
class OpenLoopTrace:
    """Open-loop signals: t (n,), rho (n, n_rho), u (n, nu), y (n, ny), x (n, nx), x_final (nx,)."""

    t: np.ndarray
    rho: np.ndarray
    u: np.ndarray
    y: np.ndarray
    x: np.ndarray
    x_final: np.ndarray
    sample_time: float
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        for name in ("t", "rho", "u", "y", "x", "x_final"):
            getattr(self, name).setflags(write=False)

    def to_dict(self) -> dict:
        out = {name: getattr(self, name).tolist() for name in ("t", "rho", "u", "y", "x", "x_final")}
        out.update(sample_time=self.sample_time, names=list(self.names))
        return out


def simulate_sampled_loop(plant: LFTSystem, controller: LFTSystem, *, sample_time: float, n_steps: int,
                          scheduling: SchedulingProfile | ScalarProfile, reference, x0=None, xk0=None,
                          u_limits: tuple[float, float] | None = None, start_step: int = 0,
                          inputs: Sequence[int] | None = None, outputs: Sequence[int] | None = None,
                          controller_input: str = "error") -> LoopTrace:
    """Simulate the sampled-data closed loop of the module docstring.

    Parameters
    ----------
    plant : LFTSystem
        Continuous-time plant (strictly proper at frozen rho).
    controller : LFTSystem
        Continuous-time controller with input ``e = r - y`` and output ``u``; its parameters must
        be among the scheduling names (matched by name).
    sample_time : float
        Ts in seconds (a whole number of nanoseconds).
    n_steps : int
        Number of samples.
    scheduling : SchedulingProfile
        rho(t); callable on an array of times giving ``(n, n_rho)``. Any other callable is taken to
        give the plant's parameters in the plant's order.
    reference : profile
        r(t); callable on an array of times giving ``(n,)`` or ``(n, ny)``.
    x0, xk0 : array_like, optional
        Initial plant and controller states (default zero).
    u_limits : (float, float), optional
        Output saturation ``(u_min, u_max)``; ``None`` means no limits.
    start_step : int
        Index of the first sample (times ``t_k`` with ``k >= start_step``); with ``x0``/``xk0`` it
        continues a loop from the middle, e.g. after a controller restart with zero state.
    inputs, outputs : sequence of int, optional
        The plant inputs the controller drives and the outputs it measures (default all; the
        other inputs are zero).
    controller_input : str
        ``"error"`` (``e = r - y``) or ``"measurement"`` (``e = y - r``), core/loop_signals.py.

    Returns
    -------
    LoopTrace

    Raises
    ------
    ConfigError
        Bad options or profiles.
    ModelValidationError
        Dimension mismatch between plant and controller, missing parameters, a plant with
        feedthrough, or rho outside a system's range.
    """
    n = _check_steps(n_steps)
    if controller_input not in CONTROLLER_INPUTS:
        raise ConfigError(f"controller_input: must be one of {list(CONTROLLER_INPUTS)}, got {controller_input!r}")
    feedback = CONTROLLER_INPUTS[controller_input]
    ny = plant.ny if outputs is None else len(outputs)
    nu = plant.nu if inputs is None else len(inputs)
    if controller.nu != ny or controller.ny != nu:
        raise ModelValidationError(
            f"the controller maps {controller.nu} input(s) to {controller.ny} output(s), but the loop needs "
            f"{ny} (measured plant outputs) to {nu} (driven plant inputs)"
        )
    names = _scheduling_names(scheduling, plant)
    plant_step = PlantStepper(plant, sample_time=sample_time, scheduling_names=names, inputs=inputs, outputs=outputs)
    ctrl_step = ControllerStepper(controller, sample_time=sample_time, scheduling_names=names, u_limits=u_limits)
    t = sample_times(sample_time, n, start_step=int(start_step))
    rho = _profile_matrix("scheduling", scheduling, t, len(names))
    r = _profile_matrix("reference", reference, t, ny)
    x = _initial("x0", x0, plant.nx)
    xk = _initial("xk0", xk0, controller.nx)
    X = np.empty((n, plant.nx))
    XK = np.empty((n, controller.nx))
    Y = np.empty((n, ny))
    U = np.empty((n, nu))
    E = np.empty((n, ny))
    n_sat = 0
    # One BLAS thread: the matrices are small, and measured here (2 cores under load) a 21 x 21
    # expm took 13 ms with OpenBLAS's 2 threads against 0.2 ms with one.
    with threadpool_limits(limits=1, user_api="blas"):
        for k in range(n):
            X[k] = x
            XK[k] = xk
            rk = rho[k]
            y = plant_step.output(x, rk)
            e = feedback(r[k], y)
            u, xk, sat = ctrl_step.step(xk, e, rk)
            n_sat += sat
            x = plant_step.advance(x, u, rk)
            Y[k], E[k], U[k] = y, e, u
    return LoopTrace(t=t, rho=rho, r=r, y=Y, u=U, e=E, x=X, xk=XK, x_final=x, xk_final=xk,
                     sample_time=float(sample_time), names=names, n_saturated=int(n_sat))


def simulate_switched_loop(plant: LFTSystem, controllers: Sequence[LFTSystem], *, switch_steps: Sequence[int],
                           sample_time: float, n_steps: int, scheduling, reference, x0=None,
                           u_limits: tuple[float, float] | None = None, inputs: Sequence[int] | None = None,
                           outputs: Sequence[int] | None = None, controller_input: str = "error") -> tuple[LoopTrace, ...]:
    """The sampled-data loop whose controller switches at sample boundaries, bumplessly.

    ``controllers[0]`` runs from sample 0 with zero state, ``controllers[i]`` from sample
    ``switch_steps[i - 1]`` on, starting from :func:`bumpless_state` (the controller node's switch,
    docs/topics.md); ``inputs``, ``outputs``, ``controller_input`` as in :func:`simulate_sampled_loop`.
    Returns one :class:`LoopTrace` per controller (consecutive samples; their controller states
    differ in size).
    """
    n = _check_steps(n_steps)
    steps = [int(k) for k in switch_steps]
    if len(steps) != len(controllers) - 1 or any(not a < b for a, b in zip([0] + steps, steps + [n])):
        raise ConfigError(f"switch_steps: need {len(controllers) - 1} increasing steps in (0, {n}), got {steps}")
    names = _scheduling_names(scheduling, plant)
    bounds = [0] + steps + [n]
    traces: list[LoopTrace] = []
    x, xk = x0, None
    for i, K in enumerate(controllers):
        start, stop = bounds[i], bounds[i + 1]
        if i:
            old = ControllerStepper(controllers[i - 1], sample_time=sample_time, scheduling_names=names, u_limits=u_limits)
            new = ControllerStepper(K, sample_time=sample_time, scheduling_names=names, u_limits=u_limits)
            t = sample_times(sample_time, 1, start_step=start)
            rho = _profile_matrix("scheduling", scheduling, t, len(names))[0]
            y = PlantStepper(plant, sample_time=sample_time, scheduling_names=names, outputs=outputs).output(x, rho)
            e = CONTROLLER_INPUTS[controller_input](_profile_matrix("reference", reference, t, y.size)[0], y)
            xk = bumpless_state(old, xk, new, e, rho)
        trace = simulate_sampled_loop(plant, K, sample_time=sample_time, n_steps=stop - start, scheduling=scheduling,
                                      reference=reference, x0=x, xk0=xk, u_limits=u_limits, start_step=start,
                                      inputs=inputs, outputs=outputs, controller_input=controller_input)
        traces.append(trace)
        x, xk = trace.x_final, trace.xk_final
    return tuple(traces)


def simulate_open_loop(plant: LFTSystem, *, sample_time: float, n_steps: int, scheduling, input_profile,
                       x0=None, start_step: int = 0) -> OpenLoopTrace:
    """Open-loop response of the plant to a held input profile ``u(t_k)`` (same scheme, no controller)."""
    n = _check_steps(n_steps)
    names = _scheduling_names(scheduling, plant)
    plant_step = PlantStepper(plant, sample_time=sample_time, scheduling_names=names)
    t = sample_times(sample_time, n, start_step=int(start_step))
    rho = _profile_matrix("scheduling", scheduling, t, len(names))
    u_all = _profile_matrix("input_profile", input_profile, t, plant.nu)
    x = _initial("x0", x0, plant.nx)
    X = np.empty((n, plant.nx))
    Y = np.empty((n, plant.ny))
    with threadpool_limits(limits=1, user_api="blas"):  # see simulate_sampled_loop
        for k in range(n):
            X[k] = x
            Y[k] = plant_step.output(x, rho[k])
            x = plant_step.advance(x, u_all[k], rho[k])
    return OpenLoopTrace(t=t, rho=rho, u=u_all, y=Y, x=X, x_final=x, sample_time=float(sample_time), names=names)
