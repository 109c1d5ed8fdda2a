"""Step-response metrics of a closed loop, and differences between two runs of it.

Both the bag comparison (``lpv-compare-bags``) and the offline evaluation of controllers use these
functions, so a recorded run and its offline simulation are scored by exactly the same code.

Conventions (those of MATLAB's ``stepinfo`` for data, stated here so that numbers can be checked):

* The reference ``r`` is a single step from ``r0`` to ``r0 + amplitude`` at ``step_time``. Both are
  detected from ``r`` (the first sample that differs from ``r[0]``), or given as keyword arguments
  when the record starts after the step.
* ``y_initial`` is ``y`` linearly interpolated at ``step_time``; ``y_final`` is the last sample of
  ``y`` (the record must be long enough for the loop to settle). All percentages are relative to
  the response span ``y_final - y_initial``.
* Rise time: time between the first crossings of 10 % and 90 % of the span (crossing instants
  linearly interpolated between samples).
* Overshoot: ``100 * max(0, peak - y_final) / |span|``, where ``peak`` is the furthest excursion in
  the direction of the step after ``step_time``.
* Settling time: measured from ``step_time`` to the instant after which ``|y - y_final|`` stays
  within ``settling_band * |span|`` (2 % by default); the exit instant is interpolated.
* Steady-state error: ``r_final - y_final`` (signed).
* IAE: ``integral |r - y| dt`` over the whole record, trapezoidal rule on the samples, split at
  ``step_time`` so that the jump of ``r`` is not smeared over a sample period.
* Peak control: ``max |u|`` over the whole record.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .errors import MetricsError

__all__ = [
    "MetricsError",
    "StepMetrics",
    "RunDifference",
    "detect_step",
    "step_metrics",
    "align_on_stamps",
    "run_difference",
]

MIN_SAMPLES = 3


@dataclass(frozen=True)
class StepMetrics:
    """Step-response metrics of one run (times in seconds, percentages in %).

    Attributes
    ----------
    step_time, step_amplitude : float
        Time and size of the reference step.
    y_initial, y_final : float
        Output at the step and at the end of the record.
    rise_time : float
        10-90 % rise time.
    overshoot_percent : float
        Overshoot beyond ``y_final``, relative to the response span.
    settling_time : float
        Time from the step until ``y`` stays within the settling band around ``y_final``.
    steady_state_error : float
        ``r_final - y_final``.
    iae : float
        Integral of ``|r - y|`` over the record.
    peak_control : float
        ``max |u|`` over the record.
    n_samples : int
        Number of samples used.
    """

    step_time: float
    step_amplitude: float
    y_initial: float
    y_final: float
    rise_time: float
    overshoot_percent: float
    settling_time: float
    steady_state_error: float
    iae: float
    peak_control: float
    n_samples: int

    def to_dict(self) -> dict:
        """The metrics as a plain JSON-serialisable dict (field name -> number)."""
        return asdict(self)


@dataclass(frozen=True)
class RunDifference:
    """Differences between two runs on their common stamps (b minus a).

    Attributes
    ----------
    n_common : int
        Number of stamps present in both runs.
    rms_y, max_y : float
        RMS and maximum absolute difference of the outputs.
    rms_u, max_u : float
        RMS and maximum absolute difference of the controls.
    """

    n_common: int
    rms_y: float
    max_y: float
    rms_u: float
    max_u: float

    def to_dict(self) -> dict:
        """The differences as a plain JSON-serialisable dict."""
        return asdict(self)


def _vector(name: str, value, *, n: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise MetricsError(f"{name}: not a numeric array ({err})") from None
    if arr.ndim == 2 and 1 in arr.shape:
        # A single signal stored as a column or row (e.g. LoopTrace y of shape (N, 1)).
        arr = arr.reshape(-1)
    if arr.ndim != 1:
        raise MetricsError(f"{name}: expected a 1-D array (one signal), got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise MetricsError(f"{name}: expected {n} samples (the length of t), got {arr.shape[0]}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise MetricsError(f"{name}: non-finite value at sample {int(bad[0])} ({arr[bad[0]]!r})")
    return arr


def _time_vector(t) -> np.ndarray:
    t = _vector("t", t)
    if t.shape[0] < MIN_SAMPLES:
        raise MetricsError(f"t: at least {MIN_SAMPLES} samples are needed, got {t.shape[0]}")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        k = int(np.flatnonzero(steps <= 0.0)[0])
        raise MetricsError(f"t: must be strictly increasing (t[{k + 1}] = {t[k + 1]!r} <= t[{k}] = {t[k]!r})")
    return t


def detect_step(t, r, *, rtol: float = 1e-9) -> tuple[float, float]:
    """Time and amplitude of the single step in a reference signal.

    Parameters
    ----------
    t, r : array_like
        Sample times (strictly increasing) and reference samples.
    rtol : float
        Samples within ``rtol * max(1, |r|max)`` of ``r[0]`` count as "before the step".

    Returns
    -------
    tuple of float
        ``(step_time, amplitude)``: the time of the first sample that differs from ``r[0]`` and
        ``r[-1] - r[0]``.

    Raises
    ------
    MetricsError
        If ``r`` is constant, or is not a single step (it changes again after the first change).
    """
    t = _time_vector(t)
    r = _vector("r", r, n=t.shape[0])
    tol = rtol * max(1.0, float(np.max(np.abs(r))))
    moved = np.flatnonzero(np.abs(r - r[0]) > tol)
    if moved.size == 0:
        raise MetricsError("r: the reference is constant, there is no step to score "
                           "(give step_time and step_amplitude if the record starts after the step)")
    k = int(moved[0])
    after = r[k:]
    if np.any(np.abs(after - after[-1]) > tol):
        j = k + int(np.flatnonzero(np.abs(after - after[-1]) > tol)[0])
        raise MetricsError(f"r: not a single step (it changes at t = {t[k]!r} and again at t = {t[j]!r})")
    return float(t[k]), float(r[-1] - r[0])


def _trapezoid(t: np.ndarray, f: np.ndarray) -> float:
    return float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(t)))


def _first_crossing(t: np.ndarray, s: np.ndarray, level: float) -> float:
    """First instant where the normalised response ``s`` reaches ``level`` (interpolated)."""
    k = int(np.flatnonzero(s >= level)[0])  # exists: s[-1] == 1 >= level
    if k == 0:
        return float(t[0])
    s0, s1 = s[k - 1], s[k]
    return float(t[k - 1] + (level - s0) / (s1 - s0) * (t[k] - t[k - 1]))


def step_metrics(t, y, r, u, *, step_time: float | None = None, step_amplitude: float | None = None,
                 settling_band: float = 0.02, rise_limits: tuple[float, float] = (0.1, 0.9)) -> StepMetrics:
    """Step-response metrics of one run (conventions in the module docstring).

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times in seconds, strictly increasing, N >= 3.
    y, r, u : array_like, shape (N,)
        Output, reference and control at the sample times (an (N, 1) column is accepted).
    step_time, step_amplitude : float, optional
        The reference step; both detected from ``r`` when omitted. Give both when the record does
        not contain the instant of the step (``r`` constant).
    settling_band : float
        Half-width of the settling band as a fraction of the response span (0.02 = 2 %).
    rise_limits : tuple of float
        Lower and upper fraction of the span for the rise time.

    Returns
    -------
    StepMetrics

    Raises
    ------
    MetricsError
        On too few samples, mismatched lengths, non-finite values, a reference that is not a single
        step, a step outside the record, or an output that does not move (zero span).
    """
    t = _time_vector(t)
    n = t.shape[0]
    y = _vector("y", y, n=n)
    r = _vector("r", r, n=n)
    u = _vector("u", u, n=n)
    lo, hi = (float(v) for v in rise_limits)
    if not 0.0 <= lo < hi <= 1.0:
        raise MetricsError(f"rise_limits: need 0 <= low < high <= 1, got {rise_limits!r}")
    if not (math.isfinite(settling_band) and 0.0 < settling_band < 1.0):
        raise MetricsError(f"settling_band: must be in (0, 1), got {settling_band!r}")
    if (step_time is None) != (step_amplitude is None):
        raise MetricsError("step_time and step_amplitude: give both or neither")
    if step_time is None:
        t0, amplitude = detect_step(t, r)
    else:
        t0, amplitude = float(step_time), float(step_amplitude)
        if not (math.isfinite(t0) and math.isfinite(amplitude)) or amplitude == 0.0:
            raise MetricsError(f"step_time/step_amplitude: need finite values and a non-zero amplitude, "
                               f"got {step_time!r}, {step_amplitude!r}")
    if not t[0] <= t0 < t[-1]:
        raise MetricsError(f"step_time: {t0!r} is outside the record [{t[0]!r}, {t[-1]!r})")

    y_initial = float(np.interp(t0, t, y))
    y_final = float(y[-1])
    span = y_final - y_initial
    if span == 0.0 or abs(span) <= 1e-12 * max(1.0, abs(y_final)):
        raise MetricsError(f"y: the output does not move after the step (y_initial = {y_initial!r}, "
                           f"y_final = {y_final!r}); rise and settling times are undefined")

    # Work on the samples from the step on, with the exact step instant prepended so that the
    # crossings are interpolated inside the record and never before the step.
    after = t > t0
    ta = np.concatenate(([t0], t[after]))
    ya = np.concatenate(([y_initial], y[after]))
    s = (ya - y_initial) / span  # normalised response: 0 at the step, 1 at the end

    rise_time = _first_crossing(ta, s, hi) - _first_crossing(ta, s, lo)
    overshoot = 100.0 * max(0.0, float(np.max(s)) - 1.0)

    outside = np.flatnonzero(np.abs(s - 1.0) > settling_band)
    if outside.size == 0:
        settling_time = 0.0
    else:
        k = int(outside[-1])  # last sample outside the band; k + 1 exists because s[-1] == 1
        d0, d1 = abs(s[k] - 1.0), abs(s[k + 1] - 1.0)
        frac = (d0 - settling_band) / (d0 - d1)
        settling_time = float(ta[k] + frac * (ta[k + 1] - ta[k]) - t0)

    r_final = float(r[-1])
    # The reference jumps at t0; integrating |r - y| across that jump with one trapezoid would
    # smear it over a sample period (an O(dt) error), so integrate before and after separately,
    # each piece closed at t0 with the one-sided limit of r there.
    before = t < t0
    tb = np.concatenate((t[before], [t0]))
    eb = np.abs(np.concatenate((r[before], [r_final - amplitude])) - np.concatenate((y[before], [y_initial])))
    ea = np.abs(np.concatenate(([r_final], r[after])) - ya)
    iae = _trapezoid(tb, eb) + _trapezoid(ta, ea)
    return StepMetrics(
        step_time=t0,
        step_amplitude=amplitude,
        y_initial=y_initial,
        y_final=y_final,
        rise_time=float(rise_time),
        overshoot_percent=overshoot,
        settling_time=settling_time,
        steady_state_error=r_final - y_final,
        iae=iae,
        peak_control=float(np.max(np.abs(u))),
        n_samples=n,
    )


def align_on_stamps(t_a, t_b, *, tolerance: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the samples of two runs that share a stamp.

    Parameters
    ----------
    t_a, t_b : array_like
        Strictly increasing sample times (seconds) of the two runs.
    tolerance : float
        Two stamps are the same when they differ by at most this (seconds); it must be smaller
        than half the sample period so that a stamp matches at most one other.

    Returns
    -------
    tuple of ndarray
        ``(ia, ib)``, integer index arrays of equal length with ``|t_a[ia] - t_b[ib]| <= tolerance``.

    Raises
    ------
    MetricsError
        If a time vector is malformed or the runs share no stamp.
    """
    ta = _vector("t_a", t_a)
    tb = _vector("t_b", t_b)
    for name, tv in (("t_a", ta), ("t_b", tb)):
        if tv.shape[0] == 0:
            raise MetricsError(f"{name}: empty")
        if np.any(np.diff(tv) <= 0.0):
            raise MetricsError(f"{name}: must be strictly increasing")
    if not (math.isfinite(tolerance) and tolerance >= 0.0):
        raise MetricsError(f"tolerance: must be finite and >= 0, got {tolerance!r}")
    # Nearest neighbour of each a-stamp in b, then keep the pairs within the tolerance.
    pos = np.clip(np.searchsorted(tb, ta), 1, max(1, tb.shape[0] - 1))
    if tb.shape[0] == 1:
        nearest = np.zeros(ta.shape[0], dtype=np.intp)
    else:
        left, right = pos - 1, pos
        nearest = np.where(np.abs(ta - tb[left]) <= np.abs(tb[right] - ta), left, right)
    keep = np.abs(tb[nearest] - ta) <= tolerance
    ia = np.flatnonzero(keep)
    ib = nearest[keep]
    if ia.size == 0:
        raise MetricsError(f"the runs share no stamp (t_a in [{ta[0]!r}, {ta[-1]!r}], "
                           f"t_b in [{tb[0]!r}, {tb[-1]!r}], tolerance {tolerance!r} s)")
    if np.any(np.diff(ib) <= 0):
        raise MetricsError(f"tolerance {tolerance!r} s is too large: one stamp matches several")
    return ia, ib


def run_difference(t_a, y_a, u_a, t_b, y_b, u_b, *, tolerance: float = 1e-6) -> RunDifference:
    """RMS and maximum of the output and control differences of two runs on their common stamps.

    Parameters
    ----------
    t_a, y_a, u_a : array_like, shape (Na,)
        Times, outputs and controls of run a.
    t_b, y_b, u_b : array_like, shape (Nb,)
        The same for run b.
    tolerance : float
        Stamp matching tolerance in seconds (see :func:`align_on_stamps`).

    Returns
    -------
    RunDifference

    Raises
    ------
    MetricsError
        On malformed or non-finite data, or when the runs share no stamp.
    """
    ta = _vector("t_a", t_a)
    tb = _vector("t_b", t_b)
    ya, ua = _vector("y_a", y_a, n=ta.shape[0]), _vector("u_a", u_a, n=ta.shape[0])
    yb, ub = _vector("y_b", y_b, n=tb.shape[0]), _vector("u_b", u_b, n=tb.shape[0])
    ia, ib = align_on_stamps(ta, tb, tolerance=tolerance)
    dy = yb[ib] - ya[ia]
    du = ub[ib] - ua[ia]
    return RunDifference(
        n_common=int(ia.size),
        rms_y=float(np.sqrt(np.mean(dy * dy))),
        max_y=float(np.max(np.abs(dy))),
        rms_u=float(np.sqrt(np.mean(du * du))),
        max_u=float(np.max(np.abs(du))),
    )
