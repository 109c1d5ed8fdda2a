"""One sample of the plant and of the controller: exact ZOH steps at frozen rho, cached by rho.

The steppers of the sampled-data loop (core/simulation.py has the contract, steps 2 and 4-6): the
offline simulator and the ROS 2 nodes (plant, controller) step with these same classes, so the node
loop equals the offline simulation bit for bit. :func:`bumpless_state` starts a switched-in
controller so that the control does not jump.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg

from .errors import ConfigError, ModelValidationError
from .lft import LFTSystem
from .scheduling import sample_time_ns

__all__ = ["PlantStepper", "ControllerStepper", "bumpless_state"]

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
        return self.output_at(self.matrices(rho), x)

    def advance(self, x: np.ndarray, u: np.ndarray, rho: np.ndarray) -> np.ndarray:
        """``x_{k+1} = Phi(rho_k) x_k + Gamma(rho_k) u_k``."""
        return self.advance_at(self.matrices(rho), x, u)

    @staticmethod
    def output_at(matrices: tuple[np.ndarray, ...], x: np.ndarray) -> np.ndarray:
        """:meth:`output` with ``matrices = self.matrices(rho_k)`` at hand (a node keeps them per sample)."""
        return matrices[2] @ x

    @staticmethod
    def advance_at(matrices: tuple[np.ndarray, ...], x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """:meth:`advance` with ``matrices = self.matrices(rho_k)`` at hand."""
        Phi, Gam, _ = matrices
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
        return self.output_at(self.matrices(rho), xk, e)

    def output_at(self, matrices: tuple[np.ndarray, ...], xk: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, bool]:
        """:meth:`output` with ``matrices = self.matrices(rho_k)`` at hand (a node keeps them per sample)."""
        _, _, C, D = matrices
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
        return self.update_at(self.matrices(rho), xk, e)

    @staticmethod
    def update_at(matrices: tuple[np.ndarray, ...], xk: np.ndarray, e: np.ndarray) -> np.ndarray:
        """:meth:`update` with ``matrices = self.matrices(rho_k)`` at hand."""
        Ad, Bd, _, _ = matrices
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
