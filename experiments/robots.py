"""AFxNTSM and the baselines on the shipped URDF arms (issue 17): one figure and one table per arm.

    python -m experiments.robots [--out docs/figures] [--t-final 5]

For each problem in `examples/robots/` (UR5, Panda: a sinusoid about a pose inside the limits,
torque limits = the URDF's effort, a 30 % loss of effectiveness of joint 2 from 2 s, T_d = 1 N·m on
every joint) and each controller (AFxNTSM with the paper's gains, AFONTSM and the computed-torque
PD baseline with their defaults), one dense `simulate`: the figure shows max_i |e_i(t)| and the
largest torque relative to its limit, max_i |u_i| / τ_max,i, per controller, with the fault time;
the table (stdout, markdown) the per-joint RMS.
"""

import argparse
import os
import sys

import numpy as np

import afxntsm_jax as afx
from afxntsm_jax.plotting import pyplot, save_figure

ROBOTS = os.path.join(os.path.dirname(__file__), "..", "examples", "robots")
CONTROLLERS = ("afxntsm", "afontsm", "ctc")


def run_arm(name, t_final):
    """{controller: Solution} for the problem examples/robots/<name>.toml."""
    problem = afx.load_problem(os.path.join(ROBOTS, f"{name}.toml"))
    out = {}
    for ctl in CONTROLLERS:
        p = problem.replace({"controller.name": ctl, "run.t_final": t_final})
        q0, dq0 = p.initial_state()
        out[ctl] = afx.simulate(p.system(), q0, dq0, p.options())
        print(f"{name} {ctl}: {out[ctl].status}, RMS {np.array2string(out[ctl].metrics.rms, precision=2)}",
              file=sys.stderr)
    return problem, out


def figure(name, problem, sols, path):
    plt = pyplot()
    fig, (ax_e, ax_u) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    limit = np.asarray(problem.actuation["torque_limit"], float)
    t_f = min(f["time"] for f in problem.fault) if problem.fault else None
    for ctl, sol in sols.items():
        tr = sol.trajectory
        ax_e.semilogy(tr.t, np.max(np.abs(tr.outputs.e), axis=1) + 1e-12, label=ctl, lw=1.2)
        ax_u.plot(tr.t, np.max(np.abs(tr.outputs.u) / limit, axis=1), label=ctl, lw=1.0)
    for ax in (ax_e, ax_u):
        if t_f is not None:
            ax.axvline(t_f, color="gray", ls=":", lw=1, label="fault (joint 2)")
        ax.grid(alpha=0.3)
    ax_e.set_ylabel("max_i |e_i| (rad)")
    ax_u.set_ylabel("max_i |u_i| / τ_max,i")
    ax_u.axhline(1.0, color="k", lw=0.8)
    ax_u.set_xlabel("time (s)")
    ax_e.legend(fontsize=8)
    ax_e.set_title(f"{name}: AFxNTSM and baselines, 30 % loss of joint 2 from {t_f} s")
    fig.tight_layout()
    save_figure(fig, path)


def table(name, sols):
    n = len(next(iter(sols.values())).metrics.rms)
    lines = [f"| {name} | " + " | ".join(f"RMS e{j + 1} (rad)" for j in range(n)) + " | status |",
             "|---|" + "---|" * (n + 1)]
    for ctl, sol in sols.items():
        lines.append(f"| {ctl} | " + " | ".join(f"{v:.2e}" for v in sol.metrics.rms) + f" | {sol.status} |")
    return "\n".join(lines)


def main(argv=None):
    import jax

    jax.config.update("jax_enable_x64", True)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join("docs", "figures"), help="folder of the figures")
    ap.add_argument("--t-final", type=float, default=5.0, help="horizon, s (default 5)")
    args = ap.parse_args(argv)
    if not args.t_final > 0:
        ap.error(f"--t-final must be > 0, got {args.t_final}")
    os.makedirs(args.out, exist_ok=True)
    for name in ("ur5", "panda"):
        problem, sols = run_arm(name, args.t_final)
        figure(name, problem, sols, os.path.join(args.out, f"{name}_controllers.png"))
        print(table(name, sols) + "\n")


if __name__ == "__main__":
    main()
