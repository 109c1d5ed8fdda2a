"""A second example model: the quarter-car active suspension with two scheduling parameters.

Equations (the standard two-degree-of-freedom quarter car, e.g. Hrovat, "Survey of advanced
suspension developments and related optimal control applications", Automatica 33(10), 1997;
the LPV form with a scheduled damper follows Gáspár, Szászi and Bokor's LPV suspension designs)::

    m_s z_s'' = -k_s (z_s - z_u) - c_s (z_s' - z_u') + u
    m_u z_u'' =  k_s (z_s - z_u) + c_s (z_s' - z_u') - k_t (z_u - z_r) - u

State ``x = [z_s - z_u, z_s', z_u - z_r, z_u']`` (suspension deflection, body velocity, tyre
deflection, wheel velocity); inputs ``[z_r', u]`` (road velocity in m/s, actuator force in kN);
outputs ``[z_s'', z_s - z_u]`` (body acceleration in m/s^2, suspension deflection in cm). The
scheduling parameters are the suspension stiffness ``k_s`` and the (semi-active) damping ``c_s``,
which enter the model affinely; :meth:`LFTSystem.from_affine` gives the LFT (one block each).

:func:`quarter_car_generalized_plant` makes a generalized plant of it for the general synthesis
(docs/synthesis.md): disturbances ``[z_r', n]`` (road, measurement noise), performance outputs
``[a z_s'', b (z_s - z_u), c u]``, measurement ``z_s - z_u + noise * n``, control ``u``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .errors import ModelValidationError
from .lft import LFTSystem, Parameter

__all__ = ["QuarterCarSpec", "quarter_car", "quarter_car_generalized_plant"]


@dataclass(frozen=True)
class QuarterCarSpec:
    """Physical values (SI, except the force in kN and the deflection output in cm)."""

    sprung_mass: float = 250.0
    unsprung_mass: float = 35.0
    tyre_stiffness: float = 160000.0
    ks_range: tuple[float, float] = (12000.0, 20000.0)
    cs_range: tuple[float, float] = (600.0, 1400.0)

    def __post_init__(self) -> None:
        for name in ("sprung_mass", "unsprung_mass", "tyre_stiffness"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0.0:
                raise ModelValidationError(f"quarter car: {name} must be a positive number, got {v!r}")
        for name in ("ks_range", "cs_range"):
            lo, hi = getattr(self, name)
            if not (0.0 < lo < hi and np.isfinite(hi)):
                raise ModelValidationError(f"quarter car: {name} must be 0 < lo < hi, got {(lo, hi)!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def quarter_car(spec: QuarterCarSpec | None = None) -> LFTSystem:
    """The quarter-car LFT model (module docstring): 4 states, 2 inputs, 2 outputs, parameters ``k_s``, ``c_s``."""
    s = spec or QuarterCarSpec()
    ms, mu, kt = s.sprung_mass, s.unsprung_mass, s.tyre_stiffness
    # A(ks, cs) = A0 + ks A1 + cs A2 with x = [z_s - z_u, z_s', z_u - z_r, z_u']
    A0 = np.array([[0.0, 1.0, 0.0, -1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, -kt / mu, 0.0]])
    A1 = np.array([[0.0] * 4, [-1.0 / ms, 0.0, 0.0, 0.0], [0.0] * 4, [1.0 / mu, 0.0, 0.0, 0.0]])
    A2 = np.array([[0.0] * 4, [0.0, -1.0 / ms, 0.0, 1.0 / ms], [0.0] * 4, [0.0, 1.0 / mu, 0.0, -1.0 / mu]])
    # inputs [z_r' (m/s), u (kN)]
    B0 = np.array([[0.0, 0.0], [0.0, 1000.0 / ms], [-1.0, 0.0], [0.0, -1000.0 / mu]])
    # outputs [z_s'' (m/s^2), 100 (z_s - z_u) (cm)]
    C0 = np.array([[0.0] * 4, [100.0, 0.0, 0.0, 0.0]])
    C1 = np.array([A1[1], [0.0] * 4])
    C2 = np.array([A2[1], [0.0] * 4])
    D0 = np.array([[0.0, 1000.0 / ms], [0.0, 0.0]])
    Z = np.zeros((2, 2))
    params = (Parameter("k_s", *s.ks_range), Parameter("c_s", *s.cs_range))
    return LFTSystem.from_affine([A0, A1, A2], [B0, np.zeros((4, 2)), np.zeros((4, 2))], [C0, C1, C2], [D0, Z, Z], params)


def quarter_car_generalized_plant(G: LFTSystem, *, accel_weight: float = 1.0, deflection_weight: float = 1.0,
                                  force_weight: float = 0.5, noise: float = 0.01) -> LFTSystem:
    """Generalized plant of :func:`quarter_car` (module docstring), constant weights.

    Inputs ``[w, z_r', n, u]``, outputs ``[v, z_1, z_2, z_3, y]``: measure with ``n_meas=1``,
    control with ``n_ctrl=1``.
    """
    if (G.nu, G.ny) != (2, 2):
        raise ModelValidationError(f"quarter car plant: expected 2 inputs and 2 outputs, got {G.nu} and {G.ny}")
    for name, v in (("accel_weight", accel_weight), ("deflection_weight", deflection_weight),
                    ("force_weight", force_weight), ("noise", noise)):
        if not (np.isfinite(v) and v > 0.0):
            raise ModelValidationError(f"quarter car plant: {name} must be positive, got {v!r}")
    n, q = G.nx, G.nw
    Bu = np.hstack([G.Bu[:, :1], np.zeros((n, 1)), G.Bu[:, 1:]])
    Dvu = np.hstack([G.Dvu[:, :1], np.zeros((q, 1)), G.Dvu[:, 1:]])
    Wz = np.diag([accel_weight, deflection_weight])
    Cy = np.vstack([Wz @ G.Cy, np.zeros((1, n)), G.Cy[1:]])
    Dyw = np.vstack([Wz @ G.Dyw, np.zeros((1, q)), G.Dyw[1:]])
    Dg = np.hstack([G.Dyu[:, :1], np.zeros((2, 1)), G.Dyu[:, 1:]])
    Dyu = np.vstack([Wz @ Dg, [[0.0, 0.0, force_weight]], Dg[1:] + np.array([[0.0, noise, 0.0]])])
    return LFTSystem(A=G.A, Bw=G.Bw, Bu=Bu, Cv=G.Cv, Dvw=G.Dvw, Dvu=Dvu, Cy=Cy, Dyw=Dyw, Dyu=Dyu,
                     parameters=G.parameters, blocks=G.blocks)
