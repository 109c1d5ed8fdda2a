"""Closed-loop evaluation of a MIMO tracking loop (issue 15, item 1): a 2x2 LPV plant of our own.

On the main branch before this change ``evaluate_controller`` refused every non-SISO plant.
The frozen step responses are compared with python-control's step response of the frozen closed
loop ``feedback(G K, I)`` at constant rho, the DC error and the singular values with its DC gain
and frequency response.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from lpv_reduction_ros.core.control_design import EvaluationSettings, evaluate_controller
from lpv_reduction_ros.core.control_design.weights import weights_from_config
from lpv_reduction_ros.core.errors import ModelValidationError
from lpv_reduction_ros.core.lft import LFTSystem, Parameter
from lpv_reduction_ros.core.scheduling import ProfileSpec

WEIGHTS = {"W_S": {"num": [0.5, 0.3], "den": [1.0, 1e-2]}, "W_KS": {"gain": 0.1}}
SETTINGS = EvaluationSettings(stability_points=11, plot_rho=(-1.0, 0.0, 1.0), omega=tuple(np.logspace(-2, 1, 30).tolist()),
                              t_final=8.0, dt=0.05, sample_time=0.05,
                              profiles=(("sine", ProfileSpec(kind="sine", offset=1.5, amplitude=0.5, period=4.0)),))


def two_by_two_plant() -> LFTSystem:
    """Two coupled first-order lags; the first pole and the coupling scheduled by rho in [1, 2]."""
    p = Parameter("rho", 1.0, 2.0)
    A0, A1 = np.array([[-1.0, 0.0], [0.3, -2.0]]), np.array([[-0.5, 0.0], [0.0, 0.0]])
    B0, B1 = np.array([[1.0, 0.2], [0.0, 1.0]]), np.array([[0.0, 0.1], [0.0, 0.0]])
    C = np.eye(2)
    return LFTSystem.from_affine([A0, A1], [B0, B1], [C, 0 * C], [np.zeros((2, 2))] * 2, [p])


def pi_controller() -> LFTSystem:
    """A decoupled PI controller ``(1 + 1.5 / s) I`` (LTI)."""
    return LFTSystem.from_lti(np.zeros((2, 2)), 1.5 * np.eye(2), np.eye(2), np.eye(2))


@pytest.fixture(scope="module")
def evaluation():
    return evaluate_controller(two_by_two_plant(), pi_controller(), weights=weights_from_config(WEIGHTS), settings=SETTINGS)


def test_mimo_frozen_steps_match_python_control(evaluation):
    G, K, ev = two_by_two_plant(), pi_controller(), evaluation
    assert ev.stable and ev.bound is not None and ev.bound.gamma > 0.0
    assert ev.y_steps.shape == (3, 2, 2, len(ev.t)) and ev.u_steps.shape == (3, 2, 2, len(ev.t))
    for i, rho in enumerate(ev.rho_plot):
        Gf = control.ss(*G.frozen_matrices(rho))
        Kf = control.ss(*K.frozen_matrices([]))
        T = control.feedback(Gf * Kf, np.eye(2))
        ref = control.step_response(T, T=ev.t)
        for j in range(2):  # reference channel
            for k in range(2):  # output
                assert np.allclose(ev.y_steps[i, k, j], ref.outputs[k, j], atol=1e-6)
        dc = control.dcgain(T)
        assert np.isclose(ev.steady_state_error[i], np.linalg.norm(np.eye(2) - dc, 2), atol=1e-9)
        H = T(1j * np.asarray(SETTINGS.omega))  # (2, 2, n_omega)
        sig = [np.linalg.norm(H[:, :, n], 2) for n in range(H.shape[2])]
        assert np.allclose(ev.sigma_T[i], sig, rtol=1e-8)
    # integral action: no steady-state error; one metric per point and reference channel
    assert ev.steady_state_error_max < 1e-9
    assert len(ev.frozen_metrics) == 3 * 2
    assert all(abs(m.steady_state_error) < 1e-2 for m in ev.frozen_metrics)
    assert 0.0 < ev.coupling_peak == pytest.approx(np.max(np.abs(ev.y_steps[:, [0, 1], [1, 0]])))
    assert ev.y_step.shape == (3, len(ev.t)) and np.array_equal(ev.y_step, ev.y_steps[:, 0, 0])


def test_mimo_time_varying_runs_step_each_reference_channel(evaluation):
    runs = {r.name: r for r in evaluation.time_varying}
    assert sorted(runs) == ["sine_r1", "sine_r2"]
    for j, name in enumerate(["sine_r1", "sine_r2"]):
        tr = runs[name].trace
        assert runs[name].channel == j
        assert np.all(tr.r[:, j] == 1.0) and np.all(tr.r[:, 1 - j] == 0.0)
        assert abs(tr.y[-1, j] - 1.0) < 0.05  # tracks under rho(t)
    summary = evaluation.summary()
    assert summary["n_reference_channels"] == 2 and summary["coupling_peak_max"] > 0.0


def test_mimo_evaluation_round_trips_and_checks_dimensions(evaluation, tmp_path):
    from lpv_reduction_ros.core.control_design.evaluation import ControllerEvaluation

    evaluation.save(tmp_path)
    back = ControllerEvaluation.load(tmp_path)
    assert np.array_equal(back.y_steps, evaluation.y_steps) and back.coupling_peak == evaluation.coupling_peak
    assert [r.channel for r in back.time_varying] == [0, 1]
    wrong = LFTSystem.from_lti(np.zeros((1, 1)), np.ones((1, 2)), np.ones((1, 1)), np.zeros((1, 2)))
    with pytest.raises(ModelValidationError, match="controller: must map the plant's 2 tracking error"):
        evaluate_controller(two_by_two_plant(), wrong, weights=weights_from_config(WEIGHTS), settings=SETTINGS)
