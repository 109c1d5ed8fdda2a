"""Packaging: package.xml, setup.py entry points, colcon build/test, installed files, and the
rule that the numerical core never imports rclpy."""

from __future__ import annotations

import ast
import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PKG = "lpv_reduction_ros"
PY_VERSION = f"python{sys.version_info.major}.{sys.version_info.minor}"

EXPECTED_CONSOLE_SCRIPTS = {
    "lpv-analyse": "lpv_reduction_ros.tools.analyse:main",
    "lpv-reduce": "lpv_reduction_ros.tools.reduce:main",
    "lpv-synthesise": "lpv_reduction_ros.tools.synthesise:main",
    "lpv-compare-bags": "lpv_reduction_ros.tools.compare_bags:main",
    "lpv-demo": "lpv_reduction_ros.tools.demo:main",
    "reduction_node": "lpv_reduction_ros.nodes.reduction_node:main",
    "plant_node": "lpv_reduction_ros.nodes.plant_node:main",
    "scheduling_node": "lpv_reduction_ros.nodes.scheduling_node:main",
    "controller_node": "lpv_reduction_ros.nodes.controller_node:main",
    "recorder_node": "lpv_reduction_ros.nodes.recorder_node:main",
    "loop_node": "lpv_reduction_ros.nodes.loop_node:main",
}
REQUIRED_DEPENDS = {"rclpy", "std_msgs", "sensor_msgs", "rosgraph_msgs", "builtin_interfaces",
                    "python3-numpy", "python3-scipy", "python3-yaml", "python3-matplotlib"}

COPY_IGNORE = shutil.ignore_patterns(".venv", ".git", "build", "install", "log", "results",
                                     "__pycache__", "*.egg-info", ".pytest_cache", "*.mcap",
                                     "*.db3")


def declared_console_scripts() -> dict[str, str]:
    """console_scripts of setup.py, read with ast (the list is a literal there)."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    entries = ast.literal_eval(value)
                    return {name.strip(): target.strip()
                            for name, target in (e.split("=", 1) for e in entries)}
    raise AssertionError("setup.py declares no console_scripts literal")


def source_config_yamls() -> set[str]:
    return {p.name for p in (REPO / "config").glob("*.yaml")}


def run(cmd, *, cwd=None, env=None, timeout=240) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, timeout=timeout,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def colcon_exe() -> Path:
    exe = Path(sysconfig.get_path("scripts")) / "colcon"
    assert exe.exists(), f"colcon not installed next to {sys.executable} (run scripts/bootstrap)"
    return exe


def colcon_env(ws: Path) -> dict[str, str]:
    # Isolate from user colcon defaults/mixins; AMENT_PREFIX_PATH=venv like a sourced underlay.
    return {**os.environ, "COLCON_HOME": str(ws / ".colcon"), "AMENT_PREFIX_PATH": sys.prefix,
            "PYTHONDONTWRITEBYTECODE": "1"}


# --------------------------------------------------------------------------------------------
# Static checks

def test_package_xml_is_valid_format3_ament_python():
    from catkin_pkg.package import parse_package

    warnings: list[str] = []
    package = parse_package(str(REPO / "package.xml"), warnings=warnings)
    package.validate(warnings=warnings)  # raises InvalidPackage (e.g. on a bad maintainer e-mail)
    assert package.package_format == 3
    assert package.name == PKG
    build_types = [e.content for e in package.exports if e.tagname == "build_type"]
    assert build_types == ["ament_python"]
    assert package.maintainers and all(m.email for m in package.maintainers)
    build = {d.name for d in package.build_depends}
    exec_ = {d.name for d in package.exec_depends}
    assert REQUIRED_DEPENDS <= build and REQUIRED_DEPENDS <= exec_, (build, exec_)
    assert "python3-pytest" in {d.name for d in package.test_depends}
    assert not warnings, warnings


def test_versions_agree():
    xml_version = ET.parse(REPO / "package.xml").getroot().findtext("version").strip()
    init = (REPO / PKG / "__init__.py").read_text()
    match = re.search(r"^__version__\s*=\s*['\"]([^'\"]+)['\"]", init, re.M)
    assert match, "lpv_reduction_ros/__init__.py defines no __version__"
    assert match.group(1) == xml_version


def test_setup_declares_all_entry_points():
    assert declared_console_scripts() == EXPECTED_CONSOLE_SCRIPTS


def test_console_scripts_installed_in_venv_bin():
    """The bootstrap install (editable) is current and put every script in <venv>/bin."""
    dist = importlib.metadata.distribution(PKG)
    installed = {ep.name: ep.value for ep in dist.entry_points if ep.group == "console_scripts"}
    assert installed == declared_console_scripts(), "stale install: run scripts/bootstrap"
    bindir = Path(sysconfig.get_path("scripts"))
    missing = [name for name in installed if not os.access(bindir / name, os.X_OK)]
    assert not missing, f"not executable in {bindir}: {missing}"


def test_resources_find_source_tree_config():
    from lpv_reduction_ros import resources

    search = resources.config_search_path()
    assert search[-1] == REPO / "config"
    assert source_config_yamls(), "config/ holds no *.yaml (the default configs are missing)"
    directory = resources.config_dir()
    assert directory.is_dir()
    assert resources.list_configs() == sorted(p.name for p in directory.glob("*.yaml"))
    for name in resources.list_configs():
        assert resources.config_path(name) == directory / name
    with pytest.raises(FileNotFoundError, match="no_such_config.yaml"):
        resources.config_path("no_such_config.yaml")


def test_core_never_imports_rclpy():
    """Import lpv_reduction_ros.core and every submodule in a fresh interpreter: no rclpy."""
    code = r"""
import importlib, json, pkgutil, sys
import lpv_reduction_ros.core as core
import lpv_reduction_ros.resources
names = ['lpv_reduction_ros.core']
for info in pkgutil.walk_packages(core.__path__, 'lpv_reduction_ros.core.'):
    importlib.import_module(info.name)
    names.append(info.name)
ros = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith(('rclpy.', 'rpyutils',
             'rosidl_', 'std_msgs', 'sensor_msgs')))
print(json.dumps({'modules': names, 'ros': ros}))
"""
    proc = run([sys.executable, "-c", code], cwd=REPO, timeout=120)
    assert proc.returncode == 0, f"importing lpv_reduction_ros.core failed:\n{proc.stdout}"
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["ros"] == [], f"core pulled in ROS modules {result['ros']}"
    assert len(result["modules"]) >= 1


# --------------------------------------------------------------------------------------------
# colcon (the route `ros2 run lpv_reduction_ros <exe>` relies on)

@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """A colcon workspace whose src/ holds a copy of the tree (no venv, build products, bags)."""
    ws = tmp_path_factory.mktemp("colcon_ws")
    shutil.copytree(REPO, ws / "src" / PKG, ignore=COPY_IGNORE, symlinks=True)
    return ws


@pytest.fixture(scope="module")
def colcon_build(workspace) -> Path:
    proc = run([colcon_exe(), "--log-base", workspace / "log", "build",
                "--base-paths", workspace / "src", "--build-base", workspace / "build",
                "--install-base", workspace / "install", "--event-handlers", "console_direct+"],
               cwd=workspace, env=colcon_env(workspace))
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout}"
    return workspace / "install"


@pytest.mark.slow
def test_colcon_lists_ros_ament_python(workspace):
    proc = run([colcon_exe(), "--log-base", os.devnull, "list", "--base-paths", workspace / "src"],
               cwd=workspace, env=colcon_env(workspace), timeout=60)
    assert proc.returncode == 0, proc.stdout
    lines = [line.split("\t") for line in proc.stdout.splitlines() if line.strip()]
    assert [(f[0], f[-1]) for f in lines] == [(PKG, "(ros.ament_python)")], proc.stdout


@pytest.mark.slow
def test_colcon_build_installs_every_executable(colcon_build):
    libdir = colcon_build / PKG / "lib" / PKG
    for name in declared_console_scripts():
        exe = libdir / name
        assert exe.is_file(), f"{exe} missing; {libdir} holds {sorted(os.listdir(libdir))}"
        assert os.access(exe, os.X_OK), f"{exe} is not executable"
        first_line = exe.read_text().splitlines()[0]
        assert first_line.startswith("#!") and "python" in first_line, first_line


@pytest.mark.slow
def test_colcon_build_installs_entry_point_modules(colcon_build):
    """Each entry point's module is in the installed package. find_packages() skips a directory
    without __init__.py, so a missing one breaks `ros2 run` while the editable venv still works."""
    site = colcon_build / PKG / "lib" / PY_VERSION / "site-packages"
    problems = []
    for name, target in declared_console_scripts().items():
        parts = target.split(":")[0].split(".")
        rel = Path(*parts).with_suffix(".py")
        if not (REPO / rel).is_file() and (REPO / Path(*parts) / "__init__.py").is_file():
            rel = Path(*parts) / "__init__.py"  # the entry point's module is a package (tools/demo/)
        if (site / rel).is_file():
            continue
        if not (REPO / rel).is_file():
            problems.append(f"{name}: {rel} does not exist in the source tree")
        else:
            no_init = [str(Path(*parts[:i]) / "__init__.py") for i in range(1, len(parts))
                       if not (REPO / Path(*parts[:i]) / "__init__.py").is_file()]
            problems.append(f"{name}: {rel} not installed (missing {', '.join(no_init) or '?'})")
    assert not problems, "\n".join(problems)


@pytest.mark.slow
def test_colcon_build_installs_share_files(colcon_build):
    prefix = colcon_build / PKG
    share = prefix / "share" / PKG
    assert (share / "package.xml").read_text() == (REPO / "package.xml").read_text()
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / PKG).is_file()
    installed_yaml = {p.name for p in (share / "config").glob("*.yaml")}
    assert installed_yaml == source_config_yamls()
    site = prefix / "lib" / PY_VERSION / "site-packages" / PKG
    assert (site / "__init__.py").is_file() and (site / "resources.py").is_file()


@pytest.mark.slow
def test_sourced_install_uses_installed_package_and_share_config(colcon_build, tmp_path):
    """`source install/setup.bash`, then the package and its config come from install/."""
    code = ("import json, lpv_reduction_ros, lpv_reduction_ros.resources as r; "
            "print(json.dumps([lpv_reduction_ros.__file__, str(r.config_dir())]))")
    script = 'set +u; . "$1/setup.bash"; set -u; exec "$2" -c "$3"'
    env = {k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH", "PYTHONPATH")}
    proc = run(["bash", "-c", script, "_", colcon_build, sys.executable, code], cwd=tmp_path,
               env=env, timeout=60)
    assert proc.returncode == 0, proc.stdout
    module_file, config = json.loads(proc.stdout.strip().splitlines()[-1])
    assert Path(module_file).is_relative_to(colcon_build), module_file
    assert Path(config) == colcon_build / PKG / "share" / PKG / "config"


@pytest.mark.slow
def test_colcon_test_runs_pytest(colcon_build, workspace):
    """`colcon test` finds the [test] extra and runs pytest (one quick test of this file only, so
    the suite does not run itself recursively and other files' state does not matter)."""
    proc = run([colcon_exe(), "--log-base", workspace / "log", "test",
                "--base-paths", workspace / "src", "--build-base", workspace / "build",
                "--install-base", workspace / "install", "--return-code-on-test-failure",
                "--event-handlers", "console_direct+",
                "--pytest-args", "test/test_packaging.py", "-p", "no:cacheprovider",
                "-k", "test_package_xml_is_valid_format3_ament_python"],
               cwd=workspace, env=colcon_env(workspace))
    assert proc.returncode == 0, f"colcon test failed:\n{proc.stdout}"
    results = list((workspace / "build" / PKG).rglob("pytest.xml"))
    assert results, f"no pytest.xml under build/{PKG}:\n{proc.stdout}"
    suite = ET.parse(results[0]).getroot()
    suite = suite if suite.tag == "testsuite" else suite.find("testsuite")
    assert int(suite.get("tests")) - int(suite.get("skipped", 0)) >= 1, proc.stdout
    assert int(suite.get("failures")) == 0 and int(suite.get("errors")) == 0, proc.stdout
