"""Starting models of the fixed-structure reduction (all from the balanced-truncation baseline).

- :func:`refactor_affine`: the minimal affine factorisation of an affine model (the baseline is
  certified on it: the same system with a smaller LMI);
- :func:`padded_start`: the baseline padded or truncated to a structure's channels (affine, lft,
  custom masks);
- :func:`modal_start`: a modal-structured start (real modal basis, off-block parts dropped);
- :func:`frozen_projection_starts`: further starts from frozen-parameter balancing projections;
- :func:`polish`: a second optimisation started from the best result (``ReductionSettings.polish``),
  by another method, in the coordinates of that result's certificate.

Which start a structure uses is set by its registry entry (:mod:`.registry`).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from ..errors import LPVError, ModelValidationError
from ..lft import Block, LFTSystem
from ..linalg import psd_factor
from .closed_loop import system_from_theta
from .structure import Structure, block_diagonal_mask

__all__ = ["refactor_affine", "modal_start", "padded_start", "frozen_projection_starts", "polish", "POLISH_CHOICES"]

#: ``ReductionSettings.polish``: no second pass, or the method of the second pass (``"other"``: the
#: joint barrier after the Riccati method and the Riccati method after the joint barrier).
POLISH_CHOICES = ("none", "other", "riccati", "barrier")


def refactor_affine(K: LFTSystem, q_max: int | None = None) -> LFTSystem:
    """Re-factor an affine (Dvw = 0) LFT model with the minimal number of channels per parameter."""
    if np.any(K.Dvw != 0):
        raise ModelValidationError("refactor: the model is not affine (Dvw != 0)")
    mats = {"A": [K.A], "B": [K.Bu], "C": [K.Cy], "D": [K.Dyu]}
    # physical coefficients: M(rho) = M0 + sum_j rho_j M_j with delta_j = (rho_j - c_j)/h_j
    coeffs = []
    for p in K.parameters:
        idx = [i for i, b in enumerate(K.blocks) if b.parameter == p.name]
        offs = np.cumsum([0] + [b.size for b in K.blocks])
        cols = np.concatenate([np.arange(offs[i], offs[i + 1]) for i in idx]) if idx else np.zeros(0, dtype=int)
        L = np.vstack([K.Bw[:, cols], K.Dyw[:, cols]])
        R = np.hstack([K.Cv[cols], K.Dvu[cols]])
        coeffs.append((p, L @ R / p.half_width))
    nx = K.nx
    for p, C in coeffs:
        mats["A"][0] = mats["A"][0] - p.center * C[:nx, :nx]
        mats["B"][0] = mats["B"][0] - p.center * C[:nx, nx:]
        mats["C"][0] = mats["C"][0] - p.center * C[nx:, :nx]
        mats["D"][0] = mats["D"][0] - p.center * C[nx:, nx:]
        mats["A"].append(C[:nx, :nx]); mats["B"].append(C[:nx, nx:]); mats["C"].append(C[nx:, :nx]); mats["D"].append(C[nx:, nx:])
    out = LFTSystem.from_affine(mats["A"], mats["B"], mats["C"], mats["D"], K.parameters)
    return out


def modal_start(K: LFTSystem, structure: Structure, *, basis_delta: float = 0.0) -> LFTSystem:
    """A modal-structured start from an affine one-parameter model.

    The state basis is the real modal form of ``A(basis_delta) = A0 + basis_delta * A1``
    (normalised delta; 0 is the centre of the parameter box); in it the off-block-diagonal
    parts of ``A0`` and ``A1`` are dropped.
    """
    (p,) = K.parameters
    Kn = K.merged()
    A0 = Kn.A
    n = A0.shape[0]
    # full affine coefficient in delta: [[A1, B1], [C1, D1]] = L R
    C1 = np.vstack([Kn.Bw, Kn.Dyw]) @ np.hstack([Kn.Cv, Kn.Dvu])
    A1, B1, Cc1, D1 = C1[:n, :n], C1[:n, n:], C1[n:, :n], C1[n:, n:]
    w, V = np.linalg.eig(A0 + basis_delta * A1)
    order = np.argsort(-w.real)  # slowest modes first
    cols, used = [], set()
    for i in order:
        if i in used:
            continue
        used.add(i)
        if abs(w[i].imag) > 1e-12:
            j = min((k for k in range(n) if k not in used), key=lambda k: abs(w[k] - np.conj(w[i])))
            used.add(j)
            cols += [V[:, i].real, V[:, i].imag]
        else:
            cols.append(V[:, i].real)
    Vr = np.array(cols).T
    Vinv = np.linalg.inv(Vr)
    mask = block_diagonal_mask(n, 2)
    Am = np.where(mask, Vinv @ A0 @ Vr, 0.0)
    Bw = np.where(mask, Vinv @ A1 @ Vr, 0.0)
    Bu = Vinv @ Kn.Bu
    Cy = Kn.Cy @ Vr
    B1m = Vinv @ B1
    Dvu = np.linalg.lstsq(Bw, B1m, rcond=1e-10)[0] if np.any(Bw) else np.zeros((n, K.nu))
    Dyw = Cc1 @ Vr
    Dyu = Kn.Dyu.copy()
    q = structure.shape.q
    extra = q - n
    Bw_full = np.hstack([Bw, np.zeros((n, extra))])
    Cv_full = np.vstack([np.eye(n), np.zeros((extra, n))])
    Dvu_full = np.vstack([Dvu, np.zeros((extra, K.nu))])
    Dyw_full = np.hstack([Dyw, np.zeros((K.ny, extra))])
    if extra:
        # feedthrough channels restore the model's D1 exactly: Dyw_e Dvu_e = D1 - Dyw Dvu
        U, sv, Vt = np.linalg.svd(D1 - Dyw @ Dvu)
        k = min(extra, len(sv))
        Dyw_full[:, n:n + k] = U[:, :k] * np.sqrt(sv[:k])
        Dvu_full[n:n + k] = np.sqrt(sv[:k])[:, None] * Vt[:k]
    Kmod = LFTSystem(A=Am, Bw=Bw_full, Bu=Bu, Cv=Cv_full, Dvw=np.zeros((q, q)), Dvu=Dvu_full, Cy=Cy, Dyw=Dyw_full,
                     Dyu=Dyu, parameters=(p,), blocks=(Block(p.name, q),))
    theta = structure.project(Kmod.system_matrix())
    return system_from_theta(theta, structure.shape)


def padded_start(affine: LFTSystem, struct: Structure) -> LFTSystem:
    """A structured start: the (minimally re-factored) baseline padded or truncated to the structure's channels.

    ``affine`` may also be rational (a model of :func:`.rational.rational_source`): its ``Dvw``
    entries between the channels kept are copied (where the structure fixes them, its values win).
    """
    # pad or truncate the minimal affine factorisation to the structure's channels
    sh = struct.shape
    pieces = {}
    offs = np.cumsum([0] + [b.size for b in affine.blocks])
    for i, b in enumerate(affine.blocks):
        pieces[b.parameter] = np.arange(offs[i], offs[i + 1])
    n = sh.order
    theta = np.zeros(sh.theta_shape)
    theta[:n, :n] = affine.A
    theta[:n, n + sh.q:] = affine.Bu
    theta[n + sh.q:, :n] = affine.Cy
    theta[n + sh.q:, n + sh.q:] = affine.Dyu
    off = 0
    src, dst = [], []  # source channels kept and their positions in the structure's channels
    for b in sh.blocks:
        idx = pieces.get(b.parameter, np.zeros(0, dtype=int))
        k = min(b.size, len(idx))
        sel = idx[:k]
        theta[:n, n + off:n + off + k] = affine.Bw[:, sel]
        theta[n + sh.q:, n + off:n + off + k] = affine.Dyw[:, sel]
        theta[n + off:n + off + k, :n] = affine.Cv[sel]
        theta[n + off:n + off + k, n + sh.q:] = affine.Dvu[sel]
        src.extend(int(i) for i in sel)
        dst.extend(range(n + off, n + off + k))
        off += b.size
    if src and np.any(affine.Dvw != 0.0):
        # a rational source keeps its Delta-channel feedthrough between the channels kept
        theta[np.ix_(dst, dst)] = affine.Dvw[np.ix_(src, src)]
    theta = struct.project(theta)
    return system_from_theta(theta, sh)


def frozen_projection_starts(G: LFTSystem, order: int, struct: Structure, count: int, start) -> list[tuple[str, LFTSystem]]:
    """Starts from the balancing projection of frozen models at parameter points of the box.

    A projection ``(W', V)`` applied to the whole LFT keeps its affine dependence, so the
    frozen-parameter balanced truncation at ``rho*`` gives a different, cheap start (no SDP).
    Used by ``starts > 1`` before random perturbations. Only for affine models (Dvw = 0).
    """
    if count == 0 or np.any(G.Dvw != 0):
        return []
    points = np.linspace(-1.0, 1.0, count) if count > 1 else np.array([-1.0])
    out = []
    for d in points:
        A, B, C, _ = G.frozen_matrices_normalised([d] * G.n_parameters)
        # square-root balancing; only the leading `order` directions are needed, so the
        # (numerically singular) trailing part of the Gramians does no harm
        Lp = psd_factor(sla.solve_continuous_lyapunov(A, -B @ B.T))
        Lq = psd_factor(sla.solve_continuous_lyapunov(A.T, -C.T @ C))
        U, sv, Vt = np.linalg.svd(Lq.T @ Lp)
        if sv[order - 1] <= 1e-14 * sv[0]:
            continue
        root = np.sqrt(sv[:order])
        V = Lp @ Vt[:order].T / root
        Wt = (U[:, :order].T @ Lq.T) / root[:, None]
        proj = LFTSystem(A=Wt @ G.A @ V, Bw=Wt @ G.Bw, Bu=Wt @ G.Bu, Cv=G.Cv @ V, Dvw=G.Dvw, Dvu=G.Dvu,
                         Cy=G.Cy @ V, Dyw=G.Dyw, Dyu=G.Dyu, parameters=G.parameters, blocks=G.blocks)
        label = "frozen balancing at delta=" + f"{d:+.2f}"
        out.append((label, start(refactor_affine(proj), struct)))
    return out


def polish(engine, syn, *, method: str, polish_method: str, engine_options: dict, progress=None):
    """A second optimisation from the best result ``syn``, started at its verified certificate.

    ``polish_method`` is a name of :data:`POLISH_CHOICES` other than ``"none"``; ``method`` is the
    method the first pass used (``"other"`` picks the joint barrier after the Riccati method, the
    Riccati method otherwise). The second pass starts at ``syn``'s controller with ``syn.bound`` as its
    start certificate (so its coordinates are those of that certificate, ``X = I, D = I``) and runs
    its own barrier path. The engine never returns a result worse than its start, and the lower
    verified bound of the two is kept. Returns ``(result, log entry)``; an engine error is logged, and
    ``syn`` kept.
    """
    second = polish_method if polish_method != "other" else ("barrier" if method == "riccati" else "riccati")
    entry = {"start": "polish", "kind": f"polish by {second} from the {method} result", "initial_bound": syn.bound.gamma}
    try:
        cand = engine.optimise(syn.controller, progress=progress, initial_bound=syn.bound,
                               **dict(engine_options, method=second))
    except LPVError as exc:
        return syn, dict(entry, error=str(exc))
    entry["final_bound"] = cand.bound.gamma
    return (cand if cand.bound.gamma < syn.bound.gamma else syn), entry
