"""The sampled-data loop: continuous LFT plant, LFT controller at sample time Ts, held signals.

This is the reference that the ROS 2 node loop reproduces in lockstep mode (docs/topics.md); the
nodes use the very same :class:`PlantStepper` and :class:`ControllerStepper`, so both give the
same numbers up to message transport (which is exact for float64).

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
import scipy.linalg
from threadpoolctl import threadpool_limits

from .errors import ConfigError, ModelValidationError
from .lft import LFTSystem
from .loop_signals import CONTROLLER_INPUTS
from .scheduling import SchedulingProfile, ScalarProfile, sample_time_ns, sample_times

__all__ = [
    "LoopTrace",
    "OpenLoopTrace",
    "PlantStepper",
    "ControllerStepper",
    "simulate_sampled_loop",
    "simulate_switched_loop",
    "bumpless_state",
    "simulate_open_loop",
]

# Largest number of cached discretisations per stepper; a random profile changes rho every
# sample, so the cache is cleared when full instead of growing without bound.
_CACHE_LIMIT = 4096
_STRICTLY_PROPER_TOL = 1e-12


def _zoh(A: np.ndarray, B: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A * ts
    M[:n, n:] = B * ts
    E = scipy.linalg.expm(M)
    return np.ascontiguousarray(E[:n, :n]), np.ascontiguousarray(E[:n, n:])


def _parameter_index(system: LFTSystem, names: Sequence[str], what: str) -> np.ndarray:
    names = tuple(names)
    missing = [n for n in system.parameter_names if n not in names]
    if missing:
        raise ModelValidationError(
            f"{what} is scheduled by {list(system.parameter_names)} but the scheduling signal only provides "
            f"{list(names)} (missing {missing})"
        )
    return np.array([names.index(n) for n in system.parameter_names], dtype=int)


class _FrozenZOH:
    """What both steppers share: input checks, the rho index and the per-rho discretisation cache.

    Subclasses give ``_what`` (for messages) and :meth:`_discretise` (the matrices at the system's
    own parameter vector); :meth:`matrices` caches them by the exact bytes of rho.
    """

    _what = "system"

    def __init__(self, system: LFTSystem, *, sample_time: float, scheduling_names: Sequence[str] | None) -> None:
        if not isinstance(system, LFTSystem):
            raise ModelValidationError(f"{self._what}: expected an LFTSystem, got {type(system).__name__}")
        sample_time_ns(sample_time)
        self._system = system
        self.sample_time = float(sample_time)
        names = system.parameter_names if scheduling_names is None else tuple(scheduling_names)
        self.scheduling_names = names
        self._index = _parameter_index(system, names, f"the {self._what}")
        self._cache: dict[bytes, tuple[np.ndarray, ...]] = {}

    @property
    def nx(self) -> int:
        return self._system.nx

    def _discretise(self, own: np.ndarray) -> tuple[np.ndarray, ...]:
        raise NotImplementedError

    def matrices(self, rho: np.ndarray) -> tuple[np.ndarray, ...]:
        """The discretised matrices at frozen ``rho`` (vector in ``scheduling_names`` order), cached."""
        rho = np.ascontiguousarray(rho, dtype=float)
        key = rho.tobytes()
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        entry = self._discretise(rho[self._index])
        if len(self._cache) >= _CACHE_LIMIT:
            self._cache.clear()
        self._cache[key] = entry
        return entry


class PlantStepper(_FrozenZOH):
    """Exact one-sample evolution of a continuous LFT plant at frozen rho with held input.

    Parameters
    ----------
    plant : LFTSystem
        Continuous-time plant; strictly proper at every frozen rho (module docstring).
    sample_time : float
        Ts in seconds, a whole number of nanoseconds.
    scheduling_names : sequence of str, optional
        Names of the entries of the rho vectors passed to :meth:`output` and :meth:`advance`
        (default: the plant's own parameter order).
    inputs, outputs : sequence of int, optional
        Indices of the inputs the loop drives (``u`` of :meth:`advance`; the others are zero) and of
        the outputs it measures (``y`` of :meth:`output`); default all.
    """

    _what = "plant"

    def __init__(self, plant: LFTSystem, *, sample_time: float, scheduling_names: Sequence[str] | None = None,
                 inputs: Sequence[int] | None = None, outputs: Sequence[int] | None = None) -> None:
        super().__init__(plant, sample_time=sample_time, scheduling_names=scheduling_names)
        self.plant = plant
        self._inputs = _channel_index("inputs", inputs, plant.nu)
        self._outputs = _channel_index("outputs", outputs, plant.ny)

    def _discretise(self, own: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Phi, Gamma, C)``, what :meth:`matrices` returns for the plant."""
        A, B, C, D = self.plant.frozen_matrices(own)
        if self._inputs is not None:
            B, D = B[:, self._inputs], D[:, self._inputs]
        if self._outputs is not None:
            C, D = C[self._outputs], D[self._outputs]
        if D.size and np.max(np.abs(D)) > _STRICTLY_PROPER_TOL * max(1.0, float(np.max(np.abs(C))) if C.size else 1.0):
            raise ModelValidationError(
                f"the plant has direct feedthrough D = {D.tolist()} at rho = {own.tolist()}; the sampled-data loop "
                "needs a strictly proper plant (y_k = C x_k may not depend on u_k of the same sample)"
            )
        Phi, Gam = _zoh(A, B, self.sample_time)
        return Phi, Gam, np.ascontiguousarray(C)

    def output(self, x: np.ndarray, rho: np.ndarray) -> np.ndarray:
        """``y_k = C(rho_k) x_k``."""
        return self.matrices(rho)[2] @ x

    def advance(self, x: np.ndarray, u: np.ndarray, rho: np.ndarray) -> np.ndarray:
        """``x_{k+1} = Phi(rho_k) x_k + Gamma(rho_k) u_k``."""
        Phi, Gam, _ = self.matrices(rho)
        return Phi @ x + Gam @ u


class ControllerStepper(_FrozenZOH):
    """One sample of an LFT controller, ZOH-discretised at frozen rho (module docstring).

    Parameters
    ----------
    controller : LFTSystem
        Continuous-time controller, input e = r - y (``nu`` = plant ``ny``), output u.
    sample_time : float
        Ts in seconds, a whole number of nanoseconds.
    scheduling_names : sequence of str, optional
        Names of the entries of the rho vectors passed to :meth:`step`.
    u_limits : (float, float), optional
        Saturation ``[u_min, u_max]`` applied to every control channel.
    """

    _what = "controller"

    def __init__(self, controller: LFTSystem, *, sample_time: float, scheduling_names: Sequence[str] | None = None,
                 u_limits: tuple[float, float] | None = None) -> None:
        super().__init__(controller, sample_time=sample_time, scheduling_names=scheduling_names)
        self.controller = controller
        self.u_limits = _check_limits(u_limits)

    def _discretise(self, own: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(Ad, Bd, C_K, D_K)``, what :meth:`matrices` returns for the controller."""
        A, B, C, D = self.controller.frozen_matrices(own)
        Ad, Bd = _zoh(A, B, self.sample_time)
        return Ad, Bd, np.ascontiguousarray(C), np.ascontiguousarray(D)

    def output(self, xk: np.ndarray, e: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, bool]:
        """``(u_k, saturated)``: the (limited) control from ``xk_k``, ``e_k`` and ``rho_k``."""
        _, _, C, D = self.matrices(rho)
        u = C @ xk + D @ e
        saturated = False
        if self.u_limits is not None:
            lo, hi = self.u_limits
            clipped = np.minimum(np.maximum(u, lo), hi)
            saturated = bool(np.any(clipped != u))
            u = clipped
        return u, saturated

    def update(self, xk: np.ndarray, e: np.ndarray, rho: np.ndarray) -> np.ndarray:
        """``xk_{k+1} = Ad(rho_k) xk_k + Bd(rho_k) e_k``."""
        Ad, Bd, _, _ = self.matrices(rho)
        return Ad @ xk + Bd @ e

    def step(self, xk: np.ndarray, e: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """``(u_k, xk_{k+1}, saturated)`` from ``xk_k``, ``e_k`` and ``rho_k``."""
        u, saturated = self.output(xk, e, rho)
        return u, self.update(xk, e, rho), saturated


def _channel_index(name: str, index, n: int) -> np.ndarray | None:
    """``index`` as an int array (None: all ``n`` channels, no selection)."""
    if index is None:
        return None
    arr = np.asarray(index, dtype=int).ravel()
    if arr.size == 0 or np.any(arr < 0) or np.any(arr >= n) or np.unique(arr).size != arr.size:
        raise ConfigError(f"{name}: expected distinct channel indices in 0..{n - 1}, got {arr.tolist()}")
    return None if arr.size == n and np.all(arr == np.arange(n)) else arr


def _check_limits(u_limits) -> tuple[float, float] | None:
    if u_limits is None:
        return None
    try:
        lo, hi = (float(v) for v in u_limits)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"u_limits: expected (u_min, u_max), got {u_limits!r}") from exc
    if np.isnan(lo) or np.isnan(hi) or not lo < hi:
        raise ConfigError(f"u_limits: need u_min < u_max, got ({lo}, {hi})")
    return (lo, hi)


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


def bumpless_state(old: ControllerStepper, xk_old: np.ndarray, new: ControllerStepper, e: np.ndarray,
                   rho: np.ndarray) -> np.ndarray:
    """The state of ``new`` at a switch that makes its output equal to ``old``'s (bumpless transfer).

    At the switch sample ``k`` (error ``e_k``, scheduling ``rho_k``) the old controller would output
    ``u = C_old xk_old + D_old e_k`` (before saturation); the new one starts from the minimum-norm
    least-squares solution of ``C_new xk = u - D_new e_k`` (exact when ``C_new`` has full row rank),
    so the control does not jump. A new controller without states starts with none.
    """
    _, _, C_old, D_old = old.matrices(rho)
    u = C_old @ xk_old + D_old @ e
    _, _, C, D = new.matrices(rho)
    if C.shape[1] == 0:
        return np.zeros(0)
    return np.linalg.lstsq(C, u - D @ e, rcond=None)[0]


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
