"""Mixed-sensitivity generalized plants for LFT plants (paper Section IV-B).

For an LFT plant ``G`` (inputs u (nu), outputs y (ny), delta channel ``w -> v``) and weights
``W_S`` (ny x ny, or SISO on every channel), ``W_KS`` (nu x nu, or SISO), the generalized plant has::

    inputs  [w_G (q), r (ny), u (nu)]
    outputs [v_G (q), z_S = W_S e (ny), z_KS = W_KS u (nu), e = r - y (ny)]

and keeps G's delta channel (same parameters and blocks). Closing it with a controller
``u = K e`` by :func:`~lpv_reduction_ros.core.lft.lower_lft` (``n_meas = ny, n_ctrl = nu``:
:func:`loop_channels`) gives the closed loop from ``r`` to ``z = [W_S S r; W_KS K S r]``. The
state is ``[x_G, x_S, x_KS]``. It is one way of making a generalized plant; a user's own one is
synthesised directly (:class:`~.design.GeneralizedPlantSettings`).

:func:`tracking_plant` is the unweighted variant used for evaluation: outputs
``[v_G, y, u, e]``, so that ``F_l(P_track, K)`` maps r to ``[y, u, e]`` (T, KS, S).
"""

from __future__ import annotations

import numpy as np

from ..errors import ModelValidationError
from ..lft import LFTSystem
from .weights import MixedSensitivityWeights

__all__ = ["mixed_sensitivity_plant", "tracking_plant", "loop_channels", "N_MEAS", "N_CTRL"]

#: The paper's loop is SISO: one measurement (e) and one control (u). A MIMO plant's loop has
#: ``G.ny`` measurements and ``G.nu`` controls (:func:`loop_channels`).
N_MEAS = 1
N_CTRL = 1


def loop_channels(G: LFTSystem) -> tuple[int, int]:
    """``(n_meas, n_ctrl)`` of the mixed-sensitivity and tracking plants of ``G``: ``(G.ny, G.nu)``."""
    return G.ny, G.nu


def _check_plant(G: LFTSystem) -> None:
    if not isinstance(G, LFTSystem):
        raise ModelValidationError(f"plant: expected an LFTSystem, got {type(G).__name__}")
    if G.nu < 1 or G.ny < 1:
        raise ModelValidationError(f"plant: the loop needs at least one input and one output, got {G.ny} x {G.nu}")


def _per_channel(W: LFTSystem, n: int) -> LFTSystem:
    """``W`` (LTI, SISO, or n x n) as an n x n weight: a SISO weight on every channel (``W I_n``)."""
    if W.nu == n and W.ny == n:
        return W
    if W.nu != 1 or W.ny != 1:
        raise ModelValidationError(f"weights: a weight must be SISO or {n} x {n}, got {W.ny} x {W.nu}")
    eye = np.eye(n)
    return LFTSystem.from_lti(np.kron(eye, W.A), np.kron(eye, W.Bu), np.kron(eye, W.Cy), np.kron(eye, W.Dyu))


def mixed_sensitivity_plant(G: LFTSystem, weights: MixedSensitivityWeights) -> LFTSystem:
    """The mixed-sensitivity generalized plant of ``G`` (see module docstring).

    Parameters
    ----------
    G : LFTSystem
        Plant with ``nu`` inputs and ``ny`` outputs (any parameter blocks, possibly none).
    weights : MixedSensitivityWeights
        ``W_S`` weights ``e`` (ny x ny), ``W_KS`` weights ``u`` (nu x nu); both LTI; a SISO weight
        is applied to every channel.

    Returns
    -------
    LFTSystem
        Inputs ``[w_G, r (ny), u (nu)]``, outputs ``[v_G, z_S (ny), z_KS (nu), e (ny)]``, state
        ``[x_G, x_S, x_KS]``, G's parameters and blocks. Close it with ``n_meas = ny``,
        ``n_ctrl = nu`` (:func:`loop_channels`).

    Examples
    --------
    >>> from lpv_reduction_ros.core import mass_spring_damper
    >>> from lpv_reduction_ros.core.control_design.weights import weights_from_config
    >>> W = weights_from_config({"W_S": {"num": [0.5, 0.5], "den": [1, 0.001]}, "W_KS": {"gain": 0.1}})
    >>> P = mixed_sensitivity_plant(mass_spring_damper(n_masses=3), W)
    >>> P.nx, P.nw, P.nu, P.ny
    (7, 3, 2, 3)
    """
    _check_plant(G)
    for label, W in (("W_S", weights.W_S), ("W_KS", weights.W_KS)):
        if not W.is_lti:
            raise ModelValidationError(f"weights: {label} must be an LTI system")
    ny, nu = G.ny, G.nu
    WS, WK = _per_channel(weights.W_S, ny), _per_channel(weights.W_KS, nu)
    n, ns, nk, q = G.nx, WS.nx, WK.nx, G.nw
    N = n + ns + nk
    # e = r - y = -Cy x - Dyw w + r - Dyu u
    Ce, Dew, Der, Deu = -G.Cy, -G.Dyw, np.eye(ny), -G.Dyu
    A = np.zeros((N, N))
    A[:n, :n] = G.A
    A[n:n + ns, :n] = WS.Bu @ Ce
    A[n:n + ns, n:n + ns] = WS.A
    A[n + ns:, n + ns:] = WK.A
    Bw = np.vstack([G.Bw, WS.Bu @ Dew, np.zeros((nk, q))])
    Bu = np.zeros((N, ny + nu))
    Bu[:n, ny:] = G.Bu
    Bu[n:n + ns, :ny] = WS.Bu @ Der
    Bu[n:n + ns, ny:] = WS.Bu @ Deu
    Bu[n + ns:, ny:] = WK.Bu
    Cv = np.hstack([G.Cv, np.zeros((q, ns + nk))])
    Dvu = np.hstack([np.zeros((q, ny)), G.Dvu])
    Cy = np.zeros((ny + nu + ny, N))
    Cy[:ny, :n] = WS.Dyu @ Ce
    Cy[:ny, n:n + ns] = WS.Cy
    Cy[ny:ny + nu, n + ns:] = WK.Cy
    Cy[ny + nu:, :n] = Ce
    Dyw = np.vstack([WS.Dyu @ Dew, np.zeros((nu, q)), Dew])
    Dyu = np.block([[WS.Dyu @ Der, WS.Dyu @ Deu],
                    [np.zeros((nu, ny)), WK.Dyu],
                    [Der, Deu]])
    return LFTSystem(A=A, Bw=Bw, Bu=Bu, Cv=Cv, Dvw=G.Dvw, Dvu=Dvu, Cy=Cy, Dyw=Dyw, Dyu=Dyu,
                     parameters=G.parameters, blocks=G.blocks)


def tracking_plant(G: LFTSystem) -> LFTSystem:
    """Unweighted loop plant: inputs ``[w_G, r (ny), u (nu)]``, outputs ``[v_G, y, u, e, e]`` (the last ``ny`` are the measurement).

    ``lower_lft(tracking_plant(G), K, n_meas=G.ny, n_ctrl=G.nu)`` maps r to ``[y, u, e]``, i.e. the
    complementary sensitivity T, KS and the sensitivity S, with G's and K's delta channels.
    """
    _check_plant(G)
    n, q, ny, nu = G.nx, G.nw, G.ny, G.nu
    Bu = np.hstack([np.zeros((n, ny)), G.Bu])
    Dvu = np.hstack([np.zeros((q, ny)), G.Dvu])
    # outputs [y, u, e (performance copy), e (measurement, consumed by lower_lft)]
    Cy = np.vstack([G.Cy, np.zeros((nu, n)), -G.Cy, -G.Cy])
    Dyw = np.vstack([G.Dyw, np.zeros((nu, q)), -G.Dyw, -G.Dyw])
    Dyu = np.block([[np.zeros((ny, ny)), G.Dyu], [np.zeros((nu, ny)), np.eye(nu)],
                    [np.eye(ny), -G.Dyu], [np.eye(ny), -G.Dyu]])
    return LFTSystem(A=G.A, Bw=G.Bw, Bu=Bu, Cv=G.Cv, Dvw=G.Dvw, Dvu=Dvu, Cy=Cy, Dyw=Dyw, Dyu=Dyu,
                     parameters=G.parameters, blocks=G.blocks)
