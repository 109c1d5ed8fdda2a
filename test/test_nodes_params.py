"""Every node: bad parameters stop it at start (clear message, non-zero exit); SIGINT/SIGTERM exit 0."""

from __future__ import annotations

import signal

import pytest

from lpv_reduction_ros import ros_processes as rosproc
from nodes_helpers import CONFIG, node_module

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]

BAD = [
    ("plant_node", ["-p", "sample_time:=fast"], "expecting type 'DOUBLE'"),
    ("plant_node", ["-p", "sample_time:=-0.01"], "sample_time out of range"),
    ("plant_node", ["-p", "mode:=turbo"], "parameter mode: must be one of"),
    ("plant_node", ["-p", "initial_state:=[1.0, 2.0]"], "initial_state: expected 20 finite values"),
    ("plant_node", ["-p", "model_file:=/nonexistent/plant.json"], "document file not found"),
    ("scheduling_node", ["-p", "rho.kind:=sine", "-p", "rho.amplitude:=1.5"], "outside the parameter range"),
    ("scheduling_node", ["-p", "rho.kind:=zigzag"], "profile kind: must be one of"),
    ("scheduling_node", ["-p", "lookahead:=-1"], "lookahead out of range"),
    ("controller_node", ["-p", "parameter_names:=[1, 2]"], "expecting type 'STRING_ARRAY'"),
    ("controller_node", ["-p", "saturate:=true", "-p", "u_min:=2.0", "-p", "u_max:=1.0"], "need finite u_min < u_max"),
    ("controller_node", ["-p", "key_file:=/nonexistent/key"], "key file /nonexistent/key: cannot be read"),
    ("controller_node", ["-p", "parameter_names:=['theta']"], "['theta'] are not parameters of the plant source"),
    ("controller_node", ["-p", "saturate:=true", "-p", "safe_output:=50.0"], "safe_output: 50.0 is outside"),
    ("controller_node", ["-p", "output_limit:=-1.0"], "output_limit out of range"),
    ("reduction_node", ["-p", "design_model:=huge"], "parameter design_model: must be one of"),
    ("reduction_node", ["-p", "use_cache:=2.5"], "expecting type 'BOOL'"),
    ("reduction_node", ["-p", "controller_file:=/nonexistent/K.json"], "document file not found"),
]


def test_bad_parameters_stop_each_node_with_a_clear_message(ros_env, start_node):
    # All started at once (they exit at start), then checked one by one.
    procs = [(name, args, needle, start_node(rosproc.module_command(node_module(name), "--ros-args", *args)))
             for name, args, needle in BAD]
    for name, args, needle, proc in procs:
        rc = proc.wait(timeout=60)
        out = proc.output()
        assert rc == 2, f"{name} {args}: exit {rc}\n{out}"
        assert f"{name}: configuration error:" in out and needle in out, f"{name} {args}:\n{out}"
        assert "Traceback" not in out, out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_every_node_exits_0_on_signal(sig, tmp_path, start_node):
    started = {
        "plant_node": ["--params-file", str(CONFIG / "plant.yaml")],
        "scheduling_node": ["--params-file", str(CONFIG / "scheduling.yaml")],
        "controller_node": ["--params-file", str(CONFIG / "full.yaml")],
        "reduction_node": ["--params-file", str(CONFIG / "full.yaml"), "-p",
                           f"controller_file:={tmp_path / 'K.json'}"],
    }
    from lpv_reduction_ros.core.benchmark import mass_spring_damper
    from nodes_helpers import controller_text, test_controllers

    (tmp_path / "K.json").write_text(controller_text(test_controllers(mass_spring_damper())["full"], "full"))
    procs = {name: start_node(rosproc.module_command(node_module(name), "--ros-args", *args))
             for name, args in started.items()}
    ready = {"plant_node": "plant nx=20", "scheduling_node": "scheduling ['rho_1']",
             "controller_node": "controller accepted", "reduction_node": "published controller"}
    for name, proc in procs.items():
        rosproc.wait_for_output(proc, ready[name], timeout=30)
    for name, proc in procs.items():
        proc.send_signal(sig)
    for name, proc in procs.items():
        assert proc.wait(timeout=20) == 0, f"{name}:\n{proc.output()}"
        assert "summary" in proc.output() or name == "reduction_node", proc.output()


def test_parameter_files_and_the_cache_folder_are_checked_at_start(ros_env, start_node, tmp_path):
    """A missing, unreadable or ambiguous parameter file is a configuration error (exit 2, one line) for every node,
    as docs/topics.md promises (rcl's reader made it exit 1); the reduction node's cache folder on a regular file
    stops it at start (its design worker died and the node stayed up publishing nothing, then exited 0)."""
    dup = tmp_path / "dup.yaml"
    dup.write_text("plant_node:\n  ros__parameters:\n    n_steps: 5\n    n_steps: 6\n")
    blocker = tmp_path / "file"
    blocker.write_text("not a folder\n")
    cases = [(name, ["--params-file", str(tmp_path / "missing.yaml")], "parameter file", "file not found")
             for name in ("plant_node", "scheduling_node", "controller_node", "reduction_node", "recorder_node")]
    cases += [("plant_node", ["--params-file", str(dup)], "parameter file", "duplicate key 'n_steps'"),
              ("reduction_node", ["--params-file", str(CONFIG / "full.yaml"), "-p", f"cache_dir:={blocker / 'cache'}"],
               "parameter cache_dir", f"{blocker} is not a folder")]
    procs = [(name, needle, what, start_node(rosproc.module_command(node_module(name), "--ros-args", *args)))
             for name, args, what, needle in cases]
    for name, needle, what, proc in procs:
        rc = proc.wait(timeout=60)
        out = proc.output()
        assert rc == 2, f"{name}: exit {rc}\n{out}"
        assert f"{name}: configuration error: {what}" in out and needle in out, f"{name}:\n{out}"
        assert "Traceback" not in out, out
