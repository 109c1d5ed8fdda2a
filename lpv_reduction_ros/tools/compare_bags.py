"""``lpv-compare-bags``: step metrics and run-to-run differences of recorded loops.

Usage::

    lpv-compare-bags BAG [BAG ...] --out DIR [--labels L ...] [--reference-sim SIM.json]

Each bag (ours, or any rosbag2 bag with sensor_msgs/JointState loop topics named as in
docs/architecture.md) is read with every channel (:func:`lpv_reduction_ros.core.loop_runs.load_loop_vectors`,
or :func:`lpv_reduction_ros.core.bags.load_loop_run` for a bag only it reads); y, u, r and rho are
paired by their sample stamp. When any bag has several channels on a loop topic (or with
``--channels``), the loops are compared channel by channel under their names, which must be the same
in every bag (:mod:`.compare_channels`; ``ChannelNamesError``, exit 2, when they differ); otherwise
(single-channel bags) as the paper's SISO loop, below. An offline simulation trace (the JSON of
``LoopTrace.to_dict()`` from core/simulation.py) can be added as one more run. For every run the
step metrics of :mod:`lpv_reduction_ros.core.metrics` are computed, and for every pair of runs the
RMS and maximum of the y and u differences on their common stamps.

The step metrics of runs of different lengths are computed on their common time window. The
results folder ``DIR`` holds ``metrics.json`` (everything), ``metrics.csv`` (one row per run),
``differences.csv`` (one row per pair), ``metrics.md`` (both tables and the figures) and the overlay
plots ``y.png``, ``u.png``, ``error.png`` and, when scheduling was recorded, ``rho.png`` (runs drawn
with decreasing widths and different line styles, so coinciding runs stay visible). It is written
by :func:`~lpv_reduction_ros.core.results.atomic_result_folder` (complete or not at all).

Exit status (the contract of every ``lpv-*`` tool, tools/cli_common.py): 0 on success; 2 with one
line ``error: ...`` on stderr and no traceback for a bad option, an unusable bag or trace, data that
cannot be scored, or an existing results folder.
"""

from __future__ import annotations

import csv
import io
import json
import sys
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..core.bags import PartialBagWarning
from ..core.loop_runs import LoopRun, LoopVectors, load_loop_run, load_loop_vectors, loop_run_from_trace
from ..core.document import atomic_write_text
from ..core.errors import BagError, ConfigError, LPVError, MetricsError
from ..core.results import atomic_result_folder
from ..core.metrics import RunDifference, StepMetrics, run_difference, step_metrics
from .cli_common import ArgumentParser, one_line, run_cli
from .compare_channels import compare_channels, vectors_from_trace, write_channel_results

__all__ = ["RunResult", "PairResult", "Comparison", "compare_runs", "write_results", "load_simulation", "main"]

PROG = "lpv-compare-bags"
FORMAT_NAME = "lpv-bag-comparison"
FORMAT_VERSION = 1
METRIC_FIELDS = tuple(StepMetrics.__dataclass_fields__)
DIFFERENCE_FIELDS = tuple(RunDifference.__dataclass_fields__)


@dataclass(frozen=True, eq=False)
class RunResult:
    """One run and its step metrics."""

    run: LoopRun
    kind: str  # "bag" or "simulation"
    metrics: StepMetrics
    n_window: int = 0  # samples in the common time window the metrics are computed on


@dataclass(frozen=True)
class PairResult:
    """Differences of run ``b`` minus run ``a``."""

    a: str
    b: str
    difference: RunDifference


@dataclass(frozen=True, eq=False)
class Comparison:
    """Metrics of every run and differences of every pair, with the settings used."""

    runs: tuple[RunResult, ...]
    pairs: tuple[PairResult, ...]
    settings: dict

    def to_dict(self) -> dict:
        """The JSON document written as metrics.json (without the figure list)."""
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "settings": dict(self.settings),
            "runs": [{"label": r.run.label, "kind": r.kind, "source": r.run.source,
                      "n_samples": int(r.run.t.size), "n_samples_in_window": r.n_window,
                      "t_start": float(r.run.t[0]), "t_end": float(r.run.t[-1]),
                      "scheduling": list(r.run.rho_names), "metrics": r.metrics.to_dict()} for r in self.runs],
            "differences": [{"a": p.a, "b": p.b, **p.difference.to_dict()} for p in self.pairs],
        }


def compare_runs(runs: list[tuple[LoopRun, str]], *, step_time: float | None = None,
                 step_amplitude: float | None = None, tolerance: float = 1e-6) -> Comparison:
    """Step metrics of every run and differences of every pair.

    Parameters
    ----------
    runs : list of (LoopRun, kind)
        The runs with their kind ("bag" or "simulation"); labels must be unique.
    step_time, step_amplitude : float, optional
        The reference step, when it cannot be detected from r (see
        :func:`~lpv_reduction_ros.core.metrics.step_metrics`).
    tolerance : float
        Stamp matching tolerance in seconds for the differences.

    Returns
    -------
    Comparison
        The step metrics of every run are computed on the time window common to all runs
        (``settings["metrics_window"]``), the differences on the common stamps of each pair.

    Raises
    ------
    MetricsError
        If a run cannot be scored, the runs share no time window, or two runs share no stamp
        (the message names the run).
    ConfigError
        If labels repeat or no run is given.
    """
    if not runs:
        raise ConfigError("no runs to compare")
    labels = [run.label for run, _ in runs]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"run labels must be unique, got {labels}")
    lo = max(float(run.t[0]) for run, _ in runs if run.t.size)
    hi = min(float(run.t[-1]) for run, _ in runs if run.t.size)
    if not hi > lo:
        raise MetricsError(f"the runs share no stamp in a common time window (latest start {lo:g} s, earliest end {hi:g} s)")
    results = []
    for full, kind in runs:
        # Runs of different lengths are scored on their common time window, so that their metrics compare
        # (an IAE over 20 s is not an IAE over 5 s); the full runs go into the differences and plots.
        run = common_window(full, lo, hi, tolerance)
        try:
            m = step_metrics(run.t, run.y, run.r, run.u, step_time=step_time, step_amplitude=step_amplitude)
        except LPVError as err:
            raise type(err)(f"run {run.label!r} ({run.source}): {err}") from None
        results.append(RunResult(run=full, kind=kind, metrics=m, n_window=int(run.t.size)))
    pairs = []
    for i in range(len(runs)):
        for j in range(i + 1, len(runs)):
            a, b = runs[i][0], runs[j][0]
            try:
                d = run_difference(a.t, a.y, a.u, b.t, b.y, b.u, tolerance=tolerance)
            except LPVError as err:
                raise type(err)(f"runs {a.label!r} and {b.label!r}: {err}") from None
            pairs.append(PairResult(a=a.label, b=b.label, difference=d))
    settings = {"step_time": step_time, "step_amplitude": step_amplitude, "stamp_tolerance": tolerance,
                "settling_band": 0.02, "rise_limits": [0.1, 0.9], "metrics_window": [lo, hi]}
    return Comparison(runs=tuple(results), pairs=tuple(pairs), settings=settings)


def common_window(run: LoopRun, lo: float, hi: float, tolerance: float = 1e-6) -> LoopRun:
    """The part of ``run`` with ``lo <= t <= hi`` (within ``tolerance``)."""
    keep = (run.t >= lo - tolerance) & (run.t <= hi + tolerance)
    if keep.all():
        return run
    return replace(run, t=run.t[keep], y=run.y[keep], u=run.u[keep], r=run.r[keep], rho=run.rho[keep])


def load_simulation(path, *, label: str) -> LoopRun:
    """A run from a simulation trace JSON file (see :func:`~lpv_reduction_ros.core.bags.loop_run_from_trace`).

    Raises
    ------
    BagError
        If the file is missing, not JSON, or lacks a signal.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise BagError(f"{path}: cannot read the simulation trace ({err.strerror or err})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise BagError(f"{path}: not valid JSON ({err})") from None
    return loop_run_from_trace(data, label=label, source=str(path))


# ------------------------------------------------------------------------------------------------
# Output


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def _csv_text(header: list[str], rows: list[list]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([repr(v) if isinstance(v, float) else v for v in row])
    return buf.getvalue()


_MD_METRICS = [("rise_time", "rise time [s]"), ("overshoot_percent", "overshoot [%]"),
               ("settling_time", "settling time (2 %) [s]"), ("steady_state_error", "steady-state error"),
               ("iae", "IAE"), ("peak_control", "peak abs(u)")]


_CAPTIONS = {"y.png": "Output y (and the reference r, dashed)", "u.png": "Control u (held over each sample)",
             "error.png": "Tracking error e = r - y", "rho.png": "Scheduling parameters"}


def _markdown(comparison: Comparison, figures: list[str]) -> str:
    lines = ["# Bag comparison", "",
             "Step metrics per run (conventions: lpv_reduction_ros/core/metrics.py, docs/bags.md), on the time window "
             "common to all runs ({:g} s to {:g} s).".format(*comparison.settings["metrics_window"]), "",
             "| run | kind | samples | " + " | ".join(title for _, title in _MD_METRICS) + " |",
             "|---|---|---|" + "---|" * len(_MD_METRICS)]
    for r in comparison.runs:
        d = r.metrics.to_dict()
        lines.append(f"| {r.run.label} | {r.kind} | {r.run.t.size} | "
                     + " | ".join(_fmt(d[key]) for key, _ in _MD_METRICS) + " |")
    if comparison.pairs:
        lines += ["", "Differences on common stamps (b - a).", "",
                  "| a | b | common samples | RMS y | max abs y | RMS u | max abs u |", "|---|---|---|---|---|---|---|"]
        for p in comparison.pairs:
            d = p.difference
            lines.append(f"| {p.a} | {p.b} | {d.n_common} | {_fmt(d.rms_y)} | {_fmt(d.max_y)} | "
                         f"{_fmt(d.rms_u)} | {_fmt(d.max_u)} |")
    lines += ["", "Sources:", ""]
    lines += [f"- {r.run.label}: `{r.run.source}`" for r in comparison.runs]
    if figures:
        lines += ["", f"Figures: every run in its own colour and line style, each later one narrower and drawn on top, so "
                  f"runs that coincide ({', '.join(r.run.label for r in comparison.runs)}) all stay visible.", ""]
        for f in figures:
            lines += [f"![{Path(f).stem}]({f})", "", f"*{_CAPTIONS.get(f, Path(f).stem)} of every run.*", ""]
    return "\n".join(lines) + "\n"


def _plots(comparison: Comparison, directory: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [r.run for r in comparison.runs]
    written = []
    # Runs of nearly equal loops coincide: each later run is drawn narrower and in another style on top of
    # the earlier ones, so every run stays visible (the tables give the differences).
    widths, styles = (3.0, 2.0, 1.2, 0.8, 0.6), ("-", "--", "-.", ":", (0, (1, 1)))

    def style(i: int) -> dict:
        return {"lw": widths[min(i, len(widths) - 1)], "ls": styles[i % len(styles)], "color": f"C{i % 10}"}

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(directory / name, dpi=120)
        plt.close(fig)
        written.append(name)

    fig, ax = plt.subplots(figsize=(9, 5))
    ax.step(runs[0].t, runs[0].r, where="post", color="k", linestyle="--", linewidth=1.0, label=f"r ({runs[0].label})")
    for i, run in enumerate(runs):
        ax.plot(run.t, run.y, label=run.label, **style(i))
    ax.set(xlabel="t [s]", ylabel="y", title="Output (later runs narrower, on top)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    save(fig, "y.png")

    fig, ax = plt.subplots(figsize=(9, 5))
    for i, run in enumerate(runs):
        ax.step(run.t, run.u, where="post", label=run.label, **style(i))  # u is held over each sample period
    ax.set(xlabel="t [s]", ylabel="u (F_u)", title="Control (later runs narrower, on top)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    save(fig, "u.png")

    fig, ax = plt.subplots(figsize=(9, 5))
    for i, run in enumerate(runs):
        ax.plot(run.t, run.e, label=run.label, **style(i))
    ax.axhline(0.0, color="k", linewidth=0.8)
    ax.set(xlabel="t [s]", ylabel="e = r - y", title="Tracking error")
    ax.grid(True, alpha=0.3)
    ax.legend()
    save(fig, "error.png")

    with_rho = [run for run in runs if run.rho.shape[1]]
    if with_rho:
        fig, ax = plt.subplots(figsize=(9, 5))
        for i, run in enumerate(with_rho):
            for j, name in enumerate(run.rho_names):
                ax.step(run.t, run.rho[:, j], where="post", label=f"{name} ({run.label})", **style(i))
        ax.set(xlabel="t [s]", ylabel="rho", title="Scheduling parameters")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small", ncol=2)
        save(fig, "rho.png")
    return written


def write_results(comparison: Comparison, out_dir, *, overwrite: bool = False) -> Path:
    """Write the results folder (module docstring) completely or not at all.

    Parameters
    ----------
    comparison : Comparison
        What to write.
    out_dir : str or os.PathLike
        The folder to create.
    overwrite : bool
        Replace an existing folder (swapped in by rename, the old one removed afterwards).

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    FileExistsError
        If ``out_dir`` exists and ``overwrite`` is false.
    """
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists already (use --overwrite to replace it)")
    with atomic_result_folder(out, overwrite=overwrite) as tmp:
        figures = _plots(comparison, tmp)
        doc = comparison.to_dict()
        doc["figures"] = figures
        atomic_write_text(tmp / "metrics.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
        header = ["label", "kind", "source", *METRIC_FIELDS]
        rows = [[r.run.label, r.kind, r.run.source, *(r.metrics.to_dict()[k] for k in METRIC_FIELDS)]
                for r in comparison.runs]
        atomic_write_text(tmp / "metrics.csv", _csv_text(header, rows))
        rows = [[p.a, p.b, *(p.difference.to_dict()[k] for k in DIFFERENCE_FIELDS)] for p in comparison.pairs]
        atomic_write_text(tmp / "differences.csv", _csv_text(["a", "b", *DIFFERENCE_FIELDS], rows))
        atomic_write_text(tmp / "metrics.md", _markdown(comparison, figures))
    return out


# ------------------------------------------------------------------------------------------------
# CLI


def _parser() -> ArgumentParser:
    p = ArgumentParser(prog=PROG, description="Compare recorded closed-loop bags (and an offline "
                       "simulation): step metrics, differences, overlay plots.")
    p.add_argument("bags", nargs="+", metavar="BAG", help="rosbag2 bag directory (or .mcap/.db3 file)")
    p.add_argument("--out", required=True, metavar="DIR", help="results folder to create")
    p.add_argument("--labels", nargs="+", metavar="LABEL", help="one label per bag (default: bag names)")
    p.add_argument("--reference-sim", metavar="SIM.json", help="offline simulation trace (LoopTrace JSON)")
    p.add_argument("--sim-label", default="simulation", help="label of the simulation run (default: %(default)s)")
    p.add_argument("--step-time", type=float, help="reference step time [s] (default: detected from r)")
    p.add_argument("--step-amplitude", type=float, help="reference step size (with --step-time)")
    p.add_argument("--tolerance", type=float, default=1e-6, help="stamp matching tolerance [s] (default: %(default)s)")
    p.add_argument("--overwrite", action="store_true", help="replace DIR if it exists")
    p.add_argument("--channels", action="store_true",
                   help="compare channel by channel (names checked) even for single-channel loops; "
                        "a loop with several channels is always compared so")
    return p


def _siso_run(v: LoopVectors) -> LoopRun:
    """A single-channel loop as the SISO :class:`LoopRun` (what :func:`load_loop_run` reads of it)."""
    def col(arr):
        out = np.ascontiguousarray(arr[:, 0])
        out.setflags(write=False)
        return out

    return LoopRun(label=v.label, source=v.source, t=v.t, y=col(v.y), u=col(v.u), r=col(v.r), rho=v.rho,
                   rho_names=tuple(v.names["rho"]))


def _load_bag(bag: str, label: str) -> LoopVectors | LoopRun:
    """Every channel of ``bag`` (:class:`LoopVectors`), or the SISO reader's run of a bag only it reads
    (a topic whose joint names do not match its values); a partial bag (never closed, cut short) is
    used with one warning line."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", PartialBagWarning)
        try:
            run = load_loop_vectors(bag, label=label)
        except BagError as err:
            try:
                run = load_loop_run(bag, label=label)
            except BagError:
                raise err from None
    seen = set()
    for w in caught:
        if issubclass(w.category, PartialBagWarning):
            line = one_line(w.message)
            if line not in seen:  # read twice on the fallback: one line each
                seen.add(line)
                print(f"{PROG}: warning: {line}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return run


def _single_channel(run) -> bool:
    return isinstance(run, LoopRun) or all(len(run.names[role]) == 1 for role in ("y", "u", "r"))


def _compare_channels(args, loaded: list[LoopVectors]) -> int:
    """The MIMO comparison (tools/compare_channels.py) and its summary lines."""
    runs = [(v, "bag") for v in loaded]
    if args.reference_sim:
        data = json.loads(_read_trace_text(args.reference_sim))
        runs.append((vectors_from_trace(data, like=loaded[0], label=args.sim_label, source=args.reference_sim), "simulation"))
    comparison = compare_channels(runs, tolerance=args.tolerance)
    out = write_channel_results(comparison, args.out, overwrite=args.overwrite)
    names = comparison.to_dict()["names"]
    print(f"{PROG}: {len(runs)} runs, {len(comparison.pairs)} pairs, channels {names['measurement']} / "
          f"{names['control']} -> {out}")
    for a, b, diffs in comparison.pairs:
        print(f"  {b} - {a}: " + ", ".join(f"max |d {d.name}| {d.max_abs:.4g}" for d in diffs))
    return 0


def _read_trace_text(path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise BagError(f"{path}: cannot read the simulation trace ({err.strerror or err})") from None


def _main(argv) -> int:
    parser = _parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    if args.labels is not None and len(args.labels) != len(args.bags):
        parser.error(f"--labels: {len(args.labels)} labels for {len(args.bags)} bags")
    if (args.step_time is None) != (args.step_amplitude is None):
        parser.error("--step-time and --step-amplitude go together")
    labels = args.labels or [Path(b).name for b in args.bags]
    labels_all = [*labels, args.sim_label] if args.reference_sim else labels
    if len(set(labels_all)) != len(labels_all):
        parser.error(f"labels must be unique, got {labels_all} (use --labels / --sim-label)")
    if Path(args.out).exists() and not args.overwrite:
        # Checked before reading anything: no work is done for a folder that cannot be written.
        raise FileExistsError(f"{args.out} exists already (use --overwrite to replace it)")
    loaded = [_load_bag(bag, label) for bag, label in zip(args.bags, labels)]
    if args.channels or not all(_single_channel(run) for run in loaded):
        if any(isinstance(run, LoopRun) for run in loaded):
            bad = next(run for run in loaded if isinstance(run, LoopRun))
            raise BagError(f"{bad.source}: its loop topics' joint names do not match their values: it compares only "
                           "as the SISO loop (without --channels, beside other single-channel bags)")
        return _compare_channels(args, loaded)
    runs = [(run if isinstance(run, LoopRun) else _siso_run(run), "bag") for run in loaded]
    if args.reference_sim:
        runs.append((load_simulation(args.reference_sim, label=args.sim_label), "simulation"))
    comparison = compare_runs(runs, step_time=args.step_time, step_amplitude=args.step_amplitude,
                              tolerance=args.tolerance)
    out = write_results(comparison, args.out, overwrite=args.overwrite)
    print(f"{PROG}: {len(runs)} runs, {len(comparison.pairs)} pairs -> {out}")
    for r in comparison.runs:
        m = r.metrics
        print(f"  {r.run.label}: rise {m.rise_time:.4g} s, overshoot {m.overshoot_percent:.3g} %, "
              f"settling {m.settling_time:.4g} s, IAE {m.iae:.4g}, peak |u| {m.peak_control:.4g}")
    return 0


def main(argv=None) -> int:
    """Entry point of ``lpv-compare-bags``; returns the exit status (module docstring)."""
    return run_cli(_main, argv)


if __name__ == "__main__":
    raise SystemExit(main())
