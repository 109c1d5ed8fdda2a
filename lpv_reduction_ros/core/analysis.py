"""Analysis of LFT systems: the certified induced-L2 bound and frozen-parameter lower bounds.

Certified bound (arbitrarily fast parameter variation; constant Lyapunov matrix, D/G multipliers).
Find ``X = X' > 0``, per parameter ``D_j = D_j' > 0`` and ``G_j = -G_j'`` and ``gamma > 0`` with::

    M = [[A'X + XA, X Bc], [Bc'X, 0]]
      + Lv' D Lv - Lw' D Lw + Lw' G Lv + Lv' G' Lw - gamma Lu' Lu
    [[M, Ly'], [Ly, -gamma I]]  <  0

where ``Bc = [Bw Bu]``, ``Lv = [Cv Dvw Dvu]``, ``Lw = [0 I 0]``, ``Lu = [0 0 I]``,
``Ly = [Cy Dyw Dyu]``. Along ``w = delta v`` the multiplier term equals ``(1 - delta^2) v'Dv >= 0``,
so the induced L2 gain from u to y is below gamma for every admissible ``delta(t)``. All delta
channels of one parameter are merged into one repeated block (full ``D_j``, ``G_j``), which is less
conservative than one multiplier per block.

The SDP is solved with cvxpy (Clarabel; SCS as fallback), then the certificate is checked again in
numpy: with ``X, D, G`` fixed, ``gamma`` is bisected with eigenvalues until the LMI holds with a
margin; that verified ``gamma`` is what is reported, never the solver's objective.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from .errors import InfeasibleError, ModelValidationError, SolverError, UnstableSystemError, VerificationError
from .lft import LFTSystem

__all__ = [
    "BoundCertificate",
    "SolverStats",
    "L2Bound",
    "FrozenNorms",
    "bound_lmi",
    "verify_certificate",
    "certified_l2_bound",
    "bound_from_certificate",
    "certificate_arrays",
    "certificate_from_arrays",
    "parameter_grid",
    "frozen_hinf_grid",
    "frozen_sigma",
    "frozen_step",
    "frozen_stability",
    "hankel_singular_values_grid",
]

#: Default relative verification margin: the LMI's largest eigenvalue must be below
#: ``-VERIFY_MARGIN * scale`` with ``scale = max(1, ||F0||_2)`` (F0: the gamma-independent part); X and each D_j must have smallest
#: eigenvalue above ``VERIFY_MARGIN * ||.||_2``. It does not depend on the solver's tolerances.
VERIFY_MARGIN = 1e-9


@dataclass(frozen=True, eq=False)
class BoundCertificate:
    """A certificate ``(X, D_j, G_j)`` for the merged-block system (blocks in parameter order)."""

    X: np.ndarray
    D: tuple[np.ndarray, ...]
    G: tuple[np.ndarray, ...]
    block_parameters: tuple[str, ...]

    def D_matrix(self) -> np.ndarray:
        return sla.block_diag(*self.D) if self.D else np.zeros((0, 0))

    def G_matrix(self) -> np.ndarray:
        return sla.block_diag(*self.G) if self.G else np.zeros((0, 0))

    def summary(self) -> dict:
        """Scalars that describe the certificate (for result files and documents)."""
        ex = np.linalg.eigvalsh(self.X)
        out = {"X_min_eig": float(ex[0]), "X_max_eig": float(ex[-1]), "X_cond": float(ex[-1] / ex[0]),
               "blocks": list(self.block_parameters)}
        for name, Dj in zip(self.block_parameters, self.D):
            ed = np.linalg.eigvalsh(Dj)
            out[f"D_{name}_min_eig"] = float(ed[0])
            out[f"D_{name}_cond"] = float(ed[-1] / ed[0])
        return out


@dataclass(frozen=True)
class SolverStats:
    """What the SDP solver reported."""

    solver: str
    status: str
    iterations: int
    solve_time: float
    setup_time: float
    objective: float
    passes: int = 1


@dataclass(frozen=True, eq=False)
class L2Bound:
    """A verified certified induced-L2 bound with its certificate.

    Attributes
    ----------
    gamma : float
        The verified bound (smallest gamma, found by bisection, at which the numpy check passes).
    certificate : BoundCertificate
    max_eigenvalue : float
        Largest eigenvalue of the LMI matrix at ``gamma`` (negative).
    margin : float
        The required margin ``-max_eigenvalue >= margin * scale``.
    solver : SolverStats
    wall_time : float
        Seconds for the whole call (solve and verification).
    """

    gamma: float
    certificate: BoundCertificate
    max_eigenvalue: float
    margin: float
    solver: SolverStats
    wall_time: float

    def to_dict(self) -> dict:
        return {
            "gamma": self.gamma,
            "max_eigenvalue": self.max_eigenvalue,
            "margin": self.margin,
            "solver": dict(self.solver.__dict__),
            "wall_time": self.wall_time,
            "certificate": self.certificate.summary(),
        }


# ---------------------------------------------------------------------- the LMI in numpy
def _skew_basis(r: int) -> np.ndarray:
    """Matrix T with ``vec(G) = T g`` (column-major) for skew-symmetric G from ``r(r-1)/2`` numbers."""
    pairs = [(i, j) for j in range(r) for i in range(j)]
    T = np.zeros((r * r, len(pairs)))
    for k, (i, j) in enumerate(pairs):
        T[i + j * r, k] = 1.0
        T[j + i * r, k] = -1.0
    return T


def bound_lmi(sys: LFTSystem, X: np.ndarray, D: np.ndarray, G: np.ndarray, gamma: float) -> np.ndarray:
    """The LMI matrix of the certified bound (module docstring) as a numpy array.

    ``sys`` must have one block per parameter (see :meth:`LFTSystem.merged`); ``D`` and ``G`` are
    the block-diagonal multipliers of full size ``q``.
    """
    F0, E = _lmi_parts(sys, X, D, G)
    return F0 - gamma * E


def _lmi_parts(sys: LFTSystem, X, D, G) -> tuple[np.ndarray, np.ndarray]:
    """``F0`` and ``E`` with ``LMI(gamma) = F0 - gamma * E`` after a Schur-free split.

    The exact LMI has ``-gamma`` in the (u,u) and (y,y) diagonal blocks, so it is affine in gamma.
    """
    nx, q, nu, ny = sys.nx, sys.nw, sys.nu, sys.ny
    n = nx + q + nu
    Bc = np.hstack([sys.Bw, sys.Bu])
    Lv = np.hstack([sys.Cv, sys.Dvw, sys.Dvu])
    Ly = np.hstack([sys.Cy, sys.Dyw, sys.Dyu])
    M = np.zeros((n, n))
    XA = X @ sys.A
    M[:nx, :nx] = XA + XA.T
    XB = X @ Bc
    M[:nx, nx:] = XB
    M[nx:, :nx] = XB.T
    if q:
        DL = D @ Lv
        M += Lv.T @ DL
        M[nx:nx + q, nx:nx + q] -= D
        GL = G @ Lv  # Lw' G Lv puts G Lv in the w rows
        M[nx:nx + q, :] += GL
        M[:, nx:nx + q] += GL.T
    F0 = np.zeros((n + ny, n + ny))
    F0[:n, :n] = M
    F0[n:, :n] = Ly
    F0[:n, n:] = Ly.T
    F0 = 0.5 * (F0 + F0.T)
    E = np.zeros_like(F0)
    E[nx + q:n, nx + q:n] = np.eye(nu)
    E[n:, n:] = np.eye(ny)
    return F0, E


def _lmi_scale(F0: np.ndarray) -> float:
    # The gamma-independent part sets the scale, so raising gamma never makes the test harder.
    return max(1.0, float(np.linalg.norm(F0, 2)))


def verify_certificate(sys: LFTSystem, certificate: BoundCertificate, *, gamma_hint: float | None = None,
                       margin: float = VERIFY_MARGIN, rel_tol: float = 1e-7) -> tuple[float, float]:
    """Smallest ``gamma`` (to ``rel_tol``) for which the certificate verifies in numpy.

    Returns ``(gamma, max_eigenvalue_at_gamma)``. ``sys`` is the merged system the certificate was
    computed for. Raises :class:`VerificationError` if ``X`` or a ``D_j`` is not positive definite
    with the margin, or if no gamma makes the LMI negative definite with the margin.
    """
    X = 0.5 * (certificate.X + certificate.X.T)
    ex = np.linalg.eigvalsh(X)
    if not ex[0] > margin * max(ex[-1], 1e-300):
        raise VerificationError(f"certificate: X is not positive definite with margin (eigenvalues {ex[0]:.3e} .. {ex[-1]:.3e})")
    for name, Dj in zip(certificate.block_parameters, certificate.D):
        ed = np.linalg.eigvalsh(0.5 * (Dj + Dj.T))
        if not ed[0] > margin * max(ed[-1], 1e-300):
            raise VerificationError(f"certificate: D of parameter {name!r} is not positive definite with margin (min eig {ed[0]:.3e})")
    Dm = certificate.D_matrix()
    Gm = certificate.G_matrix()
    Gm = 0.5 * (Gm - Gm.T)
    F0, E = _lmi_parts(sys, X, 0.5 * (Dm + Dm.T), Gm)

    scale = _lmi_scale(F0)

    n_lmi = F0.shape[0]

    def ok(g: float) -> tuple[bool, float]:
        lam = float(np.linalg.eigvalsh(F0 - g * E)[-1])
        # Also beat the rounding error of the eigenvalue computation, which grows with
        # ||F0 - g E|| <= ||F0|| + g: a large gamma must not pass on rounding noise.
        rounding = 100.0 * n_lmi * np.finfo(float).eps * (scale + g)
        return lam <= -max(margin * scale, rounding), lam

    hi = gamma_hint if gamma_hint and gamma_hint > 0 else 1.0
    good, lam_hi = ok(hi)
    tries = 0
    while not good:
        hi *= 2.0
        tries += 1
        good, lam_hi = ok(hi)
        if tries > 60:
            raise VerificationError(
                "certificate: the LMI is not negative definite for any gamma (the gamma-independent part is not "
                f"negative definite; largest eigenvalue {lam_hi:.3e})"
            )
    lo = 0.0
    if ok(lo)[0]:
        return 0.0, ok(lo)[1]
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        good_mid, lam_mid = ok(mid)
        if good_mid:
            hi, lam_hi = mid, lam_mid
        else:
            lo = mid
    return hi, lam_hi


# ---------------------------------------------------------------------- the SDP
@dataclass
class _Scaling:
    T: np.ndarray  # state transformation x = T x_tilde
    S: list[np.ndarray] = field(default_factory=list)  # channel scalings (v,w)_tilde = S_j (v,w) per block


def _apply_scaling(sys: LFTSystem, sc: _Scaling) -> LFTSystem:
    return sys.change_coordinates(sc.T, sla.block_diag(*sc.S) if sys.nw else np.zeros((0, 0)))


def _unscale_certificate(cert: BoundCertificate, sc: _Scaling) -> BoundCertificate:
    Tinv = np.linalg.inv(sc.T)
    X = Tinv.T @ cert.X @ Tinv
    D = tuple(S.T @ Dj @ S for S, Dj in zip(sc.S, cert.D))
    G = tuple(S.T @ Gj @ S for S, Gj in zip(sc.S, cert.G))
    return BoundCertificate(X=0.5 * (X + X.T), D=D, G=G, block_parameters=cert.block_parameters)


def _psd_sqrt(M: np.ndarray, floor_rel: float = 1e-9) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    w = np.maximum(w, floor_rel * max(w.max(), 1e-300))
    return (V * np.sqrt(w)) @ V.T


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
            Gs.append(cp.reshape(_skew_basis(r) @ g, (r, r), order="F"))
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
    opts = dict(solver_options or {})
    if solver not in ("clarabel", "scs"):
        raise ModelValidationError(f"solver: unknown solver {solver!r} (use 'clarabel' or 'scs')")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            if solver == "clarabel":
                opts.setdefault("tol_gap_abs", 1e-9)
                opts.setdefault("tol_gap_rel", 1e-9)
                opts.setdefault("tol_feas", 1e-9)
                opts.setdefault("max_iter", 200)
                prob.solve(solver=cp.CLARABEL, **opts)
            else:
                opts.setdefault("eps", 1e-8)
                opts.setdefault("max_iters", 100000)
                prob.solve(solver=cp.SCS, **opts)
        except (cp.error.SolverError, ValueError, ArithmeticError) as exc:
            # cvxpy reports a solver crash as cvxpy.error.SolverError; SCS raises a bare ValueError
            # when it cannot even set the problem up. Both mean "no solution", not bad input.
            raise SolverError(f"certified bound: solver {solver} failed ({exc})") from exc
    stats = prob.solver_stats
    status = prob.status
    if status in ("infeasible", "infeasible_inaccurate"):
        raise InfeasibleError("certified bound: the SDP is infeasible (no constant Lyapunov matrix with D/G multipliers exists)")
    if X.value is None:
        raise SolverError(f"certified bound: solver {solver} returned status {status!r} without a solution")
    cert = BoundCertificate(
        X=np.array(X.value), D=tuple(np.array(Dj.value) for Dj in Ds),
        G=tuple(np.array(Gj.value) if Gj is not None else np.zeros((1, 1)) for Gj in Gs),
        block_parameters=tuple(b.parameter for b in sys.blocks),
    )
    sstats = SolverStats(solver=solver, status=str(status), iterations=int(stats.num_iters or 0),
                         solve_time=float(stats.solve_time or 0.0), setup_time=float(stats.setup_time or 0.0),
                         objective=float(prob.value) if prob.value is not None else float("nan"))
    return cert, sstats


def frozen_stability(sys: LFTSystem, rho_grid: np.ndarray) -> tuple[bool, float, np.ndarray]:
    """``(all_stable, max_real_part, rho_at_max)`` of the frozen state matrices on a grid."""
    worst, where = -np.inf, None
    for rho in np.atleast_2d(rho_grid):
        A = sys.frozen_matrices(rho)[0]
        re = float(np.max(np.linalg.eigvals(A).real)) if A.size else -np.inf
        if re > worst:
            worst, where = re, rho
    return worst < 0.0, worst, np.asarray(where)


def certified_l2_bound(sys: LFTSystem, *, solver: str = "clarabel", eps: float = 1e-9,
                       margin: float = VERIFY_MARGIN, max_passes: int = 3, fallback: bool = True,
                       solver_options: dict | None = None) -> L2Bound:
    """Certified induced-L2 bound of an LFT system under arbitrarily fast parameter variation.

    Parameters
    ----------
    sys : LFTSystem
        Any well-posed LFT system; its blocks are merged per parameter first.
    solver : {"clarabel", "scs"}
        SDP solver (through cvxpy). With ``fallback`` the other one is tried when the first fails.
    eps : float
        Strictness used inside the SDP (``LMI <= -eps I``, ``X >= eps I``).
    margin : float
        Relative margin of the independent numpy verification (see :data:`VERIFY_MARGIN`).
    max_passes : int
        After a pass whose certificate does not verify or whose status is not optimal, the SDP is
        solved again in coordinates balanced by the previous pass (``x -> X^{1/2} x``,
        ``(v, w) -> D^{1/2} (v, w)``), which fixes the bad conditioning of raw error systems.

    Returns
    -------
    L2Bound
        Verified bound; never an unverified number.

    Raises
    ------
    UnstableSystemError
        If a frozen state matrix on a parameter grid is not Hurwitz (no finite bound exists).
    InfeasibleError, SolverError, VerificationError

    Examples
    --------
    >>> from lpv_reduction_ros.core import LFTSystem
    >>> b = certified_l2_bound(LFTSystem.from_lti([[-1.0]], [[1.0]], [[2.0]], [[0.0]]))
    >>> round(b.gamma, 4)
    2.0
    """
    t0 = time.perf_counter()
    msys = sys.merged()
    stable, worst, where = frozen_stability(msys, parameter_grid(msys, points_per_parameter=5, max_points=243))
    if not stable:
        raise UnstableSystemError(
            f"system is not stable: frozen state matrix at rho={np.round(where, 6).tolist()} has an eigenvalue with real part {worst:.3e}"
        )
    solvers = [solver] + ([s for s in ("clarabel", "scs") if s != solver] if fallback else [])
    scaling = _Scaling(T=np.eye(msys.nx), S=[np.eye(b.size) for b in msys.blocks])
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
            work = _apply_scaling(msys, sc)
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
                candidate = (float(gamma), _unscale_certificate(cert_s, sc), float(lam),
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
            F0_f, _ = _lmi_parts(work, 0.5 * (cert_s.X + cert_s.X.T), cert_s.D_matrix(), cert_s.G_matrix())
            eps_pass = max(10.0 * eps_pass, 10.0 * margin * _lmi_scale(F0_f))
            # rescale with the (possibly inaccurate) solution and solve again
            Xw = cert_s.X
            Tw = np.linalg.inv(_psd_sqrt(Xw))
            Sw = [_psd_sqrt(Dj) for Dj in cert_s.D]
            sc = _Scaling(T=sc.T @ Tw, S=[Sj_new @ Sj for Sj_new, Sj in zip(Sw, sc.S)])
    if best is not None:
        gamma, cert, lam, stats = best
        return L2Bound(gamma=gamma, certificate=cert, max_eigenvalue=lam, margin=margin, solver=stats,
                       wall_time=time.perf_counter() - t0)
    if proved_infeasible:
        # a solver's proof of infeasibility stands even if the fallback solver merely failed
        raise InfeasibleError("certified bound: " + "; ".join(errors))
    raise SolverError("certified bound: no verified certificate: " + "; ".join(errors))


def bound_from_certificate(sys: LFTSystem, certificate: BoundCertificate, *,
                           margin: float = VERIFY_MARGIN) -> L2Bound:
    """The verified bound that a given certificate proves for ``sys`` (numpy only, no SDP).

    For a certificate computed earlier for the same system (e.g. by the synthesis for its closed
    loop, or stored with a cached controller): the same check as :func:`certified_l2_bound`'s
    (:func:`verify_certificate`, bisection on gamma with the margin) is run on ``sys.merged()``.

    Raises
    ------
    VerificationError
        The certificate does not fit ``sys`` (sizes, block parameters) or does not verify.
    """
    t0 = time.perf_counter()
    msys = sys.merged()
    names = tuple(b.parameter for b in msys.blocks)
    sizes = tuple(b.size for b in msys.blocks)
    if (certificate.X.shape != (msys.nx, msys.nx) or tuple(certificate.block_parameters) != names
            or tuple(d.shape[0] for d in certificate.D) != sizes or tuple(g.shape[0] for g in certificate.G) != sizes):
        raise VerificationError("certificate: its sizes or block parameters do not match the system")
    # Verified, as in certified_l2_bound, in the coordinates the certificate itself balances
    # (x -> X^{1/2} x, (v, w) -> D^{1/2} (v, w)): the LMI is congruent to the original one, and the
    # relative margins are meaningful there even when X spans many decades.
    try:
        sc = _Scaling(T=np.linalg.inv(_psd_sqrt(certificate.X)), S=[_psd_sqrt(Dj) for Dj in certificate.D])
        Sinv = [np.linalg.inv(Sj) for Sj in sc.S]
    except np.linalg.LinAlgError as exc:
        raise VerificationError(f"certificate: cannot balance with it ({exc})") from exc
    work = _apply_scaling(msys, sc)
    cert_s = BoundCertificate(X=sc.T.T @ certificate.X @ sc.T,
                              D=tuple(Si.T @ Dj @ Si for Si, Dj in zip(Sinv, certificate.D)),
                              G=tuple(Si.T @ Gj @ Si for Si, Gj in zip(Sinv, certificate.G)),
                              block_parameters=certificate.block_parameters)
    gamma, lam = verify_certificate(work, cert_s, margin=margin)
    stats = SolverStats(solver="numpy (given certificate)", status="optimal", iterations=0,
                        solve_time=0.0, setup_time=0.0, objective=gamma)
    return L2Bound(gamma=gamma, certificate=certificate, max_eigenvalue=lam, margin=margin, solver=stats,
                   wall_time=time.perf_counter() - t0)


def certificate_arrays(certificate: BoundCertificate) -> dict[str, np.ndarray]:
    """The certificate as named arrays (for ``numpy.savez``); inverse: :func:`certificate_from_arrays`."""
    out = {"X": certificate.X, "block_parameters": np.array(certificate.block_parameters, dtype=str)}
    for j, (Dj, Gj) in enumerate(zip(certificate.D, certificate.G)):
        out[f"D_{j}"], out[f"G_{j}"] = Dj, Gj
    return out


def certificate_from_arrays(arrays) -> BoundCertificate:
    """:class:`BoundCertificate` from the arrays of :func:`certificate_arrays` (``VerificationError`` if malformed)."""
    try:
        names = tuple(str(n) for n in np.atleast_1d(arrays["block_parameters"])) if np.asarray(arrays["block_parameters"]).size else ()
        X = np.asarray(arrays["X"], dtype=float)
        D = tuple(np.asarray(arrays[f"D_{j}"], dtype=float) for j in range(len(names)))
        G = tuple(np.asarray(arrays[f"G_{j}"], dtype=float) for j in range(len(names)))
    except (KeyError, ValueError, TypeError) as exc:
        raise VerificationError(f"certificate: malformed stored certificate ({exc})") from exc
    if X.ndim != 2 or X.shape[0] != X.shape[1] or any(M.ndim != 2 or M.shape[0] != M.shape[1] for M in D + G):
        raise VerificationError("certificate: stored matrices are not square")
    if not all(np.all(np.isfinite(M)) for M in (X,) + D + G):
        raise VerificationError("certificate: stored matrices are not finite")
    return BoundCertificate(X=X, D=D, G=G, block_parameters=names)


# ---------------------------------------------------------------------- frozen-parameter tools
def parameter_grid(sys: LFTSystem, *, points_per_parameter: int = 21, max_points: int = 2000,
                   seed: int = 0) -> np.ndarray:
    """Physical parameter points: the full product grid if it has at most ``max_points`` points,
    else all vertices (when few enough) plus seeded uniform random points. Shape (n_points, n_rho).
    """
    k = sys.n_parameters
    if k == 0:
        return np.zeros((1, 0))
    n = int(points_per_parameter)
    if n < 2:
        raise ModelValidationError(f"points_per_parameter must be at least 2, got {n}")
    if n ** k <= max_points:
        axes = [p.grid(n) for p in sys.parameters]
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)
    rng = np.random.default_rng(seed)
    pts = []
    if 2 ** k <= max_points // 2:
        corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * k, indexing="ij")).reshape(k, -1).T
        pts.append(corners)
    n_rand = max_points - sum(len(p) for p in pts)
    pts.append(rng.uniform(-1.0, 1.0, size=(n_rand, k)))
    delta = np.vstack(pts)
    return np.stack([p.denormalise(delta[:, j]) for j, p in enumerate(sys.parameters)], axis=1)


@dataclass(frozen=True, eq=False)
class FrozenNorms:
    """Frozen-parameter H-infinity norms on a grid."""

    rho: np.ndarray
    values: np.ndarray
    peak_frequencies: np.ndarray

    @property
    def max(self) -> float:
        return float(np.max(self.values))

    @property
    def argmax(self) -> np.ndarray:
        return self.rho[int(np.argmax(self.values))]

    def to_dict(self) -> dict:
        return {"max": self.max, "argmax": self.argmax.tolist(), "n_points": int(len(self.values))}


def frozen_hinf_grid(sys: LFTSystem, rho_grid: np.ndarray | None = None, *, points_per_parameter: int = 21,
                     max_points: int = 2000) -> FrozenNorms:
    """H-infinity norm of the frozen LTI model at each grid point (python-control ``linfnorm``, slycot).

    The maximum is a lower bound of the induced L2 norm of the LPV system. Raises
    :class:`UnstableSystemError` if a frozen model is unstable.
    """
    import control

    grid = parameter_grid(sys, points_per_parameter=points_per_parameter, max_points=max_points) if rho_grid is None else np.atleast_2d(np.asarray(rho_grid, dtype=float))
    vals, freqs = [], []
    for rho in grid:
        A, B, C, D = sys.frozen_matrices(rho)
        if A.size and np.max(np.linalg.eigvals(A).real) >= 0:
            raise UnstableSystemError(f"frozen model at rho={np.round(rho, 6).tolist()} is unstable")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gpeak, fpeak = control.linfnorm(control.ss(A, B, C, D))
        vals.append(float(gpeak))
        freqs.append(float(fpeak))
    return FrozenNorms(rho=grid, values=np.array(vals), peak_frequencies=np.array(freqs))


def frozen_sigma(sys: LFTSystem, rho_grid: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Singular values of the frozen frequency response, shape (n_rho_points, n_omega, min(ny, nu))."""
    omega = np.asarray(omega, dtype=float)
    grid = np.atleast_2d(np.asarray(rho_grid, dtype=float))
    out = np.empty((len(grid), len(omega), min(sys.ny, sys.nu)))
    for i, rho in enumerate(grid):
        A, B, C, D = sys.frozen_matrices(rho)
        # Hessenberg-free direct solves are fine at these sizes
        eye = np.eye(A.shape[0])
        for k, w in enumerate(omega):
            H = D + C @ np.linalg.solve(1j * w * eye - A, B) if A.size else D.astype(complex)
            out[i, k] = np.linalg.svd(H, compute_uv=False)
    return out


def frozen_step(sys: LFTSystem, rho_grid: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Step responses (input 0 to output 0 for SISO; all pairs otherwise) at frozen parameters.

    Returns an array of shape (n_rho_points, ny, nu, len(t)), computed exactly by the matrix
    exponential on the given (uniform) time grid.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) < 2 or not np.allclose(np.diff(t), t[1] - t[0]) or t[0] != 0.0:
        raise ModelValidationError("frozen_step: t must be a uniform grid starting at 0")
    h = t[1] - t[0]
    grid = np.atleast_2d(np.asarray(rho_grid, dtype=float))
    out = np.empty((len(grid), sys.ny, sys.nu, len(t)))
    for i, rho in enumerate(grid):
        A, B, C, D = sys.frozen_matrices(rho)
        n = A.shape[0]
        aug = np.zeros((n + sys.nu, n + sys.nu))
        aug[:n, :n] = A
        aug[:n, n:] = B
        Phi = sla.expm(aug * h)
        Ad, Bd = Phi[:n, :n], Phi[:n, n:]
        for j in range(sys.nu):
            x = np.zeros(n)
            for k in range(len(t)):
                out[i, :, j, k] = C @ x + D[:, j]
                x = Ad @ x + Bd[:, j]
    return out


def hankel_singular_values_grid(sys: LFTSystem, rho_grid: np.ndarray) -> np.ndarray:
    """Hankel singular values of the frozen models, shape (n_points, nx), descending."""
    import control

    grid = np.atleast_2d(np.asarray(rho_grid, dtype=float))
    out = []
    for rho in grid:
        out.append(np.sort(np.asarray(control.hsvd(sys.freeze(rho))))[::-1])
    return np.array(out)
