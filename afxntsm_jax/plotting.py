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
