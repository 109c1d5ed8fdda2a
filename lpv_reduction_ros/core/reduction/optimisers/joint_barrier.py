"""The joint barrier method (``method="barrier"``): Newton steps in ``(Theta, X, D, G, gamma)``.

The bilinear matrix inequality is kept strictly feasible by a log-det barrier,
``gamma/gamma0 - mu (log det(-F) + log det X + sum log det D_j + caps)``, minimised by damped exact
Newton steps (closed-form Hessian including the bilinear curvature, :mod:`.joint_barrier_terms`)
with a backtracking line search that rejects any infeasible point, for ``mu`` driven to zero. The
maps are expressed in coordinates where the starting certificate is ``X = I, D = I`` (which leaves
Theta, hence the structure, untouched). The final point is itself a certificate; it is verified
in numpy. Cost per step: a Hessian over all variables, ``X``'s ``nx (nx + 1) / 2`` entries
included, so the method is for small closed loops (docs/reduction.md).
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.linalg as sla
from threadpoolctl import threadpool_limits

from ...analysis import BoundCertificate, L2Bound, verify_certificate
from ...errors import VerificationError
from ...lft import LFTSystem
from ...linalg import psd_sqrt
from .base import EngineOptions, IterationRecord, Optimiser, OptimiserOutcome
from .joint_barrier_terms import Packer, barrier_value, chol_inv, chol_logdet, lbfgs, newton_stage

__all__ = ["JointBarrierOptimiser", "MULTIPLIER_CAP", "FIRST_STAGE_FACTOR", "BARRIER_MU0", "BARRIER_MU_FACTOR",
           "BARRIER_STAGES"]

# Barrier method defaults (measured on the N = 10 benchmark: bench/bench_barrier_settings.py):
MULTIPLIER_CAP = 100.0      # tr X < 100 nx, tr D_j < 100 r_j in the start's coordinates (X = I, D = I)
FIRST_STAGE_FACTOR = 5      # Newton budget of the first barrier stage, in per-stage budgets
BARRIER_MU0 = 1e-3          # barrier weight of the first stage (gamma is scaled by the start's gamma)
BARRIER_MU_FACTOR = 0.25    # decrease of mu per stage
BARRIER_STAGES = 10         # at most this many stages (mu down to about 4e-9)


class JointBarrierOptimiser(Optimiser):
    """``method="barrier"``: the joint barrier in ``(Theta, X, D, G, gamma)`` (module docstring)."""

    name = "barrier"

    def run(self, engine, theta0, b0: L2Bound, *, options: EngineOptions, progress, t0) -> OptimiserOutcome:
        # The barrier loop factorises small matrices thousands of times: multi-threaded BLAS
        # only adds synchronisation cost there (10x slower on a loaded 2-core machine).
        with threadpool_limits(limits=1, user_api="blas"):
            theta, cert_gamma, history, n_eval, notes, converged = self._path(
                engine, theta0, b0, tol=options.tol, maxit=options.maxit, steps=options.steps, progress=progress, t0=t0,
                multiplier_cap=options.multiplier_cap, first_stage_factor=options.first_stage_factor)
        # n_sdp counts the start's certification, as the method always reported it
        return OptimiserOutcome(theta=theta, certified=cert_gamma, history=tuple(history), n_evaluations=n_eval, n_sdp=1,
                                converged=converged, notes=tuple(notes))

    def start(self, engine, theta0, b0: L2Bound, *, multiplier_cap):
        """Preconditioned coordinates, the packer and a strictly feasible start ``z``.

        Sets the map's preconditioner so that ``b0``'s certificate is ``X = I, D = I``; returns
        ``(packer, z, trials)`` with ``trials`` the barrier evaluations spent on the start.
        """
        m = engine.map
        cert = b0.certificate
        m.set_preconditioner(np.linalg.inv(psd_sqrt(cert.X)), [psd_sqrt(d) for d in cert.D])
        X, D, G = m.to_preconditioned(cert.X, list(cert.D), list(cert.G))
        packer = Packer(engine.structure, m.nx, [b.size for b in m.blocks])
        # Without an upper bound the barrier problem at fixed mu need not have a minimiser: along
        # recession directions of the multipliers (closed-loop states or channels that hardly
        # reach the performance output) log det(-F) + log det X grows with X and D at no cost in
        # gamma. bench/bench_barrier_unbounded.py: without caps X and D grew to 302 / 265 while
        # gamma rose and Newton stalled; with them the stage converged. In these coordinates the
        # start is X = I, D = I, so the caps leave a factor of 100 of room.
        packer.set_caps(multiplier_cap)
        # start slightly inside: raise gamma until -F is comfortably positive definite
        z = packer.pack(theta0, X, D, G, b0.gamma * 1.02)
        for trials in range(1, 61):
            if np.isfinite(barrier_value(m, packer, z, 1e-3, b0.gamma)):
                return packer, z, trials
            z[-1] *= 1.1
        raise VerificationError("barrier start: the initial certificate is not strictly feasible")

    def _path(self, engine, theta0, b0: L2Bound, *, tol, maxit, steps, progress, t0, multiplier_cap, first_stage_factor):
        m = engine.map
        packer, z, trials = self.start(engine, theta0, b0, multiplier_cap=multiplier_cap)
        sizes = [b.size for b in m.blocks]
        gamma_scale = b0.gamma
        n_eval = [trials]
        mu_box = [0.0]

        def fg(z):
            n_eval[0] += 1
            theta, Xv, Dv, Gv, gam = packer.unpack(z)
            Dm = sla.block_diag(*Dv) if Dv else np.zeros((0, 0))
            Gm = sla.block_diag(*Gv) if Gv else np.zeros((0, 0))
            F = m.lmi(theta, Xv, Dm, Gm, gam)
            Lf, ldf = chol_logdet(-F)
            if Lf is None:
                return math.inf, None
            Lx, ldx = chol_logdet(Xv)
            if Lx is None:
                return math.inf, None
            ldd = 0.0
            Ldl = []
            for d in Dv:
                Ld, logdet_d = chol_logdet(d)
                if Ld is None:
                    return math.inf, None
                ldd += logdet_d
                Ldl.append(Ld)
            mu = mu_box[0]
            ldc, caps = packer.cap_terms(Xv, Dv)
            if not np.isfinite(ldc):
                return math.inf, None
            f = gam / gamma_scale - mu * (ldf + ldx + ldd + ldc)
            W = chol_inv(Lf)
            gth, gX, gD, gG, gg = m.gradients(W, theta, Xv, Dm, Gm)
            # d(-logdet(-F)) = tr(W dF); d(-logdet X) = -tr(X^-1 dX)
            gX = mu * gX - mu * chol_inv(Lx)
            Dinv = sla.block_diag(*[chol_inv(L) for L in Ldl]) if Ldl else np.zeros((0, 0))
            gD = mu * gD - mu * Dinv
            grad = packer.pack_gradient(mu * gth, gX, gD, mu * gG, mu * gg + 1.0 / gamma_scale)
            for idx, inv_slack in caps:
                grad[idx] += mu * inv_slack
            return f, grad

        history: list[IterationRecord] = []
        notes: list[str] = []
        converged = False
        mus = [BARRIER_MU0 * (BARRIER_MU_FACTOR ** k) for k in range(BARRIER_STAGES)]
        last_gamma = z[-1]
        def fval(zz):
            """Barrier value only (line-search trials need no gradient)."""
            n_eval[0] += 1
            return barrier_value(m, packer, zz, mu_box[0], gamma_scale)

        # "newton-cg" is the Riccati method's; the joint barrier takes exact Newton steps then
        use_newton = steps in ("newton", "newton-cg") or (steps == "auto" and packer.offsets[-1] <= 2000)
        stage_budget = min(maxit, 60)
        for stage, mu in enumerate(mus):
            mu_box[0] = mu
            if use_newton:
                # The first stage, at the largest mu, decides which basin the path ends in: given
                # five times the budget, three modal starts that used to end at 0.0048-0.0146 all
                # reach 0.0045 (bench/bench_barrier_settings.py, docs/reduction.md).
                budget = first_stage_factor * stage_budget if stage == 0 else stage_budget
                z, info = newton_stage(m, packer, z, mu, gamma_scale, maxit=budget, fval=fval)
                n_eval[0] += info["evaluations"]
            else:
                z, info = lbfgs(fg, z, maxit=maxit, ftol=1e-10, on_iter=None)
            gam_now = float(z[-1])
            rec = IterationRecord(stage=stage, iteration=info["iterations"], gamma=gam_now, step=info["last_step"], mu=mu,
                                  evaluations=n_eval[0], elapsed=time.perf_counter() - t0)
            history.append(rec)
            if progress is not None:
                progress(rec)
            if stage >= 3 and abs(last_gamma - gam_now) <= tol * gam_now:
                converged = True
                break
            last_gamma = gam_now
        theta, Xv, Dv, Gv, gam = packer.unpack(z)
        # The final barrier point is a strictly feasible certificate. Verify it in the
        # preconditioned coordinates, where the LMI is well scaled (congruence preserves
        # definiteness; in raw coordinates eigenvalues below ~1e-16 ||F|| are not resolvable).
        names = tuple(b.parameter for b in m.blocks)
        Mt = m.closed_loop_matrix(theta)
        nx, qq = m.nx, m.q
        cl_pre = LFTSystem(A=Mt[:nx, :nx], Bw=Mt[:nx, nx:nx + qq], Bu=Mt[:nx, nx + qq:], Cv=Mt[nx:nx + qq, :nx],
                           Dvw=Mt[nx:nx + qq, nx:nx + qq], Dvu=Mt[nx:nx + qq, nx + qq:], Cy=Mt[nx + qq:, :nx],
                           Dyw=Mt[nx + qq:, nx:nx + qq], Dyu=Mt[nx + qq:, nx + qq:], parameters=m.parameters, blocks=m.blocks)
        cert_gamma = None
        try:
            gv, lam = verify_certificate(cl_pre, BoundCertificate(X=Xv, D=tuple(Dv), G=tuple(Gv), block_parameters=names),
                                         gamma_hint=gam)
            Xo, Do, Go = m.to_original(Xv, Dv, Gv)
            cert_gamma = L2Bound(gamma=gv, certificate=BoundCertificate(X=Xo, D=tuple(Do), G=tuple(Go), block_parameters=names),
                                 max_eigenvalue=lam, margin=b0.margin,
                                 solver=b0.solver.__class__(solver="barrier", status="verified", iterations=n_eval[0],
                                                            solve_time=0.0, setup_time=0.0, objective=gam), wall_time=0.0)
        except VerificationError as exc:
            notes.append(f"barrier certificate did not verify: {exc}")
        m.set_preconditioner(np.eye(m.nx), [np.eye(r) for r in sizes])
        return theta, cert_gamma, history, n_eval[0], notes, converged
