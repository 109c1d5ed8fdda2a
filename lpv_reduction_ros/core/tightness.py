"""Worst-case time-varying lower bound of the induced L2 gain of an LFT system.

The certified bound (:func:`~lpv_reduction_ros.core.analysis.certified_l2_bound`) holds for
arbitrarily fast ``rho(t)``; a frozen-grid H-infinity maximum is a lower bound that says nothing
about time variation. The true worst-case gain lies between the best *time-varying* lower bound
and the certificate. This module searches for a parameter trajectory and an input that together
make the gain large, and reports the gain of that actual signal pair.

What is computed (every number is the ratio of an actual signal pair of the continuous system)
-------------------------------------------------------------------------------------------------
On a horizon ``[0, T]`` cut into ``N`` steps of length ``h``:

- the input ``u(t)`` is held constant over each step (zero-order hold, ``u_k``), then ``u = 0``
  after ``T``;
- ``delta(t)`` (normalised, in the box ``[-1, 1]^k``) is constant on *segments* of whole steps and
  switches between them; after ``T`` it stays at the last segment's value. Any such trajectory is
  admissible for the certified bound (no rate limit).

Over one step with constant ``u_k`` and frozen ``(A, B, C, D)`` the state and the exact output
energy follow from the matrix exponential (Van Loan's integral, computed by squaring):
``x_{k+1} = Ad x_k + Bd u_k`` and ``int |y|^2 dt = z_k' Q z_k`` with ``z_k = [x_k; u_k]``. The
energy after ``T`` is ``x_N' Wo x_N`` with the observability Gramian of the last frozen model. So
``||y||^2 / ||u||^2`` over ``[0, inf)`` is computed exactly (to rounding) for the continuous-time
LPV system, with no discretisation error: the value is a valid lower bound of its induced L2 gain
under arbitrarily fast parameter variation (and of the gain under the switching rate used).

The search (power-iteration-like alternation)
---------------------------------------------
For a fixed switching sequence, the map ``u -> y`` above is a linear operator ``T``; the largest
gain over step inputs is its largest singular value, found by power iteration: a forward simulation
gives the energy, a time-reversed (adjoint) simulation gives ``T'T u``, the next input. The same
adjoint states ``p_k`` (``dE/dx_k = 2 p_k``) give, per segment and per candidate value of delta,
the first-order change of the energy if that segment switched to the candidate (a discrete
Pontryagin/Hamiltonian test, ``z' Q_c z + 2 p_{k+1}' (Ad_c x_k + Bd_c u_k)`` summed over the
segment's steps). Segments switch to their best candidates (all, or the best half, quarter, ...),
the power iteration is continued from the current input, and a change is kept only if the exactly
evaluated gain grows. The switching grid is refined level by level (1, 4, 16, ... segments, down
to one step per segment at most), so each level starts from the best trajectory of the previous.

Candidates for delta: the vertices of the box (bang-bang; a seeded random subset if there are more
than ``max_candidates``), the three-level grid ``{-1, 0, 1}^k`` when small enough, and the frozen
worst point of the frozen grid. The search starts from a constant delta at that frozen worst point
with a sinusoid at its peak frequency, so its result approaches the frozen maximum as the horizon
grows; :attr:`TimeVaryingLowerBound.lower_bound` is the larger of the simulated gain and the
frozen maximum (both are valid lower bounds: a constant parameter is an admissible trajectory).

Assumptions and limits
----------------------
- A lower bound only: the search is local (no optimality claim); a longer horizon, finer steps or
  more candidates can only find a larger value.
- Inputs are step functions on the grid and delta switches at step boundaries; the automatic
  horizon is the longer of ``periods`` periods of the frozen peak frequency and ``decay_times``
  time constants of the frozen pole nearest to the peak, with ``samples_per_period`` steps per
  period of the peak (at most ``max_steps`` steps).
- Every frozen model at a candidate must be stable (else no finite gain exists:
  :class:`~lpv_reduction_ros.core.errors.UnstableSystemError`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .analysis import FrozenNorms, frozen_hinf_grid, parameter_grid
from .errors import ModelValidationError, UnstableSystemError
from .lft import LFTSystem
from .settings import settings_data

__all__ = ["TightnessSettings", "TimeVaryingLowerBound", "time_varying_lower_bound", "witness_energy"]

_CHUNK = 4_000_000  # elements per block of candidate scores (memory limit of the vectorised test)


@dataclass(frozen=True, kw_only=True)
class TightnessSettings:
    """Settings of :func:`time_varying_lower_bound` (module docstring).

    Attributes
    ----------
    steps : int
        Number of zero-order-hold steps on the horizon; ``0`` chooses it: ``samples_per_period``
        steps per period of the frozen peak frequency (256 to ``max_steps``; 1024 for a peak at
        frequency 0).
    horizon : float
        Horizon ``T`` in seconds; ``0`` chooses it from the frozen peak (``periods``).
    periods : float
        Automatic horizon: at least this many periods of the frozen peak frequency.
    decay_times : float
        Automatic horizon: at least this many time constants of the frozen pole nearest to the
        peak (a lightly damped peak needs a long input).
    samples_per_period, max_steps : int
        The automatic number of steps (``steps = 0``): a held input loses about
        ``(pi / samples_per_period)^2 / 6`` of its gain at the peak frequency (0.16 % for 32).
    finest_segment : int
        Steps per segment at the finest level of the switching grid (1: delta may switch at every
        step). The levels have ``1, refine, refine^2, ...`` segments down to that length.
    refine : int
        Each level splits every segment into this many.
    rounds : int
        Improvement rounds of delta per level.
    power_iterations : int
        Power iterations after each change of delta (more at the start).
    max_candidates : int
        At most this many candidate values of delta.
    seed : int
        Seed of the random vertex subset and of the random part of the first input.
    """

    steps: int = 0
    horizon: float = 0.0
    periods: float = 96.0
    decay_times: float = 60.0
    samples_per_period: int = 32
    max_steps: int = 20_000
    finest_segment: int = 1
    refine: int = 4
    rounds: int = 6
    power_iterations: int = 6
    max_candidates: int = 64
    seed: int = 0

    def __post_init__(self) -> None:
        for name, lo in (("steps", 0), ("samples_per_period", 4), ("max_steps", 8), ("finest_segment", 1),
                         ("refine", 2), ("rounds", 1), ("power_iterations", 1),
                         ("max_candidates", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ModelValidationError(f"tightness: {name} must be an integer >= {lo}, got {v!r}")
        if 0 < self.steps < 8 or self.steps > 200_000 or self.max_steps > 200_000:
            raise ModelValidationError(f"tightness: steps and max_steps must be in 8..200000 (steps 0: automatic), "
                                       f"got {self.steps} and {self.max_steps}")
        for name in ("horizon", "periods", "decay_times"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0.0:
                raise ModelValidationError(f"tightness: {name} must be a finite number >= 0, got {v!r}")
        for name in ("periods", "decay_times"):
            if getattr(self, name) <= 0.0:
                raise ModelValidationError(f"tightness: {name} must be positive, got {getattr(self, name)!r}")

    def to_dict(self) -> dict:
        return settings_data(self)


@dataclass(frozen=True, eq=False)
class TimeVaryingLowerBound:
    """The result of :func:`time_varying_lower_bound`.

    Attributes
    ----------
    gamma : float
        ``||y|| / ||u||`` of the witness (input ``u``, trajectory ``delta``), computed exactly.
    frozen_max : float
        The frozen-grid maximum the search started from.
    lower_bound : float
        ``max(gamma, frozen_max)``: the time-varying lower bound reported.
    switch_times : ndarray
        Segment boundaries in seconds, shape ``(n_segments + 1,)``.
    delta, rho : ndarray
        Normalised and physical parameter values per segment, shape ``(n_segments, n_parameters)``.
    u : ndarray
        The witness input, one row per step (held over it), shape ``(steps, nu)``.
    step, horizon : float
        ``h`` and ``T`` in seconds.
    history : tuple
        ``(level, n_segments, gamma)`` at the end of each level.
    wall_time : float
    settings : TightnessSettings
    """

    gamma: float
    frozen_max: float
    lower_bound: float
    switch_times: np.ndarray
    delta: np.ndarray
    rho: np.ndarray
    u: np.ndarray
    step: float
    horizon: float
    history: tuple
    wall_time: float
    settings: TightnessSettings

    @property
    def n_switches(self) -> int:
        """Number of changes of delta along the witness trajectory."""
        if len(self.delta) < 2:
            return 0
        return int(np.sum(np.any(np.diff(self.delta, axis=0) != 0.0, axis=1)))

    def to_dict(self) -> dict:
        return {
            "lower_bound": self.lower_bound,
            "simulated_gain": self.gamma,
            "frozen_max": self.frozen_max,
            "source": "simulation" if self.gamma >= self.frozen_max else "frozen grid",
            "horizon": self.horizon,
            "step": self.step,
            "n_segments": int(len(self.delta)),
            "n_switches": self.n_switches,
            "history": [list(h) for h in self.history],
            "wall_time": self.wall_time,
            "settings": self.settings.to_dict(),
        }


# ---------------------------------------------------------------------- exact step data
class _Candidates:
    """Exact one-step data of the frozen models at the candidate values of delta."""

    def __init__(self, sys: LFTSystem, deltas: np.ndarray, h: float) -> None:
        n, m = sys.nx, sys.nu
        s = n + m
        C_ = len(deltas)
        self.deltas = deltas
        self.M = np.empty((C_, n, s))      # [Ad, Bd]
        self.Q = np.empty((C_, s, s))      # energy of one step
        self.Wo = np.empty((C_, n, n))     # energy after T
        for i, d in enumerate(deltas):
            A, B, C, D = sys.frozen_matrices_normalised(d)
            if n and np.max(np.linalg.eigvals(A).real) >= 0.0:
                raise UnstableSystemError(f"tightness: the frozen model at delta={np.round(d, 6).tolist()} is unstable")
            Phi, Q = _step_energy(A, B, C, D, h)
            self.M[i] = Phi[:n]
            self.Q[i] = Q
            self.Wo[i] = sla.solve_continuous_lyapunov(A.T, -C.T @ C) if n else np.zeros((0, 0))
            self.Wo[i] = 0.5 * (self.Wo[i] + self.Wo[i].T)


def _step_energy(A, B, C, D, h: float) -> tuple[np.ndarray, np.ndarray]:
    """``Phi = expm(M h)`` and ``Q = int_0^h expm(M s)' Cb' Cb expm(M s) ds`` for ``M = [[A, B], [0, 0]]``.

    ``Q`` is computed for ``h / 2^j`` (with ``||M|| h / 2^j <= 0.5``) by Van Loan's block
    exponential, then doubled ``j`` times (``Q(2t) = Q(t) + Phi(t)' Q(t) Phi(t)``), which stays
    accurate for stiff models.
    """
    n, m = B.shape
    s = n + m
    M = np.zeros((s, s))
    M[:n, :n], M[:n, n:] = A, B
    Cb = np.hstack([C, D])
    norm = float(np.linalg.norm(M, 1)) * h
    j = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    t = h / 2.0 ** j
    H = np.zeros((2 * s, 2 * s))
    H[:s, :s] = -M.T
    H[:s, s:] = Cb.T @ Cb
    H[s:, s:] = M
    E = sla.expm(H * t)
    Phi = E[s:, s:]
    Q = Phi.T @ E[:s, s:]
    Q = 0.5 * (Q + Q.T)
    for _ in range(j):
        Q = Q + Phi.T @ Q @ Phi
        Q = 0.5 * (Q + Q.T)
        Phi = Phi @ Phi
    return Phi, Q


# ---------------------------------------------------------------------- simulation
def _forward(cand: _Candidates, idx: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``Z`` (rows ``[x_k, u_k]``), ``x_N`` and the exact output energy on ``[0, inf)``."""
    N, m = u.shape
    n = cand.M.shape[1]
    Z = np.empty((N, n + m))
    Z[:, n:] = u
    x = np.zeros(n)
    M = cand.M
    for k in range(N):
        Z[k, :n] = x
        x = M[idx[k]] @ Z[k]
    QZ = np.einsum("kjl,kl->kj", cand.Q[idx], Z)
    energy = float(np.einsum("kj,kj->", Z, QZ)) + float(x @ cand.Wo[idx[-1]] @ x)
    return Z, x, energy


def _adjoint(cand: _Candidates, idx: np.ndarray, Z: np.ndarray, xN: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradient half ``g_k = dE/du_k / 2`` and the adjoint states ``p_{k+1}`` (``dE/dx_{k+1} = 2 p_{k+1}``)."""
    N = Z.shape[0]
    n = cand.M.shape[1]
    QZ = np.einsum("kjl,kl->kj", cand.Q[idx], Z)
    p = cand.Wo[idx[-1]] @ xN
    G = np.empty((N, Z.shape[1] - n))
    P1 = np.empty((N, n))
    M = cand.M
    for k in range(N - 1, -1, -1):
        P1[k] = p
        back = M[idx[k]].T @ p + QZ[k]
        G[k] = back[n:]
        p = back[:n]
    return G, P1


def _power(cand: _Candidates, idx: np.ndarray, u: np.ndarray, h: float, iterations: int):
    """Power iteration on ``T'T`` from ``u``: the best ``(gain^2, u, Z, x_N)`` seen (the last one)."""
    best = (-math.inf, u, None, None)
    for it in range(iterations + 1):
        with np.errstate(over="ignore", invalid="ignore"):
            Z, xN, energy = _forward(cand, idx, u)
        ratio = energy / (h * float(np.sum(u * u)))
        if not math.isfinite(ratio):
            # the energy overflows (a trajectory along which the system is not stable): keep the
            # last finite pair, whose gain is already huge
            break
        if ratio >= best[0]:
            best = (ratio, u, Z, xN)
        if it == iterations:
            break
        with np.errstate(over="ignore", invalid="ignore"):
            G, _ = _adjoint(cand, idx, Z, xN)
            norm = float(np.linalg.norm(G))
        if not (norm > 0.0 and math.isfinite(norm)):
            break
        u = G / norm
    return best


def _segment_scores(cand: _Candidates, Z: np.ndarray, P1: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """First-order energy of each segment under each candidate, shape ``(n_candidates, n_segments)``."""
    C_, n, s = cand.M.shape
    N = Z.shape[0]
    out = np.empty((C_, len(starts)))
    per = max(1, _CHUNK // max(1, N * s))
    for c0 in range(0, C_, per):
        sl = slice(c0, min(C_, c0 + per))
        quad = np.einsum("kj,ckj->ck", Z, np.einsum("cjl,kl->ckj", cand.Q[sl], Z))
        lin = 2.0 * np.einsum("ki,cki->ck", P1, np.einsum("cij,kj->cki", cand.M[sl], Z))
        out[sl] = np.add.reduceat(quad + lin, starts, axis=1)
    return out


# ---------------------------------------------------------------------- set-up
def _candidate_deltas(sys: LFTSystem, start: np.ndarray, settings: TightnessSettings) -> np.ndarray:
    k = sys.n_parameters
    if k == 0:
        return np.zeros((1, 0))
    rows = [np.asarray(start, dtype=float)]
    if 3 ** k <= settings.max_candidates - 1:
        rows += list(np.array(np.meshgrid(*[[-1.0, 0.0, 1.0]] * k, indexing="ij")).reshape(k, -1).T)
    elif 2 ** k <= settings.max_candidates - 1:
        rows += list(np.array(np.meshgrid(*[[-1.0, 1.0]] * k, indexing="ij")).reshape(k, -1).T)
    else:
        rng = np.random.default_rng(settings.seed)
        rows += [np.ones(k), -np.ones(k)]
        rows += list(rng.choice([-1.0, 1.0], size=(settings.max_candidates - 3, k)))
    out = []
    for r in rows:
        if not any(np.array_equal(r, o) for o in out):
            out.append(r)
    return np.array(out[:settings.max_candidates])


def _time_grid(sys: LFTSystem, start: np.ndarray, omega_peak: float, settings: TightnessSettings) -> tuple[float, float, int]:
    """``(h, T, N)``: step, horizon and number of steps (module docstring, settings)."""
    omega = omega_peak if omega_peak > 0.0 and math.isfinite(omega_peak) else 0.0
    if settings.horizon > 0.0:
        T = float(settings.horizon)
    else:
        A = sys.frozen_matrices_normalised(start)[0]
        poles = np.linalg.eigvals(A) if A.size else np.array([-1.0])
        # the pole nearest to the peak sets how long an input must last to excite it fully
        near = poles[int(np.argmin(np.abs(poles - 1j * omega)))]
        T = settings.decay_times / max(abs(float(near.real)), 1e-12)
        if omega > 0.0:
            T = max(T, settings.periods * 2.0 * math.pi / omega)
    if settings.steps:
        N = settings.steps
    elif omega > 0.0:
        N = int(math.ceil(T * omega * settings.samples_per_period / (2.0 * math.pi)))
        N = min(max(N, 256), settings.max_steps)
    else:
        N = min(1024, settings.max_steps)
    return T / N, T, N


def _segment_starts(N: int, n_seg: int) -> np.ndarray:
    return np.unique(np.floor(np.arange(n_seg) * N / n_seg).astype(int))


def _expand(starts: np.ndarray, choice: np.ndarray, N: int) -> np.ndarray:
    lengths = np.diff(np.append(starts, N))
    return np.repeat(choice, lengths)


# ---------------------------------------------------------------------- public entry point
def time_varying_lower_bound(sys: LFTSystem, *, settings: TightnessSettings | None = None,
                             frozen: FrozenNorms | None = None) -> TimeVaryingLowerBound:
    """A worst-case time-varying lower bound of the induced L2 gain of ``sys`` (module docstring).

    Parameters
    ----------
    sys : LFTSystem
        Any well-posed LFT system whose frozen models are stable.
    settings : TightnessSettings, optional
    frozen : FrozenNorms, optional
        A frozen-grid result (e.g. the one reported beside it); computed on a 5-point grid per
        parameter if not given. Its worst point and peak frequency start the search.

    Returns
    -------
    TimeVaryingLowerBound
        The gain of the best signal pair found (exact), its witness, and the reported lower bound.

    Raises
    ------
    UnstableSystemError
        A frozen model at a candidate (or on the grid) is unstable.

    Examples
    --------
    >>> from lpv_reduction_ros.core import LFTSystem
    >>> lb = time_varying_lower_bound(LFTSystem.from_lti([[-1.0]], [[1.0]], [[2.0]], [[0.0]]),
    ...                               settings=TightnessSettings(steps=256))
    >>> 1.98 < lb.gamma <= 2.0
    True
    """
    opts = settings or TightnessSettings()
    if not isinstance(sys, LFTSystem):
        raise ModelValidationError(f"tightness: expected an LFTSystem, got {type(sys).__name__}")
    t0 = time.perf_counter()
    if frozen is None:
        frozen = frozen_hinf_grid(sys, parameter_grid(sys, points_per_parameter=5, max_points=125))
    k_best = int(np.argmax(frozen.values))
    start = sys.normalise(frozen.rho[k_best]) if sys.n_parameters else np.zeros(0)
    omega = float(frozen.peak_frequencies[k_best])
    h, T, N = _time_grid(sys, start, omega, opts)
    deltas = _candidate_deltas(sys, start, opts)
    cand = _Candidates(sys, deltas, h)
    m = sys.nu
    t = (np.arange(N) + 0.5) * h
    rng = np.random.default_rng(opts.seed)
    u = np.outer(np.sin(omega * t) if omega > 0.0 and math.isfinite(omega) else np.ones(N), np.ones(m))
    u = u + 1e-3 * rng.standard_normal((N, m))
    starts = np.zeros(1, dtype=int)
    choice = np.zeros(1, dtype=int)
    idx = _expand(starts, choice, N)
    ratio, u, Z, xN = _power(cand, idx, u, h, 3 * opts.power_iterations)
    history = []
    n_levels = 1
    while opts.refine ** (n_levels - 1) * opts.finest_segment < N:
        n_levels += 1
    for level in range(n_levels):
        n_seg = min(opts.refine ** level, max(1, N // opts.finest_segment))
        new_starts = _segment_starts(N, n_seg)
        choice = idx[new_starts]
        starts = new_starts
        for _ in range(opts.rounds):
            if len(deltas) == 1:
                break
            _, P1 = _adjoint(cand, idx, Z, xN)
            scores = _segment_scores(cand, Z, P1, starts)
            gain = scores - scores[choice, np.arange(len(starts))][None, :]
            best_c = np.argmax(gain, axis=0)
            best_g = gain[best_c, np.arange(len(starts))]
            order = np.argsort(-best_g)
            positive = order[best_g[order] > 0.0]
            accepted = False
            n_try = len(positive)
            while n_try >= 1:
                trial = choice.copy()
                trial[positive[:n_try]] = best_c[positive[:n_try]]
                trial_idx = _expand(starts, trial, N)
                r, u_t, Z_t, xN_t = _power(cand, trial_idx, u, h, opts.power_iterations)
                if r > ratio * (1.0 + 1e-9):
                    ratio, u, Z, xN, choice, idx = r, u_t, Z_t, xN_t, trial, trial_idx
                    accepted = True
                    break
                n_try //= 2
            if not accepted:
                break
        history.append((level, int(len(starts)), math.sqrt(max(ratio, 0.0))))
    # the reported value: the exact energy ratio of the final witness
    _, _, energy = _forward(cand, idx, u)
    gamma = math.sqrt(max(energy, 0.0) / (h * float(np.sum(u * u))))
    seg_delta = deltas[choice]
    if sys.n_parameters:
        seg_rho = np.stack([p.denormalise(seg_delta[:, j]) for j, p in enumerate(sys.parameters)], axis=1)
    else:
        seg_rho = np.zeros((len(choice), 0))
    return TimeVaryingLowerBound(
        gamma=gamma, frozen_max=float(frozen.max), lower_bound=max(gamma, float(frozen.max)),
        switch_times=np.append(starts, N) * h, delta=seg_delta, rho=seg_rho, u=u, step=h, horizon=T,
        history=tuple(history), wall_time=time.perf_counter() - t0, settings=opts)


def witness_energy(sys: LFTSystem, result: TimeVaryingLowerBound) -> tuple[float, float]:
    """``(||y||^2, ||u||^2)`` of a result's witness, recomputed from the system (no search)."""
    N = len(result.u)
    h = result.step
    starts = np.round(result.switch_times[:-1] / h).astype(int)
    deltas = result.delta
    cand = _Candidates(sys, deltas, h)
    idx = _expand(starts, np.arange(len(deltas)), N)
    _, _, energy = _forward(cand, idx, result.u)
    return energy, h * float(np.sum(result.u * result.u))
