"""lpv-demo end to end on the --quick variant (real subprocess), and its CLI error contract."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
CONTROLLERS = ("K", "K_red", "K_red_modal")


def _run(args, *, timeout: float):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.run([sys.executable, "-m", "lpv_reduction_ros.tools.demo", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    base = tmp_path_factory.mktemp("demo")
    out = base / "report"
    proc = _run(["--quick", "--out", str(out), "--cache-dir", str(base / "cache")], timeout=300)
    return proc, out, base


def _ok(proc):
    assert proc.returncode == 0, proc.stderr[-3000:]


@pytest.mark.timeout(320)
def test_quick_demo_writes_complete_report(quick_report):
    proc, out, _ = quick_report
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "[demo] stage benchmark" in proc.stderr and "[demo] stage reductions" in proc.stderr
    for name in ("report.md", "summary.json", "timings.json", "fig3_sigma_open_loop.png", "fig4_sigma_error.png",
                 "fig5_step.png", "error_sigma_reduced.png", "error_sigma_modal.png",
                 "fig6_closed_loop_sigma.png", "fig7_closed_loop_step.png", "fig8_controller_sigma.png",
                 "bag_overlay_y.png", "bag_comparison/metrics.json", "bag_comparison/y.png", "G.json",
                 "synthesis/metrics.json", "synthesis/README.md",
                 "reductions/reduced/result.json", "reductions/modal/reduced_model.json"):
        f = out / name
        assert f.is_file() and f.stat().st_size > 0, name
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png.name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["variant"] == "quick"
    rows = {r["system"]: r for r in summary["bound_table"]}
    assert set(rows) == {"G", "G - G_red", "G - G_red_modal"}
    for r in rows.values():
        # a certified bound of the LPV system can never be below the frozen-parameter lower bound
        assert r["certified_bound"] >= r["frozen_lower_bound"] > 0, r
        assert r["consistent"] is True
    for name in ("G - G_red", "G - G_red_modal"):  # issue 15 item 4: the time-varying lower bound of each reduction error
        r = rows[name]
        assert r["frozen_lower_bound"] <= r["time_varying_lower_bound"] <= r["certified_bound"], r
    assert rows["G - G_red"]["paper_table_I"] == 0.3056 and rows["G - G_red_modal"]["paper_table_I"] == 7.6012
    assert rows["G - G_red"]["order"] == 2 and rows["G - G_red_modal"]["structure"] == "modal"
    # the table is generated from the reduction result folders, not typed
    res = json.loads((out / "reductions/reduced/result.json").read_text())
    assert rows["G - G_red"]["certified_bound"] == res["summary"]["certified_bound"]
    for stage in ("benchmark", "reductions", "figures", "controller synthesis", "ros closed loops"):
        assert summary["stages"][stage]["status"] == "ok", summary["stages"][stage]
    for stage, st in summary["stages"].items():
        if st["status"] != "ok":
            assert st["reason"], stage
    timings = json.loads((out / "timings.json").read_text())
    assert set(summary["stages"]) <= set(timings["stages"]) and timings["total"] > 0
    report = (out / "report.md").read_text()
    assert "0.3056" in report and "7.6012" in report
    assert f"{rows['G - G_red']['certified_bound']:.6g}" in report
    assert "| time-varying lower |" in report
    for stage, st in summary["stages"].items():
        assert f"| {stage} | {st['status']} |" in report
    # every figure has its caption under it; paths point into the final folder (relative), files are group-readable
    for fig in summary["figures"]:
        assert f"]({fig})\n\n*" in report, fig
    assert summary["synthesis"]["files"]["K"] == "synthesis/controllers/K.json"
    assert summary["ros_loops"]["loops"]["K"]["bag"] == "bags/K"
    assert str(out.parent) not in (out / "summary.json").read_text().replace(str(REPO), "")
    assert out.stat().st_mode & 0o777 == 0o755
    assert all(f.stat().st_mode & 0o777 == 0o644 for f in out.iterdir() if f.is_file())


@pytest.mark.timeout(320)
def test_quick_demo_controllers_stabilise_full_plant(quick_report):
    proc, out, _ = quick_report
    _ok(proc)
    from lpv_reduction_ros.core.analysis import frozen_stability, parameter_grid
    from lpv_reduction_ros.core.control_design.evaluation import closed_loop_tracking
    from lpv_reduction_ros.core.document import load_system

    summary = json.loads((out / "summary.json").read_text())
    rows = summary["synthesis"]["controllers"]
    assert set(rows) == set(CONTROLLERS)
    G = load_system(out / "G.json").system
    assert G.nx == 8  # the quick variant's N = 4 benchmark
    for name in CONTROLLERS:
        doc = load_system(out / "synthesis" / "controllers" / f"{name}.json")
        assert doc.kind == "controller" and doc.system.nx == rows[name]["controller_order"]
        # independently of the evaluation: every controller stabilises the full G on a frozen grid
        CL = closed_loop_tracking(G, doc.system)
        stable, worst, _ = frozen_stability(CL, parameter_grid(CL, points_per_parameter=15))
        assert stable and worst < 0, (name, worst)
        r = rows[name]
        assert r["stable_on_grid"] is True and r["steady_state_error_max"] < 1e-2
        # the design bound is certified on the design model, the true-loop bound with the full G
        assert r["certified_bound_design"] >= r["gamma_opt"] > 0
        assert r["certified_bound_full_G"] > 0
        assert r["cached"] is False
    assert rows["K"]["design_order"] == 8 and rows["K_red"]["design_order"] == 2
    comp = summary["synthesis"]["comparison"]
    c = comp["K_vs_K_red"]
    expect = abs(rows["K_red"]["rise_time_mean"] - rows["K"]["rise_time_mean"]) / rows["K"]["rise_time_mean"]
    assert abs(c["rise_time_rel_diff"] - expect) < 1e-12
    assert c["match_within_10_percent"] == (c["rise_time_rel_diff"] <= 0.1 and c["settling_time_rel_diff"] <= 0.1)
    report = (out / "report.md").read_text()
    assert "qualitative check" in report and f"{100 * c['rise_time_rel_diff']:.2f} %" in report
    assert "K_red_modal vs K (as measured)" in report


@pytest.mark.timeout(320)
def test_quick_demo_ros_loops_match_offline(quick_report):
    proc, out, _ = quick_report
    _ok(proc)
    from lpv_reduction_ros.core.bags import read_bag
    from lpv_reduction_ros.core.loop_runs import load_loop_run
    from lpv_reduction_ros.core.document import load_system, loads_system

    summary = json.loads((out / "summary.json").read_text())
    ros = summary["ros_loops"]
    n = summary["config"]["ros_loops"]["n_steps"]
    for name in CONTROLLERS:
        run = load_loop_run(out / "bags" / name, label=name)
        assert run.t.size == n  # the recorder lost no sample of the lockstep loop
        assert np.allclose(np.diff(run.t), 0.01)
        off = ros["ros_vs_offline"][name]
        assert off["n_common"] == n and off["n_bag"] == n
        # lockstep over DDS reproduces the offline sampled-data loop (same doubles, same order)
        assert off["max_y"] <= 1e-9 * off["max_abs_y_offline"], off
        assert off["max_u"] <= 1e-9 * off["max_abs_u_offline"], off
        assert off["max_abs_y_offline"] > 0.5  # the reference step moved the plant
        # the default: the five nodes composed in one loop_node process (ros_loops.composed)
        assert ros["loops"][name]["composed"] is True
        assert ros["loops"][name]["exit_codes"] == {"loop_node": 0}
        # the reduction node ran on the design's parameter file (config/quick/*.yaml) through the same workflow:
        # a cache hit, and the controller in the bag is the demo's, matrix for matrix
        assert ros["loops"][name]["reduction_node_cache_hit"] is True
        published = read_bag(out / "bags" / name, topics=["/lpv/controller"]).strings["/lpv/controller"][-1]
        assert loads_system(published).system.equals(load_system(out / "synthesis" / "controllers" / f"{name}.json").system)
    cmp_ = json.loads((out / "bag_comparison" / "metrics.json").read_text())
    assert [r["label"] for r in cmp_["runs"]] == list(CONTROLLERS)
    assert cmp_["runs"] == ros["bag_comparison"]["runs"]
    pairs = {(d["a"], d["b"]) for d in cmp_["differences"]}
    assert pairs == {("K", "K_red"), ("K", "K_red_modal"), ("K_red", "K_red_modal")}
    # three different controllers give different loops
    assert all(d["max_y"] > 0 for d in cmp_["differences"])
    report = (out / "report.md").read_text()
    assert "ROS bag vs the offline sampled-data simulation" in report
    assert "| K | K_red | " in report
    assert (out / "ros_logs").is_dir()


@pytest.mark.timeout(320)
def test_second_run_hits_the_cache_of_the_first(quick_report):
    """The demo after the demo: every reduction and controller from the cache; a tampered entry is recomputed."""
    proc, out, base = quick_report
    assert proc.returncode == 0, proc.stderr[-3000:]
    first = json.loads((out / "summary.json").read_text())
    assert first["reductions"]["reduced"]["cached"] is False
    # tamper with one cached reduction's key document: it must be recomputed, the other reused
    key_modal = first["reductions"]["modal"]["cache_key"]
    kj = base / "cache" / "reduction" / key_modal / "key.json"
    kj.write_text(kj.read_text().replace('"maxit":4', '"maxit":5'))
    out2 = base / "report2"
    proc2 = _run(["--quick", "--out", str(out2), "--cache-dir", str(base / "cache")], timeout=300)
    assert proc2.returncode == 0, proc2.stderr[-3000:]
    second = json.loads((out2 / "summary.json").read_text())
    ctrl2 = second["synthesis"]["controllers"]
    assert ctrl2["K"]["cached"] is True and ctrl2["K_red"]["cached"] is True
    assert ctrl2["K"]["gamma_opt"] == first["synthesis"]["controllers"]["K"]["gamma_opt"]
    assert second["reductions"]["reduced"]["cached"] is True
    assert second["reductions"]["modal"]["cached"] is False
    assert (second["reductions"]["reduced"]["summary"]["certified_bound"]
            == first["reductions"]["reduced"]["summary"]["certified_bound"])
    # an existing --out is refused without --overwrite (the default folder alike), with a one-line error
    proc3 = _run(["--quick", "--out", str(out2), "--cache-dir", str(base / "cache")], timeout=60)
    assert proc3.returncode == 2
    assert proc3.stderr.strip().count("\n") == 0 and "already exists" in proc3.stderr


@pytest.mark.parametrize("args, needle", [(["--no-such-option"], "unrecognized arguments"),
                                          (["--config", "/nonexistent/demo.yaml"], "not found")])
def test_bad_option_exits_nonzero_with_one_line(args, needle, tmp_path):
    proc = _run([*args, "--out", str(tmp_path / "r")], timeout=60)
    assert proc.returncode == 2
    err = proc.stderr.strip()
    assert err.startswith("error: ") and "\n" not in err and needle in err
    assert not (tmp_path / "r").exists()


@pytest.mark.timeout(200)
def test_failing_ros_stage_is_reported_and_exit_stays_zero(quick_report, tmp_path):
    """A later stage that fails (here: a plant parameter file the plant node rejects) is reported with
    its reason; the exit code stays 0 because the benchmark and the reductions succeeded."""
    proc, _, base = quick_report
    _ok(proc)
    cfg = yaml.safe_load((REPO / "config/demo.yaml").read_text())
    quick = cfg["quick"]
    plant = yaml.safe_load((REPO / "config/plant.yaml").read_text())
    plant["plant_node"]["ros__parameters"]["mode"] = "no_such_mode"
    (tmp_path / "plant_bad.yaml").write_text(yaml.safe_dump(plant))
    quick["designs"] = {k: str(REPO / "config" / v) for k, v in quick["designs"].items()}
    quick["ros_loops"] = {**quick["ros_loops"], "plant": str(tmp_path / "plant_bad.yaml"),
                          "scheduling": str(REPO / "config/scheduling.yaml")}
    (tmp_path / "demo.yaml").write_text(yaml.safe_dump({"quick": quick}))
    out = tmp_path / "report"
    p = _run(["--quick", "--config", str(tmp_path / "demo.yaml"), "--out", str(out), "--cache-dir", str(base / "cache")],
             timeout=180)
    assert p.returncode == 0, p.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    st = summary["stages"]["ros closed loops"]
    assert st["status"] == "failed" and "plant_node" in st["reason"], st
    assert summary["stages"]["controller synthesis"]["status"] == "ok"
    assert summary["ros_loops"] is None
    assert "| ros closed loops | failed |" in (out / "report.md").read_text()


def test_report_with_a_failed_controller_names_it():
    """A controller that could not be designed appears with its reason; the others' rows stay."""
    from types import SimpleNamespace

    from lpv_reduction_ros.tools.demo.report import synthesis_md

    syn = SimpleNamespace(rows={"K": {"cached": True, "rise_time_mean": 3.2, "stable_on_grid": True}}, comparison={},
                          failures={"K_red": "SolverError: step 1 inaccurate"},
                          timings={"K": {"synthesis_or_cache": 0.1, "evaluation": 2.0},
                                   "K_red": {"synthesis_or_cache": 3.0, "evaluation": 0.0}})
    text = "\n".join(synthesis_md(syn))
    assert "**K_red could not be designed**: SolverError: step 1 inaccurate" in text
    assert "| rise_time_mean | 3.2 |" in text and "| stable_on_grid | yes |" in text
    assert "K vs K_red: not available" in text and "K_red 3.0 s design (failed)" in text


def test_cached_synthesis_failure_is_reused_only_with_the_same_key(tmp_path):
    from lpv_reduction_ros.core.cache import ResultCache, cache_key

    cache = ResultCache(tmp_path)
    key = cache_key("controller", revision={"synthesis": 1}, inputs={"design_model_sha256": "0" * 64}, settings={})
    cache.store_failure(key, "SolverError: step 2 failed")
    assert cache.failure(key) == "SolverError: step 2 failed" and cache.load(key) is None
    other = cache_key("controller", revision={"synthesis": 2}, inputs={"design_model_sha256": "0" * 64}, settings={})
    assert cache.failure(other) is None  # the synthesis revision changed: try again


def _children(pid: int) -> set[int]:
    """Every descendant of ``pid`` (a /proc scan)."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier} - found
        found |= frontier
    return found


def _node_processes(pids: set[int]) -> set[int]:
    """Those of ``pids`` that run a node of the package (their command line names its nodes module)."""
    found = set()
    for pid in pids:
        try:
            if b"lpv_reduction_ros.nodes." in Path(f"/proc/{pid}/cmdline").read_bytes():
                found.add(pid)
        except OSError:
            continue
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.ros
@pytest.mark.timeout(200)
@pytest.mark.parametrize("sig, code", [("SIGTERM", 143)])
def test_sigterm_during_the_ros_stage_stops_every_node_and_removes_the_temp_folder(quick_report, tmp_path, sig, code):
    """SIGTERM (timeout, kill, a cancelled CI job) while the ROS stage runs: the nodes are stopped, the hidden
    temporary report folder removed, exit 143 (it exited at once and left five nodes running and the folder)."""
    import signal
    import time

    proc, _, base = quick_report
    _ok(proc)
    out = tmp_path / "report"
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    log = tmp_path / "demo.log"
    with open(log, "wb") as fh:
        demo = subprocess.Popen([sys.executable, "-m", "lpv_reduction_ros.tools.demo", "--quick", "--out", str(out),
                                 "--cache-dir", str(base / "cache")], cwd=REPO, env=env, stdout=fh, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 150
        nodes: set[int] = set()
        while time.monotonic() < deadline and demo.poll() is None:
            if "lockstep loop over ROS" in log.read_text(errors="replace"):
                nodes = _children(demo.pid)
                if _node_processes(nodes):  # the composed loop's loop_node (or the separate nodes) running
                    break
            time.sleep(0.2)
        assert _node_processes(nodes), log.read_text()[-3000:]
        demo.send_signal(getattr(signal, sig))
        assert demo.wait(timeout=90) == code, log.read_text()[-3000:]
    finally:
        if demo.poll() is None:
            demo.kill()
    left = [p for p in nodes if _alive(p)]
    assert not left, f"orphaned node processes {left}: {log.read_text()[-2000:]}"
    assert list(tmp_path.iterdir()) == [log], list(tmp_path.iterdir())  # no report, no hidden temp folder
    assert f"error: terminated by {sig}" in log.read_text()
