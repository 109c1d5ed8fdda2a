"""``lpv-synthesise CONFIG.yaml --out DIR``: design K, K_red, K_red_modal and evaluate them with the full G.

The configuration (see config/synthesis.yaml) names the plant, the weights, the synthesis options,
the evaluation settings and, per controller, its design model:

- ``full``: the full plant;
- ``{file: PATH}``: a model document (e.g. written by ``lpv-reduce``), relative to the config file;
- ``{balanced_truncation: {order: 4}}``: an LPV balanced-truncation stand-in computed here by
  :func:`lpv_reduction_ros.core.reduction.balanced_truncation`.

DIR receives controller and design-model documents, ``metrics.json``/``metrics.csv``, PNG figures
like the paper's Figs. 3-8 and ``README.md`` generated from them; it is written completely or not
at all (:func:`lpv_reduction_ros.core.results.atomic_result_folder`).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from ..core import load_system, mass_spring_damper, save_system
from ..core.benchmark import MassSpringDamperSpec
from ..core.control_design import (EvaluationOptions, SynthesisOptions, evaluate_controller, mixed_sensitivity_plant,
                                   synthesise_lpv, weights_from_config)
from ..core.control_design.evaluation import default_profiles
from ..core.document import atomic_write_text
from ..core.errors import ConfigError, LPVError
from ..core.lft import difference
from ..core.results import atomic_result_folder

__all__ = ["main", "load_config", "run"]

_TOP_KEYS = {"plant", "weights", "synthesis", "evaluation", "controllers"}


def _progress(msg: str) -> None:
    print(f"[lpv-synthesise {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def load_config(path: str | Path) -> dict:
    """Read and check the YAML configuration; raises :class:`ConfigError` naming the problem."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"config {path}: cannot read ({exc})") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"config {path}: malformed YAML ({exc})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"config {path}: expected a mapping at the top level")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ConfigError(f"config {path}: unknown sections {sorted(unknown)} (known: {sorted(_TOP_KEYS)})")
    for key in ("weights", "controllers"):
        if key not in data:
            raise ConfigError(f"config {path}: missing section {key!r}")
    if not isinstance(data["controllers"], dict) or not data["controllers"]:
        raise ConfigError(f"config {path}: 'controllers' must be a non-empty mapping name -> {{design_model: ...}}")
    data["_base_dir"] = path.resolve().parent
    return data


def _section(cfg: dict, key: str) -> dict:
    sec = cfg.get(key) or {}
    if not isinstance(sec, dict):
        raise ConfigError(f"config: section {key!r} must be a mapping")
    return sec


def _plant(cfg: dict):
    sec = _section(cfg, "plant")
    if "file" in sec:
        doc = load_system(cfg["_base_dir"] / sec["file"])
        return doc.system, {"file": str(sec["file"])}
    try:
        spec = MassSpringDamperSpec(**sec)
    except TypeError as exc:
        raise ConfigError(f"config plant: {exc}") from exc
    return mass_spring_damper(spec), {"benchmark": spec.to_dict()}


def _design_model(name: str, entry, G, cfg: dict):
    if not isinstance(entry, dict) or "design_model" not in entry:
        raise ConfigError(f"config controllers.{name}: expected a mapping with 'design_model'")
    dm = entry["design_model"]
    if dm == "full":
        return G, {"design_model": "full"}
    if isinstance(dm, dict) and set(dm) == {"file"}:
        path = cfg["_base_dir"] / str(dm["file"])
        if not path.is_file():
            raise ConfigError(f"config controllers.{name}: design model document {path} does not exist "
                              "(write it with lpv-reduce first)")
        doc = load_system(path)
        return doc.system, {"design_model": "file", "file": str(path), "provenance": doc.provenance}
    if isinstance(dm, dict) and set(dm) == {"balanced_truncation"}:
        opts = dm["balanced_truncation"] or {}
        try:
            from ..core.reduction import balanced_truncation
        except ImportError as exc:
            raise ConfigError(f"config controllers.{name}: core.reduction.balanced_truncation is not available; "
                              "provide the reduced model document with design_model: {file: PATH}") from exc
        order = opts.get("order")
        if isinstance(order, bool) or not isinstance(order, int):
            raise ConfigError(f"config controllers.{name}.design_model.balanced_truncation.order: expected an integer")
        bt = balanced_truncation(G, order)
        return bt.reduced, {"design_model": "balanced_truncation", "order": order,
                            "a_priori_bound": float(bt.a_priori_bound)}
    raise ConfigError(f"config controllers.{name}.design_model: expected 'full', {{file: PATH}} or "
                      f"{{balanced_truncation: {{order: N}}}}, got {dm!r}")


def synthesis_options_from_config(cfg: dict) -> SynthesisOptions:
    """The ``synthesis:`` section of a synthesis config as :class:`SynthesisOptions` (``ConfigError`` on unknown keys)."""
    sec = dict(_section(cfg, "synthesis"))
    if "gamma_max" in sec and sec["gamma_max"] is None:
        sec.pop("gamma_max")
    try:
        return SynthesisOptions(**sec)
    except TypeError as exc:
        raise ConfigError(f"config synthesis: {exc}") from exc


def evaluation_options_from_config(cfg: dict) -> EvaluationOptions:
    """The ``evaluation:`` section of a synthesis config as :class:`EvaluationOptions`."""
    from ..core.scheduling import ProfileSpec

    sec = dict(_section(cfg, "evaluation"))
    profiles = sec.pop("profiles", None)
    kw = {}
    if profiles is not None:
        if not isinstance(profiles, dict):
            raise ConfigError("config evaluation.profiles: expected a mapping name -> profile spec")
        try:
            kw["profiles"] = tuple((str(n), ProfileSpec(**spec)) for n, spec in profiles.items())
        except TypeError as exc:
            raise ConfigError(f"config evaluation.profiles: {exc}") from exc
    else:
        kw["profiles"] = default_profiles()
    for key in ("plot_rho",):
        if key in sec:
            sec[key] = tuple(float(v) for v in sec[key])
    if "omega" in sec:
        lo, hi, n = sec.pop("omega")
        kw["omega"] = tuple(np.logspace(math.log10(lo), math.log10(hi), int(n)).tolist())
    try:
        return EvaluationOptions(**sec, **kw)
    except TypeError as exc:
        raise ConfigError(f"config evaluation: {exc}") from exc


# ---------------------------------------------------------------------- figures
_STYLES = {0: ("tab:blue", "-"), 1: ("tab:red", "--"), 2: ("tab:green", "-.")}


def _style(i):
    return _STYLES.get(i, (f"C{i}", ":"))


def _families(plot, x, curves: dict, *, first_style: int = 0) -> None:
    """One style per entry of ``curves`` (name -> array, one row per rho grid point), labelled once."""
    for i, (name, rows) in enumerate(curves.items(), start=first_style):
        c, ls = _style(i)
        for j, row in enumerate(rows):
            plot(x, row, color=c, ls=ls, label=name if j == 0 else None)


def write_figures(folder: Path, G, design_models: dict, evals: dict, eopts: EvaluationOptions) -> list[tuple[str, str]]:
    """Write the paper's Figs. 3-8 (PNG) for the evaluated controllers into ``folder``; returns ``(file, caption)`` pairs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..core.analysis import frozen_sigma, frozen_step

    figs = []
    rho = next(iter(evals.values())).rho_plot
    omega = np.asarray(eopts.omega)
    t = next(iter(evals.values())).t
    labels = {"K": "G", "K_red": "G_red", "K_red_modal": "G_red_modal"}
    models = {labels.get(k, k): m for k, m in design_models.items()}

    def save(fig, name, caption):
        fig.tight_layout()
        fig.savefig(folder / "figures" / name, dpi=110)
        plt.close(fig)
        figs.append((name, caption))

    # Fig. 3: open-loop sigma
    fig, ax = plt.subplots(figsize=(6, 4))
    _families(ax.loglog, omega, {name: frozen_sigma(m, rho, omega)[:, :, 0] for name, m in models.items()})
    ax.set(xlabel="frequency [rad/s]", ylabel="singular value", title="open loop (rho grid)")
    ax.legend()
    save(fig, "fig3_open_loop_sigma.png", "Open-loop frequency response of the design models on the rho grid (paper Fig. 3).")
    # Fig. 4: error sigma
    fig, ax = plt.subplots(figsize=(6, 4))
    _families(ax.loglog, omega, {f"G - {name}": np.maximum(frozen_sigma(difference(G, m), rho, omega)[:, :, 0], 1e-12)
                                 for name, m in models.items() if m is not G},
              first_style=1 if any(m is G for m in models.values()) else 0)
    ax.set(xlabel="frequency [rad/s]", ylabel="singular value", title="error systems")
    if len(models) > 1:
        ax.legend()
    save(fig, "fig4_error_sigma.png", "Frequency response of the error systems G - G_red, G - G_red_modal (paper Fig. 4).")
    # Fig. 5: open-loop steps
    fig, ax = plt.subplots(figsize=(6, 4))
    _families(ax.plot, t, {name: frozen_step(m, rho, t)[:, 0, 0, :] for name, m in models.items()})
    ax.set(xlabel="time [s]", ylabel="y", title="open-loop step responses")
    ax.legend()
    save(fig, "fig5_open_loop_step.png", "Open-loop step responses on the rho grid (paper Fig. 5).")
    # Fig. 6: closed-loop sigma (T)
    fig, ax = plt.subplots(figsize=(6, 4))
    _families(ax.loglog, omega, {name: ev.sigma_T for name, ev in evals.items()})
    ax.set(xlabel="frequency [rad/s]", ylabel="|T| = |y/r|", title="closed loop with the full G")
    ax.legend()
    save(fig, "fig6_closed_loop_sigma.png", "Closed-loop frequency response T = y/r with the full plant (paper Fig. 6).")
    # Fig. 7: closed-loop steps
    fig, axs = plt.subplots(2, 1, figsize=(6, 6), sharex=True)
    for i, (name, ev) in enumerate(evals.items()):
        c, ls = _style(i)
        for j in range(len(rho)):
            axs[0].plot(ev.t, ev.y_step[j], color=c, ls=ls, label=name if j == 0 else None)
            axs[1].plot(ev.t, ev.u_step[j], color=c, ls=ls)
    axs[0].set(ylabel="y", title="closed-loop step responses (frozen rho), full G")
    axs[1].set(xlabel="time [s]", ylabel="u")
    axs[0].legend()
    save(fig, "fig7_closed_loop_step.png", "Closed-loop step responses at frozen rho with the full plant (paper Fig. 7).")
    # Fig. 8: controller sigma
    fig, ax = plt.subplots(figsize=(6, 4))
    _families(ax.loglog, omega, {name: ev.sigma_K for name, ev in evals.items()})
    ax.set(xlabel="frequency [rad/s]", ylabel="|K|", title="controllers")
    ax.legend()
    save(fig, "fig8_controller_sigma.png", "Frequency response of the controllers on the rho grid (paper Fig. 8).")
    # time-varying rho(t)
    n_prof = len(next(iter(evals.values())).time_varying)
    if n_prof:
        fig, axs = plt.subplots(n_prof + 1, 1, figsize=(6, 2.2 * (n_prof + 1)), sharex=True)
        first = next(iter(evals.values()))
        for k, run in enumerate(first.time_varying):
            axs[0].plot(run.trace.t, run.trace.rho[:, 0], label=run.name)
        axs[0].set(ylabel="rho_1", title="time-varying scheduling (sampled-data loop)")
        axs[0].legend(fontsize=7)
        for i, (name, ev) in enumerate(evals.items()):
            c, ls = _style(i)
            for k, run in enumerate(ev.time_varying):
                axs[k + 1].plot(run.trace.t, run.trace.y[:, 0], color=c, ls=ls, label=name)
                axs[k + 1].set(ylabel=f"y ({run.name})")
        axs[1].legend(fontsize=7)
        axs[-1].set(xlabel="time [s]")
        save(fig, "fig_time_varying_step.png", "Step responses under time-varying rho(t) (sine, ramps, random rate-limited).")
    return figs


# ---------------------------------------------------------------------- report
def compare_controllers(rows: dict) -> dict:
    """The paper's qualitative check from the metric rows: K vs K_red (rise/settling within 10 %) and K_red_modal vs K."""
    out = {}
    if "K" in rows and "K_red" in rows:
        a, b = rows["K"], rows["K_red"]
        rel_rise = abs(b["rise_time_mean"] - a["rise_time_mean"]) / a["rise_time_mean"]
        rel_settle = abs(b["settling_time_mean"] - a["settling_time_mean"]) / a["settling_time_mean"]
        out["K_vs_K_red"] = {"rise_time_rel_diff": rel_rise, "settling_time_rel_diff": rel_settle,
                             "match_within_10_percent": bool(rel_rise <= 0.1 and rel_settle <= 0.1)}
    if "K" in rows and "K_red_modal" in rows:
        a, b = rows["K"], rows["K_red_modal"]
        out["K_vs_K_red_modal"] = {
            "rise_time_rel_diff": (b["rise_time_mean"] - a["rise_time_mean"]) / a["rise_time_mean"],
            "settling_time_rel_diff": (b["settling_time_mean"] - a["settling_time_mean"]) / a["settling_time_mean"],
            "overshoot_diff_percent_points": b["overshoot_percent_max"] - a["overshoot_percent_max"]}
    return out


def markdown_page(rows: dict, comparison: dict, figs, config_name: str, plant_info: dict) -> str:
    """The results page (markdown): metric table, qualitative check and figures."""
    keys = ["design_order", "design_blocks", "controller_order", "gamma_opt", "gamma_design", "certified_bound_design",
            "certified_bound_full_G", "stable_on_grid", "max_closed_loop_real_part", "steady_state_error_max",
            "rise_time_mean", "settling_time_mean", "overshoot_percent_max", "iae_mean", "peak_control_max",
            "synthesis_time"]
    lines = [f"# LPV controller synthesis results ({config_name})", "",
             "Generated by `lpv-synthesise` from the files in this folder (metrics.json); do not edit by hand.", "",
             f"Plant: `{json.dumps(plant_info)}`", "",
             "Controllers designed on the design models and evaluated in closed loop with the full plant G. "
             "Frozen-rho step metrics are averaged (rise, settling) or maximised (overshoot, control) over the rho grid.", "",
             "| metric | " + " | ".join(rows) + " |", "|---|" + "---|" * len(rows)]
    for k in keys:
        cells = []
        for r in rows.values():
            v = r.get(k)
            cells.append(f"{v:.4g}" if isinstance(v, float) else str(v))
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    lines += ["", "## Paper's qualitative result", ""]
    if "K_vs_K_red" in comparison:
        c = comparison["K_vs_K_red"]
        lines.append(f"- K vs K_red: rise time differs by {100 * c['rise_time_rel_diff']:.2f} %, settling time by "
                     f"{100 * c['settling_time_rel_diff']:.2f} %: "
                     + ("match within 10 % (as in the paper)." if c["match_within_10_percent"] else "NOT within 10 %."))
    if "K_vs_K_red_modal" in comparison:
        c = comparison["K_vs_K_red_modal"]
        lines.append(f"- K_red_modal vs K (measured): rise time {100 * c['rise_time_rel_diff']:+.2f} %, settling time "
                     f"{100 * c['settling_time_rel_diff']:+.2f} %, overshoot {c['overshoot_diff_percent_points']:+.2f} points.")
    lines += ["", "## Figures", ""]
    for name, caption in figs:
        lines += [f"![{caption}](figures/{name})", "", f"*{caption}*", ""]
    return "\n".join(lines) + "\n"


def run(config_path: str | Path, out: str | Path, *, overwrite: bool = False) -> dict:
    """Design, evaluate and write the results folder; returns the metrics table."""
    cfg = load_config(config_path)
    G, plant_info = _plant(cfg)
    weights = weights_from_config(cfg["weights"])
    sopts = synthesis_options_from_config(cfg)
    eopts = evaluation_options_from_config(cfg)
    # resolve every design model first, so a missing document fails before any long computation
    design = {}
    for name, entry in cfg["controllers"].items():
        _progress(f"design model for {name}")
        design[name] = _design_model(name, entry, G, cfg)
    results, evals, rows = {}, {}, {}
    n = len(design)
    for i, (name, (model, info)) in enumerate(design.items(), start=1):
        _progress(f"[{i}/{n}] synthesising {name} on a model of order {model.nx} with blocks "
                  f"{[(b.parameter, b.size) for b in model.merged().blocks]}")
        t0 = time.perf_counter()
        res = synthesise_lpv(mixed_sensitivity_plant(model, weights), n_meas=1, n_ctrl=1, options=sopts)
        t_syn = time.perf_counter() - t0
        _progress(f"[{i}/{n}] {name}: gamma_opt={res.gamma_opt:.4f}, certified bound on the design model "
                  f"{res.bound.gamma:.4f} ({t_syn:.1f} s); evaluating with the full G")
        ev = evaluate_controller(G, res.controller, weights=weights, options=eopts)
        results[name], evals[name] = res, ev
        row = {"design_order": model.nx, "design_blocks": sum(b.size for b in model.blocks),
               "controller_order": res.controller.nx, "gamma_opt": res.gamma_opt, "gamma_design": res.gamma_design,
               "certified_bound_design": res.bound.gamma, "synthesis_time": t_syn}
        row.update(ev.summary())
        rows[name] = row
        _progress(f"[{i}/{n}] {name}: certified bound with full G {row['certified_bound_full_G']}, "
                  f"max steady-state error {row['steady_state_error_max']:.2e}")
    comparison = compare_controllers(rows)
    with atomic_result_folder(out, overwrite=overwrite) as tmp:
        (tmp / "controllers").mkdir()
        (tmp / "design_models").mkdir()
        (tmp / "figures").mkdir()
        for name, res in results.items():
            model, info = design[name]
            prov = {"tool": "lpv-synthesise", "config": str(config_path), "weights": weights.to_dict(),
                    "design_model": {k: v for k, v in info.items() if k != "provenance"},
                    "synthesis": res.to_dict(), "evaluation_full_G": evals[name].to_dict()}
            save_system(tmp / "controllers" / f"{name}.json", res.controller, kind="controller", name=name, provenance=prov)
            kind = "plant" if info["design_model"] == "full" else "reduced_model"
            save_system(tmp / "design_models" / f"{name}_design_model.json", model, kind=kind, name=f"design model of {name}",
                        provenance={"tool": "lpv-synthesise", **{k: v for k, v in info.items() if k != "provenance"}})
        metrics = {"plant": plant_info, "weights": weights.to_dict(), "synthesis_options": sopts.to_dict(),
                   "evaluation_options": eopts.to_dict(), "controllers": rows, "comparison": comparison,
                   "details": {name: evals[name].to_dict() for name in evals}}
        atomic_write_text(tmp / "metrics.json", json.dumps(metrics, indent=2, default=float) + "\n")
        cols = sorted({k for r in rows.values() for k in r})
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(["controller"] + cols)
        for name, r in rows.items():
            w.writerow([name] + [r.get(c, "") for c in cols])
        atomic_write_text(tmp / "metrics.csv", buf.getvalue())
        _progress("figures")
        figs = write_figures(tmp, G, {k: v[0] for k, v in design.items()}, evals, eopts)
        atomic_write_text(tmp / "README.md", markdown_page(rows, comparison, figs, Path(config_path).name, plant_info))
    _progress(f"wrote {out}")
    return {"controllers": rows, "comparison": comparison}


def main(args=None) -> int:
    parser = argparse.ArgumentParser(prog="lpv-synthesise", description=__doc__.splitlines()[0])
    parser.add_argument("config", help="synthesis configuration YAML (e.g. config/synthesis.yaml)")
    parser.add_argument("--out", required=True, help="results folder to write (must not exist unless --overwrite)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing results folder")
    ns = parser.parse_args(args)
    try:
        run(ns.config, ns.out, overwrite=ns.overwrite)
    except LPVError as exc:
        print(f"lpv-synthesise: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
