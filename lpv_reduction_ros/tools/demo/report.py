"""The demo's report: the bound table, report.md (with figure captions) and summary.json, from the stage results.

Paths in the report, summary.json and metrics.json are relative to the report folder, so they stay
valid where the folder is (it is written in a temporary folder and renamed).
"""

from __future__ import annotations

from .settings import DemoSettings, PAPER_TABLE_I
from .stages import StageLog

__all__ = ["bound_table", "report_md", "synthesis_md", "ros_md"]

_METRIC_ROWS = ("design_order", "controller_order", "gamma_opt", "certified_bound_design", "certified_bound_full_G",
                "stable_on_grid", "steady_state_error_max", "rise_time_mean", "settling_time_mean",
                "overshoot_percent_max", "iae_mean", "peak_control_max", "synthesis_time", "cached")


def _fmt(v, digits: int = 6) -> str:
    return "n/a" if v is None else f"{v:.{digits}g}"


def _cell(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return "n/a" if v is None else str(v)


def bound_table(cfg: DemoSettings, bench, reductions: dict | None) -> list[dict]:
    rows = []
    if bench is not None:
        rows.append({"system": "G", "certified_bound": bench.certified_bound, "frozen_lower_bound": bench.frozen_max,
                     "time_varying_lower_bound": None, "paper_table_I": None, "consistent": bench.certified_bound >= bench.frozen_max})
    for name, red in (reductions or {}).items():
        s = red.summary
        tv = s["time_varying_lower_bound"]  # null: switched off (tv_max_steps 0)
        rows.append({"system": f"G - {cfg.designs[name].label}", "design_model": name, "order": s["order"],
                     "structure": s["structure"], "certified_bound": s["certified_bound"],
                     "frozen_lower_bound": s["frozen_lower_bound"], "time_varying_lower_bound": tv, "baseline_bound": s["baseline_bound"],
                     "paper_table_I": PAPER_TABLE_I.get(name),
                     "consistent": s["certified_bound"] >= (tv if tv is not None else s["frozen_lower_bound"]) >= s["frozen_lower_bound"],
                     "cached": red.cached, "cache_key": red.key.sha256})
    return rows


def synthesis_md(syn) -> list[str]:
    rows, comp = syn.rows, syn.comparison
    lines = ["", "## Controllers K, K_red, K_red_modal with the full G (paper Section IV-B)", "",
             "Designed on G, G_red (affine, the paper's unstructured model) and G_red_modal; every number is of the closed "
             "loop with the full G. Step metrics at frozen rho are averaged (rise, settling, IAE) or maximised (overshoot, "
             "control) over the plot grid. `cached`: controller reused from the cache (exact key match).", "",
             "| metric | " + " | ".join(rows) + " |", "|---|" + "---|" * len(rows)]
    for k in _METRIC_ROWS:
        lines.append(f"| {k} | " + " | ".join(_cell(r.get(k)) for r in rows.values()) + " |")
    for c, reason in syn.failures.items():
        lines += ["", f"**{c} could not be designed**: {reason}"]
    lines += ["", "### The paper's qualitative check", ""]
    if "K_vs_K_red" not in comp:
        lines.append("- K vs K_red: not available (both controllers are needed).")
    else:
        c = comp["K_vs_K_red"]
        lines.append(f"- K vs K_red: rise time differs by {100 * c['rise_time_rel_diff']:.2f} %, settling time by "
                     f"{100 * c['settling_time_rel_diff']:.2f} %: "
                     + ("**match within 10 %** (as in the paper)." if c["match_within_10_percent"]
                        else "**NOT within 10 %** (the paper reports matching transients)."))
    if "K_vs_K_red_modal" in comp:
        c = comp["K_vs_K_red_modal"]
        lines.append(f"- K_red_modal vs K (as measured): rise time {100 * c['rise_time_rel_diff']:+.2f} %, settling time "
                     f"{100 * c['settling_time_rel_diff']:+.2f} %, overshoot {c['overshoot_diff_percent_points']:+.2f} points.")
    lines += ["", "Wall time per controller: " + ", ".join(
        f"{c} {t['synthesis_or_cache']:.1f} s design "
        f"({'failed' if c not in rows else 'cached' if rows[c]['cached'] else 'synthesised'}) + "
        f"{t['evaluation']:.1f} s evaluation" for c, t in syn.timings.items()) + ".",
              "", "Controller documents, metrics.json and all synthesis figures: `synthesis/`."]
    return lines


def ros_md(ros) -> list[str]:
    cmp_ = ros.comparison
    lines = ["", "## Closed loops over ROS topics (lockstep, full plant node)", "",
             f"One bag per controller in `bags/` (MCAP, recorder_node), ROS_DOMAIN_ID {ros.domain_id}; node logs in "
             "`ros_logs/`; comparison folder `bag_comparison/` (lpv-compare-bags). The reduction node ran on each design's "
             "parameter file and published the same controller as the one designed above (checked matrix for matrix).", "",
             "| run | samples | rise time (s) | settling time (s) | overshoot (%) | steady-state error | IAE | peak control | "
             "loop steps/s | reduction node |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in cmp_["runs"]:
        m = r["metrics"]
        lp = ros.loops[r["label"]]
        node = "cache hit" if lp["reduction_node_cache_hit"] else "controller_file"
        lines.append(f"| {r['label']} | {r['n_samples']} | {_cell(m.get('rise_time'))} | {_cell(m.get('settling_time'))} | "
                     f"{_cell(m.get('overshoot_percent'))} | {_cell(m.get('steady_state_error'))} | {_cell(m.get('iae'))} | "
                     f"{_cell(m.get('peak_control'))} | {lp['steps_per_second']:.0f} | {node} |")
    lines += ["", "Differences between runs (b - a, on common stamps):", "",
              "| a | b | common samples | RMS y | max y | RMS u | max u |", "|---|---|---|---|---|---|---|"]
    for d in cmp_["differences"]:
        lines.append(f"| {d['a']} | {d['b']} | {d['n_common']} | {_cell(d['rms_y'])} | {_cell(d['max_y'])} | "
                     f"{_cell(d['rms_u'])} | {_cell(d['max_u'])} |")
    lines += ["", "Wall time per loop (all five nodes started, run, stopped): " + ", ".join(
        f"{c} {lp['wall_time']:.1f} s" for c, lp in ros.loops.items()) + "; loop steps/s counts from the plant "
        "node's start to its exit (process start-up included).", "",
              "ROS bag vs the offline sampled-data simulation of the same loop (`simulate_sampled_loop`):", "",
              "| controller | bag samples | offline samples | common | max abs y difference | max abs u difference | "
              "max abs y | max abs u |",
              "|---|---|---|---|---|---|---|---|"]
    for c, o in ros.offline.items():
        lines.append(f"| {c} | {o['n_bag']} | {o['n_offline']} | {o['n_common']} | {o['max_y']:.3e} | {o['max_u']:.3e} | "
                     f"{o['max_abs_y_offline']:.4g} | {o['max_abs_u_offline']:.4g} |")
    return lines


def report_md(cfg: DemoSettings, stages: StageLog, table: list[dict], figures: list[tuple[str, str]], total: float,
              synthesis=None, ros=None) -> str:
    b = cfg.benchmark
    lines = ["# lpv-demo report", "",
             f"Variant: `{cfg.variant}`" + (" (smaller CI variant: the numbers are not the paper's)" if cfg.variant != "default" else ""),
             f"Benchmark: N = {b.n_masses} masses, n_rho = {b.n_rho}, coupling `{b.coupling}`, rho in [{b.rho_lo:g}, {b.rho_hi:g}].",
             f"Total wall time: {total:.1f} s.", "", "## Stages", "", "| stage | status | time (s) | reason |", "|---|---|---|---|"]
    for name, st in stages.status.items():
        lines.append(f"| {name} | {st['status']} | {stages.timings.get(name, 0.0):.1f} | {st['reason']} |")
    lines += ["", "## Certified bounds (beside the paper's Table I)", "",
              "Certified induced-L2 bound (arbitrarily fast rho) and the frozen-parameter H-infinity maximum on the rho grid "
              "(a lower bound), and for the reduction errors the worst-case time-varying lower bound (a switching rho(t) and an input "
              "found by search, exact simulated gain; docs/tightness.md; n/a: not computed); the paper's Table I column is the "
              "published reference for the N = 10, order-4 case.", "",
              "| system | order | structure | certified bound | frozen lower bound | time-varying lower | balanced-truncation bound "
              "| paper Table I | bound >= lower bounds | cached |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in table:
        lines.append(f"| {r['system']} | {r.get('order', '')} | {r.get('structure', '')} | {_fmt(r['certified_bound'])} | "
                     f"{_fmt(r['frozen_lower_bound'])} | {_fmt(r.get('time_varying_lower_bound'))} | {_fmt(r.get('baseline_bound'))} | "
                     f"{_fmt(r['paper_table_I'], 5)} | "
                     f"{'yes' if r['consistent'] else 'NO'} | {'yes' if r.get('cached') else ('no' if 'cached' in r else '')} |")
    if synthesis is not None:
        lines += synthesis_md(synthesis)
    if ros is not None:
        lines += ros_md(ros)
    if figures:
        lines += ["", "## Figures", ""]
        for name, caption in figures:
            lines += [f"![{caption.split('.')[0]}]({name})", "", f"*{caption}*", ""]
    lines += ["", "Files: `summary.json` (all numbers), `timings.json` (every stage), `reductions/<design model>/` "
              "(lpv-reduce result folders), `synthesis/` (controllers, metrics, Figs. 6-8), `bags/`, `bag_comparison/`, "
              "`ros_logs/`.", ""]
    return "\n".join(lines)
