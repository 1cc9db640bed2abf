"""Reproduction of the paper's §6: Case 1 (FxNTSM) and Case 2 (AFxNTSM vs AFONTSM under a fault).

Writes fig03.png … fig17.png (the quantities of the paper's Figures 3–17),
rms_table.md and summary.json into an output folder. Thin: the scenarios,
controllers, simulator, metrics and bounds all come from `afxntsm_jax`; this
module only runs them and draws.

    python -m experiments.paper --out paper_out      # or: afxntsm paper --out paper_out
"""

import os
import sys
import time

import numpy as np

import afxntsm_jax as afx
from afxntsm_jax.plotting import pyplot, save_figure
from afxntsm_jax._bounds import T1, T2, T10

#: RMS of e1, e2 over 10 s reported in §6.2 (rad). Case 1 has no reported RMS.
PAPER_RMS = {"afxntsm": [0.0294, 0.0208], "afontsm": [0.0320, 0.0237]}
#: Fault of Case 2 (SPEC §2): F = (0, 0.7 u2) from t_f = 2 s, abrupt.
T_F = 2.0

_STYLE = {  # controller → (label, colour, line style)
    "fxntsm": ("FxNTSM", "tab:blue", "-"),
    "afxntsm": ("AFxNTSM", "tab:blue", "-"),
    "afontsm": ("AFONTSM", "tab:red", "--"),
}


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


def simulate_cases(opts=afx.SimOptions()):
    """{(case, controller): Solution} for Case 1 (fxntsm) and Case 2 (afxntsm, afontsm)."""
    runs = {}
    q0, dq0 = np.asarray(afx.PAPER_Q0), np.asarray(afx.PAPER_DQ0)
    for case, name in ((1, "fxntsm"), (2, "afxntsm"), (2, "afontsm")):
        t0 = time.perf_counter()
        system = afx.paper_system(case, controller=afx.make_controller(name))
        sol = afx.simulate(system, q0, dq0, opts)
        e1, e2 = sol.metrics.rms
        _log(f"  case {case} {name:8s} {sol.status}: RMS e = ({e1:.5f}, {e2:.5f}) rad "
             f"[{time.perf_counter() - t0:.1f} s]")
        runs[case, name] = sol
    return runs


# ----------------------------------------------------------------------------- drawing



def _mark_fault(ax, label=True):
    ax.axvline(T_F, color="0.4", ls=":", lw=1.2, label=f"fault, t_f = {T_F:g} s" if label else None)


def _positive(y):
    y = np.abs(y)
    return np.where(y > 0, y, np.nan)


def _two_panel(path, title, top, bottom, *, fault, ylabels, bottom_log=False, xlim_bottom=None):
    """Top: full horizon; bottom: a zoomed window or a log-scale view. ``top``/``bottom``:
    lists of (t, y, controller-or-label, style-overrides)."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 6.2), gridspec_kw=dict(height_ratios=[3, 2]))
    for ax, series, ylabel in zip(axes, (top, bottom), ylabels):
        for t, y, label, kw in series:
            ax.plot(t, y, label=label, **kw)
        if fault:
            _mark_fault(ax, label=ax is axes[0])
        ax.set_ylabel(ylabel)
        ax.set_xlabel("time t (s)")
        ax.grid(alpha=0.3)
    if bottom_log:
        axes[1].set_yscale("log")
    if xlim_bottom is not None:
        axes[1].set_xlim(*xlim_bottom)
        _autoscale_y(axes[1], bottom, xlim_bottom)
    axes[0].set_xlim(0, top[0][0][-1])
    if xlim_bottom is None:
        axes[1].set_xlim(0, top[0][0][-1])
    axes[0].legend(loc="best", fontsize=9)
    axes[0].set_title(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def _autoscale_y(ax, series, xlim):
    lo, hi = np.inf, -np.inf
    for t, y, _, _ in series:
        m = (t >= xlim[0]) & (t <= xlim[1])
        lo, hi = min(lo, np.nanmin(y[m])), max(hi, np.nanmax(y[m]))
    pad = 0.08 * (hi - lo if hi > lo else 1.0)
    ax.set_ylim(lo - pad, hi + pad)


def _line(name, **kw):
    label, color, ls = _STYLE[name]
    return dict(color=color, ls=ls, lw=1.4, **kw)


def draw_figures(runs, out):
    """fig03 … fig17 (paper Figures 3–17) into folder ``out``; returns the paths."""
    paths = []

    def save(num, *args, **kw):
        path = os.path.join(out, f"fig{num:02d}.png")
        _two_panel(path, *args, **kw)
        paths.append(path)

    c1 = runs[1, "fxntsm"].trajectory
    t = np.asarray(c1.t)
    case2 = [("afxntsm", runs[2, "afxntsm"].trajectory), ("afontsm", runs[2, "afontsm"].trajectory)]
    ref = dict(color="k", ls="--", lw=1.1)
    for j in range(2):
        J = j + 1
        q, qd, e = c1.q[:, j], c1.outputs.q_d[:, j], c1.outputs.e[:, j]
        u, s = c1.outputs.u[:, j], c1.outputs.s[:, j]
        # Case 1 (Figures 3–10).
        series = [(t, qd, f"q_d{J} (desired)", ref), (t, q, f"q{J} FxNTSM", _line("fxntsm"))]
        save(3 + j, f"Fig. {3 + j} — Case 1: position tracking, joint {J} (FxNTSM)", series, series,
             fault=False, ylabels=(f"q{J} (rad)", f"q{J} (rad), first 1 s"), xlim_bottom=(0, 1.0))
        save(5 + j, f"Fig. {5 + j} — Case 1: tracking error, joint {J} (FxNTSM)",
             [(t, e, f"e{J} = q{J} − q_d{J}", _line("fxntsm"))],
             [(t, _positive(e), f"|e{J}|", _line("fxntsm"))],
             fault=False, ylabels=(f"e{J} (rad)", f"|e{J}| (rad), log scale"), bottom_log=True)
        save(7 + j, f"Fig. {7 + j} — Case 1: control input, joint {J} (FxNTSM)",
             [(t, u, f"u{J} FxNTSM", _line("fxntsm"))], [(t, u, f"u{J}", _line("fxntsm"))],
             fault=False, ylabels=(f"u{J} (N·m)", f"u{J} (N·m), t ≥ 0.5 s"), xlim_bottom=(0.5, t[-1]))
        save(9 + j, f"Fig. {9 + j} — Case 1: sliding surface, joint {J} (FxNTSM)",
             [(t, s, f"s{J} FxNTSM", _line("fxntsm"))], [(t, _positive(s), f"|s{J}|", _line("fxntsm"))],
             fault=False, ylabels=(f"s{J} (rad/s)", f"|s{J}| (rad/s), log scale"), bottom_log=True)
        # Case 2 (Figures 11–16): AFxNTSM vs AFONTSM, fault on joint 2 from 2 s.
        top = [(t, case2[0][1].outputs.q_d[:, j], f"q_d{J} (desired)", ref)]
        top += [(t, tr.q[:, j], f"q{J} {_STYLE[n][0]}", _line(n)) for n, tr in case2]
        bottom = [(t, _positive(tr.outputs.e[:, j]), f"|e{J}| {_STYLE[n][0]}", _line(n)) for n, tr in case2]
        save(11 + j, f"Fig. {11 + j} — Case 2: position tracking under fault, joint {J}", top, bottom,
             fault=True, ylabels=(f"q{J} (rad)", f"|e{J}| (rad), log scale"), bottom_log=True)
        series = [(t, tr.outputs.u[:, j], f"u{J} {_STYLE[n][0]}", _line(n)) for n, tr in case2]
        save(13 + j, f"Fig. {13 + j} — Case 2: control input under fault, joint {J}", series, series,
             fault=True, ylabels=(f"u{J} (N·m)", f"u{J} (N·m), t ≥ 0.5 s"), xlim_bottom=(0.5, t[-1]))
        top = [(t, tr.outputs.s[:, j], f"s{J} {_STYLE[n][0]}", _line(n)) for n, tr in case2]
        bottom = [(t, _positive(tr.outputs.s[:, j]), f"|s{J}| {_STYLE[n][0]}", _line(n)) for n, tr in case2]
        save(15 + j, f"Fig. {15 + j} — Case 2: sliding surface under fault, joint {J}", top, bottom,
             fault=True, ylabels=(f"s{J} (rad/s)", f"|s{J}| (rad/s), log scale"), bottom_log=True)
    paths.append(_draw_adaptive(t, case2, os.path.join(out, "fig17.png")))
    return paths


def _draw_adaptive(t, case2, path):
    """Figure 17: Ξ̂1, Ξ̂2, Ξ̂3 (eq. 32) of both adaptive controllers."""
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7.5), sharex=True)
    units = ("rad/s²", "1/s²", "1/rad")  # Ξ1 + Ξ2‖q‖ + Ξ3‖q̇‖² is an acceleration, rad/s²
    for i, ax in enumerate(axes):
        for n, tr in case2:
            ax.plot(t, tr.outputs.xi_hat[:, i], label=f"Ξ̂{i + 1} {_STYLE[n][0]}", **_line(n))
        _mark_fault(ax, label=i == 0)
        ax.set_ylabel(f"Ξ̂{i + 1} ({units[i]})")
        ax.grid(alpha=0.3)
        ax.legend(loc="center right" if i == 2 else "upper left", fontsize=9)
    axes[-1].set_xlabel("time t (s)")
    axes[-1].set_xlim(0, t[-1])
    axes[0].set_title("Fig. 17 — Case 2: adaptive estimates Ξ̂ (eq. 32), λ1 = λ2 = λ3 = 20")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    return path


# ----------------------------------------------------------------------------- tables


def summarize(runs) -> dict:
    """summary.json content: RMS and other metrics per run, the paper's values, bounds."""

    def entry(sol, controller):
        m = sol.metrics
        return {
            "rms": m.rms.tolist(), "max_abs_u": m.max_abs_u.tolist(), "energy": float(m.energy),
            "settling_time": float(m.settling_time), "post_fault_rms": m.post_fault_rms.tolist(),
            "post_fault_peak": m.post_fault_peak.tolist(), "xi_hat_final": m.xi_hat_final.tolist(),
            "status": sol.status, "gains": afx.gains(controller),
        }

    ctrl = {name: afx.make_controller(name) for name in ("fxntsm", "afxntsm", "afontsm")}
    fx = ctrl["fxntsm"]
    return {
        "case1": {"fxntsm": entry(runs[1, "fxntsm"], fx)},
        "case2": {n: entry(runs[2, n], ctrl[n]) for n in ("afxntsm", "afontsm")},
        "paper": {n: {"rms": v} for n, v in PAPER_RMS.items()},
        "bounds": {"T1": float(T1(fx)), "T2": float(T2(fx)), "T10": float(T10(fx))},
        "scenario": {"q0": list(afx.PAPER_Q0), "dq0": list(afx.PAPER_DQ0), "t_final": 10.0, "dt": 1e-3,
                     "solver": "rk4", "case2_fault": {"joint": 2, "gain": 0.7, "t_f": T_F, "abrupt": True}},
    }


def rms_table(summary) -> str:
    """Markdown table: our RMS of e1, e2 beside the paper's, with the relative deviation."""
    rows = ["| case | controller | e1 RMS ours (rad) | e1 RMS paper | Δ e1 | e2 RMS ours (rad) | e2 RMS paper | Δ e2 |",
            "|---|---|---|---|---|---|---|---|"]
    items = [("1 (no fault)", "fxntsm", summary["case1"]["fxntsm"])]
    items += [("2 (fault)", n, summary["case2"][n]) for n in ("afxntsm", "afontsm")]
    for case, n, r in items:
        cells = []
        for i in range(2):
            ours = r["rms"][i]
            paper = summary["paper"].get(n, {}).get("rms")
            if paper is None:
                cells += [f"{ours:.4f}", "—", "—"]
            else:
                cells += [f"{ours:.4f}", f"{paper[i]:.4f}", f"{100 * (ours / paper[i] - 1):+.1f}%"]
        rows.append(f"| {case} | {_STYLE[n][0]} | " + " | ".join(cells) + " |")
    b = summary["bounds"]
    rows.append("")
    rows.append(f"Fixed-time bounds (FxNTSM gains): T1 = {b['T1']:.3f} s (eq. 16), "
                f"T2 = {b['T2']:.3f} s (eq. 28), T10 = {b['T10']:.3f} s (eq. 29).")
    return "\n".join(rows) + "\n"


#: Files `run` writes (figures 3–17 when drawn, the table and the summary).
OUTPUT_FILES = (*(f"fig{k:02d}.png" for k in range(3, 18)), "rms_table.md", "summary.json")


def run(out, *, figures=True, force=False) -> dict:
    """Runs both cases, writes figures, rms_table.md and summary.json into ``out``; returns the summary.

    ``out`` is claimed first (`afx.claim_folder`: refused if it holds another command's outputs,
    unless ``force``)."""
    afx.claim_folder(out, "paper", dict(figures=figures), force=force, files=OUTPUT_FILES)
    _log("simulating Case 1 and Case 2 (RK4, dt = 1e-3 s, T = 10 s)...")
    runs = simulate_cases()
    summary = summarize(runs)
    if figures:
        _log("drawing figures 3–17...")
        for p in draw_figures(runs, out):
            _log(f"  wrote {p}")
    table = rms_table(summary)
    afx.write_text(os.path.join(out, "rms_table.md"), table)
    afx.write_json(os.path.join(out, "summary.json"), summary)  # NaN / inf → null, as on stdout
    _log(f"wrote {os.path.join(out, 'rms_table.md')} and summary.json")
    return summary


if __name__ == "__main__":
    import argparse

    import jax

    jax.config.update("jax_enable_x64", True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="paper_out")
    args = parser.parse_args()
    print(rms_table(run(args.out)))
