"""`afxntsm bounds`: the fixed-time settling bounds of eqs. 16, 28, 29, 43 and their tight versions."""

import afxntsm_jax as afx

from ._common import add_problem_options, add_set_option, load_problem_args, nonnegative, parse_sets, print_json

_CONTROLLERS = ("fxntsm", "afxntsm")
_DEFAULT_RATIOS = (0.0, 0.5, 0.9, 0.99)


def add_parser(sub):
    p = sub.add_parser(
        "bounds", help="fixed-time settling bounds T1, T2, T10 (eqs. 16, 28, 29) and tight versions",
        description="Fixed-time settling bounds of the FxNTSM/AFxNTSM gains: T1 (eq. 16), T2 (eq. 28), "
        "T10 = T1 + T2 (eq. 29), T20 (eq. 43, a function of the ratio Phi/V_a), and the exact "
        "least upper bounds T1_tight, T2_tight of the sliding and reaching phases (SPEC §6).",
    )
    p.add_argument("--controller", choices=_CONTROLLERS, help="controller (default: the problem's, else fxntsm)")
    p.add_argument("--ratio", dest="ratios", metavar="PHI/V_A", type=nonnegative, action="append",
                   help="value of Phi/V_a in [0, 1) at which to report T20 (eq. 43); repeatable "
                   f"(default {', '.join(map(str, _DEFAULT_RATIOS))})")
    add_set_option(p)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    add_problem_options(p, case_default="none: the paper's gains")
    p.set_defaults(run=run)


def run(args):
    name, gains = args.controller or "fxntsm", {}
    if args.problem or args.case or args.param:  # the gains of the problem's controller
        problem = load_problem_args(args)
        name = args.controller or problem.controller["name"]
        if name not in _CONTROLLERS:
            raise ValueError(f"controller.name = {name!r} has no fixed-time bounds: give --controller "
                             f"{' or '.join(_CONTROLLERS)}")
        gains = problem.gains_for(name)
    args.controller = name
    ctrl = afx.make_controller(name, **{**gains, **parse_sets(args.gains)})
    out = {k: float(v) for k, v in afx.fixed_time_bounds(ctrl).items()}
    per_joint = {k: v.tolist() for k, v in afx.per_joint_bounds(ctrl).items() if v.ndim}
    if per_joint:  # the bounds above are the largest of these
        out["per_joint"] = per_joint
    ratios = args.ratios if args.ratios is not None else list(_DEFAULT_RATIOS)
    out["T20"] = [{"ratio": r, "T20": float(afx.T20(ctrl, r))} for r in ratios]
    out["gains"] = afx.gains(ctrl)
    if args.json:
        print_json(out)
        return 0
    print(f"{args.controller} bounds (s{', the largest over the joints' if per_joint else ''}):")
    print(f"  T1  = {out['T1']:.6g}  (eq. 16)    T1_tight  = {out['T1_tight']:.6g}")
    print(f"  T2  = {out['T2']:.6g}  (eq. 28)    T2_tight  = {out['T2_tight']:.6g}")
    print(f"  T10 = {out['T10']:.6g}  (eq. 29)    T10_tight = {out['T10_tight']:.6g}")
    for k, v in per_joint.items():
        print(f"  {k:9s} per joint: {', '.join(f'{x:.4g}' for x in v)}")
    for row in out["T20"]:
        print(f"  T20(Phi/V_a = {row['ratio']:g}) = {row['T20']:.6g}  (eq. 43)")
    return 0
