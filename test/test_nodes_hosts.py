"""Several hosts: plant and controller in two network namespaces joined by a veth pair.

Namespace A runs ``loop_node`` with recorder, scheduling and plant; namespace B a ``controller_node``.
Each namespace has only its loopback and its end of the veth pair, and Fast DDS is limited to UDPv4
on the veth address (a FASTRTPS_DEFAULT_PROFILES_FILE profile without the built-in transports, so no
shared memory between the two "hosts"); discovery is multicast over that link
(ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET). The recorded loop equals the offline simulation exactly, and
the veth counters show that the loop's traffic crossed the link. The test creates and removes the
namespaces (root); where they cannot be created it is skipped with the reason.
"""

from __future__ import annotations

import os
import shutil
import subprocess

import numpy as np
import pytest

from lpv_reduction_ros import ros_processes as rosproc
from lpv_reduction_ros.core.loop_runs import load_loop_run
from lpv_reduction_ros.core.benchmark import mass_spring_damper
from nodes_helpers import CONFIG, controller_text, loop_reference, node_module, test_controllers

pytestmark = [pytest.mark.ros, pytest.mark.timeout(150)]

N_STEPS = 300
PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>veth_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>{address}</address></interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="veth_only" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>veth_udp</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=20)


def _counters(ns: str, dev: str) -> tuple[int, int]:
    out = subprocess.run(["ip", "netns", "exec", ns, "cat", f"/sys/class/net/{dev}/statistics/rx_bytes",
                          f"/sys/class/net/{dev}/statistics/tx_bytes"], check=True, capture_output=True, text=True).stdout
    rx, tx = (int(v) for v in out.split())
    return rx, tx


@pytest.fixture
def two_hosts():
    """Namespaces ``(a, b)`` with veth ends ``(dev_a, dev_b)`` at 10.214.x.1 / 10.214.x.2; removed afterwards."""
    if shutil.which("ip") is None:
        pytest.skip("network namespaces: the ip command (iproute2) is not installed")
    tag = f"{os.getpid() % 100000}"
    a, b, dev_a, dev_b = f"lpv{tag}a", f"lpv{tag}b", f"lpv{tag}va", f"lpv{tag}vb"
    net = f"10.214.{os.getpid() % 250}"
    try:
        _ip("netns", "add", a)
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"network namespaces cannot be created here ({exc.stderr.strip() or exc}); needs root or CAP_SYS_ADMIN")
    try:
        _ip("netns", "add", b)
        _ip("link", "add", dev_a, "type", "veth", "peer", "name", dev_b)
        for ns, dev, host in ((a, dev_a, 1), (b, dev_b, 2)):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{net}.{host}/30", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)  # DDS discovery multicast over the link
        yield (a, dev_a, f"{net}.1"), (b, dev_b, f"{net}.2")
    finally:
        for ns in (a, b):  # removing a namespace removes its veth end, and with it the pair
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)


def test_loop_across_two_network_namespaces_equals_the_offline_simulation(two_hosts, tmp_path, ros_domain_id, start_node):
    (ns_a, dev_a, addr_a), (ns_b, _, addr_b) = two_hosts
    plant = mass_spring_damper()
    K = test_controllers(plant)["reduced"]
    doc = tmp_path / "K.json"
    doc.write_text(controller_text(K, "reduced"))
    envs = {}
    for ns, addr in ((ns_a, addr_a), (ns_b, addr_b)):
        profile = tmp_path / f"fastdds-{ns}.xml"
        profile.write_text(PROFILE.format(address=addr))
        envs[ns] = {**rosproc.make_ros_env(ros_domain_id, tmp_path / f"roslog-{ns}"),
                    "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile)}
    rx0, tx0 = _counters(ns_a, dev_a)
    bag = tmp_path / "bag"
    controller = start_node(["ip", "netns", "exec", ns_b, *rosproc.module_command(
        node_module("controller_node"), "--ros-args", "--params-file", str(CONFIG / "reduced.yaml"),
        "-p", f"controller_files:=[{doc}]")], env=envs[ns_b])
    rosproc.wait_for_output(controller, "controller loaded from", timeout=30)
    # the loop side: recorder, scheduling and plant composed; the plant subscribes /lpv/control over DDS
    loop = start_node(["ip", "netns", "exec", ns_a, *rosproc.module_command(
        node_module("loop_node"), "--ros-args", "--params-file", str(CONFIG / "plant.yaml"), "--params-file",
        str(CONFIG / "scheduling.yaml"), "-p", "loop_node:nodes:=[recorder_node, scheduling_node, plant_node]",
        "-p", f"recorder_node:output:={bag}", "-p", f"plant_node:n_steps:={N_STEPS}",
        "-p", "plant_node:wait_for_subscribers:=2")], env=envs[ns_a])
    assert loop.wait(timeout=100) == 0, loop.output() + "\n--- controller:\n" + controller.output()
    assert controller.stop() == 0, controller.output()
    rx, tx = _counters(ns_a, dev_a)
    run = load_loop_run(bag)
    sim = loop_reference(plant, K, N_STEPS)
    assert run.t.size == N_STEPS
    assert float(np.max(np.abs(run.y - sim.y[:, 0]))) == 0.0
    assert float(np.max(np.abs(run.u - sim.u[:, 0]))) == 0.0
    assert np.max(np.abs(sim.y)) > 0.1
    # every sample's measurement and scheduling went out over the veth, every control came back over it
    assert tx - tx0 > N_STEPS * 100 and rx - rx0 > N_STEPS * 60, (rx - rx0, tx - tx0)
