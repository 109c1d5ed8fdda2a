"""The worst-case time-varying lower bound (core/tightness.py) against the certified and frozen bounds."""

from __future__ import annotations

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lpv_reduction_ros.core import Block, LFTSystem, Parameter
from lpv_reduction_ros.core.analysis import certified_l2_bound, frozen_hinf_grid, parameter_grid
from lpv_reduction_ros.core.errors import InfeasibleError, ModelValidationError, SolverError, UnstableSystemError
from lpv_reduction_ros.core.tightness import TightnessSettings, time_varying_lower_bound, witness_energy

QUICK = TightnessSettings(steps=1024, periods=48.0, finest_segment=4)


def _random_lft(rng: np.random.Generator) -> LFTSystem:
    nx = int(rng.integers(2, 5))
    k = int(rng.integers(1, 3))
    params = tuple(Parameter(f"p{j}", float(-1 - j), float(2 + j)) for j in range(k))
    blocks = tuple(Block(p.name, int(rng.integers(1, 3))) for p in params)
    q = sum(b.size for b in blocks)
    nu, ny = int(rng.integers(1, 3)), int(rng.integers(1, 3))
    s = control.rss(nx, 1, 1)
    A = s.A - 0.3 * np.eye(nx)
    r = lambda *shape: 0.4 * rng.standard_normal(shape)  # noqa: E731
    Dvw = r(q, q) * (0.3 if rng.random() < 0.5 else 0.0)
    return LFTSystem(A=A, Bw=r(nx, q), Bu=rng.standard_normal((nx, nu)), Cv=r(q, nx), Dvw=Dvw, Dvu=r(q, nu),
                     Cy=rng.standard_normal((ny, nx)), Dyw=r(ny, q), Dyu=0.2 * rng.standard_normal((ny, nu)),
                     parameters=params, blocks=blocks)


def _switched_oscillator(a: float) -> LFTSystem:
    """Every frozen model is stable; switching between the extremes pumps energy (more so for small a)."""
    A0 = np.array([[-a, 5.5], [-5.5, -a]])
    A1 = np.array([[0.0, -4.5], [-4.5, 0.0]])
    B, C = np.array([[1.0], [0.0]]), np.array([[1.0, 0.0]])
    return LFTSystem.from_affine([A0, A1], [B, 0 * B], [C, 0 * C], [np.zeros((1, 1))] * 2, [Parameter("p", -1.0, 1.0)])


def test_between_frozen_and_certified_on_random_lft_systems():
    rng = np.random.default_rng(7)
    control.set_defaults("control", default_dt=0)
    np.random.seed(7)  # control.rss
    checked = 0
    while checked < 4:
        G = _random_lft(rng)
        try:
            certified = certified_l2_bound(G).gamma
        except (InfeasibleError, UnstableSystemError, SolverError):
            continue  # no certificate to compare with (not robustly stable, or at the edge of it)
        frozen = frozen_hinf_grid(G, parameter_grid(G, points_per_parameter=5, max_points=125))
        lb = time_varying_lower_bound(G, settings=QUICK, frozen=frozen)
        assert lb.gamma <= certified * (1.0 + 1e-7), (lb.gamma, certified)
        assert lb.lower_bound >= frozen.max
        # the simulated pair itself comes close to the frozen worst case it started from
        assert lb.gamma >= 0.97 * frozen.max, (lb.gamma, frozen.max)
        energy_y, energy_u = witness_energy(G, lb)
        assert np.sqrt(energy_y / energy_u) == pytest.approx(lb.gamma, rel=1e-9)
        checked += 1


def test_lti_lower_and_upper_bounds_meet():
    np.random.seed(3)
    for _ in range(3):
        s = control.rss(4, 2, 2)
        G = LFTSystem.from_lti(s.A - 0.2 * np.eye(4), s.B, s.C, s.D)
        lb = time_varying_lower_bound(G)
        certified = certified_l2_bound(G).gamma
        assert certified * 0.99 <= lb.gamma <= certified * (1.0 + 1e-7)


def test_switching_beats_every_frozen_model():
    G = _switched_oscillator(6.0)
    lb = time_varying_lower_bound(G, settings=TightnessSettings(steps=1024))
    certified = certified_l2_bound(G).gamma
    assert lb.gamma >= 1.1 * lb.frozen_max
    assert lb.gamma <= certified
    assert lb.n_switches >= 10
    assert lb.to_dict()["source"] == "simulation"


def test_switching_instability_is_found():
    # stable at every frozen value, no constant-X certificate, and unbounded gain under switching
    G = _switched_oscillator(2.0)
    with pytest.raises(InfeasibleError):
        certified_l2_bound(G)
    lb = time_varying_lower_bound(G, settings=TightnessSettings(steps=512))
    assert lb.gamma > 1e3 * lb.frozen_max


def test_witness_gain_by_independent_integration():
    """The reported gain is the ratio of an actual signal pair: integrate the witness with solve_ivp."""
    G = _switched_oscillator(6.0)
    lb = time_varying_lower_bound(G, settings=TightnessSettings(steps=256, periods=24.0))
    h, N = lb.step, len(lb.u)
    seg = np.searchsorted(lb.switch_times, (np.arange(N) + 0.5) * h) - 1
    x = np.zeros(G.nx)
    energy = 0.0

    def rhs(A, B, C, D, u):
        def f(t, z):
            y = C @ z[:-1] + D @ u
            return np.concatenate([A @ z[:-1] + B @ u, [float(y @ y)]])
        return f

    for k in range(N):
        A, B, C, D = G.frozen_matrices_normalised(lb.delta[seg[k]])
        sol = solve_ivp(rhs(A, B, C, D, lb.u[k]), (0.0, h), np.append(x, 0.0), rtol=1e-10, atol=1e-14)
        x, energy = sol.y[:-1, -1], energy + sol.y[-1, -1]
    A, B, C, D = G.frozen_matrices_normalised(lb.delta[-1])
    sol = solve_ivp(rhs(A, B, C, D, np.zeros(G.nu)), (0.0, 40.0 / 6.0), np.append(x, 0.0), rtol=1e-10, atol=1e-14)
    energy += sol.y[-1, -1]
    gain = np.sqrt(energy / (h * np.sum(lb.u ** 2)))
    assert gain == pytest.approx(lb.gamma, rel=1e-5)


def test_settings_and_inputs_are_checked():
    with pytest.raises(ModelValidationError, match="steps"):
        TightnessSettings(steps=2)
    with pytest.raises(ModelValidationError, match="samples_per_period"):
        TightnessSettings(samples_per_period=1)
    with pytest.raises(ModelValidationError, match="horizon"):
        TightnessSettings(horizon=-1.0)
    unstable = LFTSystem.from_affine([np.array([[-1.0]]), np.array([[2.0]])], [np.ones((1, 1))] * 2,
                                     [np.ones((1, 1))] * 2, [np.zeros((1, 1))] * 2, [Parameter("p", -1.0, 1.0)])
    frozen = frozen_hinf_grid(unstable.replace(A=unstable.A - 2.0 * np.eye(1)), np.array([[0.0]]))
    with pytest.raises(UnstableSystemError):
        time_varying_lower_bound(unstable, settings=QUICK, frozen=frozen)


def test_lpv_analyse_reports_it_beside_the_certified_bound(capsys):
    import json

    from lpv_reduction_ros.tools import analyse

    assert analyse.main(["--json", "--n-masses", "2", "--no-time-varying"]) == 0
    assert json.loads(capsys.readouterr().out)["time_varying_lower_bound"] == {"skipped": True}
    assert analyse.main(["--n-masses", "2", "--tv-max-steps", "512"]) == 0
    assert "time-varying lower bound:" in capsys.readouterr().out
    assert analyse.main(["--n-masses", "2", "--tv-max-steps", "3"]) == 2
    assert "--tv-max-steps" in capsys.readouterr().err
