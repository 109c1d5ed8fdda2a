"""General synthesis (issue 15 item 1): MIMO mixed-sensitivity plants and a user's own generalized plant."""

from __future__ import annotations

import json
import warnings

import control
import numpy as np
import pytest
import yaml

from lpv_reduction_ros.core import LFTSystem, mass_spring_damper, save_system
from lpv_reduction_ros.core.analysis import bound_from_certificate, frozen_hinf_grid
from lpv_reduction_ros.core.control_design import (GeneralizedPlantSettings, SynthesisSettings, design_controller,
                                                   loop_channels, mixed_sensitivity_plant, weights_from_config)
from lpv_reduction_ros.core.workflow import DesignWorkflow
from lpv_reduction_ros.tools import synthesise

WEIGHTS = {"W_S": {"num": [0.5, 0.3], "den": [1.0, 1e-2]}, "W_KS": {"gain": 0.1}}


def _mimo_lti_plant() -> LFTSystem:
    G = control.ss(control.tf([[[1.0], [0.5]], [[0.2], [2.0]]], [[[1.0, 1.0], [1.0, 2.0]], [[1.0, 3.0], [1.0, 1.0, 1.0]]]))
    return LFTSystem.from_lti(G.A, G.B, G.C, G.D)


def _two_input_lpv_plant() -> LFTSystem:
    """Two masses, two parameters; forces on both masses, both positions measured."""
    G0 = mass_spring_damper(n_masses=2, n_rho=2)
    b1 = np.zeros((4, 1))
    b1[2, 0] = 1.0  # force on mass 1 (state [x1, x2, x1', x2'], m = 1)
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    return G0.replace(Bu=np.hstack([b1, G0.Bu]), Dvu=np.hstack([np.zeros((G0.nw, 1)), G0.Dvu]), Cy=C,
                      Dyw=np.zeros((2, G0.nw)), Dyu=np.zeros((2, 2)))


def _hinfsyn_gamma(P: LFTSystem, n_meas: int, n_ctrl: int) -> float:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(control.hinfsyn(control.ss(P.A, P.Bu, P.Cy, P.Dyu), n_meas, n_ctrl)[2])


@pytest.mark.filterwarnings("ignore::FutureWarning")  # augw uses connect()
def test_mimo_mixed_sensitivity_plant_equals_augw():
    G = _mimo_lti_plant()
    W = weights_from_config(WEIGHTS)
    P = mixed_sensitivity_plant(G, W)
    assert loop_channels(G) == (2, 2) and (P.nu, P.ny) == (4, 6)
    Gs = control.ss(G.A, G.Bu, G.Cy, G.Dyu)
    w1 = control.ss(W.W_S.A, W.W_S.Bu, W.W_S.Cy, W.W_S.Dyu)
    ref = control.augw(Gs, control.append(w1, w1), control.ss([], [], [], 0.1 * np.eye(2)))
    ours = control.ss(P.A, P.Bu, P.Cy, P.Dyu)
    for w in (0.01, 0.3, 2.0, 20.0):
        np.testing.assert_allclose(ours(1j * w), ref(1j * w), atol=1e-10)


def test_lti_mimo_generalized_plant_through_lpv_synthesise_matches_hinfsyn(tmp_path, capsys):
    P = mixed_sensitivity_plant(_mimo_lti_plant(), weights_from_config(WEIGHTS))
    gam = _hinfsyn_gamma(P, 2, 2)
    save_system(tmp_path / "gp.json", P, kind="generalized_plant", name="2x2 mixed sensitivity")
    cfg = {"generalized_plant": {"file": "gp.json", "n_meas": 2, "n_ctrl": 2},
           "evaluation": {"grid_points": 2, "omega": [0.1, 1.0, 10.0], "t_final": 5.0, "dt": 0.1, "tv_max_steps": 512}}
    (tmp_path / "gp.yaml").write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    assert synthesise.main([str(tmp_path / "gp.yaml"), "--out", str(out), "--no-cache"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    k = metrics["controllers"]["K"]
    assert gam * (1 - 1e-6) <= k["certified_bound"] <= 1.01 * gam
    assert k["frozen_lower_bound"] <= k["time_varying_lower_bound"] <= k["certified_bound"]
    # LTI closed loop: the frozen norm is the closed loop's H-infinity norm, certified within 1 %
    assert k["frozen_lower_bound"] >= 0.99 * k["certified_bound"]
    assert k["stable_on_grid"] is True
    doc = json.loads((out / "controllers" / "K.json").read_text())
    assert doc["signals"] == {"inputs": ["y_1", "y_2"], "outputs": ["u_1", "u_2"]}
    assert {p.name for p in (out / "figures").iterdir()} == {"sigma_closed_loop.png", "steps_closed_loop.png"}
    assert "certified_bound" in (out / "README.md").read_text()
    # a config mixing the two routes is refused with one line
    cfg["controllers"] = {"K": {"design_model": "full"}}
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(cfg))
    capsys.readouterr()
    assert synthesise.main([str(tmp_path / "bad.yaml"), "--out", str(tmp_path / "o2"), "--no-cache"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controllers" in err[0]


def test_lpv_plant_with_two_parameters_and_two_controls_is_synthesised_and_certified():
    G = _two_input_lpv_plant()
    settings = SynthesisSettings.from_mapping({"weights": WEIGHTS})
    res = design_controller(G, settings)
    K = res.controller
    assert (K.nu, K.ny) == (2, 2) and K.parameter_names == ("rho_1", "rho_2")
    assert res.bound.gamma <= 1.02 * res.gamma_opt
    assert frozen_hinf_grid(res.closed_loop, points_per_parameter=3).max <= res.bound.gamma * (1 + 1e-6)
    assert bound_from_certificate(res.closed_loop, res.bound.certificate).gamma == pytest.approx(res.bound.gamma, rel=1e-5)
    # the same design as a user's generalized plant, through the workflow, gives the same level
    P = mixed_sensitivity_plant(G, settings.weights)
    from lpv_reduction_ros.core.sources import model_document_text

    with DesignWorkflow(cache=None) as wf:
        designed = wf.synthesise(model_document_text(P), GeneralizedPlantSettings(n_meas=2, n_ctrl=2))
    assert designed.summary["gamma_opt"] == pytest.approx(res.gamma_opt, rel=1e-6)
    assert designed.document.system.nu == 2


def test_generalized_plant_settings_are_checked():
    from lpv_reduction_ros.core.errors import ConfigError

    with pytest.raises(ConfigError, match="n_meas"):
        GeneralizedPlantSettings(n_meas=0, n_ctrl=1)
    with pytest.raises(ConfigError, match="performance"):
        GeneralizedPlantSettings(n_meas=2, n_ctrl=1).check(LFTSystem.from_lti([[-1.0]], [[1.0, 1.0]], [[1.0], [1.0]],
                                                                               np.zeros((2, 2))))
