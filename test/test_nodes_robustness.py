"""Controller node robustness over DDS: restart mid-run, invalid documents mid-run."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from lpv_reduction_ros import ros_processes as rosproc
from lpv_reduction_ros.core.benchmark import mass_spring_damper
from lpv_reduction_ros.core.integrity import with_integrity
from lpv_reduction_ros.core.lft import LFTSystem, Parameter
from nodes_helpers import (CONFIG, Probe, assert_matches, controller_text, loop_reference, node_module,
                           pid_controller, test_controllers)

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

TS = 0.01


@pytest.fixture(scope="module")
def plant():
    return mass_spring_damper()


def _start_loop(start_node, probe, text):
    """Plant (unlimited), scheduling and controller nodes with the default parameter files."""
    probe.publish_document(text)
    procs = {
        "scheduling": start_node(rosproc.module_command(node_module("scheduling_node"), "--ros-args",
                                                        "--params-file", str(CONFIG / "scheduling.yaml"))),
        "controller": start_node(rosproc.module_command(node_module("controller_node"), "--ros-args",
                                                        "--params-file", str(CONFIG / "full.yaml"))),
    }
    rosproc.wait_for_output(procs["controller"], "controller accepted", timeout=30)
    probe.wait_matched("/lpv/control")
    procs["plant"] = start_node(rosproc.module_command(node_module("plant_node"), "--ros-args", "--params-file",
                                                       str(CONFIG / "plant.yaml"), "-p", "retransmit_period:=0.2",
                                                       "-p", "wait_for_subscribers:=2"))
    return procs


def test_controller_restart_resumes_control_with_zero_state(plant, ros_domain_id, start_node):
    K = test_controllers(plant)["full"]
    with Probe(ros_domain_id, TS) as probe:
        procs = _start_loop(start_node, probe, controller_text(K, "full"))
        probe.wait_until(lambda p: len(p.u) >= 60, 60, "60 controls")
        assert procs["controller"].stop() == 0, procs["controller"].output()  # SIGINT: clean exit 0
        time.sleep(0.5)  # let the last messages of the stopped controller arrive
        with probe.lock:
            k_restart = max(probe.u) + 1
        # Without a controller the lockstep plant waits at k_restart (re-sending y_k).
        time.sleep(0.6)
        with probe.lock:
            assert max(probe.u) + 1 == k_restart
            assert max(probe.y) == k_restart
        restarted = start_node(rosproc.module_command(node_module("controller_node"), "--ros-args",
                                                      "--params-file", str(CONFIG / "full.yaml")))
        rosproc.wait_for_output(restarted, "controller accepted", timeout=30)
        n = k_restart + 60
        probe.wait_until(lambda p: all(k in p.y for k in range(n + 1)), 60, "60 samples after the restart")
        with probe.lock:
            y = np.array([probe.y[k] for k in range(n + 1)])
            # The probe may miss the first controls of the new process (DDS matches its publisher
            # with the probe independently of the plant); y_{k+1} depends on u_k, so y covers them.
            u_rec = {k: v for k, v in probe.u.items() if k < n}
        assert restarted.stop() == 0, restarted.output()
    before = loop_reference(plant, K, k_restart)
    after = loop_reference(plant, K, n + 1 - k_restart, x0=before.x_final, xk0=np.zeros(K.nx), start_step=k_restart)
    assert all(k in u_rec for k in range(k_restart))
    assert sum(1 for k in u_rec if k >= k_restart) >= 50
    assert_matches(np.array([u_rec[k] for k in range(k_restart)]), before.u[:, 0], what="u before the restart")
    assert_matches(y[:k_restart], before.y[:, 0], what="y before the restart")
    assert_matches(y[k_restart:], after.y[:, 0], what="y after the restart (zero controller state)")
    ks = [k for k in sorted(u_rec) if k >= k_restart]
    assert_matches(np.array([u_rec[k] for k in ks]), after.u[np.array(ks) - k_restart, 0],
                   what="u after the restart (zero controller state)")
    # The restart made a difference: continuing with the old state would give other controls.
    cont = loop_reference(plant, K, n)
    assert np.max(np.abs(cont.u[ks, 0] - after.u[np.array(ks) - k_restart, 0])) > 1e-6


def _invalid_documents(plant, K):
    text = controller_text(K, "full")
    data = json.loads(text)
    # with a matching hash: rejected for the mutated field
    wrong_kind = with_integrity(dict(data, kind="plant"))
    wrong_version = with_integrity(dict(data, version=99))
    two_inputs = controller_text(LFTSystem.from_lti([[-1.0]], [[1.0, 1.0]], [[1.0]], [[0.0, 0.0]]).replace(
        parameters=plant.parameters), "full")
    other_param = controller_text(pid_controller(Parameter("theta", -1, 1), kp=1, ki=1, kd=0,
                                                 tau=1), "full")
    non_finite = text.replace(json.dumps(data["matrices"]["A"][0][0]), "Infinity", 1)
    return {
        "kind": json.dumps(wrong_kind),
        "version": json.dumps(wrong_version),
        "dimensions": two_inputs,
        "parameters": other_param,
        "non-finite": non_finite,
        "not json": "{ this is not a document",
    }


def test_invalid_controller_documents_are_rejected_and_the_loop_keeps_running(plant, ros_domain_id, start_node):
    K = test_controllers(plant)["full"]
    bad = _invalid_documents(plant, K)
    with Probe(ros_domain_id, TS) as probe:
        procs = _start_loop(start_node, probe, controller_text(K, "full"))
        probe.wait_until(lambda p: len(p.u) >= 40, 60, "40 controls")
        for text in bad.values():
            probe.publish_document(text)
            time.sleep(0.05)
        deadline = time.monotonic() + 30
        while procs["controller"].output().count("rejected controller document") < len(bad):
            assert time.monotonic() < deadline, procs["controller"].output()
            time.sleep(0.1)
        with probe.lock:
            n_at_reject = len(probe.u)
        probe.wait_until(lambda p: len(p.u) >= n_at_reject + 40, 60, "40 more controls after the rejections")
        with probe.lock:
            n = max(k for k in range(len(probe.u) + 1) if all(j in probe.u for j in range(k)))
        y, u = probe.arrays(n)
        log = procs["controller"].output()
        for proc in procs.values():
            assert proc.stop() == 0, proc.output()
    for needle in ("kind: expected 'controller'", "unknown document version 99", "nu=2",
                   "scheduled by ['theta']", "non-finite", "invalid JSON"):
        assert needle in log, needle
    assert log.count("controller accepted") == 1
    sim = loop_reference(plant, K, n)
    assert_matches(y, sim.y[:, 0], what="y")
    assert_matches(u, sim.u[:, 0], what="u (the first controller throughout, state untouched)")
