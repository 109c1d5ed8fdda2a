"""Lockstep closed loop over DDS (real processes) equals the offline sampled-data simulation.

For each design-model parameter file (full, reduced, modal) the reduction node publishes a
controller document given through ``controller_file`` (generated here until the synthesis code
computes them), a controller node started *after* that publication receives it through the latched
topic, and plant + scheduling nodes close the loop.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from lpv_reduction_ros import ros_processes as rosproc
from lpv_reduction_ros.core.benchmark import mass_spring_damper
from nodes_helpers import (CONFIG, Probe, controller_text, loop_reference, node_module,
                           node_parameters, test_controllers)

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

N_STEPS = 200


@pytest.fixture(scope="module")
def plant():
    return mass_spring_damper()


@pytest.fixture(scope="module")
def controllers(plant):
    return test_controllers(plant)


@pytest.mark.parametrize("design_model", ["full", "reduced", "modal"])
def test_lockstep_loop_matches_offline_simulation(design_model, plant, controllers, tmp_path, ros_domain_id,
                                                  start_node):
    K = controllers[design_model]
    doc = tmp_path / f"K_{design_model}.json"
    doc.write_text(controller_text(K, design_model))
    cfg = CONFIG / f"{design_model}.yaml"
    assert node_parameters(cfg, "reduction_node")["design_model"] == design_model
    ts = node_parameters(CONFIG / "plant.yaml", "plant_node")["sample_time"]
    with Probe(ros_domain_id, ts) as probe:
        reduction = start_node(rosproc.module_command(node_module("reduction_node"), "--ros-args", "--params-file",
                                                      str(cfg), "-p", f"controller_file:={doc}"))
        scheduling = start_node(rosproc.module_command(node_module("scheduling_node"), "--ros-args",
                                                       "--params-file", str(CONFIG / "scheduling.yaml")))
        rosproc.wait_for_output(reduction, "published controller", timeout=30)
        # Started only now: it must get the document from the latched topic.
        controller = start_node(rosproc.module_command(node_module("controller_node"), "--ros-args",
                                                       "--params-file", str(cfg)))
        rosproc.wait_for_output(controller, "controller accepted", timeout=30)
        probe.wait_matched("/lpv/control")
        # The plant starts sample 0 once the controller and the probe subscribe to its measurement.
        plant_proc = start_node(rosproc.module_command(node_module("plant_node"), "--ros-args", "--params-file",
                                                       str(CONFIG / "plant.yaml"), "-p", f"n_steps:={N_STEPS}",
                                                       "-p", "wait_for_subscribers:=2"))
        assert plant_proc.wait(timeout=90) == 0, plant_proc.output()
        probe.wait_until(lambda p: all(k in p.u for k in range(N_STEPS)), 10, "all controls")
        y, u = probe.arrays(N_STEPS)
        for proc in (controller, scheduling, reduction):
            assert proc.stop() == 0, proc.output()
    sim = loop_reference(plant, K, N_STEPS)
    # Exactly: the nodes run the simulator's steppers, and DDS carries float64 bit for bit.
    assert float(np.max(np.abs(y - sim.y[:, 0]))) == 0.0, f"y ({design_model})"
    assert float(np.max(np.abs(u - sim.u[:, 0]))) == 0.0, f"u ({design_model})"
    assert np.max(np.abs(sim.y)) > 0.1  # the reference step moved the plant: a non-trivial comparison
    assert "summary: mode=lockstep" in plant_proc.output()
    assert "samples=200" in plant_proc.output()


def test_free_running_loop_reports_deadlines(plant, controllers, tmp_path, ros_domain_id, start_node):
    """Free running at 200 Hz wall clock: the loop runs, closes (forces arrive), and the plant writes
    its deadline/period summary. Timing values are reported, not asserted (machine-dependent)."""
    stats = tmp_path / "stats.json"
    mode = ["-p", "mode:=free_running", "-p", "sample_time:=0.005"]
    with Probe(ros_domain_id, 0.005) as probe:
        probe.publish_document(controller_text(controllers["full"], "full"))
        controller = start_node(rosproc.module_command(node_module("controller_node"), "--ros-args",
                                                       "--params-file", str(CONFIG / "full.yaml"), *mode))
        scheduling = start_node(rosproc.module_command(node_module("scheduling_node"), "--ros-args",
                                                       "--params-file", str(CONFIG / "scheduling.yaml"), *mode))
        rosproc.wait_for_output(controller, "controller accepted", timeout=30)
        probe.wait_matched("/lpv/control")
        plant_proc = start_node(rosproc.module_command(node_module("plant_node"), "--ros-args", "--params-file",
                                                       str(CONFIG / "plant.yaml"), *mode, "-p", "n_steps:=400",
                                                       "-p", "wait_for_subscribers:=2", "-p", "realtime.priority:=5",
                                                       "-p", "realtime.spin_margin:=0.0002",
                                                       "-p", f"stats_file:={stats}"))
        assert plant_proc.wait(timeout=60) == 0, plant_proc.output()
        with probe.lock:
            n_u = len(probe.u)
            y_max = max(abs(v) for v in probe.y.values())
        for proc in (controller, scheduling):
            assert proc.stop() == 0
    summary = json.loads(stats.read_text())
    assert summary["mode"] == "free_running" and summary["samples"] == 400
    assert {"missed_deadlines", "period_p50", "period_p99", "stale_control"} <= set(summary)
    assert summary["period_p50"] > 0
    assert n_u > 100  # the controller answered
    assert y_max > 0.05  # and the forces moved the plant
    assert "summary: mode=free_running" in plant_proc.output()
    # the opt-in real-time scheduling: applied, or refused with the reason (never silently)
    out = plant_proc.output()
    assert "real time: SCHED_FIFO priority 5 on" in out or "SCHED_FIFO priority 5 not permitted" in out, out
