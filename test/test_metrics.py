"""Step metrics against analytic responses, and run differences against direct numpy formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lpv_reduction_ros.core.errors import LPVError, MetricsError
from lpv_reduction_ros.core.metrics import (StepMetrics, align_on_stamps, detect_step, run_difference,
                                            step_metrics)


def first_order(t, *, t0, tau, r0=0.0, amplitude=1.0):
    """Exact step response of 1/(tau s + 1) to a step of ``amplitude`` at ``t0`` from ``r0``."""
    shifted = np.clip(t - t0, 0.0, None)
    return r0 + amplitude * (1.0 - np.exp(-shifted / tau))


def second_order(t, *, t0, zeta, wn):
    """Exact unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2) (underdamped)."""
    s = np.clip(t - t0, 0.0, None)
    wd = wn * math.sqrt(1.0 - zeta ** 2)
    phi = math.acos(zeta)
    return 1.0 - np.exp(-zeta * wn * s) / math.sqrt(1.0 - zeta ** 2) * np.sin(wd * s + phi)


def step(t, *, t0, r0=0.0, amplitude=1.0):
    return np.where(t >= t0, r0 + amplitude, r0)


def grid(t0, dt, t_end):
    """Sample times from t0 - 0.5 to t_end containing t0 exactly (so the step falls on a sample)."""
    return t0 + dt * np.arange(-int(round(0.5 / dt)), int(math.ceil((t_end - t0) / dt)) + 1)


@pytest.mark.parametrize("tau,t0", [(0.5, 0.0), (2.0, 1.3)])
def test_first_order_rise_settling_iae(tau, t0):
    t = grid(t0, 1e-3 * tau, t0 + 25.0 * tau)
    r = step(t, t0=t0)
    y = first_order(t, t0=t0, tau=tau)
    u = 3.0 * (r - y) - 0.25
    m = step_metrics(t, y, r, u)
    assert m.step_time == t0
    assert m.step_amplitude == 1.0
    assert m.y_initial == 0.0
    assert m.rise_time == pytest.approx(math.log(9.0) * tau, rel=1e-6)
    assert m.settling_time == pytest.approx(-math.log(0.02) * tau, rel=1e-6)
    assert m.overshoot_percent == 0.0
    assert m.steady_state_error == pytest.approx(math.exp(-25.0), rel=1e-9)
    # IAE of a first-order lag: tau * amplitude (the tail beyond 25 tau is exp(-25) tau).
    assert m.iae == pytest.approx(tau, rel=1e-6)
    assert m.peak_control == pytest.approx(float(np.max(np.abs(u))), abs=0)
    assert m.n_samples == t.size


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_second_order_overshoot(zeta):
    wn = 2.0
    t = np.arange(0.0, 40.0, 1e-4)
    r = step(t, t0=0.0)
    y = second_order(t, t0=0.0, zeta=zeta, wn=wn)
    m = step_metrics(t, y, r, np.zeros_like(t), step_time=0.0, step_amplitude=1.0)
    expected = 100.0 * math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta ** 2))
    assert m.overshoot_percent == pytest.approx(expected, rel=1e-6)
    assert m.peak_control == 0.0


def test_negative_step_with_offset_is_scored_like_positive_one():
    """A step down from 2 to -1 at t0 = 0.7: same times and overshoot as a unit step up."""
    tau, t0 = 0.3, 0.7
    t = grid(t0, 1e-4, t0 + 25.0 * tau)
    r = step(t, t0=t0, r0=2.0, amplitude=-3.0)
    y = first_order(t, t0=t0, tau=tau, r0=2.0, amplitude=-3.0)
    m = step_metrics(t, y, r, -y)
    assert m.step_time == t0
    assert m.step_amplitude == -3.0
    assert m.y_initial == 2.0
    assert m.rise_time == pytest.approx(math.log(9.0) * tau, rel=1e-6)
    assert m.settling_time == pytest.approx(math.log(50.0) * tau, rel=1e-6)
    assert m.overshoot_percent == 0.0
    assert m.iae == pytest.approx(3.0 * tau, rel=1e-6)
    assert m.peak_control == pytest.approx(2.0, abs=1e-12)


def test_coarse_grid_matches_hand_computed_interpolation():
    """Five samples: every metric follows from the documented linear interpolation by hand."""
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    r = np.array([0.0, 1.0, 1.0, 1.0, 1.0])
    y = np.array([0.0, 0.0, 0.5, 1.2, 1.0])
    u = np.array([0.0, 2.0, -3.0, 1.0, 0.5])
    m = step_metrics(t, y, r, u)
    assert m.step_time == 1.0 and m.step_amplitude == 1.0
    # 10 % at 1 + 0.1/0.5 = 1.2 s; 90 % at 2 + (0.9-0.5)/0.7 s.
    assert m.rise_time == pytest.approx(2.0 + 0.4 / 0.7 - 1.2, abs=1e-12)
    assert m.overshoot_percent == pytest.approx(20.0, abs=1e-12)
    # Last sample outside the 2 % band: t = 3 (|1.2-1| = 0.2); band entered at 3 + 0.18/0.2.
    assert m.settling_time == pytest.approx(3.0 + 0.18 / 0.2 - 1.0, abs=1e-12)
    assert m.steady_state_error == 0.0
    # IAE split at the step: nothing before t = 1, then trapezoids of |e| = 1, 0.5, 0.2, 0.
    assert m.iae == pytest.approx(0.5 * (1 + 0.5) + 0.5 * (0.5 + 0.2) + 0.5 * (0.2 + 0), abs=1e-12)
    assert m.peak_control == 3.0


def test_to_dict_round_trip_and_frozen():
    t = np.linspace(0.0, 5.0, 501)
    m = step_metrics(t, first_order(t, t0=1.0, tau=0.5), step(t, t0=1.0), np.ones_like(t))
    d = m.to_dict()
    assert set(d) == {"step_time", "step_amplitude", "y_initial", "y_final", "rise_time", "overshoot_percent",
                      "settling_time", "steady_state_error", "iae", "peak_control", "n_samples"}
    assert StepMetrics(**d) == m
    with pytest.raises(AttributeError):
        m.rise_time = 0.0  # type: ignore[misc]


def test_detect_step():
    t = np.linspace(0.0, 1.0, 11)
    assert detect_step(t, step(t, t0=0.3, r0=1.0, amplitude=0.5)) == (pytest.approx(0.3), 0.5)
    with pytest.raises(MetricsError, match="constant"):
        detect_step(t, np.ones_like(t))
    r = step(t, t0=0.3) + step(t, t0=0.7)
    with pytest.raises(MetricsError, match="not a single step"):
        detect_step(t, r)


def test_record_starting_after_the_step_needs_explicit_step():
    t = np.linspace(0.0, 5.0, 501)
    y = first_order(t, t0=0.0, tau=0.4)
    r = np.ones_like(t)
    with pytest.raises(MetricsError, match="constant"):
        step_metrics(t, y, r, y)
    m = step_metrics(t, y, r, y, step_time=0.0, step_amplitude=1.0)
    assert m.rise_time == pytest.approx(math.log(9.0) * 0.4, rel=1e-4)
    with pytest.raises(MetricsError, match="both or neither"):
        step_metrics(t, y, r, y, step_time=0.0)


@pytest.mark.parametrize("mutate,match", [
    (lambda t, y, r, u: (t[:2], y[:2], r[:2], u[:2]), "at least 3"),
    (lambda t, y, r, u: (t, y[:-1], r, u), "y: expected"),
    (lambda t, y, r, u: (t, np.where(np.arange(t.size) == 7, np.nan, y), r, u), "y: non-finite value at sample 7"),
    (lambda t, y, r, u: (t, y, r, np.where(np.arange(t.size) == 3, np.inf, u)), "u: non-finite"),
    (lambda t, y, r, u: (t[::-1], y, r, u), "strictly increasing"),
    (lambda t, y, r, u: (t, np.zeros_like(y), r, u), "does not move"),
    (lambda t, y, r, u: (t, np.stack([y, y], axis=1), r, u), "1-D"),
    (lambda t, y, r, u: (t, ["a"] * t.size, r, u), "numeric"),
])
def test_bad_input_is_rejected_with_a_named_error(mutate, match):
    t = np.linspace(0.0, 3.0, 31)
    y = first_order(t, t0=0.5, tau=0.3)
    r = step(t, t0=0.5)
    with pytest.raises(MetricsError, match=match) as info:
        step_metrics(*mutate(t, y, r, y.copy()))
    assert isinstance(info.value, LPVError) and isinstance(info.value, ValueError)


def test_column_vectors_are_accepted():
    t = np.linspace(0.0, 3.0, 301)
    y = first_order(t, t0=0.5, tau=0.3)
    r = step(t, t0=0.5)
    assert step_metrics(t, y[:, None], r[:, None], y[:, None]) == step_metrics(t, y, r, y)


def test_run_difference_matches_numpy_on_common_stamps():
    ta = np.arange(0, 100) * 0.01
    tb = np.arange(30, 150) * 0.01 + 1e-9  # shifted window, stamps equal up to rounding
    ya, ua = np.sin(ta), np.cos(ta)
    yb, ub = np.sin(tb) + 0.1 * tb, np.cos(tb) - 0.05
    d = run_difference(ta, ya, ua, tb, yb, ub)
    common_a, common_b = slice(30, 100), slice(0, 70)
    dy = yb[common_b] - ya[common_a]
    du = ub[common_b] - ua[common_a]
    assert d.n_common == 70
    assert d.rms_y == pytest.approx(np.sqrt(np.mean(dy ** 2)), rel=1e-12)
    assert d.max_y == pytest.approx(np.max(np.abs(dy)), rel=1e-12)
    assert d.rms_u == pytest.approx(np.sqrt(np.mean(du ** 2)), rel=1e-12)
    assert d.max_u == pytest.approx(np.max(np.abs(du)), rel=1e-12)
    assert d.rms_u == pytest.approx(0.05, rel=1e-6)
    assert set(d.to_dict()) == {"n_common", "rms_y", "max_y", "rms_u", "max_u"}


def test_run_difference_of_a_run_with_itself_is_zero():
    t = np.linspace(0.0, 1.0, 50)
    d = run_difference(t, np.exp(t), t, t, np.exp(t), t)
    assert (d.rms_y, d.max_y, d.rms_u, d.max_u, d.n_common) == (0.0, 0.0, 0.0, 0.0, 50)


def test_alignment_errors():
    with pytest.raises(MetricsError, match="share no stamp"):
        align_on_stamps([0.0, 0.1], [0.5, 0.6])
    with pytest.raises(MetricsError, match="too large"):
        align_on_stamps([0.0, 0.1, 0.2], [0.1], tolerance=1.0)
    ia, ib = align_on_stamps([0.0, 0.1, 0.2, 0.3], [0.1, 0.3, 0.5])
    assert ia.tolist() == [1, 3] and ib.tolist() == [0, 1]
    ia, ib = align_on_stamps([0.0, 0.1], [0.1])
    assert ia.tolist() == [1] and ib.tolist() == [0]
    with pytest.raises(MetricsError, match="t_b: non-finite"):
        run_difference([0.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.0, np.nan], [0.0, 0.0], [0.0, 0.0])
