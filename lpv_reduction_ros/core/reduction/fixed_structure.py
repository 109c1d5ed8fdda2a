"""Fixed-structure synthesis of an LFT "controller" minimising the certified closed-loop L2 bound.

One engine serves model reduction (generalized plant ``[[G, -I], [I, 0]]``) and fixed-order LPV
control (a control generalized plant). Two optimisers, selected by ``method=``:

``"barrier"`` (default)
    A joint local method on ``(Theta, X, D, G, gamma)``: the bilinear matrix inequality is kept
    strictly feasible by a log-det barrier, ``gamma/gamma0 - mu (log det(-F) + log det X +
    sum log det D_j)`` is minimised by L-BFGS with a backtracking line search that rejects any
    infeasible point (Cholesky of ``-F``), and ``mu`` is driven to zero. The maps are expressed in
    coordinates where the starting certificate is ``X = I, D = I`` (which leaves Theta, hence the
    structure, untouched), so the problem is well conditioned. Each evaluation costs a few
    factorisations of the LMI matrix instead of an SDP solve. The final point is itself a
    certificate; it is verified in numpy and then improved by one certifying SDP for the final K.
``"hybrid"``
    The hybrid gradient-LMI method of Abbas, Chughtai and Werner (2008): ``gamma(K)`` is the optimal
    value of the bound SDP for fixed K; its gradient with respect to the free entries of K follows
    from the SDP's dual matrix ``Z`` (envelope theorem, ``d gamma = <Z, dF/dTheta>``); a
    backtracking line search accepts only verified decreases.

Every result is certified: the reported bound is a verified :class:`~..analysis.L2Bound` of the
closed loop with the final K.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from threadpoolctl import threadpool_limits

from ..analysis import BoundCertificate, L2Bound, certified_l2_bound, verify_certificate
from ..errors import LPVError, ModelValidationError, SolverError, VerificationError
from ..lft import LFTSystem
from .closed_loop import ClosedLoopMap, system_from_theta, theta_from_system
from .structure import Structure

__all__ = ["IterationRecord", "SynthesisResult", "FixedStructureSynthesis", "METHODS"]

METHODS = ("barrier", "hybrid")

# Bumped whenever a change of the optimisers changes their results. It is part of the reduction
# settings hash (config.ReductionConfig.settings_dict), so results cached by an older engine are not
# reused. 2: trace caps on the multipliers and the longer first barrier stage.
ENGINE_REVISION = 2

# Barrier method defaults (measured on the N = 10 benchmark: bench/bench_barrier_settings.py):
MULTIPLIER_CAP = 100.0      # tr X < 100 nx, tr D_j < 100 r_j in the start's coordinates (X = I, D = I)
FIRST_STAGE_FACTOR = 5      # Newton budget of the first barrier stage, in per-stage budgets
BARRIER_MU0 = 1e-3          # barrier weight of the first stage (gamma is scaled by the start's gamma)
BARRIER_MU_FACTOR = 0.25    # decrease of mu per stage
BARRIER_STAGES = 10         # at most this many stages (mu down to about 4e-9)


@dataclass(frozen=True)
class IterationRecord:
    """One iteration of an optimiser (barrier: one L-BFGS iteration; hybrid: one accepted step)."""

    stage: int
    iteration: int
    gamma: float
    step: float
    mu: float
    evaluations: int
    elapsed: float

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True, eq=False)
class SynthesisResult:
    """Outcome of :meth:`FixedStructureSynthesis.optimise`."""

    controller: LFTSystem
    bound: L2Bound
    closed_loop: LFTSystem
    initial_gamma: float
    history: tuple[IterationRecord, ...]
    method: str
    n_evaluations: int
    n_sdp: int
    wall_time: float
    converged: bool
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {
            "method": self.method, "gamma": self.bound.gamma, "initial_gamma": self.initial_gamma,
            "n_evaluations": self.n_evaluations, "n_sdp": self.n_sdp, "wall_time": self.wall_time,
            "converged": self.converged, "bound": self.bound.to_dict(), "notes": list(self.notes),
        }


# ---------------------------------------------------------------------- variable packing
class _Packer:
    """Flatten ``(theta_free, X, D_j, G_j, gamma)`` into one vector and back."""

    def __init__(self, structure: Structure, nx: int, block_sizes: list[int]):
        self.structure = structure
        self.nx = nx
        self.sizes = block_sizes
        self.iu_x = np.triu_indices(nx)
        self.iu_d = [np.triu_indices(r) for r in block_sizes]
        self.iu_g = [np.triu_indices(r, 1) for r in block_sizes]
        self.n_theta = structure.n_free
        self.lengths = [self.n_theta, len(self.iu_x[0])] + [len(i[0]) for i in self.iu_d] + [len(i[0]) for i in self.iu_g] + [1]
        self.offsets = np.cumsum([0] + self.lengths)
        self.q = sum(block_sizes)
        # positions of the diagonal entries inside the packed X and D_j (for the trace caps)
        self.diag_x = np.flatnonzero(self.iu_x[0] == self.iu_x[1])
        self.diag_d = [np.flatnonzero(i[0] == i[1]) for i in self.iu_d]
        self.cap_factor: float | None = None

    def set_caps(self, factor: float | None) -> None:
        """Bound the multipliers: ``tr X < factor * nx`` and ``tr D_j < factor * r_j`` (None: unbounded)."""
        self.cap_factor = None if factor is None else float(factor)

    def cap_terms(self, X, D):
        """``(sum of log(cap - trace), [(packed indices of the diagonal, 1/slack), ...])``.

        The log-sum is ``-inf`` when a trace reaches its cap (outside the domain).
        """
        factor = self.cap_factor
        if factor is None:
            return 0.0, []
        o = self.offsets
        slacks = [(factor * self.nx - float(np.trace(X)), o[1] + self.diag_x)]
        slacks += [(factor * r - float(np.trace(d)), o[2 + j] + dj) for j, (r, d, dj) in enumerate(zip(self.sizes, D, self.diag_d))]
        if any(sl <= 0 for sl, _ in slacks):
            return -math.inf, []
        return float(sum(math.log(sl) for sl, _ in slacks)), [(idx, 1.0 / sl) for sl, idx in slacks]

    def pack(self, theta, X, D, G, gamma) -> np.ndarray:
        parts = [self.structure.free_values(theta), X[self.iu_x]]
        parts += [d[i] for d, i in zip(D, self.iu_d)]
        parts += [g[i] for g, i in zip(G, self.iu_g)]
        parts.append(np.array([gamma]))
        return np.concatenate(parts)

    def unpack(self, z):
        o = self.offsets
        theta = self.structure.theta(z[o[0]:o[1]])
        X = np.zeros((self.nx, self.nx))
        X[self.iu_x] = z[o[1]:o[2]]
        X = X + np.triu(X, 1).T
        D, G = [], []
        k = 2
        for r, iu in zip(self.sizes, self.iu_d):
            d = np.zeros((r, r))
            d[iu] = z[o[k]:o[k + 1]]
            D.append(d + np.triu(d, 1).T)
            k += 1
        for r, iu in zip(self.sizes, self.iu_g):
            g = np.zeros((r, r))
            g[iu] = z[o[k]:o[k + 1]]
            G.append(g - g.T)
            k += 1
        return theta, X, D, G, float(z[-1])

    def pack_gradient(self, gtheta, gX, gD_full, gG_full, ggamma) -> np.ndarray:
        """Gradient w.r.t. the packed vector from gradients w.r.t. full matrices."""
        gx = 2.0 * gX[self.iu_x]
        gx[self.iu_x[0] == self.iu_x[1]] *= 0.5
        parts = [gtheta[self.structure.free], gx]
        off = 0
        gds, ggs = [], []
        for r, iu_d, iu_g in zip(self.sizes, self.iu_d, self.iu_g):
            blk = gD_full[off:off + r, off:off + r]
            sym = blk + blk.T
            v = sym[iu_d]
            v[iu_d[0] == iu_d[1]] *= 0.5
            gds.append(v)
            gb = gG_full[off:off + r, off:off + r]
            ggs.append((gb - gb.T)[iu_g])
            off += r
        parts += gds + ggs
        parts.append(np.array([ggamma]))
        return np.concatenate(parts)


def _chol_logdet(M: np.ndarray):
    """``(L, logdet)`` of a positive definite matrix, or ``(None, inf)``."""
    try:
        L = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        return None, math.inf
    d = np.diag(L)
    if np.any(d <= 0) or not np.all(np.isfinite(d)):
        return None, math.inf
    return L, 2.0 * float(np.sum(np.log(d)))


def _chol_inv(L: np.ndarray) -> np.ndarray:
    Linv = sla.solve_triangular(L, np.eye(L.shape[0]), lower=True)
    return Linv.T @ Linv


def _sym_sqrt(M: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    if w[0] <= 0:
        raise VerificationError("preconditioner: matrix is not positive definite")
    return (V * np.sqrt(w)) @ V.T


# ---------------------------------------------------------------------- the engine
class FixedStructureSynthesis:
    """Minimise the certified L2 bound of ``F_l(plant, K)`` over the free entries of ``K``.

    Parameters
    ----------
    plant : LFTSystem
        Generalized plant; its last ``structure.shape.n_meas`` outputs feed K and its last
        ``structure.shape.n_ctrl`` inputs are K's outputs; ``D_22 = 0``.
    structure : Structure
        Order, parameter blocks and free/fixed entries of K.

    Examples
    --------
    See :class:`~lpv_reduction_ros.core.reduction.FixedStructureReductor`, which builds the
    generalized plant of model reduction and calls this engine.
    """

    def __init__(self, plant: LFTSystem, structure: Structure):
        self.plant = plant
        self.structure = structure
        self.map = ClosedLoopMap(plant, structure.shape)

    # -------------------------------------------------------------- helpers
    def controller(self, theta: np.ndarray) -> LFTSystem:
        return system_from_theta(self.structure.project(theta), self.structure.shape)

    def closed_loop(self, K: LFTSystem) -> LFTSystem:
        """Closed loop (merged blocks, original coordinates) with controller ``K``."""
        return self.map.closed_loop_system(self._theta_of(K))

    def _theta_of(self, K: LFTSystem) -> np.ndarray:
        sh = self.structure.shape
        if (K.nx, K.nu, K.ny) != (sh.order, sh.n_meas, sh.n_ctrl) or K.blocks != sh.blocks:
            raise ModelValidationError(
                f"controller: expected order {sh.order}, {sh.n_meas} inputs, {sh.n_ctrl} outputs and blocks {sh.blocks}; "
                f"got order {K.nx}, {K.nu} inputs, {K.ny} outputs and blocks {K.blocks}"
            )
        theta = theta_from_system(K)
        viol = self.structure.violation(theta)
        if viol > 1e-12:
            raise ModelValidationError(f"controller: violates the structure (a fixed entry is off by {viol:.3e})")
        return self.structure.project(theta)

    def bound(self, K: LFTSystem, **kwargs) -> L2Bound:
        """Verified certified bound of the closed loop with ``K``."""
        return certified_l2_bound(self.closed_loop(K), **kwargs)

    # -------------------------------------------------------------- public optimiser
    def optimise(self, initial: LFTSystem, *, method: str = "barrier", tol: float = 1e-4, maxit: int = 400,
                 steps: str = "auto", progress: Callable[[IterationRecord], None] | None = None,
                 initial_bound: L2Bound | None = None, multiplier_cap: float | None = MULTIPLIER_CAP,
                 first_stage_factor: int = FIRST_STAGE_FACTOR) -> SynthesisResult:
        """Locally minimise the certified bound, starting from the stabilising controller ``initial``.

        Parameters
        ----------
        initial : LFTSystem
            A controller that respects the structure and for which the closed-loop bound exists.
        method : {"barrier", "hybrid"}
        tol : float
            Relative decrease of gamma below which the optimiser stops.
        maxit : int
            Iteration limit (barrier: L-BFGS iterations per barrier stage; hybrid: gradient steps).
        steps : {"auto", "newton", "lbfgs"}
            Inner steps of the barrier method: exact Newton (closed-form Hessian including the
            bilinear curvature; cost grows with the square of the number of variables) or L-BFGS
            (cheap steps, slow convergence). ``"auto"`` takes Newton up to 2000 variables.
        progress : callable, optional
            Called with each :class:`IterationRecord`.
        initial_bound : L2Bound, optional
            The verified bound of ``initial`` if the caller already has it.
        multiplier_cap : float or None
            Barrier method: upper bounds ``tr X < cap * nx`` and ``tr D_j < cap * r_j`` in the
            coordinates where the start's certificate is ``X = I, D = I`` (``None``: no bound;
            the barrier problem can then be unbounded, see docs/reduction.md).
        first_stage_factor : int
            Barrier method with Newton steps: the first stage (largest ``mu``) may take this many
            times the per-stage iteration budget ``min(maxit, 60)``.

        Raises
        ------
        UnstableSystemError
            If the initial closed loop has no certified bound.
        """
        if method not in METHODS:
            raise ModelValidationError(f"method: must be one of {METHODS}, got {method!r}")
        if steps not in ("auto", "newton", "lbfgs"):
            raise ModelValidationError(f"steps: must be 'auto', 'newton' or 'lbfgs', got {steps!r}")
        if not (isinstance(tol, (int, float)) and tol > 0):
            raise ModelValidationError(f"tol: must be a positive number, got {tol!r}")
        if isinstance(maxit, bool) or not isinstance(maxit, int) or maxit < 1:
            raise ModelValidationError(f"maxit: must be a positive integer, got {maxit!r}")
        if multiplier_cap is not None and (isinstance(multiplier_cap, bool) or not isinstance(multiplier_cap, (int, float))
                                           or not math.isfinite(multiplier_cap) or multiplier_cap <= 1):
            raise ModelValidationError(f"multiplier_cap: must be a number above 1 (the start has tr X = nx) or None, got {multiplier_cap!r}")
        if isinstance(first_stage_factor, bool) or not isinstance(first_stage_factor, int) or first_stage_factor < 1:
            raise ModelValidationError(f"first_stage_factor: must be a positive integer, got {first_stage_factor!r}")
        t0 = time.perf_counter()
        theta0 = self._theta_of(initial)
        b0 = initial_bound if initial_bound is not None else certified_l2_bound(self.map.closed_loop_system(theta0))
        if method == "barrier":
            # The barrier loop factorises small matrices thousands of times: multi-threaded BLAS
            # only adds synchronisation cost there (10x slower on a loaded 2-core machine).
            with threadpool_limits(limits=1, user_api="blas"):
                theta, cert_gamma, history, n_eval, notes, converged = self._barrier(
                    theta0, b0, tol=tol, maxit=maxit, steps=steps, progress=progress, t0=t0,
                    multiplier_cap=multiplier_cap, first_stage_factor=first_stage_factor)
            n_sdp = 1
        else:
            theta, cert_gamma, history, n_eval, notes, converged = self._hybrid(theta0, b0, tol=tol, maxit=maxit, progress=progress, t0=t0)
            n_sdp = n_eval
        notes = tuple(notes)
        K = self.controller(theta)
        cl = self.map.closed_loop_system(theta)
        final = certified_l2_bound(cl)
        n_sdp += 1
        best = final
        if cert_gamma is not None and cert_gamma.gamma < final.gamma:
            best = cert_gamma
            notes = notes + ("the barrier certificate gave a lower verified bound than the final SDP",)
        if best.gamma > b0.gamma:
            # never return something worse than the start
            K, cl, best = initial, self.map.closed_loop_system(theta0), b0
            notes = notes + ("no improvement over the initial controller",)
        return SynthesisResult(controller=K, bound=best, closed_loop=cl, initial_gamma=b0.gamma, history=tuple(history),
                               method=method, n_evaluations=n_eval, n_sdp=n_sdp, wall_time=time.perf_counter() - t0,
                               converged=converged, notes=tuple(notes))

    # -------------------------------------------------------------- barrier method
    def _barrier_start(self, theta0, b0: L2Bound, *, multiplier_cap):
        """Preconditioned coordinates, the packer and a strictly feasible start ``z``.

        Sets the map's preconditioner so that ``b0``'s certificate is ``X = I, D = I``; returns
        ``(packer, z, trials)`` with ``trials`` the barrier evaluations spent on the start.
        """
        m = self.map
        cert = b0.certificate
        m.set_preconditioner(np.linalg.inv(_sym_sqrt(cert.X)), [_sym_sqrt(d) for d in cert.D])
        X, D, G = m.to_preconditioned(cert.X, list(cert.D), list(cert.G))
        packer = _Packer(self.structure, m.nx, [b.size for b in m.blocks])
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
            if np.isfinite(_barrier_value(m, packer, z, 1e-3, b0.gamma)):
                return packer, z, trials
            z[-1] *= 1.1
        raise VerificationError("barrier start: the initial certificate is not strictly feasible")

    def _barrier(self, theta0, b0: L2Bound, *, tol, maxit, steps, progress, t0, multiplier_cap, first_stage_factor):
        m = self.map
        packer, z, trials = self._barrier_start(theta0, b0, multiplier_cap=multiplier_cap)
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
            Lf, ldf = _chol_logdet(-F)
            if Lf is None:
                return math.inf, None
            Lx, ldx = _chol_logdet(Xv)
            if Lx is None:
                return math.inf, None
            ldd = 0.0
            Ldl = []
            for d in Dv:
                Ld, l = _chol_logdet(d)
                if Ld is None:
                    return math.inf, None
                ldd += l
                Ldl.append(Ld)
            mu = mu_box[0]
            ldc, caps = packer.cap_terms(Xv, Dv)
            if not np.isfinite(ldc):
                return math.inf, None
            f = gam / gamma_scale - mu * (ldf + ldx + ldd + ldc)
            W = _chol_inv(Lf)
            gth, gX, gD, gG, gg = m.gradients(W, theta, Xv, Dm, Gm)
            # d(-logdet(-F)) = tr(W dF); d(-logdet X) = -tr(X^-1 dX)
            gX = mu * gX - mu * _chol_inv(Lx)
            Dinv = sla.block_diag(*[_chol_inv(L) for L in Ldl]) if Ldl else np.zeros((0, 0))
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
            return _barrier_value(m, packer, zz, mu_box[0], gamma_scale)

        use_newton = steps == "newton" or (steps == "auto" and packer.offsets[-1] <= 2000)
        stage_budget = min(maxit, 60)
        for stage, mu in enumerate(mus):
            mu_box[0] = mu
            if use_newton:
                # The first stage, at the largest mu, decides which basin the path ends in: given
                # five times the budget, three modal starts that used to end at 0.0048-0.0146 all
                # reach 0.0045 (bench/bench_barrier_settings.py, docs/reduction.md).
                budget = first_stage_factor * stage_budget if stage == 0 else stage_budget
                z, info = _newton_stage(m, packer, z, mu, gamma_scale, maxit=budget, fval=fval)
                n_eval[0] += info["evaluations"]
            else:
                z, info = _lbfgs(fg, z, maxit=maxit, ftol=1e-10, on_iter=None)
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

    # -------------------------------------------------------------- hybrid gradient-LMI method
    def _sdp_with_dual(self, theta):
        """Bound SDP for fixed theta in the current coordinates, returning gamma, multipliers, dual Z."""
        import cvxpy as cp

        m = self.map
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
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-9, tol_feas=1e-10, max_iter=200)
        if X.value is None or prob.status not in ("optimal", "optimal_inaccurate"):
            raise SolverError(f"hybrid: bound SDP status {prob.status!r}")
        Z = np.array(cons[0].dual_value)
        return (float(gam.value), np.array(X.value), [np.array(d.value) for d in Ds], [np.array(0.5 * (g.value - g.value.T)) for g in Gs], Z)

    def _hybrid(self, theta0, b0: L2Bound, *, tol, maxit, progress, t0):
        m = self.map
        cert = b0.certificate
        T = np.linalg.inv(_sym_sqrt(cert.X))
        S = [_sym_sqrt(d) for d in cert.D]
        m.set_preconditioner(T, S)
        sizes = [b.size for b in m.blocks]
        theta = theta0.copy()
        n_eval = 0
        history: list[IterationRecord] = []
        notes: list[str] = []
        gamma, X, D, G, Z = self._sdp_with_dual(theta)
        n_eval += 1
        step = None
        converged = False
        for it in range(maxit):
            Dm = sla.block_diag(*D) if D else np.zeros((0, 0))
            Gm = sla.block_diag(*G) if G else np.zeros((0, 0))
            gth = m.gradients(Z, theta, X, Dm, Gm)[0]
            # normalise by tr(Z E) = 1 (stationarity in gamma) in case the solver's dual is scaled
            scale = -m.gradients(Z, theta, X, Dm, Gm)[4]
            g = self.structure.free_values(gth) / max(scale, 1e-300)
            gn = float(np.linalg.norm(g))
            if gn == 0.0:
                converged = True
                break
            if step is None:
                # first trial: the step whose first-order prediction is a 10 % decrease
                step = 0.1 * gamma / gn
            accepted = False
            for _ in range(10):
                trial = self.structure.theta(self.structure.free_values(theta) - step * g / gn)
                try:
                    g_t, X_t, D_t, G_t, Z_t = self._sdp_with_dual(trial)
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


# ---------------------------------------------------------------------- L-BFGS with feasibility line search
def _lbfgs(fg, z0: np.ndarray, *, maxit: int, ftol: float, memory: int = 30, on_iter=None):
    """Minimise ``fg`` (returns ``(f, grad)``; ``f = inf`` outside the domain) by L-BFGS.

    The backtracking (Armijo) line search halves the step until the trial point is inside the
    domain and decreases ``f`` enough, so every iterate stays strictly feasible.
    """
    z = z0.copy()
    f, g = fg(z)
    if not np.isfinite(f):
        raise VerificationError("L-BFGS start is not strictly feasible")
    S: list[np.ndarray] = []
    Y: list[np.ndarray] = []
    last_step = 0.0
    small = 0
    it = 0
    for it in range(1, maxit + 1):
        # two-loop recursion
        qv = g.copy()
        alphas = []
        for s, y in zip(reversed(S), reversed(Y)):
            rho = 1.0 / float(y @ s)
            a = rho * float(s @ qv)
            alphas.append((a, rho, s, y))
            qv -= a * y
        if S:
            gamma_h = float(S[-1] @ Y[-1]) / float(Y[-1] @ Y[-1])
            r = gamma_h * qv
        else:
            r = qv / max(1.0, float(np.linalg.norm(g)))
        for a, rho, s, y in reversed(alphas):
            b = rho * float(y @ r)
            r += (a - b) * s
        d = -r
        slope = float(g @ d)
        if slope >= 0:
            S.clear(); Y.clear()
            d = -g / max(1.0, float(np.linalg.norm(g)))
            slope = float(g @ d)
        step = 1.0
        accepted = False
        for _ in range(50):
            zt = z + step * d
            ft, gt = fg(zt)
            if np.isfinite(ft) and ft <= f + 1e-4 * step * slope:
                accepted = True
                break
            step *= 0.5
        if not accepted:
            break
        s_vec, y_vec = zt - z, gt - g
        if float(s_vec @ y_vec) > 1e-14 * float(np.linalg.norm(s_vec)) * float(np.linalg.norm(y_vec)):
            S.append(s_vec); Y.append(y_vec)
            if len(S) > memory:
                S.pop(0); Y.pop(0)
        decrease = f - ft
        z, f, g = zt, ft, gt
        last_step = step
        if on_iter is not None:
            on_iter(it, f)
        if decrease <= ftol * max(1.0, abs(f)):
            small += 1
            if small >= 3:
                break
        else:
            small = 0
    return z, {"iterations": it, "last_step": last_step, "f": f}


# ---------------------------------------------------------------------- Gauss-Newton barrier steps
def _sym_pairs_tensor(T: np.ndarray, iu) -> np.ndarray:
    """From ``T[a, b] = u_a v_b'`` (shape (r, r, N, N)), the matrices ``T[a,b] + T[b,a]`` for
    the upper-triangle pairs ``iu`` (halved on the diagonal), each made symmetric."""
    a, b = iu
    S = T[a, b] + T[b, a]
    S[a == b] *= 0.5
    return S + np.swapaxes(S, 1, 2)


_UPPER_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _upper_triangle_weights(N: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices of the upper triangle of an N x N matrix, weights 1 (diagonal) and sqrt(2)."""
    if N not in _UPPER_CACHE:
        r, c = np.triu_indices(N)
        _UPPER_CACHE[N] = (r * N + c, np.where(r == c, 1.0, math.sqrt(2.0)))
    return _UPPER_CACHE[N]


def _barrier_value(m: ClosedLoopMap, packer: "_Packer", z: np.ndarray, mu: float, gamma_scale: float) -> float:
    """``gamma/gamma_scale + mu * phi`` (see :func:`_barrier_parts`), ``inf`` outside the domain."""
    theta, X, D, G, gam = packer.unpack(z)
    Dm = sla.block_diag(*D) if D else np.zeros((0, 0))
    Gm = sla.block_diag(*G) if G else np.zeros((0, 0))
    total, _ = packer.cap_terms(X, D)
    if not np.isfinite(total):
        return math.inf
    for M in [-m.lmi(theta, X, Dm, Gm, gam), X, *D]:
        _, ld = _chol_logdet(M)
        if not np.isfinite(ld):
            return math.inf
        total += ld
    return gam / gamma_scale - mu * total


def _barrier_parts(m: ClosedLoopMap, packer: "_Packer", z: np.ndarray, mu: float, gamma_scale: float, *,
                   exact_hessian: bool = True):
    """Value, gradient and Gauss-Newton Hessian of ``gamma/gamma_scale + mu * phi``.

    ``phi = -log det(-F) - log det X - sum log det D_j``. Every partial derivative of ``F`` is
    a sum of rank-one terms, so with ``W = (-F)^{-1} = C C'`` the matrices ``C' F_i C`` are built
    in closed form and the Hessian of the affine part is their Gram matrix.
    """
    theta, X, D, G, gam = packer.unpack(z)
    Dm = sla.block_diag(*D) if D else np.zeros((0, 0))
    Gm = sla.block_diag(*G) if G else np.zeros((0, 0))
    F = m.lmi(theta, X, Dm, Gm, gam)
    Lf, ldf = _chol_logdet(-F)
    Lx, ldx = _chol_logdet(X)
    if Lf is None or Lx is None:
        return math.inf, None, None
    ldd = 0.0
    LD = []
    for d in D:
        Ld, l = _chol_logdet(d)
        if Ld is None:
            return math.inf, None, None
        ldd += l
        LD.append(Ld)
    ldc, caps = packer.cap_terms(X, D)
    if not np.isfinite(ldc):
        return math.inf, None, None
    f = gam / gamma_scale - mu * (ldf + ldx + ldd + ldc)
    nx, q, nd, nz = m.nx, m.q, m.nd, m.nz
    n = nx + q + nd
    N = n + nz
    # C with C C' = W = (-F)^{-1}: C = L^{-T} for -F = L L'
    C = sla.solve_triangular(Lf, np.eye(N), lower=True).T
    M = m.closed_loop_matrix(theta)
    Mx, Mv = M[:nx], M[nx:nx + q]
    Cn = C[:n]
    rows = []
    # --- theta (free entries)
    Lmap, Rmap = m.L, m.R
    Aall = np.zeros((N, Lmap.shape[1]))
    Aall[:nx] += X @ Lmap[:nx]
    if q:
        Lv = Lmap[nx:nx + q]
        Aall[:n] += Mv.T @ (Dm @ Lv)
        Aall[nx:nx + q] += Gm @ Lv
    Aall[n:] += Lmap[nx + q:]
    Ball = np.zeros((N, Rmap.shape[0]))
    Ball[:n] = Rmap.T
    alpha, beta = C.T @ Aall, C.T @ Ball
    k_idx, l_idx = np.nonzero(packer.structure.free)
    Vt = np.einsum("ik,jk->kij", alpha[:, k_idx], beta[:, l_idx])
    rows.append(Vt + np.swapaxes(Vt, 1, 2))
    # --- X
    Ux = C[:nx].T                # N x nx, columns u_a
    Rx = (Mx @ Cn)               # nx x N, rows r_b
    T1 = np.einsum("ia,bj->abij", Ux, Rx)
    rows.append(_sym_pairs_tensor(T1, packer.iu_x))
    # --- D and G per block
    Pm = Mv @ Cn if q else np.zeros((0, N))
    Qm = C[nx:nx + q] if q else np.zeros((0, N))
    off = 0
    d_rows, g_rows = [], []
    for r, iu_d, iu_g in zip(packer.sizes, packer.iu_d, packer.iu_g):
        P = Pm[off:off + r]
        Q = Qm[off:off + r]
        T2 = np.einsum("ai,bj->abij", P, P) - np.einsum("ai,bj->abij", Q, Q)
        a, b = iu_d
        S2 = T2[a, b] + T2[b, a]
        S2[a == b] *= 0.5
        d_rows.append(S2)
        T3 = np.einsum("ai,bj->abij", Q, P)
        a, b = iu_g
        S3 = T3[a, b] - T3[b, a]
        g_rows.append(S3 + np.swapaxes(S3, 1, 2))
        off += r
    rows += d_rows + g_rows
    idx = np.arange(nx + q, N)
    rows.append(-(C[idx].T @ C[idx])[None])
    VF = np.concatenate([r.reshape(r.shape[0], -1) for r in rows], axis=0)
    grad = VF.reshape(VF.shape[0], N, N).trace(axis1=1, axis2=2).copy()
    # Every row of VF is a symmetric N x N matrix: tr(A B) = sum over the upper triangle with
    # off-diagonal entries counted twice, so the Gram matrix needs only N(N+1)/2 columns.
    iu, weights = _upper_triangle_weights(N)
    VFu = VF[:, iu] * weights
    H = VFu @ VFu.T
    # --- barriers of X > 0 and D_j > 0 (their own blocks)
    o = packer.offsets
    Cx = sla.solve_triangular(Lx, np.eye(nx), lower=True).T  # Cx Cx' = X^-1
    Tx = np.einsum("ai,bj->abij", Cx, Cx)
    Vx = _sym_pairs_tensor(Tx, packer.iu_x).reshape(len(packer.iu_x[0]), -1)
    grad[o[1]:o[2]] -= Vx.reshape(-1, nx, nx).trace(axis1=1, axis2=2)
    H[o[1]:o[2], o[1]:o[2]] += Vx @ Vx.T
    for j, (r, iu_d, Ld) in enumerate(zip(packer.sizes, packer.iu_d, LD)):
        Cd = sla.solve_triangular(Ld, np.eye(r), lower=True).T
        Td = np.einsum("ai,bj->abij", Cd, Cd)
        Vd = _sym_pairs_tensor(Td, iu_d).reshape(len(iu_d[0]), -1)
        sl = slice(o[2 + j], o[3 + j])
        grad[sl] -= Vd.reshape(-1, r, r).trace(axis1=1, axis2=2)
        H[sl, sl] += Vd @ Vd.T
    for idx, inv_slack in caps:
        # -log(cap - tr M): gradient 1/slack on the diagonal entries, Hessian (1/slack^2) e e'
        grad[idx] += inv_slack
        H[np.ix_(idx, idx)] += inv_slack ** 2
    if exact_hessian:
        H += _bilinear_curvature(m, packer, theta, Dm, C @ C.T, Lmap, Rmap, Mv)
    grad *= mu
    H *= mu
    grad[-1] += 1.0 / gamma_scale
    return f, grad, H


def _bilinear_curvature(m, packer, theta, Dm, W, Lmap, Rmap, Mv) -> np.ndarray:
    """``tr(W F_ij)``: the second-derivative part of the Hessian of ``-log det(-F)``.

    ``F`` is bilinear in (Theta, X), (Theta, D), (Theta, G) and quadratic in Theta through
    ``Mv' D Mv``; these terms are what the Gauss-Newton Hessian leaves out, and they carry the
    coupling between the controller and the multipliers.
    """
    nx, q, nd = m.nx, m.q, m.nd
    n = nx + q + nd
    o = packer.offsets
    nvar = o[-1]
    C = np.zeros((nvar, nvar))
    k_idx, l_idx = np.nonzero(packer.structure.free)
    Wn = W[:n, :n]
    Lx = Lmap[:nx]
    Rho = Rmap @ W[:n, :nx]            # (tc, nx): rho_l
    # theta - X
    a, b = packer.iu_x
    lam = Lx[:, k_idx]                  # (nx, nfree)
    rho = Rho[l_idx]                    # (nfree, nx)
    blk = rho[:, a] * lam[b].T + rho[:, b] * lam[a].T
    blk[:, a == b] *= 0.5
    C[o[0]:o[1], o[1]:o[2]] = 2.0 * blk
    if q:
        Lv = Lmap[nx:nx + q]
        lamv = Lv[:, k_idx]             # (q, nfree)
        Sigma = Mv @ Wn @ Rmap.T        # (q, tc)
        sig = Sigma[:, l_idx]           # (q, nfree)
        Tau = Rmap @ W[:n, nx:nx + q]   # (tc, q)
        tau = Tau[l_idx].T              # (q, nfree)
        off = 0
        for j, (r, iu_d, iu_g) in enumerate(zip(packer.sizes, packer.iu_d, packer.iu_g)):
            sl = slice(off, off + r)
            lv, sg, ta = lamv[sl], sig[sl], tau[sl]
            a, b = iu_d
            bd = lv[a] * sg[b] + lv[b] * sg[a]
            bd[a == b] *= 0.5
            C[o[0]:o[1], o[2 + j]:o[3 + j]] = 2.0 * bd.T
            a, b = iu_g
            bg = ta[a] * lv[b] - ta[b] * lv[a]
            jg = 2 + len(packer.sizes) + j
            C[o[0]:o[1], o[jg]:o[jg + 1]] = 2.0 * bg.T
            off += r
        # theta - theta: 2 (Lv' D Lv)[k1, k2] (R Wn R')[l2, l1]
        LDL = Lv.T @ Dm @ Lv
        RWR = Rmap @ Wn @ Rmap.T
        C[o[0]:o[1], o[0]:o[1]] = 2.0 * LDL[np.ix_(k_idx, k_idx)] * RWR[np.ix_(l_idx, l_idx)].T
    C = np.triu(C, 1) + np.triu(C, 1).T + np.diag(np.diag(C))
    return C


def _shifted_newton_step(g: np.ndarray, H: np.ndarray, lam: float) -> tuple[np.ndarray, float]:
    """Newton step ``-(H + shift I)^{-1} g`` and its decrement ``-g' dz``.

    The exact Hessian of the bilinear problem is indefinite: it is shifted to positive
    definiteness (Levenberg-Marquardt with the smallest eigenvalue as floor, plus ``lam`` times
    the mean absolute diagonal).
    """
    scale = float(np.mean(np.abs(np.diag(H)))) or 1.0
    ev_min = float(sla.eigh(H, eigvals_only=True, subset_by_index=[0, 0])[0])
    shift = max(0.0, -ev_min) * 1.01 + lam * scale
    while True:
        try:
            Lh = np.linalg.cholesky(H + shift * np.eye(len(g)))
            break
        except np.linalg.LinAlgError:
            shift = 10.0 * shift + 1e-12 * scale
    dz = -sla.cho_solve((Lh, True), g)
    return dz, float(-g @ dz)


def _newton_stage(m, packer, z, mu, gamma_scale, *, maxit: int, fval):
    """Damped Newton iterations of the barrier problem at fixed ``mu``.

    ``info["evaluations"]`` counts the value-gradient-Hessian evaluations (line-search trials
    through ``fval`` are counted by the caller's ``fval``).
    """
    lam = 1e-6
    it = 0
    last_step = 0.0
    for it in range(1, maxit + 1):
        f, g, H = _barrier_parts(m, packer, z, mu, gamma_scale)
        if not np.isfinite(f):
            raise VerificationError("barrier iterate left the feasible set")
        dz, decrement = _shifted_newton_step(g, H, lam)
        step = 1.0
        accepted = False
        for _ in range(40):
            zt = z + step * dz
            ft = fval(zt)
            if np.isfinite(ft) and ft <= f - 1e-4 * step * decrement:
                accepted = True
                break
            step *= 0.5
        if not accepted:
            lam *= 100.0
            if lam > 1e6:
                break
            continue
        z = zt
        last_step = step
        lam = max(lam * (0.3 if step == 1.0 else 3.0), 1e-10)
        if decrement < 1e-9:
            break
    return z, {"iterations": it, "last_step": last_step, "evaluations": it}
