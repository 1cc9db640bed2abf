"""`afxntsm tune`: gradient-based gain tuning (the `tuning` package), held-out comparison as JSON."""

import sys

from ._common import (add_out_option, add_problem_options, count, load_problem_args, natural, nonnegative,
                      nonnegative_or_inf, positive, print_json)


def add_parser(sub):
    p = sub.add_parser(
        "tune", help="tune controller gains by gradient through the simulator",
        description="Tune the gains by adam through the simulator over a batch of scenarios (Case 2, or "
        "the problem file's scenario distribution), then compare the starting gains, the tuned gains and "
        "derivative-free baselines (CMA-ES, Nelder-Mead; the same number of simulated trajectories) on "
        "held-out scenarios with the exact law. DIR/tuned.json is the problem with the tuned gains.")
    from tuning import BASELINES, OBJECTIVES, PER_JOINT, TuneConfig

    d = TuneConfig()  # the defaults, stated once
    p.add_argument("--steps", type=count, default=d.steps, help=f"optimiser steps (default {d.steps})")
    p.add_argument("--batch", type=count, default=d.batch, help=f"training scenarios B (default {d.batch})")
    p.add_argument("--pool", type=count, default=d.pool, metavar="P",
                   help="draw a fresh minibatch of B from a pool of P training scenarios at every step "
                   "(default: none, the same B scenarios at every step)")
    p.add_argument("--seed", type=natural, default=d.seed, help=f"PRNG seed of the scenarios (default {d.seed})")
    add_out_option(p, what="output folder: checkpoint, history, plots, result")
    p.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.npz")
    p.add_argument("--controller", choices=("afxntsm", "fxntsm"),
                   help=f"controller to tune (default: the problem's, else {d.controller})")
    p.add_argument("--links", type=count, default=d.links, metavar="N",
                   help="number of links N >= 2 (default 2: the paper's closed-form arm; N > 2: the default "
                   "N-link arm of afxntsm_jax._nlink_presets)")
    p.add_argument("--gains", default="", metavar="NAMES",
                   help="comma-separated gains to tune (default: theta1,theta2,gamma1,gamma2,gamma10,gamma20 and, "
                   "for afxntsm, lambda1..3; eta1, eta2 may be added)")
    p.add_argument("--per-joint", default="", metavar="NAMES",
                   help="comma-separated tuned gains with one value per joint (from "
                   f"{','.join(PER_JOINT)}; gains the problem gives per joint are always per joint)")
    p.add_argument("--objective", choices=OBJECTIVES, default=d.objective,
                   help="tracking term of J: rms (mean RMS, the paper's), peak (post-fault peak |e|), cvar "
                   f"(CVaR of the per-scenario RMS at --cvar-alpha) (default {d.objective})")
    p.add_argument("--cvar-alpha", type=float, default=d.cvar_alpha, metavar="ALPHA",
                   help=f"CVaR level: the mean of the worst (1 - ALPHA) of the scenarios (default {d.cvar_alpha:g})")
    p.add_argument("--baselines", metavar="NAMES",
                   help=f"comma-separated derivative-free baselines from {','.join(BASELINES)}, or none "
                   f"(default {','.join(BASELINES)})")
    p.add_argument("--lr", type=positive, default=d.learning_rate,
                   help=f"adam learning rate at step 0, cosine-decayed to {d.lr_final_fraction:g} of it at the last "
                   f"step (default {d.learning_rate:g})")
    p.add_argument("--warmup-steps", type=natural, default=d.warmup_steps, metavar="K",
                   help="raise the learning rate linearly from --lr / (K + 1) to --lr over the first K steps (at most "
                   "--steps - 1) "
                   f"(default {d.warmup_steps})")
    p.add_argument("--step-rejection", type=nonnegative_or_inf, default=d.step_rejection, metavar="RHO",
                   help="undo a step whose J exceeds (1 + RHO) times the last accepted one's, and halve the step "
                   f"size; inf: off; only with the same batch every step and the exact law (default {d.step_rejection:g})")
    p.add_argument("--checkpoint-every", type=count, default=d.checkpoint_every, metavar="K",
                   help=f"checkpoint every K steps (default {d.checkpoint_every})")
    p.add_argument("--train-t-final", type=positive, default=d.train_t1,
                   help=f"training horizon, s (default {d.train_t1:g})")
    p.add_argument("--train-dt", type=positive, default=d.train_dt, help=f"training RK4 step, s (default {d.train_dt:g})")
    p.add_argument("--heldout-batch", type=count, default=d.heldout_batch,
                   help=f"held-out scenarios (default {d.heldout_batch})")
    p.add_argument("--heldout-t-final", type=positive,
                   help=f"held-out horizon, s (default: the problem's run.t_final, else {d.heldout_t1:g})")
    p.add_argument("--heldout-dt", type=positive,
                   help=f"held-out RK4 step, s (default: the problem's run.dt, else {d.heldout_dt:g})")
    p.add_argument("--phi0", type=nonnegative, default=d.phi0,
                   help="training: initial boundary layer φ of sign(s) (default 0 with --phi1 0: the exact law)")
    p.add_argument("--phi1", type=nonnegative, default=d.phi1,
                   help="training: final φ, annealed geometrically (default 0)")
    p.add_argument("--grad-floor", type=nonnegative, default=d.grad_floor, metavar="DELTA",
                   help="training: surrogate-gradient floor δ, rad (and rad/s for s): |e_i|, |s_i| <= δ pass no "
                   "derivative through the fractional powers; the simulated law is unchanged "
                   f"(default {d.grad_floor:g}; 0: exact gradient)")
    p.add_argument("--energy-budget", type=positive, default=d.weights.energy_budget, metavar="BETA",
                   help="training: control-energy budget as a ratio to the starting gains' "
                   f"(default {d.weights.energy_budget:g})")
    p.add_argument("--saturation-budget", type=positive, default=d.weights.saturation_budget, metavar="BETA",
                   help="training: time saturated (under a torque limit) as a ratio to the starting gains' "
                   f"(default {d.weights.saturation_budget:g})")
    p.add_argument("--saturation-z", type=nonnegative, default=d.weights.saturation_z, metavar="Z",
                   help="training: margin on the time saturated, in standard errors of its mean paired difference "
                   f"from the starting gains' over the training batch (default {d.weights.saturation_z:g}; 0: none)")
    p.add_argument("--no-eval", action="store_true", help="train only: no baseline, no held-out evaluation")
    p.add_argument("--quiet", "--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    add_problem_options(p, case_default="none: the Case-2 set-up with the spreads above")
    p.set_defaults(run=run)


def run(args):
    from tuning import TuneConfig, tune

    d = TuneConfig()
    names = lambda text: tuple(g.strip() for g in text.split(",") if g.strip())  # noqa: E731
    baselines = {} if args.baselines is None else dict(
        baselines=() if args.baselines.strip() == "none" else names(args.baselines))
    problem = None
    if args.problem or args.case or args.param:  # training and held-out scenarios drawn from the problem
        problem = load_problem_args(args)
        if args.controller is None and problem.controller["name"] not in ("afxntsm", "fxntsm"):
            raise ValueError(f"controller.name = {problem.controller['name']!r} is not tunable: give --controller "
                             f"afxntsm or fxntsm")
    pick = lambda flag, key, default: (flag if flag is not None else problem.run[key] if problem  # noqa: E731
                                       else default)
    cfg = TuneConfig(
        controller=args.controller or (problem.controller["name"] if problem else d.controller),
        gains=names(args.gains), per_joint=names(args.per_joint), objective=args.objective,
        cvar_alpha=args.cvar_alpha,
        links=problem.n if problem else args.links, steps=args.steps, batch=args.batch, pool=args.pool,
        seed=args.seed, learning_rate=args.lr, warmup_steps=args.warmup_steps, step_rejection=args.step_rejection,
        phi0=args.phi0, phi1=args.phi1, train_t1=args.train_t_final, train_dt=args.train_dt,
        heldout_batch=args.heldout_batch, heldout_t1=pick(args.heldout_t_final, "t_final", d.heldout_t1),
        heldout_dt=pick(args.heldout_dt, "dt", d.heldout_dt), problem=problem.to_dict() if problem else None,
        checkpoint_every=args.checkpoint_every, grad_floor=args.grad_floor,
        weights=d.weights._replace(energy_budget=args.energy_budget, saturation_budget=args.saturation_budget,
                                   saturation_z=args.saturation_z),
    )
    res = tune(cfg, args.out, resume=args.resume, progress=not args.quiet, evaluate=not args.no_eval,
               force=args.force, **baselines)
    out = {k: res[k] for k in ("n_parameters", "initial_gains", "tuned_gains", "train_loss", "heldout",
                               "n_simulations", "train_seconds")}
    out["baselines"] = {k: {f: v for f, v in b.items() if f not in ("history", "seconds")}
                        for k, b in res["baselines"].items()}
    out["out"] = args.out
    out["wall_time_s"] = res["wall_time_s"]
    if args.json:
        print_json(out)
    else:
        print(f"train loss {res['train_loss'][0]:.4f} -> {res['train_loss'][1]:.4f} ({res['n_parameters']} "
              f"numbers tuned); wrote {args.out} (tuned gains as a problem: {args.out}/tuned.json)")
        if res["heldout"]:
            for name, h in res["heldout"].items():
                print(f"held-out {name:12s} RMS {h['rms_mean']:.5f} rad, energy {h['energy_mean']:.1f}, "
                      f"saturated {100 * h['saturated_mean']:.2f} % of T, J {h['loss']:.4f}, failed {h['n_failed']}, "
                      f"after {h['n_simulations']} training simulations")
    sys.stderr.flush()
    return 0
