"""Switching controllers while the loop runs: ``active_controller`` set on the running controller node
selects another accepted document at a sample boundary, bumplessly; the run equals the offline
simulation of the switched loop (core.simulation.simulate_switched_loop) exactly, and the switch is in
the log, the diagnostics and the bag."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from lpv_reduction_ros import ros_processes as rosproc
from lpv_reduction_ros.core.bags import read_bag
from lpv_reduction_ros.core.benchmark import mass_spring_damper
from lpv_reduction_ros.core.simulation import simulate_switched_loop
from lpv_reduction_ros.core.steppers import ControllerStepper, bumpless_state
from nodes_helpers import (CONFIG, Probe, controller_text, loop_reference, node_module, profiles_from_config,
                           test_controllers)

N_STEPS = 3000
SWITCH_AFTER = 300  # the test asks for the switch once it has seen this many measurements


def test_bumpless_state_matches_the_old_output_and_switched_simulation_continues_the_loop():
    plant = mass_spring_damper()
    K = test_controllers(plant)
    rho, ref, params = profiles_from_config(CONFIG / "scheduling.yaml", plant.parameters)
    ts = params["sample_time"]
    old = ControllerStepper(K["full"], sample_time=ts)
    new = ControllerStepper(K["modal"], sample_time=ts)
    xk_old, e, r = np.array([0.3, -0.2]), np.array([0.7]), np.array([0.4])
    xk = bumpless_state(old, xk_old, new, e, r)
    _, _, C, D = new.matrices(r)
    _, _, C0, D0 = old.matrices(r)
    assert np.allclose(C @ xk + D @ e, C0 @ xk_old + D0 @ e, rtol=1e-12, atol=1e-12)
    one, two = simulate_switched_loop(plant, [K["full"], K["modal"]], switch_steps=[150], sample_time=ts, n_steps=400,
                                      scheduling=rho, reference=ref)
    assert one.t.size == 150 and two.t.size == 250 and two.t[0] == pytest.approx(150 * ts)
    assert np.array_equal(two.x[0], one.x_final)
    # bumpless: the first control of the new controller is what the old one would have output
    rho_k = two.rho[0]
    _, _, Ck, Dk = old.matrices(rho_k)
    assert two.u[0, 0] == pytest.approx(float((Ck @ one.xk_final + Dk @ two.e[0])[0]), rel=1e-12, abs=1e-12)
    with pytest.raises(Exception, match="switch_steps"):
        simulate_switched_loop(plant, [K["full"], K["modal"]], switch_steps=[500], sample_time=ts, n_steps=400,
                               scheduling=rho, reference=ref)


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_switch_while_running_equals_the_offline_switched_loop(tmp_path, ros_domain_id, start_node):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    plant = mass_spring_damper()
    K = test_controllers(plant)
    files = []
    for name in ("full", "modal"):
        files.append(tmp_path / f"K_{name}.json")
        files[-1].write_text(controller_text(K[name], name))
    bag = tmp_path / "bag"
    ts = 0.01
    with Probe(ros_domain_id, ts) as probe:
        recorder = start_node(rosproc.module_command(node_module("recorder_node"), "--ros-args", "-p", f"output:={bag}"))
        rosproc.wait_for_output(recorder, "recording", timeout=30)
        start_node(rosproc.module_command(node_module("scheduling_node"), "--ros-args", "--params-file",
                                          str(CONFIG / "scheduling.yaml")))
        controller = start_node(rosproc.module_command(
            node_module("controller_node"), "--ros-args", "--params-file", str(CONFIG / "full.yaml"),
            "-p", f"controller_files:=[{files[0]}, {files[1]}]", "-p", "active_controller:=full"))
        rosproc.wait_for_output(controller, "kept as 'modal'", timeout=30)
        probe.wait_matched("/lpv/control")
        client = probe.node.create_client(SetParameters, "/controller_node/set_parameters")
        assert client.wait_for_service(timeout_sec=20)
        plant_proc = start_node(rosproc.module_command(
            node_module("plant_node"), "--ros-args", "--params-file", str(CONFIG / "plant.yaml"),
            "-p", f"n_steps:={N_STEPS}", "-p", "wait_for_subscribers:=3"))
        probe.wait_until(lambda p: len(p.y) >= SWITCH_AFTER, 60, f"{SWITCH_AFTER} samples")
        value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="modal")
        future = client.call_async(SetParameters.Request(parameters=[Parameter(name="active_controller", value=value)]))
        probe.wait_until(lambda p: future.done(), 20, "the parameter service")
        assert future.result().results[0].successful, future.result().results[0].reason
        assert plant_proc.wait(timeout=90) == 0, plant_proc.output()
        probe.wait_until(lambda p: all(k in p.u for k in range(N_STEPS)), 10, "all controls")
        y, u = probe.arrays(N_STEPS)
        log = rosproc.wait_for_output(controller, "switched controller 'full' -> 'modal' at k=", timeout=5)
        assert controller.stop() == 0 and recorder.stop() == 0
    k_s = int(re.search(r"switched controller 'full' -> 'modal' at k=(\d+)", log).group(1))
    assert SWITCH_AFTER <= k_s < N_STEPS - 100, k_s  # mid-run, with a long enough tail to compare
    rho, ref, _ = profiles_from_config(CONFIG / "scheduling.yaml", plant.parameters)
    segments = simulate_switched_loop(plant, [K["full"], K["modal"]], switch_steps=[k_s], sample_time=ts,
                                      n_steps=N_STEPS, scheduling=rho, reference=ref)
    y_sim = np.concatenate([s.y[:, 0] for s in segments])
    u_sim = np.concatenate([s.u[:, 0] for s in segments])
    assert float(np.max(np.abs(y - y_sim))) == 0.0 and float(np.max(np.abs(u - u_sim))) == 0.0
    # it was a switch: after k_s the run departs from the loop that kept the full controller
    unswitched = loop_reference(plant, K["full"], N_STEPS)
    assert np.array_equal(u[:k_s], unswitched.u[:k_s, 0]) and np.max(np.abs(u[k_s:] - unswitched.u[k_s:, 0])) > 1e-3
    events = [json.loads(t) for t in read_bag(bag, topics=["/lpv/controller_switch"]).strings["/lpv/controller_switch"]]
    assert [(e["k"], e["from"], e["to"]) for e in events] == [(k_s, "full", "modal")]
