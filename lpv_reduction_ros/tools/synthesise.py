"""``lpv-synthesise CONFIG.yaml --out DIR``: design controllers and evaluate them with the full G.

The configuration (see config/synthesis.yaml) names the plant (a model source: ``{benchmark:
{...}}`` or ``{file: PATH}``), the weights, the synthesis options, the evaluation settings and, per
controller, its design model:

- ``full``: the full plant;
- ``{reduction: PATH}``: the reduced model of a reduction config (``lpv-reduce``'s; its model must
  be the plant), obtained through the design workflow (the cache it shares with the other tools
  and the reduction node);
- ``{file: PATH}``: a model document (e.g. written by ``lpv-reduce``), relative to the config file;
- ``{balanced_truncation: {order: 4}}``: an LPV balanced-truncation model computed here.

Or, instead of ``plant``/``weights``/``controllers``, a user's own generalized plant
(``generalized_plant: {file: PATH, n_meas: N, n_ctrl: M}``; :mod:`.synthesise_general`).

Controllers come from the workflow as well (:mod:`lpv_reduction_ros.core.workflow`): the same
design model and settings give the same controller here, in ``lpv-demo`` and in the reduction node.
DIR receives controller and design-model documents, ``metrics.json``/``metrics.csv``, PNG figures
like the paper's Figs. 3-8 and ``README.md`` generated from them; it is written completely or not
at all (:func:`lpv_reduction_ros.core.results.atomic_result_folder`).
"""

from __future__ import annotations

import csv
import io
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..core.config_limits import check_output_name, read_config_file
from ..core.control_design import EvaluationSettings, SynthesisSettings
from ..core.document import atomic_write_text, dumps_system
from ..core.errors import ConfigError
from ..core.reduction.config import load_reduction_config
from ..core.results import atomic_result_folder, check_output_folder
from ..core.sources import model_source_from_mapping
from ..core.workflow import DesignWorkflow, PlantModel, check_reduction_model
from ..resources import config_path
from .cli_common import ArgumentParser, add_cache_options, cache_from_args, run_cli
from .figures import closed_loop_figures, paper_figures

__all__ = ["main", "load_config", "check_controllers", "run", "compare_controllers", "markdown_page", "resolve_config_file"]

_TOP_KEYS = {"plant", "weights", "synthesis", "evaluation", "controllers", "generalized_plant"}


def _progress(msg: str) -> None:
    print(f"[lpv-synthesise {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def resolve_config_file(value, base_dir: Path, where: str) -> Path:
    """A file named in a config: absolute, relative to the naming file's folder, or a bundled config name."""
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where}: expected a file path, got {value!r}")
    p = Path(value)
    candidate = p if p.is_absolute() else base_dir / p
    if candidate.is_file():
        return candidate
    try:
        return config_path(value)
    except FileNotFoundError:
        raise ConfigError(f"{where}: file {candidate} does not exist") from None


def load_config(path: str | Path) -> dict:
    """Read and check the YAML configuration; raises :class:`ConfigError` naming the problem."""
    path = Path(path)
    data = read_config_file(path, what="config")
    if not isinstance(data, dict):
        raise ConfigError(f"config {path}: expected a mapping at the top level")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ConfigError(f"config {path}: unknown sections {sorted(unknown)} (known: {sorted(_TOP_KEYS)})")
    data["_base_dir"] = path.resolve().parent
    return data


def _design_model(name: str, entry, plant: PlantModel, cfg: dict, wf: DesignWorkflow):
    """``(label, document text, info)`` of a controller's design model."""
    from ..core.document import load_system
    from ..core.sources import model_document_text

    base = cfg["_base_dir"]
    where = f"config controllers.{name}.design_model"
    if not isinstance(entry, dict) or "design_model" not in entry:
        raise ConfigError(f"config controllers.{name}: expected a mapping with 'design_model'")
    dm = entry["design_model"]
    if dm == "full":
        return "full", plant.document_text, {"design_model": "full"}
    if isinstance(dm, dict) and set(dm) == {"reduction"}:
        path = resolve_config_file(dm["reduction"], base, f"{where}.reduction")
        rc = load_reduction_config(path)
        check_reduction_model(plant, rc.model, where=f"{where}.reduction ({path})")
        red = wf.reduce(plant, rc.order, rc.settings, label=f"{name} design model")
        return "reduction", red.document_text, {"design_model": "reduction", "config": str(path), "summary": red.summary,
                                                "cached": red.cached}
    if isinstance(dm, dict) and set(dm) == {"file"}:
        path = base / str(dm["file"])
        if not path.is_file():
            raise ConfigError(f"{where}: design model document {path} does not exist (write it with lpv-reduce first)")
        doc = load_system(path)
        return "file", model_document_text(doc.system), {"design_model": "file", "file": str(path)}
    if isinstance(dm, dict) and set(dm) == {"balanced_truncation"}:
        from ..core.reduction import balanced_truncation

        order = (dm["balanced_truncation"] or {}).get("order")
        if isinstance(order, bool) or not isinstance(order, int):
            raise ConfigError(f"{where}.balanced_truncation.order: expected an integer")
        bt = balanced_truncation(plant.system, order)
        return "balanced_truncation", model_document_text(bt.reduced), {
            "design_model": "balanced_truncation", "order": order, "a_priori_bound": float(bt.a_priori_bound)}
    raise ConfigError(f"{where}: expected 'full', {{reduction: PATH}}, {{file: PATH}} or "
                      f"{{balanced_truncation: {{order: N}}}}, got {dm!r}")


#: The largest number of controllers of one config.
MAX_CONTROLLERS = 32


def check_controllers(cfg: dict, plant: PlantModel) -> None:
    """Check every controller entry before any design: names, design-model forms, orders, reduction configs.

    A controller's name names its files in the output folder: :func:`check_output_name` confines it
    there (``../../x`` or an absolute name wrote outside ``--out``).
    """
    controllers = cfg.get("controllers")
    if not isinstance(controllers, dict) or not controllers:
        raise ConfigError("config controllers: must be a non-empty mapping name -> {design_model: ...}")
    if len(controllers) > MAX_CONTROLLERS:
        raise ConfigError(f"config controllers: {len(controllers)} controllers exceed the limit of {MAX_CONTROLLERS}")
    for name, entry in controllers.items():
        check_output_name(name, "config controllers")
        where = f"config controllers.{name}"
        if not isinstance(entry, dict) or set(entry) != {"design_model"}:
            raise ConfigError(f"{where}: expected a mapping with the one key 'design_model'")
        dm = entry["design_model"]
        if dm == "full":
            continue
        if not isinstance(dm, dict) or len(dm) != 1 or next(iter(dm)) not in ("reduction", "file", "balanced_truncation"):
            raise ConfigError(f"{where}.design_model: expected 'full', {{reduction: PATH}}, {{file: PATH}} or "
                              f"{{balanced_truncation: {{order: N}}}}, got {dm!r}")
        (kind, value), = dm.items()
        if kind == "reduction":
            load_reduction_config(resolve_config_file(value, cfg["_base_dir"], f"{where}.design_model.reduction"))
        elif kind == "file":
            if not isinstance(value, str) or not (cfg["_base_dir"] / value).is_file():
                raise ConfigError(f"{where}.design_model.file: design model document {value!r} does not exist "
                                  "(write it with lpv-reduce first)")
        else:
            if not isinstance(value, dict) or set(value) != {"order"}:
                raise ConfigError(f"{where}.design_model.balanced_truncation: expected {{order: N}}, got {value!r}")
            order, nx = value["order"], plant.system.nx
            if isinstance(order, bool) or not isinstance(order, int) or not 1 <= order < nx:
                raise ConfigError(f"{where}.design_model.balanced_truncation.order: expected an integer in 1..{nx - 1} "
                                  f"(below the plant's order {nx}), got {order!r}")


def settings_from_config(cfg: dict) -> tuple[SynthesisSettings, EvaluationSettings]:
    """The synthesis and evaluation settings of a synthesis config (its ``weights``, ``synthesis``, ``evaluation``)."""
    for key in ("weights", "synthesis", "evaluation"):
        if cfg.get(key) is not None and not isinstance(cfg[key], dict):
            raise ConfigError(f"config: section {key!r} must be a mapping")
    return (SynthesisSettings.from_mapping(cfg, where="config"),
            EvaluationSettings.from_mapping(cfg.get("evaluation") or {}, where="config evaluation"))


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
    """The results page (markdown): metric table, qualitative check and figures with their captions."""
    keys = ["design_order", "design_blocks", "controller_order", "gamma_opt", "gamma_design", "certified_bound_design",
            "certified_bound_full_G", "stable_on_grid", "max_closed_loop_real_part", "steady_state_error_max",
            "rise_time_mean", "settling_time_mean", "overshoot_percent_max", "iae_mean", "peak_control_max",
            "synthesis_time", "cached"]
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
        lines += [f"![{name}](figures/{name})", "", f"*{caption}*", ""]
    return "\n".join(lines) + "\n"


def metric_row(model_system, controller, evaluation) -> dict:
    """One controller's row of the metrics table."""
    s = controller.summary
    row = {"design_order": model_system.nx, "design_blocks": sum(b.size for b in model_system.blocks),
           "controller_order": controller.system.nx, "gamma_opt": s["gamma_opt"], "gamma_design": s["gamma_design"],
           "certified_bound_design": s["certified_bound"]["gamma"], "synthesis_time": s["synthesis_time"],
           "cached": controller.cached}
    row.update(evaluation.summary())
    return row


def run(config_path: str | Path, out: str | Path, *, overwrite: bool = False, cache=None) -> dict:
    """Design, evaluate and write the results folder; returns the metrics table."""
    from ..core.document import loads_system

    # every value of the config and the output folder are checked before any computation
    cfg = load_config(config_path)
    if "generalized_plant" in cfg:
        from .synthesise_general import run_generalized

        return run_generalized(cfg, config_path, out, overwrite=overwrite, progress=_progress, cache=cache)
    out = check_output_folder(Path(out), overwrite=overwrite)
    settings, evaluation = settings_from_config(cfg)
    source = model_source_from_mapping(cfg.get("plant") or {"benchmark": {}}, base_dir=cfg["_base_dir"], where="config plant")
    with DesignWorkflow(cache=cache, progress=_progress) as wf:
        plant = wf.plant(source)
        check_controllers(cfg, plant)
        # resolve every design model first, so a missing document fails before any long synthesis
        design = {name: _design_model(name, entry, plant, cfg, wf) for name, entry in cfg["controllers"].items()}
        controllers, evals, rows, models = {}, {}, {}, {}
        n = len(design)
        for i, (name, (kind, text, info)) in enumerate(design.items(), start=1):
            _progress(f"[{i}/{n}] {name}: design model {kind}")
            K = wf.synthesise(text, settings, label=name)
            t0 = time.perf_counter()
            ev = wf.evaluate(plant, K, settings, evaluation, designed_on_plant=kind == "full", label=name)
            _progress(f"[{i}/{n}] {name}: evaluated with the full G ({time.perf_counter() - t0:.1f} s)")
            models[name] = loads_system(text).system
            controllers[name], evals[name], rows[name] = K, ev, metric_row(models[name], K, ev)
    comparison = compare_controllers(rows)
    plant_info = source.to_dict()
    with atomic_result_folder(out, overwrite=overwrite) as tmp:
        for sub in ("controllers", "design_models", "figures"):
            (tmp / sub).mkdir()
        for name, K in controllers.items():
            info = design[name][2]
            prov = {**K.document.provenance, "tool": "lpv-synthesise", "config": str(config_path), "design_model": info,
                    "evaluation_full_G": evals[name].to_dict()}
            atomic_write_text(tmp / "controllers" / f"{name}.json", dumps_system(
                K.system, kind="controller", name=name, provenance=prov, indent=1) + "\n")
            kind = "plant" if info["design_model"] == "full" else "reduced_model"
            atomic_write_text(tmp / "design_models" / f"{name}_design_model.json", dumps_system(
                models[name], kind=kind, name=f"design model of {name}", provenance={"tool": "lpv-synthesise", **info},
                indent=1) + "\n")
        metrics = {"plant": plant_info, "settings": settings.to_dict(), "evaluation_settings": evaluation.to_dict(),
                   "controllers": rows, "comparison": comparison,
                   "files": {name: {"controller": f"controllers/{name}.json",
                                    "design_model": f"design_models/{name}_design_model.json"} for name in rows},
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
        labels = {"K": "G", "K_red": "G_red", "K_red_modal": "G_red_modal"}
        figs = paper_figures(tmp / "figures", plant.system,
                             {labels.get(k, f"model of {k}"): (plant.system if design[k][0] == "full" else m)
                              for k, m in models.items()},
                             rho_normalised=evaluation.plot_rho, omega=np.asarray(evaluation.omega),
                             t=next(iter(evals.values())).t)
        figs += closed_loop_figures(tmp / "figures", evals, rho_normalised=evaluation.plot_rho)
        atomic_write_text(tmp / "README.md", markdown_page(rows, comparison, figs, Path(config_path).name, plant_info))
    _progress(f"wrote {out}")
    return {"controllers": rows, "comparison": comparison}


def _main(argv=None) -> int:
    parser = ArgumentParser(prog="lpv-synthesise", description=__doc__.splitlines()[0])
    parser.add_argument("config", help="synthesis configuration YAML (e.g. config/synthesis.yaml)")
    parser.add_argument("--out", required=True, help="results folder to write (must not exist unless --overwrite)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing results folder")
    add_cache_options(parser)
    ns = parser.parse_args(argv)
    run(ns.config, ns.out, overwrite=ns.overwrite, cache=cache_from_args(ns))
    return 0


def main(argv=None) -> int:
    """Entry point of ``lpv-synthesise`` (exit 0; 2 with one line ``error: ...`` on a bad config or input)."""
    return run_cli(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
