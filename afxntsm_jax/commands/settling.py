"""`afxntsm settling`: empirical settling times against the fixed-time bounds (batched study).

Thin wrapper over `experiments.settling.run_study`: parses the sweep design, runs it, prints
the summary. Files in --out: settling.json, settling.npz (per-run arrays), settling.png,
assumption1_margin.png.
"""

import math
import sys

import afxntsm_jax as afx

from ._common import (
    add_out_option, add_problem_options, add_set_option, count, finite, load_problem_args, parse_sets, positive,
    print_json,
)


def _floats(name, text):
    """'inf,0,1' → (inf, 0.0, 1.0); 'none' means inf (no fault)."""
    out = []
    for item in text.split(","):
        item = item.strip().lower()
        try:
            out.append(math.inf if item in ("none", "inf") else float(item))
        except ValueError:
            raise ValueError(f"{name}: {item!r} is not a number") from None
        if math.isnan(out[-1]) or out[-1] < 0:
            raise ValueError(f"{name}: {item!r} must be a time >= 0 or 'none'")
    return tuple(out)


def _bands(text):
    """'1:1e-3,10:1e-4' → ((1.0, 0.001), (10.0, 0.0001))."""
    bands = []
    for item in text.split(","):
        upper, sep, dt = item.partition(":")
        try:
            bands.append((float(upper), float(dt)))
        except ValueError:
            raise ValueError(f"--dt-bands expects MAX_E0:DT items, got {item!r}") from None
        if not sep or not (0 < bands[-1][1] < math.inf and 0 < bands[-1][0] < math.inf):
            raise ValueError(f"--dt-bands expects MAX_E0:DT items with finite MAX_E0, DT > 0, got {item!r}")
    return tuple(bands)


def add_parser(sub):
    p = sub.add_parser(
        "settling", help="empirical settling times vs the fixed-time bounds (batched study)",
        description="Batched closed-loop runs of FxNTSM (and the finite-time NTSM for contrast) over "
        "initial errors spread log-uniformly in |e0|_inf (both signs, each joint and both) and over "
        "fault times of the Case-2 fault; measures settling/reaching times and the Assumption-1 margin "
        "and compares them with T1, T10 (eqs. 16, 29) and their tight versions.",
    )
    add_out_option(p)
    add_set_option(p)
    p.add_argument("--e0-min", type=positive, default=1e-3, help="smallest |e0|_inf, rad (default 1e-3)")
    p.add_argument("--e0-max", type=positive, default=10.0, help="largest |e0|_inf, rad (default 10)")
    p.add_argument("--per-decade", type=count, default=3, help="magnitudes per decade (default 3)")
    p.add_argument("--fault-times", default="none,0,1,2", metavar="T,...",
                   help="fault times t_f in s, 'none' = no fault (default none,0,1,2)")
    p.add_argument("--fault-gain", type=finite, default=0.7, help="actuator gain fault F_j = gain*u_j (default 0.7)")
    p.add_argument("--fault-joint", type=int, default=2, choices=(1, 2), help="faulty joint (default 2)")
    p.add_argument("--t-final", type=positive, default=5.0, help="horizon T, s (default 5; must exceed T10)")
    p.add_argument("--dt-bands", default="1:1e-3,10:1e-4", metavar="MAX_E0:DT,...",
                   help="RK4 step per band of |e0|_inf (default 1:1e-3,10:1e-4: dt = 1e-3 s up to 1 rad, "
                   "1e-4 s above; the reaching time of |e0| >= 3 rad needs 1e-5 to be resolved)")
    p.add_argument("--check-dt", action="store_true", help="rerun at half the step and report the changes")
    p.add_argument("--epsilon", type=positive, default=1e-3, help="settling band on max |e_i|, rad (default 1e-3)")
    p.add_argument("--epsilon-s", type=positive, default=1e-2, help="reaching band on |s| (default 1e-2)")
    p.add_argument("--chunk-size", type=count, default=512, help="batch members per compiled chunk (default 512)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    add_problem_options(p, case_default="paper2")
    p.set_defaults(run=run)


def run(args):
    from experiments.settling import StudyConfig, controllers, run_study

    problem = load_problem_args(args) if (args.problem or args.case or args.param) else None
    cfg = StudyConfig(
        e0_min=args.e0_min, e0_max=args.e0_max, per_decade=args.per_decade,
        fault_times=_floats("--fault-times", args.fault_times), fault_gain=args.fault_gain,
        fault_joint=args.fault_joint, t1=args.t_final, dt_bands=_bands(args.dt_bands),
        epsilon=args.epsilon, epsilon_s=args.epsilon_s, chunk_size=args.chunk_size,
        problem=problem.to_dict() if problem else None,
    )
    gains = {}
    if problem is not None:
        gains = problem.gains_for("fxntsm")
        for _, dt in cfg.dt_bands:
            afx.check_sampling(problem.system().actuation, dt)
    gains.update(parse_sets(args.gains))
    controllers(gains)  # validates the gains before any work
    print(f"settling study: {len(cfg.magnitudes())} magnitudes x {len(cfg.directions)} directions x "
          f"{len(cfg.fault_times)} fault times per controller, horizon {cfg.t1:g} s ...", file=sys.stderr)
    summary = run_study(args.out, cfg, gains, check_dt=args.check_dt, progress=not args.json, force=args.force)
    if summary["T10"] >= cfg.t1:
        print(f"warning: horizon {cfg.t1:g} s does not exceed T10 = {summary['T10']:.3g} s", file=sys.stderr)
    if args.json:
        print_json(summary)
        return 0
    nt = summary["ntsm"]
    print(f"FxNTSM: {summary['n_runs']} runs, max settling {summary['max_settling']:.4g} s "
          f"(T10 = {summary['T10']:.4g}, T10_tight = {summary['T10_tight']:.4g}), Assumption 1 held in "
          f"{summary['assumption1_held']}, violations {summary['violations']}")
    print(f"NTSM:   {nt['n_runs']} runs, max settling {nt['max_settling']:.4g} s, Assumption 1 held in "
          f"{nt['assumption1_held']}, violations of the FxNTSM T10 {nt['violations']}")
    print(f"wrote {', '.join(summary['files'].values())} in {summary['wall_s']:.0f} s", file=sys.stderr)
    return 0
