"""``lpv-compare-bags`` for MIMO loops: every channel under the document's names, per-channel differences.

A loop whose measurement, control or reference topic carries several joints (a model document's
loop, docs/topics.md) is compared channel by channel (:mod:`lpv_reduction_ros.core.loop_runs`):
the names of every topic must be the same in every run (else
:class:`~lpv_reduction_ros.core.errors.ChannelNamesError`, exit 2 with one line); for every pair of
runs the RMS and maximum of the difference of every output and control channel on their common
stamps. An offline trace (``LoopTrace.to_dict()``) joins with as many columns as the bags' channels
(it carries no signal names: it takes the first bag's). The results folder holds ``metrics.json``
(format ``lpv-bag-comparison``, ``"mode": "channels"``), ``differences.csv`` (one row per pair and
channel), ``metrics.md`` and ``y.png`` / ``u.png`` (one panel per channel).
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.document import atomic_write_text
from ..core.errors import BagError, ConfigError, MetricsError
from ..core.loop_runs import ChannelDifference, LoopVectors, channel_differences, check_same_channels, trace_array
from ..core.results import atomic_result_folder

__all__ = ["ChannelComparison", "compare_channels", "vectors_from_trace", "write_channel_results"]

FORMAT_NAME = "lpv-bag-comparison"
FORMAT_VERSION = 1


@dataclass(frozen=True, eq=False)
class ChannelComparison:
    """The runs (with their kinds) and every pair's per-channel differences."""

    runs: tuple[tuple[LoopVectors, str], ...]
    pairs: tuple[tuple[str, str, tuple[ChannelDifference, ...]], ...]
    tolerance: float

    def to_dict(self) -> dict:
        first = self.runs[0][0]
        return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "mode": "channels",
                "settings": {"stamp_tolerance": self.tolerance},
                "names": {"measurement": list(first.names["y"]), "control": list(first.names["u"]),
                          "reference": list(first.names["r"])},
                "runs": [{"label": r.label, "kind": kind, "source": r.source, "n_samples": int(r.t.size),
                          "t_start": float(r.t[0]), "t_end": float(r.t[-1]), "scheduling": list(r.names["rho"])}
                         for r, kind in self.runs],
                "differences": [{"a": a, "b": b, "channels": [d.to_dict() for d in diffs]} for a, b, diffs in self.pairs]}


def compare_channels(runs: list[tuple[LoopVectors, str]], *, tolerance: float = 1e-6) -> ChannelComparison:
    """Names checked equal in every run (ChannelNamesError), then every pair's channel differences."""
    if not runs:
        raise ConfigError("no runs to compare")
    labels = [r.label for r, _ in runs]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"run labels must be unique, got {labels}")
    check_same_channels([r for r, _ in runs])
    pairs = []
    for i in range(len(runs)):
        for j in range(i + 1, len(runs)):
            a, b = runs[i][0], runs[j][0]
            try:
                pairs.append((a.label, b.label, channel_differences(a, b, tolerance=tolerance)))
            except MetricsError as err:  # no common stamp
                raise MetricsError(f"runs {a.label!r} and {b.label!r}: {err}") from None
    return ChannelComparison(runs=tuple(runs), pairs=tuple(pairs), tolerance=tolerance)


def vectors_from_trace(data, *, like: LoopVectors, label: str, source: str) -> LoopVectors:
    """An offline trace as a run with ``like``'s channel names (its y, u, r need ``like``'s column counts)."""
    if isinstance(data, dict) and "t" not in data and isinstance(data.get("trace"), dict):
        data = data["trace"]
    if not isinstance(data, dict):
        raise BagError(f"{source}: a simulation trace must be a JSON object")
    t = trace_array(data, "t", source).reshape(-1)
    n = t.shape[0]
    if n == 0 or np.any(np.diff(t) <= 0.0):
        raise BagError(f"{source}: trace 't' must be non-empty and strictly increasing")
    arrays = {}
    for role in ("y", "u", "r"):
        arr = trace_array(data, role, source)
        arr = arr.reshape(n, 1) if arr.ndim == 1 else arr
        want = len(like.names[role])
        if arr.shape != (n, want):
            raise BagError(f"{source}: trace {role!r} has shape {arr.shape}, expected ({n}, {want}) like the bags' "
                           f"{list(like.names[role])}")
        arrays[role] = arr
    rho = trace_array(data, "rho", source) if "rho" in data else np.zeros((n, 0))
    rho = rho.reshape(n, 1) if rho.ndim == 1 else rho
    names = data.get("names") or [f"rho_{i + 1}" for i in range(rho.shape[1] if rho.ndim == 2 else 0)]
    if rho.ndim != 2 or rho.shape[0] != n or len(names) != rho.shape[1] or not all(isinstance(x, str) for x in names):
        raise BagError(f"{source}: trace 'rho' has shape {rho.shape} for the names {names!r}")
    return LoopVectors(label=label, source=source, t=t, rho=np.ascontiguousarray(rho, dtype=float),
                       names={**{k: like.names[k] for k in ("y", "u", "r")}, "rho": tuple(names)}, **arrays)


def _csv(comparison: ChannelComparison) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["a", "b", "role", "name", "n_common", "rms", "max_abs"])
    for a, b, diffs in comparison.pairs:
        writer.writerows([a, b, d.role, d.name, d.n_common, repr(d.rms), repr(d.max_abs)] for d in diffs)
    return buf.getvalue()


def _markdown(comparison: ChannelComparison, figures: list[str]) -> str:
    lines = ["# Bag comparison (channels)", "", "Per-channel differences on common stamps (b - a); the names are the "
             "recorded joint names, the same in every run.", "",
             "| a | b | channel | common samples | RMS | max abs |", "|---|---|---|---|---|---|"]
    for a, b, diffs in comparison.pairs:
        lines += [f"| {a} | {b} | {d.role}: {d.name} | {d.n_common} | {d.rms:.6g} | {d.max_abs:.6g} |" for d in diffs]
    lines += ["", "Sources:", ""] + [f"- {r.label} ({kind}): `{r.source}`" for r, kind in comparison.runs]
    lines += [""] + [f"![{Path(f).stem}]({f})\n" for f in figures]
    return "\n".join(lines) + "\n"


def _plots(comparison: ChannelComparison, directory: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    runs = [r for r, _ in comparison.runs]
    for role, title in (("y", "measurement"), ("u", "control")):
        names = runs[0].names[role]
        fig, axes = plt.subplots(len(names), 1, figsize=(9, 2.5 + 2.0 * len(names)), squeeze=False, sharex=True)
        for j, name in enumerate(names):
            for i, run in enumerate(runs):  # later runs narrower, on top (coinciding runs stay visible)
                axes[j, 0].plot(run.t, getattr(run, role)[:, j], lw=max(3.0 - 0.8 * i, 0.6), color=f"C{i % 10}",
                                label=run.label)
            axes[j, 0].set_ylabel(name)
            axes[j, 0].grid(True, alpha=0.3)
        axes[0, 0].set_title(f"{title} channels (later runs narrower, on top)")
        axes[0, 0].legend(fontsize="small")
        axes[-1, 0].set_xlabel("t [s]")
        fig.tight_layout()
        fig.savefig(directory / f"{role}.png", dpi=120)
        plt.close(fig)
        written.append(f"{role}.png")
    return written


def write_channel_results(comparison: ChannelComparison, out_dir, *, overwrite: bool = False) -> Path:
    """Write the results folder (module docstring) completely or not at all."""
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists already (use --overwrite to replace it)")
    with atomic_result_folder(out, overwrite=overwrite) as tmp:
        figures = _plots(comparison, tmp)
        doc = {**comparison.to_dict(), "figures": figures}
        atomic_write_text(tmp / "metrics.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
        atomic_write_text(tmp / "differences.csv", _csv(comparison))
        atomic_write_text(tmp / "metrics.md", _markdown(comparison, figures))
    return out
