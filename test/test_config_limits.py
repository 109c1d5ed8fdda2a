"""The strict config boundary (core/config_limits.py) and the tools' early checks (issue 13, defects 9, 12, 13).

Every check here must happen before any computation: the tools run with a design workflow whose
computing methods fail the test, so a check found only after the optimisation is a failure.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from lpv_reduction_ros.core.config_limits import check_output_name, parse_config_text, read_config_file
from lpv_reduction_ros.core.errors import ConfigError
from lpv_reduction_ros.core.results import atomic_result_folder, check_output_folder, clean_stale_folders
from lpv_reduction_ros.core.workflow import DesignWorkflow
from lpv_reduction_ros.tools import reduce as reduce_tool
from lpv_reduction_ros.tools import synthesise

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "config"


@pytest.mark.parametrize("text, needle", [
    ("a: 1\na: 2\n", "line 2: duplicate key 'a'"),
    ("a: &x [1, 2]\nb: *x\n", "anchors (&x) are not allowed"),
    ("a: .nan\n", "a: NaN is not a value"),
    ("a: " + "9" * 400 + "\n", "a: integer of 400 digits is out of range"),
    ("a: " + "[" * 40 + "]" * 40 + "\n", "nested deeper than the limit of 16"),
    ("a: 2001-01-01\n", "a: unsupported value of type date"),
    ("{1: 2}\n", "keys must be strings"),
    ("a: !!python/object/apply:os.system [ls]\n", "malformed YAML"),
    (b"a: \xff\n", "not UTF-8 text"),
    ("a: '" + "x" * 5000 + "'\n", "longer than 4096 characters"),
])
def test_strict_yaml_rejects_with_the_field(text, needle):
    with pytest.raises(ConfigError, match=None) as err:
        parse_config_text(text, what="cfg")
    assert str(err.value).startswith("cfg: ") and needle in str(err.value), str(err.value)


def test_a_large_file_is_refused_before_it_is_read(tmp_path):
    big = tmp_path / "big.yaml"
    big.write_bytes(b"# " + b"x" * (2 ** 20 + 10))
    with pytest.raises(ConfigError, match="exceed the limit of 1048576 bytes"):
        read_config_file(big)
    with pytest.raises(ConfigError, match="file not found"):
        read_config_file(tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match="is a folder"):
        read_config_file(tmp_path)


def _dup(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_every_config_loader_rejects_duplicate_keys(tmp_path):
    """Each loader of the package reads strictly (PyYAML kept the last of two keys everywhere)."""
    from lpv_reduction_ros.core.control_design import load_synthesis_settings
    from lpv_reduction_ros.core.reduction.config import load_reduction_config
    from lpv_reduction_ros.nodes.runner import check_parameter_files
    from lpv_reduction_ros.tools.demo.settings import load_demo_settings, node_parameters

    red = _dup(tmp_path, "red.yaml", "reduction: {order: 2}\nreduction: {order: 3}\n")
    with pytest.raises(ConfigError, match="duplicate key 'reduction'"):
        load_reduction_config(red)
    mask = _dup(tmp_path, "mask.yaml", "order: 2\norder: 2\n")
    with pytest.raises(ConfigError, match="duplicate key 'order'"):
        load_reduction_config(_dup(tmp_path, "red2.yaml", f"reduction: {{order: 2, structure: {mask}}}\n"))
    syn = _dup(tmp_path, "syn.yaml", "synthesis: {backoff: 1.05, backoff: 1.2}\n")
    with pytest.raises(ConfigError, match="duplicate key 'backoff'"):
        load_synthesis_settings(syn)
    with pytest.raises(ConfigError, match="duplicate key 'backoff'"):
        synthesise.load_config(syn)
    demo = _dup(tmp_path, "demo.yaml", "quick: {frozen_points: 11}\nquick: {frozen_points: 12}\n")
    with pytest.raises(ConfigError, match="duplicate key 'quick'"):
        load_demo_settings(demo, variant="quick")
    params = _dup(tmp_path, "params.yaml", "plant_node:\n  ros__parameters:\n    n_steps: 5\n    n_steps: 6\n")
    with pytest.raises(ConfigError, match="duplicate key 'n_steps'"):
        node_parameters(params, "plant_node")
    with pytest.raises(ConfigError, match="duplicate key 'n_steps'"):
        check_parameter_files(["--ros-args", "--params-file", str(params)])
    with pytest.raises(ConfigError, match="expected a mapping with 'ros__parameters'"):
        check_parameter_files(["--params-file", str(_dup(tmp_path, "p2.yaml", "plant_node: 3\n"))])
    check_parameter_files(["--params-file", str(CONFIG / "plant.yaml")])  # the bundled files pass


@pytest.mark.parametrize("name", ["../../x", "/tmp/abs", "a/b", ".hidden", "", "-x", "x" * 101, 5, "K\nred"])
def test_output_names_stay_inside_the_output_folder(name):
    with pytest.raises(ConfigError, match="controllers: .* is not a valid name"):
        check_output_name(name, "controllers")


@pytest.fixture
def no_computation(monkeypatch):
    """Every computing step of the workflow fails the test: what is checked here is checked before."""
    def computing(self, *args, **kwargs):
        raise AssertionError("a computation started before the configuration was checked")

    for method in ("reduce", "synthesise", "evaluate"):
        monkeypatch.setattr(DesignWorkflow, method, computing)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "Traceback" not in err[0], err
    return err[0]


REDUCTION = "model: {benchmark: {n_masses: 4}}\nreduction: {order: 2%s}\n"


@pytest.mark.parametrize("extra, needle", [
    (", tol: .inf", "reduction: tol: must be a number in (0, 1)"),
    (", seed: -1", "reduction: seed: must be an integer in 0..4294967295, got -1"),
    (", tol: .nan", "reduction.tol: NaN is not a value"),
    (", maxit: true", "reduction.maxit: expected an integer, got True"),
    (", frozen_points: 100000000", "frozen_points: must be an integer in 2..2000, got 100000000"),
    (", maxit: 3, maxit: 4", "duplicate key 'maxit'"),
    (", speed: 3", "unknown keys ['speed']"),
])
def test_lpv_reduce_checks_every_value_before_optimising(tmp_path, no_computation, capsys, extra, needle):
    cfg = tmp_path / "r.yaml"
    cfg.write_text(REDUCTION % extra)
    assert reduce_tool.main([str(cfg), "--out", str(tmp_path / "out"), "--no-cache"]) == 2
    line = _one_error_line(capsys)
    assert needle in line, line
    assert not (tmp_path / "out").exists()


def test_lpv_reduce_checks_output_and_cache_folders_before_optimising(tmp_path, no_computation, capsys):
    cfg = tmp_path / "r.yaml"
    cfg.write_text(REDUCTION % "")
    blocker = tmp_path / "file"
    blocker.write_text("a regular file\n")
    assert reduce_tool.main([str(cfg), "--out", str(blocker / "out"), "--no-cache"]) == 2
    assert f"--out: {blocker} is not a folder" in _one_error_line(capsys)
    assert reduce_tool.main([str(cfg), "--out", str(blocker), "--overwrite", "--no-cache"]) == 2
    assert "exists and is not a folder" in _one_error_line(capsys)
    assert reduce_tool.main([str(cfg), "--out", str(tmp_path / "out"), "--cache-dir", str(blocker / "c")]) == 2
    assert f"--cache-dir: {blocker} is not a folder" in _one_error_line(capsys)
    if os.geteuid() != 0:  # root writes into read-only folders
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o555)
        assert reduce_tool.main([str(cfg), "--out", str(ro / "out"), "--no-cache"]) == 2
        assert "permission denied" in _one_error_line(capsys)


def _synthesis_config(tmp_path: Path, controllers: str, evaluation: str = "", plant: str = "{benchmark: {n_masses: 3}}") -> Path:
    cfg = tmp_path / "syn.yaml"
    red = tmp_path / "red.yaml"
    red.write_text("model: {benchmark: {n_masses: 3}}\nreduction: {order: 2, maxit: 2}\n")
    cfg.write_text(f"plant: {plant}\ncontrollers: {controllers}\n" + (f"evaluation: {evaluation}\n" if evaluation else ""))
    return cfg


@pytest.mark.parametrize("controllers, evaluation, plant, needle", [
    ("{'../../escaped': {design_model: full}}", "", None, "config controllers: '../../escaped' is not a valid name"),
    ("{/tmp/abs_K: {design_model: full}}", "", None, "config controllers: '/tmp/abs_K' is not a valid name"),
    ("{K_red: {design_model: {reduction: red.yaml}}, K_bt: {design_model: {balanced_truncation: {order: 0}}}}", "", None,
     "controllers.K_bt.design_model.balanced_truncation.order: expected an integer in 1..5"),
    ("{K: {design_model: full}}", "{omega: {a: 1}}", None, "evaluation.omega: expected [lo, hi, n]"),
    ("{K: {design_model: full}}", "{omega: [1.0e-3, 1.0e+2, 1000000000]}", None, "omega: need 0 < lo < hi (finite) and 2 <= n <= 10000"),
    ("{K: {design_model: full}}", "{omega: [1.0, .inf, 10]}", None, "omega: need 0 < lo < hi (finite)"),
    ("{K: {design_model: full}}", "{plot_rho: []}", None, "plot_rho must be 1 to 101 normalised values"),
    ("{K: {design_model: full}}", "{plot_rho: [.nan]}", None, "plot_rho[0]: NaN is not a value"),
    ("{K: {design_model: full}}", "{plot_rho: 0.5}", None, "plot_rho: expected a list"),
    ("{K: {design_model: full}}", "", "{benchmark: {n_masses: 100000}}", "n_masses must be at most 500"),
])
def test_lpv_synthesise_checks_every_value_before_designing(tmp_path, no_computation, capsys, controllers, evaluation, plant,
                                                            needle):
    cfg = _synthesis_config(tmp_path, controllers, evaluation, **({} if plant is None else {"plant": plant}))
    out = tmp_path / "deep" / "out"
    assert synthesise.main([str(cfg), "--out", str(out), "--no-cache"]) == 2
    line = _one_error_line(capsys)
    assert needle in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["red.yaml", "syn.yaml"]
    assert not Path("/tmp/abs_K.json").exists()


def test_stale_temporary_folders_of_killed_writers_are_removed(tmp_path):
    """A writer killed inside its result folder leaves ``.out.tmp-<pid>-*``; the next writer removes it."""
    code = ("import os, signal, sys; from lpv_reduction_ros.core.results import atomic_result_folder\n"
            "with atomic_result_folder(sys.argv[1]) as tmp:\n"
            "    (tmp / 'half.json').write_text('{')\n"
            "    os.kill(os.getpid(), signal.SIGKILL)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "out")])
    assert proc.wait(timeout=60) == -signal.SIGKILL
    left = [p.name for p in tmp_path.iterdir()]
    assert len(left) == 1 and left[0].startswith(f".out.tmp-{proc.pid}-"), left
    # a live writer's folder (this process) and other names are kept
    mine = tmp_path / f".out.tmp-{os.getpid()}-00aa"
    mine.mkdir()
    other = tmp_path / f".other.tmp-{proc.pid}-00bb"
    other.mkdir()
    check_output_folder(tmp_path / "out", overwrite=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([mine.name, other.name])
    assert clean_stale_folders(tmp_path / "other") == [other]


def test_overwrite_never_leaves_a_window_without_the_folder(tmp_path, monkeypatch):
    """Replacing a result folder: a crash between two renames left no folder; the exchange is one step."""
    import lpv_reduction_ros.core.results as results

    out = tmp_path / "out"
    with atomic_result_folder(out) as tmp:
        (tmp / "v").write_text("1")
    real_replace = os.replace
    calls = []

    def crash_on_second_rename(src, dst):
        calls.append((src, dst))
        if len(calls) == 2:
            raise OSError("killed between the renames")
        real_replace(src, dst)

    monkeypatch.setattr(results.os, "replace", crash_on_second_rename)
    with atomic_result_folder(out, overwrite=True) as tmp:
        (tmp / "v").write_text("2")
    assert (out / "v").read_text() == "2" and [p.name for p in tmp_path.iterdir()] == ["out"]
    # where the exchange is not available, rename aside / rename in / remove is the fallback
    monkeypatch.setattr(results.os, "replace", real_replace)
    monkeypatch.setattr(results, "exchange_paths", lambda a, b: False)
    with atomic_result_folder(out, overwrite=True) as tmp:
        (tmp / "v").write_text("3")
    assert (out / "v").read_text() == "3" and [p.name for p in tmp_path.iterdir()] == ["out"]


@pytest.mark.parametrize("change, needle", [
    ({"frozen_points": 100000000}, "quick.frozen_points: expected an integer in [2, 2000], got 100000000"),
    ({"figures": {"omega": {"a": 1}}}, "quick.figures.omega: expected [lo, hi, n]"),
    ({"evaluation": [1]}, "quick.evaluation: expected a mapping, got list"),
    ({"benchmark": {"n_masses": 100000}}, "n_masses must be at most 500"),
    ({"ros_loops": {"n_steps": 10 ** 12}}, "quick.ros_loops.n_steps: expected an integer in [10, 1e+07]"),
])
def test_demo_settings_reject_values_beyond_the_limits(tmp_path, change, needle):
    import yaml

    from lpv_reduction_ros.tools.demo.settings import load_demo_settings

    quick = yaml.safe_load((CONFIG / "demo.yaml").read_text())["quick"]
    path = tmp_path / "demo.yaml"
    path.write_text(yaml.safe_dump({"quick": {**quick, **change}}))
    with pytest.raises(ConfigError) as err:
        load_demo_settings(path, variant="quick")
    assert needle in str(err.value), str(err.value)
