"""Loop names and channels (core/loop_signals.py), MIMO sampled-data loops, per-parameter profiles, and the
controller contract of the names (issue 15, item 2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lpv_reduction_ros.core.benchmark import MassSpringDamperSpec
from lpv_reduction_ros.core.document import dumps_system, load_system, loads_system, save_system
from lpv_reduction_ros.core.errors import ConfigError, DocumentError
from lpv_reduction_ros.core.lft import LFTSystem, Parameter
from lpv_reduction_ros.core.loop_signals import LoopChannels, source_signal_names
from lpv_reduction_ros.core.scheduling import ProfileSpec, reference_from_spec, scheduling_from_spec
from lpv_reduction_ros.core.simulation import simulate_sampled_loop
from lpv_reduction_ros.core.steppers import ControllerStepper, PlantStepper
from lpv_reduction_ros.core.sources import BenchmarkSource, DocumentSource
from lpv_reduction_ros.nodes.controller_guard import ControllerContract, validate_controller_text

QC = Path(__file__).resolve().parent.parent / "config" / "quarter_car" / "quarter_car.json"
PARAMS = (Parameter("a", -1.0, 1.0), Parameter("b", 0.0, 2.0))


def mimo_plant() -> LFTSystem:
    """3 states, 2 parameters, 2 inputs, 2 outputs, strictly proper."""
    A0 = np.array([[-1.0, 0.3, 0.0], [0.0, -2.0, 0.5], [0.2, 0.0, -1.5]])
    A1 = np.diag([0.3, 0.0, 0.1])
    A2 = np.zeros((3, 3))
    A2[0, 1] = 0.2
    B = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
    C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    Z = np.zeros((2, 2))
    return LFTSystem.from_affine([A0, A1, A2], [B, 0 * B, 0 * B], [C, 0 * C, 0 * C], [Z, Z, Z], PARAMS)


def mimo_controller() -> LFTSystem:
    """A 2x2 integral controller scheduled by ``b`` (e -> u)."""
    A = [np.zeros((2, 2)), np.zeros((2, 2))]
    B = [np.eye(2), np.zeros((2, 2))]
    C = [0.5 * np.eye(2), 0.1 * np.eye(2)]
    D = [np.array([[1.0, 0.1], [0.0, 0.8]]), 0.2 * np.eye(2)]
    return LFTSystem.from_affine(A, B, C, D, (PARAMS[1],))


def test_mimo_loop_equals_stepping_by_hand():
    G, K = mimo_plant(), mimo_controller()
    names = G.parameter_names
    rho = scheduling_from_spec(G.parameters, ProfileSpec(kind="constant", value=0.0),
                               {"a": ProfileSpec(kind="sine", amplitude=0.9, period=0.5), "b": ProfileSpec(kind="steps",
                                initial=0.5, times=(0.05,), levels=(1.5,))})
    ref = reference_from_spec(("r_y_1", "r_y_2"), ProfileSpec(kind="steps", initial=0.0, times=(0.02,), levels=(1.0,)),
                              {"r_y_2": ProfileSpec(kind="constant", value=-0.5)})
    tr = simulate_sampled_loop(G, K, sample_time=0.01, n_steps=40, scheduling=rho, reference=ref)
    ps = PlantStepper(G, sample_time=0.01, scheduling_names=names)
    cs = ControllerStepper(K, sample_time=0.01, scheduling_names=names)
    x, xk = np.zeros(3), np.zeros(2)
    for k in range(40):
        rk, r = tr.rho[k], tr.r[k]
        y = ps.output(x, rk)
        u, xk, _ = cs.step(xk, r - y, rk)
        x = ps.advance(x, u, rk)
        assert np.array_equal(tr.y[k], y) and np.array_equal(tr.u[k], u)
    assert tr.r[0].tolist() == [0.0, -0.5] and tr.r[-1].tolist() == [1.0, -0.5]
    assert len(set(tr.rho[:, 0])) > 10 and set(tr.rho[:, 1]) == {0.5, 1.5}  # both parameters driven, each its own profile
    assert np.max(np.abs(tr.y)) > 0.05


def test_selected_channels_and_the_measurement_convention():
    """A loop over channel 2 in / channel 1 out equals the loop of the plant cut to those channels; e = y - r
    with K equals e = r - y with K's input negated."""
    G = mimo_plant()
    K = LFTSystem.from_lti(np.array([[0.0]]), np.array([[1.0]]), np.array([[0.4]]), np.array([[0.7]]))
    cut = LFTSystem(A=G.A, Bw=G.Bw, Bu=G.Bu[:, 1:], Cv=G.Cv, Dvw=G.Dvw, Dvu=G.Dvu[:, 1:], Cy=G.Cy[:1], Dyw=G.Dyw[:1],
                    Dyu=G.Dyu[:1, 1:], parameters=G.parameters, blocks=G.blocks)
    rho = scheduling_from_spec(G.parameters, ProfileSpec(kind="constant", value=0.5))
    ref = reference_from_spec(("r",), ProfileSpec(kind="constant", value=1.0))
    kw = dict(sample_time=0.01, n_steps=50, scheduling=rho, reference=ref)
    a = simulate_sampled_loop(G, K, inputs=(1,), outputs=(0,), **kw)
    b = simulate_sampled_loop(cut, K, **kw)
    np.testing.assert_allclose(a.y, b.y, rtol=1e-13, atol=1e-15)
    assert a.u.shape == (50, 1) and np.max(np.abs(a.y)) > 0.01
    Kneg = LFTSystem.from_lti(K.A, -K.Bu, K.Cy, -K.Dyu)
    m = simulate_sampled_loop(G, Kneg, inputs=(1,), outputs=(0,), controller_input="measurement", **kw)
    np.testing.assert_allclose(m.u, a.u, rtol=1e-13, atol=1e-15)
    with pytest.raises(ConfigError, match="controller_input"):
        simulate_sampled_loop(G, K, inputs=(1,), outputs=(0,), controller_input="bogus", **kw)
    with pytest.raises(ConfigError, match="inputs"):
        PlantStepper(G, sample_time=0.01, inputs=(2,))


def test_names_from_documents_with_defaults(tmp_path):
    G = mimo_plant()
    bare = tmp_path / "bare.json"
    save_system(bare, G)
    names = source_signal_names(DocumentSource(str(bare)))
    assert (names.inputs, names.outputs, names.states) == (("u_1", "u_2"), ("y_1", "y_2"), ("x_1", "x_2", "x_3"))
    siso = tmp_path / "siso.json"
    save_system(siso, LFTSystem.from_lti(-np.eye(1), np.eye(1), np.eye(1), np.zeros((1, 1))))
    assert source_signal_names(DocumentSource(str(siso))).inputs == ("F_u",)  # the loop's names for SISO documents
    bench = source_signal_names(BenchmarkSource(MassSpringDamperSpec(n_masses=3)))
    assert (bench.inputs, bench.outputs, bench.states[:2], bench.split_state) == (("F_u",), ("y",), ("m_1", "m_2"), True)
    qc = source_signal_names(DocumentSource(str(QC)))
    assert qc.states == ("suspension_deflection", "body_velocity", "tyre_deflection", "wheel_velocity")
    assert qc.parameters == ("k_s", "c_s")
    ch = LoopChannels.select(qc, control_inputs=["force_kN"], measured_outputs=["deflection_cm"], controller_input="measurement")
    assert (ch.control_index, ch.measurement_index, ch.references) == ((1,), (1,), ("r",))
    with pytest.raises(ConfigError, match="measured_outputs.*unknown: \\['y'\\]"):
        LoopChannels.select(qc, measured_outputs=["y"])
    with pytest.raises(ConfigError, match="rho_profiles"):
        scheduling_from_spec(G.parameters, ProfileSpec(), {"nope": ProfileSpec()})


def test_state_names_round_trip_and_checks(tmp_path):
    G = mimo_plant()
    text = dumps_system(G, state_names=("p", "q", "s"))
    assert loads_system(text).state_names == ("p", "q", "s")
    with pytest.raises(DocumentError, match="signals.states: expected 3 names"):
        dumps_system(G, state_names=("p",))
    assert load_system(QC).state_names[0] == "suspension_deflection"


def test_controller_contract_checks_dimensions_and_names():
    K = mimo_controller()
    contract = ControllerContract(parameter_names=("b",), scheduling_ranges=((0.0, 2.0),), sample_time=0.01,
                                  input_names=("y_1", "y_2"), output_names=("u_1", "u_2"), controller_input="measurement")
    good = dumps_system(K, kind="controller", input_names=("y_1", "y_2"), output_names=("u_1", "u_2"))
    assert validate_controller_text(good, contract).document.system.nu == 2
    bad_out = dumps_system(K, kind="controller", input_names=("y_1", "y_2"), output_names=("F_u", "u_2"))
    with pytest.raises(DocumentError, match="signals.outputs"):
        validate_controller_text(bad_out, contract)
    bad_in = dumps_system(K, kind="controller", input_names=("y_2", "y_1"), output_names=("u_1", "u_2"))
    with pytest.raises(DocumentError, match="signals.inputs"):
        validate_controller_text(bad_in, contract)
    siso = dumps_system(LFTSystem.from_lti(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.eye(1)), kind="controller")
    with pytest.raises(DocumentError, match="dimensions: the loop needs a controller with 2 input"):
        validate_controller_text(siso, contract)


def test_quarter_car_demo_config_and_the_node_files_agree(tmp_path):
    """lpv-demo's kind generalized_plant config reads (both variants); node files that disagree on the loop's
    channels are a ConfigError naming them (the offline loop would not be the nodes' loop)."""
    import shutil

    from lpv_reduction_ros.tools.demo.model_demo import load_model_demo_settings, loop_channels_of_files, read_demo_config

    cfg_file = QC.parent / "demo.yaml"
    data = read_demo_config(cfg_file)
    for variant in ("default", "quick"):
        cfg = load_model_demo_settings(cfg_file, data, variant=variant)
        assert cfg.model_file == QC.resolve() and cfg.n_steps >= 600
    ch = loop_channels_of_files(QC, cfg.plant_file, cfg.scheduling_file, cfg.controller_file)
    assert ch.to_dict() == {"controls": ["force_kN"], "measurements": ["deflection_cm"], "references": ["r"],
                            "controller_input": "measurement"}
    bad = tmp_path / "scheduling.yaml"
    shutil.copy(cfg.scheduling_file, bad)
    bad.write_text(bad.read_text().replace("measured_outputs: [deflection_cm]", "measured_outputs: [body_acceleration]"))
    with pytest.raises(ConfigError, match="differ between the node files"):
        loop_channels_of_files(QC, cfg.plant_file, bad, cfg.controller_file)
    with pytest.raises(ConfigError, match="unknown keys"):
        load_model_demo_settings(cfg_file, {"default": {**data["default"], "bogus": 1}}, variant="default")


def test_switched_loop_takes_the_same_channels_and_controller_input():
    """Switching to the same controller (one state, bumpless state exact) continues the unswitched loop."""
    from lpv_reduction_ros.core.simulation import simulate_switched_loop

    G = mimo_plant()
    K = LFTSystem.from_lti(np.array([[-1.0]]), np.array([[1.0]]), np.array([[0.4]]), np.array([[-0.7]]))
    kw = dict(sample_time=0.01, n_steps=60, scheduling=scheduling_from_spec(G.parameters, ProfileSpec(kind="constant", value=0.5)),
              reference=reference_from_spec(("r",), ProfileSpec(kind="constant", value=1.0)), x0=[0.1, 0.0, 0.0],
              inputs=(1,), outputs=(0,), controller_input="measurement")
    whole = simulate_sampled_loop(G, K, **kw)
    parts = simulate_switched_loop(G, [K, K], switch_steps=[25], **kw)
    np.testing.assert_allclose(np.vstack([p.u for p in parts]), whole.u, rtol=1e-12, atol=1e-14)
    assert np.max(np.abs(whole.u)) > 0.1
