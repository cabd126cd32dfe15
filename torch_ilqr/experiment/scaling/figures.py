"""The scaling report's figures: time (and peak memory) against n, N or B, log-log, with fits."""

from __future__ import annotations

import numpy as np

from torch_ilqr.experiment.scaling.fitting import power_law_fit
from torch_ilqr.experiment.scaling.verdicts import MEMORY, SERIES, series

STYLE = {"fom_per_iteration": ("C0", "o", "--"), "fom_total": ("C0", "o", "-"),
         "bt_setup": ("C1", "s", "-"), "lqgbt_setup": ("C2", "D", "-"),
         "bt_rom_per_iteration": ("C1", "v", "--"), "bt_rom_total": ("C1", "v", ":"),
         "lqgbt_rom_per_iteration": ("C2", "^", "--"), "lqgbt_rom_total": ("C2", "^", ":"),
         "bt_path": ("C1", "x", "-."), "lqgbt_path": ("C2", "x", "-."),
         "fom": ("C0", "o", "-"), "bt": ("C1", "s", "-"), "lqgbt": ("C2", "D", "-")}
PLOTTED = ("fom_per_iteration", "fom_total", "bt_setup", "lqgbt_setup", "bt_rom_total",
           "lqgbt_rom_total", "bt_path", "lqgbt_path")
FITTED = ("fom_per_iteration", "fom_total", "bt_setup", "lqgbt_setup")


def plot_axis(rows, x: str, title: str, clock: str = "cpu", thesis_slope: float | None = None):
    """Times against x (log-log) on ``clock``, FOM solves stopped at the limit as open
    triangles (lower bounds); peak memory beside."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, mx) = plt.subplots(1, 2, figsize=(12, 4.8), layout="constrained",
                                 gridspec_kw={"width_ratios": [2, 1]})
    for name in PLOTTED:
        xs, ts = series(rows, x, name, clock)
        if not xs:
            continue
        color, marker, ls = STYLE[name]
        label = SERIES[name].label
        if len(set(xs)) >= 2 and name in FITTED:
            label += f" (∝ {x}^{power_law_fit(xs, ts).exponent:.2f})"
        ax.plot(xs, ts, marker=marker, ls=ls, color=color, label=label)
    lower = "wall_s" if clock == "wall" else "cpu_s"
    stopped = [(r[x], s[lower]) for r in rows if r.get("fom") for s in r["fom"]["stopped"]
               if s.get(lower)]
    if stopped:
        ax.plot(*zip(*stopped, strict=True), "^", mfc="none", color="C0", ms=10,
                label="FOM iLQR stopped at the limit (lower bound)")
    xs, ts = series(rows, x, "fom_per_iteration", clock)
    if thesis_slope and xs:
        ref = np.array([xs[0], xs[-1]], dtype=float)
        ax.plot(ref, ts[-1] * (ref / xs[-1]) ** thesis_slope, color="gray", lw=1.5,
                ls=(0, (1, 2)), label=f"thesis: ∝ {x}^{thesis_slope:g} (through the last FOM "
                                      "per-iteration point)")
    ax.set(xscale="log", yscale="log", xlabel=x, ylabel=f"{clock} time [s]", title=title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    for kind in MEMORY:
        xs, ms = series(rows, x, kind)
        if xs:
            color, marker, ls = STYLE[kind]
            mx.plot(xs, ms, marker=marker, ls=ls, color=color, label=MEMORY[kind])
    mx.set(xscale="log", yscale="log", xlabel=x, ylabel="peak RSS [GB]", title="memory")
    mx.grid(True, which="both", alpha=0.3)
    mx.legend(fontsize=7)
    return fig
