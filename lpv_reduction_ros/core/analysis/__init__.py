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

Two routes compute it (``certified_l2_bound(..., method=)``): the SDP in ``(X, D, G, gamma)``
(cvxpy; Clarabel, SCS as fallback) and the Riccati route, which eliminates ``X`` through the KYP
lemma and optimises the multipliers only. Either way the certificate is checked again in numpy:
with ``X, D, G`` fixed, ``gamma`` is bisected with eigenvalues until the LMI holds with a margin;
that verified ``gamma`` is what is reported, never a solver's objective.

Less conservative option: full-block S-procedure multipliers (``multipliers="full-block"``;
:mod:`.fullblock_certificate` for the conditions and their check, :mod:`.fullblock` for the SDP).

Modules: :mod:`.certificate` (certificates, the LMI, verification), :mod:`.sdp`, :mod:`.riccati`,
:mod:`.bound` (the entry point), :mod:`.frozen` (grids, frozen H-infinity norms, responses).
"""

from .bound import (AUTO_SDP_FALLBACK_VARIABLES, AUTO_SDP_VARIABLES, BOUND_METHODS, MULTIPLIER_CLASSES, MultiplierClass,
                    RiccatiFallbackWarning, certified_l2_bound, choose_method)
from .certificate import (VERIFY_MARGIN, BoundCertificate, L2Bound, SolverStats, bound_from_certificate, bound_lmi,
                          certificate_arrays, certificate_from_arrays, verify_certificate)
from .frozen import (FrozenNorms, frozen_hinf_grid, frozen_sigma, frozen_stability, frozen_step,
                     hankel_singular_values_grid, parameter_grid)
from .fullblock_certificate import (MAX_FULL_BLOCK_VERTICES, FullBlockCertificate, full_block_bound_from_certificate,
                                    full_block_lmi_parts, verify_full_block)
from .riccati import RiccatiSettings

__all__ = [
    "BoundCertificate",
    "SolverStats",
    "L2Bound",
    "FrozenNorms",
    "RiccatiSettings",
    "VERIFY_MARGIN",
    "BOUND_METHODS",
    "MULTIPLIER_CLASSES",
    "MultiplierClass",
    "FullBlockCertificate",
    "MAX_FULL_BLOCK_VERTICES",
    "full_block_bound_from_certificate",
    "full_block_lmi_parts",
    "verify_full_block",
    "AUTO_SDP_VARIABLES",
    "AUTO_SDP_FALLBACK_VARIABLES",
    "RiccatiFallbackWarning",
    "choose_method",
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
