"""The composed loop (``loop_node``: recorder, scheduling, controller and plant nodes in one process)
gives exactly the offline sampled-data simulation (max |dy| = max |du| = 0), for the three design
models' parameter files. test_nodes_loop.py checks the same equality for the separate processes, so
composed == separate == offline, sample for sample.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from lpv_reduction_ros import ros_processes as rosproc
from lpv_reduction_ros.core.loop_runs import load_loop_run
from lpv_reduction_ros.core.benchmark import mass_spring_damper
from nodes_helpers import CONFIG, controller_text, loop_reference, node_module, test_controllers

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

N_STEPS = 300


@pytest.fixture(scope="module")
def plant():
    return mass_spring_damper()


def loop_command(*args: str) -> list[str]:
    return rosproc.module_command(node_module("loop_node"), "--ros-args", "--params-file", str(CONFIG / "plant.yaml"),
                                  "--params-file", str(CONFIG / "scheduling.yaml"), *args)


@pytest.mark.parametrize("design_model", ["full", "reduced", "modal"])
def test_composed_loop_equals_the_offline_simulation_exactly(design_model, plant, tmp_path, start_node):
    K = test_controllers(plant)[design_model]
    doc = tmp_path / f"K_{design_model}.json"
    doc.write_text(controller_text(K, design_model))
    bag = tmp_path / "bag"
    # /clock on demand (the default) and at every sample (modal): the same samples either way
    every_sample = design_model == "modal"
    proc = start_node(loop_command(
        "--params-file", str(CONFIG / f"{design_model}.yaml"),
        "-p", "loop_node:nodes:=[recorder_node, scheduling_node, controller_node, plant_node]",
        "-p", f"controller_node:controller_files:=[{doc}]", "-p", f"recorder_node:output:={bag}",
        "-p", f"plant_node:n_steps:={N_STEPS}", "-p", "plant_node:wait_for_subscribers:=2",
        "-p", f"plant_node:clock_every_sample:={str(every_sample).lower()}"))
    assert proc.wait(timeout=90) == 0, proc.output()
    out = proc.output()
    assert "composed loop: recorder_node, scheduling_node, controller_node, plant_node in one process" in out
    assert f"samples={N_STEPS}," in out and "ignoring parameters" not in out, out
    # in-process, lockstep: never a stall (the scheduling batches of config/scheduling.yaml arrive in time)
    assert "retransmits=0," in out, out
    ticks = int(re.search(r"published \d+ samples, ticks (\d+),", out).group(1))
    # lookahead 8, batch 4: one tick per batch (the first, then every 4th sample), against one per sample
    assert ticks == N_STEPS if every_sample else ticks <= N_STEPS // 4 + 2, (ticks, out)
    run = load_loop_run(bag)
    sim = loop_reference(plant, K, N_STEPS)
    assert run.t.size == N_STEPS
    np.testing.assert_array_equal(run.t, sim.t)
    assert float(np.max(np.abs(run.y - sim.y[:, 0]))) == 0.0
    assert float(np.max(np.abs(run.u - sim.u[:, 0]))) == 0.0
    assert np.max(np.abs(sim.y)) > 0.1  # the reference step moved the plant: a non-trivial comparison


def test_composed_loop_names_bad_node_names_and_the_node_of_a_configuration_error(tmp_path, start_node):
    proc = start_node(loop_command("-p", "loop_node:nodes:=[plant_node, bogus_node]"))
    assert proc.wait(timeout=30) == 2
    assert "loop_node: configuration error: parameter nodes" in proc.output()
    # a node's configuration error names the node (several nodes read the same files)
    proc = start_node(loop_command("-p", "plant_node:mode:=no_such_mode"))
    assert proc.wait(timeout=30) == 2
    assert "loop_node: configuration error: plant_node: parameter mode:" in proc.output()

