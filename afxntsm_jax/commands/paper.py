"""`afxntsm paper`: reproduce the paper's §6 (Figures 3–17, RMS table, fixed-time bounds)."""

import sys

from ._common import add_out_option, print_json


def add_parser(sub):
    p = sub.add_parser(
        "paper", help="reproduce the paper's Case 1 and Case 2 (figures 3-17, RMS table)",
        description="Run Case 1 (FxNTSM) and Case 2 (AFxNTSM vs AFONTSM, fault F = (0, 0.7 u2) "
        "from 2 s) and write fig03.png ... fig17.png, rms_table.md and summary.json.")
    add_out_option(p)
    p.add_argument("--no-figures", action="store_true", help="only the table and summary.json")
    p.add_argument("--json", action="store_true", help="print summary.json on stdout")
    p.set_defaults(run=run)


def run(args):
    from experiments import paper

    summary = paper.run(args.out, figures=not args.no_figures, force=args.force)
    table = paper.rms_table(summary)
    if args.json:
        print(table, file=sys.stderr)
        print_json(summary)
    else:
        print(table)
    ok = all(r["status"] == "ok" for case in ("case1", "case2") for r in summary[case].values())
    return 0 if ok else 1
