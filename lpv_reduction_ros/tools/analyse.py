"""``lpv-analyse``: certified induced-L2 bound and frozen-grid and time-varying lower bounds of an LFT system.

The system is either the paper's mass-spring-damper benchmark given by options, or a model
document (``--model FILE``, docs/document-format.md). Prints the certified bound (with its
verification margin and the solver's status), the largest frozen-parameter H-infinity norm on a
grid (a lower bound of the induced L2 norm), the worst-case time-varying lower bound (the gain of
a simulated input and switching rho(t) found by search, core/tightness.py; ``--no-time-varying``
skips it) and timings, as text or as JSON (``--json``: the JSON
document is the only thing written to stdout). ``--out FILE`` also writes the JSON atomically.

Examples
--------
::

    python -m lpv_reduction_ros.tools.analyse                      # the paper's N = 10, n_rho = 1
    python -m lpv_reduction_ros.tools.analyse --n-masses 25 --n-rho 5 --coupling symmetric --json
    python -m lpv_reduction_ros.tools.analyse --model results/plant.json --out bound.json
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Sequence

import numpy as np

from .. import __version__
from ..core.analysis import (AUTO_SDP_VARIABLES, BOUND_METHODS, MULTIPLIER_CLASSES, VERIFY_MARGIN, certified_l2_bound, frozen_hinf_grid,
                             parameter_grid)
from ..core.document import load_system
from ..core.sources import model_source
from ..core.tightness import TightnessSettings, time_varying_lower_bound
from ..core.errors import ConfigError
from ..core.lft import LFTSystem
from .cli_common import (ArgumentParser, add_benchmark_options, benchmark_options_given, benchmark_spec_from_args,
                         dumps_json, run_cli, stdout_to_stderr, write_json)

__all__ = ["main", "build_parser", "lmi_dimensions", "frozen_grid", "analyse_system", "format_report"]

PROG = "lpv-analyse"


def build_parser() -> ArgumentParser:
    """The command-line parser of ``lpv-analyse``."""
    parser = ArgumentParser(
        prog=PROG,
        description="Certified induced-L2 bound (constant Lyapunov matrix, D/G multipliers, verified in numpy) "
                    "and frozen-grid H-infinity lower bound of an LFT system: the paper's benchmark given by "
                    "options, or a model document (--model).",
    )
    parser.add_argument("--model", metavar="FILE", default=None,
                        help="model document (JSON, docs/document-format.md); excludes the benchmark options")
    add_benchmark_options(parser)
    a = parser.add_argument_group("analysis")
    a.add_argument("--method", choices=("auto", *sorted(BOUND_METHODS)), default="auto",
                   help="route of the certified bound: the SDP, or the Riccati route (X eliminated; for large models); "
                        f"auto: the SDP up to {AUTO_SDP_VARIABLES} unknowns (default auto; docs/analysis.md)")
    a.add_argument("--multipliers", choices=tuple(MULTIPLIER_CLASSES), default="dg",
                   help="multiplier class of a second certified bound reported beside the D/G one: full-block "
                        "(full-block S-procedure, vertex conditions at all 2^n_rho vertices, n_rho <= 10), "
                        "full-block-banded (couplings between neighbouring parameters only), full-block-pairs "
                        "(a sum of pieces on pairs of neighbouring parameters, 4 vertex conditions each, any n_rho) "
                        "or full-block-diagonal (no couplings between parameters); default dg (the D/G bound only)")
    a.add_argument("--solver", choices=("clarabel", "scs"), default="clarabel",
                   help="SDP solver tried first (the other one is the fallback; default clarabel)")
    a.add_argument("--margin", type=float, default=VERIFY_MARGIN,
                   help=f"relative margin of the numpy verification of the certificate (default {VERIFY_MARGIN:g})")
    a.add_argument("--grid-points", type=int, default=21, metavar="N",
                   help="frozen grid: points per parameter, equally spaced over its range (default 21)")
    a.add_argument("--max-grid-points", type=int, default=500, metavar="M",
                   help="frozen grid: at most M points; a larger product grid is replaced by the diagonal (all "
                        "parameters at the same relative position), the vertices if few enough, and seeded random "
                        "points (default 500)")
    a.add_argument("--no-time-varying", dest="time_varying", action="store_false",
                   help="skip the worst-case time-varying lower bound (a search over switching rho(t) and inputs, "
                        "evaluated by exact simulation; core/tightness.py)")
    a.add_argument("--tv-max-steps", type=int, default=TightnessSettings().max_steps, metavar="N",
                   help="time-varying lower bound: at most N held-input steps on its horizon "
                        f"(default {TightnessSettings().max_steps})")
    o = parser.add_argument_group("output")
    o.add_argument("--json", action="store_true", help="print the result as JSON (and nothing else) on stdout")
    o.add_argument("--out", metavar="FILE", default=None, help="also write the JSON result to FILE (atomically)")
    return parser


def lmi_dimensions(system: LFTSystem) -> dict:
    """Size of the certified-bound SDP of ``system`` (after merging blocks per parameter).

    ``lmi_size`` is the order of the big LMI (``nx + q + nu + ny``); ``n_variables`` counts the
    scalar unknowns: symmetric X, one symmetric D_j and one skew G_j per parameter, and gamma.
    """
    merged = system.merged()
    sizes = [b.size for b in merged.blocks]
    nx = merged.nx
    n_vars = nx * (nx + 1) // 2 + sum(r * (r + 1) // 2 + r * (r - 1) // 2 for r in sizes) + 1
    return {"nx": nx, "q": merged.nw, "nu": merged.nu, "ny": merged.ny,
            "merged_block_sizes": sizes, "lmi_size": nx + merged.nw + merged.nu + merged.ny, "n_variables": n_vars}


def frozen_grid(system: LFTSystem, *, grid_points: int, max_grid_points: int) -> tuple[np.ndarray, str]:
    """Physical parameter points for the frozen lower bound, and a description of them.

    The product grid of ``grid_points`` values per parameter if it has at most
    ``max_grid_points`` points. Otherwise :func:`parameter_grid`'s sample (vertices when few
    enough, seeded random points) plus the diagonal: every parameter at the same relative
    position of its range, ``grid_points`` positions. The diagonal holds the frozen models in which
    all parameters are equal, e.g. the softest chain of the benchmark, which random points of many
    parameters almost never come near.
    """
    grid = parameter_grid(system, points_per_parameter=grid_points, max_points=max_grid_points)
    if system.n_parameters == 0 or grid_points ** system.n_parameters <= max_grid_points:
        return grid, "full product grid"
    t = np.linspace(0.0, 1.0, grid_points)
    diagonal = np.stack([p.lo + t * (p.hi - p.lo) for p in system.parameters], axis=1)
    return np.vstack([diagonal, grid]), "diagonal, plus vertices if few enough and seeded random points"


def analyse_system(system: LFTSystem, *, method: str = "auto", solver: str = "clarabel", margin: float = VERIFY_MARGIN,
                   grid_points: int = 21, max_grid_points: int = 500,
                   tightness: TightnessSettings | None = TightnessSettings(), multipliers: str = "dg") -> dict:
    """Certified bound, frozen-grid and time-varying lower bounds of ``system`` as a JSON-ready dict.

    Keys: ``certified_bound`` (:meth:`L2Bound.to_dict` plus the SDP size), ``frozen_lower_bound``
    (maximum, where, peak frequency, grid size), ``time_varying_lower_bound``
    (:meth:`~lpv_reduction_ros.core.tightness.TimeVaryingLowerBound.to_dict`, or ``{"skipped": true}``
    with ``tightness=None``), ``gap_ratio`` (bound / frozen maximum), ``tightness_ratio`` (bound /
    time-varying lower bound) and ``timings`` (seconds). With ``multipliers`` other than ``"dg"``
    also ``multiplier_bound``: that class's certified bound (:meth:`L2Bound.to_dict`, started from the
    D/G bound, never above it) and its ratio to the time-varying lower bound. Errors of the core (unstable system,
    solver failure, ...) propagate.
    """
    if grid_points < 2:
        raise ConfigError(f"--grid-points must be at least 2, got {grid_points}")
    if max_grid_points < 1:
        raise ConfigError(f"--max-grid-points must be at least 1, got {max_grid_points}")
    if not margin > 0.0:
        raise ConfigError(f"--margin must be positive, got {margin}")
    t0 = time.perf_counter()
    grid, grid_kind = frozen_grid(system, grid_points=grid_points, max_grid_points=max_grid_points)
    frozen = frozen_hinf_grid(system, grid)
    t_frozen = time.perf_counter() - t0
    if multipliers not in MULTIPLIER_CLASSES:
        raise ConfigError(f"--multipliers must be one of {sorted(MULTIPLIER_CLASSES)}, got {multipliers!r}")
    MULTIPLIER_CLASSES[multipliers].check(system.merged())  # limits before any computation
    bound = certified_l2_bound(system, method=method, solver=solver, margin=margin)
    t_mult = time.perf_counter()
    extra = (certified_l2_bound(system, solver=solver, margin=margin, multipliers=multipliers, dg_bound=bound)
             if multipliers != "dg" else None)
    t_mult = time.perf_counter() - t_mult
    k = int(frozen.values.argmax())
    t0 = time.perf_counter()
    if tightness is not None:
        tv = time_varying_lower_bound(system, settings=tightness, frozen=frozen)
        tv_dict, tv_ratio = tv.to_dict(), bound.gamma / tv.lower_bound if tv.lower_bound > 0 else None
    else:
        tv_dict, tv_ratio = {"skipped": True}, None
    t_tv = time.perf_counter() - t0
    more = {}
    if extra is not None:
        more["multiplier_bound"] = {"multipliers": multipliers, **extra.to_dict(),
                                    "tightness_ratio": extra.gamma / tv.lower_bound if tightness is not None and tv.lower_bound > 0
                                    else None}
    return {**more,
        "certified_bound": {**bound.to_dict(), **lmi_dimensions(system)},
        "frozen_lower_bound": {
            "max": frozen.max,
            "argmax": {name: float(v) for name, v in zip(system.parameter_names, frozen.argmax)},
            "peak_frequency": float(frozen.peak_frequencies[k]),
            "n_points": int(len(frozen.values)),
            "grid": grid_kind,
            "points_per_parameter": int(grid_points),
        },
        "time_varying_lower_bound": tv_dict,
        "gap_ratio": bound.gamma / frozen.max if frozen.max > 0 else None,
        "tightness_ratio": tv_ratio,
        "timings": {"certified_bound": bound.wall_time, "solver": bound.solver.solve_time, "frozen_grid": t_frozen,
                    "time_varying": t_tv, "multiplier_bound": t_mult},
    }


def _describe_model(system: LFTSystem) -> dict:
    return {
        "nx": system.nx, "nw": system.nw, "nu": system.nu, "ny": system.ny,
        "parameters": [{"name": p.name, "lo": p.lo, "hi": p.hi} for p in system.parameters],
        "blocks": [{"parameter": b.parameter, "size": b.size} for b in system.blocks],
    }


def format_report(report: dict) -> str:
    """Human-readable text of an ``lpv-analyse`` JSON report."""
    m, cb, fl, tm = report["model"], report["certified_bound"], report["frozen_lower_bound"], report["timings"]
    if m["source"] == "benchmark":
        b = m["benchmark"]
        what = (f"benchmark mass-spring-damper N={b['n_masses']}, n_rho={b['n_rho']}, coupling={b['coupling']}, "
                f"m={b['mass']:g}, d={b['damping']:g}, k0={b['k0']:g}, k_rho={b['k_rho']:g}, "
                f"rho in [{b['rho_lo']:g}, {b['rho_hi']:g}]")
    else:
        what = f"document {m['file']} (kind {m['kind']}{', name ' + m['name'] if m['name'] else ''})"
    s = cb["solver"]
    where = ", ".join(f"{k}={v:.6g}" for k, v in fl["argmax"].items()) or "(no parameters)"
    lines = [
        f"model: {what}",
        f"       nx={m['nx']}, nw={m['nw']}, nu={m['nu']}, ny={m['ny']}; SDP: LMI size {cb['lmi_size']}, "
        f"{cb['n_variables']} variables, merged blocks {cb['merged_block_sizes']}",
        f"certified L2 bound:      {cb['gamma']:.6f}",
        f"  verification:          LMI max eigenvalue {cb['max_eigenvalue']:.3e} (relative margin {cb['margin']:.1e})",
        f"  solver:                {s['solver']}, status {s['status']}, {s['iterations']} iterations, "
        f"{s['passes']} pass(es), objective {s['objective']:.6f}",
        f"frozen-grid lower bound: {fl['max']:.6f} at {where}, omega={fl['peak_frequency']:.4g} rad/s "
        f"({fl['n_points']} points, {fl['grid']})",
    ]
    tv = report["time_varying_lower_bound"]
    if not tv.get("skipped"):
        lines.append(f"time-varying lower bound: {tv['lower_bound']:.6f} (simulated gain {tv['simulated_gain']:.6f}, "
                     f"{tv['n_switches']} switches on {tv['n_segments']} segments, horizon {tv['horizon']:.4g} s, "
                     f"step {tv['step']:.3g} s)")
    mb = report.get("multiplier_bound")
    if mb is not None:
        lines.append(f"certified L2 bound ({mb['multipliers']} multipliers): {mb['gamma']:.6f} "
                     f"(LMI max eigenvalue {mb['max_eigenvalue']:.3e}; {mb['certificate']['source']})")
    if report["gap_ratio"] is not None:
        lines.append(f"bound / frozen maximum:  {report['gap_ratio']:.4f}")
    if report["tightness_ratio"] is not None:
        lines.append(f"bound / time-varying lower bound: {report['tightness_ratio']:.4f}")
    lines.append(
        f"timings:                 model {tm['build_model']:.3f} s, bound {tm['certified_bound']:.3f} s "
        f"(solver {tm['solver']:.3f} s), frozen grid {tm['frozen_grid']:.3f} s, time-varying {tm['time_varying']:.3f} s, "
        f"total {tm['total']:.3f} s"
    )
    return "\n".join(lines)


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    t0 = time.perf_counter()
    if args.model is not None:
        given = benchmark_options_given(args)
        if given:
            raise ConfigError(f"--model cannot be combined with benchmark options ({', '.join(given)})")
        doc = load_system(args.model)
        system = doc.system
        model = {"source": "document", "file": str(args.model), "kind": doc.kind, "name": doc.name, "benchmark": None}
    else:
        spec = benchmark_spec_from_args(args)
        system = model_source(benchmark=spec).load()
        model = {"source": "benchmark", "file": None, "kind": "plant", "name": "mass_spring_damper",
                 "benchmark": spec.to_dict()}
    t_model = time.perf_counter() - t0
    with stdout_to_stderr() if args.json else contextlib.nullcontext():
        if not 8 <= args.tv_max_steps <= 200_000:
            raise ConfigError(f"--tv-max-steps must be in 8..200000, got {args.tv_max_steps}")
        tightness = TightnessSettings(max_steps=args.tv_max_steps) if args.time_varying else None
        result = analyse_system(system, method=args.method, solver=args.solver, margin=args.margin, grid_points=args.grid_points,
                                max_grid_points=args.max_grid_points, tightness=tightness, multipliers=args.multipliers)
    result["timings"] = {"build_model": t_model, **result["timings"], "total": time.perf_counter() - t0}
    report = {"tool": PROG, "version": __version__, "model": {**model, **_describe_model(system)}, **result}
    text = dumps_json(report)
    if args.out is not None:
        write_json(args.out, report)
    if args.json:
        sys.stdout.write(text + "\n")
    else:
        print(format_report(report))
        if args.out is not None:
            print(f"wrote {args.out}")
    return 0


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``lpv-analyse`` (exit code 0, or 2 with a one-line ``error: ...``)."""
    return run_cli(_main, args)


if __name__ == "__main__":
    sys.exit(main())
