"""Robust parts of the LPV synthesis (:mod:`.lpv_synthesis`): the balanced minimum of step one with
re-balancing, the construction and certification at one level, the check of the design level.

See docs/synthesis.md ("Numerical robustness").
"""

from __future__ import annotations

import time
import warnings
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla

from ..analysis import L2Bound, certified_l2_bound
from ..errors import InfeasibleError, SolverError, UnstableSystemError, VerificationError
from ..lft import Block, LFTSystem
from ..interconnections import lower_lft
from .synthesis_steps import _Parts, _step_one, _step_two, _step_two_riccati, balanced_plant, balancing, completion

if TYPE_CHECKING:
    from .lpv_synthesis import SynthesisOptions

__all__ = ["SynthesisWarning", "design_level_exceeded", "remove_feedthrough"]


def remove_feedthrough(K0: LFTSystem, D22: np.ndarray) -> LFTSystem:
    """Controller for a plant whose measurement has feedthrough ``y = y0 + D22 u``.

    ``K0`` was designed for ``y0`` (``D22 = 0``); ``u = K0 (y - D22 u)`` gives
    ``u = (I + DK D22)^{-1} (...)``. Parameters and blocks are kept.
    """
    D22 = np.atleast_2d(np.asarray(D22, float))
    if not np.any(D22):
        return K0
    M = np.eye(K0.ny) + K0.Dyu @ D22
    if np.linalg.cond(M) > 1e12:
        raise SolverError("controller: I + D_K D_22 is singular; the loop with the plant's feedthrough is ill posed")
    Mi = np.linalg.inv(M)
    # u = Mi (Cu x + Duw w + Due y)
    Cu, Duw, Due = Mi @ K0.Cy, Mi @ K0.Dyw, Mi @ K0.Dyu
    # y0 = y - D22 u
    Cy0, Dy0w, Dy0y = -D22 @ Cu, -D22 @ Duw, np.eye(K0.nu) - D22 @ Due
    return LFTSystem(A=K0.A + K0.Bu @ Cy0, Bw=K0.Bw + K0.Bu @ Dy0w, Bu=K0.Bu @ Dy0y,
                     Cv=K0.Cv + K0.Dvu @ Cy0, Dvw=K0.Dvw + K0.Dvu @ Dy0w, Dvu=K0.Dvu @ Dy0y,
                     Cy=Cu, Dyw=Duw, Dyu=Due, parameters=K0.parameters, blocks=K0.blocks)



_REBALANCE_PASSES = 3  # balanced minimum-gamma solves at most (the first one always)
_POLISH_TRIES = 2       # designs nearer to the optimum while the bound is above target * gamma_opt


class SynthesisWarning(UserWarning):
    """A synthesis result that holds but deserves attention (e.g. its bound is above its design level)."""


def design_level_exceeded(bound: float, gamma_design: float) -> bool:
    """Whether a certified bound is above the level its controller was designed for, with a warning if so.

    With exact arithmetic it cannot be (the D/G certificate of the closed loop includes the
    design's D-scaling and Lyapunov matrix); numerically it can, by the verification margin or an
    inaccurate construction. The result says so (``bound_above_design``) instead of hiding it.
    """
    above = bool(bound > gamma_design * (1.0 + 1e-9))
    if above:
        warnings.warn(f"synthesis: the certified bound {bound:.6g} of the closed loop is above the level "
                      f"{gamma_design:.6g} the controller was designed for (numerical; see bound_above_design)",
                      SynthesisWarning, stacklevel=3)
    return above


def _bound_active(mats, bound: float) -> bool:
    """Whether a solution of step one presses against ``lyapunov_bound`` (an eigenvalue above half of it)."""
    return any(M.size and np.linalg.eigvalsh(M)[-1] >= 0.5 * bound for M in mats)


def _rescaled_certificate(CL: LFTSystem, opts: SynthesisOptions) -> L2Bound:
    """``certified_l2_bound`` of the closed loop; where the first solver fails, again in balanced coordinates.

    The closed loop of a controller built near the optimum can be stiff (slow weight poles, fast
    controller poles); in the coordinates it comes in its SDP may end inaccurate after every
    rescaling pass and solver (measured: a mixed-sensitivity loop with a weight pole at -1e-3
    failed after 22 s, and certified in 0.1 s once balanced). So the first solver is tried as
    given, then the frozen closed loop at the centre of the box is balanced (Gramians of
    ``(A, [Bw Bu], [Cv; Cy])``) and certified there with the whole chain; the bound does not depend
    on the state coordinates and the certificate is mapped back (``X = T^-T X~ T^-1``), so it
    certifies ``CL`` as given. Last, the whole chain as given.
    """
    errors = []
    try:
        return certified_l2_bound(CL, solver=opts.solvers.first_solver, fallback=False)
    except (InfeasibleError, SolverError, VerificationError) as exc:
        errors.append(f"as given ({opts.solvers.first_solver}): {exc}")
    try:
        T = _gramian_balancing(CL)
        b = certified_l2_bound(CL.change_coordinates(T, np.eye(CL.nw)), solver=opts.solvers.first_solver,
                               fallback=opts.fallback)
    except (np.linalg.LinAlgError, ValueError, ArithmeticError, InfeasibleError, SolverError, VerificationError) as exc:
        errors.append(f"in balanced coordinates: {exc}")
    else:
        Ti = np.linalg.inv(T)
        cert = b.certificate
        X = Ti.T @ cert.X @ Ti
        # the certificate is of the merged closed loop, whose state coordinates are CL's
        cert = type(cert)(X=0.5 * (X + X.T), D=cert.D, G=cert.G, block_parameters=cert.block_parameters)
        return replace(b, certificate=cert)
    if not opts.fallback:
        raise VerificationError("; ".join(errors))
    try:
        return certified_l2_bound(CL, solver=opts.solvers.first_solver, fallback=True)
    except (InfeasibleError, SolverError, VerificationError) as exc:
        raise VerificationError("; ".join(errors + [f"as given: {exc}"])) from exc


def _gramian_balancing(sys: LFTSystem) -> np.ndarray:
    """``T`` (``x = T x~``) balancing the Gramians of the system at delta = 0 with all its inputs and outputs."""
    A = sys.A
    B = np.hstack([sys.Bw, sys.Bu])
    C = np.vstack([sys.Cv, sys.Cy])
    Wc = sla.solve_continuous_lyapunov(A, -B @ B.T)
    Wo = sla.solve_continuous_lyapunov(A.T, -C.T @ C)
    _, Ti = balancing(Wc, Wo)
    if not np.all(np.isfinite(Ti)) or np.linalg.cond(Ti) > 1e14:
        raise ValueError("closed loop: no usable balancing transformation")
    return Ti


def _balanced_minimum(P0, sol0, gamma_raw, st0, n_meas, n_ctrl, opts, rough):
    """Minimum gamma of step one in balanced coordinates: ``(Pb, parts, (R, S, L, J), gamma_opt, stats)``.

    Everything after the first (rough) solve runs on the equivalent plant in coordinates balanced
    by it (module docstring); a controller designed there is a controller of P0 as well. The
    balanced minimum is solved again in coordinates balanced by the previous solution (at most
    ``_REBALANCE_PASSES`` solves) while it ends inaccurate, or while it presses against
    ``lyapunov_bound`` (then the bound, not the data, limits it: slow or stiff weights; balancing
    again rescales the bound to the problem) and improves. Passes before the last use the first
    solver only; the minimum kept is the lowest that ended ``optimal``, else the last estimate.
    Measured on a stiff plant (weight poles -0.04 and -40000): the first balanced solve ended
    inaccurate at 14.8 after 43 s of fallbacks, the next one optimal at 0.5744 in 0.5 s.
    """
    cur = (P0, _Parts(P0, n_meas, n_ctrl), sol0, gamma_raw, st0)
    best = None
    for k in range(_REBALANCE_PASSES):
        Pn = balanced_plant(cur[0], *cur[2])
        pn = _Parts(Pn, n_meas, n_ctrl)
        last = k == _REBALANCE_PASSES - 1
        try:
            R, S, L, J, g, _, st = _step_one(pn, opts if last and best is None else rough, gamma_fixed=None, tau=None)
        except (SolverError, InfeasibleError):
            if k == 0:
                cur = (Pn, pn, cur[2], cur[3], cur[4])  # the rough solve found a level; the balanced one only sharpens it
            break
        cur = (Pn, pn, (R, S, L, J), g, st)
        if st.status != "optimal":
            continue
        if best is not None and not g < best[3] * (1.0 - 1e-6):
            break
        best = cur
        if not _bound_active((R, S, L, J), opts.lyapunov_bound):
            break
    return best if best is not None else cur


class _Designer:
    """Step one at a fixed level (coupling), step two and the certification, for one level."""

    def __init__(self, P, Pb, parts, D22, n_meas, n_ctrl, opts, scale, timings) -> None:
        self.P, self.Pb, self.parts, self.D22 = P, Pb, parts, D22
        self.n_meas, self.n_ctrl, self.opts, self.scale, self.timings = n_meas, n_ctrl, opts, scale, timings
        self.methods = [opts.method] + ([m for m in ("riccati", "lmi") if m != opts.method] if opts.fallback else [])
        self.failures: list[str] = []

    def assemble(self, Om: np.ndarray) -> LFTSystem:
        n, q = self.parts.n, self.parts.q
        AK, BKw, BKy = Om[:n, :n], Om[:n, n:n + q], Om[:n, n + q:]
        CKv, DKvw, DKvy = Om[n:n + q, :n], Om[n:n + q, n:n + q], Om[n:n + q, n + q:]
        CKu, DKuw, DKuy = Om[n + q:, :n], Om[n + q:, n:n + q], Om[n + q:, n + q:]
        K0 = LFTSystem(A=AK, Bw=BKw, Bu=BKy, Cv=CKv, Dvw=DKvw, Dvu=DKvy, Cy=CKu, Dyw=DKuw, Dyu=DKuy,
                       parameters=self.Pb.parameters, blocks=tuple(Block(b.parameter, b.size) for b in self.Pb.blocks))
        return remove_feedthrough(K0, self.D22)

    def at(self, backoff: float, gamma_opt: float):
        """``(K, CL, bound, gamma_b, coupling, st2, st3)`` at ``backoff * gamma_opt``, or None (failure recorded)."""
        parts, opts, timings = self.parts, self.opts, self.timings
        gamma_b = backoff * gamma_opt
        try:
            t0 = time.perf_counter()
            R, S, L, J, _, coupling, st2 = _step_one(parts, opts, gamma_fixed=gamma_b, tau=100.0 * self.scale)
            timings["step1_backoff"] = time.perf_counter() - t0
        except (SolverError, InfeasibleError) as exc:
            self.failures.append(f"backoff {backoff:g}: {exc}")
            return None
        Lcl = completion(J, L) if parts.q else np.zeros((0, 0))
        for method in self.methods:
            t0 = time.perf_counter()
            try:
                if method == "riccati":
                    Om, st3, _ = _step_two_riccati(parts, Lcl, gamma_b)
                else:
                    Om, st3, _ = _step_two(parts, completion(R, S), Lcl, gamma_b, opts)
                timings["step2_controller"] = time.perf_counter() - t0
                K = self.assemble(Om)
                CL = lower_lft(self.P, K, n_meas=self.n_meas, n_ctrl=self.n_ctrl)
                t0 = time.perf_counter()
                try:
                    bound = _rescaled_certificate(CL, opts)
                except (InfeasibleError, SolverError, VerificationError, UnstableSystemError) as exc:
                    raise VerificationError(f"the closed loop of the constructed controller could not be certified: {exc}") from exc
                timings["verification"] = time.perf_counter() - t0
            except (SolverError, VerificationError) as exc:
                self.failures.append(f"backoff {backoff:g}, {method}: {exc}")
                continue
            return K, CL, bound, gamma_b, coupling, st2, st3
        return None


