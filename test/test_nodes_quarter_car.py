"""The second example over ROS (issue 15, items 2 and 3): the quarter car (two parameters k_s and c_s, the loop
measuring the deflection and driving the force; names from its document) in the composed loop equals its
offline simulation exactly, and the controller node rejects measurements with wrong names or lengths. A 2 x 2
model with two parameters through the same nodes: vector messages under the document's names, equal to offline."""

from __future__ import annotations

import time

import numpy as np
import pytest

from lpv_reduction_ros import ros_processes as rosproc
from lpv_reduction_ros.core.bags import read_bag
from lpv_reduction_ros.core.loop_runs import load_loop_run
from lpv_reduction_ros.core.document import load_system
from lpv_reduction_ros.tools.demo.model_demo import offline_loop
from nodes_helpers import CONFIG, node_module

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

QC = CONFIG / "quarter_car"
MODEL = QC / "quarter_car.json"
N_STEPS = 600


def _files(*extra: str) -> list[str]:
    return ["--params-file", str(QC / "plant.yaml"), "--params-file", str(QC / "scheduling.yaml"),
            "--params-file", str(QC / "controller.yaml"), "-p", f"model_file:={MODEL}", *extra]


def test_quarter_car_composed_loop_equals_the_offline_simulation_exactly(tmp_path, start_node):
    bag = tmp_path / "bag"
    proc = start_node(rosproc.module_command(node_module("loop_node"), "--ros-args", *_files(
        "-p", "loop_node:nodes:=[recorder_node, scheduling_node, controller_node, plant_node]",
        "-p", f"controller_node:controller_files:=[{QC / 'K.json'}]", "-p", f"recorder_node:output:={bag}",
        "-p", f"plant_node:n_steps:={N_STEPS}", "-p", "plant_node:wait_for_subscribers:=2")))
    assert proc.wait(timeout=90) == 0, proc.output()
    out = proc.output()
    assert f"samples={N_STEPS}," in out and "ignoring parameters" not in out, out
    assert "controls ['force_kN'], measurements ['deflection_cm']" in out
    run = load_loop_run(bag, output_name="deflection_cm", control_name="force_kN", reference_name="r")
    sim, ch = offline_loop(load_system(MODEL).system, load_system(QC / "K.json").system, model_file=MODEL,
                           plant_file=QC / "plant.yaml", scheduling_file=QC / "scheduling.yaml",
                           controller_file=QC / "controller.yaml", n_steps=N_STEPS)
    assert (ch.measurements, ch.controls, ch.controller_input) == (("deflection_cm",), ("force_kN",), "measurement")
    assert run.t.size == N_STEPS
    np.testing.assert_array_equal(run.t, sim.t)
    assert float(np.max(np.abs(run.y - sim.y[:, 0]))) == 0.0
    assert float(np.max(np.abs(run.u - sim.u[:, 0]))) == 0.0
    # both parameters scheduled, each by its own profile, recorded under the document's names
    assert run.rho_names == ("k_s", "c_s")
    np.testing.assert_array_equal(run.rho, sim.rho)
    assert np.ptp(run.rho[:, 0]) > 1000.0 and set(np.unique(run.rho[:, 1])) == {700.0, 1300.0}
    # a non-trivial comparison: the road step moves the car and the controller answers
    assert np.max(np.abs(sim.y)) > 1.0 and np.max(np.abs(sim.u)) > 1.0
    states = read_bag(bag, topics=["/lpv/state"]).joint_states["/lpv/state"]
    assert tuple(states.names) == ("suspension_deflection", "body_velocity", "tyre_deflection", "wheel_velocity")


def test_controller_node_rejects_measurements_with_wrong_names_or_length(ros_domain_id, start_node):
    import rclpy
    from sensor_msgs.msg import JointState

    proc = start_node(rosproc.module_command(node_module("controller_node"), "--ros-args", *_files(
        "-p", f"controller_files:=[{QC / 'K.json'}]")))
    rosproc.wait_for_output(proc, "loaded from", timeout=30)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id)
    try:
        node = rclpy.create_node("test_bad_measurements", context=ctx)
        pub = node.create_publisher(JointState, "/lpv/measurement", 10)
        deadline = time.monotonic() + 20.0
        while pub.get_subscription_count() < 1:
            assert time.monotonic() < deadline, "the controller node's measurement subscription did not match"
            time.sleep(0.05)
        for names, values in ((["y"], [0.1]), (["deflection_cm"], [0.1, 0.2])):
            msg = JointState()
            msg.name, msg.position = names, values
            msg.header.frame_id = "test-run"
            pub.publish(msg)
        rosproc.wait_for_output(proc, "differ from the expected ['deflection_cm']", timeout=20)
        rosproc.wait_for_output(proc, "position has 2 values, expected 1", timeout=20)
        node.destroy_node()
    finally:
        ctx.try_shutdown()
    assert proc.stop() == 0
    out = proc.output()
    assert "malformed=2," in out and "samples=0," in out, out  # counted, nothing computed, the node did not die


def test_mimo_model_through_the_composed_loop_equals_offline(tmp_path, start_node):
    """Two measured outputs, two controls, two parameters (each its own profile), two references: the vector
    messages carry the document's names, and the loop equals its offline simulation exactly."""
    import yaml

    from lpv_reduction_ros.core.document import dumps_system, save_system
    from lpv_reduction_ros.core.lft import LFTSystem
    from test_loop_signals import PARAMS, mimo_plant

    model = tmp_path / "mimo.json"
    save_system(model, mimo_plant(), input_names=("f_1", "f_2"), output_names=("p_1", "p_2"), state_names=("s", "t", "w"))
    A, B, C = [np.zeros((2, 2))] * 3, [np.eye(2)] + [np.zeros((2, 2))] * 2, [0.5 * np.eye(2), np.zeros((2, 2)), 0.1 * np.eye(2)]
    D = [np.array([[1.0, 0.1], [0.0, 0.8]]), 0.1 * np.eye(2), 0.2 * np.eye(2)]
    K = LFTSystem.from_affine(A, B, C, D, PARAMS)
    k_file = tmp_path / "K.json"
    k_file.write_text(dumps_system(K, kind="controller", input_names=("e_1", "e_2"), output_names=("f_1", "f_2")))
    common = {"model_file": str(model), "sample_time": 0.01}
    files = {
        "plant.yaml": {"plant_node": {"ros__parameters": {**common}}},
        "scheduling.yaml": {"scheduling_node": {"ros__parameters": {
            **common, "rho": {"kind": "constant", "value": 0.0},
            "rho_profiles": {"a": {"kind": "sine", "amplitude": 0.9, "period": 0.7}, "b": {"kind": "steps", "initial": 0.5,
                                                                                          "times": [0.5], "levels": [1.5]}},
            "reference": {"kind": "steps", "initial": 0.0, "times": [0.1], "levels": [1.0]},
            "reference_profiles": {"r_p_2": {"kind": "constant", "value": -0.5}}}}},
        "controller.yaml": {"controller_node": {"ros__parameters": {**common, "parameter_names": ["a", "b"]}}},
    }
    for name, data in files.items():
        (tmp_path / name).write_text(yaml.safe_dump(data))
    bag = tmp_path / "bag"
    n = 150
    proc = start_node(rosproc.module_command(
        node_module("loop_node"), "--ros-args", *[a for f in files for a in ("--params-file", str(tmp_path / f))],
        "-p", "loop_node:nodes:=[recorder_node, scheduling_node, controller_node, plant_node]",
        "-p", f"controller_node:controller_files:=[{k_file}]", "-p", f"recorder_node:output:={bag}",
        "-p", f"plant_node:n_steps:={n}", "-p", "plant_node:wait_for_subscribers:=2"))
    assert proc.wait(timeout=90) == 0, proc.output()
    sim, ch = offline_loop(mimo_plant(), K, model_file=model, plant_file=tmp_path / "plant.yaml",
                           scheduling_file=tmp_path / "scheduling.yaml", controller_file=tmp_path / "controller.yaml", n_steps=n)
    js = read_bag(bag, topics=["/lpv/measurement", "/lpv/control", "/lpv/reference", "/lpv/state"]).joint_states
    assert js["/lpv/measurement"].names == ("p_1", "p_2") and js["/lpv/control"].names == ("f_1", "f_2")
    assert js["/lpv/reference"].names == ("r_p_1", "r_p_2") and js["/lpv/state"].names == ("s", "t", "w")
    assert js["/lpv/measurement"].position.shape == (n, 2) and js["/lpv/control"].effort.shape == (n, 2)
    np.testing.assert_array_equal(js["/lpv/measurement"].position, sim.y)
    np.testing.assert_array_equal(js["/lpv/control"].effort, sim.u)
    assert np.max(np.abs(sim.y[:, 0])) > 0.05 and np.max(np.abs(sim.y[:, 1])) > 0.05 and set(sim.r[:, 1]) == {-0.5}
