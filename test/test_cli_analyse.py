"""``lpv-analyse`` (python -m lpv_reduction_ros.tools.analyse): JSON/text output and error exits."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lpv_reduction_ros.core import LFTSystem, mass_spring_damper, save_system
from lpv_reduction_ros.core.analysis import certified_l2_bound, frozen_hinf_grid
from lpv_reduction_ros.tools import analyse
from lpv_reduction_ros.tools.cli_common import run_cli

REPO = Path(__file__).resolve().parent.parent


def run_tool(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run([sys.executable, "-m", "lpv_reduction_ros.tools.analyse", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def three_masses():
    G = mass_spring_damper(n_masses=3)
    return G, certified_l2_bound(G).gamma, frozen_hinf_grid(G, points_per_parameter=21)


def check_report(report: dict, gamma: float, frozen) -> None:
    assert report["tool"] == "lpv-analyse"
    cb, fl = report["certified_bound"], report["frozen_lower_bound"]
    assert cb["gamma"] == pytest.approx(gamma, rel=1e-6)
    assert cb["max_eigenvalue"] < 0 and cb["margin"] > 0
    assert cb["solver"]["status"] == "optimal" and cb["solver"]["iterations"] > 0
    assert cb["lmi_size"] == 6 + 3 + 1 + 1 and cb["merged_block_sizes"] == [3]
    assert cb["n_variables"] == 21 + 6 + 3 + 1
    assert fl["max"] == pytest.approx(frozen.max, rel=1e-9)
    assert fl["argmax"] == {"rho_1": float(frozen.argmax[0])}
    assert fl["n_points"] == 21 and np.isfinite(fl["peak_frequency"])
    assert cb["gamma"] >= fl["max"]
    assert report["gap_ratio"] == pytest.approx(cb["gamma"] / fl["max"])
    tv = report["time_varying_lower_bound"]
    assert fl["max"] <= tv["lower_bound"] <= cb["gamma"] and 0.97 * fl["max"] <= tv["simulated_gain"] <= cb["gamma"]
    assert report["tightness_ratio"] == pytest.approx(cb["gamma"] / tv["lower_bound"])
    for key in ("build_model", "certified_bound", "solver", "frozen_grid", "total"):
        assert report["timings"][key] >= 0.0
    assert report["model"]["nx"] == 6 and report["model"]["blocks"] == [{"parameter": "rho_1", "size": 3}]


def test_json_output_of_small_benchmark(three_masses, tmp_path):
    _, gamma, frozen = three_masses
    out = tmp_path / "res" / "bound.json"
    proc = run_tool("--json", "--n-masses", "3", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    report = json.loads(proc.stdout)  # nothing but the JSON on stdout
    check_report(report, gamma, frozen)
    assert report["model"]["source"] == "benchmark"
    assert report["model"]["benchmark"]["n_masses"] == 3 and report["model"]["benchmark"]["coupling"] == "paper"
    assert json.loads(out.read_text()) == report
    assert sorted(p.name for p in out.parent.iterdir()) == ["bound.json"]


def test_text_output_and_model_document(three_masses, tmp_path, capsys):
    G, gamma, frozen = three_masses
    path = save_system(tmp_path / "g3.json", G, name="chain3")
    assert analyse.main(["--model", str(path)]) == 0
    text = capsys.readouterr().out
    assert f"certified L2 bound:      {gamma:.6f}" in text
    assert f"frozen-grid lower bound: {frozen.max:.6f} at rho_1=-1" in text
    assert f"document {path} (kind plant, name chain3)" in text
    assert analyse.main(["--model", str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    check_report(report, gamma, frozen)
    assert report["model"]["source"] == "document" and report["model"]["file"] == str(path)


def test_benchmark_options_reach_the_model(capsys):
    assert analyse.main(["--json", "--n-masses", "3", "--n-rho", "2", "--coupling", "symmetric", "--mass", "2",
                         "--damping", "0.5", "--k0", "1", "--k-rho", "0.25", "--rho-range", "0", "2",
                         "--grid-points", "3", "--no-time-varying"]) == 0  # (its lower bound: 9 of the 10 s)
    report = json.loads(capsys.readouterr().out)
    spec = report["model"]["benchmark"]
    assert spec == {"n_masses": 3, "n_rho": 2, "mass": 2.0, "damping": 0.5, "k0": 1.0, "k_rho": 0.25,
                    "rho_lo": 0.0, "rho_hi": 2.0, "coupling": "symmetric"}
    G = mass_spring_damper(n_masses=3, n_rho=2, coupling="symmetric", mass=2.0, damping=0.5, k0=1.0, k_rho=0.25,
                           rho_lo=0.0, rho_hi=2.0)
    assert report["certified_bound"]["gamma"] == pytest.approx(certified_l2_bound(G).gamma, rel=1e-6)
    assert report["frozen_lower_bound"]["n_points"] == 9
    assert set(report["frozen_lower_bound"]["argmax"]) == {"rho_1", "rho_2"}


def _unstable_document(tmp_path: Path) -> Path:
    G = LFTSystem.from_lti([[0.1]], [[1.0]], [[1.0]], [[0.0]])
    return save_system(tmp_path / "unstable.json", G)


def _malformed_document(tmp_path: Path) -> Path:
    path = save_system(tmp_path / "bad.json", mass_spring_damper(n_masses=2))
    data = json.loads(path.read_text())
    data["matrices"]["A"][0] = data["matrices"]["A"][0][:-1]
    path.write_text(json.dumps(data))
    return path


ERROR_CASES = [
    ("missing file", lambda tmp: ["--model", str(tmp / "none.json")], "document file not found"),
    ("malformed document", lambda tmp: ["--model", str(_malformed_document(tmp))], "matrices.A: row 0"),
    ("not JSON", lambda tmp: ["--model", str(tmp)], "cannot be read"),
    ("unstable model", lambda tmp: ["--model", str(_unstable_document(tmp))], "unstable"),
    ("one mass", lambda tmp: ["--n-masses", "1"], "n_masses must be at least 2"),
    ("bad n_rho", lambda tmp: ["--n-masses", "3", "--n-rho", "4"], "n_rho must be in 1..n_masses=3"),
    ("empty range", lambda tmp: ["--rho-range", "1", "-1"], "rho_lo < rho_hi"),
    ("nan mass", lambda tmp: ["--mass", "nan"], "mass must be a finite number"),
    ("bad coupling", lambda tmp: ["--coupling", "ring"], "argument --coupling: invalid choice"),
    ("not an integer", lambda tmp: ["--n-masses", "three"], "argument --n-masses: invalid int value"),
    ("unknown option", lambda tmp: ["--frobnicate"], "unrecognized arguments: --frobnicate"),
    ("model and benchmark", lambda tmp: ["--model", "x.json", "--n-masses", "3"], "cannot be combined"),
    ("grid too small", lambda tmp: ["--n-masses", "2", "--grid-points", "1"], "--grid-points must be at least 2"),
    ("out into a file", lambda tmp: ["--n-masses", "2", "--grid-points", "2", "--out",
                                     str(_unstable_document(tmp) / "x.json")], "error"),
]


def check_one_line_error(code: int, stdout: str, stderr: str, message: str) -> None:
    assert code == 2, (stdout, stderr)
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: ") and message in lines[0], lines[0]
    assert stdout == ""


@pytest.mark.parametrize("label, make_args, message", ERROR_CASES, ids=[c[0] for c in ERROR_CASES])
def test_bad_input_exits_with_one_line_error(label, make_args, message, tmp_path, capsys):
    code = analyse.main([*make_args(tmp_path), "--json"])
    out = capsys.readouterr()
    check_one_line_error(code, out.out, out.err, message)


# the same in a real process (interpreter exit code, nothing else on the streams)
@pytest.mark.parametrize("label", ["missing file", "one mass", "bad coupling"])
def test_bad_input_in_a_process(label, tmp_path):
    _, make_args, message = next(c for c in ERROR_CASES if c[0] == label)
    proc = run_tool(*make_args(tmp_path), "--json")
    check_one_line_error(proc.returncode, proc.stdout, proc.stderr, message)


def test_help_exits_zero(capsys):
    with pytest.raises(SystemExit) as info:
        analyse.main(["--help"])
    assert info.value.code == 0
    assert "--n-masses" in capsys.readouterr().out


def test_run_cli_maps_expected_errors_only(capsys):
    import yaml

    from lpv_reduction_ros.core.errors import SolverError

    def raiser(exc):
        def body(argv):
            raise exc
        return body

    assert run_cli(raiser(SolverError("solver\nfailed"))) == 2
    assert capsys.readouterr().err == "error: solver failed\n"
    assert run_cli(raiser(FileNotFoundError(2, "No such file", "x.yaml"))) == 2
    assert "error: [Errno 2] No such file: 'x.yaml'" in capsys.readouterr().err
    assert run_cli(raiser(yaml.YAMLError("bad yaml"))) == 2
    assert capsys.readouterr().err == "error: bad yaml\n"
    assert run_cli(lambda argv: 0) == 0
    assert run_cli(lambda argv: 3) == 3
    # a bug is not an expected error: it keeps its traceback
    with pytest.raises(ZeroDivisionError):
        run_cli(raiser(ZeroDivisionError("bug")))


def test_sampled_grid_includes_the_diagonal(capsys):
    """With more parameters than the product grid allows, the all-equal points are still
    evaluated: the chain's worst frozen model (every spring softest) equals the n_rho = 1 one."""
    one = frozen_hinf_grid(mass_spring_damper(n_masses=3), points_per_parameter=5)
    assert analyse.main(["--json", "--n-masses", "3", "--n-rho", "3", "--grid-points", "5",
                         "--max-grid-points", "20"]) == 0
    fl = json.loads(capsys.readouterr().out)["frozen_lower_bound"]
    assert fl["n_points"] == 25 and fl["grid"].startswith("diagonal")
    assert fl["max"] == pytest.approx(one.max, rel=1e-9)
    assert fl["argmax"] == {"rho_1": -1.0, "rho_2": -1.0, "rho_3": -1.0}
