"""Scheduling and reference profiles: deterministic signals of time (pure numpy).

The same profile objects drive the scheduling node and the offline sampled-data simulator
(:mod:`lpv_reduction_ros.core.simulation`), so both see bit-identical values at the same sample
times. A profile is called on an array of times (seconds) and returns one value per time.

Scalar profiles (``ScalarProfile`` subclasses) give a signal ``s(t)``:

- :class:`ConstantProfile`: ``s(t) = value``;
- :class:`StepProfile`: piecewise constant, ``initial`` before ``times[0]``, then ``levels[i]`` from
  ``times[i]`` on (a step takes effect *at* its time: ``s(times[i]) = levels[i]``);
- :class:`SineProfile`: ``offset + amplitude * sin(2 pi t / period + phase)``;
- :class:`RampProfile`: piecewise linear through the knots ``(times[i], values[i])``, held constant
  before the first and after the last knot;
- :class:`RandomRateLimitedProfile`: piecewise linear through random knots every ``knot_interval``
  seconds; each knot moves from the previous one towards a uniformly drawn target in ``[lo, hi]``,
  by at most ``rate_limit * knot_interval``, so the signal stays in ``[lo, hi]`` and its slope is at
  most ``rate_limit``. The knots are drawn from ``numpy.random.default_rng(seed)`` in order, so
  the signal depends only on the seed (not on how, or in which chunks, it is evaluated).

Every scalar profile knows its exact range over all time (:meth:`ScalarProfile.bounds`), so a
profile outside a parameter's range is rejected at construction of :class:`SchedulingProfile`
(:class:`~lpv_reduction_ros.core.errors.ConfigError`), never clamped.

:class:`SchedulingProfile` stacks one scalar profile per scheduling parameter into an
``(n, n_rho)`` array; :func:`profile_from_spec` builds a scalar profile from a
:class:`ProfileSpec` (the frozen configuration used by the nodes and the tools).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from .errors import ConfigError
from .lft import Parameter

__all__ = [
    "ScalarProfile",
    "ConstantProfile",
    "StepProfile",
    "SineProfile",
    "RampProfile",
    "RandomRateLimitedProfile",
    "SchedulingProfile",
    "StackedProfile",
    "ProfileSpec",
    "PROFILE_KINDS",
    "profile_from_spec",
    "scheduling_from_spec",
    "reference_from_spec",
    "sample_times",
    "sample_time_ns",
    "profile_spec_from_mapping",
]

PROFILE_KINDS = ("constant", "steps", "sine", "ramps", "random")

# Relative slack of the range check: a profile whose bound equals a range end up to rounding is
# accepted (same tolerance as LFTSystem.normalise), anything further out is a configuration error.
_RANGE_TOL = 1e-9


def _finite(name: str, value) -> float:
    if isinstance(value, bool):
        raise ConfigError(f"{name}: expected a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name}: expected a number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ConfigError(f"{name}: must be finite, got {v}")
    return v


def _finite_vector(name: str, values) -> tuple[float, ...]:
    if isinstance(values, (str, bytes)):
        raise ConfigError(f"{name}: expected a list of numbers, got {values!r}")
    try:
        items = list(values)
    except TypeError as exc:
        raise ConfigError(f"{name}: expected a list of numbers, got {values!r}") from exc
    return tuple(_finite(f"{name}[{i}]", v) for i, v in enumerate(items))


def _times_array(t) -> np.ndarray:
    arr = np.asarray(t, dtype=float)
    if arr.ndim > 1:
        raise ConfigError(f"profile times: expected a scalar or a 1-D array, got shape {arr.shape}")
    return np.atleast_1d(arr)


class ScalarProfile:
    """Base class of scalar signals ``s(t)``; subclasses are frozen dataclasses."""

    def __call__(self, t) -> np.ndarray:
        """Values at the times ``t`` (scalar or 1-D array, seconds) as a 1-D float array."""
        return self._values(_times_array(t))

    def _values(self, t: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def bounds(self) -> tuple[float, float]:
        """Exact ``(min, max)`` of the signal over all times."""
        raise NotImplementedError  # pragma: no cover - abstract


@dataclass(frozen=True)
class ConstantProfile(ScalarProfile):
    """``s(t) = value``."""

    value: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", _finite("constant profile value", self.value))

    def _values(self, t: np.ndarray) -> np.ndarray:
        return np.full(t.shape, self.value)

    def bounds(self) -> tuple[float, float]:
        return (self.value, self.value)


@dataclass(frozen=True)
class StepProfile(ScalarProfile):
    """Piecewise constant: ``initial`` for ``t < times[0]``, ``levels[i]`` for ``times[i] <= t``.

    Examples
    --------
    >>> p = StepProfile(initial=0.0, times=(1.0, 2.0), levels=(1.0, -0.5))
    >>> p([0.0, 1.0, 1.5, 2.0]).tolist()
    [0.0, 1.0, 1.0, -0.5]
    """

    initial: float = 0.0
    times: tuple[float, ...] = ()
    levels: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "initial", _finite("steps initial", self.initial))
        times = _finite_vector("steps times", self.times)
        levels = _finite_vector("steps levels", self.levels)
        if len(times) != len(levels):
            raise ConfigError(f"steps: {len(times)} step times but {len(levels)} levels (need one level per time)")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ConfigError(f"steps: times must be strictly increasing, got {list(times)}")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "levels", levels)

    def _values(self, t: np.ndarray) -> np.ndarray:
        table = np.array((self.initial,) + self.levels)
        # side="right": a step at time T is already in effect at t == T.
        return table[np.searchsorted(np.array(self.times), t, side="right")]

    def bounds(self) -> tuple[float, float]:
        vals = (self.initial,) + self.levels
        return (min(vals), max(vals))


@dataclass(frozen=True)
class SineProfile(ScalarProfile):
    """``offset + amplitude * sin(2 pi t / period + phase)``."""

    offset: float = 0.0
    amplitude: float = 1.0
    period: float = 1.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        for name in ("offset", "amplitude", "period", "phase"):
            object.__setattr__(self, name, _finite(f"sine {name}", getattr(self, name)))
        if self.period <= 0.0:
            raise ConfigError(f"sine period: must be positive, got {self.period}")

    def _values(self, t: np.ndarray) -> np.ndarray:
        return self.offset + self.amplitude * np.sin((2.0 * np.pi / self.period) * t + self.phase)

    def bounds(self) -> tuple[float, float]:
        a = abs(self.amplitude)
        return (self.offset - a, self.offset + a)


@dataclass(frozen=True)
class RampProfile(ScalarProfile):
    """Piecewise linear through ``(times[i], values[i])``; constant outside the knots."""

    times: tuple[float, ...] = (0.0,)
    values: tuple[float, ...] = (0.0,)

    def __post_init__(self) -> None:
        times = _finite_vector("ramps times", self.times)
        values = _finite_vector("ramps values", self.values)
        if not times:
            raise ConfigError("ramps: need at least one knot (times and values)")
        if len(times) != len(values):
            raise ConfigError(f"ramps: {len(times)} knot times but {len(values)} values")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ConfigError(f"ramps: times must be strictly increasing, got {list(times)}")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "values", values)

    def _values(self, t: np.ndarray) -> np.ndarray:
        return np.interp(t, np.array(self.times), np.array(self.values))

    def bounds(self) -> tuple[float, float]:
        return (min(self.values), max(self.values))


@dataclass(frozen=True, eq=False)
class RandomRateLimitedProfile(ScalarProfile):
    """Random, rate-limited signal in ``[lo, hi]``, deterministic from ``seed`` (module docstring).

    ``initial`` is the value at ``t = 0`` (default: the middle of the range); for ``t < 0`` the
    signal is held at ``initial``.
    """

    lo: float = -1.0
    hi: float = 1.0
    rate_limit: float = 1.0
    knot_interval: float = 0.1
    seed: int = 0
    initial: float | None = None
    _knots: list = field(default_factory=list, init=False, repr=False, compare=False)
    _rng: list = field(default_factory=list, init=False, repr=False, compare=False)

    _CHUNK = 256

    def __post_init__(self) -> None:
        lo, hi = _finite("random lo", self.lo), _finite("random hi", self.hi)
        if not lo < hi:
            raise ConfigError(f"random: needs lo < hi, got [{lo}, {hi}]")
        rate = _finite("random rate_limit", self.rate_limit)
        if rate <= 0.0:
            raise ConfigError(f"random rate_limit: must be positive, got {rate}")
        dt = _finite("random knot_interval", self.knot_interval)
        if dt <= 0.0:
            raise ConfigError(f"random knot_interval: must be positive, got {dt}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ConfigError(f"random seed: must be a non-negative integer, got {self.seed!r}")
        init = 0.5 * (lo + hi) if self.initial is None else _finite("random initial", self.initial)
        if not lo <= init <= hi:
            raise ConfigError(f"random initial: {init} is outside [{lo}, {hi}]")
        for name, v in (("lo", lo), ("hi", hi), ("rate_limit", rate), ("knot_interval", dt), ("initial", init)):
            object.__setattr__(self, name, v)
        object.__setattr__(self, "seed", int(self.seed))
        self._knots.append(init)
        self._rng.append(np.random.default_rng(self.seed))

    def _extend(self, n_knots: int) -> None:
        # Knots are drawn strictly in order from one generator, so the result does not depend on
        # the evaluation pattern (one sample at a time in the node, whole arrays offline).
        knots = self._knots
        rng = self._rng[0]
        step = self.rate_limit * self.knot_interval
        while len(knots) < n_knots:
            targets = self.lo + (self.hi - self.lo) * rng.random(self._CHUNK)
            v = knots[-1]
            for target in targets:
                v = v + min(max(target - v, -step), step)
                knots.append(v)

    def _values(self, t: np.ndarray) -> np.ndarray:
        if t.size == 0:
            return np.zeros(0)
        if not np.all(np.isfinite(t)):
            raise ConfigError("random profile: times must be finite")
        pos = np.maximum(t, 0.0) / self.knot_interval
        idx = np.floor(pos).astype(np.int64)
        self._extend(int(idx.max()) + 2)
        knots = np.asarray(self._knots)
        frac = pos - idx
        return knots[idx] + frac * (knots[idx + 1] - knots[idx])

    def bounds(self) -> tuple[float, float]:
        return (self.lo, self.hi)


@dataclass(frozen=True, eq=False)
class SchedulingProfile:
    """One scalar profile per scheduling parameter; called on times it gives ``(n, n_rho)``.

    Raises
    ------
    ConfigError
        If a component's range leaves its parameter's range (no clamping), or the counts differ.
    """

    parameters: tuple[Parameter, ...]
    components: tuple[ScalarProfile, ...]

    def __post_init__(self) -> None:
        params = tuple(self.parameters)
        comps = tuple(self.components)
        if len(params) != len(comps):
            raise ConfigError(f"scheduling profile: {len(params)} parameters but {len(comps)} component profiles")
        for p, c in zip(params, comps):
            if not isinstance(c, ScalarProfile):
                raise ConfigError(f"scheduling profile of {p.name!r}: expected a ScalarProfile, got {type(c).__name__}")
            lo, hi = c.bounds()
            slack = _RANGE_TOL * (p.hi - p.lo)
            if lo < p.lo - slack or hi > p.hi + slack:
                raise ConfigError(
                    f"scheduling profile of {p.name!r} ranges over [{lo}, {hi}], outside the parameter range "
                    f"[{p.lo}, {p.hi}] (profiles are not clamped; change the profile)"
                )
        object.__setattr__(self, "parameters", params)
        object.__setattr__(self, "components", comps)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    def __call__(self, t) -> np.ndarray:
        tt = _times_array(t)
        if not self.components:
            return np.zeros((tt.size, 0))
        return np.column_stack([c(tt) for c in self.components])


@dataclass(frozen=True, eq=False)
class StackedProfile:
    """Scalar profiles side by side (e.g. one reference per measured output): ``(n, len(components))``."""

    components: tuple[ScalarProfile, ...]

    def __call__(self, t) -> np.ndarray:
        return np.column_stack([c(_times_array(t)) for c in self.components])


@dataclass(frozen=True)
class ProfileSpec:
    """Frozen configuration of a scalar profile (the nodes' ``<prefix>.*`` parameters).

    Only the fields of the chosen ``kind`` are used: ``constant``: value; ``steps``: initial
    (NaN: ``levels[0]``, or 0 without steps), times, levels; ``sine``: offset, amplitude, period, phase; ``ramps``: times, levels (knot
    values); ``random``: lo, hi (default: the parameter's range), rate_limit, knot_interval, seed,
    initial (NaN: middle of the range).
    """

    kind: str = "constant"
    value: float = 0.0
    initial: float = math.nan
    times: tuple[float, ...] = ()
    levels: tuple[float, ...] = ()
    offset: float = 0.0
    amplitude: float = 0.0
    period: float = 1.0
    phase: float = 0.0
    lo: float = math.nan
    hi: float = math.nan
    rate_limit: float = 1.0
    knot_interval: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in PROFILE_KINDS:
            raise ConfigError(f"profile kind: must be one of {PROFILE_KINDS}, got {self.kind!r}")
        object.__setattr__(self, "times", tuple(float(v) for v in self.times))
        object.__setattr__(self, "levels", tuple(float(v) for v in self.levels))

    def to_dict(self) -> dict:
        return asdict(self)


def profile_from_spec(spec: ProfileSpec, *, parameter: Parameter | None = None, index: int = 0) -> ScalarProfile:
    """The scalar profile described by ``spec``.

    Parameters
    ----------
    spec : ProfileSpec
        The configuration.
    parameter : Parameter, optional
        For ``random``: default ``lo``/``hi`` (the parameter's range) when the spec leaves them NaN.
    index : int
        Component index; a ``random`` profile of component ``j`` uses seed ``spec.seed + j`` so that
        several parameters get independent signals from one seed.
    """
    k = spec.kind
    if k == "constant":
        return ConstantProfile(spec.value)
    if k == "steps":
        initial = spec.initial
        if math.isnan(initial):
            initial = spec.levels[0] if spec.levels else 0.0
        return StepProfile(initial=initial, times=spec.times, levels=spec.levels)
    if k == "sine":
        return SineProfile(offset=spec.offset, amplitude=spec.amplitude, period=spec.period, phase=spec.phase)
    if k == "ramps":
        return RampProfile(times=spec.times, values=spec.levels)
    lo, hi = spec.lo, spec.hi
    if math.isnan(lo) or math.isnan(hi):
        if parameter is None:
            raise ConfigError("random profile: lo and hi are required when no parameter range is given")
        lo = parameter.lo if math.isnan(lo) else lo
        hi = parameter.hi if math.isnan(hi) else hi
    initial = None if math.isnan(spec.initial) else spec.initial
    return RandomRateLimitedProfile(lo=lo, hi=hi, rate_limit=spec.rate_limit, knot_interval=spec.knot_interval,
                                    seed=spec.seed + index, initial=initial)


def _check_overrides(overrides, names: Sequence[str], what: str) -> dict:
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise ConfigError(f"{what}: profiles for {unknown}, which are not among {list(names)}")
    return overrides


def scheduling_from_spec(parameters: Sequence[Parameter], spec: ProfileSpec,
                         overrides: Mapping[str, ProfileSpec] | None = None) -> SchedulingProfile:
    """One profile per parameter: ``overrides[name]`` where given, else ``spec`` (component ``j`` of
    ``random`` uses seed+j)."""
    params = tuple(parameters)
    own = _check_overrides(overrides, [p.name for p in params], "rho_profiles")
    comps = tuple(profile_from_spec(own.get(p.name, spec), parameter=p, index=j) for j, p in enumerate(params))
    return SchedulingProfile(params, comps)


def reference_from_spec(names: Sequence[str], spec: ProfileSpec,
                        overrides: Mapping[str, ProfileSpec] | None = None) -> ScalarProfile | StackedProfile:
    """The reference of the loop's channels ``names`` (core/loop_signals.py): a scalar profile for one
    channel, else one per channel side by side (``overrides[name]`` where given, else ``spec``)."""
    names = tuple(names)
    own = _check_overrides(overrides, names, "reference_profiles")
    if len(names) == 1:
        return profile_from_spec(own.get(names[0], spec))
    return StackedProfile(tuple(profile_from_spec(own.get(n, spec), index=j) for j, n in enumerate(names)))


def sample_time_ns(sample_time: float) -> int:
    """``sample_time`` in integer nanoseconds; it must be a positive whole number of nanoseconds.

    The sampled-data contract uses ``t_k = (k * Ts_ns) / 1e9`` everywhere (simulator and nodes), so
    a time computed from a ROS stamp equals, bit for bit, the time the simulator uses.
    """
    ts = _finite("sample_time", sample_time)
    if ts <= 0.0:
        raise ConfigError(f"sample_time: must be positive, got {ts}")
    ns = int(round(ts * 1e9))
    if ns < 1 or abs(ts * 1e9 - ns) > 1e-6 * max(1.0, ns) or ns / 1e9 != ts:
        raise ConfigError(f"sample_time: {ts!r} s is not a whole number of nanoseconds")
    return ns


def sample_times(sample_time: float, n_steps: int, *, start_step: int = 0) -> np.ndarray:
    """Sample times ``t_k = (k * Ts_ns) / 1e9`` for ``k = start_step .. start_step + n_steps - 1``."""
    ns = sample_time_ns(sample_time)
    k = np.arange(start_step, start_step + int(n_steps), dtype=np.int64)
    return (k * ns) / 1e9


def profile_spec_from_mapping(data, *, where: str = "profile") -> ProfileSpec:
    """A :class:`ProfileSpec` from a mapping (e.g. the ``rho:`` section of a parameter YAML file).

    Unknown keys are an error (a typo must not silently fall back to a default).
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of profile settings, got {type(data).__name__}")
    known = set(ProfileSpec.__dataclass_fields__)
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown settings {unknown} (known: {sorted(known)})")
    values = dict(data)
    for key in ("times", "levels"):
        if key in values:
            values[key] = _finite_vector(f"{where}.{key}", values[key])
    if "seed" in values and (isinstance(values["seed"], bool) or not isinstance(values["seed"], int)):
        raise ConfigError(f"{where}.seed: expected an integer, got {values['seed']!r}")
    for key in ("value", "initial", "offset", "amplitude", "period", "phase", "lo", "hi", "rate_limit",
                "knot_interval"):
        if key in values:
            v = values[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"{where}.{key}: expected a number, got {v!r}")
            values[key] = float(v)
    return ProfileSpec(**values)

