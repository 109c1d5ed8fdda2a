"""The scale bench's table code (bench/bench_scale.py): keys, labels, timeouts, engine revisions."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "bench_scale.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_scale_under_test", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _ok(gamma, time, load=(1.0, 1.2)):
    return {"status": "ok", "gamma": gamma, "time": time, "cpu_time": time * 0.9, "peak_mb": 150.0, "max_eigenvalue": -8.5e-9,
            "margin": 1e-9, "verified": True, "load": list(load)}


def _record(bench, spec, result, *, date, run=None, revision=None):
    rec = {"spec": spec, "result": result, "date": date, "run": run}
    if revision is not None:
        rec["engine_revision"] = revision
    return bench._key(spec), rec


def _rows(table):
    return [line for line in table.splitlines() if line.startswith("| ") and not line.startswith("| N |")]


def test_table_labels_schedules_engine_revisions_and_timeouts(bench):
    base = {"N": 50, "n_rho": 1, "route": "new"}
    results = dict([
        _record(bench, dict(base, task="affine4", schedule="auto"), _ok(0.0143754, 526.3), date="2026-12-18 09:10", revision=6),
        _record(bench, dict(base, task="affine4", schedule="adaptive"), {"status": "timeout", "time_limit": 3000.0, "load": [15.4, 5.4]},
                date="2026-12-18 04:04"),
        _record(bench, dict(base, task="affine4", schedule="fixed"), _ok(0.026159, 741.0), date="2026-12-18 01:06"),
        _record(bench, dict(base, task="bound"), _ok(3.36705, 11.3), date="2026-12-18 01:33", revision=5),
    ])
    rows = _rows(bench._table(results))
    cells = [[c.strip() for c in row.strip("|").split("|")] for row in rows]
    header = [c.strip() for c in bench._table(results).splitlines()[4].strip("|").split("|")]
    assert header[-1] == "engine" and all(len(c) == len(header) for c in cells)
    # the order: bound, then the schedules fixed, adaptive, auto (the default) of one task
    assert [c[3] for c in cells] == ["bound", "affine4 (fixed schedule)", "affine4 (adaptive schedule)", "affine4 (auto schedule, default)"]
    bound, fixed, adaptive, auto = cells
    assert auto[4] == "526.3 s (CPU 473.7 s)" and auto[6] == "0.0143754" and auto[7] == "-8.5e-09"
    assert auto[-1] == "rev. 6, 2026-12-18 09:10" and bound[-1] == "rev. 5, 2026-12-18 01:33"
    assert fixed[-1] == "not recorded, 2026-12-18 01:06"
    # a case that did not finish: its limit, no figures, its load
    assert adaptive[4] == "> 3000 s" and adaptive[5:8] == ["-", "-", "-"] and adaptive[12] == "15.4/5.4"


def test_table_time_ratio_only_within_one_run(bench):
    spec_new = {"N": 25, "n_rho": 1, "task": "bound", "route": "new"}
    spec_sdp = dict(spec_new, route="sdp")
    same = dict([_record(bench, spec_new, _ok(3.36705, 2.0), date="d", run="r1", revision=6),
                 _record(bench, spec_sdp, _ok(3.36704, 20.0), date="d", run="r1", revision=6)])
    other = dict(same, **dict([_record(bench, spec_sdp, _ok(3.36704, 20.0), date="d", run="r2", revision=6)]))
    ratio = 11  # column "time ratio SDP/new"
    assert [c.strip() for c in _rows(bench._table(same))[0].strip("|").split("|")][ratio] == "10.0"
    assert [c.strip() for c in _rows(bench._table(other))[0].strip("|").split("|")][ratio] == "-"


def test_table_option_rewrites_the_table_from_the_results_only(bench, tmp_path):
    spec = {"N": 25, "n_rho": 1, "task": "modal4", "route": "new"}  # recorded before the schedule setting: migrated to fixed
    results = dict([_record(bench, spec, {"status": "timeout", "time_limit": 900.0, "load": [2.0, 1.5]}, date="2026-12-18 08:50",
                            revision=6)])
    path = tmp_path / "scale.json"
    path.write_text(json.dumps(results))
    assert bench.main(["--table", "--results", str(path)]) == 0
    rows = _rows((tmp_path / "scale.md").read_text())
    assert len(rows) == 1 and "| modal4 (fixed schedule) | > 900 s | - |" in rows[0] and rows[0].endswith("| rev. 6, 2026-12-18 08:50 |")
    assert json.loads(path.read_text()) == results  # the results file is left as it was


def test_settings_are_keyed_and_labelled_apart(bench):
    base = {"N": 10, "n_rho": 10, "route": "new", "task": "lft4", "schedule": "adaptive"}
    longer = dict(base, settings={"tol": 1e-6, "stage_gain_tol": 1e-5})
    results = dict([_record(bench, base, _ok(0.1120362, 109.5), date="2026-12-18 10:33", revision=8),
                    _record(bench, longer, _ok(0.1119548, 120.0), date="2026-12-18 12:40", revision=11)])
    assert len(results) == 2 and bench._key(longer) == "N=10 n_rho=10 lft4 new schedule=adaptive settings=stage_gain_tol=1e-05, tol=1e-06"
    cells = [[c.strip() for c in row.strip("|").split("|")] for row in _rows(bench._table(results))]
    assert [c[3] for c in cells] == ["lft4 (adaptive schedule)", "lft4 (adaptive schedule, stage_gain_tol=1e-05, tol=1e-06)"]
    assert [c[6] for c in cells] == ["0.112036", "0.111955"]
