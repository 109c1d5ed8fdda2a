"""The full-block S-procedure route of the certified bound: an SDP in ``(X, Q, S, R, gamma)``.

Conditions and verification: :mod:`.fullblock_certificate`. The route

1. computes the D/G bound first (the SDP route of :mod:`.sdp`); its certificate is a full-block
   certificate (``Q = -D, S = G, R = D``), so the result is never above it;
2. solves the full-block SDP in the coordinates that certificate balances (``X = I``, ``D = I``);
   with ``coupling="full"`` or ``"banded"`` the vertex conditions enter the SDP as cutting planes: a starting set
   (all vertices when there are at most :data:`ALL_VERTICES_IN_SDP`), then after each solve the
   vertices that the numpy check finds violated, until none is (every vertex is checked in numpy
   each round, and again by the verification); with ``"pairs"`` every piece's vertex conditions
   (four per pair of neighbouring parameters) are in the one SDP;
3. verifies the result in numpy (:func:`.fullblock_certificate.verify_full_block`) and reports the
   lower of the verified full-block bound and the D/G certificate verified as a full-block one.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..errors import InfeasibleError, ModelValidationError, SolverError, VerificationError
from ..lft import LFTSystem
from ..linalg import sym
from .certificate import L2Bound, Scaling, SolverStats, apply_scaling
from .fullblock_certificate import (COUPLINGS, FullBlockCertificate, MultiplierPiece, balancing, box_vertices, coupling_mask,
                                    dg_as_full_block, full_block_lmi_parts, piece_groups, pieces_sum, scale_certificate,
                                    verify_full_block, vertex_eigenvalues)

__all__ = ["full_block_bound", "ALL_VERTICES_IN_SDP", "MAX_FULL_BLOCK_UNKNOWNS", "MAX_CUT_ROUNDS"]

#: With at most this many vertices all of them are constraints of the first SDP; above, cutting planes.
ALL_VERTICES_IN_SDP = 64
#: Vertices added to the SDP per cutting-plane round (the most violated ones).
CUTS_PER_ROUND = 8
#: Cutting-plane rounds before the route gives up (SolverError; the D/G bound is not reported as full-block).
MAX_CUT_ROUNDS = 40
#: Limit on the SDP's scalar unknowns (``nx (nx + 1) / 2`` for X plus those of Q, S, R): above it the
#: SDP is refused with a ModelValidationError before anything is built (cvxpy and Clarabel time
#: grows like the sixth power of the size; 4000 unknowns is about the largest D/G SDP that finishes
#: in minutes, docs/analysis.md).
MAX_FULL_BLOCK_UNKNOWNS = 4000


def full_block_unknowns(msys: LFTSystem, coupling: str) -> int:
    """Scalar unknowns of the full-block SDP: ``X``, ``Q``, ``R`` (symmetric) and ``S`` (full)."""
    sizes = [b.size for b in msys.blocks]
    if coupling == "pairs":  # per piece Q, R symmetric and S full on the group's channels
        ms = [sum(sizes[j] for j in g) for g in piece_groups(len(sizes))]
        return msys.nx * (msys.nx + 1) // 2 + sum(2 * m * m + m for m in ms) + 1
    mask = coupling_mask(coupling, len(sizes))
    k = len(sizes)
    # Q_ii, R_ii symmetric and S_ii per parameter; Q_ij, R_ij, S_ij, S_ji per coupled pair i < j
    pi = sum(2 * r * r + r for r in sizes) + sum(4 * sizes[i] * sizes[j] for i in range(k) for j in range(i + 1, k) if mask[i, j])
    return msys.nx * (msys.nx + 1) // 2 + pi + 1


def check_full_block_size(msys: LFTSystem, coupling: str) -> None:
    """ModelValidationError (naming ``multipliers``) when the full-block SDP is beyond the limits."""
    if coupling not in COUPLINGS:
        raise ModelValidationError(f"multipliers: coupling must be one of {COUPLINGS}, got {coupling!r}")
    if coupling not in ("block-diagonal", "pairs"):
        box_vertices(len(msys.blocks))  # raises above MAX_FULL_BLOCK_VERTICES
    n = full_block_unknowns(msys, coupling)
    if n > MAX_FULL_BLOCK_UNKNOWNS:
        raise ModelValidationError(f"multipliers: the full-block SDP ({coupling} coupling) has {n} unknowns, above the limit "
                                   f"{MAX_FULL_BLOCK_UNKNOWNS}; use 'full-block-pairs', 'full-block-diagonal' or 'dg'")


def _patterned(cp, sizes, mask: np.ndarray, symmetric: bool):
    """A ``q x q`` matrix variable with parameter blocks ``(i, j)`` only where ``mask`` allows (symmetric or not)."""
    k = len(sizes)
    if k == 1:
        return cp.Variable((sizes[0], sizes[0]), symmetric=symmetric)
    blocks = [[None] * k for _ in range(k)]
    for i in range(k):
        for j in range(k):
            if not mask[i, j]:
                blocks[i][j] = np.zeros((sizes[i], sizes[j]))
            elif i == j:
                blocks[i][j] = cp.Variable((sizes[i], sizes[i]), symmetric=symmetric)
            elif not symmetric or i < j:
                blocks[i][j] = cp.Variable((sizes[i], sizes[j]))
    for i in range(k):
        for j in range(i):
            if symmetric and mask[i, j]:
                blocks[i][j] = blocks[j][i].T
    return cp.bmat(blocks)


def _pair_pieces(cp, sizes: list[int], eps: float, cons: list):
    """``coupling="pairs"``: one piece per group of :func:`piece_groups`, each with its own vertex conditions and
    ``Q_jj <= 0`` appended to ``cons``; returns the sums ``Q, R, S`` (cvxpy expressions) and the pieces' variables."""
    q = int(sum(sizes))
    offsets = np.cumsum([0] + list(sizes))
    Q = R = S = np.zeros((q, q))
    pieces = []
    for g in piece_groups(len(sizes)):
        psizes = [sizes[j] for j in g]
        ch = np.concatenate([np.arange(offsets[j], offsets[j + 1]) for j in g]).astype(int)
        m = len(ch)
        T = np.zeros((m, q))
        T[np.arange(m), ch] = 1.0
        Qp, Rp, Sp = cp.Variable((m, m), symmetric=True), cp.Variable((m, m), symmetric=True), cp.Variable((m, m))
        Q, R, S = Q + T.T @ Qp @ T, R + T.T @ Rp @ T, S + T.T @ Sp @ T
        lo = np.cumsum([0] + psizes)
        for a, r in enumerate(psizes):
            sl = slice(lo[a], lo[a + 1])
            cons.append(0.5 * (Qp[sl, sl] + Qp[sl, sl].T) << -eps * np.eye(r))
        for v in box_vertices(len(g)):
            d = np.repeat(v, psizes)
            Sd = cp.multiply(d[:, None], Sp)
            V = cp.multiply(np.outer(d, d), Qp) + Sd + Sd.T + Rp
            cons.append(0.5 * (V + V.T) >> eps * np.eye(m))
        pieces.append((g, Qp, Sp, Rp))
    return Q, R, S, pieces


def _solve(work: LFTSystem, coupling: str, vertices: np.ndarray, *, eps: float, solver: str, pi_cap: float | None,
           solver_options: dict | None):
    import cvxpy as cp

    nx, q, nu, ny = work.nx, work.nw, work.nu, work.ny
    sizes = [b.size for b in work.blocks]
    X = cp.Variable((nx, nx), symmetric=True)
    gam = cp.Variable()
    offsets = np.cumsum([0] + sizes)
    cons = []
    pieces = []
    if coupling == "pairs":
        Q, R, S, pieces = _pair_pieces(cp, sizes, eps, cons)
    elif coupling == "full":
        Q, R, S = cp.Variable((q, q), symmetric=True), cp.Variable((q, q), symmetric=True), cp.Variable((q, q))
    else:
        mask = coupling_mask(coupling, len(sizes))
        Q, R, S = _patterned(cp, sizes, mask, True), _patterned(cp, sizes, mask, True), _patterned(cp, sizes, mask, False)
    Bc = np.hstack([work.Bw, work.Bu])
    Lv = np.hstack([work.Cv, work.Dvw, work.Dvu])
    Lw = np.hstack([np.zeros((q, nx)), np.eye(q), np.zeros((q, nu))])
    Lu = np.hstack([np.zeros((nu, nx + q)), np.eye(nu)])
    Ly = np.hstack([work.Cy, work.Dyw, work.Dyu])
    n = nx + q + nu
    M = cp.vstack([cp.hstack([X @ work.A + work.A.T @ X, X @ Bc]), cp.hstack([Bc.T @ X, np.zeros((q + nu, q + nu))])])
    M = M + Lw.T @ Q @ Lw + Lw.T @ S @ Lv + Lv.T @ S.T @ Lw + Lv.T @ R @ Lv - gam * (Lu.T @ Lu)
    big = cp.bmat([[M, Ly.T], [Ly, -gam * np.eye(ny)]])
    cons += [0.5 * (big + big.T) << -eps * np.eye(n + ny), X >> eps * np.eye(nx)]
    for j, r in enumerate(sizes if coupling != "pairs" else ()):  # pairs: per piece (_pair_pieces)
        sl = slice(offsets[j], offsets[j + 1])
        cons.append(0.5 * (Q[sl, sl] + Q[sl, sl].T) << -eps * np.eye(r))
    if coupling in ("full", "banded"):  # (pairs: its pieces' conditions are in cons already)
        for v in vertices:
            d = np.repeat(v, sizes)
            Sd = cp.multiply(d[:, None], S)
            V = cp.multiply(np.outer(d, d), Q) + Sd + Sd.T + R
            cons.append(0.5 * (V + V.T) >> eps * np.eye(q))
    elif coupling == "block-diagonal":
        for j, r in enumerate(sizes):
            sl = slice(offsets[j], offsets[j + 1])
            for d in (-1.0, 1.0):
                V = Q[sl, sl] + d * (S[sl, sl] + S[sl, sl].T) + R[sl, sl]
                cons.append(0.5 * (V + V.T) >> eps * np.eye(r))
    if pi_cap is not None:  # a trust region while only some vertices bound the multiplier
        cons.append(cp.norm(cp.hstack([cp.vec(Q, order="F"), cp.vec(S, order="F"), cp.vec(R, order="F")]), 2) <= pi_cap)
    prob = cp.Problem(cp.Minimize(gam), cons)
    from ..solvers import BOUND_SOLVERS, solve_with  # here: core.solvers imports this package's SolverStats

    result = solve_with(prob, BOUND_SOLVERS, solver, solver_options, what="full-block bound", infeasible="the SDP is infeasible")
    if X.value is None or Q.value is None:
        raise SolverError(f"full-block bound: solver {solver} returned status {result.status!r} without a solution")
    pieces_v = tuple(MultiplierPiece(parameters=g, Q=sym(np.array(Qp.value)), S=np.array(Sp.value), R=sym(np.array(Rp.value)))
                     for g, Qp, Sp, Rp in pieces)
    if pieces_v:  # the certificate's Q, S, R are exactly the sum of its pieces (the verification checks it)
        Qv, Sv, Rv = pieces_sum(pieces_v, tuple(sizes))
    else:
        Qv, Sv, Rv = sym(np.array(Q.value)), np.array(S.value), sym(np.array(R.value))
    cert = FullBlockCertificate(X=sym(np.array(X.value)), Q=Qv, S=Sv, R=Rv,
                                block_parameters=tuple(b.parameter for b in work.blocks), block_sizes=tuple(sizes),
                                coupling=coupling, pieces=pieces_v)
    return cert, result.stats


def _start_vertices(k: int) -> np.ndarray:
    allv = box_vertices(k)
    if len(allv) <= ALL_VERTICES_IN_SDP:
        return allv
    ones = np.ones(k)
    pts = [ones, -ones] + [np.where(np.arange(k) == i, -1.0, 1.0) for i in range(k)] + [np.where(np.arange(k) == i, 1.0, -1.0)
                                                                                      for i in range(k)]
    return np.unique(np.array(pts), axis=0)


def _cutting_planes(work: LFTSystem, coupling: str, *, eps: float, solver: str, solver_options: dict | None):
    """Solve with vertex cuts until every vertex holds (to the SDP's own strictness)."""
    k = len(work.blocks)
    if coupling in ("block-diagonal", "pairs"):  # every multiplier condition is in the one SDP
        return _solve(work, coupling, np.zeros((0, k)), eps=eps, solver=solver, pi_cap=None, solver_options=solver_options)
    allv = box_vertices(k)
    active = _start_vertices(k)
    sizes = tuple(b.size for b in work.blocks)
    # in the balanced coordinates the D/G start has ||Pi||_F about sqrt(2 q); the cap only keeps the
    # relaxed SDPs (some vertices missing) bounded
    cap = None if len(active) == len(allv) else 1e3 * np.sqrt(2.0 * max(work.nw, 1))
    for rounds in range(1, MAX_CUT_ROUNDS + 1):
        cert, stats = _solve(work, coupling, active, eps=eps, solver=solver, pi_cap=cap, solver_options=solver_options)
        if len(active) == len(allv):
            break
        lam = vertex_eigenvalues(cert.Q, cert.S, cert.R, sizes, allv)
        scale = max(1.0, float(np.linalg.norm(cert.Pi(), 2)))
        bad = np.flatnonzero(lam < -1e-9 * scale)
        if bad.size == 0:
            break
        worst = bad[np.argsort(lam[bad])][:CUTS_PER_ROUND]
        active = np.unique(np.vstack([active, allv[worst]]), axis=0)
    else:
        raise SolverError(f"full-block bound: {MAX_CUT_ROUNDS} cutting-plane rounds did not satisfy every vertex")
    return replace(cert, source=f"full-block SDP ({len(active)} of {len(allv)} vertices in the SDP, {rounds} round(s))"), stats


def full_block_bound(msys: LFTSystem, dg: L2Bound, *, coupling: str, solver: str, eps: float, margin: float,
                     max_passes: int, solver_options: dict | None, t0: float) -> L2Bound:
    """The full-block route on a merged, stability-checked system whose D/G bound ``dg`` is known.

    Returns the lower of the verified full-block SDP bound and the D/G certificate verified as a
    full-block certificate; the certificate is a :class:`FullBlockCertificate` (its ``source``).
    """
    check_full_block_size(msys, coupling)
    names = tuple(b.parameter for b in msys.blocks)
    sizes = tuple(b.size for b in msys.blocks)
    c = dg.certificate
    start = dg_as_full_block(c.X, c.D_matrix(), c.G_matrix(), names, sizes, coupling)
    sc = balancing(msys, start)
    best = None
    try:
        g0, lam0, rep0 = verify_full_block(apply_scaling(msys, sc), scale_certificate(start, sc, inverse=True), margin=margin,
                                           gamma_hint=dg.gamma)
        best = (g0, scale_certificate(rep0, sc), lam0, SolverStats(**{**dg.solver.__dict__, "solver": f"{dg.solver.solver} (D/G)"}))
    except VerificationError:
        pass  # the D/G certificate verified as D/G; as a full-block one only the SDP below counts
    errors: list[str] = []
    eps_pass = eps
    if coupling == "pairs" and msys.nw:
        # The pieces leave the solver free to end with the [x, w] block of the LMI only eps from
        # singular, below what the verification demands (margin * ||F0||): measured on the ten-parameter
        # error system, eps = 1e-9 gave -5.0e-9 against -6.8e-9 needed. Ask for 10x that from the start.
        c0 = scale_certificate(start, sc, inverse=True)
        F0s, _ = full_block_lmi_parts(apply_scaling(msys, sc), np.eye(msys.nx), c0.Q, c0.S, c0.R)
        eps_pass = max(eps, 10.0 * margin * max(1.0, float(np.linalg.norm(F0s, 2))))
    passes = 0
    for _ in range(max_passes if msys.nw else 0):  # no parameters: the D/G certificate is all there is
        passes += 1
        work = apply_scaling(msys, sc)
        try:
            cert_s, stats = _cutting_planes(work, coupling, eps=eps_pass, solver=solver, solver_options=solver_options)
        except (SolverError, InfeasibleError) as exc:
            errors.append(f"pass {passes}: {exc}")
            break
        try:
            gamma, lam, rep = verify_full_block(work, cert_s, gamma_hint=max(stats.objective, 1e-12) * 1.001, margin=margin)
        except VerificationError as exc:
            errors.append(f"pass {passes}: {exc}")
            gamma = None
        if gamma is not None and stats.status == "optimal":
            cand = (gamma, scale_certificate(rep, sc), lam, SolverStats(**{**stats.__dict__, "passes": passes}))
            if best is None or cand[0] < best[0]:
                best = cand
            if gamma <= 1.001 * max(stats.objective, 0.0) + 1e-12:
                break
            errors.append(f"pass {passes}: verified only at {gamma:.6g} (solver optimum {stats.objective:.6g})")
        elif gamma is not None:
            errors.append(f"pass {passes}: status {stats.status} (not optimal)")
        eps_pass *= 10.0
        try:
            sc = _compose(sc, balancing(work, cert_s))
        except np.linalg.LinAlgError as exc:
            errors.append(f"pass {passes}: cannot rebalance ({exc})")
            break
    if best is None:
        raise SolverError("full-block bound: no verified certificate: " + "; ".join(errors))
    gamma, cert, lam, stats = best
    return L2Bound(gamma=gamma, certificate=cert, max_eigenvalue=lam, margin=margin, solver=stats,
                   wall_time=time.perf_counter() - t0)


def _compose(outer: Scaling, inner: Scaling) -> Scaling:
    """Coordinates ``inner`` of a system already in coordinates ``outer``, as one scaling of the original."""
    return Scaling(T=outer.T @ inner.T, S=[Si @ So for Si, So in zip(inner.S, outer.S)])
