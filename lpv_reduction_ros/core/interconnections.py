"""Interconnections of LFT systems: the error system G - K, series connection, the lower LFT.

Each result is again an :class:`~.lft.LFTSystem` whose Delta block is the block diagonal of the
operands' (parameters united by name, :func:`unite_parameters`), so every analysis applies to it
unchanged (docs/method.md).
"""

from __future__ import annotations

import numpy as np

from .errors import IllPosedError, ModelValidationError
from .lft import LFTSystem, Parameter

__all__ = ["difference", "series", "lower_lft", "unite_parameters"]


def unite_parameters(*systems: LFTSystem) -> tuple[Parameter, ...]:
    """Union of the systems' parameters by name (first occurrence order); ranges must agree."""
    seen: dict[str, Parameter] = {}
    for s in systems:
        for p in s.parameters:
            if p.name in seen and seen[p.name] != p:
                q = seen[p.name]
                raise ModelValidationError(
                    f"parameter {p.name!r} has range [{q.lo}, {q.hi}] in one system and [{p.lo}, {p.hi}] in another"
                )
            seen.setdefault(p.name, p)
    return tuple(seen.values())


def _blkdiag(*mats: np.ndarray) -> np.ndarray:
    rows = sum(m.shape[0] for m in mats)
    cols = sum(m.shape[1] for m in mats)
    out = np.zeros((rows, cols))
    r = c = 0
    for m in mats:
        out[r:r + m.shape[0], c:c + m.shape[1]] = m
        r += m.shape[0]
        c += m.shape[1]
    return out


def difference(G: LFTSystem, K: LFTSystem) -> LFTSystem:
    """The error system ``G - K`` (same input, output ``y_G - y_K``).

    State ``[x_G; x_K]``, delta channels ``[w_G; w_K]`` (blocks of G, then of K).
    """
    if (G.nu, G.ny) != (K.nu, K.ny):
        raise ModelValidationError(f"difference: G is {G.ny}x{G.nu} but K is {K.ny}x{K.nu} (outputs x inputs)")
    params = unite_parameters(G, K)
    return LFTSystem(
        A=_blkdiag(G.A, K.A), Bw=_blkdiag(G.Bw, K.Bw), Bu=np.vstack([G.Bu, K.Bu]),
        Cv=_blkdiag(G.Cv, K.Cv), Dvw=_blkdiag(G.Dvw, K.Dvw), Dvu=np.vstack([G.Dvu, K.Dvu]),
        Cy=np.hstack([G.Cy, -K.Cy]), Dyw=np.hstack([G.Dyw, -K.Dyw]), Dyu=G.Dyu - K.Dyu,
        parameters=params, blocks=G.blocks + K.blocks,
    )


def series(G2: LFTSystem, G1: LFTSystem) -> LFTSystem:
    """The series connection ``G2 * G1`` (``u -> G1 -> G2 -> y``).

    State ``[x_1; x_2]``, delta channels ``[w_1; w_2]``.
    """
    if G2.nu != G1.ny:
        raise ModelValidationError(f"series: G1 has {G1.ny} outputs but G2 has {G2.nu} inputs")
    params = unite_parameters(G1, G2)
    n1, n2 = G1.nx, G2.nx
    q1, q2 = G1.nw, G2.nw
    A = np.block([[G1.A, np.zeros((n1, n2))], [G2.Bu @ G1.Cy, G2.A]])
    Bw = np.block([[G1.Bw, np.zeros((n1, q2))], [G2.Bu @ G1.Dyw, G2.Bw]])
    Bu = np.vstack([G1.Bu, G2.Bu @ G1.Dyu])
    Cv = np.block([[G1.Cv, np.zeros((q1, n2))], [G2.Dvu @ G1.Cy, G2.Cv]])
    Dvw = np.block([[G1.Dvw, np.zeros((q1, q2))], [G2.Dvu @ G1.Dyw, G2.Dvw]])
    Dvu = np.vstack([G1.Dvu, G2.Dvu @ G1.Dyu])
    Cy = np.hstack([G2.Dyu @ G1.Cy, G2.Cy])
    Dyw = np.hstack([G2.Dyu @ G1.Dyw, G2.Dyw])
    Dyu = G2.Dyu @ G1.Dyu
    return LFTSystem(A=A, Bw=Bw, Bu=Bu, Cv=Cv, Dvw=Dvw, Dvu=Dvu, Cy=Cy, Dyw=Dyw, Dyu=Dyu,
                     parameters=params, blocks=G1.blocks + G2.blocks)


def lower_lft(P: LFTSystem, K: LFTSystem, *, n_meas: int, n_ctrl: int) -> LFTSystem:
    """The lower LFT ``F_l(P, K)``: the last ``n_meas`` outputs of P feed K, whose outputs drive
    the last ``n_ctrl`` inputs of P.

    State ``[x_P; x_K]``, delta channels ``[w_P; w_K]`` (P's blocks, then K's). Raises
    :class:`IllPosedError` if the algebraic loop ``I - D_K D_22`` is singular.
    """
    if K.nu != n_meas or K.ny != n_ctrl:
        raise ModelValidationError(
            f"lower_lft: K must have {n_meas} inputs and {n_ctrl} outputs, has {K.nu} inputs and {K.ny} outputs"
        )
    if n_meas > P.ny or n_ctrl > P.nu:
        raise ModelValidationError(f"lower_lft: P has {P.ny} outputs and {P.nu} inputs, cannot close {n_meas}/{n_ctrl}")
    params = unite_parameters(P, K)
    nxp, nxk, qp, qk = P.nx, K.nx, P.nw, K.nw
    nd = P.nu - n_ctrl
    nz = P.ny - n_meas
    # Internal vector s = [x_P, x_K, w_P, w_K, d]; express every signal as a row block over s.
    ns = nxp + nxk + qp + qk + nd
    sl = np.cumsum([0, nxp, nxk, qp, qk, nd])

    def over_s(**parts) -> np.ndarray:
        rows = next(iter(parts.values())).shape[0]
        out = np.zeros((rows, ns))
        keys = ["xP", "xK", "wP", "wK", "d"]
        for key, mat in parts.items():
            i = keys.index(key)
            out[:, sl[i]:sl[i + 1]] = mat
        return out

    C2, Dw2, D21, D22 = P.Cy[nz:], P.Dyw[nz:], P.Dyu[nz:, :nd], P.Dyu[nz:, nd:]
    DK = K.Dyu
    loop = np.eye(n_ctrl) - DK @ D22
    if np.linalg.cond(loop) > 1e12:
        raise IllPosedError("lower_lft: the interconnection is ill posed (I - D_K D_22 is singular)")
    # u_c = (I - DK D22)^{-1} (DK (C2 xP + Dw2 wP + D21 d) + CK xK + DKw wK)
    uc = np.linalg.solve(loop, over_s(xP=DK @ C2, wP=DK @ Dw2, d=DK @ D21, xK=K.Cy, wK=K.Dyw))
    ym = over_s(xP=C2, wP=Dw2, d=D21) + D22 @ uc
    Bp_d, Bp_c = P.Bu[:, :nd], P.Bu[:, nd:]
    Dvp_d, Dvp_c = P.Dvu[:, :nd], P.Dvu[:, nd:]
    Dz_d, Dz_c = P.Dyu[:nz, :nd], P.Dyu[:nz, nd:]
    xP_dot = over_s(xP=P.A, wP=P.Bw, d=Bp_d) + Bp_c @ uc
    xK_dot = over_s(xK=K.A, wK=K.Bw) + K.Bu @ ym
    vP = over_s(xP=P.Cv, wP=P.Dvw, d=Dvp_d) + Dvp_c @ uc
    vK = over_s(xK=K.Cv, wK=K.Dvw) + K.Dvu @ ym
    z = over_s(xP=P.Cy[:nz], wP=P.Dyw[:nz], d=Dz_d) + Dz_c @ uc
    top = np.vstack([xP_dot, xK_dot])
    v = np.vstack([vP, vK])
    nx, nw = nxp + nxk, qp + qk
    return LFTSystem(
        A=top[:, :nx], Bw=top[:, nx:nx + nw], Bu=top[:, nx + nw:],
        Cv=v[:, :nx], Dvw=v[:, nx:nx + nw], Dvu=v[:, nx + nw:],
        Cy=z[:, :nx], Dyw=z[:, nx:nx + nw], Dyu=z[:, nx + nw:],
        parameters=params, blocks=P.blocks + K.blocks,
    )
