"""Figures of trajectories (matplotlib, imported lazily; PNG output)."""

import numpy as np


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_trajectory(sol, path, *, title="", t_f=None):
    """2×4 grid: per joint, q vs q_d (rad), e (rad), u (N·m), s; fault time marked."""
    plt = _mpl()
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
    fig.savefig(path, dpi=110)
    plt.close(fig)
