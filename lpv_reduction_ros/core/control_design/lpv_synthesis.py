"""Gain-scheduled (LPV) H-infinity synthesis for LFT plants, controller scheduled by a copy of Delta.

Implements Apkarian & Gahinet (1995), "A convex characterization of gain-scheduled H-infinity
controllers", IEEE TAC 40(5), Theorem 5.1 (scaled small-gain / D-scalings, constant Lyapunov
matrix), which is the full-block S-procedure of Scherer (1997) with the multiplier restricted to
``[[L, 0], [0, -L]]`` (L in the commutant of Delta) followed by the elimination lemma. The
two steps of the paper's Section IV-B are:

1. LMIs in the Lyapunov matrices ``(R, S)`` and the scalings ``(L, J)`` (eliminated controller):
   minimise gamma, then solve again at ``gamma_b = backoff * gamma_opt`` maximising the coupling
   ``R S >= c^2 I`` (and ``L J >= c^2 I``), which keeps the reconstructed closed-loop Lyapunov
   matrix and scaling well conditioned.
2. Controller construction from the closed-loop scaling ``L_cl`` (completed from ``(L, J)``):
   with ``L_cl`` fixed the problem is an LTI H-infinity problem for the scaled augmented plant
   (Apkarian & Gahinet 1995, Section 4), solvable at level 1.

   - ``method="riccati"`` (default): the central suboptimal controller of that LTI problem at
     level 1 (Glover-Doyle formulas, SLICOT ``SB10FD`` through slycot); the scaled closed loop is
     then checked to be stable with H-infinity norm below 1 (SLICOT ``AB13DD``).
   - ``method="lmi"``: the closed-loop Lyapunov matrix ``X_cl`` is also completed from ``(R, S)``;
     with it fixed the bounded-real inequality is affine in the controller matrices, found by one
     more LMI (largest margin, bounded Frobenius norm) in coordinates where ``X_cl = I`` and
     ``L_cl = I``.

   Both steps run in coordinates balanced by the first solution of step one (states:
   ``T R T' = T^-T S T^-1``; parameter channels per block: ``T_c J T_c' = T_c^-T L T_c^-1``), which
   leave the plant's input-output map unchanged and commute with ``Delta``. Why (docs/synthesis.md):
   in raw coordinates the weight's slow pole makes the Lyapunov matrices span many decades, the
   minimum-gamma SDP may end inaccurate and the LMI reconstruction fail; balanced, they do not.

Finally the bound of the closed loop on the design model is certified independently by
:func:`lpv_reduction_ros.core.analysis.certified_l2_bound` (D/G multipliers, numpy verification).

See docs/synthesis.md for the formulas.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from ..analysis import L2Bound
from ..settings import settings_data
from ..solvers import SYNTHESIS_SOLVERS, SolverSettings
from ..errors import (ModelValidationError, SolverError, UnstabilisableError)
from ..lft import LFTSystem
from .synthesis_design import (_POLISH_TRIES, SynthesisWarning, _balanced_minimum, _Designer, design_level_exceeded,
                               remove_feedthrough)
from .synthesis_steps import _Parts, _step_one

__all__ = ["SYNTHESIS_REVISION", "SynthesisOptions", "LPVSynthesisResult", "SynthesisWarning", "synthesise_lpv", "remove_feedthrough"]


#: Bumped whenever a change of the synthesis (or of what it is given) changes its results. It is part
#: of the cache key of every designed controller (core.cache), so no stale controller is reused.
SYNTHESIS_REVISION = 2


@dataclass(frozen=True, kw_only=True)
class SynthesisOptions:
    """Settings of :func:`synthesise_lpv` (every field is part of the controller cache key).

    Attributes
    ----------
    balance : bool
        Run step one (after a rough first solve) and step two in balanced coordinates (module
        docstring). ``False`` keeps the given coordinates (for comparison, bench/bench_synthesis.py).
    method : {"riccati", "lmi"}
        Controller construction of step two (module docstring). With ``fallback`` the other
        method is tried where the first fails.
    fallback : bool
        Try the other construction method, and the later solvers of ``solvers``, where the first fails.
    eps : float
        Strictness of the LMIs (``<= -eps I``) in step one.
    eps_controller : float
        Strictness of the step-two LMI, in coordinates where it reads ``[[He(A), B, C'], ...] <= -eps I``
        with unit-scaled Lyapunov matrix and multiplier; this margin is what the independent
        verification then sees.
    backoff : float
        Step one is solved again at ``backoff * gamma_opt`` (> 1) for a well-conditioned
        reconstruction; the design bound is then at most that value.
    max_coupling : float
        Upper limit of the coupling factor ``c`` maximised at the backed-off gamma.
    lyapunov_bound : float
        Upper bound on the Lyapunov matrices and scalings of the minimum-gamma solve (keeps it
        bounded), in the balanced coordinates; where the minimum presses against it, the
        coordinates are balanced again by that solution and the minimum solved again, so the bound
        follows the problem's scaling.
    target : float
        With ``target < backoff`` the first design is at ``1 + (backoff - 1) / 4`` (then
        ``backoff``, 1.1, 1.25 where it fails); after a certified design, designs nearer to the
        optimum (back-off ``1 + (b - 1) / 4``, twice at most) are tried while the certified bound
        is above ``target * gamma_opt``; the lowest certified bound is kept. ``inf``: the plain
        back-off schedule.
    gamma_max : float
        Required bound; if no controller reaches it the LMIs are infeasible (``InfeasibleError``).
    solvers : SolverSettings
        The SDP solver chain (core.solvers; default :data:`~lpv_reduction_ros.core.solvers.SYNTHESIS_SOLVERS`).
    """

    balance: bool = True
    method: str = "riccati"
    fallback: bool = True
    eps: float = 1e-8
    eps_controller: float = 1e-6
    backoff: float = 1.05
    max_coupling: float = 1.5
    lyapunov_bound: float = 1e4
    target: float = 1.01
    gamma_max: float = math.inf
    solvers: SolverSettings = SYNTHESIS_SOLVERS

    def __post_init__(self) -> None:
        for name in ("balance", "fallback"):
            if not isinstance(getattr(self, name), bool):
                raise ModelValidationError(f"synthesis: {name} must be true or false, got {getattr(self, name)!r}")
        if self.method not in ("riccati", "lmi"):
            raise ModelValidationError(f"synthesis: method must be 'riccati' or 'lmi', got {self.method!r}")
        if not isinstance(self.solvers, SolverSettings):
            raise ModelValidationError(f"synthesis: solvers must be SolverSettings, got {type(self.solvers).__name__}")
        if not (self.backoff > 1.0 and math.isfinite(self.backoff)):
            raise ModelValidationError(f"synthesis: backoff must be a finite number > 1, got {self.backoff!r}")
        if not self.max_coupling > 1.0:
            raise ModelValidationError(f"synthesis: max_coupling must be > 1, got {self.max_coupling!r}")
        if not (self.lyapunov_bound > 1.0 and math.isfinite(self.lyapunov_bound)):
            raise ModelValidationError(f"synthesis: lyapunov_bound must be a finite number > 1, got {self.lyapunov_bound!r}")
        if isinstance(self.target, bool) or not isinstance(self.target, (int, float)) or not self.target >= 1.0:
            raise ModelValidationError(f"synthesis: target must be a number >= 1 (inf: no polish), got {self.target!r}")
        if not self.gamma_max > 0.0:
            raise ModelValidationError(f"synthesis: gamma_max must be positive, got {self.gamma_max!r}")
        for name in ("eps", "eps_controller"):
            v = getattr(self, name)
            if not (0.0 < v < 1e-2):
                raise ModelValidationError(f"synthesis: {name} must be in (0, 1e-2), got {v!r}")

    @property
    def active_solvers(self) -> SolverSettings:
        """The solver chain as used: all of it with ``fallback``, else the first solver's attempts."""
        return self.solvers if self.fallback else self.solvers.primary()

    def to_dict(self) -> dict:
        return settings_data(self)


@dataclass(frozen=True, eq=False)
class LPVSynthesisResult:
    """Outcome of :func:`synthesise_lpv`.

    Attributes
    ----------
    controller : LFTSystem
        Input: the measurement (e), output: the control (u); parameters and blocks copy the design
        plant's (merged per parameter).
    closed_loop : LFTSystem
        ``F_l(P, K)`` on the design generalized plant.
    bound : L2Bound
        Certified (verified) induced-L2 bound of ``closed_loop``.
    gamma_opt : float
        Optimal value of the step-one LMIs (a lower limit for this controller class).
    gamma_design : float
        ``backoff * gamma_opt``, the level at which the controller was constructed.
    coupling : float
        The coupling factor ``c`` reached at ``gamma_design`` (``R S >= c^2 I``).
    bound_above_design : bool
        The certified bound is above ``gamma_design`` (possible only numerically: the D/G
        certificate includes the design's D-scaling); a :class:`SynthesisWarning` is issued too.
    stats : dict
        Per solve (``"step1_raw"``: first solve in the given coordinates, ``"step1_min_gamma"``: the same
        in balanced coordinates, ``"step1_backoff"``, ``"step2_controller"``) a
        :class:`~lpv_reduction_ros.core.analysis.SolverStats`.
    timings : dict
        Wall seconds of each phase and in total.
    """

    controller: LFTSystem
    closed_loop: LFTSystem
    bound: L2Bound
    gamma_opt: float
    gamma_design: float
    coupling: float
    bound_above_design: bool
    stats: dict
    timings: dict
    options: SynthesisOptions

    def to_dict(self) -> dict:
        return {
            "theorem": "Apkarian & Gahinet 1995 (IEEE TAC 40(5)) Thm 5.1: constant Lyapunov matrix, D-scalings, "
                       "controller scheduled by a copy of Delta; two-step (LMIs, then controller LMI)",
            "gamma_opt": self.gamma_opt,
            "gamma_design": self.gamma_design,
            "certified_bound": self.bound.to_dict(),
            "coupling": self.coupling,
            "bound_above_design": self.bound_above_design,
            "controller_order": self.controller.nx,
            "controller_blocks": [{"parameter": b.parameter, "size": b.size} for b in self.controller.blocks],
            "stats": {k: dict(v.__dict__) for k, v in self.stats.items()},
            "timings": dict(self.timings),
            "options": self.options.to_dict(),
        }


def _check_stabilisable(P: LFTSystem, n_meas: int, n_ctrl: int) -> None:
    """Necessary condition: every frozen model on a small grid is stabilisable and detectable (PBH)."""
    from ..analysis import parameter_grid

    grid = parameter_grid(P, points_per_parameter=3, max_points=27)
    for rho in grid:
        A, B, C, _ = P.frozen_matrices(rho)
        B2, C2 = B[:, -n_ctrl:], C[-n_meas:, :]
        n = A.shape[0]
        for lam in np.linalg.eigvals(A):
            if lam.real < -1e-9 * max(1.0, abs(lam)):
                continue
            tol = 1e-9 * max(1.0, np.linalg.norm(A, 2))
            if np.linalg.svd(np.hstack([A - lam * np.eye(n), B2]), compute_uv=False)[-1] <= tol:
                raise UnstabilisableError(
                    f"generalized plant is not stabilisable: at rho={np.round(rho, 6).tolist()} the mode "
                    f"{complex(lam):.6g} is not controllable from the control input"
                )
            if np.linalg.svd(np.vstack([A - lam * np.eye(n), C2]), compute_uv=False)[-1] <= tol:
                raise UnstabilisableError(
                    f"generalized plant is not detectable: at rho={np.round(rho, 6).tolist()} the mode "
                    f"{complex(lam):.6g} is not observable from the measurement"
                )


# ---------------------------------------------------------------------- public entry point
def synthesise_lpv(P: LFTSystem, *, n_meas: int, n_ctrl: int, options: SynthesisOptions | None = None) -> LPVSynthesisResult:
    """LPV controller for an LFT generalized plant, scheduled by a copy of the plant's Delta.

    Parameters
    ----------
    P : LFTSystem
        Generalized plant: inputs ``[w (q), d, u (n_ctrl)]``, outputs ``[v (q), z, y (n_meas)]``.
        Its blocks are merged per parameter (one repeated block each).
    n_meas, n_ctrl : int
        Number of measurements (last outputs) and controls (last inputs).
    options : SynthesisOptions, optional

    Returns
    -------
    LPVSynthesisResult
        With the controller, the closed loop on P and its certified, verified bound.

    Raises
    ------
    ModelValidationError
        Malformed sizes.
    UnstabilisableError
        A frozen generalized plant has a closed-right-half-plane mode that the control cannot
        reach or the measurement cannot see.
    InfeasibleError
        The step-one LMIs have no solution (e.g. a required ``gamma_max`` is unreachable).
    SolverError, VerificationError
        The solver failed, or the closed loop's bound could not be certified.
    """
    opts = options or SynthesisOptions()
    t_start = time.perf_counter()
    if not isinstance(P, LFTSystem):
        raise ModelValidationError(f"synthesis: expected an LFTSystem, got {type(P).__name__}")
    for name, v, lim in (("n_meas", n_meas, P.ny), ("n_ctrl", n_ctrl, P.nu)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v < lim:
            raise ModelValidationError(f"synthesis: {name} must be an integer in 1..{lim - 1}, got {v!r}")
    Pm = P.merged()
    nz = Pm.ny - n_meas
    nd = Pm.nu - n_ctrl
    D22 = Pm.Dyu[nz:, nd:].copy()
    P0 = Pm
    if np.any(D22):
        # design for y0 = y - D22 u (closed-loop matrices then affine in the controller), undo after
        Dyu = Pm.Dyu.copy()
        Dyu[nz:, nd:] = 0.0
        P0 = Pm.replace(Dyu=Dyu)
    _check_stabilisable(P0, n_meas, n_ctrl)
    timings = {}
    t0 = time.perf_counter()
    # The first solve only has to locate the scales of (R, S, L, J) for the balancing: Clarabel
    # alone (no SCS fallback), and an inaccurate end is accepted (measured on the benchmark's
    # mixed-sensitivity plants: the full fallback chain took 47-50 s to end 'inaccurate' anyway).
    rough = replace(opts, fallback=False) if opts.balance else opts
    R1, S1, L1, J1, gamma_raw, _, st0 = _step_one(_Parts(P0, n_meas, n_ctrl), rough, gamma_fixed=None, tau=None)
    timings["step1_raw"] = time.perf_counter() - t0
    Pb, parts, gamma_opt, st1 = P0, _Parts(P0, n_meas, n_ctrl), gamma_raw, st0
    if opts.balance:
        t0 = time.perf_counter()
        Pb, parts, (R1, S1, L1, J1), gamma_opt, st1 = _balanced_minimum(P0, (R1, S1, L1, J1), gamma_raw, st0,
                                                                        n_meas, n_ctrl, opts, rough)
        timings["step1_min_gamma"] = time.perf_counter() - t0
    scale = max([np.linalg.eigvalsh(M)[-1] for M in (R1, S1, L1, J1) if M.size] + [1.0])
    design = _Designer(P, Pb, parts, D22, n_meas, n_ctrl, opts, scale, timings)
    # Build the controller at backoff * gamma_opt; if the construction fails there (too close to
    # the optimum for the numerics), back off further. Every accepted SDP solve is 'optimal'.
    # Where target < backoff, the first try is nearer to the optimum (1 + (backoff - 1) / 4): it
    # usually certifies below target * gamma_opt and saves the design at backoff (measured on the
    # N = 10 benchmark's full-order K: 119 s at 1.05 -> bound 1.036 gamma_opt, 236 s for 1.05
    # then 1.0125 -> 1.0076 gamma_opt; 1.0125 first: one design).
    levels = ([1.0 + (opts.backoff - 1.0) / 4.0] if opts.target < opts.backoff else [])
    levels += [opts.backoff] + [b for b in (1.1, 1.25) if b > opts.backoff]
    result = None
    for level in levels:
        result = design.at(level, gamma_opt)
        if result is not None:
            break
    if result is None:
        raise SolverError("synthesis: no controller could be constructed and certified: " + "; ".join(design.failures))
    # Polish: nearer to the optimum of step one while the certified bound is above target * gamma_opt
    # (the bound often ends below the design level; each try must certify, the lowest bound is kept).
    level = result[3] / gamma_opt
    for _ in range(_POLISH_TRIES):
        if result[2].gamma <= opts.target * gamma_opt:
            break
        level = 1.0 + (level - 1.0) / 4.0
        better = design.at(level, gamma_opt)
        if better is not None and better[2].gamma < result[2].gamma:
            result = better
    K, CL, bound, gamma_b, coupling, st2, st3 = result
    timings["backoff"] = gamma_b / gamma_opt
    timings["total"] = time.perf_counter() - t_start
    above = design_level_exceeded(bound.gamma, gamma_b)
    return LPVSynthesisResult(controller=K, closed_loop=CL, bound=bound, gamma_opt=gamma_opt, gamma_design=gamma_b,
                           coupling=coupling, bound_above_design=above,
                                stats={"step1_raw": st0, "step1_min_gamma": st1, "step1_backoff": st2, "step2_controller": st3},
                           timings=timings, options=opts)
