"""Offline sampled-data simulator and scheduling profiles (core, no ROS)."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.integrate

from lpv_reduction_ros.core.benchmark import mass_spring_damper
from lpv_reduction_ros.core.errors import ConfigError, ModelValidationError
from lpv_reduction_ros.core.lft import LFTSystem, Parameter
from lpv_reduction_ros.core.scheduling import (ConstantProfile, ProfileSpec, RampProfile, RandomRateLimitedProfile,
                                               SchedulingProfile, SineProfile, StepProfile, profile_from_spec,
                                               profile_spec_from_mapping, sample_time_ns, sample_times,
                                               scheduling_from_spec)
from lpv_reduction_ros.core.simulation import simulate_open_loop, simulate_sampled_loop
from lpv_reduction_ros.core.steppers import ControllerStepper, PlantStepper

from nodes_helpers import pid_controller, test_controllers

TS = 0.01


@pytest.fixture(scope="module")
def plant():
    return mass_spring_damper(n_masses=4, n_rho=2)


@pytest.fixture(scope="module")
def plant10():
    return mass_spring_damper()


@pytest.fixture(scope="module")
def controllers(plant10):
    return test_controllers(plant10)


# ---------------------------------------------------------------------- profiles
def test_step_profile_takes_effect_at_its_time():
    p = StepProfile(initial=0.5, times=(0.1, 0.3), levels=(1.0, -1.0))
    t = sample_times(TS, 40)
    v = p(t)
    assert v[t < 0.1 - 1e-12].tolist() == [0.5] * 10
    assert v[10] == 1.0 and v[29] == 1.0 and v[30] == -1.0
    assert p.bounds() == (-1.0, 1.0)


def test_sine_ramp_constant_values_and_bounds():
    s = SineProfile(offset=0.1, amplitude=-0.5, period=2.0, phase=0.3)
    t = np.linspace(0, 5, 101)
    np.testing.assert_allclose(s(t), 0.1 - 0.5 * np.sin(math.pi * t + 0.3), rtol=0, atol=1e-15)
    assert s.bounds() == (-0.4, 0.6)
    r = RampProfile(times=(1.0, 2.0, 3.0), values=(0.0, 1.0, -1.0))
    assert r([0.0, 1.5, 2.5, 9.0]).tolist() == [0.0, 0.5, 0.0, -1.0]
    assert ConstantProfile(0.25)([1.0, 2.0]).tolist() == [0.25, 0.25]


def test_random_profile_is_deterministic_rate_limited_and_in_range():
    kw = dict(lo=-0.6, hi=0.9, rate_limit=2.0, knot_interval=0.05, seed=7)
    t = np.arange(0, 3000) * 1e-3
    a = RandomRateLimitedProfile(**kw)(t)
    # Evaluated one sample at a time (as the scheduling node does) gives the same values.
    b_prof = RandomRateLimitedProfile(**kw)
    b = np.array([b_prof(np.array([tt]))[0] for tt in t[::-1]])[::-1]
    np.testing.assert_array_equal(a, b)
    assert a.min() >= -0.6 and a.max() <= 0.9
    assert np.max(np.abs(np.diff(a))) <= 2.0 * 1e-3 * (1 + 1e-9)
    assert np.ptp(a) > 0.3  # it actually moves
    c = RandomRateLimitedProfile(**{**kw, "seed": 8})(t)
    assert not np.array_equal(a, c)


def test_profile_out_of_range_is_an_error_not_clamped():
    p = Parameter("rho_1", -1.0, 1.0)
    with pytest.raises(ConfigError, match="outside the parameter range"):
        SchedulingProfile((p,), (SineProfile(amplitude=1.2),))
    with pytest.raises(ConfigError, match="outside the parameter range"):
        scheduling_from_spec([p], ProfileSpec(kind="random", lo=-2.0, hi=0.0))
    ok = scheduling_from_spec([p, Parameter("rho_2", 0.0, 4.0)], ProfileSpec(kind="random", rate_limit=0.5))
    v = ok(np.linspace(0, 10, 50))
    assert v.shape == (50, 2)
    assert not np.array_equal(v[:, 0] - 0.0, v[:, 1] - 2.0)  # independent components (seed + j)


@pytest.mark.parametrize("bad, match", [
    ({"kind": "sawtooth"}, "profile kind"),
    ({"kind": "steps", "times": [1.0, 0.5], "levels": [1.0, 2.0]}, "strictly increasing"),
    ({"kind": "steps", "times": [1.0], "levels": [1.0, 2.0]}, "one level per time"),
    ({"kind": "sine", "period": 0.0}, "period"),
    ({"kind": "constant", "valu": 1.0}, "unknown settings"),
    ({"kind": "constant", "value": "one"}, "expected a number"),
])
def test_bad_profile_settings(bad, match):
    with pytest.raises(ConfigError, match=match):
        profile_from_spec(profile_spec_from_mapping(bad), parameter=Parameter("p"))


def test_sample_time_must_be_whole_nanoseconds():
    assert sample_time_ns(0.001) == 1_000_000
    assert sample_times(0.1, 4, start_step=3).tolist() == [0.3, 0.4, 0.5, 0.6]
    with pytest.raises(ConfigError, match="nanoseconds"):
        sample_time_ns(1e-10)
    with pytest.raises(ConfigError, match="positive"):
        sample_time_ns(-0.01)


# ---------------------------------------------------------------------- plant and controller steps
def test_open_loop_equals_ode_solution_with_piecewise_constant_rho(plant):
    """The exact discretisation equals an accurate ODE solution of the frozen-per-sample plant."""
    rho = SchedulingProfile(plant.parameters, (StepProfile(0.0, (0.05,), (0.7,)), SineProfile(0.0, 0.9, 0.3)))
    u = SineProfile(0.2, 1.0, 0.17)
    n = 40
    tr = simulate_open_loop(plant, sample_time=TS, n_steps=n, scheduling=rho, input_profile=u,
                            x0=np.linspace(-1, 1, plant.nx))
    x = np.linspace(-1, 1, plant.nx)
    for k in range(n):
        A, B, C, _ = plant.frozen_matrices(tr.rho[k])
        np.testing.assert_allclose(tr.y[k], C @ x, rtol=0, atol=1e-9)
        sol = scipy.integrate.solve_ivp(lambda _t, z: A @ z + B @ tr.u[k], (0.0, TS), x, rtol=1e-12, atol=1e-13,
                                        method="DOP853")
        x = sol.y[:, -1]
        np.testing.assert_allclose(tr.x[k + 1] if k + 1 < n else tr.x_final, x, rtol=0, atol=1e-9)


def test_controller_step_equals_python_control_zoh():
    p = Parameter("rho_1", -1.0, 1.0)
    K = pid_controller(p, kp=1.0, ki=0.5, kd=2.0, tau=0.05, kp_rho=0.3)
    st = ControllerStepper(K, sample_time=TS)
    Ad, Bd, C, D = st.matrices(np.array([0.4]))
    Kd = control.c2d(K.freeze([0.4]), TS, method="zoh")
    for mine, ref in ((Ad, Kd.A), (Bd, Kd.B), (C, Kd.C), (D, Kd.D)):
        np.testing.assert_allclose(mine, np.asarray(ref), rtol=1e-12, atol=1e-14)


def test_closed_loop_at_constant_rho_equals_lifted_discrete_loop(plant10, controllers):
    """At constant rho the sampled loop is LTI: compare with the loop built from python-control's
    zero-order-hold discretisations of plant and controller."""
    K = controllers["full"]
    rho0 = 0.35
    n = 300
    tr = simulate_sampled_loop(plant10, K, sample_time=TS, n_steps=n,
                               scheduling=SchedulingProfile(plant10.parameters, (ConstantProfile(rho0),)),
                               reference=StepProfile(0.0, (0.05,), (1.0,)))
    Gd = control.c2d(plant10.freeze([rho0]), TS, method="zoh")
    Kd = control.c2d(K.freeze([rho0]), TS, method="zoh")
    A, B, C = (np.asarray(m) for m in (Gd.A, Gd.B, Gd.C))
    Ak, Bk, Ck, Dk = (np.asarray(m) for m in (Kd.A, Kd.B, Kd.C, Kd.D))
    x, xk = np.zeros(plant10.nx), np.zeros(K.nx)
    for k in range(n):
        r = 1.0 if k >= 5 else 0.0
        y = C @ x
        e = r - y
        u = Ck @ xk + Dk @ e
        np.testing.assert_allclose(tr.y[k], y, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(tr.u[k], u, rtol=1e-9, atol=1e-12)
        x, xk = A @ x + B @ u, Ak @ xk + Bk @ e
    assert tr.n_saturated == 0
    assert np.max(np.abs(tr.y)) > 0.3  # the loop responds to the step


def test_loop_tracks_step_under_varying_rho(plant10, controllers):
    # rho steps (a few discretisations, cached) keep this test fast; the random profile is
    # exercised by the node tests and the profile tests.
    rho = SchedulingProfile(plant10.parameters, (StepProfile(0.0, (5.0, 10.0, 15.0), (0.8, -0.7, 0.3)),))
    for name, K in controllers.items():
        tr = simulate_sampled_loop(plant10, K, sample_time=0.02, n_steps=1500, scheduling=rho,
                                   reference=StepProfile(0.0, (0.0,), (1.0,)))
        assert abs(tr.y[-1, 0] - 1.0) < 0.02, name
        np.testing.assert_allclose(tr.e, tr.r - tr.y, rtol=0, atol=0)


def test_restart_continuation_and_segments_compose(plant10, controllers):
    K = controllers["modal"]
    rho = scheduling_from_spec(plant10.parameters, ProfileSpec(kind="steps", initial=0.2, times=(0.5, 1.5),
                                                               levels=(0.6, -0.4)))
    ref = StepProfile(0.0, (0.1,), (1.0,))
    whole = simulate_sampled_loop(plant10, K, sample_time=TS, n_steps=200, scheduling=rho, reference=ref)
    a = simulate_sampled_loop(plant10, K, sample_time=TS, n_steps=120, scheduling=rho, reference=ref)
    b = simulate_sampled_loop(plant10, K, sample_time=TS, n_steps=80, scheduling=rho, reference=ref,
                              x0=a.x_final, xk0=a.xk_final, start_step=120)
    np.testing.assert_array_equal(np.vstack([a.u, b.u]), whole.u)
    np.testing.assert_array_equal(b.t, whole.t[120:])
    d = whole.to_dict()
    assert len(d["y"]) == 200 and d["names"] == ["rho_1"]


def test_saturation_is_explicit_and_counted(plant10, controllers):
    K = controllers["full"]
    rho = SchedulingProfile(plant10.parameters, (ConstantProfile(0.0),))
    ref = StepProfile(0.0, (0.0,), (1.0,))
    free = simulate_sampled_loop(plant10, K, sample_time=TS, n_steps=100, scheduling=rho, reference=ref)
    sat = simulate_sampled_loop(plant10, K, sample_time=TS, n_steps=100, scheduling=rho, reference=ref,
                                u_limits=(-0.5, 0.5))
    assert np.max(np.abs(free.u)) > 0.5
    assert np.max(np.abs(sat.u)) <= 0.5
    assert sat.n_saturated > 0
    assert sat.n_saturated == int(np.sum(np.abs(sat.u) == 0.5))
    with pytest.raises(ConfigError, match="u_min < u_max"):
        simulate_sampled_loop(plant10, K, sample_time=TS, n_steps=5, scheduling=rho, reference=ref, u_limits=(1, 0))


def test_bad_loops_raise_clear_errors(plant10):
    p = plant10.parameters[0]
    rho = SchedulingProfile(plant10.parameters, (ConstantProfile(0.0),))
    ref = ConstantProfile(0.0)
    feedthrough = LFTSystem.from_lti([[-1.0]], [[1.0]], [[1.0]], [[0.5]])
    K = pid_controller(p, kp=1.0, ki=0.1, kd=0.0, tau=0.1)
    lti_k = LFTSystem.from_lti([[0.0]], [[1.0]], [[1.0]], [[1.0]])
    with pytest.raises(ModelValidationError, match="direct feedthrough"):
        simulate_sampled_loop(feedthrough, lti_k, sample_time=TS, n_steps=3, scheduling=SchedulingProfile((), ()),
                              reference=ref)
    other = pid_controller(Parameter("theta", -1, 1), kp=1.0, ki=0.1, kd=0.0, tau=0.1)
    with pytest.raises(ModelValidationError, match="missing"):
        simulate_sampled_loop(plant10, other, sample_time=TS, n_steps=3, scheduling=rho, reference=ref)
    two_out = LFTSystem.from_lti([[-1.0]], [[1.0]], [[1.0], [2.0]], [[0.0], [0.0]])
    with pytest.raises(ModelValidationError, match="controller maps"):
        simulate_sampled_loop(plant10, two_out, sample_time=TS, n_steps=3, scheduling=rho, reference=ref)
    with pytest.raises(ConfigError, match="n_steps"):
        simulate_sampled_loop(plant10, K, sample_time=TS, n_steps=0, scheduling=rho, reference=ref)
    with pytest.raises(ConfigError, match="x0"):
        simulate_sampled_loop(plant10, K, sample_time=TS, n_steps=3, scheduling=rho, reference=ref, x0=[1.0])
    wide = SchedulingProfile((Parameter("rho_1", -2.0, 2.0),), (ConstantProfile(1.5),))
    with pytest.raises(ModelValidationError, match="outside its range"):
        simulate_sampled_loop(plant10, K, sample_time=TS, n_steps=3, scheduling=wide, reference=ref)


def test_stepper_caches_by_rho(plant10):
    st = PlantStepper(plant10, sample_time=TS)
    a = st.matrices(np.array([0.2]))
    assert st.matrices(np.array([0.2])) is a
    assert st.matrices(np.array([0.3])) is not a
