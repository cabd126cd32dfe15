"""The thesis's figures as matplotlib functions; each takes an optional ``ax`` and returns
the Figure.  matplotlib is imported lazily."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

BLOWUP_MARK_HEIGHT = 0.94  # axes fraction: inside the frame, clear of the title


def _axes(ax=None, figsize=(6.0, 4.0)):
    import matplotlib

    if ax is None:
        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=figsize, layout="constrained")
        return fig, ax
    return ax.figure, ax


def _integer_ticks(axis) -> None:
    """Ticks at whole numbers only (orders, indices, iterations)."""
    from matplotlib.ticker import MaxNLocator

    axis.set_major_locator(MaxNLocator(integer=True))


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def plot_trajectory(t, X, U, *, state_index: int = 0, control_index: int = 0, target=None,
                    title: str = "", ax=None):
    """Figs. 4.1-4.2: state x_{state_index} and control u_{control_index} over time.

    t (N+1,), X (N+1, n), U (N, m).
    """
    fig, ax = _axes(ax)
    t, X, U = _np(t), _np(X), _np(U)
    ax.plot(t, X[:, state_index], label=f"$x_{{{state_index + 1}}}$", color="C0")
    if target is not None:
        ax.axhline(float(target), color="C0", ls=":", lw=1, label="target")
    ax.set_xlabel("t")
    ax.set_ylabel(f"$x_{{{state_index + 1}}}$", color="C0")
    ax2 = ax.twinx()
    ax2.step(t[:-1], U[:, control_index], where="post", color="C3",
             label=f"$u_{{{control_index + 1}}}$")
    ax2.set_ylabel(f"$u_{{{control_index + 1}}}$", color="C3")
    ax.set_title(title)
    return fig


def plot_singular_values(values: Mapping[str, Sequence[float]], *, count: int = 30,
                         title: str = "Normalized singular values", ax=None):
    """Fig. 4.3: each method's values divided by its largest finite one (log scale).

    Values that are inf (modes kept exactly) are drawn as markers on the top edge.
    """
    fig, ax = _axes(ax)
    for i, (name, vals) in enumerate(values.items()):
        v = np.asarray(vals, dtype=float)[:count]
        finite = np.isfinite(v)
        scale = v[finite].max() if finite.any() else 1.0
        idx = np.arange(1, v.size + 1)
        ax.semilogy(idx[finite], v[finite] / scale, "o-", ms=3, color=f"C{i}", label=name)
        if (~finite).any():
            ax.plot(idx[~finite], np.ones((~finite).sum()), "^", color=f"C{i}", ms=8,
                    label=f"{name}: kept exactly (σ = ∞)")
    ax.set_xlabel("index")
    _integer_ticks(ax.xaxis)
    ax.set_ylabel("σ_i / σ_max (finite)")
    ax.set_title(title)
    ax.legend()
    return fig


def plot_errors_by_order(errors: Mapping[str, Mapping[int, float]], *,
                         title: str = "Open-loop output error", ax=None):
    """Fig. 4.4: ||y − y_r|| / ||y|| against ROM order, one line per method.

    An infinite error (the ROM blew up) has no value: the line breaks there, and the order
    is marked by an x near the top edge, inside the axes.
    """
    fig, ax = _axes(ax)
    ax.set_yscale("log")
    for i, (name, by_order) in enumerate(errors.items()):
        pairs = sorted((int(k), float(v)) for k, v in by_order.items())
        if not pairs:
            continue
        orders = [r for r, _ in pairs]
        values = [e if np.isfinite(e) else np.nan for _, e in pairs]  # NaN breaks the line
        if any(np.isfinite(values)):
            ax.plot(orders, values, "o-", color=f"C{i}", label=name)
        blown = [r for r, e in pairs if not np.isfinite(e)]
        if blown:
            ax.plot(blown, [BLOWUP_MARK_HEIGHT] * len(blown), "x", ms=9, color=f"C{i}",
                    transform=ax.get_xaxis_transform(), label=f"{name}: ROM blew up")
    ax.set_xlabel("ROM order r")
    _integer_ticks(ax.xaxis)
    ax.set_ylabel("||y − y_r|| / ||y||")
    ax.set_title(title)
    ax.legend()
    return fig


def plot_space_time(t, xi, Z, *, title: str = "", ax=None):
    """Figs. 4.5-4.6: a state field z(ξ, t) as an image. t (N+1,), xi (n,), Z (N+1, n)."""
    fig, ax = _axes(ax)
    Z = _np(Z)
    mesh = ax.pcolormesh(_np(xi), _np(t), Z, shading="auto", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label="z")
    ax.set_xlabel("ξ")
    ax.set_ylabel("t")
    ax.set_title(title)
    return fig


def plot_cost_history(histories: Mapping[str, Sequence[float]],
                      references: Mapping[str, float] | None = None, *,
                      title: str = "ROM cost per iLQR iteration", ax=None):
    """Fig. 4.7: cost against iteration per method; dashed lines for reference costs."""
    fig, ax = _axes(ax)
    for i, (name, h) in enumerate(histories.items()):
        h = np.asarray(h, dtype=float)
        ax.semilogy(np.arange(h.size), h, "-", color=f"C{i}", label=f"{name} (ROM cost)")
        if references and name in references:
            ax.axhline(references[name], color=f"C{i}", ls="--", lw=1,
                       label=f"{name} (FOM cost of final control)")
    ax.set_xlabel("iteration")
    _integer_ticks(ax.xaxis)
    ax.set_ylabel("J")
    ax.set_title(title)
    ax.legend()
    return fig


def plot_norms(t, series: Mapping[str, Sequence[float]], *, ylabel: str, title: str = "",
               ax=None):
    """Figs. 4.8-4.9: ||y(t)||_2 or ||u(t)||_2 per method."""
    fig, ax = _axes(ax)
    t = _np(t)
    for name, v in series.items():
        v = _np(v)
        ax.plot(t[: v.shape[0]], v, label=name)
    ax.set_xlabel("t")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend()
    return fig


def plot_series(series: Mapping[str, Mapping[int, float]],
                references: Mapping[str, float] | None = None, *, xlabel: str, ylabel: str,
                title: str = "", infinite: str = "ROM blew up", ax=None):
    """Log-scale lines of values against an integer x, dashed horizontal references.

    series: label -> {x: value}; an infinite value is drawn on the top edge, its legend entry
    saying ``infinite``.  references: label -> value.
    """
    fig = plot_errors_by_order(series, title=title, ax=ax)
    ax = fig.axes[0] if ax is None else ax
    for line in ax.lines:
        line.set_label(line.get_label().replace(": ROM blew up", f": {infinite}"))
    for i, (name, value) in enumerate((references or {}).items()):
        ax.axhline(value, color=f"C{len(series) + i}", ls="--", lw=1, label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7)
    return fig


def plot_distributions(data: Mapping[str, Mapping[str, Sequence[float]]], *, title: str = "",
                       ylabel: str = "FOM cost"):
    """Box plots of samples: one panel per group (scenario), one box per label (controller).

    data: group -> label -> samples; non-finite samples are left out and counted in the
    panel's title.
    """
    import math

    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(data), figsize=(4.0 * len(data), 3.6), squeeze=False,
                             layout="constrained")
    for ax, (group, by_label) in zip(axes[0], data.items(), strict=True):
        names = list(by_label)
        vals = [[v for v in by_label[k] if math.isfinite(v)] for k in names]
        ax.boxplot(vals, showmeans=True)
        ax.set_xticks(range(1, len(names) + 1), [n.replace(" ", "\n") for n in names],
                      fontsize=7)
        blown = {k: sum(not math.isfinite(v) for v in by_label[k]) for k in names}
        ax.set_title(group + "".join(f"\n{k}: {c} non-finite" for k, c in blown.items() if c),
                     fontsize=9)
        ax.set_ylabel(ylabel)
    fig.suptitle(title)
    return fig
