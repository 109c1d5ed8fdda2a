"""The hybrid gradient-LMI method (``method="hybrid"``) of Abbas, Chughtai and Werner (2008).

``gamma(K)`` is the optimal value of the bound SDP for fixed K; its gradient with respect to the free
entries of K follows from the SDP's dual matrix ``Z`` (envelope theorem, ``d gamma = <Z, dF/dTheta>``,
normalised by ``tr(Z E) = 1``); a backtracking line search accepts only verified decreases (a new
SDP per trial). Kept for comparison with the paper's reference (docs/reduction.md).
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.linalg as sla

from ...analysis import L2Bound
from ...errors import LPVError, SolverError
from ...linalg import psd_sqrt
from ...solvers import HYBRID_SOLVERS, solve_sdp
from .base import EngineOptions, IterationRecord, Optimiser, OptimiserOutcome

__all__ = ["HybridOptimiser"]


class HybridOptimiser(Optimiser):
    """``method="hybrid"`` (module docstring)."""

    name = "hybrid"

    def run(self, engine, theta0, b0: L2Bound, *, options: EngineOptions, progress, t0) -> OptimiserOutcome:
        theta, _, history, n_eval, notes, converged = self._path(engine, theta0, b0, tol=options.tol, maxit=options.maxit,
                                                                 progress=progress, t0=t0)
        return OptimiserOutcome(theta=theta, certified=None, history=tuple(history), n_evaluations=n_eval, n_sdp=n_eval,
                                converged=converged, notes=tuple(notes))

    @staticmethod
    def sdp_with_dual(engine, theta):
        """Bound SDP for fixed theta in the current coordinates, returning gamma, multipliers, dual Z."""
        import cvxpy as cp

        m = engine.map
        M = m.closed_loop_matrix(theta)
        nx, q, nd, nz = m.nx, m.q, m.nd, m.nz
        n = nx + q + nd
        sizes = [b.size for b in m.blocks]
        X = cp.Variable((nx, nx), symmetric=True)
        Ds = [cp.Variable((r, r), symmetric=True) for r in sizes]
        Gs = [cp.Variable((r, r)) for r in sizes]
        gam = cp.Variable()
        Mx, Mv, Mz = M[:nx], M[nx:nx + q], M[nx + q:]
        Pi = np.hstack([np.eye(n), np.zeros((n, nz))])
        Ex = np.zeros((nx, n + nz)); Ex[:, :nx] = np.eye(nx)
        Ew = np.zeros((q, n + nz)); Ew[:, nx:nx + q] = np.eye(q)
        Ey = np.zeros((nz, n + nz)); Ey[:, n:] = np.eye(nz)
        Ee = np.zeros((n + nz, n + nz)); idx = np.arange(nx + q, n + nz); Ee[idx, idx] = 1.0
        MxP, MvP, MzP = Mx @ Pi, Mv @ Pi, Mz @ Pi
        F = Ex.T @ X @ MxP
        F = F + F.T + Ey.T @ MzP + MzP.T @ Ey - gam * Ee
        if q:
            Dm = cp.bmat([[Ds[i] if i == j else np.zeros((sizes[i], sizes[j])) for j in range(len(sizes))] for i in range(len(sizes))])
            Gm = cp.bmat([[Gs[i] if i == j else np.zeros((sizes[i], sizes[j])) for j in range(len(sizes))] for i in range(len(sizes))])
            GV = Ew.T @ Gm @ MvP
            F = F + MvP.T @ Dm @ MvP - Ew.T @ Dm @ Ew + GV + GV.T
        F = 0.5 * (F + F.T)
        cons = [F << -1e-9 * np.eye(n + nz), X >> 1e-9 * np.eye(nx)] + [d >> 1e-9 * np.eye(d.shape[0]) for d in Ds]
        cons += [g + g.T == 0 for g in Gs]
        prob = cp.Problem(cp.Minimize(gam), cons)
        solve_sdp(prob, HYBRID_SOLVERS, what="hybrid: bound SDP")
        if X.value is None:
            raise SolverError(f"hybrid: bound SDP status {prob.status!r} without a solution")
        Z = np.array(cons[0].dual_value)
        G_values = [np.array(0.5 * (g.value - g.value.T)) for g in Gs]
        return float(gam.value), np.array(X.value), [np.array(d.value) for d in Ds], G_values, Z

    def _path(self, engine, theta0, b0: L2Bound, *, tol, maxit, progress, t0):
        m = engine.map
        cert = b0.certificate
        T = np.linalg.inv(psd_sqrt(cert.X))
        S = [psd_sqrt(d) for d in cert.D]
        m.set_preconditioner(T, S)
        sizes = [b.size for b in m.blocks]
        theta = theta0.copy()
        n_eval = 0
        history: list[IterationRecord] = []
        notes: list[str] = []
        gamma, X, D, G, Z = self.sdp_with_dual(engine, theta)
        n_eval += 1
        step = None
        converged = False
        for it in range(maxit):
            Dm = sla.block_diag(*D) if D else np.zeros((0, 0))
            Gm = sla.block_diag(*G) if G else np.zeros((0, 0))
            gth = m.gradients(Z, theta, X, Dm, Gm)[0]
            # normalise by tr(Z E) = 1 (stationarity in gamma) in case the solver's dual is scaled
            scale = -m.gradients(Z, theta, X, Dm, Gm)[4]
            g = engine.structure.free_values(gth) / max(scale, 1e-300)
            gn = float(np.linalg.norm(g))
            if gn == 0.0:
                converged = True
                break
            if step is None:
                # first trial: the step whose first-order prediction is a 10 % decrease
                step = 0.1 * gamma / gn
            accepted = False
            for _ in range(10):
                trial = engine.structure.theta(engine.structure.free_values(theta) - step * g / gn)
                try:
                    g_t, X_t, D_t, G_t, Z_t = self.sdp_with_dual(engine, trial)
                except LPVError:
                    g_t = math.inf
                n_eval += 1
                if g_t < gamma * (1.0 - 1e-6):
                    accepted = True
                    break
                step *= 0.5
            if not accepted:
                converged = True
                break
            rel = (gamma - g_t) / gamma
            theta, gamma, X, D, G, Z = trial, g_t, X_t, D_t, G_t, Z_t
            step *= 1.5
            rec = IterationRecord(stage=0, iteration=it, gamma=gamma, step=step, mu=0.0, evaluations=n_eval,
                                  elapsed=time.perf_counter() - t0)
            history.append(rec)
            if progress is not None:
                progress(rec)
            if rel < tol:
                converged = True
                break
        m.set_preconditioner(np.eye(m.nx), [np.eye(r) for r in sizes])
        # the hybrid steps are certified by the final SDP in optimise(); no separate certificate
        return theta, None, history, n_eval, notes, converged
