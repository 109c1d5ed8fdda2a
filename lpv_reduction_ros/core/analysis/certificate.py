"""Certificates of the induced-L2 bound and their independent verification in numpy.

The LMI (see :mod:`.` for the statement): with ``Bc = [Bw Bu]``, ``Lv = [Cv Dvw Dvu]``,
``Lw = [0 I 0]``, ``Lu = [0 0 I]``, ``Ly = [Cy Dyw Dyu]``::

    M = [[A'X + XA, X Bc], [Bc'X, 0]] + Lv' D Lv - Lw' D Lw + Lw' G Lv + Lv' G' Lw - gamma Lu' Lu
    F(gamma) = [[M, Ly'], [Ly, -gamma I]]  <  0

Whatever produced a certificate ``(X, D_j, G_j)`` (an SDP solver, the Riccati route), the bound
that is reported is the smallest gamma at which this matrix is negative definite with a margin,
found by bisection with eigenvalues (:func:`verify_certificate`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from ..errors import VerificationError
from ..lft import LFTSystem
from ..linalg import psd_sqrt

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
def skew_basis(r: int) -> np.ndarray:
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
    F0, E = lmi_parts(sys, X, D, G)
    return F0 - gamma * E


def lmi_parts(sys: LFTSystem, X, D, G) -> tuple[np.ndarray, np.ndarray]:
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


def lmi_scale(F0: np.ndarray) -> float:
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
    F0, E = lmi_parts(sys, X, 0.5 * (Dm + Dm.T), Gm)
    return bisect_gamma(F0, E, gamma_hint=gamma_hint, margin=margin, rel_tol=rel_tol)


def bisect_gamma(F0: np.ndarray, E: np.ndarray, *, gamma_hint: float | None = None, margin: float = VERIFY_MARGIN,
                 rel_tol: float = 1e-7) -> tuple[float, float]:
    """Smallest ``gamma`` (to ``rel_tol``) with ``F0 - gamma E`` negative definite with the margin.

    The check of :func:`verify_certificate` (any multiplier class): ``lambda_max(F0 - gamma E) <=
    -max(margin * max(1, ||F0||_2), rounding)``. Returns ``(gamma, max_eigenvalue_at_gamma)``;
    :class:`VerificationError` if no gamma passes.
    """
    scale = lmi_scale(F0)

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


@dataclass
class Scaling:
    T: np.ndarray  # state transformation x = T x_tilde
    S: list[np.ndarray] = field(default_factory=list)  # channel scalings (v,w)_tilde = S_j (v,w) per block


def apply_scaling(sys: LFTSystem, sc: Scaling) -> LFTSystem:
    return sys.change_coordinates(sc.T, sla.block_diag(*sc.S) if sys.nw else np.zeros((0, 0)))


def unscale_certificate(cert: BoundCertificate, sc: Scaling) -> BoundCertificate:
    Tinv = np.linalg.inv(sc.T)
    X = Tinv.T @ cert.X @ Tinv
    D = tuple(S.T @ Dj @ S for S, Dj in zip(sc.S, cert.D))
    G = tuple(S.T @ Gj @ S for S, Gj in zip(sc.S, cert.G))
    return BoundCertificate(X=0.5 * (X + X.T), D=D, G=G, block_parameters=cert.block_parameters)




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
        sc = Scaling(T=np.linalg.inv(psd_sqrt(certificate.X, floor_rel=1e-9)),
                     S=[psd_sqrt(Dj, floor_rel=1e-9) for Dj in certificate.D])
        Sinv = [np.linalg.inv(Sj) for Sj in sc.S]
    except np.linalg.LinAlgError as exc:
        raise VerificationError(f"certificate: cannot balance with it ({exc})") from exc
    work = apply_scaling(msys, sc)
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

