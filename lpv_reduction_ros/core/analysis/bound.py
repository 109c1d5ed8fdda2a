"""``certified_l2_bound``: the certified induced-L2 bound, by the SDP route or the Riccati route."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from ..errors import InfeasibleError, ModelValidationError, UnstableSystemError, VerificationError
from ..lft import LFTSystem
from .certificate import VERIFY_MARGIN, BoundCertificate, L2Bound
from .frozen import frozen_stability, parameter_grid
from .riccati import RiccatiSettings, riccati_bound
from .fullblock import check_full_block_size, full_block_bound
from .sdp import sdp_bound

__all__ = ["certified_l2_bound", "BOUND_METHODS", "MULTIPLIER_CLASSES", "MultiplierClass",
            "AUTO_SDP_VARIABLES", "AUTO_SDP_FALLBACK_VARIABLES", "choose_method",
           "RiccatiFallbackWarning"]

#: ``method="auto"`` takes the SDP route while its number of scalar unknowns
#: (``nx (nx + 1) / 2 + sum r_j^2``) is at most this, the Riccati route above. The SDP is exact
#: where it finishes, the Riccati route can end above the optimum on error systems of small gain
#: (docs/analysis.md, "Limits"), so the SDP is kept while it is affordable: at 1900 unknowns (the
#: benchmark with N = 25, 50 states) it took 27 s and 0.8 GB, at 7550 (N = 50) more than 300 s
#: (bench/results/scale.md); error systems of the N = 10 reductions (up to 28 states) stay below.
AUTO_SDP_VARIABLES = 1500


def _sdp(msys: LFTSystem, opts: dict, t0: float) -> L2Bound:
    return sdp_bound(msys, solver=opts["solver"], eps=opts["eps"], margin=opts["margin"], max_passes=opts["max_passes"],
                     fallback=opts["fallback"], solver_options=opts["solver_options"], t0=t0)


def _riccati(msys: LFTSystem, opts: dict, t0: float) -> L2Bound:
    return riccati_bound(msys, settings=opts["riccati"], margin=opts["margin"], t0=t0, progress=opts["progress"])


#: The routes by name (``method=``).
BOUND_METHODS: dict[str, Callable[[LFTSystem, dict, float], L2Bound]] = {"sdp": _sdp, "riccati": _riccati}


#: Under ``"auto"``, a failed Riccati route falls back to the SDP up to this many unknowns
#: (about 85 states; beyond, the SDP takes longer than the user would wait, bench/results/scale.md).
AUTO_SDP_FALLBACK_VARIABLES = 4000


@dataclass(frozen=True)
class MultiplierClass:
    """A class of multipliers for the uncertainty ``Delta = blkdiag(delta_j I)`` (docs/analysis.md).

    ``bound(msys, dg, opts, t0)`` receives the D/G bound ``dg`` of the merged system (every class
    starts from it, so none is ever higher) and returns the class's verified bound; ``check(msys)``
    raises ModelValidationError before any computation when the class cannot be used on ``msys``.
    """

    name: str
    description: str
    bound: Callable[[LFTSystem, L2Bound, dict, float], L2Bound]
    check: Callable[[LFTSystem], None] = lambda msys: None


def _full_block(coupling: str) -> Callable[[LFTSystem, L2Bound, dict, float], L2Bound]:
    def run(msys: LFTSystem, dg: L2Bound, opts: dict, t0: float) -> L2Bound:
        return full_block_bound(msys, dg, coupling=coupling, solver=opts["solver"], eps=opts["eps"], margin=opts["margin"],
                                max_passes=opts["max_passes"], solver_options=opts["solver_options"], t0=t0)
    return run


#: The multiplier classes by name (``multipliers=``).
MULTIPLIER_CLASSES: dict[str, MultiplierClass] = {
    "dg": MultiplierClass("dg", "D/G scalings per parameter (D_j > 0, G_j skew); the default",
                          lambda msys, dg, opts, t0: dg),
    "full-block": MultiplierClass("full-block", "full-block S-procedure, Q, S, R full: vertex conditions at all 2^n_rho "
                                  "vertices and Q_jj <= 0 (an SDP; n_rho <= 10)", _full_block("full"),
                                  lambda msys: check_full_block_size(msys, "full")),
    "full-block-banded": MultiplierClass("full-block-banded", "full-block S-procedure with couplings between neighbouring "
                                         "parameters only (|i - j| <= 1): all 2^n_rho vertex conditions, fewer unknowns",
                                         _full_block("banded"), lambda msys: check_full_block_size(msys, "banded")),
    "full-block-pairs": MultiplierClass("full-block-pairs", "full-block S-procedure as a sum of pieces, one per pair of "
                                        "neighbouring parameters, each with its own 4 vertex conditions (any n_rho; an SDP)",
                                        _full_block("pairs"), lambda msys: check_full_block_size(msys, "pairs")),
    "full-block-diagonal": MultiplierClass("full-block-diagonal", "full-block S-procedure without couplings between "
                                           "parameters: 2 n_rho vertex conditions (an SDP)", _full_block("block-diagonal"),
                                           lambda msys: check_full_block_size(msys, "block-diagonal")),
}


class RiccatiFallbackWarning(UserWarning):
    """``method="auto"``: the Riccati route failed and the SDP route computed the bound."""


def _sdp_unknowns(msys: LFTSystem) -> int:
    return msys.nx * (msys.nx + 1) // 2 + sum(b.size ** 2 for b in msys.blocks)


def choose_method(msys: LFTSystem) -> str:
    """The route ``method="auto"`` takes for a merged system."""
    return "sdp" if _sdp_unknowns(msys) <= AUTO_SDP_VARIABLES else "riccati"


def certified_l2_bound(sys: LFTSystem, *, method: str = "auto", solver: str = "clarabel", eps: float = 1e-9,
                       margin: float = VERIFY_MARGIN, max_passes: int = 3, fallback: bool = True,
                       solver_options: dict | None = None, riccati: RiccatiSettings | None = None,
                       progress: Callable | None = None, multipliers: str = "dg", dg_bound: L2Bound | None = None) -> L2Bound:
    """Certified induced-L2 bound of an LFT system under arbitrarily fast parameter variation.

    Parameters
    ----------
    sys : LFTSystem
        Any well-posed LFT system; its blocks are merged per parameter first.
    method : {"auto", "sdp", "riccati"}
        ``"sdp"``: the SDP in ``(X, D, G, gamma)`` through cvxpy (docs/analysis.md).
        ``"riccati"``: ``X`` eliminated, the multipliers optimised on the Riccati-gap barrier
        (:mod:`.riccati`); it scales to 100-200 states. ``"auto"``: the SDP for small problems
        (:func:`choose_method`). Both give the same optimum (to the optimiser's tolerance).
    solver : {"clarabel", "scs"}
        SDP route: solver (through cvxpy). With ``fallback`` the other one is tried when the first fails.
    eps : float
        SDP route: strictness used inside the SDP (``LMI <= -eps I``, ``X >= eps I``).
    margin : float
        Relative margin of the independent numpy verification (see :data:`VERIFY_MARGIN`); both routes.
    max_passes : int
        SDP route: after a pass whose certificate does not verify or whose status is not optimal,
        the SDP is solved again in coordinates balanced by the previous pass.
    solver_options : dict, optional
        SDP route: options passed to the solver.
    riccati : RiccatiSettings, optional
        Riccati route: schedule and options.
    progress : callable, optional
        Riccati route: called with each :class:`~..kyp.path.StageRecord` (stage, weight, gamma, time).
    multipliers : str
        A name of :data:`MULTIPLIER_CLASSES`: ``"dg"`` (D/G scalings, the default), ``"full-block"``
        (full-block S-procedure, vertex conditions at all ``2^n_rho`` vertices) or
        ``"full-block-banded"`` (couplings between neighbouring parameters only) or
        ``"full-block-diagonal"`` (one full block per parameter). The full-block classes start from
        the D/G bound computed by ``method`` and solve one more SDP (``solver``, ``eps``,
        ``max_passes``); their certificate is a :class:`~.fullblock_certificate.FullBlockCertificate`
        and their bound is never above the D/G bound. ModelValidationError when the full-block SDP
        is beyond its limits (vertex count, unknowns).
    dg_bound : L2Bound, optional
        Full-block classes: the D/G bound of the same system, when the caller already has it (it is
        not computed again; its certificate is re-verified as a full-block one before it counts).

    Returns
    -------
    L2Bound
        Verified bound; never an unverified number. ``solver.solver`` names the route's engine.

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
    >>> round(certified_l2_bound(LFTSystem.from_lti([[-1.0]], [[1.0]], [[2.0]], [[0.0]]), method="riccati").gamma, 4)
    2.0
    """
    t0 = time.perf_counter()
    if method != "auto" and method not in BOUND_METHODS:
        raise ModelValidationError(f"method: must be 'auto' or one of {sorted(BOUND_METHODS)}, got {method!r}")
    if not isinstance(multipliers, str) or multipliers not in MULTIPLIER_CLASSES:
        raise ModelValidationError(f"multipliers: must be one of {sorted(MULTIPLIER_CLASSES)}, got {multipliers!r}")
    msys = sys.merged()
    MULTIPLIER_CLASSES[multipliers].check(msys)
    # one BLAS thread: many small eigenvalue problems (two threads only synchronise, 10x slower on 2 cores)
    with threadpool_limits(limits=1, user_api="blas"):
        stable, worst, where = frozen_stability(msys, parameter_grid(msys, points_per_parameter=5, max_points=243))
    if not stable:
        raise UnstableSystemError(
            f"system is not stable: frozen state matrix at rho={np.round(where, 6).tolist()} has an eigenvalue with real part {worst:.3e}"
        )
    route = choose_method(msys) if method == "auto" else method
    opts = {"solver": solver, "eps": eps, "margin": margin, "max_passes": max_passes, "fallback": fallback,
            "solver_options": solver_options, "riccati": riccati if riccati is not None else RiccatiSettings(),
            "progress": progress}
    if dg_bound is not None:
        c = getattr(dg_bound, "certificate", None)
        if not isinstance(c, BoundCertificate) or c.X.shape != (msys.nx, msys.nx) or sum(d.shape[0] for d in c.D) != msys.nw:
            raise ModelValidationError("dg_bound: must be the D/G L2Bound of the same system")
        return MULTIPLIER_CLASSES[multipliers].bound(msys, dg_bound, opts, t0)
    dg = _dg_bound(msys, method, route, opts, t0)
    return MULTIPLIER_CLASSES[multipliers].bound(msys, dg, opts, t0)


def _dg_bound(msys: LFTSystem, method: str, route: str, opts: dict, t0: float) -> L2Bound:
    try:
        return BOUND_METHODS[route](msys, opts, t0)
    except (InfeasibleError, VerificationError) as exc:
        # The Riccati route's failure to start or to verify is not a proof that no certificate
        # exists (its start D = I can be numerically unusable where the anti-stabilising Riccati
        # solution is ill-conditioned, docs/analysis.md "Limits"); the SDP decides while affordable.
        if method != "auto" or route != "riccati" or _sdp_unknowns(msys) > AUTO_SDP_FALLBACK_VARIABLES:
            raise
        warnings.warn(f"certified bound: the Riccati route failed ({exc}); solving the SDP", RiccatiFallbackWarning, stacklevel=3)
        return BOUND_METHODS["sdp"](msys, opts, t0)
