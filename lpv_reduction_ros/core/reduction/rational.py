"""Reduction of rational LFT models (``Dvw != 0``): starts, up-front checks, well-posedness certificate.

A rational model ``G`` (the Delta channels have a feedthrough ``Dvw``) is reduced with any
structure; what depends on the structure is the reduced model's parametrisation and its start:

- a structure whose ``Dvw_K`` has free entries (``lft``, masks with ``Dvw`` free) is rational
  itself: its start is the structured balanced truncation of ``G`` with the structure's number of
  channels per parameter (the channels balanced within each block, :func:`rational_source`); with
  as many channels as ``G`` it keeps the full model's (balanced) ``Dvw`` block;
- a structure with ``Dvw_K = 0`` fixed (``affine``, ``modal``) is affine in delta: its start is the
  least-squares affine fit in delta of the balanced-truncation model on a grid of the box
  (:func:`affine_fit`), which is exact when that model is affine.

The reduced model's LFT must be well posed (``I - Dvw_K Delta`` invertible) on the whole box, not
only on a grid. The certified bound proves it: the ``(w, w)`` block of the bound LMI,
``Dvw' D Dvw - D + G Dvw + Dvw' G'``, is a principal submatrix of a negative definite matrix, and
if ``w = Delta Dvw w`` had a solution ``w != 0`` its quadratic form would be
``sum_j (1 - delta_j^2) v_j' D_j v_j >= 0`` (``G`` skew, commuting with Delta). The closed loop
``G - K`` has ``Dvw = blkdiag(Dvw_G, Dvw_K)``, so the certificate covers ``K``'s LFT.
:func:`well_posedness_margin` evaluates that block in numpy.
"""

from __future__ import annotations

import itertools

import numpy as np

from ..analysis.certificate import BoundCertificate, lmi_parts
from ..errors import IllPosedError, VerificationError
from ..lft import LFTSystem
from .structure import Structure, _slices

__all__ = ["is_rational", "affine_fit", "needs_rational_start", "check_structure_applies", "well_posedness_margin",
           "FIT_POINTS"]

#: Grid points per parameter of the affine fit (at most 3 per parameter above three parameters).
FIT_POINTS = 9


def is_rational(G: LFTSystem) -> bool:
    """Whether ``G`` has a nonzero Delta-channel feedthrough ``Dvw``."""
    return bool(np.any(G.Dvw != 0.0))


def _fit_grid(k: int) -> np.ndarray:
    n = FIT_POINTS if k <= 3 else 3
    axis = np.cos(np.pi * (np.arange(n) + 0.5) / n)  # Chebyshev points: no end-point bias
    return np.array(list(itertools.product(axis, repeat=k)), dtype=float)


def affine_fit(K: LFTSystem) -> LFTSystem:
    """The affine-in-delta model closest (least squares on a Chebyshev grid of the box) to ``K``.

    The frozen system matrix ``[[A, B], [C, D]](delta)`` of ``K`` (in its own state coordinates) is
    fitted by ``S0 + sum_j delta_j S_j``; the result is built by
    :meth:`~lpv_reduction_ros.core.lft.LFTSystem.from_affine` (``Dvw = 0``, minimal channels). For an
    affine ``K`` the fit is exact.

    Parameters
    ----------
    K : LFTSystem
        A well-posed LFT model (rational or affine).

    Returns
    -------
    LFTSystem
        The affine model, over ``K``'s parameters.
    """
    k = K.n_parameters
    if k == 0:
        return K
    grid = _fit_grid(k)
    rows, samples = [], []
    for d in grid:
        A, B, C, D = K.frozen_matrices_normalised(d)
        samples.append(np.block([[A, B], [C, D]]).ravel())
        rows.append(np.concatenate([[1.0], d]))
    coef, *_ = np.linalg.lstsq(np.array(rows), np.array(samples), rcond=None)
    shape = (K.nx + K.ny, K.nx + K.nu)
    S = [c.reshape(shape) for c in coef]
    nx = K.nx
    # physical coefficients: S0 + sum delta_j S_j = (S0 - sum c_j / h_j S_j) + sum rho_j S_j / h_j
    mats = [S[0] - sum(p.center / p.half_width * S[j + 1] for j, p in enumerate(K.parameters))]
    mats += [S[j + 1] / p.half_width for j, p in enumerate(K.parameters)]
    return LFTSystem.from_affine([m[:nx, :nx] for m in mats], [m[:nx, nx:] for m in mats], [m[nx:, :nx] for m in mats],
                                 [m[nx:, nx:] for m in mats], K.parameters)


def needs_rational_start(struct: Structure) -> bool:
    """Whether a structure's ``Dvw_K`` can be nonzero (free entries or nonzero fixed values)."""
    rs, cs = _slices(struct.shape)["Dvw"]
    return bool(struct.free[rs, cs].any() or np.any(struct.values[rs, cs] != 0.0))


def check_structure_applies(struct: Structure) -> None:
    """Reject, before any Gramian is solved, a structure no reduced model can have.

    A structure whose ``Dvw_K`` is fixed entirely (not free) to values that make
    ``I - Dvw_K Delta`` singular somewhere on the parameter box has no well-posed member.

    Raises
    ------
    IllPosedError
        Naming ``structure.fixed_values.Dvw`` and the parameter point.
    """
    rs, cs = _slices(struct.shape)["Dvw"]
    if struct.free[rs, cs].any() or not np.any(struct.values[rs, cs] != 0.0):
        return
    sh = struct.shape
    q = sh.q
    probe = LFTSystem(A=np.zeros((0, 0)), Bw=np.zeros((0, q)), Bu=np.zeros((0, 0)), Cv=np.zeros((q, 0)), Dvw=np.zeros((q, q)),
                      Dvu=np.zeros((q, 0)), Cy=np.zeros((0, 0)), Dyw=np.zeros((0, q)), Dyu=np.zeros((0, 0)),
                      parameters=sh.parameters, blocks=sh.blocks)
    try:
        probe.replace(Dvw=struct.values[rs, cs])
    except IllPosedError as exc:
        raise IllPosedError(f"structure.fixed_values.Dvw: no reduced model of structure {struct.name!r} is well posed "
                            f"on the parameter box ({exc})") from exc


def well_posedness_margin(closed_loop: LFTSystem, certificate: BoundCertificate) -> float:
    """Largest eigenvalue of the ``(w, w)`` block of the bound LMI at ``certificate`` (negative: well posed).

    ``closed_loop`` is the error system the certificate is for (merged blocks in the certificate's
    order). A negative value proves ``I - Dvw Delta`` invertible for every Delta in the box, for the
    closed loop and so for the reduced model (module docstring).

    Where rounding in badly scaled coordinates hides the sign, the block is evaluated in the
    power-of-two equilibrated coordinates (:mod:`.scaling`), where it is a positive multiple of an
    exact congruence of this one (the value returned is then that one's).

    Raises
    ------
    VerificationError
        If the block is not negative definite beyond rounding (the certificate does not fit).
    """
    msys = closed_loop.merged()
    if msys.nw == 0:
        return -np.inf
    lam, rounding = _ww_block_eigenvalue(msys, certificate)
    if not lam < -rounding:
        # rounding in badly scaled coordinates can hide the sign: the block in the power-of-two
        # equilibrated coordinates is a positive multiple of an exact congruence of this one
        from .scaling import equilibrate

        sc = equilibrate(msys)
        if not sc.is_identity():
            lam_s, rounding_s = _ww_block_eigenvalue(sc.apply(msys), sc.scale_certificate(msys, certificate))
            if lam_s < -rounding_s:
                return lam_s
    if not lam < -rounding:
        raise VerificationError(f"well-posedness: the certificate's (w, w) block has eigenvalue {lam:.3e} "
                                f"(needs < {-rounding:.1e}); the reduced LFT is not certified well posed")
    return lam


def _ww_block_eigenvalue(msys: LFTSystem, certificate: BoundCertificate) -> tuple[float, float]:
    X = 0.5 * (certificate.X + certificate.X.T)
    F0, _ = lmi_parts(msys, X, certificate.D_matrix(), certificate.G_matrix())
    W = F0[msys.nx:msys.nx + msys.nw, msys.nx:msys.nx + msys.nw]
    lam = float(np.linalg.eigvalsh(W)[-1])
    return lam, 100.0 * W.shape[0] * np.finfo(float).eps * max(1.0, float(np.linalg.norm(W, 2)))
