"""The run of a ``kind: generalized_plant`` demo (:mod:`.model_demo`): stages, ROS loops, bag comparison, report."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from ...core.loop_runs import load_loop_run
from ...core.document import atomic_write_text, load_system
from ...core.errors import BagError
from ...core.metrics import run_difference
from ...core.sources import DocumentSource
from ...core.workflow import DesignWorkflow
from ...ros_processes import acquire_domain_id, make_ros_env
from ..cli_common import write_json
from .model_demo import ModelDemoSettings, check_model, offline_loop, plant_stage, reduction_stage, synthesis_stage
from .ros_loops import ATTEMPTS, RosLoopError, run_loop
from .settings import RosLoopSettings
from .stages import StageLog, json_ready, say

__all__ = ["run_model_demo"]

LOOPS = {"composed": True, "separate": False}


def _run_channels(bag: Path, ch, label: str):
    """The recorded loop, one LoopRun per channel pair (measurement i, control i; the last one repeats)."""
    n = max(len(ch.measurements), len(ch.controls))
    return [load_loop_run(bag, label=label, output_name=ch.measurements[min(i, len(ch.measurements) - 1)],
                          control_name=ch.controls[min(i, len(ch.controls) - 1)],
                          reference_name=ch.references[min(i, len(ch.references) - 1)]) for i in range(n)]


def _difference(runs_a, runs_b) -> dict:
    """Largest |dy| and |du| over every channel of two recorded (or simulated) loops, on common stamps."""
    dy = du = 0.0
    n = 0
    for a, b in zip(runs_a, runs_b):
        d = run_difference(a.t, a.y, a.u, b.t, b.y, b.u)
        dy, du, n = max(dy, d.max_y), max(du, d.max_u), d.n_common
    return {"max_abs_dy": dy, "max_abs_du": du, "n_common": n}


class _Trace:
    """The offline trace per channel, shaped like a LoopRun for :func:`_difference`."""

    def __init__(self, t, y, u):
        self.t, self.y, self.u = t, y, u


def ros_stage(cfg: ModelDemoSettings, G, K_file: Path, report_dir: Path) -> dict:
    """The loop composed and as separate processes, one bag each, compared with each other and with offline."""
    K = load_system(K_file).system
    sim, ch = offline_loop(G, K, model_file=cfg.model_file, plant_file=cfg.plant_file, scheduling_file=cfg.scheduling_file,
                           controller_file=cfg.controller_file, n_steps=cfg.n_steps)
    n = max(len(ch.measurements), len(ch.controls))
    offline = [_Trace(sim.t, sim.y[:, min(i, sim.y.shape[1] - 1)], sim.u[:, min(i, sim.u.shape[1] - 1)]) for i in range(n)]
    lease = acquire_domain_id()
    env = make_ros_env(lease.domain_id, report_dir / "ros_logs")
    (report_dir / "bags").mkdir()
    loops, runs = {}, {}
    reduction_args = ["-p", "use_cache:=false", "-p", f"controller_file:={K_file}"]
    try:
        for name, composed in LOOPS.items():
            s = RosLoopSettings(n_steps=cfg.n_steps, plant_file=cfg.plant_file, scheduling_file=cfg.scheduling_file,
                                timeout=cfg.timeout, composed=composed)
            bag = report_dir / "bags" / name
            problems = []
            for attempt in range(1, ATTEMPTS + 1):  # DDS discovery of fresh processes (ros_loops.py)
                if bag.exists():
                    shutil.rmtree(bag)
                say(f"  {name} loop over ROS, {cfg.n_steps} steps (ROS_DOMAIN_ID {lease.domain_id}), attempt {attempt}")
                try:
                    loops[name] = run_loop(f"K ({name})", s=s, param_file=cfg.controller_file, reduction_args=reduction_args,
                                           model_file=cfg.model_file, bag=bag, env=env,
                                           log_dir=report_dir / "ros_logs" / f"{name}-{attempt}")
                    runs[name] = _run_channels(bag, ch, name)
                    if runs[name][0].t.size == cfg.n_steps:
                        break
                    problems.append(f"attempt {attempt}: {runs[name][0].t.size} of {cfg.n_steps} samples recorded")
                except (RosLoopError, BagError) as exc:
                    problems.append(f"attempt {attempt}: {exc}")
            else:
                raise RosLoopError(f"{name} loop: no complete recording in {ATTEMPTS} attempts: " + "; ".join(problems))
            loops[name].update(bag=f"bags/{name}", recording_attempts=attempt, incomplete_recordings=problems,
                               vs_offline=_difference(runs[name], offline))
            d = loops[name]["vs_offline"]
            say(f"  {name}: {runs[name][0].t.size} samples, {loops[name]['steps_per_second']:.0f} steps/s; vs offline "
                f"max |dy| {d['max_abs_dy']:.3g}, max |du| {d['max_abs_du']:.3g}")
    finally:
        lease.release()
    comparison = {"composed_vs_separate": _difference(runs["composed"], runs["separate"])}
    worst = {k: max(lp["vs_offline"][k] for lp in loops.values()) for k in ("max_abs_dy", "max_abs_du")}
    figure = _overlay(report_dir / "ros_loop.png", sim, runs, ch, worst)
    return {"channels": ch.to_dict(), "loops": loops, "bag_comparison": comparison, "figure": figure,
            "offline": {"max_abs_y": float(np.max(np.abs(sim.y))), "max_abs_u": float(np.max(np.abs(sim.u)))}}


def _overlay(path: Path, sim, runs: dict, ch, worst: dict) -> str:
    from ..figures import _plt

    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(7.0, 5.0), sharex=True)
    for ax, what, data, names in ((axes[0], "y", sim.y, ch.measurements), (axes[1], "u", sim.u, ch.controls)):
        for i, nm in enumerate(names):
            ax.plot(sim.t, data[:, i], color="black", lw=2.5, label=f"{nm} offline")
        for j, (name, rr) in enumerate(runs.items()):
            run = rr[0]
            ax.plot(run.t, run.y if what == "y" else run.u, color=("tab:red", "tab:blue")[j % 2], lw=1.2 - 0.5 * j,
                    ls=("-", "--")[j % 2], label=f"{names[0]} ROS {name} (bag)")
        ax.set_ylabel(", ".join(names))
        ax.legend(fontsize=7)
    axes[1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return (f"The closed loop over ROS (composed loop_node and five processes, from their bags) and offline: "
            f"{', '.join(ch.measurements)} and {', '.join(ch.controls)}; largest difference of a bag from offline: "
            f"max |dy| = {worst['max_abs_dy']:.3g}, max |du| = {worst['max_abs_du']:.3g}.")


def _fmt(v) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def _shown(path: Path) -> str:
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def report_md(cfg: ModelDemoSettings, stages: StageLog, res: dict, total: float) -> str:
    lines = [f"# lpv-demo: {cfg.model_file.name} ({cfg.variant})", "",
             f"Generated by `lpv-demo --config {_shown(cfg.config_file)}"
             f"{' --quick' if cfg.variant == 'quick' else ''}` ({total:.0f} s); do not edit by hand.", "",
             "| stage | status | reason | time [s] |", "|---|---|---|---|"]
    for name, st in stages.status.items():
        lines.append(f"| {name} | {st['status']} | {st['reason']} | {stages.timings.get(name, 0.0):.1f} |")
    lines += ["", "## Bounds", "", "| system | certified bound | frozen lower bound | time-varying lower bound |", "|---|---|---|---|"]
    for label, row in res.get("bounds", {}).items():
        lines.append(f"| {label} | {_fmt(row['certified'])} | {_fmt(row['frozen'])} | {_fmt(row['time_varying'])} |")
    if res.get("reduction"):
        lines += ["", "![reduction error](reduction_error.png)", "", f"*{res['reduction']['figure']}*"]
    if res.get("controller"):
        c = res["controller"]
        lines += ["", "## Controller", "", "| controller | order | gamma_opt | designed level | certified bound | stable on grid |",
                  "|---|---|---|---|---|---|",
                  f"| K | {c.get('controller_order')} | {_fmt(c.get('gamma_opt'))} | {_fmt(c.get('gamma_design'))} | "
                  f"{_fmt(c.get('certified_bound'))} | {c.get('stable_on_grid')} |", "",
                  "Figures of the closed loop (frozen sigma, frozen steps): synthesis/README.md."]
    if res.get("ros"):
        r = res["ros"]
        lines += ["", "## Closed loop over ROS", "", f"Channels: `{r['channels']}`", "",
                  "| loop | samples/s | max abs dy vs offline | max abs du vs offline |", "|---|---|---|---|"]
        for name, lp in r["loops"].items():
            d = lp["vs_offline"]
            lines.append(f"| {name} | {lp['steps_per_second']:.0f} | {d['max_abs_dy']:.3g} | {d['max_abs_du']:.3g} |")
        d = r["bag_comparison"]["composed_vs_separate"]
        lines += ["", f"Bags composed vs separate: max |dy| {d['max_abs_dy']:.3g}, max |du| {d['max_abs_du']:.3g} "
                      f"({d['n_common']} common stamps).", "", "![ros loop](ros_loop.png)", "", f"*{r['figure']}*"]
    return "\n".join(lines) + "\n"


def run_model_demo(cfg: ModelDemoSettings, tmp: Path, *, cache) -> tuple[bool, StageLog, dict]:
    """Every stage into the report folder ``tmp``; ``(all required stages ok, stages, results)``."""
    t0 = time.perf_counter()
    stages = StageLog()
    res: dict = {"bounds": {}}
    G = check_model(cfg)
    with DesignWorkflow(cache=cache, progress=lambda m: say("  " + m)) as wf:
        plant = wf.plant(DocumentSource(str(cfg.model_file)))
        ok, rep = stages.run("plant", plant_stage, cfg, G)
        if ok:
            res["plant"] = rep
            res["bounds"]["G"] = {"certified": rep["certified_bound"]["gamma"], "frozen": rep["frozen_lower_bound"]["max"],
                                  "time_varying": rep["time_varying_lower_bound"].get("lower_bound")}
        ok_red, red = stages.run("reduction", reduction_stage, cfg, wf, plant, tmp)
        if ok_red:
            res["reduction"] = red[1]
            res["bounds"][f"G - G_red (order {red[1]['order']})"] = {
                "certified": red[1]["certified_bound"], "frozen": red[1]["frozen_lower_bound"],
                "time_varying": red[1]["time_varying_lower_bound"]}
    ok_syn, K = stages.run("controller synthesis", synthesis_stage, cfg, tmp, cache, lambda m: say("  " + m))
    if ok_syn:
        res["controller"] = K
        res["bounds"]["closed loop F_l(P, K)"] = {"certified": K.get("certified_bound"), "frozen": K.get("frozen_lower_bound"),
                                                  "time_varying": K.get("time_varying_lower_bound")}
        ok_ros, ros = stages.run("ros closed loops", ros_stage, cfg, G, tmp / "synthesis" / "controllers" / "K.json", tmp)
        if ok_ros:
            res["ros"] = ros
    else:
        ok_ros = False
        stages.skip("ros closed loops", "not run", "needs the controller (failed above)")
    total = time.perf_counter() - t0
    failed = not (ok and ok_red and ok_syn and ok_ros)
    write_json(tmp / "summary.json", json_ready({"config": cfg.to_dict(), "stages": stages.status, "results": res,
                                                 "timings": {"stages": stages.timings, "total": total}}))
    atomic_write_text(tmp / "report.md", report_md(cfg, stages, res, total))
    return not failed, stages, res
