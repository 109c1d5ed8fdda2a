"""Shared fixtures. Helpers for child ROS processes: lpv_reduction_ros.ros_processes (imported as rosproc)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lpv_reduction_ros import ros_processes as rosproc  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The source tree (the directory holding package.xml)."""
    return REPO_ROOT


@pytest.fixture(scope="session", autouse=True)
def _ros_defaults_for_this_process(tmp_path_factory):
    """Keep in-process rclpy (if a test uses it) on localhost and out of ~/.ros/log."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_LOG_DIR", str(tmp_path_factory.mktemp("roslog-session")))
    # One result cache for the session (never the user's ~/.cache): every entry point, in-process or
    # a child process, finds the entries another one stored.
    os.environ["LPV_REDUCTION_ROS_CACHE"] = str(tmp_path_factory.mktemp("result-cache"))
    yield


@pytest.fixture
def ros_domain_id() -> int:
    """A ROS_DOMAIN_ID (1..100) held exclusively for this test (also across pytest processes).

    For in-process nodes: ``rclpy.init(context=ctx, domain_id=ros_domain_id)``.
    """
    lease = rosproc.acquire_domain_id()
    try:
        yield lease.domain_id
    finally:
        lease.release()


@pytest.fixture
def ros_env(tmp_path, ros_domain_id) -> dict[str, str]:
    """Environment for child ROS processes: ``{**os.environ, ROS_DOMAIN_ID (unique),
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, ROS_LOG_DIR=tmp_path/'roslog',
    AMENT_PREFIX_PATH=sys.prefix, PYTHONUNBUFFERED=1}``."""
    return rosproc.make_ros_env(ros_domain_id, tmp_path / "roslog")


@pytest.fixture
def start_node(ros_env):
    """``start_node(args, env=ros_env, **kw) -> rosproc.NodeProcess``; every process started
    is stopped at teardown (SIGINT, wait, SIGTERM, SIGKILL). Logs are in ROS_LOG_DIR."""
    group = rosproc.NodeGroup(default_env=ros_env)
    try:
        yield group.start
    finally:
        group.stop_all()
