"""The demo's ROS stage: one lockstep closed loop over DDS per controller, recorded to a bag.

For each controller: recorder, reduction node, scheduling, controller and full plant node in one
``loop_node`` process on one executor (the composed loop; ``ros_loops.composed: false`` runs them
as five processes), started with :mod:`lpv_reduction_ros.ros_processes` (the runner the tests use)
on a private ROS_DOMAIN_ID. The reduction node gets the design's own parameter file: with the cache it designs
through the workflow from the same settings as the demo (a cache hit) and the published controller
is checked to equal the demo's matrix for matrix; with ``--no-cache`` it publishes the demo's
controller document (``controller_file``). The bags are compared with each other
(``bag_comparison/``, lpv-compare-bags) and each with the offline sampled-data simulation.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ...core.bags import read_bag
from ...core.loop_runs import load_loop_run
from ...core.document import loads_system
from ...core.errors import BagError, ConfigError, LPVError
from ...core.metrics import run_difference
from ...ros_processes import NodeGroup, RosProcessError, acquire_domain_id, make_ros_env, module_command, wait_for_output
from ..compare_bags import compare_runs, write_results
from .settings import DemoSettings, RosLoopSettings, node_parameters
from .stages import BenchmarkResult, SynthesisStageResult, say

__all__ = ["RosLoopError", "RosStageResult", "ros_stage", "run_loop", "ATTEMPTS"]

ATTEMPTS = 3


class RosLoopError(LPVError, RuntimeError):
    """A node of the ROS closed loop did not start, did not finish in time, or exited with an error."""


@dataclass(frozen=True, eq=False)
class RosStageResult:
    loops: dict
    comparison: dict
    offline: dict
    figures: list
    domain_id: int


def _start(nodes: NodeGroup, module: str, args: list[str], env: dict, log_dir: Path):
    return nodes.start(module_command(f"lpv_reduction_ros.nodes.{module}", "--ros-args", *args), env,
                       log_path=log_dir / f"{module}.log")


def _run_composed_loop(cname: str, *, s: RosLoopSettings, param_file: Path, reduction_args: list[str], model_file: Path,
                       bag: Path, env: dict, log_dir: Path) -> dict:
    """One lockstep loop in ONE process (loop_node: the five nodes on one executor, same files); one bag."""
    log_dir.mkdir(parents=True)
    # Node-specific overrides (``-p <node>:<name>:=value``): one process reads every node's section.
    own = [a if a == "-p" else f"reduction_node:{a}" for a in reduction_args]
    args = ["--params-file", str(s.plant_file), "--params-file", str(s.scheduling_file), "--params-file", str(param_file),
            "-p", "loop_node:nodes:=[recorder_node, reduction_node, scheduling_node, controller_node, plant_node]",
            "-p", f"model_file:={model_file}", *own, "-p", f"recorder_node:output:={bag}", "-p", "recorder_node:status_period:=0.0",
            "-p", f"plant_node:n_steps:={s.n_steps}", "-p", "plant_node:wait_for_subscribers:=2"]
    nodes = NodeGroup(stop_timeout=15.0)
    t0 = time.perf_counter()
    try:
        proc = _start(nodes, "loop_node", args, env, log_dir)
        try:
            code = proc.wait(timeout=s.timeout)
        except Exception:
            raise RosLoopError(f"loop_node did not finish within {s.timeout:g} s: {proc.tail()}") from None
    finally:
        nodes.stop_all()
    out = proc.output()
    if code != 0:
        errors = [ln for ln in out.splitlines() if "configuration error" in ln or "failed to start" in ln]
        raise RosLoopError(f"{cname}: loop_node exited with {code}; logs in {log_dir}: "
                           + (" | ".join(errors[-2:]) if errors else proc.tail()))
    summary = [ln.split("summary:", 1)[1].strip() for ln in out.splitlines() if "[plant_node]: summary:" in ln]
    stats = dict(item.split("=", 1) for item in summary[-1].split(", ") if "=" in item) if summary else {}
    if "steps_per_second" not in stats:
        raise RosLoopError(f"{cname}: loop_node printed no plant summary; logs in {log_dir}: {proc.tail()}")
    return {"wall_time": time.perf_counter() - t0, "loop_wall_time": float(stats["loop_seconds"]),
            "steps_per_second": float(stats["steps_per_second"]), "plant_summary": summary[-1],
            "exit_codes": {"loop_node": code}, "reduction_node_cache_hit": "cache hit" in out, "composed": True}


def run_loop(cname: str, *, s: RosLoopSettings, param_file: Path, reduction_args: list[str], model_file: Path, bag: Path,
             env: dict, log_dir: Path) -> dict:
    """One lockstep loop: the reduction node publishes the controller, the full plant runs n_steps; one bag.

    Composed (one loop_node process) unless the settings say ``composed: false`` (five processes).
    ``param_file`` holds the reduction node's and the controller node's sections; ``model_file``
    is the plant source of every node.
    """
    if s.composed:
        return _run_composed_loop(cname, s=s, param_file=param_file, reduction_args=reduction_args,
                                  model_file=model_file, bag=bag, env=env, log_dir=log_dir)
    log_dir.mkdir(parents=True)
    model = ["-p", f"model_file:={model_file}"]
    nodes = NodeGroup(stop_timeout=15.0)
    t0 = time.perf_counter()
    procs = {}
    try:
        # The recorder first, so its subscriptions exist before any loop message is published.
        procs["recorder_node"] = _start(nodes, "recorder_node", ["-p", f"output:={bag}", "-p", "status_period:=0.0"], env, log_dir)
        procs["reduction_node"] = _start(nodes, "reduction_node", ["--params-file", str(param_file), *model, *reduction_args],
                                         env, log_dir)
        procs["scheduling_node"] = _start(nodes, "scheduling_node", ["--params-file", str(s.scheduling_file), *model], env, log_dir)
        procs["controller_node"] = _start(nodes, "controller_node", ["--params-file", str(param_file), *model], env, log_dir)
        for module, needle in (("recorder_node", "recording"), ("reduction_node", "published controller"),
                               ("controller_node", "controller accepted")):
            wait_for_output(procs[module], needle, timeout=s.timeout)
        t_loop = time.perf_counter()
        # Sample 0 only once the controller AND the recorder are matched on the measurement topic:
        # "recording" means the recorder's subscriptions exist, not that DDS has matched them.
        plant = procs["plant_node"] = _start(nodes, "plant_node", ["--params-file", str(s.plant_file), *model,
                                                                   "-p", f"n_steps:={s.n_steps}", "-p", "wait_for_subscribers:=2"],
                                             env, log_dir)
        try:
            code = plant.wait(timeout=s.timeout)
        except Exception:
            raise RosLoopError(f"plant_node did not finish within {s.timeout:g} s: {plant.tail()}") from None
        loop_time = time.perf_counter() - t_loop
        if code != 0:
            raise RosLoopError(f"plant_node exited with {code}: {plant.tail()}")
        summary = [ln for ln in plant.output().splitlines() if "summary:" in ln]
        reduction_log = procs["reduction_node"].output()
    except RosProcessError as exc:
        raise RosLoopError(" ".join(str(exc).split())[:600]) from None
    finally:
        # The recorder last (it was started first): it drains its queue and closes the bag on SIGINT.
        codes = dict(zip(procs, nodes.stop_all()))
    bad = {m: c for m, c in codes.items() if c != 0}
    if bad:
        tails = "; ".join(f"{m}: {procs[m].tail()}" for m in bad)
        raise RosLoopError(f"{cname}: nodes exited with non-zero codes {bad} (a negative code is the signal that ended "
                           f"it; SIGTERM, then SIGKILL, follow 15 s after an unanswered SIGINT); logs in {log_dir}: {tails}")
    return {"wall_time": time.perf_counter() - t0, "loop_wall_time": loop_time, "steps_per_second": s.n_steps / loop_time,
            "plant_summary": summary[-1].split("summary:", 1)[1].strip() if summary else "", "exit_codes": codes,
            "reduction_node_cache_hit": "cache hit" in reduction_log, "composed": False}


def _offline_loop(G, K, cfg: DemoSettings, param_file: Path):
    """The offline sampled-data simulation of the same loop (profiles from the scheduling file)."""
    from ...core.scheduling import profile_from_spec, profile_spec_from_mapping, scheduling_from_spec
    from ...core.simulation import simulate_sampled_loop

    s = cfg.ros_loops
    sp = node_parameters(s.scheduling_file, "scheduling_node")
    pp = node_parameters(s.plant_file, "plant_node")
    cp = node_parameters(param_file, "controller_node")
    rho = scheduling_from_spec(G.parameters, profile_spec_from_mapping(sp.get("rho", {}), where="rho"))
    ref = profile_from_spec(profile_spec_from_mapping(sp.get("reference", {}), where="reference"))
    limits = (float(cp["u_min"]), float(cp["u_max"])) if cp.get("saturate") else None
    return simulate_sampled_loop(G, K, sample_time=float(pp.get("sample_time", 0.01)), n_steps=s.n_steps,
                                 scheduling=rho, reference=ref, u_limits=limits)


def _published_controller(bag: Path):
    texts = read_bag(bag, topics=["/lpv/controller"], require=["/lpv/controller"]).strings["/lpv/controller"]
    return loads_system(texts[-1]).system


def ros_stage(cfg: DemoSettings, bench: BenchmarkResult, synthesis: SynthesisStageResult, *, report_dir: Path,
              cache_dir: Path | None) -> RosStageResult:
    """The lockstep loops over DDS with the full plant node, their bags, and the comparisons (module docstring)."""
    s = cfg.ros_loops
    files = [s.plant_file, s.scheduling_file] + [cfg.designs[r.design_model].param_file for r in synthesis.controllers.values()]
    ts = {float(node_parameters(f, n).get("sample_time", 0.01))
          for f, n in zip(files, ["plant_node", "scheduling_node"] + ["controller_node"] * (len(files) - 2))}
    if len(ts) != 1:
        raise ConfigError(f"ros_loops: the parameter files disagree on sample_time ({sorted(ts)})")
    log_root = report_dir / "ros_logs"
    (report_dir / "bags").mkdir()
    lease = acquire_domain_id()
    env = make_ros_env(lease.domain_id, log_root)
    loops, runs, offline = {}, [], {}
    n = len(synthesis.controllers)
    try:
        for i, (cname, res) in enumerate(synthesis.controllers.items(), start=1):
            spec = cfg.designs[res.design_model]
            if cache_dir is not None:
                reduction_args = ["-p", f"cache_dir:={cache_dir}"]
            else:
                design_file = report_dir / ("G.json" if spec.reduction is None else f"reductions/{res.design_model}/reduced_model.json")
                reduction_args = ["-p", "use_cache:=false", "-p", f"controller_file:={report_dir / res.file}",
                                  "-p", f"design_model_file:={design_file}"]
            say(f"  [{i}/{n}] {cname}: lockstep loop over ROS, {s.n_steps} steps (ROS_DOMAIN_ID {lease.domain_id})")
            bag = report_dir / "bags" / cname
            # DDS discovery between five fresh processes is not guaranteed to have matched every recorder
            # subscription when the plant starts (seen in CI: a bag without /lpv/control), and a node can need
            # a signal twice to stop (seen once in ten runs). The loop is deterministic: it is run again.
            problems = []
            for attempt in range(1, ATTEMPTS + 1):
                if bag.exists():
                    shutil.rmtree(bag)
                try:
                    loops[cname] = run_loop(cname, s=s, param_file=spec.param_file, reduction_args=reduction_args,
                                             model_file=report_dir / "G.json", bag=bag, env=env,
                                             log_dir=log_root / (cname if attempt == 1 else f"{cname}-attempt{attempt}"))
                    run = load_loop_run(bag, label=cname)
                    if run.t.size == s.n_steps:
                        break
                    problems.append(f"attempt {attempt}: {run.t.size} of {s.n_steps} samples recorded")
                except (RosLoopError, BagError) as exc:
                    problems.append(f"attempt {attempt}: {exc}")
                say(f"  [{i}/{n}] {cname}: {problems[-1]}; running the loop again")
            else:
                raise RosLoopError(f"{cname}: no complete recording in {ATTEMPTS} attempts: " + "; ".join(problems))
            published = _published_controller(bag)
            same = published.equals(res.controller.system)
            if not same:
                raise RosLoopError(f"{cname}: the reduction node published another controller than the demo designed "
                                   f"(parameter file {spec.param_file})")
            loops[cname].update(recording_attempts=attempt, incomplete_recordings=problems, bag=f"bags/{cname}",
                                published_controller_equal=same)
            runs.append((replace(run, source=f"bags/{cname}"), "bag"))
            sim = _offline_loop(bench.G, res.controller.system, cfg, spec.param_file)
            d = run_difference(sim.t, sim.y[:, 0], sim.u[:, 0], run.t, run.y, run.u)
            offline[cname] = {"n_bag": int(run.t.size), "n_offline": int(sim.t.size), **d.to_dict(),
                              "max_abs_y_offline": float(np.max(np.abs(sim.y))), "max_abs_u_offline": float(np.max(np.abs(sim.u)))}
            say(f"  [{i}/{n}] {cname}: {run.t.size} samples, {loops[cname]['steps_per_second']:.0f} steps/s; reduction node "
                f"{'cache hit, ' if loops[cname]['reduction_node_cache_hit'] else ''}same controller; vs offline max |dy| "
                f"{d.max_y:.3g}, max |du| {d.max_u:.3g}")
    finally:
        lease.release()
    comparison = compare_runs(runs)
    write_results(comparison, report_dir / "bag_comparison")
    figures = []
    for src, dst, caption in (("y.png", "bag_overlay_y.png", "Measured y of the ROS closed loops, from the recorded bags"),
                              ("u.png", "bag_overlay_u.png", "Control u of the ROS closed loops, from the recorded bags")):
        if (report_dir / "bag_comparison" / src).is_file():
            shutil.copyfile(report_dir / "bag_comparison" / src, report_dir / dst)
            figures.append((dst, f"{caption} (colour: controller; the reference r dashed). The runs differ by less "
                                 f"than the line width (table above): widths decrease in legend order so that each "
                                 f"later run shows inside the earlier ones."))
    return RosStageResult(loops=loops, comparison=comparison.to_dict(), offline=offline, figures=figures,
                          domain_id=lease.domain_id)
