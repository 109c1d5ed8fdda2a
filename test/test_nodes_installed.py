"""The colcon-built layout: the nodes run from install/lpv_reduction_ros/lib/lpv_reduction_ros/
exactly as `ros2 run lpv_reduction_ros <node>` would start them (after sourcing install/setup.bash),
with the parameter files installed in share/, and close a lockstep loop equal to the simulation."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from lpv_reduction_ros import ros_processes as rosproc
from lpv_reduction_ros.core.benchmark import mass_spring_damper
from nodes_helpers import REPO, Probe, assert_matches, controller_text, loop_reference, test_controllers

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.timeout(240)]

PKG = "lpv_reduction_ros"
IGNORE = shutil.ignore_patterns(".venv", ".git", "build", "install", "log", "results", "__pycache__", "*.egg-info",
                                ".pytest_cache", "*.mcap", "*.db3")


@pytest.fixture(scope="module")
def install(tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("colcon_nodes")
    shutil.copytree(REPO, ws / "src" / PKG, ignore=IGNORE, symlinks=True)
    colcon = Path(sysconfig.get_path("scripts")) / "colcon"
    env = {**os.environ, "COLCON_HOME": str(ws / ".colcon"), "AMENT_PREFIX_PATH": sys.prefix,
           "PYTHONDONTWRITEBYTECODE": "1"}
    proc = subprocess.run([str(colcon), "--log-base", str(ws / "log"), "build", "--base-paths", str(ws / "src"),
                           "--build-base", str(ws / "build"), "--install-base", str(ws / "install")],
                          cwd=ws, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=200)
    assert proc.returncode == 0, proc.stdout
    return ws / "install"


def ros2_run(install: Path, exe: str, *args: str) -> list[str]:
    """What `ros2 run lpv_reduction_ros <exe> args` executes, in a shell that sourced the install."""
    script = 'set +u; . "$1/setup.bash"; set -u; shift; exec "$@"'
    return ["bash", "-c", script, "_", str(install), str(install / PKG / "lib" / PKG / exe), *args]


def test_installed_nodes_close_the_lockstep_loop(install, tmp_path, ros_domain_id, ros_env, start_node):
    env = {k: v for k, v in ros_env.items() if k not in ("AMENT_PREFIX_PATH", "PYTHONPATH")}
    share = install / PKG / "share" / PKG / "config"
    plant = mass_spring_damper()
    K = test_controllers(plant)["reduced"]
    doc = tmp_path / "K.json"
    doc.write_text(controller_text(K, "reduced"))
    n = 60
    with Probe(ros_domain_id, 0.01) as probe:
        reduction = start_node(ros2_run(install, "reduction_node", "--ros-args", "--params-file",
                                        str(share / "reduced.yaml"), "-p", f"controller_file:={doc}"), env)
        scheduling = start_node(ros2_run(install, "scheduling_node", "--ros-args", "--params-file",
                                         str(share / "scheduling.yaml")), env)
        controller = start_node(ros2_run(install, "controller_node", "--ros-args", "--params-file",
                                         str(share / "reduced.yaml")), env)
        rosproc.wait_for_output(controller, "controller accepted", timeout=60)
        probe.wait_matched("/lpv/control")
        plant_proc = start_node(ros2_run(install, "plant_node", "--ros-args", "--params-file",
                                         str(share / "plant.yaml"), "-p", f"n_steps:={n}", "-p",
                                         "wait_for_subscribers:=2"), env)
        assert plant_proc.wait(timeout=90) == 0, plant_proc.output()
        probe.wait_until(lambda p: all(k in p.u for k in range(n)), 10, "all controls")
        y, u = probe.arrays(n)
        for proc in (controller, scheduling, reduction):
            assert proc.stop() == 0, proc.output()
    sim = loop_reference(plant, K, n)
    assert_matches(y, sim.y[:, 0], what="y")
    assert_matches(u, sim.u[:, 0], what="u")
    bad = subprocess.run(ros2_run(install, "plant_node", "--ros-args", "-p", "mode:=turbo"), env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=60)
    assert bad.returncode == 2 and "plant_node: configuration error: parameter mode" in bad.stdout, bad.stdout
