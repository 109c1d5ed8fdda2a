"""The Riccati barrier method (``method="riccati"``): Newton steps in ``(Theta, D, G, gamma)``, ``X`` eliminated.

For fixed ``(Theta, D, G, gamma)`` the bound LMI of the closed loop is a KYP inequality in the
Lyapunov matrix ``X``, decided by a Hamiltonian (:mod:`...kyp`). The method follows the path of
``gamma/gamma0 + mu * phi`` with the Riccati-gap barrier ``phi`` of :mod:`...kyp.barrier` for a
decreasing ``mu``, as the joint barrier method does, but over the controller's free entries and
the multipliers only: no variable, Hessian or linear system of the size of ``X``'s
``nx (nx + 1) / 2`` entries. Steps: exact Newton (``p`` Lyapunov solves and a ``p x p`` Gram matrix)
for small problems, truncated Newton with exact Hessian-vector products (``O(n^3)`` each) for
large ones. The Hessian is indefinite (``phi`` is not convex in ``Theta``); it is shifted to
positive definiteness, and truncated conjugate gradients stop at negative curvature. The maps are
expressed in coordinates where the start's certificate is ``X = I, D = I``; the structure of K is
untouched. The end point is a certificate: ``X`` from the Riccati equation at the smallest feasible
gamma, verified in numpy (:func:`...analysis.riccati.riccati_certificate`).
"""

from __future__ import annotations

import time

import numpy as np
from threadpoolctl import threadpool_limits

from ...analysis import BoundCertificate, L2Bound, SolverStats
from ...analysis.riccati import riccati_certificate
from ...errors import VerificationError
from ...kyp import GapBarrier, LMIFamily
from ...kyp.path import PathSettings, follow_path
from ...lft import LFTSystem
from ...linalg import psd_sqrt
from .base import STAGE_GAIN_TOL, EngineOptions, IterationRecord, Optimiser, OptimiserOutcome, resolve_schedule
from .joint_barrier import BARRIER_MU0, BARRIER_MU_FACTOR, BARRIER_STAGES

__all__ = ["RiccatiOptimiser", "NEWTON_MAX_VARIABLES", "DECREMENT_TOL", "CENTRING", "STAGE_GAIN_TOL"]

#: ``steps="auto"`` takes exact Newton steps up to this many variables, truncated Newton above.
NEWTON_MAX_VARIABLES = 600
#: A stage ends when the Newton decrement of ``gamma/gamma0 + mu phi`` is below this (an error of
#: that order in the stage's relative gamma); 1e-9 took 20 % more iterations for the same bounds.
DECREMENT_TOL = 1e-7
#: ``schedule="adaptive"``: a stage also ends once the decrement is below this times ``mu``
#: (PathSettings.centring). On the N = 10 chain (order 4, affine) the fixed schedule's stages ran
#: into their budgets (300, then 60 Newton steps; 560 in all) while gamma had settled after about
#: 80, then 10-20 steps, at decrements of 0.1-1 times mu; the remaining steps only re-centred the
#: multipliers. Measured while choosing (/tmp harness, not kept; the bench has the result): 0.5
#: took 183 steps, 0.1 took 303, both to the same certified bound (0.0033624 before the final
#: analysis); 0.5 with mu decreasing by 10 per stage took 201.
CENTRING = 0.5
#: solvers of a start bound that count as an SDP solve (a numpy check of a carried certificate does not)
SDP_SOLVERS = ("clarabel", "scs")


def _closed_loop_system(m, theta) -> LFTSystem:
    """The closed loop in the map's current (preconditioned) coordinates, merged blocks."""
    Mt = m.closed_loop_matrix(theta)
    nx, q = m.nx, m.q
    return LFTSystem(A=Mt[:nx, :nx], Bw=Mt[:nx, nx:nx + q], Bu=Mt[:nx, nx + q:], Cv=Mt[nx:nx + q, :nx],
                     Dvw=Mt[nx:nx + q, nx:nx + q], Dvu=Mt[nx:nx + q, nx + q:], Cy=Mt[nx + q:, :nx],
                     Dyw=Mt[nx + q:, nx:nx + q], Dyu=Mt[nx + q:, nx + q:], parameters=m.parameters, blocks=m.blocks)


class RiccatiOptimiser(Optimiser):
    """``method="riccati"`` (module docstring)."""

    name = "riccati"
    # the final closed loop is analysed again (auto: the SDP where it is small): on error systems
    # of small gain the Riccati route's own path can end well above the optimum (docs/analysis.md,
    # "Limits"), and the lower of the two verified values is reported
    final_analysis = True

    def run(self, engine, theta0, b0: L2Bound, *, options: EngineOptions, progress, t0) -> OptimiserOutcome:
        # many small factorisations: threads only add synchronisation (see analysis.riccati)
        with threadpool_limits(limits=1, user_api="blas"):
            return self._run(engine, theta0, b0, options=options, progress=progress, t0=t0)

    def _run(self, engine, theta0, b0: L2Bound, *, options: EngineOptions, progress, t0) -> OptimiserOutcome:
        m = engine.map
        cert = b0.certificate
        m.set_preconditioner(np.linalg.inv(psd_sqrt(cert.X)), [psd_sqrt(d) for d in cert.D])
        notes: list[str] = []
        try:
            X, D, G = m.to_preconditioned(cert.X, list(cert.D), list(cert.G))
            fam = LMIFamily.for_closed_loop(m, engine.structure)
            barrier = GapBarrier(fam, objective=fam.i_gamma, scale=b0.gamma, penalty=options.penalty)
            y = fam.pack(theta0, D, G, b0.gamma * 1.02)
            trials = 1
            while not np.isfinite(barrier.value(y, BARRIER_MU0)):
                trials += 1
                if trials > 60:
                    raise VerificationError("riccati method: the initial certificate is not strictly feasible")
                y[fam.i_gamma] *= 1.1
            steps = options.steps
            if steps in ("auto", "lbfgs"):
                steps = "newton" if fam.p <= NEWTON_MAX_VARIABLES else "newton-cg"
            adaptive = resolve_schedule(options.schedule, steps=steps, n_blocks=len(m.blocks)) == "adaptive"
            settings = PathSettings(mu0=BARRIER_MU0, mu_factor=BARRIER_MU_FACTOR, max_stages=BARRIER_STAGES,
                                    stage_iterations=options.stage_budget, first_stage_factor=options.first_stage_factor,
                                    tol=options.tol, decrement_tol=DECREMENT_TOL, steps=steps,
                                    centring=CENTRING if adaptive else None,
                                    certified_tol=max(options.tol, options.stage_gain_tol) if adaptive else None, predict_gain=adaptive)
            history: list[IterationRecord] = []
            # adaptive schedule: every stage's end point is certified, the best one is kept
            best: dict = {}

            def certify(_barrier, y_stage) -> float:
                th = fam.theta(y_stage)
                try:
                    found = riccati_certificate(_closed_loop_system(m, th), fam, y_stage, margin=b0.margin)
                except VerificationError:
                    return float("inf")
                if not best or found[0] < best["found"][0]:
                    best.update(found=found, y=np.array(y_stage, dtype=float))
                return found[0]

            def on_stage(rec) -> None:
                it = IterationRecord(stage=rec.stage, iteration=rec.iterations, gamma=rec.objective, step=0.0, mu=rec.mu,
                                     evaluations=rec.evaluations + trials, elapsed=time.perf_counter() - t0,
                                     certified=rec.certified)
                history.append(it)
                if progress is not None:
                    progress(it)

            res = follow_path(barrier, y, settings=settings, convex=False, progress=on_stage,
                              certify=certify if adaptive else None)
            notes.extend(res.notes)
            y_end = best["y"] if best else res.y
            theta = fam.theta(y_end)
            certified = None
            try:
                if best:
                    gamma, lam, cert_w = best["found"]
                else:
                    gamma, lam, cert_w = riccati_certificate(_closed_loop_system(m, theta), fam, y_end, margin=b0.margin)
                Xo, Do, Go = m.to_original(cert_w.X, list(cert_w.D), list(cert_w.G))
                stats = SolverStats(solver="riccati", status="verified", iterations=res.newton_iterations,
                                    solve_time=time.perf_counter() - t0, setup_time=0.0, objective=float(y_end[fam.i_gamma]))
                certified = L2Bound(gamma=gamma, certificate=BoundCertificate(X=Xo, D=tuple(Do), G=tuple(Go),
                                                                              block_parameters=cert_w.block_parameters),
                                    max_eigenvalue=lam, margin=b0.margin, solver=stats, wall_time=0.0)
            except VerificationError as exc:
                notes.append(f"riccati certificate did not verify: {exc}")
        finally:
            m.set_preconditioner(np.eye(m.nx), [np.eye(b.size) for b in m.blocks])
        return OptimiserOutcome(theta=theta, certified=certified, history=tuple(history),
                                n_evaluations=res.evaluations + trials, n_sdp=int(b0.solver.solver in SDP_SOLVERS),
                                converged=res.converged, notes=tuple(notes))
