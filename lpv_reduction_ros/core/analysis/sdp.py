"""The SDP route of the certified bound: cvxpy with Clarabel (SCS as fallback), rescaling passes.

See docs/analysis.md ("Rescaling passes"). The solver's objective is never reported: every pass's
certificate goes through :func:`.certificate.verify_certificate`.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import InfeasibleError, ModelValidationError, SolverError, VerificationError
from ..lft import LFTSystem
from ..linalg import psd_sqrt
from .certificate import (BoundCertificate, L2Bound, SolverStats, Scaling, apply_scaling, lmi_parts, lmi_scale,
                          skew_basis, unscale_certificate, verify_certificate)

__all__ = ["SDP_SOLVERS", "sdp_bound"]

#: SDP solvers reachable through cvxpy, in fallback order.
SDP_SOLVERS = ("clarabel", "scs")

def _solve_sdp(sys: LFTSystem, *, solver: str, eps: float, solver_options: dict | None):
    import cvxpy as cp

    nx, q, nu, ny = sys.nx, sys.nw, sys.nu, sys.ny
    sizes = [b.size for b in sys.blocks]
    X = cp.Variable((nx, nx), symmetric=True)
    gam = cp.Variable()
    Ds = [cp.Variable((r, r), symmetric=True) for r in sizes]
    Gs = []
    for r in sizes:
        if r > 1:
            g = cp.Variable(r * (r - 1) // 2)
            Gs.append(cp.reshape(skew_basis(r) @ g, (r, r), order="F"))
        else:
            Gs.append(None)
    A = sys.A
    Bc = np.hstack([sys.Bw, sys.Bu])
    Lv = np.hstack([sys.Cv, sys.Dvw, sys.Dvu])
    Ly = np.hstack([sys.Cy, sys.Dyw, sys.Dyu])
    n = nx + q + nu
    top = cp.hstack([X @ A + A.T @ X, X @ Bc])
    bottom = cp.hstack([Bc.T @ X, np.zeros((q + nu, q + nu))])
    M = cp.vstack([top, bottom])
    if q:
        Dfull = cp.bmat([[Ds[i] if i == j else np.zeros((sizes[i], sizes[j])) for j in range(len(sizes))] for i in range(len(sizes))])
        Gfull = cp.bmat([[(Gs[i] if Gs[i] is not None else np.zeros((sizes[i], sizes[i]))) if i == j
                          else np.zeros((sizes[i], sizes[j])) for j in range(len(sizes))] for i in range(len(sizes))])
        Lw = np.hstack([np.zeros((q, nx)), np.eye(q), np.zeros((q, nu))])
        M = M + Lv.T @ Dfull @ Lv - Lw.T @ Dfull @ Lw + Lw.T @ Gfull @ Lv + Lv.T @ Gfull.T @ Lw
    Lu = np.hstack([np.zeros((nu, nx + q)), np.eye(nu)])
    M = M - gam * (Lu.T @ Lu)
    big = cp.bmat([[M, Ly.T], [Ly, -gam * np.eye(ny)]])
    big = 0.5 * (big + big.T)
    cons = [big << -eps * np.eye(n + ny), X >> eps * np.eye(nx)]
    cons += [Dj >> eps * np.eye(r) for Dj, r in zip(Ds, sizes)]
    prob = cp.Problem(cp.Minimize(gam), cons)
    if solver not in SDP_SOLVERS:
        raise ModelValidationError(f"solver: unknown solver {solver!r} (use 'clarabel' or 'scs')")
    from ..solvers import BOUND_SOLVERS, solve_with  # here: core.solvers imports this package's SolverStats

    result = solve_with(prob, BOUND_SOLVERS, solver, solver_options, what="certified bound",
                        infeasible="the SDP is infeasible (no constant Lyapunov matrix with D/G multipliers exists)")
    status = result.status
    if X.value is None:
        raise SolverError(f"certified bound: solver {solver} returned status {status!r} without a solution")
    cert = BoundCertificate(
        X=np.array(X.value), D=tuple(np.array(Dj.value) for Dj in Ds),
        G=tuple(np.array(Gj.value) if Gj is not None else np.zeros((1, 1)) for Gj in Gs),
        block_parameters=tuple(b.parameter for b in sys.blocks),
    )
    return cert, result.stats



def sdp_bound(msys: LFTSystem, *, solver: str, eps: float, margin: float, max_passes: int, fallback: bool,
              solver_options: dict | None, t0: float) -> L2Bound:
    """The SDP route on a merged, stability-checked system (see :func:`..analysis.certified_l2_bound`)."""
    solvers = [solver] + ([s for s in SDP_SOLVERS if s != solver] if fallback else [])
    scaling = Scaling(T=np.eye(msys.nx), S=[np.eye(b.size) for b in msys.blocks])
    errors: list[str] = []
    passes = 0
    proved_infeasible = False
    best = None  # (gamma, certificate, max_eigenvalue, stats) of the lowest verified optimal pass
    for name in solvers:
        if best is not None and best[0] <= 1.001 * max(best[3].objective, 0.0) + 1e-12:
            break
        sc = scaling
        eps_pass = eps
        for _ in range(max_passes):
            passes += 1
            work = apply_scaling(msys, sc)
            try:
                cert_s, stats = _solve_sdp(work, solver=name, eps=eps_pass, solver_options=solver_options)
            except (SolverError, InfeasibleError) as exc:
                # no solution to rescale with: go on with the next solver
                errors.append(f"{name}: {exc}")
                proved_infeasible = proved_infeasible or isinstance(exc, InfeasibleError)
                break
            try:
                gamma, lam = verify_certificate(work, cert_s, gamma_hint=max(stats.objective, 1e-12) * 1.001, margin=margin)
                optimal = stats.status == "optimal"
            except VerificationError as exc:
                errors.append(f"{name} pass {passes}: {exc}")
                optimal, gamma = False, None
            if gamma is not None and optimal:
                candidate = (float(gamma), unscale_certificate(cert_s, sc), float(lam),
                             SolverStats(**{**stats.__dict__, "passes": passes}))
                if best is None or candidate[0] < best[0]:
                    best = candidate
                # A certificate from badly scaled coordinates can verify only at a much larger
                # gamma than the solver's optimum (the margin is relative to ||F0||): that bound
                # is valid but loose, so solve again in the coordinates it suggests.
                if gamma <= 1.001 * max(stats.objective, 0.0) + 1e-12:
                    break
                errors.append(f"{name} pass {passes}: verified only at {gamma:.6g} (solver optimum {stats.objective:.6g})")
            elif gamma is None:
                errors.append(f"{name} pass {passes}: status {stats.status}, certificate did not verify")
            else:
                errors.append(f"{name} pass {passes}: status {stats.status} (not optimal)")
            # The solver meets LMI <= -eps I only to its tolerance, while the check asks for a margin
            # relative to ||LMI||; when ||LMI|| >> 1 an optimum that is tight in gamma-independent
            # directions (several parameter blocks) can never verify. Ask for more strictness next
            # pass (the bound grows by O(eps) only).
            F0_f, _ = lmi_parts(work, 0.5 * (cert_s.X + cert_s.X.T), cert_s.D_matrix(), cert_s.G_matrix())
            eps_pass = max(10.0 * eps_pass, 10.0 * margin * lmi_scale(F0_f))
            # rescale with the (possibly inaccurate) solution and solve again
            Xw = cert_s.X
            Tw = np.linalg.inv(psd_sqrt(Xw, floor_rel=1e-9))
            Sw = [psd_sqrt(Dj, floor_rel=1e-9) for Dj in cert_s.D]
            sc = Scaling(T=sc.T @ Tw, S=[Sj_new @ Sj for Sj_new, Sj in zip(Sw, sc.S)])
    if best is not None:
        gamma, cert, lam, stats = best
        return L2Bound(gamma=gamma, certificate=cert, max_eigenvalue=lam, margin=margin, solver=stats,
                       wall_time=time.perf_counter() - t0)
    if proved_infeasible:
        # a solver's proof of infeasibility stands even if the fallback solver merely failed
        raise InfeasibleError("certified bound: " + "; ".join(errors))
    raise SolverError("certified bound: no verified certificate: " + "; ".join(errors))

