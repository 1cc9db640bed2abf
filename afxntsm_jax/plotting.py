"""Figures (matplotlib, imported lazily): trajectories, and `save_figure`, through which every figure
of the package is written."""

import os

import numpy as np

from ._io import atomic_write

#: Figure formats by file suffix.
FORMATS = ("png", "pdf", "svg")


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_format(path, what="figure") -> str:
    """The format named by the suffix of ``path`` (one of `FORMATS`); ValueError naming ``what`` otherwise."""
    fmt = os.path.splitext(str(path))[1].lstrip(".").lower()
    if fmt not in FORMATS:
        raise ValueError(f"{what} {str(path)!r} must end in {', '.join('.' + f for f in FORMATS)}")
    return fmt


def save_figure(fig, path, *, dpi=110):
    """Writes ``fig`` to exactly ``path`` (format from its suffix), atomically, and closes it."""
    fmt = figure_format(path)
    try:
        atomic_write(path, lambda f: fig.savefig(f, format=fmt, dpi=dpi))
    finally:
        pyplot().close(fig)


def plot_trajectory(sol, path, *, title="", t_f=None):
    """2×4 grid: per joint, q vs q_d (rad), e (rad), u (N·m), s; fault time marked."""
    plt = pyplot()
    tr = sol.trajectory
    t, o = np.asarray(tr.t), tr.outputs
    n = tr.q.shape[-1]
    fig, axes = plt.subplots(4, n, figsize=(5 * n, 10), sharex=True, squeeze=False)
    rows = [
        ("position (rad)", [(tr.q, "q"), (o.q_d, "q_d")]),
        ("tracking error e (rad)", [(o.e, "e")]),
        ("control input u (N·m)", [(o.u, "u")]),
        ("sliding variable s", [(o.s, "s")]),
    ]
    for r, (ylabel, series) in enumerate(rows):
        for j in range(n):
            ax = axes[r, j]
            for y, label in series:
                ax.plot(t, np.asarray(y)[:, j], label=f"{label}{j + 1}", lw=1.2,
                        ls="--" if label == "q_d" else "-")
            if t_f is not None and np.isfinite(t_f) and t_f <= t[-1]:
                ax.axvline(t_f, color="gray", ls=":", lw=1, label="fault")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(f"joint {j + 1}")
                ax.legend(loc="best", fontsize=8)
            if r == 3:
                ax.set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path)


def heatmaps(grids, titles, xlabels, ylabels, path, *, log=False, fmt="{:.3g}", vmin=None, vmax=None,
             cmap="viridis", suptitle="", xlabel="", ylabel="", marks=None):
    """A rows × columns figure of annotated heat maps, one colour scale for all: ``grids[r][c]`` is a
    2-D array (NaN: blank, marked "—", or by the string of ``marks[r][c]`` there if non-empty),
    ``titles[r][c]`` its title; ``log`` a logarithmic scale."""
    from matplotlib.colors import LogNorm, Normalize

    plt = pyplot()
    rows, cols = len(grids), max(len(g) for g in grids)
    values = np.concatenate([np.ravel(g) for row in grids for g in row])
    finite = values[np.isfinite(values) & ((values > 0) if log else True)]
    lo = vmin if vmin is not None else (finite.min() if finite.size else 1.0)
    hi = vmax if vmax is not None else (finite.max() if finite.size else 10.0)
    norm = LogNorm(lo, max(hi, lo * 1.001)) if log else Normalize(lo, hi if hi > lo else lo + 1)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols + 1.5, 2.9 * rows + 0.8), squeeze=False,
                             layout="constrained")
    for r in range(rows):
        for c in range(cols):
            ax = axes[r, c]
            if c >= len(grids[r]):
                ax.axis("off")
                continue
            z = np.asarray(grids[r][c], float)
            shown = np.where(np.isfinite(z) & ((z > 0) if log else True), z, np.nan)
            im = ax.imshow(shown, norm=norm, cmap=cmap, aspect="auto")
            for (i, j), v in np.ndenumerate(z):
                dark = np.isfinite(shown[i, j]) and np.dot(im.cmap(norm(shown[i, j]))[:3], (0.299, 0.587, 0.114)) < 0.5
                mark = marks[r][c][i][j] if marks is not None else ""
                text = mark or ("—" if not np.isfinite(v) else fmt.format(v))
                ax.text(j, i, text, ha="center", va="center", fontsize=8, color="white" if dark else "black")
            ax.set_xticks(range(z.shape[1]), xlabels, fontsize=8)
            ax.set_yticks(range(z.shape[0]), ylabels, fontsize=8)
            ax.set_title(titles[r][c], fontsize=9)
            if r == rows - 1:
                ax.set_xlabel(xlabel)
            if c == 0:
                ax.set_ylabel(ylabel)
    fig.colorbar(im, ax=axes, shrink=0.8)
    fig.suptitle(suptitle, fontsize=10)
    save_figure(fig, path, dpi=120)
