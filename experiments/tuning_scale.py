"""Tuning at scale (SPEC §13, issue 19): the gradient tuner against CMA-ES and Nelder–Mead, several seeds.

For each seed, `tuning.tune` on a problem file (training scenarios 0 … B − 1 of the seed, held-out
ones from `tuning.HELDOUT_START`, the exact law) with the baselines given the tuner's number of
simulated trajectories, then CMA-ES once more with the tuner's *wall time* (compilation excluded on
both sides) and no cap on trajectories. Writes, in ``--out``:

- ``seed<k>/``: each seed's tune folder (result.json, history, tuned.json, heldout.parquet, figures);
- ``cmaes_equal_time_seed<k>.json``: the equal-time CMA-ES run;
- ``convergence.png``: J against simulated trajectories and against seconds, every method and seed;
- ``summary.csv`` / ``summary.json``: per seed and method, the held-out mean RMS, energy, time
  saturated, J, and the budgets; and the trajectories / seconds the tuner took to reach
  CMA-ES's final training objective.

    python -m experiments.tuning_scale --problem examples/robots/ur5_tune.toml \\
        --per-joint theta1,theta2,gamma1,gamma2 --seeds 0,1,2 --out runs/tuning-ur5

With ``--pareto B1,B2,...`` it sweeps the energy budget β_E instead (the tuner alone, seed 0 of
``--seeds``): ``pareto.png`` (held-out mean RMS against held-out energy, the starting gains
marked) and ``pareto.csv``.
"""

import argparse
import dataclasses
import json
import os
import sys

import numpy as np

#: Columns of summary.csv, per seed and method.
COLUMNS = ("seed", "method", "n_parameters", "rms_mean", "energy_mean", "saturated_mean", "post_fault_peak_mean",
           "loss", "train_loss", "n_simulations", "train_seconds")


def reach(history, target, batch):
    """(trajectories, seconds) at the first tuner step whose training J is ≤ ``target`` (None: never)."""
    for row in history:
        if row["loss"] <= target:
            return (row["step"] + 1) * batch, row["seconds"]
    return None, None


def run_seed(cfg, out, seed, baselines):
    import tuning
    from tuning._loop import _summary

    cfg = dataclasses.replace(cfg, seed=seed)
    folder = os.path.join(out, f"seed{seed}")
    res = tuning.tune(cfg, folder, resume=True, progress=True, baselines=baselines, force=True)
    history = json.load(open(os.path.join(folder, "history.json")))
    setup = tuning.Setup(cfg)
    x, eq = tuning.derivative_free(setup, "cmaes", 10**9, max_seconds=res["train_seconds"])
    ho, ho_batch = setup.heldout()
    equal_time = dict(train_loss=eq.value, n_simulations=eq.n_evaluations * cfg.batch,
                      train_seconds=eq.seconds[-1] if eq.seconds else 0.0, history=eq.history, seconds=eq.seconds,
                      gains=setup.all_gains(x), heldout=_summary(ho, x, ho_batch))
    with open(os.path.join(out, f"cmaes_equal_time_seed{seed}.json"), "w") as f:
        json.dump(equal_time, f)
    return res, history, equal_time


def summarize(results, batch):
    rows, reached = [], []
    for seed, (res, history, equal_time) in results.items():
        for method, h in res["heldout"].items():
            train = (res["train_loss"][0 if method == "initial" else 1] if method in ("initial", "tuned")
                     else res["baselines"][method]["train_loss"])
            seconds = (0.0 if method == "initial" else res["train_seconds"] if method == "tuned"
                       else res["baselines"][method]["train_seconds"])
            rows.append(dict(seed=seed, method=method, n_parameters=res["n_parameters"], rms_mean=h["rms_mean"],
                             energy_mean=h["energy_mean"], saturated_mean=h["saturated_mean"],
                             post_fault_peak_mean=h["post_fault_peak_mean"], loss=h["loss"], train_loss=train,
                             n_simulations=h["n_simulations"], train_seconds=seconds))
        h = equal_time["heldout"]
        rows.append(dict(seed=seed, method="cmaes-equal-time", n_parameters=res["n_parameters"], rms_mean=h["rms_mean"],
                         energy_mean=h["energy_mean"], saturated_mean=h["saturated_mean"],
                         post_fault_peak_mean=h["post_fault_peak_mean"], loss=h["loss"],
                         train_loss=equal_time["train_loss"], n_simulations=equal_time["n_simulations"],
                         train_seconds=equal_time["train_seconds"]))
        if "cmaes" in res["baselines"]:
            cma = res["baselines"]["cmaes"]
            n, t = reach(history, cma["train_loss"], batch)
            reached.append(dict(seed=seed, cmaes_train_loss=cma["train_loss"], cmaes_n_simulations=cma["n_simulations"],
                                cmaes_seconds=cma["train_seconds"], tuner_n_simulations=n, tuner_seconds=t,
                                tuner_final_train_loss=res["train_loss"][1]))
    return rows, reached


def plot(results, batch, path):
    from afxntsm_jax.plotting import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), sharey=True)
    styles = {"tuned": "C0", "cmaes": "C1", "nelder-mead": "C2", "cmaes-equal-time": "C3"}
    for i, (seed, (res, history, equal_time)) in enumerate(results.items()):
        curves = {"tuned": (np.array([(r["step"] + 1) * batch for r in history]), np.array([r["seconds"] for r in history]),
                            np.array([r["loss"] for r in history]))}
        for name, b in res["baselines"].items():
            curves[name] = (np.arange(1, len(b["history"]) + 1) * batch, np.asarray(b["seconds"]), np.asarray(b["history"]))
        curves["cmaes-equal-time"] = (np.arange(1, len(equal_time["history"]) + 1) * batch,
                                      np.asarray(equal_time["seconds"]), np.asarray(equal_time["history"]))
        for name, (n, t, j) in curves.items():
            label = None if i else {"tuned": "gradient (adam)", "cmaes-equal-time": "CMA-ES, equal wall time"}.get(
                name, f"{name}, equal trajectories")
            if name != "cmaes-equal-time":
                axes[0].plot(n, j, color=styles[name], lw=1.1, alpha=0.85, label=label)
            if name != "cmaes":
                axes[1].plot(t, j, color=styles[name], lw=1.1, alpha=0.85, label=label)
    all_j = np.concatenate([line.get_ydata() for ax in axes for line in ax.get_lines()])
    all_j = all_j[np.isfinite(all_j)]
    axes[0].set_ylim(0.95 * all_j.min(), min(np.quantile(all_j, 0.99), 2.0 * np.median(all_j)))
    axes[0].set_xscale("log")
    axes[0].set_xlabel("simulated trajectories")
    axes[1].set_xlabel("training wall time, s (compilation excluded)")
    axes[0].set_ylabel("training objective J (best so far for the baselines)")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(f"Gain tuning, {len(results)} seeds: objective against budget")
    fig.tight_layout()
    save_figure(fig, path, dpi=130)


def pareto(cfg, out, budgets):
    """Held-out (mean RMS, energy, time saturated) of the gains tuned at each energy budget β_E."""
    import dataclasses

    import pandas as pd

    import tuning
    from afxntsm_jax.plotting import pyplot, save_figure

    rows = []
    for beta in budgets:
        c = dataclasses.replace(cfg, weights=cfg.weights._replace(energy_budget=beta))
        res = tuning.tune(c, os.path.join(out, f"budget{beta:g}"), resume=True, force=True, baselines=())
        for method in ("initial", "tuned"):
            h = res["heldout"][method]
            rows.append(dict(energy_budget=beta, method=method, rms_mean=h["rms_mean"], energy_mean=h["energy_mean"],
                             saturated_mean=h["saturated_mean"], loss=h["loss"]))
    df = pd.DataFrame(rows)
    df.to_csv(os.path.join(out, "pareto.csv"), index=False)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    tuned = df[df.method == "tuned"].sort_values("energy_mean")
    ax.plot(tuned.energy_mean, tuned.rms_mean, "o-", label="tuned, held-out")
    for i, (_, r) in enumerate(tuned.iterrows()):
        ax.annotate(f"β_E = {r.energy_budget:g}", (r.energy_mean, r.rms_mean), fontsize=7,
                    xytext=(4, 4 if i % 2 == 0 else -11), textcoords="offset points")
    start = df[df.method == "initial"].iloc[0]
    ax.plot([start.energy_mean], [start.rms_mean], "s", color="k", label="starting gains")
    ax.set_xlabel("held-out mean control energy ∫‖u‖² dt, N²·m²·s")
    ax.set_ylabel("held-out mean RMS of e, rad")
    ax.set_title("Tracking against energy: the energy budget swept")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, os.path.join(out, "pareto.png"), dpi=130)
    print(df.to_string(index=False))
    return df


def main(argv=None):
    from afxntsm_jax.cli import configure_xla_cpu

    configure_xla_cpu()
    import jax

    jax.config.update("jax_enable_x64", True)
    import afxntsm_jax as afx
    import tuning

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--problem", required=True, help="a problem file, or case2: the paper's Case 2 with the "
                    "tuner's default spreads of q(0), q̇(0) and t_f")
    ap.add_argument("--per-joint", default="")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--train-t-final", type=float, default=2.0)
    ap.add_argument("--heldout-batch", type=int, default=256)
    ap.add_argument("--lr", type=float, default=0.15)
    ap.add_argument("--objective", default="rms")
    ap.add_argument("--baselines", default="cmaes,nelder-mead")
    ap.add_argument("--pareto", default="", metavar="BUDGETS", help="sweep these energy budgets instead")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    problem = (tuning.case2_problem(tuning.TuneConfig()) if args.problem == "case2"
               else afx.load_problem(args.problem))
    names = lambda s: tuple(x for x in s.split(",") if x)  # noqa: E731
    cfg = tuning.TuneConfig(
        problem=problem.to_dict(), links=problem.n, controller=problem.controller["name"],
        per_joint=names(args.per_joint), steps=args.steps, batch=args.batch, train_t1=args.train_t_final,
        heldout_batch=args.heldout_batch, heldout_t1=problem.run["t_final"], heldout_dt=problem.run["dt"],
        learning_rate=args.lr, objective=args.objective, checkpoint_every=10)
    os.makedirs(args.out, exist_ok=True)
    if args.pareto:
        pareto(dataclasses.replace(cfg, seed=int(names(args.seeds)[0])), args.out, [float(b) for b in names(args.pareto)])
        return 0
    results = {}
    for seed in map(int, names(args.seeds)):
        print(f"seed {seed}", file=sys.stderr)
        results[seed] = run_seed(cfg, args.out, seed, names(args.baselines))
    rows, reached = summarize(results, cfg.batch)
    import pandas as pd

    pd.DataFrame(rows, columns=COLUMNS).to_csv(os.path.join(args.out, "summary.csv"), index=False)
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(dict(rows=rows, reach_cmaes=reached, config=cfg.to_json()), f, indent=1)
    plot(results, cfg.batch, os.path.join(args.out, "convergence.png"))
    print(pd.DataFrame(rows, columns=COLUMNS).to_string(index=False))
    print(pd.DataFrame(reached).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
