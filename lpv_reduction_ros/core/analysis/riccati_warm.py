"""The Riccati route started from a verified certificate: the multipliers re-optimised for a fixed system.

:func:`~.riccati.riccati_bound` starts from ``D = I, G = 0`` and a large gamma and follows the
whole barrier path (about 140 Newton steps on an order-4 reduction error of the N = 10 chain).
When a verified certificate of the same system is at hand (the Riccati reduction method's own
certificate of its final closed loop), :func:`warm_riccati_bound` starts the same convex path
there instead: coordinates in which that certificate is ``X = I, D = I``, gamma a little above
its bound, the barrier weight where that point is nearly central (at most a relative gap
``gap0``), a few stages. The result is verified like every Riccati certificate
(:func:`~.riccati.riccati_certificate`: the numpy check of the full LMI with the margin, in the
re-centred coordinates, a congruence of the original LMI) and never worse than the start: if the
path does not improve on it, the start itself is returned.

It replaces the final SDP analysis of the Riccati reduction method (docs/reduction.md): on the
N = 10 chain, order 4 affine, 0.0033613 in about 36 Newton steps against the SDP's 0.0033618.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from threadpoolctl import threadpool_limits

from ..errors import InfeasibleError, VerificationError
from ..kyp.barrier import GapBarrier
from ..kyp.family import LMIFamily
from ..kyp.path import central_mu, follow_path
from ..lft import LFTSystem
from ..linalg import psd_sqrt
from .certificate import L2Bound, Scaling, SolverStats, apply_scaling, unscale_certificate
from .riccati import RiccatiSettings, barrier_parameter, recentre_step, minimal_gamma, riccati_certificate

__all__ = ["warm_riccati_bound", "WARM_GAMMA_FACTOR", "WARM_GAP0", "WARM_STAGES"]

#: The path starts at this multiple of the start certificate's gamma (strictly inside the domain).
WARM_GAMMA_FACTOR = 1.05
#: Largest relative gap (``mu * nu``) of the first stage: the start is near the optimum already.
WARM_GAP0 = 1e-3
#: Stages of the warm path (weight divided by ``RiccatiSettings.mu_factor`` per stage). On the N = 10
#: chain (order 4 affine) three stages gave 0.0033613 and a fourth changed the 8th digit.
WARM_STAGES = 3


def warm_riccati_bound(sys: LFTSystem, start: L2Bound, *, settings: RiccatiSettings | None = None,
                       stages: int = WARM_STAGES, gap0: float = WARM_GAP0) -> L2Bound:
    """A verified bound of ``sys`` (merged) from the Riccati path started at the certificate of ``start``.

    Parameters
    ----------
    sys : LFTSystem
        The system ``start`` certifies (its blocks are merged).
    start : L2Bound
        A verified D/G bound of ``sys`` (:class:`~.certificate.BoundCertificate`).
    settings : RiccatiSettings, optional
        Steps, penalty and weight decrease of the path (those of :func:`~.riccati.riccati_bound`).
    stages : int
        Barrier stages at most.
    gap0 : float
        Largest relative gap of the first stage.

    Returns
    -------
    L2Bound
        The lower of the path's verified bound and ``start`` (never an unverified number).
    """
    t0 = time.perf_counter()
    settings = settings if settings is not None else RiccatiSettings()
    msys = sys.merged()
    cert = start.certificate
    with threadpool_limits(limits=settings.blas_threads, user_api="blas"):
        try:
            found, newton = _warm_path(msys, cert, start.gamma, start.margin, settings, stages, gap0)
        except (InfeasibleError, VerificationError, np.linalg.LinAlgError):
            return start
    gamma, lam, certificate = found
    if not gamma < start.gamma:
        return start
    stats = SolverStats(solver="riccati", status="verified (warm start)", iterations=newton,
                        solve_time=time.perf_counter() - t0, setup_time=0.0, objective=gamma)
    return L2Bound(gamma=gamma, certificate=certificate, max_eigenvalue=lam, margin=start.margin, solver=stats,
                   wall_time=time.perf_counter() - t0)


def _warm_path(msys: LFTSystem, cert, gamma0: float, margin: float, settings: RiccatiSettings, stages: int, gap0: float):
    # coordinates where the start's certificate is X = I, D = I
    T = np.linalg.inv(psd_sqrt(cert.X, floor_rel=0.0))
    S = [psd_sqrt(d, floor_rel=0.0) for d in cert.D]
    Si = [np.linalg.inv(s) for s in S]
    scaling = Scaling(T=T, S=S)
    work = apply_scaling(msys, scaling)
    fam = LMIFamily.for_system(work)
    D = [0.5 * (si.T @ d @ si + (si.T @ d @ si).T) for si, d in zip(Si, cert.D)]
    G = [0.5 * (si.T @ g @ si - (si.T @ g @ si).T) for si, g in zip(Si, cert.G)]
    y = fam.pack(np.zeros((0, 0)), D, G, gamma0 * WARM_GAMMA_FACTOR)
    work, fam, y, scaling, _ = recentre_step(work, fam, y, scaling)
    barrier = GapBarrier(fam, objective=fam.i_gamma, scale=float(y[fam.i_gamma]), cap=settings.cap, penalty=settings.penalty)
    frame = {"sys": work, "scaling": scaling}

    def recentre(b: GapBarrier, z: np.ndarray):
        # near the edge of the domain the re-centred point can fail its Riccati test numerically:
        # the stage then goes on in the current coordinates
        try:
            sys2, fam2, z2, sc2, step = recentre_step(frame["sys"], b.family, z, frame["scaling"])
        except (InfeasibleError, VerificationError, np.linalg.LinAlgError):
            return b, z
        b2 = b.with_family(fam2, step.T, step.S)
        if not np.isfinite(b2.value(z2, 1.0)):
            return b, z
        frame.update(sys=sys2, scaling=sc2)
        return b2, z2

    nu = barrier_parameter(fam)
    path = dataclasses.replace(settings.path_settings(fam.p, nu), max_stages=int(stages))
    mu0 = central_mu(barrier, y, lo=settings.gap_tol / nu, hi=gap0 / nu, krylov=path.steps != "newton")
    res = follow_path(barrier, y, settings=path, convex=True, mu0=mu0, recentre=recentre, barrier_parameter=nu)
    fam_end, y_end = res.barrier.family, res.y
    g_star = minimal_gamma(fam_end, y_end)
    gamma, lam, cert_w = riccati_certificate(frame["sys"], fam_end, y_end, margin=margin, gamma_min=g_star)
    return (gamma, lam, unscale_certificate(cert_w, frame["scaling"])), res.newton_iterations
