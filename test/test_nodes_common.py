"""Node helpers without DDS: read_joint_field (the checks every node applies to a received loop
message) and the teardown watchdog of run_node."""

import array
import math
import subprocess
import sys

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from lpv_reduction_ros.nodes.common import JointStateWriter, LockstepBuffer, read_joint_field


def test_valid_message_gives_an_independent_float64_copy():
    msg = JointStateWriter(["rho_1", "rho_2"])(10_000_000, position=np.array([0.25, -0.5]))
    values = read_joint_field(msg, "position", ("rho_1", "rho_2"))
    assert values.dtype == np.float64 and values.tolist() == [0.25, -0.5]
    values[0] = 9.0  # must not write into the message
    assert list(msg.position) == [0.25, -0.5]
    assert read_joint_field(msg, "position", ["rho_1", "rho_2"]).tolist() == [0.25, -0.5]


def test_values_are_bit_exact():
    x = np.array([math.pi, 1e-300, -0.0])
    msg = JointState(name=["a", "b", "c"], effort=array.array("d", x.tobytes()))
    got = read_joint_field(msg, "effort", ["a", "b", "c"])
    assert got.tobytes() == x.tobytes()


@pytest.mark.parametrize("kwargs, field, problem", [
    (dict(name=["z"], position=[1.0]), "position", "names"),
    (dict(name=["y", "z"], position=[1.0, 2.0]), "position", "names"),
    (dict(name=[], position=[]), "position", "names"),
    (dict(name=["y"], position=[1.0, 2.0]), "position", "2 values"),
    (dict(name=["y"]), "position", "0 values"),
    (dict(name=["y"], position=[1.0]), "effort", "0 values"),
    (dict(name=["y"], position=[float("nan")]), "position", "NaN or infinite"),
    (dict(name=["y"], position=[float("-inf")]), "position", "NaN or infinite"),
])
def test_malformed_message_raises_value_error_naming_the_problem(kwargs, field, problem):
    with pytest.raises(ValueError, match=problem):
        read_joint_field(JointState(**kwargs), field, ["y"])


def test_teardown_watchdog_exits_with_the_decided_code_when_teardown_hangs():
    # A hanging ROS/DDS teardown must end the process with the node's own exit code (not leave
    # it to be killed); a quick teardown leaves no trace.
    code = (
        "import time\n"
        "from lpv_reduction_ros.nodes.runner import teardown_watchdog\n"
        "with teardown_watchdog('demo_node', 0, 5.0):\n"
        "    pass\n"
        "with teardown_watchdog('demo_node', 3, 0.3):\n"
        "    time.sleep(30)\n"
        "print('not reached')\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=20)
    assert p.returncode == 3
    assert "not reached" not in p.stdout
    assert p.stderr.strip() == "demo_node: ROS teardown did not finish within 0.3 s; exiting with code 3 without it"


def test_lockstep_buffer_keeps_the_samples_needed_soonest():
    """One overflow rule for the plant and the controller: when full, the farthest sample ahead is dropped."""
    buf = LockstepBuffer(capacity=3)
    assert all(buf.put(k, k * 10) for k in (5, 7, 6))
    assert buf.put(9, 90) is False and sorted(buf) == [5, 6, 7]  # the new one is the farthest: dropped
    assert buf.put(4, 40) is True and sorted(buf) == [4, 5, 6]   # a nearer one replaces the farthest
    assert buf.put(5, 51) is True and buf[5] == 51 and len(buf) == 3  # an update never drops
    assert buf.dropped == 2
