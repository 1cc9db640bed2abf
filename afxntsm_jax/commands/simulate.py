"""`afxntsm simulate`: one closed-loop run of the 2-DOF arm, metrics as JSON, optional plot."""

import sys

import jax.numpy as jnp

import afxntsm_jax as afx

from afxntsm_jax._io import check_output_file
from afxntsm_jax.plotting import figure_format

from ._common import add_set_option, count, finite, metrics_dict, parse_sets, positive, print_json, vector

#: Presets (SPEC §7): options given explicitly override them.
CASES = {
    "paper1": dict(controller="fxntsm", fault=False),
    "paper2": dict(controller="afxntsm", fault=True, fault_time=2.0, fault_gain=0.7, fault_joint=2),
}


def add_parser(sub):
    p = sub.add_parser("simulate", help="simulate one closed-loop trajectory",
                       description="Simulate one closed-loop trajectory of the paper's 2-DOF arm, or of a "
                       "planar N-link arm with the Lagrangian M, C, G by autodiff (--links N).")
    p.add_argument("--case", choices=sorted(CASES), default="paper2", help="preset scenario (default paper2)")
    p.add_argument("--controller", help="controller: " + ", ".join(afx.CONTROLLERS))
    p.add_argument("--links", type=count, default=2, metavar="N",
                   help="number of links N >= 2 (default 2: the paper's closed-form arm; N > 2: the "
                   "default N-link arm of afxntsm_jax._nlink_presets)")
    p.add_argument("--q0", nargs="+", type=finite, metavar="Q", help="initial joint angles, rad (N values)")
    p.add_argument("--dq0", nargs="+", type=finite, metavar="D", help="initial joint rates, rad/s (N values)")
    p.add_argument("--t-final", type=positive, default=10.0, help="horizon T, s (default 10)")
    p.add_argument("--dt", type=positive, default=1e-3, help="RK4 step and output spacing, s (default 1e-3)")
    p.add_argument("--solver", default="rk4", help="diffrax solver name (default rk4)")
    p.add_argument("--adaptive", action="store_true", help="adaptive step (use with --solver tsit5)")
    p.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    p.add_argument("--fault-time", type=finite, help="fault time t_f, s")
    p.add_argument("--fault-gain", type=finite, help="actuator gain fault: F_j = gain * u_j")
    p.add_argument("--fault-bias", type=finite, default=0.0, help="constant bias torque on the faulty joint, N·m")
    p.add_argument("--fault-zeta", type=float, help="fault development rate ζ, 1/s (absent = abrupt)")
    p.add_argument("--fault-joint", type=count, help="faulty joint, 1-based")
    p.add_argument("--no-fault", action="store_true", help="no actuator fault")
    p.add_argument("--epsilon", type=positive, default=1e-3, help="settling band on max |e_i|, rad")
    add_set_option(p)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--plot", metavar="FILE.png", help="write a figure of q, e, u and s")
    p.set_defaults(run=run)


def scenario(args) -> dict:
    """The resolved configuration: preset, then explicit options."""
    cfg = dict(CASES[args.case])
    for key in ("controller", "fault_time", "fault_gain", "fault_joint"):
        if getattr(args, key) is not None:
            cfg[key] = getattr(args, key)
    if any(getattr(args, k) is not None for k in ("fault_time", "fault_gain", "fault_joint", "fault_zeta")):
        cfg["fault"] = True
    if args.no_fault:
        cfg["fault"] = False
    cfg.setdefault("fault_time", 2.0)
    cfg.setdefault("fault_gain", 0.7)
    cfg.setdefault("fault_joint", 2)
    cfg["fault_zeta"] = args.fault_zeta if args.fault_zeta is not None else float("inf")
    cfg["fault_bias"] = args.fault_bias
    if args.links < 2:
        raise ValueError(f"--links must be >= 2, got {args.links}")
    cfg["links"] = args.links
    cfg["q0"] = list(args.q0) if args.q0 is not None else list(afx.nlink_q0(args.links))
    cfg["dq0"] = list(args.dq0) if args.dq0 is not None else list(afx.nlink_dq0(args.links))
    return cfg


def build(cfg, gains_override):
    """The closed loop of a resolved configuration."""
    controller = afx.make_controller(cfg["controller"], **gains_override)
    n = cfg["links"]
    if cfg["fault"]:
        j = cfg["fault_joint"]
        if not 1 <= j <= n:
            raise ValueError(f"--fault-joint must be in 1..{n} for the {n}-DOF arm, got {j}")
        fault = afx.ActuatorFault(
            t_f=cfg["fault_time"], zeta=jnp.full(n, cfg["fault_zeta"]),
            gain=jnp.zeros(n).at[j - 1].set(cfg["fault_gain"]),
            bias=jnp.zeros(n).at[j - 1].set(cfg["fault_bias"]),
        )
    else:
        fault = afx.no_fault(n)
    return afx.arm_system(n, controller, fault)


def run(args):
    if args.plot is not None:
        check_output_file(args.plot, "--plot")
        figure_format(args.plot, "--plot")
    cfg = scenario(args)
    system = build(cfg, parse_sets(args.gains))
    opts = afx.SimOptions(t1=args.t_final, dt=args.dt, solver=args.solver, adaptive=args.adaptive,
                          epsilon=args.epsilon)
    q0, dq0 = vector("--q0", cfg["q0"], system.n), vector("--dq0", cfg["dq0"], system.n)
    dtype = jnp.float32 if args.dtype == "float32" else jnp.float64
    print(f"simulating {cfg['controller']} for {opts.t1:g} s (dt = {opts.dt:g} s, {args.solver})...", file=sys.stderr)
    sol = afx.simulate(system, q0, dq0, opts, dtype=dtype)
    m = metrics_dict(sol.metrics)
    out = {
        "rms": m["rms"], "max_abs_u": m["max_abs_u"], "energy": m["energy"],
        "chattering": m["chattering"],
        "settling_time": m["settling_time"], "reaching_time": m["reaching_time"],
        "xi_hat_final": m["xi_hat_final"], "post_fault_rms": m["post_fault_rms"],
        "post_fault_peak": m["post_fault_peak"], "assumption1_margin": m["assumption1_margin"],
        "status": sol.status,
        "config": {**cfg, "gains": afx.gains(system.controller), "t_final": opts.t1, "dt": opts.dt,
                   "solver": opts.solver, "adaptive": opts.adaptive, "dtype": args.dtype,
                   "epsilon": opts.epsilon},
    }
    if args.plot:
        from afxntsm_jax.plotting import plot_trajectory

        plot_trajectory(sol, args.plot, title=f"{cfg['controller']} ({args.case})",
                        t_f=cfg["fault_time"] if cfg["fault"] else None)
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
