"""Variables, value and exact derivatives of the joint barrier in ``(Theta, X, D, G, gamma)``.

The barrier of :mod:`.joint_barrier`: ``gamma/gamma0 - mu (log det(-F) + log det X + sum_j log det D_j
+ cap terms)``. Every partial derivative of ``F`` is a sum of rank-one terms, so with
``W = (-F)^{-1} = C C'`` the matrices ``C' F_i C`` are built in closed form; the Hessian is their
Gram matrix plus the bilinear curvature (docs/reduction.md).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla

from ...errors import VerificationError
from ...linalg import lbfgs_direction
from ..closed_loop import ClosedLoopMap
from ..structure import Structure

__all__ = ["Packer", "chol_logdet", "chol_inv", "lbfgs", "barrier_value", "barrier_parts", "bilinear_curvature",
           "shifted_newton_step", "newton_stage"]


# ---------------------------------------------------------------------- variable packing
class Packer:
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


def chol_logdet(M: np.ndarray):
    """``(L, logdet)`` of a positive definite matrix, or ``(None, inf)``."""
    try:
        L = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        return None, math.inf
    d = np.diag(L)
    if np.any(d <= 0) or not np.all(np.isfinite(d)):
        return None, math.inf
    return L, 2.0 * float(np.sum(np.log(d)))


def chol_inv(L: np.ndarray) -> np.ndarray:
    Linv = sla.solve_triangular(L, np.eye(L.shape[0]), lower=True)
    return Linv.T @ Linv





# ---------------------------------------------------------------------- L-BFGS with feasibility line search
def lbfgs(fg, z0: np.ndarray, *, maxit: int, ftol: float, memory: int = 30, on_iter=None):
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
        d = lbfgs_direction(g, S, Y, first_scale=1.0 / max(1.0, float(np.linalg.norm(g))))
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


def barrier_value(m: ClosedLoopMap, packer: "Packer", z: np.ndarray, mu: float, gamma_scale: float) -> float:
    """``gamma/gamma_scale + mu * phi`` (see :func:`_barrier_parts`), ``inf`` outside the domain."""
    theta, X, D, G, gam = packer.unpack(z)
    Dm = sla.block_diag(*D) if D else np.zeros((0, 0))
    Gm = sla.block_diag(*G) if G else np.zeros((0, 0))
    total, _ = packer.cap_terms(X, D)
    if not np.isfinite(total):
        return math.inf
    for M in [-m.lmi(theta, X, Dm, Gm, gam), X, *D]:
        _, ld = chol_logdet(M)
        if not np.isfinite(ld):
            return math.inf
        total += ld
    return gam / gamma_scale - mu * total


def barrier_parts(m: ClosedLoopMap, packer: "Packer", z: np.ndarray, mu: float, gamma_scale: float, *,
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
    Lf, ldf = chol_logdet(-F)
    Lx, ldx = chol_logdet(X)
    if Lf is None or Lx is None:
        return math.inf, None, None
    ldd = 0.0
    LD = []
    for d in D:
        Ld, logdet_d = chol_logdet(d)
        if Ld is None:
            return math.inf, None, None
        ldd += logdet_d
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
        H += bilinear_curvature(m, packer, theta, Dm, C @ C.T, Lmap, Rmap, Mv)
    grad *= mu
    H *= mu
    grad[-1] += 1.0 / gamma_scale
    return f, grad, H


def bilinear_curvature(m, packer, theta, Dm, W, Lmap, Rmap, Mv) -> np.ndarray:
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


def shifted_newton_step(g: np.ndarray, H: np.ndarray, lam: float) -> tuple[np.ndarray, float]:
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


def newton_stage(m, packer, z, mu, gamma_scale, *, maxit: int, fval):
    """Damped Newton iterations of the barrier problem at fixed ``mu``.

    ``info["evaluations"]`` counts the value-gradient-Hessian evaluations (line-search trials
    through ``fval`` are counted by the caller's ``fval``).
    """
    lam = 1e-6
    it = 0
    last_step = 0.0
    for it in range(1, maxit + 1):
        f, g, H = barrier_parts(m, packer, z, mu, gamma_scale)
        if not np.isfinite(f):
            raise VerificationError("barrier iterate left the feasible set")
        dz, decrement = shifted_newton_step(g, H, lam)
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
