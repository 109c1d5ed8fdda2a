"""The Riccati route of the certified bound: the Lyapunov matrix eliminated, multipliers optimised.

For fixed multipliers ``(D, G)`` and ``gamma`` the bound LMI is a KYP inequality in ``X``, decided
by a Hamiltonian matrix (:mod:`..kyp.riccati`). The route

1. finds multipliers for which a certificate exists (phase one, only if ``D = I, G = 0`` and a
   large gamma do not already work): minimise a slack ``s`` of the LMI ``F - s J_w < 0``;
2. re-centres the coordinates (``x -> X^{1/2} x``, ``(v, w) -> D^{1/2} (v, w)``, as the SDP route's
   rescaling passes do) and minimises gamma by path following on the convex Riccati-gap barrier
   (:mod:`..kyp.path`), with exact Newton steps;
3. bisects the smallest gamma at which the Riccati test passes for the final multipliers (from a
   gamma raised by ``1e-6`` or more if the re-centred end point fails that test by rounding,
   :func:`_final_point`), builds ``X`` between the extremal solutions of the slightly perturbed
   Riccati equation, and verifies the certificate in numpy like every other certificate (:func:`.certificate.verify_certificate`).

Cost per Newton step: a Schur form of a ``2 nx`` Hamiltonian, ``p`` Lyapunov solves with a
diagonalised closed-loop matrix and a ``p x p`` Gram matrix, ``p`` the number of multiplier
entries; no matrix of the size of ``X``'s ``nx (nx + 1) / 2`` entries is formed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from ..errors import InfeasibleError, ModelValidationError, VerificationError
from ..kyp.barrier import GapBarrier
from ..kyp.family import LMIFamily
from ..kyp.path import PathSettings, central_mu, follow_path
from ..kyp.riccati import riccati_pair
from ..linalg import psd_sqrt
from ..lft import LFTSystem
from .riccati_barrier import AnalysisBarrier
from .certificate import (BoundCertificate, L2Bound, Scaling, SolverStats, apply_scaling, unscale_certificate,
                          verify_certificate)

__all__ = ["RiccatiSettings", "riccati_bound", "riccati_certificate", "minimal_gamma", "barrier_parameter", "recentre_step"]

#: The path starts at this multiple of the smallest gamma feasible with the starting multipliers.
START_GAMMA_FACTOR = 2.0


@dataclass(frozen=True)
class RiccatiSettings:
    """Options of the Riccati route (keyword-only, validated).

    Attributes
    ----------
    gap0 : float
        Barrier weight of the first stage as a relative gap estimate: ``mu * nu`` (``nu`` the
        barrier parameter, the summed sizes of its log-determinants), so that the schedule does not
        depend on the problem size.
    mu_factor : float
        Decrease of the weight per stage.
    gap_tol : float
        The path stops once ``mu * nu`` is below it (or the objective stalls).
    steps : {"auto", "newton", "newton-cg", "lbfgs"}
        Inner steps; ``"auto"``: exact Newton up to ``newton_max_variables`` multiplier entries
        (a Newton step costs ``p`` Lyapunov solves and a ``p x p`` Gram matrix), truncated Newton
        with exact Hessian-vector products above (``O(n^3)`` per product).
    newton_iterations, lbfgs_iterations : int
        Iteration budget per stage of the Newton methods and of L-BFGS.
    decrement_tol : float
        A stage ends when the Newton decrement ``-g' dy`` (of ``gamma / gamma0 + mu phi``) is below
        it: an error of that order in the relative gamma of the stage's end point.
    cap : float or None
        Trace caps ``tr D_j < cap r_j`` and ``tr X_max < cap nx`` in the coordinates of the current
        stage (re-centred so that ``D = I``, ``X = I``): without them the barrier's minimiser at a
        large weight lies far out along directions that barely cost gamma (trace of D grew from 10
        to 7e5 on the benchmark), where the Riccati solutions lose accuracy. ``None``: no caps.
    phase_one_depth : float
        Phase one (multipliers without a certificate at ``D = I, G = 0``) stops once the slack is below
        ``-phase_one_depth`` times its start (at least 1): a start deeper inside the domain for the
        gamma path. Engine revision 6: ``1e-3`` (N = 50, ten parameters: 3754 -> 2974 Hessian-vector
        products with 0.3; at N = 25 about even, 1912 -> 2067).
    centring : float or None
        Adaptive centring of the path (:class:`..kyp.path.PathSettings`): a stage also ends once its
        Newton decrement is at most ``centring * mu`` (near enough to the central path for the
        next weight); ``None``: every stage until ``decrement_tol`` (engine revision 6).
    cg_memory, cg_pairs : int
        Truncated Newton steps: curvature pairs of the stage's earlier conjugate gradients kept as
        an L-BFGS preconditioner over the diagonal one, ``cg_pairs`` of each solve
        (:mod:`..kyp.krylov`); ``cg_memory = 0``: the diagonal alone (engine revision 6).
        Measured with ten parameters (docs/analysis.md): N = 25: 3287 -> 2167 Hessian-vector
        products with ``centring = 0.1``, the bound 3.369122 -> 3.369108.
    cg_carry : bool
        Carry the curvature pairs from stage to stage (mapped through every re-centring,
        :meth:`..kyp.family.LMIFamily.congruence`) instead of starting each stage with an empty
        memory (``False``: engine revision 8).
    structured_products : bool
        Hessian-vector products by :meth:`.riccati_barrier.AnalysisLinearization.hvp_structured`
        (zero feedthrough columns skipped, block-diagonal ``R^-1`` and ``dR`` used, two products with
        ``dY`` instead of four; the same product to rounding); ``False``: the dense factored form of
        engine revision 8 (:meth:`~.riccati_barrier.AnalysisLinearization.hvp_dense`).
    final_gamma_raises : tuple of float
        Relative raises of gamma tried, smallest first, when the path's end point fails the Riccati
        test after its last re-centring (rounding: near the optimum ``-R`` can be nearly singular,
        docs/analysis.md, "Limits"); the final bisection then starts from the first raised point that
        passes. ``()``: no raise, the route fails there (engine revision 13 and before).
    keep_failed_recentring : bool
        A stage's re-centred point can fail its Riccati test for the same reason; ``False``: the next
        stage then goes on in the current coordinates; ``True``: the re-centred point is kept and the
        path fails at it ("an iterate left the domain", engine revision 13 and before).
    blas_threads : int or None
        BLAS threads during the route (``None``: the library's default). Threads only added
        synchronisation here: 10x slower at nx = 24 and 100x at nx = 100 with two threads on a
        shared 2-core machine.
    """

    gap0: float = 0.1
    mu_factor: float = 0.2
    gap_tol: float = 1e-6
    steps: str = "auto"
    newton_max_variables: int = 300
    newton_iterations: int = 50
    lbfgs_iterations: int = 200
    lbfgs_memory: int = 20
    decrement_tol: float = 1e-7
    cg_iterations: int = 60
    cg_tol: float = 0.05
    cap: float | None = None
    penalty: float | None = 1.0
    phase_one_depth: float = 0.3
    centring: float | None = 0.1
    cg_memory: int = 100
    cg_pairs: int = 30
    cg_carry: bool = True
    structured_products: bool = True
    final_gamma_raises: tuple[float, ...] = (1e-6, 1e-5, 1e-4, 1e-3)
    keep_failed_recentring: bool = False
    blas_threads: int | None = 1

    def __post_init__(self) -> None:
        for name in ("gap0", "gap_tol", "decrement_tol", "cg_tol"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ModelValidationError(f"{name}: must be a positive finite number, got {v!r}")
        if isinstance(self.mu_factor, bool) or not isinstance(self.mu_factor, (int, float)) or not 0 < self.mu_factor < 1:
            raise ModelValidationError(f"mu_factor: must be in (0, 1), got {self.mu_factor!r}")
        if self.steps not in ("auto", "newton", "newton-cg", "lbfgs"):
            raise ModelValidationError(f"steps: must be 'auto', 'newton', 'newton-cg' or 'lbfgs', got {self.steps!r}")
        if isinstance(self.phase_one_depth, bool) or not isinstance(self.phase_one_depth, (int, float)) \
                or not math.isfinite(self.phase_one_depth) or self.phase_one_depth <= 0.0:
            raise ModelValidationError(f"phase_one_depth: must be a positive finite number, got {self.phase_one_depth!r}")
        if self.centring is not None and (isinstance(self.centring, bool) or not isinstance(self.centring, (int, float))
                                          or not math.isfinite(self.centring) or self.centring <= 0.0):
            raise ModelValidationError(f"centring: must be a positive number or None, got {self.centring!r}")
        if isinstance(self.cg_memory, bool) or not isinstance(self.cg_memory, int) or self.cg_memory < 0:
            raise ModelValidationError(f"cg_memory: must be a non-negative integer, got {self.cg_memory!r}")
        for name in ("cg_carry", "structured_products", "keep_failed_recentring"):
            if not isinstance(getattr(self, name), bool):
                raise ModelValidationError(f"{name}: must be true or false, got {getattr(self, name)!r}")
        for name in ("newton_max_variables", "newton_iterations", "lbfgs_iterations", "lbfgs_memory", "cg_iterations",
                     "cg_pairs"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ModelValidationError(f"{name}: must be a positive integer, got {v!r}")
        if self.penalty is not None and (isinstance(self.penalty, bool) or not isinstance(self.penalty, (int, float))
                                         or not math.isfinite(self.penalty) or self.penalty <= 0.0):
            raise ModelValidationError(f"penalty: must be a positive number or None, got {self.penalty!r}")
        if self.cap is not None and (isinstance(self.cap, bool) or not isinstance(self.cap, (int, float))
                                     or not math.isfinite(self.cap) or self.cap <= 1.0):
            raise ModelValidationError(f"cap: must be a number above 1 or None, got {self.cap!r}")
        raises = self.final_gamma_raises
        if not isinstance(raises, tuple) or any(isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r)
                                                or r <= 0.0 for r in raises) or list(raises) != sorted(raises):
            raise ModelValidationError(f"final_gamma_raises: must be a tuple of increasing positive numbers, got {raises!r}")
        if self.blas_threads is not None and (isinstance(self.blas_threads, bool) or not isinstance(self.blas_threads, int)
                                              or self.blas_threads < 1):
            raise ModelValidationError(f"blas_threads: must be a positive integer or None, got {self.blas_threads!r}")

    def step_method(self, n_variables: int) -> str:
        if self.steps != "auto":
            return self.steps
        return "newton" if n_variables <= self.newton_max_variables else "newton-cg"

    def path_settings(self, n_variables: int, nu: float, *, stop_below: float | None = None,
                      gap0: float | None = None) -> PathSettings:
        """The stage schedule for a problem with ``n_variables`` and barrier parameter ``nu``."""
        steps = self.step_method(n_variables)
        g0 = self.gap0 if gap0 is None else gap0
        # the path stops at mu * nu <= gap_tol (follow_path's barrier_parameter); max_stages is a guard
        return PathSettings(mu0=g0 / nu, mu_factor=self.mu_factor, max_stages=60,
                            stage_iterations=self.lbfgs_iterations if steps == "lbfgs" else self.newton_iterations,
                            first_stage_factor=2, tol=self.gap_tol, decrement_tol=self.decrement_tol, stop_below=stop_below,
                            steps=steps, lbfgs_memory=self.lbfgs_memory, cg_iterations=self.cg_iterations,
                            cg_tol=self.cg_tol, cg_memory=self.cg_memory, cg_pairs=self.cg_pairs, centring=self.centring,
                            cg_carry=self.cg_carry)


def barrier_parameter(fam: LMIFamily) -> float:
    # log-det sizes: X_max - X_min, -R, D_j
    return float(fam.nx + (fam.NL - fam.nx) + fam.q)


def _feasible(fam: LMIFamily, y: np.ndarray) -> bool:
    return GapBarrier(fam, objective=fam.i_gamma).state(y, 1.0) is not None


def _start(msys: LFTSystem) -> tuple[LMIFamily, np.ndarray, str]:
    """A strictly feasible point ``(D = I, G = 0, gamma)``, through phase one if needed."""
    fam = LMIFamily.for_system(msys)
    ident = [np.eye(r) for r in fam.sizes]
    zero = [np.zeros((r, r)) for r in fam.sizes]
    scale = 1.0 + float(np.max(np.abs(msys.system_matrix())))
    gamma = 10.0 * scale
    for _ in range(12):
        y = fam.pack(np.zeros((0, 0)), ident, zero, gamma)
        if _feasible(fam, y):
            return fam, y, "plain"
        gamma *= 10.0
    return fam, np.zeros(0), "phase_one"


def _phase_one(msys: LFTSystem, settings: RiccatiSettings) -> tuple[np.ndarray, int]:
    """Multipliers and gamma with a certificate, by minimising the slack ``s`` of ``F - s J_w < 0``."""
    fam = LMIFamily.for_system(msys, slack=True)
    ident = [np.eye(r) for r in fam.sizes]
    zero = [np.zeros((r, r)) for r in fam.sizes]
    scale = 1.0 + float(np.max(np.abs(msys.system_matrix())))
    gamma, s = 10.0 * scale, scale
    y = None
    for _ in range(40):
        trial = fam.pack(np.zeros((0, 0)), ident, zero, gamma, s)
        if _feasible(fam, trial):
            y = trial
            break
        gamma, s = 4.0 * gamma, 4.0 * s
    if y is None:
        raise InfeasibleError("certified bound (riccati): no starting point for phase one was found")
    barrier = AnalysisBarrier(fam, objective=fam.i_slack, scale=max(s, 1.0), cap=settings.cap, penalty=settings.penalty,
                              structured=settings.structured_products)
    path = settings.path_settings(fam.p, barrier_parameter(fam), stop_below=-settings.phase_one_depth * max(s, 1.0), gap0=1.0)
    res = follow_path(barrier, y, settings=path, convex=True)
    if res.y[fam.i_slack] >= 0.0:
        # not a proof: the path can stall on ill-conditioned problems (docs/analysis.md, "Limits")
        raise InfeasibleError("certified bound (riccati): phase one found no D/G multipliers with a constant Lyapunov "
                              f"matrix (it ended with slack {res.y[fam.i_slack]:.3e} > 0; the SDP route decides)")
    return res.y[:fam.i_slack], res.newton_iterations


def _recentre(msys: LFTSystem, fam: LMIFamily, y: np.ndarray, scaling: Scaling) -> tuple[LFTSystem, LMIFamily, np.ndarray, Scaling]:
    """See :func:`recentre_step`; returns the system, family, point and the total scaling."""
    work, fam2, y2, combined, _ = recentre_step(msys, fam, y, scaling)
    return work, fam2, y2, combined


def _final_point(msys: LFTSystem, fam: LMIFamily, y: np.ndarray, scaling: Scaling,
                 raises: tuple[float, ...]) -> tuple[LFTSystem, LMIFamily, np.ndarray, Scaling]:
    """The path's end point re-centred for the final check, with gamma raised if it fails its Riccati test there.

    At the end of the path ``-R`` can be nearly singular (its smallest eigenvalue of the order of the
    barrier weight when the optimal multipliers make the LMI tight at infinite frequency): then
    ``||R^-1||`` and the Hamiltonian are large, the extremal solutions lose digits, and the point that
    passed in the stage's coordinates can fail the symmetry check of :func:`..kyp.riccati.riccati_pair`
    after the re-centring (docs/analysis.md, "Limits"). A slightly larger gamma moves ``R`` away from
    singular; the first of ``raises`` (relative) that passes is used, and the final bisection of
    :func:`minimal_gamma` goes down from there.
    """
    errors = []
    for rel in (0.0, *raises):
        z = np.array(y, dtype=float)
        z[fam.i_gamma] *= 1.0 + rel
        try:
            work, fam2, z2, total = _recentre(msys, fam, z, scaling)
        except VerificationError as exc:
            errors.append(f"gamma*(1+{rel:g}): {exc}")
            continue
        if _feasible(fam2, z2):
            return work, fam2, z2, total
        errors.append(f"gamma*(1+{rel:g}): the re-centred point fails the Riccati test")
    raise VerificationError("certified bound (riccati): the end point of the path has no certificate: " + "; ".join(errors))


def recentre_step(msys: LFTSystem, fam: LMIFamily, y: np.ndarray, scaling: Scaling):
    """Coordinates in which the current point has ``X = I`` (midpoint of the extremal solutions), ``D = I``."""
    st = GapBarrier(fam, objective=fam.i_gamma).state(y, 1.0)
    if st is None:
        raise VerificationError("certified bound (riccati): re-centring at a point without a certificate")
    pt, pair = st.point, st.pair
    Xc = 0.5 * (pair.X_min + pair.X_max)
    T = np.linalg.inv(psd_sqrt(Xc, floor_rel=0.0))
    S = [psd_sqrt(d, floor_rel=0.0) for d in pt.D]
    step = Scaling(T=T, S=S)
    work = apply_scaling(msys, step)
    Si = [np.linalg.inv(s) for s in S]
    D = [si.T @ d @ si for si, d in zip(Si, pt.D)]
    G = [si.T @ g @ si for si, g in zip(Si, pt.G)]
    fam2 = LMIFamily.for_system(work)
    y2 = fam2.pack(np.zeros((0, 0)), [0.5 * (d + d.T) for d in D], [0.5 * (g - g.T) for g in G], pt.gamma)
    combined = Scaling(T=scaling.T @ T, S=[s_new @ s_old for s_new, s_old in zip(S, scaling.S)])
    return work, fam2, y2, combined, step


def minimal_gamma(fam: LMIFamily, y: np.ndarray, *, rel_tol: float = 1e-9) -> float:
    """Smallest gamma (multipliers and controller fixed) for which the Riccati test passes."""
    hi = float(y[fam.i_gamma])
    # one barrier for the bisection: it checks the (gamma-independent) stability of A once
    barrier = GapBarrier(fam, objective=fam.i_gamma)
    if barrier.state(y, 1.0) is None:
        raise VerificationError("minimal gamma: the given point has no certificate")
    lo = 0.0
    z = np.array(y, dtype=float)
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        z[fam.i_gamma] = mid
        if barrier.state(z, 1.0) is not None:
            hi = mid
        else:
            lo = mid
    return hi


def riccati_certificate(sys: LFTSystem, fam: LMIFamily, y: np.ndarray, *, margin: float,
                        gamma_min: float | None = None) -> tuple[float, float, BoundCertificate]:
    """A verified ``(gamma, max_eigenvalue, certificate)`` for the point ``y`` of ``fam`` (same coordinates as ``sys``).

    ``X`` is the midpoint of the extremal solutions of ``Ric(X) = -eps I`` at a gamma slightly above
    the smallest feasible one; ``Ric`` is convex in ``X``, so the midpoint satisfies
    ``Ric(X) <= -eps I``. The reported gamma is the smallest at which this ``X`` passes the numpy
    check of the full LMI with the margin (bisection, :func:`.certificate.verify_certificate`).
    """
    g_star = minimal_gamma(fam, y) if gamma_min is None else gamma_min
    nx = fam.nx
    names = tuple(b.parameter for b in sys.blocks)
    errors = []
    z = np.array(y, dtype=float)
    for rel in (1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1):
        z[fam.i_gamma] = g_star * (1.0 + rel)
        pt = fam.evaluate(z)
        R = pt.Fc[nx:, nx:]
        Q = pt.Fc[:nx, :nx]
        eps = rel * max(1.0, float(np.linalg.norm(pt.Fc, 2)))
        for _ in range(6):
            try:
                pair = riccati_pair(pt.A, pt.B, Q + eps * np.eye(nx), pt.Fc[:nx, nx:], R)
                break
            except InfeasibleError:
                eps *= 0.1
        else:
            errors.append(f"no perturbed Riccati solution at gamma*(1+{rel:g})")
            continue
        X = 0.5 * (pair.X_min + pair.X_max)
        cert = BoundCertificate(X=X, D=tuple(pt.D), G=tuple(pt.G), block_parameters=names)
        try:
            gamma, lam = verify_certificate(sys, cert, gamma_hint=float(z[fam.i_gamma]), margin=margin)
        except VerificationError as exc:
            errors.append(f"gamma*(1+{rel:g}): {exc}")
            continue
        return gamma, lam, cert
    raise VerificationError("certified bound (riccati): no certificate verified: " + "; ".join(errors))


def riccati_bound(msys: LFTSystem, *, settings: RiccatiSettings, margin: float, t0: float, progress=None) -> L2Bound:
    """The Riccati route on a merged, stability-checked system (see :func:`..analysis.certified_l2_bound`)."""
    with threadpool_limits(limits=settings.blas_threads, user_api="blas"):
        t_setup = time.perf_counter()
        scaling = Scaling(T=np.eye(msys.nx), S=[np.eye(b.size) for b in msys.blocks])
        fam, y, how = _start(msys)
        newton = 0
        if how == "phase_one":
            y, newton = _phase_one(msys, settings)
            fam = LMIFamily.for_system(msys)
        # gamma close above the smallest feasible one for these multipliers: the start is then
        # central for a smaller barrier weight (fewer stages)
        y = np.array(y, dtype=float)
        y[fam.i_gamma] = START_GAMMA_FACTOR * minimal_gamma(fam, y, rel_tol=1e-3)
        work, fam, y, scaling = _recentre(msys, fam, y, scaling)
        setup = time.perf_counter() - t_setup
        t_solve = time.perf_counter()
        barrier = AnalysisBarrier(fam, objective=fam.i_gamma, scale=float(y[fam.i_gamma]), cap=settings.cap,
                                  penalty=settings.penalty, structured=settings.structured_products)
        frame = {"sys": work, "scaling": scaling}

        def recentre(b: GapBarrier, z: np.ndarray):
            sys2, fam2, z2, sc2, step = recentre_step(frame["sys"], b.family, z, frame["scaling"])
            b2 = b.with_family(fam2, step.T, step.S)
            if settings.keep_failed_recentring or b2.state(z2, 1.0) is not None:
                frame.update(sys=sys2, scaling=sc2, step=step, family=fam2)
                return b2, z2
            # the re-centred point fails its Riccati test numerically (near a singular R, docs/analysis.md
            # "Limits"): the next stage goes on in the current coordinates (the carried pairs unchanged)
            frame.update(step=Scaling(T=np.eye(b.family.nx), S=[np.eye(r) for r in b.family.sizes]), family=b.family)
            return b, z

        def transport(S: np.ndarray, Y: np.ndarray):
            # the curvature pairs (s, H s) into the re-centred coordinates: s as directions, H s as gradients
            fam2, step = frame["family"], frame["step"]
            return fam2.congruence(S, step.S, dual=False), fam2.congruence(Y, step.S, dual=True)

        nu = barrier_parameter(fam)
        path = settings.path_settings(fam.p, nu)
        # start where the initial point is nearly central (at most a relative gap of 10)
        mu0 = central_mu(barrier, y, lo=settings.gap_tol / nu, hi=10.0 / nu, krylov=path.steps != "newton")
        res = follow_path(barrier, y, settings=path, convex=True, mu0=mu0, recentre=recentre, progress=progress,
                          barrier_parameter=nu, transport=transport)
        newton += res.newton_iterations
        # the check runs in re-centred coordinates, where the LMI is well scaled
        work2, fam2, y2, total = _final_point(frame["sys"], res.barrier.family, res.y, frame["scaling"],
                                              settings.final_gamma_raises)
        g_star = minimal_gamma(fam2, y2)
        gamma, lam, cert_w = riccati_certificate(work2, fam2, y2, margin=margin, gamma_min=g_star)
        cert = unscale_certificate(cert_w, total)
        stats = SolverStats(solver="riccati", status="verified", iterations=newton, solve_time=time.perf_counter() - t_solve,
                            setup_time=setup, objective=g_star, passes=1 + int(how == "phase_one"))
    if not math.isfinite(gamma):
        raise VerificationError("certified bound (riccati): non-finite bound")
    return L2Bound(gamma=gamma, certificate=cert, max_eigenvalue=lam, margin=margin, solver=stats,
                   wall_time=time.perf_counter() - t0)
