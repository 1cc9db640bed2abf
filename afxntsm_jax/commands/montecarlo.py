"""`afxntsm montecarlo`: a resumable Monte Carlo robustness study over sampled scenarios (docs/montecarlo.md)."""

import sys

import jax.numpy as jnp

import afxntsm_jax as afx

from afxntsm_jax._checks import is_finite_number
from afxntsm_jax._io import check_output_path

from ._common import (
    add_out_option, add_problem_options, add_set_option, count, links_robot, load_problem_args, natural, parse_sets,
    positive, print_json,
)

#: [run] keys of a config file (CLI flags override them) and their defaults.
RUN_KEYS = dict(n=None, seed=0, controller="afxntsm", links=2, t_final=10.0, dt=1e-3, epsilon=1e-3,
                chunk_size=1024, dtype="float64", gains={})
_INTEGERS = dict(n=1, seed=0, links=2, chunk_size=1)  # name: least value
_POSITIVE = ("t_final", "dt", "epsilon")


def check_run_table(run: dict, where: str):
    """Type and range of every [run] key (the CLI flags are checked by argparse), naming key and value."""
    unknown = sorted(set(run) - set(RUN_KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown [run] key(s) {', '.join(unknown)}; known: {', '.join(RUN_KEYS)}")
    bad = lambda key, what: ValueError(f"{where}: [run] {key} must be {what}, got {run[key]!r}")  # noqa: E731
    for key, low in _INTEGERS.items():
        if key in run and not (isinstance(run[key], int) and not isinstance(run[key], bool) and run[key] >= low):
            raise bad(key, f"an integer >= {low}")
    for key in _POSITIVE:
        if key in run and not (is_finite_number(run[key]) and run[key] > 0):
            raise bad(key, "a finite number > 0")
    c = run.get("controller", "afxntsm")
    if not (isinstance(c, str) or (isinstance(c, list) and c and all(isinstance(x, str) for x in c))):
        raise bad("controller", "a name, a comma-separated string or a list of names")
    if "dtype" in run and run["dtype"] not in ("float64", "float32"):
        raise bad("dtype", '"float64" or "float32"')
    gains = run.get("gains", {})
    if not isinstance(gains, dict):
        raise bad("gains", "a table of NAME = number")
    for k, v in gains.items():
        if not is_finite_number(v):
            raise ValueError(f"{where}: [run.gains] {k} must be a finite number, got {v!r}")


def add_parser(sub):
    p = sub.add_parser(
        "montecarlo", help="Monte Carlo robustness study over sampled scenarios",
        description="Simulate N sampled scenarios (initial state, fault, masses, disturbance) for one or "
        "more controllers, in resumable chunks sharded over all local devices; see docs/montecarlo.md.",
    )
    p.add_argument("--n", type=count, help="number of scenarios (or [run] n in the config)")
    p.add_argument("--seed", type=natural, help="PRNG seed of the scenarios (default 0)")
    add_problem_options(p)
    p.add_argument("--config", metavar="FILE.toml", help="a Monte Carlo file of the earlier format: [scenario.NAME] "
                   "distributions and [run] options on the paper's arm (a --problem file holds both and more)")
    p.add_argument("--sample", metavar="NAME=SPEC", action="append", default=[],
                   help="set one scenario distribution, SPEC a TOML value: 2.0, [1, 1.5] or "
                   "'{dist = \"uniform\", low = 1, high = 3}'; repeatable, overrides --config")
    p.add_argument("--controller", metavar="C[,C2,...]",
                   help="comma-separated controllers, same scenarios for each: " + ", ".join(afx.CONTROLLERS))
    p.add_argument("--links", type=count, metavar="N",
                   help="number of links N >= 2 (default 2, or [run] links: the paper's closed-form arm; N > 2: "
                   "the default N-link arm of afxntsm_jax._nlink_presets)")
    add_out_option(p, required=False, what="output folder (chunks/, results.npz, summary.json, cdf.png, hist.png); "
                   "an interrupted run given the same DIR resumes")
    p.add_argument("--t-final", type=positive, help="horizon T, s (default 10)")
    p.add_argument("--dt", type=positive, help="RK4 step, s (default 1e-3)")
    p.add_argument("--epsilon", type=positive, help="settling band on max |e_i|, rad (default 1e-3)")
    p.add_argument("--chunk-size", type=count, help="scenarios per chunk: memory bound and resume unit (default 1024)")
    p.add_argument("--dtype", choices=("float64", "float32"), help="floating point type (default float64)")
    add_set_option(p)
    p.add_argument("--no-figures", action="store_true", help="do not draw cdf.png and hist.png")
    p.add_argument("--no-progress", "--quiet", action="store_true", help="no progress bar on stderr")
    g = p.add_argument_group("multi-process runs (jax.distributed; DIR must be shared)")
    g.add_argument("--distributed", action="store_true",
                   help="call jax.distributed.initialize() with cluster auto-detection (SLURM, Open MPI, ...)")
    g.add_argument("--coordinator", metavar="HOST:PORT", help="coordinator address of process 0")
    g.add_argument("--num-processes", type=count, help="number of processes")
    g.add_argument("--process-id", type=natural, help="index of this process, 0-based")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(run=run)


def resolve(args):
    """(scenario config, run options, problem or None) from --problem/--case (default paper2) or the
    earlier --config format, then flags."""
    from afxntsm_jax._scenarios import load_config, parse_sample_flag

    if args.links is not None and args.links < 2:
        raise ValueError(f"--links must be >= 2, got {args.links}")
    if args.out is not None:
        check_output_path(args.out)
    problem = None
    if args.config:
        if args.problem or args.case or args.param:
            raise ValueError("give --config or --problem/--case/--param, not both")
        config, run_opts = load_config(args.config, args.links, check_run=check_run_table)
    else:
        problem = load_problem_args(args)
        if args.links is not None and args.links != problem.n:
            problem = problem.replace(links_robot(args.links))
        config = problem.scenarios()
        run_opts = {k: problem.run[k] for k in ("n", "seed", "t_final", "dt", "epsilon", "chunk_size", "dtype")}
        run_opts.update(controller=problem.run["controllers"] or [problem.controller["name"]],
                        gains=problem.controller["gains"], links=problem.n)
    opts = {**RUN_KEYS, **run_opts}
    for key in ("n", "seed", "controller", "links", "t_final", "dt", "epsilon", "chunk_size", "dtype"):
        if getattr(args, key) is not None:
            opts[key] = getattr(args, key)
    opts["gains"] = {**dict(opts["gains"]), **parse_sets(args.gains)}
    if opts["n"] is None:
        raise ValueError("the number of scenarios is missing: give --n N or [run] n in the config")
    ctrl = opts["controller"]
    names = [c.strip() for c in ctrl.split(",")] if isinstance(ctrl, str) else [str(c) for c in ctrl]
    for c in names:
        if c not in afx.CONTROLLERS:
            raise ValueError(f"unknown controller {c!r}; choose from {', '.join(afx.CONTROLLERS)}")
    opts["controller"] = names
    if args.sample:
        config = config.replace(**dict(parse_sample_flag(s) for s in args.sample))
    return config, opts, problem


def _init_distributed(args):
    import jax

    if args.coordinator or args.num_processes is not None or args.process_id is not None:
        if not (args.coordinator and args.num_processes is not None and args.process_id is not None):
            raise ValueError("--coordinator, --num-processes and --process-id go together")
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    elif args.distributed:
        jax.distributed.initialize()


def run(args):
    import jax

    from afxntsm_jax._montecarlo import plot_distributions, run_montecarlo

    config, o, problem = resolve(args)
    _init_distributed(args)
    opts = afx.SimOptions(t1=float(o["t_final"]), dt=float(o["dt"]), epsilon=float(o["epsilon"]))
    if problem is not None:
        opts = problem.options(t1=opts.t1, dt=opts.dt, epsilon=opts.epsilon)
    opts.n_steps  # validates t_final / dt
    names = o["controller"]
    print(f"monte carlo: {o['n']} scenarios × {', '.join(names)}, {config.n_joints}-link arm, seed {o['seed']}, "
          f"{opts.t1:g} s at dt = {opts.dt:g} s, {jax.local_device_count()} local device(s), process "
          f"{jax.process_index() + 1}/{jax.process_count()}", file=sys.stderr)
    if config.constant and o["n"] > 1:
        print(f"monte carlo: warning: every scenario distribution is fixed and there is no measurement noise, so "
              f"all {o['n']} scenarios are the same run; sample parameters with --sample NAME=SPEC or "
              f"[scenario.NAME] tables (docs/montecarlo.md)", file=sys.stderr)
    result = run_montecarlo(
        config, o["n"], o["seed"], names, opts, out=args.out, chunk_size=o["chunk_size"],
        gains_override=o["gains"], dtype=jnp.float32 if o["dtype"] == "float32" else None,
        progress=not args.no_progress, force=args.force, problem=problem,
    )
    if result is None:  # a worker process of a multi-process run: process 0 reports
        if args.json:
            print_json({"process": jax.process_index(), "processes": jax.process_count(), "out": args.out})
        return 0
    summary = dict(result.summary)
    if args.out:
        files = ["results.npz", "results.parquet", "summary.json"]
        if not args.no_figures:
            files += [p.rsplit("/", 1)[-1] for p in plot_distributions(result, args.out)]
        summary.update(out=args.out, files=files)
        print(f"wrote {', '.join(files)} to {args.out}", file=sys.stderr)
    if args.json:
        print_json(summary)
        return 0
    for name in names:
        per = summary["metrics"][name] if len(names) > 1 else summary["metrics"]
        n_ok = summary["n_ok"][name] if len(names) > 1 else summary["n_ok"]
        print(f"{name}: {n_ok}/{summary['n']} ok")
        for metric, s in per.items():
            if s["n"]:
                print(f"  {metric:16s} mean {s['mean']:.4g}  p50 {s['p50']:.4g}  p95 {s['p95']:.4g}  "
                      f"max {s['max']:.4g}  ({s['n']} runs)")
    print(f"{summary['wall_s']:.1f} s on {summary['devices']} device(s)")
    return 0
