"""The figures of the tools (paper Figs. 3-8, reduction error plots), with every curve identifiable.

Conventions of every figure here:

- a model or controller has one colour; a frozen rho value has one line style, and the legend
  names both (``G`` ... in colour, ``rho = -1`` ... in grey with its style);
- where curves of different models may coincide (G and G_red, K and K_red), the first is drawn
  widest and each later one narrower on top, so a coinciding curve shows as a thin line inside a
  wide one; the captions say so;
- 9.5 x 5 inches at 120 dpi, the legends outside the axes (no legend hides a curve).

Each writer returns ``(file name, caption)`` pairs; the reports put the caption under the figure.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["RHO_STYLES", "COLOURS", "paper_figures", "closed_loop_figures", "reduction_error_figure", "rho_grid",
           "COINCIDE_NOTE"]

FIGSIZE = (9.5, 5.0)
DPI = 120
COLOURS = ("k", "tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange")
RHO_STYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 3)))
WIDTHS = (3.2, 2.0, 1.0, 0.6, 0.4, 0.3)
COINCIDE_NOTE = ("Widths decrease in legend order, so where curves coincide the later (narrower) one runs inside "
                 "the earlier one.")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def rho_grid(G, normalised) -> np.ndarray:
    """Physical points: each normalised value applied to every parameter at once."""
    d = np.asarray(normalised, dtype=float)
    return np.stack([p.denormalise(d) for p in G.parameters], axis=1) if G.parameters else np.zeros((len(d), 0))


def _rho_label(row) -> str:
    return "rho = " + ", ".join(f"{v:g}" for v in row) if len(row) else "LTI"


def family_plot(ax, plot: str, x, curves: dict, rho: np.ndarray) -> None:
    """One colour and width per entry of ``curves`` (name -> rows over ``rho``), one style per rho; two legends."""
    from matplotlib.lines import Line2D

    draw = getattr(ax, plot)
    handles = []
    for i, (name, rows) in enumerate(curves.items()):
        c, w = COLOURS[i % len(COLOURS)], WIDTHS[min(i, len(WIDTHS) - 1)]
        for j, row in enumerate(np.atleast_2d(rows)):
            draw(x, row, color=c, lw=w, ls=RHO_STYLES[j % len(RHO_STYLES)])
        handles.append(Line2D([], [], color=c, lw=max(w, 1.5), label=name))
    styles = [Line2D([], [], color="0.35", lw=1.3, ls=RHO_STYLES[j % len(RHO_STYLES)], label=_rho_label(r))
              for j, r in enumerate(rho)]
    # one legend (models by colour, then the frozen rho values by style) outside the axes: it hides no curve
    header = Line2D([], [], lw=0, label="frozen:")
    ax.legend(handles=handles + [header] + styles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.grid(True, which="both", alpha=0.25)


def _save(fig, folder: Path, name: str, caption: str, out: list) -> None:
    fig.tight_layout()
    fig.savefig(folder / name, dpi=DPI, bbox_inches="tight")  # the legends outside the axes included
    _plt().close(fig)
    out.append((name, caption))


def paper_figures(folder: Path, G, models: dict, *, rho_normalised, omega, t) -> list[tuple[str, str]]:
    """Figs. 3-5: sigma of the models, sigma of the error systems ``G - model``, frozen step responses.

    ``models`` maps a label (``G``, ``G_red``, ``G_red_modal``) to a system; the one that is ``G``
    itself is left out of Fig. 4.
    """
    from ..core.analysis import frozen_sigma, frozen_step
    from ..core.interconnections import difference

    plt = _plt()
    rho = rho_grid(G, rho_normalised)
    rtxt = ", ".join(f"{r[0]:g}" for r in rho) if G.parameters else ""
    out: list = []
    fig, ax = plt.subplots(figsize=FIGSIZE)
    family_plot(ax, "loglog", omega, {n: frozen_sigma(m, rho, omega)[:, :, 0] for n, m in models.items()}, rho)
    ax.set(xlabel="frequency [rad/s]", ylabel="max singular value", title=f"Fig. 3: open loop, frozen rho in {{{rtxt}}}")
    _save(fig, folder, "fig3_sigma_open_loop.png",
          "Fig. 3: frequency response of the models at frozen rho (colour: model, style: rho). The reduced models lie "
          "on G at low frequency. " + COINCIDE_NOTE, out)
    errors = {f"G - {n}": np.maximum(frozen_sigma(difference(G, m), rho, omega)[:, :, 0], 1e-12)
              for n, m in models.items() if m is not G}
    fig, ax = plt.subplots(figsize=FIGSIZE)
    family_plot(ax, "loglog", omega, errors, rho)
    ax.set(xlabel="frequency [rad/s]", ylabel="max singular value", title=f"Fig. 4: error systems, frozen rho in {{{rtxt}}}")
    _save(fig, folder, "fig4_sigma_error.png",
          "Fig. 4: frequency response of the error systems at frozen rho (colour: error system, style: rho); "
          "each is below its certified bound (bound table).", out)
    fig, ax = plt.subplots(figsize=FIGSIZE)
    family_plot(ax, "plot", t, {n: frozen_step(m, rho, t)[:, 0, 0, :] for n, m in models.items()}, rho)
    ax.set(xlabel="time [s]", ylabel="y", title=f"Fig. 5: open-loop step responses, frozen rho in {{{rtxt}}}")
    _save(fig, folder, "fig5_step.png",
          "Fig. 5: open-loop step responses at frozen rho (colour: model, style: rho). " + COINCIDE_NOTE, out)
    return out


def closed_loop_figures(folder: Path, evals: dict, *, rho_normalised) -> list[tuple[str, str]]:
    """Figs. 6-8 and the time-varying runs from the evaluations (controller name -> ControllerEvaluation)."""
    plt = _plt()
    first = next(iter(evals.values()))
    rho = first.rho_plot
    omega, t = first.omega, first.t
    out: list = []
    fig, ax = plt.subplots(figsize=FIGSIZE)
    family_plot(ax, "loglog", omega, {n: ev.sigma_T for n, ev in evals.items()}, rho)
    ax.set(xlabel="frequency [rad/s]", ylabel="|T| = |y/r|", title="Fig. 6: closed loop with the full G, frozen rho")
    _save(fig, folder, "fig6_closed_loop_sigma.png",
          "Fig. 6: closed-loop frequency response T = y/r with the full plant (colour: controller, style: rho). "
          + COINCIDE_NOTE, out)
    fig, axs = plt.subplots(2, 1, figsize=(FIGSIZE[0], 7.5), sharex=True)
    family_plot(axs[0], "plot", t, {n: ev.y_step for n, ev in evals.items()}, rho)
    family_plot(axs[1], "plot", t, {n: ev.u_step for n, ev in evals.items()}, rho)
    axs[0].set(ylabel="y", title="Fig. 7: closed-loop step responses with the full G, frozen rho")
    axs[1].set(xlabel="time [s]", ylabel="u")
    _save(fig, folder, "fig7_closed_loop_step.png",
          "Fig. 7: closed-loop step responses (y above, u below) at frozen rho with the full plant (colour: controller, "
          "style: rho). " + COINCIDE_NOTE, out)
    fig, ax = plt.subplots(figsize=FIGSIZE)
    family_plot(ax, "loglog", omega, {n: ev.sigma_K for n, ev in evals.items()}, rho)
    ax.set(xlabel="frequency [rad/s]", ylabel="|K|", title="Fig. 8: controllers, frozen rho")
    _save(fig, folder, "fig8_controller_sigma.png",
          "Fig. 8: frequency response of the controllers at frozen rho (colour: controller, style: rho). "
          + COINCIDE_NOTE, out)
    n_prof = len(first.time_varying)
    if n_prof:
        fig, axs = plt.subplots(n_prof + 1, 1, figsize=(FIGSIZE[0], 2.4 * (n_prof + 1)), sharex=True)
        for k, run in enumerate(first.time_varying):
            axs[0].plot(run.trace.t, run.trace.rho[:, 0], color="0.3", ls=RHO_STYLES[k % len(RHO_STYLES)], label=run.name)
        axs[0].set(ylabel="rho_1", title="time-varying scheduling rho(t) (sampled-data loop)")
        axs[0].legend(fontsize=8)
        for i, (name, ev) in enumerate(evals.items()):
            for k, run in enumerate(ev.time_varying):
                axs[k + 1].plot(run.trace.t, run.trace.y[:, run.channel], color=COLOURS[i % len(COLOURS)],
                                lw=WIDTHS[min(i, len(WIDTHS) - 1)], label=name)
                axs[k + 1].set(ylabel=f"y ({run.name})")
        axs[1].legend(fontsize=8)
        axs[-1].set(xlabel="time [s]")
        _save(fig, folder, "fig_time_varying_step.png",
              "Step responses under time-varying rho(t) (sine, ramps, random rate-limited), one panel per profile "
              "(colour: controller). " + COINCIDE_NOTE, out)
    return out


def reduction_error_figure(path: Path, G, reduction, *, omega=(1e-2, 1e1)) -> str:
    """Sigma of ``G - G_r`` and ``G - G_bt`` (baseline) at five frozen rho, with the certified bound; the caption.

    ``omega``: the frequency range [rad/s] (300 points, log spaced).
    """
    from ..core.analysis import frozen_sigma
    from ..core.document import load_system
    from ..core.interconnections import difference

    plt = _plt()
    red = reduction.document.system
    baseline = load_system(reduction.folder / "baseline_model.json").system
    s = reduction.summary
    rho = rho_grid(G, (-1.0, -0.5, 0.0, 0.5, 1.0))
    w = np.logspace(np.log10(omega[0]), np.log10(omega[1]), 300)
    fig, ax = plt.subplots(figsize=FIGSIZE)
    family_plot(ax, "loglog", w, {"G - G_r (optimised)": frozen_sigma(difference(G, red), rho, w)[:, :, 0],
                                  "G - G_bt (baseline)": frozen_sigma(difference(G, baseline), rho, w)[:, :, 0]}, rho)
    ax.axhline(s["certified_bound"], color=COLOURS[0], lw=0.8, ls=(0, (8, 4)))
    ax.text(w[0], s["certified_bound"], f" certified bound of G - G_r: {s['certified_bound']:.3g}", va="bottom", fontsize=8)
    ax.set(xlabel="frequency [rad/s]", ylabel="max singular value",
           title=f"error system, order {s['order']}, {s['structure']}")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return (f"Error of the order-{s['order']} {s['structure']} model (black) and of its balanced-truncation start "
            f"(red) at frozen rho (style); the dashed line is the certified bound {s['certified_bound']:.3g}.")
