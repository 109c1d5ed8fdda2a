"""Mixed-sensitivity generalized plants for LFT plants (paper Section IV-B).

For a SISO LFT plant ``G`` (input u, output y, delta channel ``w -> v``) and weights ``W_S``,
``W_KS``, the generalized plant has::

    inputs  [w_G (q), r, u]
    outputs [v_G (q), z_S = W_S e, z_KS = W_KS u, e = r - y]

and keeps G's delta channel (same parameters and blocks). Closing it with a controller
``u = K e`` by :func:`~lpv_reduction_ros.core.lft.lower_lft` (``n_meas=1, n_ctrl=1``) gives the
closed loop from ``r`` to ``z = [W_S S r; W_KS K S r]``. The state is ``[x_G, x_S, x_KS]``.

:func:`tracking_plant` is the unweighted variant used for evaluation: outputs
``[v_G, y, u, e]``, so that ``F_l(P_track, K)`` maps r to ``[y, u, e]`` (T, KS, S).
"""

from __future__ import annotations

import numpy as np

from ..errors import ModelValidationError
from ..lft import LFTSystem
from .weights import MixedSensitivityWeights

__all__ = ["mixed_sensitivity_plant", "tracking_plant", "N_MEAS", "N_CTRL"]

#: The loop is SISO: one measurement (e) and one control (u).
N_MEAS = 1
N_CTRL = 1


def _check_siso(G: LFTSystem) -> None:
    if not isinstance(G, LFTSystem):
        raise ModelValidationError(f"plant: expected an LFTSystem, got {type(G).__name__}")
    if G.nu != 1 or G.ny != 1:
        raise ModelValidationError(f"plant: the mixed-sensitivity loop needs a SISO plant, got {G.ny} outputs x {G.nu} inputs")


def mixed_sensitivity_plant(G: LFTSystem, weights: MixedSensitivityWeights) -> LFTSystem:
    """The mixed-sensitivity generalized plant of ``G`` (see module docstring).

    Parameters
    ----------
    G : LFTSystem
        SISO plant (any parameter blocks, possibly none).
    weights : MixedSensitivityWeights
        ``W_S`` weights ``e``, ``W_KS`` weights ``u``; both LTI SISO.

    Returns
    -------
    LFTSystem
        Inputs ``[w_G, r, u]``, outputs ``[v_G, z_S, z_KS, e]``, state ``[x_G, x_S, x_KS]``, G's
        parameters and blocks.

    Examples
    --------
    >>> from lpv_reduction_ros.core import mass_spring_damper
    >>> from lpv_reduction_ros.core.control_design.weights import weights_from_config
    >>> W = weights_from_config({"W_S": {"num": [0.5, 0.5], "den": [1, 0.001]}, "W_KS": {"gain": 0.1}})
    >>> P = mixed_sensitivity_plant(mass_spring_damper(n_masses=3), W)
    >>> P.nx, P.nw, P.nu, P.ny
    (7, 3, 2, 3)
    """
    _check_siso(G)
    for label, W in (("W_S", weights.W_S), ("W_KS", weights.W_KS)):
        if W.nu != 1 or W.ny != 1 or not W.is_lti:
            raise ModelValidationError(f"weights: {label} must be an LTI SISO system")
    WS, WK = weights.W_S, weights.W_KS
    n, ns, nk, q = G.nx, WS.nx, WK.nx, G.nw
    N = n + ns + nk
    # e = r - y = -Cy x - Dyw w + r - Dyu u
    Ce, Dew, Der, Deu = -G.Cy, -G.Dyw, np.ones((1, 1)), -G.Dyu
    A = np.zeros((N, N))
    A[:n, :n] = G.A
    A[n:n + ns, :n] = WS.Bu @ Ce
    A[n:n + ns, n:n + ns] = WS.A
    A[n + ns:, n + ns:] = WK.A
    Bw = np.vstack([G.Bw, WS.Bu @ Dew, np.zeros((nk, q))])
    Bu = np.zeros((N, 2))
    Bu[:n, 1:] = G.Bu
    Bu[n:n + ns, 0:1] = WS.Bu @ Der
    Bu[n:n + ns, 1:] = WS.Bu @ Deu
    Bu[n + ns:, 1:] = WK.Bu
    Cv = np.hstack([G.Cv, np.zeros((q, ns + nk))])
    Dvu = np.hstack([np.zeros((q, 1)), G.Dvu])
    Cy = np.zeros((3, N))
    Cy[0, :n] = (WS.Dyu @ Ce)[0]
    Cy[0, n:n + ns] = WS.Cy[0]
    Cy[1, n + ns:] = WK.Cy[0]
    Cy[2, :n] = Ce[0]
    Dyw = np.vstack([WS.Dyu @ Dew, np.zeros((1, q)), Dew])
    Dyu = np.array([[WS.Dyu[0, 0] * Der[0, 0], WS.Dyu[0, 0] * Deu[0, 0]],
                    [0.0, WK.Dyu[0, 0]],
                    [Der[0, 0], Deu[0, 0]]])
    return LFTSystem(A=A, Bw=Bw, Bu=Bu, Cv=Cv, Dvw=G.Dvw, Dvu=Dvu, Cy=Cy, Dyw=Dyw, Dyu=Dyu,
                     parameters=G.parameters, blocks=G.blocks)


def tracking_plant(G: LFTSystem) -> LFTSystem:
    """Unweighted loop plant: inputs ``[w_G, r, u]``, outputs ``[v_G, y, u, e, e]`` (the last is the measurement).

    ``lower_lft(tracking_plant(G), K, n_meas=1, n_ctrl=1)`` maps r to ``[y, u, e]``, i.e. the
    complementary sensitivity T, KS and the sensitivity S, with G's and K's delta channels.
    """
    _check_siso(G)
    n, q = G.nx, G.nw
    Bu = np.hstack([np.zeros((n, 1)), G.Bu])
    Dvu = np.hstack([np.zeros((q, 1)), G.Dvu])
    # outputs [y, u, e (performance copy), e (measurement, consumed by lower_lft)]
    Cy = np.vstack([G.Cy, np.zeros((1, n)), -G.Cy, -G.Cy])
    Dyw = np.vstack([G.Dyw, np.zeros((1, q)), -G.Dyw, -G.Dyw])
    Dyu = np.array([[0.0, G.Dyu[0, 0]], [0.0, 1.0], [1.0, -G.Dyu[0, 0]], [1.0, -G.Dyu[0, 0]]])
    return LFTSystem(A=G.A, Bw=G.Bw, Bu=Bu, Cv=G.Cv, Dvw=G.Dvw, Dvu=Dvu, Cy=Cy, Dyw=Dyw, Dyu=Dyu,
                     parameters=G.parameters, blocks=G.blocks)
