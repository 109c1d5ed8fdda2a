"""Frequency weights of the mixed-sensitivity design, read from configuration (YAML mappings).

A weight is given either as a static gain or as a transfer function with coefficient lists in
descending powers of ``s``::

    W_S:  {num: [0.5, 0.6], den: [1.0, 0.0006]}     # (0.5 s + 0.6) / (s + 6e-4)
    W_KS: {gain: 0.1}

Each weight becomes an LTI :class:`~lpv_reduction_ros.core.lft.LFTSystem` (no parameter blocks)
in a balanced realisation. Balancing matters here because a sensitivity weight with a pole close
to the origin has a tiny ``B`` or ``C`` in companion form, which makes the synthesis LMIs badly
scaled.

A weight must be proper and strictly stable. Its poles become poles of the generalized plant that
no controller can move (the weight's state is driven by, but does not feed back into, the loop, and
it is not observable from the measurement ``e``); a weight pole on the imaginary axis, such as an
exact integrator, therefore makes the generalized plant non-stabilisable by output feedback, and
a finite LMI solution cannot exist. An integral-like action is obtained with a pole slightly left
of the origin (see docs/synthesis.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import ConfigError
from ..lft import LFTSystem

__all__ = ["WeightSpec", "MixedSensitivityWeights", "weight_from_spec", "weights_from_config", "PAPER_WEIGHTS", "paper_weights"]


@dataclass(frozen=True)
class WeightSpec:
    """A SISO weight: numerator and denominator coefficients (descending powers of s).

    A static gain ``k`` is ``num=(k,), den=(1,)``.
    """

    num: tuple[float, ...]
    den: tuple[float, ...]

    def to_dict(self) -> dict:
        if len(self.den) == 1 and len(self.num) == 1:
            return {"gain": self.num[0] / self.den[0]}
        return {"num": list(self.num), "den": list(self.den)}

    def poles(self) -> np.ndarray:
        return np.roots(np.trim_zeros(np.asarray(self.den, dtype=float), "f"))

    def dc_gain(self) -> float:
        """``W(0)``; infinite for a pole at the origin."""
        den0 = self.den[-1]
        return float(self.num[-1] / den0) if den0 != 0.0 else float("inf")

    def hf_gain(self) -> float:
        """``W(inf)`` (zero for a strictly proper weight)."""
        num = np.trim_zeros(np.asarray(self.num, float), "f")
        den = np.trim_zeros(np.asarray(self.den, float), "f")
        return float(num[0] / den[0]) if len(num) == len(den) else 0.0


def _coefficients(value, where: str) -> tuple[float, ...]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, (list, tuple)) or not value:
        raise ConfigError(f"{where}: expected a non-empty list of numbers, got {value!r}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(f"{where}[{i}]: expected a number, got {v!r}")
        if not np.isfinite(v):
            raise ConfigError(f"{where}[{i}]: must be finite, got {v!r}")
        out.append(float(v))
    return tuple(out)


def _parse_spec(spec, name: str) -> WeightSpec:
    if isinstance(spec, WeightSpec):
        return spec
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        spec = {"gain": spec}
    if not isinstance(spec, Mapping):
        raise ConfigError(f"weight {name}: expected a mapping with 'gain' or 'num'/'den', got {type(spec).__name__}")
    keys = set(spec)
    if keys == {"gain"}:
        vals = _coefficients(spec["gain"], f"weight {name}.gain")
        if len(vals) != 1:
            raise ConfigError(f"weight {name}.gain: expected one number, got {len(vals)}")
        return WeightSpec(num=(vals[0],), den=(1.0,))
    if keys == {"num", "den"}:
        num = _coefficients(spec["num"], f"weight {name}.num")
        den = _coefficients(spec["den"], f"weight {name}.den")
        num_t = np.trim_zeros(np.asarray(num), "f")
        den_t = np.trim_zeros(np.asarray(den), "f")
        if den_t.size == 0:
            raise ConfigError(f"weight {name}.den: the denominator is identically zero")
        if num_t.size > den_t.size:
            raise ConfigError(
                f"weight {name}: improper transfer function (numerator degree {num_t.size - 1} > "
                f"denominator degree {den_t.size - 1}); weights must be proper"
            )
        return WeightSpec(num=tuple(num_t.tolist()) or (0.0,), den=tuple(den_t.tolist()))
    raise ConfigError(
        f"weight {name}: expected exactly the keys 'gain', or 'num' and 'den'; got {sorted(keys)}"
    )


def _controller_canonical(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, ...]:
    """``scipy.signal.tf2ss(num, den)`` of a SISO transfer function, operation for operation (the test
    compares them bit for bit): importing scipy.signal (and scipy.stats with it) cost about 1 s of CPU,
    3 s on a loaded machine, of the start of every node and tool that reads a synthesis config."""
    den = np.trim_zeros(np.asarray(den, float), "f")
    if den.size == 0:
        raise ValueError("the denominator is identically zero")
    num, den = np.asarray(num, float) / den[0], den / den[0]
    lead = 0
    while lead < num.size - 1 and abs(num[lead]) <= 1e-14:  # tf2ss drops such leading terms too
        lead += 1
    num = num[lead:]
    K = den.size
    if num.size > K:
        raise ValueError("improper transfer function: num is longer than den")
    num = np.hstack((np.zeros(K - num.size), num))
    D = np.array([[num[0]]])
    if K == 1:
        return np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), D
    A = np.vstack((-den[np.newaxis, 1:], np.eye(K - 2, K - 1)))
    B = np.eye(K - 1, 1)
    C = num[np.newaxis, 1:] - np.outer(num[:1], den[1:])
    return A, B, C, D


def _balanced(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Balanced realisation of a stable minimal SISO system (square-root method)."""
    Wc = sla.solve_continuous_lyapunov(A, -B @ B.T)
    Wo = sla.solve_continuous_lyapunov(A.T, -C.T @ C)
    try:
        Lc = np.linalg.cholesky(0.5 * (Wc + Wc.T))
        Lo = np.linalg.cholesky(0.5 * (Wo + Wo.T))
    except np.linalg.LinAlgError:
        # not minimal (pole-zero cancellation): keep the companion form, it is still exact
        return A, B, C
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    root = np.sqrt(s)
    T = Lc @ Vt.T / root          # x = T xb
    Ti = (U / root).T @ Lo.T      # xb = Ti x
    return Ti @ A @ T, Ti @ B, C @ T


def weight_from_spec(spec, *, name: str = "W") -> LFTSystem:
    """An LTI weight (balanced realisation) from a gain or ``num``/``den`` mapping.

    Parameters
    ----------
    spec : mapping, number or WeightSpec
        ``{"gain": k}``, ``{"num": [...], "den": [...]}`` or a number (a gain).
    name : str
        Used in error messages.

    Returns
    -------
    LFTSystem
        SISO, no parameter blocks.

    Raises
    ------
    ConfigError
        Malformed, improper, or not strictly stable weight (the message names the pole).

    Examples
    --------
    >>> W = weight_from_spec({"num": [1.0, 2.0], "den": [1.0, 0.5]}, name="W_S")
    >>> W.nx, round(float(W.Dyu[0, 0]), 6)
    (1, 1.0)
    """
    ws = _parse_spec(spec, name)
    poles = ws.poles()
    bad = poles[poles.real >= 0.0]
    if bad.size:
        p = bad[0]
        hint = (" (an exact integrator is not stabilisable in the generalized plant: the weight's state is not "
                "observable from the measurement e; move the pole slightly into the left half-plane, e.g. -1e-3)"
                if abs(p) == 0.0 else "")
        raise ConfigError(f"weight {name}: pole at {complex(p):.6g} is not in the open left half-plane{hint}")
    num = np.asarray(ws.num, float)
    den = np.asarray(ws.den, float)
    if den.size == 1:
        return LFTSystem.from_lti(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[num[0] / den[0]]])
    # coefficients far apart in magnitude (1e300 next to 1) overflow in the realisation: a config error
    with np.errstate(all="ignore"):
        try:
            A, B, C, D = _controller_canonical(num, den)
            A, B, C = _balanced(np.asarray(A, float), np.asarray(B, float), np.asarray(C, float))
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ConfigError(f"weight {name}: no finite realisation of these coefficients ({exc})") from None
    if not all(np.all(np.isfinite(M)) for M in (A, B, C, D)):
        raise ConfigError(f"weight {name}: no finite realisation of these coefficients (overflow)")
    return LFTSystem.from_lti(A, B, C, np.asarray(D, float).reshape(1, 1))


@dataclass(frozen=True, eq=False)
class MixedSensitivityWeights:
    """The weights ``W_S`` (on e = r - y) and ``W_KS`` (on u) with their specs (for provenance)."""

    W_S: LFTSystem
    W_KS: LFTSystem
    spec_S: WeightSpec
    spec_KS: WeightSpec

    def to_dict(self) -> dict:
        return {"W_S": self.spec_S.to_dict(), "W_KS": self.spec_KS.to_dict()}

    @property
    def nx(self) -> int:
        return self.W_S.nx + self.W_KS.nx


def weights_from_config(config) -> MixedSensitivityWeights:
    """Both weights from a mapping ``{"W_S": ..., "W_KS": ...}`` (e.g. the ``weights:`` YAML section).

    Raises
    ------
    ConfigError
        If a key is missing or unknown, or a weight is malformed.
    """
    if not isinstance(config, Mapping):
        raise ConfigError(f"weights: expected a mapping with W_S and W_KS, got {type(config).__name__}")
    missing = [k for k in ("W_S", "W_KS") if k not in config]
    extra = [k for k in config if k not in ("W_S", "W_KS")]
    if missing or extra:
        raise ConfigError(f"weights: missing keys {missing}, unknown keys {extra} (expected W_S and W_KS)")
    spec_S = _parse_spec(config["W_S"], "W_S")
    spec_KS = _parse_spec(config["W_KS"], "W_KS")
    return MixedSensitivityWeights(W_S=weight_from_spec(spec_S, name="W_S"), W_KS=weight_from_spec(spec_KS, name="W_KS"),
                                   spec_S=spec_S, spec_KS=spec_KS)


#: The weights of the paper's case (config/synthesis.yaml): W_S a low-pass with integral-like action
#: (peak sensitivity 2, crossover about 0.3 rad/s, DC gain 1000 with the pole at -3e-4), W_KS a
#: constant that limits the control effort and makes the problem regular (D12 of full rank).
PAPER_WEIGHTS = {"W_S": {"num": [0.5, 0.3], "den": [1.0, 3.0e-4]}, "W_KS": {"gain": 0.1}}


def paper_weights() -> MixedSensitivityWeights:
    """:data:`PAPER_WEIGHTS` as :class:`MixedSensitivityWeights`."""
    return weights_from_config(PAPER_WEIGHTS)
