"""reduction_node with the shipped config/reduced.yaml and an empty cache vs the demo's work for the same design.

The node (a real process on a private ROS_DOMAIN_ID) reads the reduction and synthesis configs its
parameter file names and designs through the workflow; the time is from its start to its log line
"published controller". The demo's time for the same work is the workflow's reduction and
controller stages with the same settings (what lpv-demo's stages run for the ``reduced`` design),
in this process with another empty cache. Both in the same run, alternately, so the ratio compares
like with like on this shared machine; the load (uptime) is recorded before and after.

Usage: ``.venv/bin/python bench/bench_reduction_node.py [--repeat N] [--params config/reduced.yaml]``;
writes ``bench/results/reduction_node.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from lpv_reduction_ros import ros_processes as rp  # noqa: E402
from lpv_reduction_ros.core.cache import ResultCache  # noqa: E402
from lpv_reduction_ros.core.control_design import load_synthesis_settings  # noqa: E402
from lpv_reduction_ros.core.document import atomic_write_text  # noqa: E402
from lpv_reduction_ros.core.reduction import load_reduction_config  # noqa: E402
from lpv_reduction_ros.core.workflow import DesignWorkflow  # noqa: E402
from lpv_reduction_ros.resources import find_config  # noqa: E402
from lpv_reduction_ros.tools.demo.settings import node_parameters  # noqa: E402


def _load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def node_time(params: Path, cache: Path) -> float:
    lease = rp.acquire_domain_id()
    try:
        env = rp.make_ros_env(lease.domain_id, cache.parent / "roslog")
        with rp.NodeGroup(env) as nodes:
            t0 = time.perf_counter()
            proc = nodes.start(rp.module_command("lpv_reduction_ros.nodes.reduction_node", "--ros-args", "--params-file",
                                                 str(params), "-p", f"cache_dir:={cache}"))
            rp.wait_for_output(proc, "published controller", timeout=1800)
            elapsed = time.perf_counter() - t0
            if "from computation" not in proc.output():
                sys.exit(f"the node did not compute (cache not empty?):\n{proc.output()[-2000:]}")
        return elapsed
    finally:
        lease.release()


def workflow_time(params: Path, cache: Path) -> float:
    p = node_parameters(params, "reduction_node")
    reduction = load_reduction_config(find_config(p["reduction_config"], "reduction_config"))
    synthesis = load_synthesis_settings(find_config(p["synthesis_config"], "synthesis_config"))
    t0 = time.perf_counter()
    with DesignWorkflow(cache=ResultCache(cache)) as wf:
        design = wf.design(reduction.model, reduction=reduction, synthesis=synthesis)
    assert not design.controller.cached and not design.reduction.cached
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default=str(REPO / "config" / "reduced.yaml"))
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    params = Path(args.params)
    runs = []
    load_before = _load()
    with tempfile.TemporaryDirectory(prefix="bench-node-") as tmp:
        for i in range(args.repeat):
            t_node = node_time(params, Path(tmp) / f"node-{i}" / "cache")
            t_wf = workflow_time(params, Path(tmp) / f"workflow-{i}" / "cache")
            runs.append({"node_s": t_node, "workflow_s": t_wf, "ratio": t_node / t_wf})
            print(f"run {i + 1}: reduction_node {t_node:.1f} s, the demo's stages (workflow) {t_wf:.1f} s, "
                  f"ratio {t_node / t_wf:.2f} (load {_load()})", flush=True)
    result = {"params": os.path.relpath(params, REPO), "runs": runs, "load_before": load_before, "load_after": _load(),
              "machine": {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count()},
              "note": "node: process start to 'published controller' with an empty cache; workflow: the same reduction "
                      "and synthesis in-process with another empty cache (what lpv-demo's stages do for this design)"}
    out = REPO / "bench" / "results" / "reduction_node.json"
    atomic_write_text(out, json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
