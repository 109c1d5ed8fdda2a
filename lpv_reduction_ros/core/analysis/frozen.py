"""Frozen-parameter tools: parameter grids, frozen H-infinity norms (lower bounds), responses."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import ModelValidationError, UnstableSystemError
from ..lft import LFTSystem

def frozen_stability(sys: LFTSystem, rho_grid: np.ndarray) -> tuple[bool, float, np.ndarray]:
    """``(all_stable, max_real_part, rho_at_max)`` of the frozen state matrices on a grid."""
    worst, where = -np.inf, None
    for rho in np.atleast_2d(rho_grid):
        A = sys.frozen_matrices(rho)[0]
        re = float(np.max(np.linalg.eigvals(A).real)) if A.size else -np.inf
        if re > worst:
            worst, where = re, rho
    return worst < 0.0, worst, np.asarray(where)



def parameter_grid(sys: LFTSystem, *, points_per_parameter: int = 21, max_points: int = 2000,
                   seed: int = 0) -> np.ndarray:
    """Physical parameter points: the full product grid if it has at most ``max_points`` points,
    else all vertices (when few enough) plus seeded uniform random points. Shape (n_points, n_rho).
    """
    k = sys.n_parameters
    if k == 0:
        return np.zeros((1, 0))
    n = int(points_per_parameter)
    if n < 2:
        raise ModelValidationError(f"points_per_parameter must be at least 2, got {n}")
    if n ** k <= max_points:
        axes = [p.grid(n) for p in sys.parameters]
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)
    rng = np.random.default_rng(seed)
    pts = []
    if 2 ** k <= max_points // 2:
        corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * k, indexing="ij")).reshape(k, -1).T
        pts.append(corners)
    n_rand = max_points - sum(len(p) for p in pts)
    pts.append(rng.uniform(-1.0, 1.0, size=(n_rand, k)))
    delta = np.vstack(pts)
    return np.stack([p.denormalise(delta[:, j]) for j, p in enumerate(sys.parameters)], axis=1)


@dataclass(frozen=True, eq=False)
class FrozenNorms:
    """Frozen-parameter H-infinity norms on a grid."""

    rho: np.ndarray
    values: np.ndarray
    peak_frequencies: np.ndarray

    @property
    def max(self) -> float:
        return float(np.max(self.values))

    @property
    def argmax(self) -> np.ndarray:
        return self.rho[int(np.argmax(self.values))]

    def to_dict(self) -> dict:
        return {"max": self.max, "argmax": self.argmax.tolist(), "n_points": int(len(self.values))}


def hinf_norm(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, *, tol: float = 1e-10) -> tuple[float, float]:
    """``(peak gain, peak frequency)`` of a continuous-time LTI model: SLICOT ``AB13DD`` through slycot.

    The same call, with the same options, as python-control's ``linfnorm`` (``E = I``, equilibrated,
    ``D`` ignored when zero), without importing python-control (about 1.3 s of a reduction's
    wall time on the N = 10 chain, docs/reduction.md). ``A`` must be Hurwitz for the value to be
    the H-infinity norm.
    """
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if n == 0:
        return (float(np.linalg.svd(D, compute_uv=False)[0]) if D.size else 0.0), 0.0
    from slycot import ab13dd

    jobd = "Z" if not np.any(D) else "D"
    gpeak, fpeak = ab13dd("C", "I", "S", jobd, n, m, p, np.array(A, dtype=float), np.eye(n), np.array(B, dtype=float),
                          np.array(C, dtype=float), np.array(D, dtype=float), tol)
    return float(gpeak), float(fpeak)


def frozen_hinf_grid(sys: LFTSystem, rho_grid: np.ndarray | None = None, *, points_per_parameter: int = 21,
                     max_points: int = 2000) -> FrozenNorms:
    """H-infinity norm of the frozen LTI model at each grid point (:func:`hinf_norm`, slycot's ``ab13dd``).

    The maximum is a lower bound of the induced L2 norm of the LPV system. Raises
    :class:`UnstableSystemError` if a frozen model is unstable.
    """
    if rho_grid is None:
        grid = parameter_grid(sys, points_per_parameter=points_per_parameter, max_points=max_points)
    else:
        grid = np.atleast_2d(np.asarray(rho_grid, dtype=float))
    vals, freqs = [], []
    for rho in grid:
        A, B, C, D = sys.frozen_matrices(rho)
        if A.size and np.max(np.linalg.eigvals(A).real) >= 0:
            raise UnstableSystemError(f"frozen model at rho={np.round(rho, 6).tolist()} is unstable")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gpeak, fpeak = hinf_norm(A, B, C, D)
        vals.append(gpeak)
        freqs.append(fpeak)
    return FrozenNorms(rho=grid, values=np.array(vals), peak_frequencies=np.array(freqs))


def frozen_sigma(sys: LFTSystem, rho_grid: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Singular values of the frozen frequency response, shape (n_rho_points, n_omega, min(ny, nu))."""
    omega = np.asarray(omega, dtype=float)
    grid = np.atleast_2d(np.asarray(rho_grid, dtype=float))
    out = np.empty((len(grid), len(omega), min(sys.ny, sys.nu)))
    for i, rho in enumerate(grid):
        A, B, C, D = sys.frozen_matrices(rho)
        # Hessenberg-free direct solves are fine at these sizes
        eye = np.eye(A.shape[0])
        for k, w in enumerate(omega):
            H = D + C @ np.linalg.solve(1j * w * eye - A, B) if A.size else D.astype(complex)
            out[i, k] = np.linalg.svd(H, compute_uv=False)
    return out


def frozen_step(sys: LFTSystem, rho_grid: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Step responses (input 0 to output 0 for SISO; all pairs otherwise) at frozen parameters.

    Returns an array of shape (n_rho_points, ny, nu, len(t)), computed exactly by the matrix
    exponential on the given (uniform) time grid.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) < 2 or not np.allclose(np.diff(t), t[1] - t[0]) or t[0] != 0.0:
        raise ModelValidationError("frozen_step: t must be a uniform grid starting at 0")
    h = t[1] - t[0]
    grid = np.atleast_2d(np.asarray(rho_grid, dtype=float))
    out = np.empty((len(grid), sys.ny, sys.nu, len(t)))
    for i, rho in enumerate(grid):
        A, B, C, D = sys.frozen_matrices(rho)
        n = A.shape[0]
        aug = np.zeros((n + sys.nu, n + sys.nu))
        aug[:n, :n] = A
        aug[:n, n:] = B
        Phi = sla.expm(aug * h)
        Ad, Bd = Phi[:n, :n], Phi[:n, n:]
        for j in range(sys.nu):
            x = np.zeros(n)
            for k in range(len(t)):
                out[i, :, j, k] = C @ x + D[:, j]
                x = Ad @ x + Bd[:, j]
    return out


def hankel_singular_values_grid(sys: LFTSystem, rho_grid: np.ndarray) -> np.ndarray:
    """Hankel singular values of the frozen models, shape (n_points, nx), descending."""
    import control

    grid = np.atleast_2d(np.asarray(rho_grid, dtype=float))
    out = []
    for rho in grid:
        out.append(np.sort(np.asarray(control.hsvd(sys.freeze(rho))))[::-1])
    return np.array(out)

