"""lpv-compare-bags: metrics and differences equal direct computations; bad input fails cleanly."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from lpv_reduction_ros.core.metrics import step_metrics
from lpv_reduction_ros.tools.compare_bags import main
from test_bags import synthetic_loop, write_loop_bag

FILES = {"metrics.json", "metrics.csv", "differences.csv", "metrics.md", "y.png", "u.png", "error.png", "rho.png"}


def run_cli(*args):
    """The CLI in a child process, as a user runs it (exit code, stdout, stderr)."""
    proc = subprocess.run([sys.executable, "-m", "lpv_reduction_ros.tools.compare_bags", *map(str, args)],
                          capture_output=True, text=True, timeout=120)
    return proc.returncode, proc.stdout, proc.stderr


def leftovers(directory):
    return sorted(p.name for p in directory.iterdir() if p.name.startswith("."))


def test_bag_compared_with_itself_has_zero_differences(tmp_path):
    bag = write_loop_bag(tmp_path / "bag", synthetic_loop())
    out = tmp_path / "cmp"
    assert main([str(bag), str(bag), "--labels", "first", "second", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == FILES
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["format"] == "lpv-bag-comparison" and doc["version"] == 1
    assert [r["label"] for r in doc["runs"]] == ["first", "second"]
    assert doc["runs"][0]["metrics"] == doc["runs"][1]["metrics"]
    (pair,) = doc["differences"]
    assert (pair["a"], pair["b"], pair["n_common"]) == ("first", "second", 300)
    assert pair["rms_y"] == pair["max_y"] == pair["rms_u"] == pair["max_u"] == 0.0
    assert sorted(doc["figures"]) == ["error.png", "rho.png", "u.png", "y.png"]
    for name in doc["figures"]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert leftovers(tmp_path) == []


def test_two_runs_give_the_directly_computed_metrics(tmp_path):
    """Two different 'controllers' (different lag and gain): every number equals the direct one."""
    run_a = synthetic_loop(tau=0.08, gain=1.0)
    run_b = synthetic_loop(tau=0.15, gain=0.97, offset=0.0)
    bag_a = write_loop_bag(tmp_path / "a", run_a)
    bag_b = write_loop_bag(tmp_path / "b", run_b, storage="sqlite3")
    out = tmp_path / "cmp"
    assert main([str(bag_a), str(bag_b), "--labels", "K", "K_red", "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    for entry, run in zip(doc["runs"], (run_a, run_b)):
        expected = step_metrics(run["t"], run["y"], run["r"], run["u"]).to_dict()
        for key, value in expected.items():
            assert entry["metrics"][key] == pytest.approx(value, rel=1e-6, abs=1e-9), key
    # Differences by plain numpy on the (identical) sample grid.
    dy, du = run_b["y"] - run_a["y"], run_b["u"] - run_a["u"]
    (pair,) = doc["differences"]
    assert pair["rms_y"] == pytest.approx(np.sqrt(np.mean(dy ** 2)), rel=1e-12)
    assert pair["max_y"] == pytest.approx(np.max(np.abs(dy)), rel=1e-12)
    assert pair["rms_u"] == pytest.approx(np.sqrt(np.mean(du ** 2)), rel=1e-12)
    assert pair["max_u"] == pytest.approx(np.max(np.abs(du)), rel=1e-12)
    assert pair["max_y"] > 0.01  # the runs really differ
    # Slower lag: longer rise time; gain 0.97 leaves a 3 % steady-state error.
    ma, mb = (r["metrics"] for r in doc["runs"])
    assert mb["rise_time"] > ma["rise_time"]
    assert mb["steady_state_error"] == pytest.approx(0.03, abs=1e-4)

    # CSV and markdown carry the same numbers.
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [r["label"] for r in rows] == ["K", "K_red"]
    assert float(rows[1]["rise_time"]) == mb["rise_time"]
    diff_rows = list(csv.DictReader((out / "differences.csv").open()))
    assert float(diff_rows[0]["rms_u"]) == pair["rms_u"]
    md = (out / "metrics.md").read_text()
    assert "| K_red | bag | 300 |" in md and f"{mb['rise_time']:.6g}" in md
    assert "![y](y.png)" in md


def test_bag_against_offline_simulation_trace(tmp_path):
    run = synthetic_loop()
    bag = write_loop_bag(tmp_path / "bag", run)
    sim = tmp_path / "sim.json"
    # Shape of LoopTrace.to_dict(): (n, 1) signals, (n, p) rho, scheduling names under "names".
    trace = {"t": run["t"].tolist(), "rho": run["rho"].tolist(), "r": run["r"][:, None].tolist(),
             "y": (run["y"] + 1e-3)[:, None].tolist(), "u": run["u"][:, None].tolist(),
             "e": (run["r"] - run["y"])[:, None].tolist(), "x": np.zeros((300, 2)).tolist(),
             "xk": np.zeros((300, 1)).tolist(), "sample_time": 0.01, "names": ["rho_1", "rho_2"],
             "n_saturated": 0}
    sim.write_text(json.dumps(trace))
    out = tmp_path / "cmp"
    assert main([str(bag), "--reference-sim", str(sim), "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert [(r["label"], r["kind"]) for r in doc["runs"]] == [("bag", "bag"), ("simulation", "simulation")]
    (pair,) = doc["differences"]
    assert pair["n_common"] == 300
    assert pair["max_y"] == pytest.approx(1e-3, rel=1e-9) and pair["rms_y"] == pytest.approx(1e-3, rel=1e-9)
    assert pair["max_u"] == 0.0
    assert doc["runs"][1]["scheduling"] == ["rho_1", "rho_2"]


def test_corrupted_and_truncated_bags_fail_with_one_line(tmp_path):
    good = write_loop_bag(tmp_path / "good", synthetic_loop())
    bad = write_loop_bag(tmp_path / "bad", synthetic_loop(n=2000))
    mcap = bad / "bad.mcap"
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    out = tmp_path / "cmp"
    code, stdout, stderr = run_cli(good, bad, "--out", out)
    assert code == 2
    assert stderr.count("\n") == 1 and stderr.startswith("error: ") and "Traceback" not in stderr
    assert str(bad) in stderr and "truncated" in stderr
    assert not out.exists() and leftovers(tmp_path) == []

    code, _, stderr = run_cli(tmp_path / "missing", "--out", out)
    assert code == 2 and "no such bag" in stderr and "Traceback" not in stderr


def test_bag_lacking_required_topic(tmp_path):
    bag = write_loop_bag(tmp_path / "bag", synthetic_loop(n=20), skip=("reference",))
    code, _, stderr = run_cli(bag, "--out", tmp_path / "cmp")
    assert code == 2 and "/lpv/reference" in stderr and stderr.count("\n") == 1


def test_results_folder_is_written_completely_or_not_at_all(tmp_path):
    good = write_loop_bag(tmp_path / "good", synthetic_loop())
    flat = synthetic_loop()
    flat["y"] = np.zeros_like(flat["y"])  # the output never moves: no rise time exists
    dead = write_loop_bag(tmp_path / "dead", flat)
    out = tmp_path / "cmp"
    assert main([str(good), str(dead), "--out", str(out)]) == 2
    assert not out.exists() and leftovers(tmp_path) == []

    # An existing folder is kept unless --overwrite, then replaced whole.
    out.mkdir()
    (out / "old.txt").write_text("old")
    assert main([str(good), "--out", str(out)]) == 2
    assert (out / "old.txt").exists()
    assert main([str(good), "--out", str(out), "--overwrite"]) == 0
    assert {p.name for p in out.iterdir()} == FILES
    assert not (out / "old.txt").exists() and leftovers(tmp_path) == []


@pytest.mark.parametrize("args,message", [
    (["--labels", "only_one", "x"], "--labels: 2 labels for 1 bags"),
    (["--step-time", "0.5"], "go together"),
    (["--labels", "simulation", "--reference-sim", "s.json"], "labels must be unique"),
])
def test_usage_errors(tmp_path, capsys, args, message):
    bag = write_loop_bag(tmp_path / "bag", synthetic_loop(n=20))
    assert main([str(bag), "--out", str(tmp_path / "cmp"), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_bad_simulation_trace(tmp_path, capsys):
    bag = write_loop_bag(tmp_path / "bag", synthetic_loop(n=100))
    sim = tmp_path / "sim.json"
    sim.write_text("{not json")
    assert main([str(bag), "--reference-sim", str(sim), "--out", str(tmp_path / "cmp")]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    sim.write_text(json.dumps({"t": [0.0, 0.01], "y": [0.0, 1.0], "r": [1.0, 1.0]}))
    assert main([str(bag), "--reference-sim", str(sim), "--out", str(tmp_path / "cmp")]) == 2
    assert "no 'u'" in capsys.readouterr().err
    # A trace on another time grid shares no stamp with the bag.
    sim.write_text(json.dumps({"t": [100.0, 100.01, 100.02, 100.03], "y": [0.0, 0.2, 0.9, 1.0],
                               "u": [0.0] * 4, "r": [0.0, 1.0, 1.0, 1.0]}))
    assert main([str(bag), "--reference-sim", str(sim), "--out", str(tmp_path / "cmp")]) == 2
    assert "share no stamp" in capsys.readouterr().err


def test_runs_of_different_lengths_are_scored_on_their_common_window(tmp_path):
    """A longer recording of the same loop gets the metrics of the shorter one (the common window), and the
    result files are group-readable."""
    run = synthetic_loop(tau=0.08, gain=1.0)
    short = {k: v[:200] for k, v in run.items()}
    bag_long = write_loop_bag(tmp_path / "long", run)
    bag_short = write_loop_bag(tmp_path / "short", short)
    out = tmp_path / "cmp"
    assert main([str(bag_long), str(bag_short), "--labels", "long", "short", "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    long_, short_ = doc["runs"]
    assert long_["n_samples"] == len(run["t"]) and long_["n_samples_in_window"] == short_["n_samples"] == 200
    expected = step_metrics(short["t"], short["y"], short["r"], short["u"]).to_dict()
    for key, value in expected.items():
        assert long_["metrics"][key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
        assert short_["metrics"][key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    assert doc["settings"]["metrics_window"] == [pytest.approx(short["t"][0]), pytest.approx(short["t"][-1])]
    assert out.stat().st_mode & 0o777 == 0o755
    assert all(f.stat().st_mode & 0o777 == 0o644 for f in out.iterdir())


def test_partial_bag_is_compared_with_one_warning_line(tmp_path):
    """Issue 13, defect 8: a bag without metadata.yaml (a killed recorder) is compared, with a
    warning naming it, instead of being refused."""
    good = write_loop_bag(tmp_path / "good", synthetic_loop())
    killed = write_loop_bag(tmp_path / "killed", synthetic_loop())
    (killed / "metadata.yaml").unlink()
    out = tmp_path / "cmp"
    code, stdout, stderr = run_cli(good, killed, "--out", out)
    assert code == 0, stderr
    warning_lines = [ln for ln in stderr.splitlines() if "warning:" in ln]
    assert len(warning_lines) == 1 and str(killed) in warning_lines[0] and "partial bag" in warning_lines[0]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["differences"][0]["n_common"] == 300 and doc["differences"][0]["max_y"] == 0.0


# ------------------------------------------------------------- MIMO loops (issue 15): channels under their names
MIMO_NAMES = {"y_names": ("deflection_cm", "accel"), "u_names": ("force_kN", "torque"), "r_names": ("deflection_cm", "accel")}


def _mimo_loop(n=120):
    """A 2 x 2 record: two outputs, two controls, two references (the channels of a model document's loop)."""
    base = synthetic_loop(n=n)
    y = np.stack([base["y"], 0.5 * base["y"] - 0.1 * base["u"]], axis=1)
    u = np.stack([base["u"], -0.3 * base["u"] + base["r"]], axis=1)
    return {**base, "y": y, "u": u, "r": np.stack([base["r"], 0.5 * base["r"]], axis=1)}


def test_mimo_bags_compare_channel_by_channel_under_their_names(tmp_path):
    """Two bags of a 2 x 2 loop (the second's torque and accel perturbed) and the first's offline trace:
    every channel's difference is the direct computation's; SISO bags stay on the step-metric route."""
    a = _mimo_loop()
    b = {**a, "u": a["u"].copy(), "y": a["y"].copy()}
    b["u"][40:, 1] += 0.25
    b["y"][70, 1] -= 1e-3
    bag_a = write_loop_bag(tmp_path / "a", a, **MIMO_NAMES)
    bag_b = write_loop_bag(tmp_path / "b", b, **MIMO_NAMES)
    sim = tmp_path / "sim.json"
    sim.write_text(json.dumps({k: np.asarray(a[k]).tolist() for k in ("t", "y", "u", "r", "rho")} | {"names": ["rho_1", "rho_2"]}))
    out = tmp_path / "cmp"
    assert main([str(bag_a), str(bag_b), "--labels", "A", "B", "--reference-sim", str(sim), "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == {"metrics.json", "differences.csv", "metrics.md", "y.png", "u.png"}
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["mode"] == "channels" and doc["names"] == {"measurement": list(MIMO_NAMES["y_names"]),
                                                          "control": list(MIMO_NAMES["u_names"]),
                                                          "reference": list(MIMO_NAMES["r_names"])}
    pairs = {(p["a"], p["b"]): {(c["role"], c["name"]): c for c in p["channels"]} for p in doc["differences"]}
    assert set(pairs) == {("A", "B"), ("A", "simulation"), ("B", "simulation")}
    ab = pairs[("A", "B")]
    for (role, arr_a, arr_b), names in ((("y", a["y"], b["y"]), MIMO_NAMES["y_names"]), (("u", a["u"], b["u"]), MIMO_NAMES["u_names"])):
        for j, name in enumerate(names):
            d = arr_b[:, j] - arr_a[:, j]
            assert ab[(role, name)]["n_common"] == 120
            assert ab[(role, name)]["max_abs"] == pytest.approx(np.max(np.abs(d)), rel=1e-12, abs=0.0)
            assert ab[(role, name)]["rms"] == pytest.approx(np.sqrt(np.mean(d * d)), rel=1e-12, abs=0.0)
    assert ab[("u", "torque")]["max_abs"] == pytest.approx(0.25) and ab[("u", "force_kN")]["max_abs"] == 0.0
    assert all(c["max_abs"] == 0.0 for c in pairs[("A", "simulation")].values())
    rows = list(csv.DictReader((out / "differences.csv").open()))
    assert len(rows) == 3 * 4 and {r["name"] for r in rows} == {"deflection_cm", "accel", "force_kN", "torque"}
    assert "torque" in (out / "metrics.md").read_text()
    # the SISO route is kept for single-channel bags; --channels compares them channel by channel too
    siso = write_loop_bag(tmp_path / "siso", synthetic_loop())
    assert main([str(siso), str(siso), "--labels", "s1", "s2", "--out", str(tmp_path / "s")]) == 0
    assert json.loads((tmp_path / "s" / "metrics.json").read_text())["runs"][0]["metrics"]["rise_time"] > 0
    assert main([str(siso), str(siso), "--labels", "s1", "s2", "--channels", "--out", str(tmp_path / "c")]) == 0
    (pair,) = json.loads((tmp_path / "c" / "metrics.json").read_text())["differences"]
    assert [(c["name"], c["max_abs"]) for c in pair["channels"]] == [("y", 0.0), ("F_u", 0.0)]


def test_mimo_bags_with_different_names_are_refused_with_one_line(tmp_path):
    a = _mimo_loop(n=30)
    good = write_loop_bag(tmp_path / "good", a, **MIMO_NAMES)
    other = write_loop_bag(tmp_path / "other", a, **{**MIMO_NAMES, "u_names": ("torque", "force_kN")})
    code, _, stderr = run_cli(good, other, "--out", tmp_path / "cmp")
    assert code == 2 and stderr.count("\n") == 1 and "Traceback" not in stderr, stderr
    assert "control names" in stderr and "['force_kN', 'torque'] against ['torque', 'force_kN']" in stderr
    siso = write_loop_bag(tmp_path / "siso", synthetic_loop(n=30))
    code, _, stderr = run_cli(good, siso, "--out", tmp_path / "cmp")
    assert code == 2 and "measurement names" in stderr and not (tmp_path / "cmp").exists(), stderr
    from lpv_reduction_ros.core.errors import ChannelNamesError
    from lpv_reduction_ros.core.loop_runs import channel_differences, load_loop_vectors

    with pytest.raises(ChannelNamesError, match="control names"):
        channel_differences(load_loop_vectors(good), load_loop_vectors(other))
