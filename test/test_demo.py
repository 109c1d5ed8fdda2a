"""lpv-demo end to end on the --quick variant (real subprocess), and its CLI error contract."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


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


@pytest.mark.timeout(320)
def test_quick_demo_writes_complete_report(quick_report):
    proc, out, _ = quick_report
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "[demo] stage benchmark" in proc.stderr and "[demo] stage reductions" in proc.stderr
    for name in ("report.md", "summary.json", "timings.json", "fig3_sigma_open_loop.png", "fig4_sigma_error.png",
                 "fig5_step.png", "error_sigma_unstructured.png", "error_sigma_modal.png",
                 "reductions/unstructured/result.json", "reductions/modal/reduced_model.json"):
        f = out / name
        assert f.is_file() and f.stat().st_size > 0, name
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png.name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["variant"] == "quick"
    rows = {r["system"]: r for r in summary["bound_table"]}
    assert set(rows) == {"G", "G - G_red", "G - G_red-modal"}
    for r in rows.values():
        # a certified bound of the LPV system can never be below the frozen-parameter lower bound
        assert r["certified_bound"] >= r["frozen_lower_bound"] > 0, r
        assert r["consistent"] is True
    assert rows["G - G_red"]["paper_table_I"] == 0.3056 and rows["G - G_red-modal"]["paper_table_I"] == 7.6012
    assert rows["G - G_red"]["order"] == 2 and rows["G - G_red-modal"]["structure"] == "modal"
    # the table is generated from the reduction result folders, not typed
    res = json.loads((out / "reductions/unstructured/result.json").read_text())
    assert rows["G - G_red"]["certified_bound"] == res["summary"]["certified_bound"]
    for stage in ("benchmark", "reductions", "figures"):
        assert summary["stages"][stage]["status"] == "ok"
    for stage, st in summary["stages"].items():
        if st["status"] != "ok":
            assert st["reason"], stage
    timings = json.loads((out / "timings.json").read_text())
    assert set(summary["stages"]) <= set(timings["stages"]) and timings["total"] > 0
    report = (out / "report.md").read_text()
    assert "0.3056" in report and "7.6012" in report
    assert f"{rows['G - G_red']['certified_bound']:.6g}" in report
    for stage, st in summary["stages"].items():
        assert f"| {stage} | {st['status']} |" in report


@pytest.mark.timeout(320)
def test_cache_reused_only_with_matching_settings(quick_report):
    proc, out, base = quick_report
    assert proc.returncode == 0, proc.stderr[-3000:]
    first = json.loads((out / "summary.json").read_text())
    assert first["reductions"]["unstructured"]["cached"] is False
    # tamper with one cached entry's settings hash: it must be recomputed, the other reused
    h_modal = first["reductions"]["modal"]["settings_sha256"]
    rj = base / "cache" / h_modal / "result.json"
    data = json.loads(rj.read_text())
    data["settings_sha256"] = "0" * 64
    rj.write_text(json.dumps(data))
    out2 = base / "report2"
    proc2 = _run(["--quick", "--out", str(out2), "--cache-dir", str(base / "cache")], timeout=300)
    assert proc2.returncode == 0, proc2.stderr[-3000:]
    second = json.loads((out2 / "summary.json").read_text())
    assert second["reductions"]["unstructured"]["cached"] is True
    assert second["reductions"]["modal"]["cached"] is False
    assert (second["reductions"]["unstructured"]["summary"]["certified_bound"]
            == first["reductions"]["unstructured"]["summary"]["certified_bound"])
    # an existing --out is refused without --overwrite, with a one-line error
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
