"""Automatic scaling of an LFT model before the reduction's SDPs, and certification with a retry in it.

A badly scaled model (an input gain of 1000, states in units a million apart) can make Clarabel
fail outright or return a solution that misses the numpy check by rounding. The reduction's
problems are invariant, exactly, under

- a diagonal state scaling ``x = T x~`` and a diagonal scaling of the Delta channels
  (``(v~, w~) = S (v, w)``; diagonal, so it commutes with every ``Delta``): a similarity;
- a scalar input gain ``u = a u~`` and a scalar output gain ``y~ = b y``: every induced-L2 bound and
  every balanced-truncation singular value is multiplied by ``a b`` (per-channel input or output
  weights would change the norm, so they are not used).

:func:`equilibrate` chooses them (powers of two, so applying them is exact in floating point) by
Osborne's iteration on the system matrix (each state's and each channel's row and column norms
equalised), then ``a`` and ``b`` so that the input columns and output rows weigh like the rest.
A model whose factors are all within :data:`WELL_SCALED` (a factor 8) is left as it is.

:func:`certified_bound_scaled` is :func:`~lpv_reduction_ros.core.analysis.certified_l2_bound` solved
in these coordinates (for a badly scaled system), retried in the original ones if that fails: the
certificate of the scaled system is mapped back exactly (states and channels by the similarity,
``X, D, G`` times ``a / b``, ``gamma`` divided by ``a b``) and verified again in numpy on the
original system. Where rounding in the badly scaled original coordinates hides the margin, the
verification in the scaled coordinates stands: their data are the original's times powers of two,
computed exactly, so that check is one of the original LMI under an exact congruence (the solver
status then says :data:`EQUILIBRATED_NOTE`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..analysis import L2Bound, bound_from_certificate, certified_l2_bound
from ..analysis.certificate import BoundCertificate
from ..errors import SolverError, VerificationError
from ..lft import LFTSystem

__all__ = ["ModelScaling", "equilibrate", "certified_bound_scaled", "WELL_SCALED", "OSBORNE_SWEEPS"]

#: Factors (powers of two) within ``[1 / WELL_SCALED, WELL_SCALED]`` count as well scaled.
WELL_SCALED = 8.0
#: Appended to the solver status of a bound verified in the equilibrated coordinates only.
EQUILIBRATED_NOTE = "verified in power-of-two equilibrated coordinates"
#: Sweeps of Osborne's iteration.
OSBORNE_SWEEPS = 12


@dataclass(frozen=True, eq=False)
class ModelScaling:
    """``x = diag(t) x~``, ``(v~, w~) = diag(s) (v, w)``, ``u = a u~``, ``y~ = b y``."""

    t: np.ndarray
    s: np.ndarray
    a: float
    b: float

    @property
    def gain(self) -> float:
        """``a b``: the factor of every induced-L2 bound of the scaled system."""
        return self.a * self.b

    def is_identity(self) -> bool:
        return bool(np.all(self.t == 1.0) and np.all(self.s == 1.0) and self.a == 1.0 and self.b == 1.0)

    def apply(self, sys: LFTSystem) -> LFTSystem:
        """The scaled system (``sys`` merged, as :func:`equilibrate` saw it)."""
        sv = self.s
        Ti, Si = 1.0 / self.t, 1.0 / sv
        a, b = self.a, self.b
        return sys.replace(A=Ti[:, None] * sys.A * self.t[None, :], Bw=Ti[:, None] * sys.Bw * Si[None, :],
                           Bu=Ti[:, None] * sys.Bu * a, Cv=sv[:, None] * sys.Cv * self.t[None, :],
                           Dvw=sv[:, None] * sys.Dvw * Si[None, :], Dvu=sv[:, None] * sys.Dvu * a,
                           Cy=b * sys.Cy * self.t[None, :], Dyw=b * sys.Dyw * Si[None, :], Dyu=(a * b) * sys.Dyu)

    def unscale_certificate(self, sys: LFTSystem, cert: BoundCertificate) -> BoundCertificate:
        """The certificate of ``sys`` (merged) from one of ``self.apply(sys)``, gamma divided by :attr:`gain`."""
        k2 = self.a / self.b
        Ti = 1.0 / self.t
        X = k2 * (Ti[:, None] * cert.X * Ti[None, :])
        offs = np.cumsum([0] + [Dj.shape[0] for Dj in cert.D])
        D, G = [], []
        for j, (Dj, Gj) in enumerate(zip(cert.D, cert.G)):
            sj = self.s[offs[j]:offs[j + 1]]
            D.append(k2 * np.outer(sj, sj) * Dj)
            G.append(k2 * np.outer(sj, sj) * Gj)
        return BoundCertificate(X=0.5 * (X + X.T), D=tuple(D), G=tuple(G), block_parameters=cert.block_parameters)


    def scale_certificate(self, sys: LFTSystem, cert: BoundCertificate) -> BoundCertificate:
        """The inverse of :meth:`unscale_certificate`: a certificate of ``sys`` for ``self.apply(sys)``."""
        k2 = self.b / self.a
        X = k2 * (self.t[:, None] * cert.X * self.t[None, :])
        offs = np.cumsum([0] + [Dj.shape[0] for Dj in cert.D])
        inv = [1.0 / np.outer(self.s[offs[j]:offs[j + 1]], self.s[offs[j]:offs[j + 1]]) for j in range(len(cert.D))]
        return BoundCertificate(X=0.5 * (X + X.T), D=tuple(k2 * w * Dj for w, Dj in zip(inv, cert.D)),
                                G=tuple(k2 * w * Gj for w, Gj in zip(inv, cert.G)), block_parameters=cert.block_parameters)


    def unscale_gramians(self, m: LFTSystem, g):
        """The structured Gramians of merged ``m`` from those of ``self.apply(m)`` (exact congruences).

        ``P = T P~ T' / a^2``, ``P_j = S_j^-1 P~_j S_j^-1 / a^2``, ``Q = T^-1 Q~ T^-1 / b^2``,
        ``Q_j = S_j Q~_j S_j / b^2`` (``T``, ``S`` diagonal); the solver statuses say "(equilibrated)".
        """
        from dataclasses import replace as _replace

        tt, sa, sb = np.outer(self.t, self.t), self.a ** 2, self.b ** 2
        offs = np.cumsum([0] + [b.size for b in m.blocks])
        ss = [np.outer(self.s[offs[j]:offs[j + 1]], self.s[offs[j]:offs[j + 1]]) for j in range(len(m.blocks))]
        return _replace(g, P=g.P * tt / sa, Q=g.Q / tt / sb, Pd=tuple(v / (s2 * sa) for v, s2 in zip(g.Pd, ss)),
                        Qd=tuple(v * s2 / sb for v, s2 in zip(g.Qd, ss)),
                        solver_status=tuple(f"{st} (equilibrated)" for st in g.solver_status))


def _pow2(x: np.ndarray) -> np.ndarray:
    return np.exp2(np.round(np.log2(np.asarray(x, dtype=float))))


def equilibrate(sys: LFTSystem) -> ModelScaling:
    """Power-of-two scaling of the merged ``sys`` (module docstring); the identity if it is well scaled.

    Parameters
    ----------
    sys : LFTSystem

    Returns
    -------
    ModelScaling
        For ``sys.merged()``.
    """
    m = sys.merged()
    nx, q = m.nx, m.nw
    groups = [np.array([i]) for i in range(nx)]
    groups += [np.array([nx + i]) for i in range(q)]
    core = np.abs(np.block([[m.A, m.Bw], [m.Cv, m.Dvw]]))
    B = np.abs(np.vstack([m.Bu, m.Dvu]))
    C = np.abs(np.hstack([m.Cy, m.Dyw]))
    d = np.ones(nx + q)
    if nx + q == 0:
        return ModelScaling(t=np.ones(0), s=np.ones(0), a=1.0, b=1.0)
    for _ in range(OSBORNE_SWEEPS):
        changed = False
        for g in groups:
            Ms = core * (d[None, :] / d[:, None])
            Bs, Cs = B / d[:, None], C * d[None, :]
            own = np.zeros(nx + q, dtype=bool)
            own[g] = True
            row = np.sqrt(np.sum(Ms[np.ix_(g, ~own)] ** 2) + np.sum(Bs[g] ** 2))
            col = np.sqrt(np.sum(Ms[np.ix_(~own, g)] ** 2) + np.sum(Cs[:, g] ** 2))
            if row == 0.0 or col == 0.0:
                continue
            f = float(_pow2(np.sqrt(row / col)))
            if f != 1.0:
                d[g] *= f
                changed = True
        if not changed:
            break
    Ms = core * (d[None, :] / d[:, None])
    # root-mean-square row of the core against the root-mean-square input column and output row
    ref = max(float(np.linalg.norm(Ms)) / np.sqrt(nx + q), 1e-300)
    nb = float(np.linalg.norm(B / d[:, None])) / np.sqrt(max(m.nu, 1))
    nc = float(np.linalg.norm(C * d[None, :])) / np.sqrt(max(m.ny, 1))
    a = float(_pow2(ref / nb)) if nb > 0 else 1.0
    b = float(_pow2(ref / nc)) if nc > 0 else 1.0
    # channels: (v~, w~) = s (v, w) scales their rows by s, so s is the inverse of Osborne's factor
    t, s = d[:nx], 1.0 / d[nx:]
    factors = np.concatenate([t, s, [a, b]])
    if np.all(np.abs(np.log2(factors)) <= np.log2(WELL_SCALED)):
        return ModelScaling(t=np.ones(nx), s=np.ones(q), a=1.0, b=1.0)
    return ModelScaling(t=t, s=s, a=a, b=b)


def certified_bound_scaled(sys: LFTSystem, *, method: str = "auto") -> L2Bound:
    """:func:`~lpv_reduction_ros.core.analysis.certified_l2_bound` in equilibrated coordinates, retried.

    A well-scaled system (:func:`equilibrate` gives the identity) is certified as it is. Otherwise
    the SDP is solved for the equilibrated system first and, if that fails, for the original.
    ``method`` is the route of ``certified_l2_bound`` (``"auto"``: the SDP where it is affordable).

    Raises
    ------
    SolverError, VerificationError
        Both attempts' errors, when neither gives a verified bound.
    """
    m = sys.merged()
    sc = equilibrate(m)
    if sc.is_identity():
        return certified_l2_bound(m, method=method)
    try:
        scaled = certified_l2_bound(sc.apply(m), method=method)
    except (SolverError, VerificationError) as first:
        try:
            return certified_l2_bound(m, method=method)
        except (SolverError, VerificationError) as exc:
            raise type(exc)(f"in equilibrated coordinates: {first}; in the model's own: {exc}") from exc
    cert = sc.unscale_certificate(m, scaled.certificate)
    try:
        return bound_from_certificate(m, cert)
    except VerificationError:
        # Rounding in the badly scaled coordinates hides the margin; the scaled system's data
        # are the original's times powers of two (exact), so its numpy check is the original's
        # LMI under an exact congruence: that verification stands, gamma divided by a b (exact).
        stats = replace(scaled.solver, status=f"{scaled.solver.status}; {EQUILIBRATED_NOTE}")
        return L2Bound(gamma=scaled.gamma / sc.gain, certificate=cert, max_eigenvalue=scaled.max_eigenvalue,
                       margin=scaled.margin, solver=stats, wall_time=scaled.wall_time)
