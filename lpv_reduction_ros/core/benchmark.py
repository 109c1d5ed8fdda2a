"""The paper's benchmark: a chain of N masses with scheduled spring stiffnesses (Section IV).

::

    m x1''  = -F_1 - F_{1,2}
    m xi''  = -F_i - F_{i,i-1} - F_{i,i+1}        i = 2..N-1
    m xN''  = -F_N - F_{N,N-1} + F_u
    F_i     = d xi' + k_i(rho_i) x_i
    F_{i,j} = d (xi' - xj') + k_j(rho_j) (x_i - x_j)
    k_i     = k0 + rho_i k_rho,      y = x_N

Two coupling variants:

- ``"paper"`` (default): the formula as printed, ``F_{i,j}`` uses the stiffness of the neighbour
  ``j``; the coupling is not symmetric when neighbouring parameters differ.
- ``"symmetric"``: the physically symmetric chain of the authors' ECC-2022 code, where the spring
  between masses ``i-1`` and ``i`` has stiffness ``k_i`` for both masses.

With ``n_rho`` parameters, spring ``i`` (1-based) uses ``rho_{((i-1) mod n_rho) + 1}``, i.e.
``rho_i = rho_{i + n_rho}``. The state is ``[x_1..x_N, x_1'..x_N']``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .errors import ModelValidationError
from .lft import LFTSystem, Parameter

__all__ = ["MassSpringDamperSpec", "mass_spring_damper", "COUPLINGS"]

COUPLINGS = ("paper", "symmetric")
#: Limits of the benchmark, those of a model document (core.document_limits: nx <= 1000, 16 parameters).
MAX_MASSES = 500
MAX_RHO = 16


@dataclass(frozen=True)
class MassSpringDamperSpec:
    """Settings of the benchmark; ``asdict()`` of it is stored in the provenance of documents."""

    n_masses: int = 10
    n_rho: int = 1
    mass: float = 1.0
    damping: float = 0.75
    k0: float = 0.5
    k_rho: float = 0.3
    rho_lo: float = -1.0
    rho_hi: float = 1.0
    coupling: str = "paper"

    def __post_init__(self) -> None:
        for name in ("n_masses", "n_rho"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ModelValidationError(f"benchmark: {name} must be an integer, got {v!r}")
        if self.n_masses < 2:
            raise ModelValidationError(f"benchmark: n_masses must be at least 2, got {self.n_masses}")
        if self.n_masses > MAX_MASSES:
            raise ModelValidationError(f"benchmark: n_masses must be at most {MAX_MASSES} (nx = 2 n_masses, the document "
                                       f"limit is nx <= 1000), got {self.n_masses}")
        if not 1 <= self.n_rho <= self.n_masses:
            raise ModelValidationError(f"benchmark: n_rho must be in 1..n_masses={self.n_masses}, got {self.n_rho}")
        if self.n_rho > MAX_RHO:
            raise ModelValidationError(f"benchmark: n_rho must be at most {MAX_RHO} (the document limit), got {self.n_rho}")
        for name in ("mass", "damping", "k0", "k_rho", "rho_lo", "rho_hi"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v):
                raise ModelValidationError(f"benchmark: {name} must be a finite number, got {v!r}")
        if self.mass <= 0:
            raise ModelValidationError(f"benchmark: mass must be positive, got {self.mass}")
        if self.damping < 0:
            raise ModelValidationError(f"benchmark: damping must be non-negative, got {self.damping}")
        if not self.rho_lo < self.rho_hi:
            raise ModelValidationError(f"benchmark: rho range needs rho_lo < rho_hi, got [{self.rho_lo}, {self.rho_hi}]")
        if self.coupling not in COUPLINGS:
            raise ModelValidationError(f"benchmark: coupling must be one of {COUPLINGS}, got {self.coupling!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def _stiffness_pattern(n: int, i: int, coupling: str) -> np.ndarray:
    """d K / d k_i (0-based spring index i) for ``m x'' = -K x - Dd x'``."""
    E = np.zeros((n, n))
    E[i, i] += 1.0  # ground spring of mass i: F_i
    if coupling == "paper":
        # k_i appears in F_{j,i} of the neighbours j = i-1 and j = i+1: + k_i (x_j - x_i) in row j
        for j in (i - 1, i + 1):
            if 0 <= j < n:
                E[j, j] += 1.0
                E[j, i] -= 1.0
    else:
        # spring between masses i-1 and i has stiffness k_i (exists for i >= 1)
        if i >= 1:
            E[i, i] += 1.0
            E[i - 1, i - 1] += 1.0
            E[i, i - 1] -= 1.0
            E[i - 1, i] -= 1.0
    return E


def _damping_matrix(n: int, d: float) -> np.ndarray:
    Dd = np.zeros((n, n))
    for i in range(n):
        Dd[i, i] = d
        for j in (i - 1, i + 1):
            if 0 <= j < n:
                Dd[i, i] += d
                Dd[i, j] -= d
    return Dd


def mass_spring_damper(spec: MassSpringDamperSpec | None = None, **overrides) -> LFTSystem:
    """The benchmark chain as an :class:`LFTSystem` (order ``2 N``, input F_u, output x_N).

    Parameters
    ----------
    spec : MassSpringDamperSpec, optional
        Settings; defaults to the paper's (N = 10, n_rho = 1, ``coupling="paper"``).
    **overrides
        Fields of :class:`MassSpringDamperSpec` to change, e.g. ``n_rho=2``.

    Examples
    --------
    >>> G = mass_spring_damper(n_masses=3)
    >>> G.nx, G.nw, G.nu, G.ny
    (6, 3, 1, 1)
    """
    if spec is None:
        spec = MassSpringDamperSpec(**overrides)
    elif overrides:
        spec = MassSpringDamperSpec(**{**spec.to_dict(), **overrides})
    n, m = spec.n_masses, spec.mass
    patterns = [_stiffness_pattern(n, i, spec.coupling) for i in range(n)]
    Dd = _damping_matrix(n, spec.damping)
    K0 = spec.k0 * sum(patterns)
    Kj = [spec.k_rho * sum(patterns[i] for i in range(j, n, spec.n_rho)) for j in range(spec.n_rho)]

    def state_matrix(K: np.ndarray, D: np.ndarray) -> np.ndarray:
        return np.block([[np.zeros((n, n)), np.eye(n) if D is not None else np.zeros((n, n))],
                         [-K / m, (-D / m) if D is not None else np.zeros((n, n))]])

    A0 = state_matrix(K0, Dd)
    As = [state_matrix(K, None) for K in Kj]
    B0 = np.zeros((2 * n, 1))
    B0[2 * n - 1, 0] = 1.0 / m
    C0 = np.zeros((1, 2 * n))
    C0[0, n - 1] = 1.0
    zB, zC, zD = np.zeros_like(B0), np.zeros_like(C0), np.zeros((1, 1))
    params = [Parameter(f"rho_{j + 1}", spec.rho_lo, spec.rho_hi) for j in range(spec.n_rho)]
    return LFTSystem.from_affine(
        [A0, *As], [B0] + [zB] * spec.n_rho, [C0] + [zC] * spec.n_rho, [zD] + [zD] * spec.n_rho, params
    )
