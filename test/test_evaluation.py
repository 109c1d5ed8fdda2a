"""Closed-loop evaluation with the full plant and the lpv-synthesise command (small plants)."""

import json

import numpy as np
import pytest
import yaml

from lpv_reduction_ros.core import load_system, mass_spring_damper
from lpv_reduction_ros.core.control_design import (EvaluationSettings, evaluate_controller, mixed_sensitivity_plant,
                                                   synthesise_lpv, weights_from_config)
from lpv_reduction_ros.core.control_design.evaluation import closed_loop_tracking
from lpv_reduction_ros.core.errors import ConfigError, UnstableSystemError
from lpv_reduction_ros.core.lft import LFTSystem
from lpv_reduction_ros.core.scheduling import ProfileSpec
from lpv_reduction_ros.tools import synthesise

# DC gain 1000 of W_S: the steady-state error bound is gamma/1000; the measured one is smaller
WEIGHTS = {"W_S": {"num": [0.5, 0.3], "den": [1.0, 3e-4]}, "W_KS": {"gain": 0.1}}
SSE_TOL = 1e-3

FAST = EvaluationSettings(stability_points=41, omega=tuple(np.logspace(-2, 1, 40).tolist()), t_final=30.0, dt=0.1,
                         sample_time=0.05,
                         profiles=(("sine", ProfileSpec(kind="sine", amplitude=1.0, period=10.0)),
                                   ("random", ProfileSpec(kind="random", rate_limit=0.5, knot_interval=0.5, seed=3))))


@pytest.fixture(scope="module")
def setup():
    W = weights_from_config(WEIGHTS)
    G = mass_spring_damper(n_masses=3)
    res = synthesise_lpv(mixed_sensitivity_plant(G, W), n_meas=1, n_ctrl=1)
    return G, W, res


def test_full_order_controller_stabilises_and_tracks(setup):
    G, W, res = setup
    ev = evaluate_controller(G, res.controller, weights=W, settings=FAST)
    assert ev.stable and ev.max_real_part < 0.0
    assert ev.steady_state_error_max < SSE_TOL
    # the true closed loop here is the design closed loop: same certified bound (two SDP solves)
    assert ev.bound.gamma == pytest.approx(res.bound.gamma, rel=1e-3)
    # frozen step: y settles at 1 within the tolerance, and the metrics agree
    assert np.all(np.abs(ev.y_step[:, -1] - 1.0) < 5e-3)
    for m in ev.frozen_metrics:
        assert abs(m.steady_state_error) < 5e-3 and 0 < m.rise_time < m.settling_time < 30.0
    # the sampled-data runs under time-varying rho stay stable and track the step
    for run in ev.time_varying:
        assert abs(run.trace.y[-1, 0] - 1.0) < 2e-2
    s = ev.summary()
    assert s["stable_on_grid"] is True and s["certified_bound_full_G"] == ev.bound.gamma


def test_synthesis_certificate_is_reused_only_where_it_verifies(setup):
    G, W, res = setup
    no_sims = EvaluationSettings(stability_points=11, omega=(0.1, 1.0), t_final=5.0, dt=0.1, sample_time=0.05,
                                profiles=())
    ev = evaluate_controller(G, res.controller, weights=W, settings=no_sims, certificate=res.bound.certificate)
    assert ev.bound.solver.solver == "numpy (given certificate)"
    # verified in the coordinates the certificate balances, the bisection may end a little lower
    assert ev.bound.gamma == pytest.approx(res.bound.gamma, rel=1e-5)
    # a certificate of another loop (other plant) does not verify: the SDP is solved instead
    G2 = mass_spring_damper(n_masses=3, k0=2.0)
    ev2 = evaluate_controller(G2, res.controller, weights=W, settings=no_sims, certificate=res.bound.certificate)
    assert ev2.bound.solver.solver != "numpy (given certificate)"


def test_frozen_closed_loop_dc_gain_is_one_minus_sse(setup):
    G, W, res = setup
    CL = closed_loop_tracking(G, res.controller)
    for rho in (-1.0, 1.0):
        A, B, C, D = CL.frozen_matrices([rho])
        T0 = D[0, 0] - C[0] @ np.linalg.solve(A, B[:, 0])
        S0 = D[2, 0] - C[2] @ np.linalg.solve(A, B[:, 0])
        assert T0 + S0 == pytest.approx(1.0, abs=1e-9)  # y + e = r
        assert abs(S0) < SSE_TOL


def test_destabilising_controller_is_reported(setup):
    G, W, _ = setup
    K = LFTSystem.from_lti(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[-50.0]])  # positive feedback
    with pytest.raises(UnstableSystemError, match="unstable"):
        evaluate_controller(G, K, weights=W, settings=FAST)


def _write_config(tmp_path, **over):
    G = mass_spring_damper(n_masses=3)
    from lpv_reduction_ros.core import save_system
    save_system(tmp_path / "red.json", G, kind="reduced_model")  # stand-in design model given by path
    cfg = {"plant": {"benchmark": {"n_masses": 3}}, "weights": WEIGHTS, "synthesis": {"backoff": 1.05},
           "controllers": {"K": {"design_model": "full"}, "K_red": {"design_model": {"file": "red.json"}}},
           "evaluation": {"stability_points": 21, "t_final": 20.0, "dt": 0.1, "sample_time": 0.05,
                          "omega": [0.01, 10.0, 30],
                          "profiles": {"sine": {"kind": "sine", "amplitude": 1.0, "period": 10.0}}}}
    cfg.update(over)
    path = tmp_path / "syn.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.mark.slow
def test_cli_writes_complete_results_folder(tmp_path):
    path = _write_config(tmp_path)
    out = tmp_path / "res"
    assert synthesise.main([str(path), "--out", str(out)]) == 0
    for name in ("metrics.json", "metrics.csv", "README.md", "controllers/K.json", "controllers/K_red.json",
                 "figures/fig3_sigma_open_loop.png", "figures/fig7_closed_loop_step.png", "figures/fig8_controller_sigma.png"):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    K = load_system(out / "controllers" / "K.json")
    assert K.kind == "controller" and K.system.parameter_names == ("rho_1",)
    for row in metrics["controllers"].values():
        assert row["stable_on_grid"] and row["steady_state_error_max"] < SSE_TOL
    # identical design models give identical transients
    assert metrics["comparison"]["K_vs_K_red"]["match_within_10_percent"]
    # a second run refuses to overwrite; the folder stays as it was
    assert synthesise.main([str(path), "--out", str(out)]) == 2
    assert (out / "metrics.json").read_text() == json.dumps(metrics, indent=2) + "\n"


def test_cli_bad_input_gives_clear_errors(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant: {n_masses: 3\nweights: [")
    assert synthesise.main([str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "malformed YAML" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="does not exist"):
        synthesise.run(_write_config(tmp_path, controllers={"K": {"design_model": {"file": "nope.json"}}}), tmp_path / "o2")
    with pytest.raises(ConfigError, match="exact integrator"):
        synthesise.run(_write_config(tmp_path, weights={"W_S": {"num": [1.0], "den": [1.0, 0.0]}, "W_KS": {"gain": 0.1}}),
                       tmp_path / "o3")
    assert not (tmp_path / "o2").exists() and not (tmp_path / "o3").exists()
