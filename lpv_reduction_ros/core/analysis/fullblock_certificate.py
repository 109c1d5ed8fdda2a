"""Full-block S-procedure certificates of the induced-L2 bound and their verification in numpy.

A full-block multiplier ``Pi = [[Q, S], [S', R]]`` (``q x q`` blocks, ``Q = Q'``, ``R = R'``, ``S``
any matrix) acts on ``[w; v]`` (``w = Delta v``). It is admissible for the parameter box when

- the vertex conditions hold: ``V(delta) = Delta' Q Delta + Delta' S + S' Delta + R >= 0`` at every
  vertex ``delta in {-1, 1}^k`` of the normalised box (``Delta = blkdiag(delta_j I_{r_j})``), and
- partial convexity holds: ``Q_jj <= 0`` for the diagonal block of every parameter ``j``.

Then ``V(delta) >= 0`` on the whole box: for fixed ``v``, ``v' V(delta) v`` is a quadratic in each
``delta_j`` alone with leading coefficient ``v_j' Q_jj v_j <= 0``, hence concave in each coordinate,
so its minimum over the box is attained at a vertex. Along trajectories ``[w; v]' Pi [w; v] >= 0``
and the bound LMI (module :mod:`.certificate` with the D/G term replaced)::

    M = [[A'X + XA, X Bc], [Bc'X, 0]] + Lw' Q Lw + Lw' S Lv + Lv' S' Lw + Lv' R Lv - gamma Lu' Lu
    F(gamma) = [[M, Ly'], [Ly, -gamma I]]  <  0

certifies ``||y|| <= gamma ||u||`` for every ``delta(t)`` in the box (Scherer's full-block
S-procedure with a constant ``X``). D/G multipliers are the special case ``Q = -D``, ``S = G``,
``R = D`` (block diagonal, ``V = (1 - delta_j^2) D_j``), so the full-block bound is never higher.

Verification (:func:`verify_full_block`): ``X`` positive definite with the margin; the multiplier
conditions hold up to a tolerance relative to ``||Pi||``; the remaining (rounding-size) violations
are removed exactly by ``Q_jj -> Q_jj - t_j I, R_jj -> R_jj + t_j I`` (which leaves ``V`` unchanged
at every vertex) and ``R -> R + s I``, and the LMI of the repaired multiplier is bisected in gamma
with the margin like every other certificate (:func:`.certificate.bisect_gamma`). The certificate
returned is the repaired one.

Sums of pieces (``coupling="pairs"``): ``Pi = sum_g T_g' Pi_g T_g`` with one piece ``Pi_g`` per group
``g`` of parameters (consecutive pairs ``(j, j + 1)``; the one parameter when ``n_rho = 1``), ``T_g``
selecting the group's channels. Each piece satisfies the two conditions above for its own
parameters (``2^|g|`` vertices, ``Q_jj <= 0``), so each is nonnegative on the box and so is the sum:
the multiplier couples neighbouring parameters like ``"banded"`` does, but its admissibility costs
``4 (n_rho - 1)`` small vertex conditions instead of ``2^n_rho`` large ones (no limit on ``n_rho``).
The pieces are kept in the certificate (:class:`MultiplierPiece`) and verified one by one, each
repaired as above; ``Q, S, R`` of the verified certificate are the sums of the repaired pieces.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np

from ..errors import ModelValidationError, VerificationError
from ..lft import LFTSystem
from ..linalg import psd_sqrt, sym
import scipy.linalg as sla

from .certificate import VERIFY_MARGIN, L2Bound, Scaling, SolverStats, apply_scaling, bisect_gamma, lmi_parts

__all__ = ["FullBlockCertificate", "MultiplierPiece", "COUPLINGS", "piece_groups", "MAX_FULL_BLOCK_VERTICES",
           "MULTIPLIER_REPAIR_TOL", "box_vertices",
           "full_block_lmi_parts", "verify_full_block", "coupling_mask", "pieces_sum", "MAX_PIECE_PARAMETERS",
           "balancing", "scale_certificate", "dg_as_full_block", "full_block_bound_from_certificate", "vertex_eigenvalues"]

#: ``coupling="full"`` checks every vertex of the box: at most this many (``n_rho <= 10``).
MAX_FULL_BLOCK_VERTICES = 1024
#: A piece of a ``"pairs"`` certificate acts on at most this many parameters (``2^k`` vertex conditions each).
MAX_PIECE_PARAMETERS = 4
#: Violations of the multiplier conditions up to this fraction of ``||Pi||_2`` are repaired
#: exactly (solver tolerance); larger ones fail the verification.
MULTIPLIER_REPAIR_TOL = 1e-7
#: ``"full"``: Q, S, R full (couplings between all parameters; 2^n_rho vertex conditions).
#: ``"banded"``: couplings only between neighbouring parameters (``|i - j| <= 1`` in parameter
#: order; 2^n_rho vertex conditions, fewer unknowns). ``"block-diagonal"``: one full block per
#: parameter (2 n_rho vertex conditions).
#: ``"pairs"``: a sum of pieces, one per pair of neighbouring parameters, each admissible on its own
#: (module docstring; couplings as ``"banded"``, ``4 (n_rho - 1)`` vertex conditions of pair size).
COUPLINGS = ("full", "banded", "block-diagonal", "pairs")


def coupling_mask(coupling: str, k: int) -> np.ndarray:
    """``k x k`` booleans: which parameter pairs ``(i, j)`` the multiplier may couple."""
    i, j = np.indices((k, k))
    return {"full": np.ones((k, k), dtype=bool), "banded": np.abs(i - j) <= 1, "block-diagonal": i == j,
            "pairs": np.abs(i - j) <= 1}[coupling]


def piece_groups(k: int) -> tuple[tuple[int, ...], ...]:
    """The parameter groups of ``coupling="pairs"``: ``(j, j + 1)`` for neighbours; ``(0,)`` for one parameter."""
    if k == 1:
        return ((0,),)
    return tuple((j, j + 1) for j in range(k - 1))


@dataclass(frozen=True, eq=False)
class MultiplierPiece:
    """One piece of a ``"pairs"`` multiplier: ``[[Q, S], [S', R]]`` on the channels of ``parameters``.

    ``parameters`` are block indices (parameter order); ``Q``, ``S``, ``R`` are square of the size
    of those blocks' channels together, in channel order.
    """

    parameters: tuple[int, ...]
    Q: np.ndarray
    S: np.ndarray
    R: np.ndarray


def _piece_channels(piece: MultiplierPiece, offsets: np.ndarray) -> np.ndarray:
    return np.concatenate([np.arange(offsets[j], offsets[j + 1]) for j in piece.parameters]).astype(int)


def pieces_sum(pieces: tuple[MultiplierPiece, ...], sizes: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Q, S, R)`` of the sum of ``pieces`` (each embedded at its channels)."""
    q = int(sum(sizes))
    offsets = np.cumsum((0,) + tuple(sizes))
    Q, S, R = np.zeros((q, q)), np.zeros((q, q)), np.zeros((q, q))
    for p in pieces:
        ix = np.ix_(*(2 * (_piece_channels(p, offsets),)))
        Q[ix] += p.Q
        S[ix] += p.S
        R[ix] += p.R
    return Q, S, R


@dataclass(frozen=True, eq=False)
class FullBlockCertificate:
    """A full-block certificate ``(X, Q, S, R)`` for the merged-block system (blocks in parameter order).

    ``repair`` records the exact repair applied by the verification (``t`` per parameter, ``s``);
    ``source`` says where the multiplier came from (the full-block SDP or a D/G certificate).
    """

    X: np.ndarray
    Q: np.ndarray
    S: np.ndarray
    R: np.ndarray
    block_parameters: tuple[str, ...]
    block_sizes: tuple[int, ...]
    coupling: str
    source: str = "full-block SDP"
    repair: tuple[float, ...] = ()
    #: ``coupling="pairs"``: the pieces whose sum is ``(Q, S, R)``; empty for the other couplings.
    pieces: tuple[MultiplierPiece, ...] = ()

    def Pi(self) -> np.ndarray:
        return np.block([[self.Q, self.S], [self.S.T, self.R]])

    def summary(self) -> dict:
        """Scalars that describe the certificate (for result files and documents)."""
        ex = np.linalg.eigvalsh(sym(self.X))
        off = _off_block_norm(self.Pi(), self.block_sizes)
        return {"multipliers": "full-block", "coupling": self.coupling, "source": self.source,
                "X_min_eig": float(ex[0]), "X_max_eig": float(ex[-1]), "X_cond": float(ex[-1] / ex[0]),
                "blocks": list(self.block_parameters), "Pi_norm": float(np.linalg.norm(self.Pi(), 2)),
                "Pi_between_parameters_norm": off, "repair": list(self.repair), "pieces": len(self.pieces)}


def _off_block_norm(Pi: np.ndarray, sizes: tuple[int, ...], allowed: np.ndarray | None = None) -> float:
    """Frobenius norm of the entries of ``Pi`` that couple different parameters (``allowed``: the
    parameter pairs not counted, default the diagonal)."""
    q = sum(sizes)
    if not q:
        return 0.0
    allowed = np.eye(len(sizes), dtype=bool) if allowed is None else allowed
    owner = np.repeat(np.arange(len(sizes)), sizes)
    mask = np.tile(~allowed[np.ix_(owner, owner)], (2, 2))
    return float(np.linalg.norm(Pi[mask]))


def box_vertices(k: int, *, limit: int = MAX_FULL_BLOCK_VERTICES) -> np.ndarray:
    """The ``2^k`` vertices of ``[-1, 1]^k`` (rows); ModelValidationError above ``limit``."""
    if 2 ** k > limit:
        raise ModelValidationError(f"multipliers: full-block coupling needs 2^{k} = {2 ** k} vertex conditions, above the "
                                   f"limit {limit} (n_rho <= {int(np.log2(limit))}); use 'full-block-diagonal' or 'dg'")
    return np.array(list(itertools.product((-1.0, 1.0), repeat=k)), dtype=float).reshape(2 ** k, k)


def vertex_eigenvalues(Q: np.ndarray, S: np.ndarray, R: np.ndarray, sizes: tuple[int, ...], vertices: np.ndarray) -> np.ndarray:
    """Smallest eigenvalue of ``V(delta)`` at each row of ``vertices`` (one sign per parameter block)."""
    out = np.empty(len(vertices))
    for start in range(0, len(vertices), 128):
        d = np.repeat(vertices[start:start + 128], sizes, axis=1)  # (m, q) channel signs
        V = d[:, :, None] * d[:, None, :] * Q + d[:, :, None] * S + (d[:, :, None] * S).transpose(0, 2, 1) + R
        out[start:start + 128] = np.linalg.eigvalsh(0.5 * (V + V.transpose(0, 2, 1)))[:, 0]
    return out


def full_block_lmi_parts(sys: LFTSystem, X: np.ndarray, Q: np.ndarray, S: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``F0`` and ``E`` with ``F(gamma) = F0 - gamma E`` for a full-block multiplier (module docstring)."""
    q = sys.nw
    F0, E = lmi_parts(sys, X, np.zeros((q, q)), np.zeros((q, q)))
    if q:
        nx, nu = sys.nx, sys.nu
        Lw = np.hstack([np.zeros((q, nx)), np.eye(q), np.zeros((q, nu))])
        Lv = np.hstack([sys.Cv, sys.Dvw, sys.Dvu])
        T = np.vstack([Lw, Lv])
        n = nx + q + nu
        F0[:n, :n] += sym(T.T @ np.block([[Q, S], [S.T, R]]) @ T)
    return F0, E


def _check_shapes(sys: LFTSystem, cert: FullBlockCertificate) -> None:
    names = tuple(b.parameter for b in sys.blocks)
    sizes = tuple(b.size for b in sys.blocks)
    q = sys.nw
    if (cert.X.shape != (sys.nx, sys.nx) or tuple(cert.block_parameters) != names or tuple(cert.block_sizes) != sizes
            or any(M.shape != (q, q) for M in (cert.Q, cert.S, cert.R)) or cert.coupling not in COUPLINGS):
        raise VerificationError("certificate: its sizes, block parameters or coupling do not match the system")
    if not all(np.all(np.isfinite(M)) for M in (cert.X, cert.Q, cert.S, cert.R)):
        raise VerificationError("certificate: its matrices are not finite")
    if cert.pieces and cert.coupling != "pairs":
        raise VerificationError(f"certificate: a {cert.coupling!r} certificate has pieces (only 'pairs' has)")
    for p in cert.pieces:
        idx = tuple(p.parameters)
        if (not idx or len(idx) > MAX_PIECE_PARAMETERS or list(idx) != sorted(set(idx))
                or not all(isinstance(j, (int, np.integer)) and 0 <= j < len(sizes) for j in idx)):
            raise VerificationError(f"certificate: a piece's parameters {idx!r} are not distinct block indices in order "
                                    f"(at most {MAX_PIECE_PARAMETERS})")
        m = sum(sizes[j] for j in idx)
        if any(np.shape(M) != (m, m) for M in (p.Q, p.S, p.R)) or not all(np.all(np.isfinite(M)) for M in (p.Q, p.S, p.R)):
            raise VerificationError(f"certificate: the piece on blocks {list(idx)} does not have finite {m} x {m} matrices")


def _verify_whole(Q: np.ndarray, S: np.ndarray, R: np.ndarray, cert: FullBlockCertificate, *, q: int, scale: float,
                  repair_tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[float, ...]]:
    """The multiplier conditions of ``(Q, S, R)`` as one multiplier; the repaired ``(Q, S, R)`` and ``(t_j..., s)``."""
    sizes = tuple(cert.block_sizes)
    rounding = 100.0 * max(q, 1) * np.finfo(float).eps * scale
    offsets = np.cumsum((0,) + sizes)
    ts = []
    for j, name in enumerate(cert.block_parameters):
        sl = slice(offsets[j], offsets[j + 1])
        qmax = float(np.linalg.eigvalsh(Q[sl, sl])[-1])
        if qmax > repair_tol * scale:
            raise VerificationError(f"certificate: partial convexity fails: Q block of parameter {name!r} has eigenvalue {qmax:.3e} > 0")
        t = max(qmax + rounding, 0.0)
        Q[sl, sl] -= t * np.eye(sizes[j])
        R[sl, sl] += t * np.eye(sizes[j])
        ts.append(t)
    if q == 0:  # no parameters: no multiplier, nothing to check or repair
        vertices, lam = None, np.zeros(0)
    elif cert.coupling != "block-diagonal":
        vertices = box_vertices(len(sizes))
        lam = vertex_eigenvalues(Q, S, R, sizes, vertices)
    else:  # block diagonal: V(delta) is block diagonal, its vertices are delta_j = +-1 per block
        lam = np.array([min(float(np.linalg.eigvalsh(sym(Q[sl, sl] + d * (S[sl, sl] + S[sl, sl].T) + R[sl, sl]))[0]) for d in (-1.0, 1.0))
                        for sl in (slice(offsets[j], offsets[j + 1]) for j in range(len(sizes)))])
        vertices = None
    k = int(np.argmin(lam)) if lam.size else 0
    vmin = float(lam[k]) if lam.size else 0.0
    if vmin < -repair_tol * scale:
        where = (f"vertex delta = {vertices[k].astype(int).tolist()}" if vertices is not None
                 else f"parameter {cert.block_parameters[k]!r}")
        raise VerificationError(f"certificate: vertex condition fails at {where} (smallest eigenvalue {vmin:.3e})")
    s = max(-vmin, 0.0) + rounding if q else 0.0
    return Q, S, R + s * np.eye(q), tuple(ts) + (s,)


def _verify_pieces(cert: FullBlockCertificate, *, scale: float,
                   repair_tol: float) -> tuple[tuple[MultiplierPiece, ...], tuple[float, ...]]:
    """Each piece of a ``"pairs"`` certificate admissible on its own parameters' box, repaired like a whole
    multiplier (``Q_jj -> Q_jj - t I, R_jj -> R_jj + t I``, ``R -> R + s I`` per piece); their sum must be
    the certificate's ``(Q, S, R)`` (relative ``1e-9``). Returns the repaired pieces and every ``t``, ``s``."""
    sizes = tuple(cert.block_sizes)
    k = len(sizes)
    if not cert.pieces and k:
        raise VerificationError("certificate: a 'pairs' certificate has no pieces")
    Qs, Ss, Rs = pieces_sum(cert.pieces, sizes)
    total = max(scale, 1.0)
    for name, whole_m, summed in (("Q", cert.Q, Qs), ("S", cert.S, Ss), ("R", cert.R, Rs)):
        if np.linalg.norm(np.asarray(whole_m, float) - summed) > 1e-9 * total:
            raise VerificationError(f"certificate: its {name} is not the sum of its pieces")
    repaired, repair = [], []
    for p in cert.pieces:
        psizes = tuple(sizes[j] for j in p.parameters)
        where = ", ".join(repr(cert.block_parameters[j]) for j in p.parameters)
        m = int(sum(psizes))
        rounding = 100.0 * max(m, 1) * np.finfo(float).eps * scale
        Qp, Sp, Rp = sym(p.Q), np.array(p.S, dtype=float), sym(p.R)
        lo = np.cumsum((0,) + psizes)
        for a in range(len(psizes)):
            sl = slice(lo[a], lo[a + 1])
            qmax = float(np.linalg.eigvalsh(Qp[sl, sl])[-1])
            if qmax > repair_tol * scale:
                raise VerificationError(f"certificate: partial convexity fails in the piece on {where}: Q block of "
                                        f"{cert.block_parameters[p.parameters[a]]!r} has eigenvalue {qmax:.3e} > 0")
            t = max(qmax + rounding, 0.0)
            Qp[sl, sl] -= t * np.eye(psizes[a])
            Rp[sl, sl] += t * np.eye(psizes[a])
            repair.append(t)
        vertices = box_vertices(len(psizes))
        lam = vertex_eigenvalues(Qp, Sp, Rp, psizes, vertices)
        i = int(np.argmin(lam))
        if lam[i] < -repair_tol * scale:
            raise VerificationError(f"certificate: vertex condition of the piece on {where} fails at delta = "
                                    f"{vertices[i].astype(int).tolist()} (smallest eigenvalue {lam[i]:.3e})")
        s = max(-float(lam[i]), 0.0) + rounding
        repair.append(s)
        repaired.append(MultiplierPiece(parameters=p.parameters, Q=Qp, S=Sp, R=Rp + s * np.eye(m)))
    return tuple(repaired), tuple(repair)


def verify_full_block(sys: LFTSystem, cert: FullBlockCertificate, *, gamma_hint: float | None = None,
                      margin: float = VERIFY_MARGIN, repair_tol: float = MULTIPLIER_REPAIR_TOL,
                      rel_tol: float = 1e-7) -> tuple[float, float, FullBlockCertificate]:
    """Smallest verified ``gamma`` of a full-block certificate (module docstring).

    Returns ``(gamma, max_eigenvalue_at_gamma, repaired_certificate)``. ``sys`` is the merged system.
    Raises :class:`VerificationError` if ``X`` is not positive definite with the margin, a ``Q_jj``
    or a vertex condition is violated by more than ``repair_tol * ||Pi||``, a block-diagonal
    certificate couples parameters, or no gamma makes the LMI negative definite with the margin.
    """
    _check_shapes(sys, cert)
    X = sym(cert.X)
    ex = np.linalg.eigvalsh(X)
    if not ex[0] > margin * max(ex[-1], 1e-300):
        raise VerificationError(f"certificate: X is not positive definite with margin (eigenvalues {ex[0]:.3e} .. {ex[-1]:.3e})")
    Q, S, R = sym(cert.Q), np.array(cert.S, dtype=float), sym(cert.R)
    sizes, q = tuple(cert.block_sizes), sys.nw
    if cert.coupling != "full" and _off_block_norm(np.block([[Q, S], [S.T, R]]), sizes, coupling_mask(cert.coupling, len(sizes))) != 0.0:
        raise VerificationError(f"certificate: a {cert.coupling} full-block multiplier couples different parameters outside its pattern")
    scale = max(1.0, float(np.linalg.norm(np.block([[Q, S], [S.T, R]]), 2))) if q else 1.0
    if cert.coupling == "pairs":
        pieces, repair = _verify_pieces(cert, scale=scale, repair_tol=repair_tol)
        Q, S, R = pieces_sum(pieces, sizes)
    else:
        pieces = ()
        Q, S, R, repair = _verify_whole(Q, S, R, cert, q=q, scale=scale, repair_tol=repair_tol)
    F0, E = full_block_lmi_parts(sys, X, Q, S, R)
    gamma, lam_max = bisect_gamma(F0, E, gamma_hint=gamma_hint, margin=margin, rel_tol=rel_tol)
    repaired = FullBlockCertificate(X=X, Q=Q, S=S, R=R, block_parameters=cert.block_parameters, block_sizes=sizes,
                                    coupling=cert.coupling, source=cert.source, repair=repair, pieces=pieces)
    return gamma, lam_max, repaired


def full_block_bound_from_certificate(sys: LFTSystem, cert: FullBlockCertificate, *, margin: float = VERIFY_MARGIN) -> L2Bound:
    """The verified bound a full-block certificate proves for ``sys`` (numpy only, no SDP).

    Verified (:func:`verify_full_block`) in the coordinates the certificate balances (``x -> X^{1/2} x``,
    ``(v, w) -> P_j^{1/2} (v, w)`` with ``P_j = (R_jj - Q_jj) / 2``), where relative margins are
    meaningful, and, when that fails (``P_j`` can be ill-conditioned for a full-block multiplier),
    with ``X`` balanced only or in the given coordinates; the multiplier conditions and the LMI are
    invariant under these congruences, so each passing check proves its bound (the lowest is returned).
    """
    t0 = time.perf_counter()
    msys = sys.merged()
    _check_shapes(msys, cert)
    ex = np.linalg.eigvalsh(sym(cert.X))
    if not ex[0] > margin * max(ex[-1], 1e-300):  # checked here too: balancing with an indefinite X is meaningless
        raise VerificationError(f"certificate: X is not positive definite with margin (eigenvalues {ex[0]:.3e} .. {ex[-1]:.3e})")
    # Candidate coordinates (the congruences leave the conditions invariant; relative margins are
    # meaningful only where the certificate is balanced): X and the channels balanced, X only, none.
    # Any candidate that verifies proves its bound; the lowest is reported.
    candidates = []
    for make in (lambda: balancing(msys, cert), lambda: Scaling(T=np.linalg.inv(psd_sqrt(cert.X, floor_rel=1e-9)),
                                                                S=[np.eye(r) for r in cert.block_sizes]),
                 lambda: Scaling(T=np.eye(msys.nx), S=[np.eye(r) for r in cert.block_sizes])):
        try:
            candidates.append(make())
        except np.linalg.LinAlgError:
            continue
    best, first_error = None, None
    for sc in candidates:
        try:
            gamma, lam, repaired = verify_full_block(apply_scaling(msys, sc), scale_certificate(cert, sc, inverse=True),
                                                     margin=margin)
        except (VerificationError, np.linalg.LinAlgError) as exc:
            first_error = first_error or exc
            continue
        if best is None or gamma < best[0]:
            best = (gamma, lam, scale_certificate(repaired, sc))
    if best is None:
        raise VerificationError(str(first_error)) from first_error
    gamma, lam, repaired = best
    stats = SolverStats(solver="numpy (given full-block certificate)", status="optimal", iterations=0,
                        solve_time=0.0, setup_time=0.0, objective=gamma)
    return L2Bound(gamma=gamma, certificate=repaired, max_eigenvalue=lam, margin=margin,
                   solver=stats, wall_time=time.perf_counter() - t0)


def dg_as_full_block(X: np.ndarray, D: np.ndarray, G: np.ndarray, names: tuple[str, ...], sizes: tuple[int, ...],
                     coupling: str) -> FullBlockCertificate:
    """The D/G certificate as a full-block one: ``Q = -D``, ``S = G``, ``R = D`` (for ``"pairs"`` each
    parameter's block in the first piece that contains it)."""
    Q, S, R = -sym(D), 0.5 * (G - G.T), sym(D)
    pieces = []
    if coupling == "pairs":
        offsets = np.cumsum((0,) + tuple(sizes))
        owner = {}
        for g in piece_groups(len(sizes)):
            for j in g:
                owner.setdefault(j, g)
        for g in piece_groups(len(sizes)):
            ch = np.concatenate([np.arange(offsets[j], offsets[j + 1]) for j in g]).astype(int)
            keep = np.concatenate([np.full(sizes[j], owner[j] == g) for j in g])
            mask = np.outer(keep, keep)
            pieces.append(MultiplierPiece(parameters=g, Q=np.where(mask, Q[np.ix_(ch, ch)], 0.0),
                                          S=np.where(mask, S[np.ix_(ch, ch)], 0.0), R=np.where(mask, R[np.ix_(ch, ch)], 0.0)))
    return FullBlockCertificate(X=X, Q=Q, S=S, R=R, block_parameters=names, block_sizes=sizes,
                                coupling=coupling, source="D/G certificate", pieces=tuple(pieces))


def channel_scaling(cert: FullBlockCertificate) -> list[np.ndarray]:
    """Per parameter, ``P_j^{1/2}`` with ``P_j = (R_jj - Q_jj) / 2`` (``D_j`` for a D/G multiplier)."""
    offsets = np.cumsum((0,) + tuple(cert.block_sizes))
    out = []
    for j in range(len(cert.block_sizes)):
        sl = slice(offsets[j], offsets[j + 1])
        out.append(psd_sqrt(0.5 * (cert.R[sl, sl] - cert.Q[sl, sl]), floor_rel=1e-9))
    return out


def balancing(msys: LFTSystem, cert: FullBlockCertificate) -> Scaling:
    """Coordinates in which ``cert`` has ``X = I`` and ``(R_jj - Q_jj) / 2 = I`` (``LinAlgError`` if impossible)."""
    return Scaling(T=np.linalg.inv(psd_sqrt(cert.X, floor_rel=1e-9)), S=channel_scaling(cert))


def scale_certificate(cert: FullBlockCertificate, sc: Scaling, *, inverse: bool = False) -> FullBlockCertificate:
    """A certificate of the system in the coordinates ``sc`` (``x = T x~``, ``(v, w)~ = S (v, w)``) mapped back to
    the original coordinates; ``inverse=True``: an original certificate mapped into the coordinates ``sc``."""
    Sm = sla.block_diag(*sc.S) if sc.S else np.zeros((0, 0))
    if inverse:
        Tm, Sm = sc.T, (np.linalg.inv(Sm) if Sm.size else Sm)
    else:
        Tm = np.linalg.inv(sc.T)
    X = sym(Tm.T @ cert.X @ Tm)
    offsets = np.cumsum((0,) + tuple(cert.block_sizes))
    pieces = []
    for p in cert.pieces:  # Sm is block diagonal per parameter: a piece maps by its own channels' blocks
        ch = _piece_channels(p, offsets)
        Sp = Sm[np.ix_(ch, ch)]
        pieces.append(MultiplierPiece(parameters=p.parameters, Q=sym(Sp.T @ p.Q @ Sp), S=Sp.T @ p.S @ Sp, R=sym(Sp.T @ p.R @ Sp)))
    return FullBlockCertificate(X=X, Q=sym(Sm.T @ cert.Q @ Sm), S=Sm.T @ cert.S @ Sm, R=sym(Sm.T @ cert.R @ Sm),
                                block_parameters=cert.block_parameters, block_sizes=cert.block_sizes,
                                coupling=cert.coupling, source=cert.source, repair=cert.repair, pieces=tuple(pieces))
