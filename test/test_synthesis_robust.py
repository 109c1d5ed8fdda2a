"""Numerical robustness of the LPV synthesis (issue 15): plants of our own making on which it failed.

Each test failed on the synthesis before the re-balanced minimum, the polish towards the optimum
of step one and the certification in balanced coordinates (docs/synthesis.md, "Numerical
robustness"); the numbers measured then are in the docstrings.
"""

from __future__ import annotations

import warnings

import control
import numpy as np
import pytest

from lpv_reduction_ros.core import LFTSystem, mass_spring_damper
from lpv_reduction_ros.core.analysis import bound_from_certificate
from lpv_reduction_ros.core.control_design import (SynthesisOptions, SynthesisWarning, mixed_sensitivity_plant, paper_weights,
                                                   synthesise_lpv, weights_from_config)
from lpv_reduction_ros.core.control_design.synthesis_design import design_level_exceeded


def _hinfsyn_gamma(P: LFTSystem, n_meas: int = 1, n_ctrl: int = 1) -> float:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(control.hinfsyn(control.ss(P.A, P.Bu, P.Cy, P.Dyu), n_meas, n_ctrl)[2])


def test_slow_weight_pole_lti_within_one_percent_of_hinfsyn():
    """Textbook plant 200 / ((10 s + 1)(0.05 s + 1)^2), W_S = (s / 1.5 + 10) / (s + 1e-3), W_KS = 1.

    Before: 1.0467 x hinfsyn (designed at the back-off 1.05; at 1.01 the certification of the stiff
    closed loop failed after 22 s and the back-off widened to 1.1, 1.086 x hinfsyn).
    """
    G = control.ss(control.tf([200.0], [10.0, 1.0]) * control.tf([1.0], [0.05, 1.0]) ** 2)
    W = weights_from_config({"W_S": {"num": [1 / 1.5, 10.0], "den": [1.0, 1e-3]}, "W_KS": {"gain": 1.0}})
    P = mixed_sensitivity_plant(LFTSystem.from_lti(G.A, G.B, G.C, G.D), W)
    gam = _hinfsyn_gamma(P)
    res = synthesise_lpv(P, n_meas=1, n_ctrl=1)
    assert gam * (1 - 1e-6) <= res.bound.gamma <= 1.01 * gam
    assert res.gamma_opt >= gam * (1 - 1e-4)
    # the certificate, found in balanced coordinates, is one of the closed loop as returned
    again = bound_from_certificate(res.closed_loop, res.bound.certificate)
    assert again.gamma == pytest.approx(res.bound.gamma, rel=1e-5)
    assert res.to_dict()["bound_above_design"] is res.bound_above_design


def test_within_two_percent_of_the_step_one_optimum():
    """Two masses, one parameter, the paper's weights. Before: 1.043 x gamma_opt (back-off 1.05)."""
    P = mixed_sensitivity_plant(mass_spring_damper(n_masses=2), paper_weights())
    res = synthesise_lpv(P, n_meas=1, n_ctrl=1)
    assert res.bound.gamma <= 1.02 * res.gamma_opt
    assert res.gamma_opt < res.gamma_design <= 1.05 * res.gamma_opt * (1 + 1e-9)
    assert all(st.status == "optimal" for k, st in res.stats.items() if k != "step1_raw")


def test_stiff_two_parameter_plant():
    """Two masses, two parameters, W_S pole -0.04, W_KS pole -40000 (weight poles 6 decades apart).

    Before: the balanced minimum ended inaccurate at 14.8 after 43 s of solver fallbacks (the
    Lyapunov bound was active), the back-off went to 1.1 and the certified bound was 1.788 after
    164 s. The LTI optimum of the frozen plant at any parameter value bounds the LPV optimum below.
    """
    G = mass_spring_damper(n_masses=2, n_rho=2)
    W = weights_from_config({"W_S": {"num": [0.5, 0.3], "den": [1.0, 0.04]},
                             "W_KS": {"num": [1 / 400, 0.1], "den": [1 / 40000, 1.0]}})
    P = mixed_sensitivity_plant(G, W)
    res = synthesise_lpv(P, n_meas=1, n_ctrl=1)
    assert res.stats["step1_min_gamma"].status == "optimal"
    assert res.bound.gamma <= 1.02 * res.gamma_opt
    for rho in ([-1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]):
        A, B, C, D = P.frozen_matrices(rho)
        frozen = LFTSystem.from_lti(A, B, C, D)
        assert _hinfsyn_gamma(frozen) <= res.gamma_opt * (1 + 1e-4)
    assert res.bound.gamma < 1.5 * _hinfsyn_gamma(LFTSystem.from_lti(*P.frozen_matrices([-1.0, -1.0])))


def test_a_bound_above_the_design_level_is_reported():
    with pytest.warns(SynthesisWarning, match="above the level"):
        assert design_level_exceeded(1.0101, 1.01) is True
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert design_level_exceeded(1.0099, 1.01) is False
        assert design_level_exceeded(1.01, 1.01) is False


def test_target_is_validated_and_inf_keeps_the_plain_back_off():
    from lpv_reduction_ros.core.errors import ModelValidationError

    with pytest.raises(ModelValidationError, match="target"):
        SynthesisOptions(target=0.5)
    P = mixed_sensitivity_plant(mass_spring_damper(n_masses=2), paper_weights())
    res = synthesise_lpv(P, n_meas=1, n_ctrl=1, options=SynthesisOptions(target=np.inf))
    assert res.gamma_design == pytest.approx(1.05 * res.gamma_opt)
