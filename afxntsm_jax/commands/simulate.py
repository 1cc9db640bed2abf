"""`afxntsm simulate`: one closed-loop run of a problem (SPEC §10), metrics as JSON, optional plot."""

import os
import sys

import afxntsm_jax as afx

from afxntsm_jax._io import check_output_file
from afxntsm_jax.plotting import figure_format

from afxntsm_jax._problem import SCHEMA

from ._common import (
    add_problem_options, add_set_option, count, finite, links_robot, load_problem_args, metrics_dict, parse_sets,
    positive, print_json, vector,
)

def add_parser(sub):
    p = sub.add_parser("simulate", help="simulate one closed-loop trajectory",
                       description="Simulate one closed-loop trajectory of a problem (--problem FILE, or a shipped "
                       "--case: the paper's 2-DOF arm), flags overriding the file; --links N runs the planar N-link "
                       "arm with the Lagrangian M, C, G by autodiff.")
    add_problem_options(p)
    d = SCHEMA["run"]
    p.add_argument("--controller", help="controller: " + ", ".join(afx.CONTROLLERS))
    p.add_argument("--links", type=count, metavar="N",
                   help="number of links N >= 2 (N > 2: the planar N-link arm of afxntsm_jax._nlink_presets)")
    p.add_argument("--robot", metavar="FILE.urdf", help="a serial arm from a URDF file (robot.model = \"urdf\")")
    p.add_argument("--q0", nargs="+", type=finite, metavar="Q", help="initial joint angles, rad (N values)")
    p.add_argument("--dq0", nargs="+", type=finite, metavar="D", help="initial joint rates, rad/s (N values)")
    p.add_argument("--t-final", type=positive, help=f"horizon T, s (default {d['t_final'].default:g})")
    p.add_argument("--dt", type=positive, help=f"RK4 step and output spacing, s (default {d['dt'].default:g})")
    p.add_argument("--solver", help=f"diffrax solver name (default {d['solver'].default})")
    p.add_argument("--adaptive", action="store_true", default=None, help="adaptive step (use with --solver tsit5)")
    p.add_argument("--dtype", choices=("float64", "float32"))
    p.add_argument("--fault-time", type=finite, help="fault time t_f, s")
    p.add_argument("--fault-gain", type=finite, help="actuator gain fault: F_j = gain * u_j")
    p.add_argument("--fault-bias", type=finite, help="constant bias torque on the faulty joint, N·m")
    p.add_argument("--fault-zeta", type=float, help="fault development rate ζ, 1/s (absent = abrupt)")
    p.add_argument("--fault-joint", type=count, help="faulty joint, 1-based")
    p.add_argument("--no-fault", action="store_true", help="no actuator fault")
    p.add_argument("--epsilon", type=positive, help="settling band on max |e_i|, rad")
    add_set_option(p)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout (the resolved problem "
                   "under \"problem\": save it and pass it to --problem to repeat the run)")
    p.add_argument("--plot", metavar="FILE.png", help="write a figure of q, e, u and s")
    p.set_defaults(run=run)


_FAULT_FLAGS = {"fault_time": "time", "fault_gain": "gain", "fault_bias": "bias", "fault_zeta": "zeta",
                "fault_joint": "joint"}


#: problem key → the flag that sets it (for error messages).
_FLAG_OF = {**{f"fault[0].{key}": "--" + flag.replace("_", "-") for flag, key in _FAULT_FLAGS.items()},
            **{f"run.{k}": "--" + k.replace("_", "-") for k in ("t_final", "dt", "solver", "dtype", "epsilon")},
            "robot.urdf": "--robot",
            "initial.q0": "--q0", "initial.dq0": "--dq0", "controller.name": "--controller"}


def problem(args):
    """The problem of --problem/--case, then --param, then the flags."""
    prob = load_problem_args(args, first={"robot.model": "urdf", "robot.urdf": os.path.abspath(args.robot)}
                             if args.robot is not None else None)
    changes = {}
    if args.links is not None:
        if args.links < 2:
            raise ValueError(f"--links must be >= 2, got {args.links}")
        if args.links != prob.n or (args.links > 2 and prob.robot["model"] == "paper2dof"):
            changes.update(links_robot(args.links))
    if args.controller is not None:
        changes["controller.name"] = args.controller
    for flag, key in (("q0", "initial.q0"), ("dq0", "initial.dq0")):
        if getattr(args, flag) is not None:
            changes[key] = vector(f"--{flag}", getattr(args, flag), args.links or prob.n).tolist()
    for flag in ("t_final", "dt", "solver", "adaptive", "dtype", "epsilon"):
        if getattr(args, flag) is not None:
            changes[f"run.{flag}"] = getattr(args, flag)
    if args.gains:
        changes["controller.gains"] = {**prob.controller["gains"], **parse_sets(args.gains)}
    fault = {key: getattr(args, flag) for flag, key in _FAULT_FLAGS.items() if getattr(args, flag) is not None}
    if args.no_fault:
        changes["fault"] = []
    elif fault:  # on the problem's first fault, or a new one like the Case-2 fault
        first = prob.to_dict()["fault"][:1] or afx.paper_problem("paper2").to_dict()["fault"]
        changes["fault"] = [{**first[0], **fault}]
    try:
        prob = prob.replace(changes) if changes else prob
    except ValueError as err:  # name the flag that set the key
        msg = str(err)
        for key, flag in _FLAG_OF.items():
            if key in msg and getattr(args, flag.lstrip("-").replace("-", "_")) is not None:
                msg = msg.replace(key, flag)
        raise ValueError(msg) from None
    return prob


def run(args):
    if args.plot is not None:
        check_output_file(args.plot, "--plot")
        figure_format(args.plot, "--plot")
    prob = problem(args)
    system, opts = prob.system(), prob.options()
    q0, dq0 = prob.initial_state()
    name = prob.controller["name"]
    print(f"simulating {name} for {opts.t1:g} s (dt = {opts.dt:g} s, {opts.solver})...", file=sys.stderr)
    sol = afx.simulate(system, q0, dq0, opts, dtype=prob.dtype)
    m = metrics_dict(sol.metrics)
    out = {**{k: m[k] for k in ("rms", "max_abs_u", "energy", "chattering", "settling_time", "reaching_time",
                                "xi_hat_final", "post_fault_rms", "post_fault_peak", "assumption1_margin",
                                "saturated_fraction")},
           "status": sol.status, "gains": afx.gains(system.controller), "problem": prob.to_dict()}
    t_f = min((f["time"] for f in prob.fault), default=None)
    if args.plot:
        from afxntsm_jax.plotting import plot_trajectory

        plot_trajectory(sol, args.plot, title=f"{name} ({args.problem or args.case or 'paper2'})", t_f=t_f)
        print(f"wrote {args.plot}", file=sys.stderr)
    if args.json:
        print_json(out)
    elif sol.status != "ok":
        print(f"status {sol.status}: the run was stopped (|q| or |dq| above {opts.divergence_bound:g}, or a "
              f"non-finite state) and has no metrics; try smaller initial errors, gains or step")
    else:
        rms = ", ".join(f"e{i + 1} = {v:.5f} rad" for i, v in enumerate(out["rms"]))
        peak = ", ".join(f"{v:.1f}" for v in out["max_abs_u"])
        ts = m["settling_time"]
        settled = f"settling time {ts:.3f} s" if ts is not None else "not settled within the horizon"
        print(f"status {sol.status}: RMS {rms}; max |u| = {peak} N·m; {settled}")
    return 0 if sol.status == "ok" else 1
