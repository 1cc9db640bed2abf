"""Per-step cost of the autodiff n-link arm against the closed-form 2-link arm (issue 8). Not a test.

    python -m benchmarks.nlink_cost [--links 2 3 6] [--t-final 2] [--batch 64] [--json]

Workload: the default n-link Case-2 loop (`afx.nlink_system`: AFxNTSM, paper
gains, fault F_2 = 0.7 u_2 from 2 s), RK4 at dt = 1e-3 s, float64, metrics only
(no dense output). For each N it reports the compile time and the warm wall
time per RK4 step (4 closed-loop evaluations: plant q̈, the controller's
nominal M0, C0 q̇, G0 and the Assumption-1 margin), for one trajectory (a
jitted `rollout`) and per trajectory-step in a batch (`simulate_batch`). The
baseline is N = 2 with the closed-form `TwoLinkArm` (`afx.paper_system`); N = 2
on the autodiff arm is also measured. One XLA CPU device (no sharding), so the
numbers are per core; on a shared machine take the best of ``--repeat`` runs.
"""

import argparse
import json
import platform
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import afxntsm_jax as afx  # noqa: E402


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def systems(links):
    """[(label, N, ClosedLoop)]: the closed-form baseline, then the autodiff arm for each N."""
    out = [("closed-form", 2, afx.paper_system(2))]
    out += [("autodiff", n, afx.nlink_system(n)) for n in links]
    return out


def best_of(fn, repeat):
    fn()  # warm
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def measure(label, n, system, opts, batch, repeat):
    q0, dq0 = jnp.asarray(afx.nlink_q0(n)), jnp.asarray(afx.nlink_dq0(n))
    single = eqx.filter_jit(lambda s, a, b: afx.rollout(s, a, b, opts)[0].rms)
    t = time.perf_counter()
    rms = np.asarray(single(system, q0, dq0))
    compile_s = time.perf_counter() - t
    t_single = best_of(lambda: single(system, q0, dq0).block_until_ready(), repeat)
    rng = np.random.default_rng(0)
    q0s = jnp.asarray(np.asarray(q0) + rng.uniform(-0.2, 0.2, (batch, n)))
    dq0s = jnp.zeros((batch, n))
    run_batch = lambda: afx.simulate_batch(system, q0s, dq0s, opts, chunk_size=batch)  # noqa: E731
    t_batch = best_of(run_batch, repeat)
    steps = opts.n_steps
    row = dict(arm=label, links=n, compile_s=compile_s, us_per_step=1e6 * t_single / steps,
               us_per_traj_step_batch=1e6 * t_batch / (steps * batch), rms=rms.tolist())
    log(f"{label:11s} N = {n}: compile {compile_s:5.1f} s, {row['us_per_step']:7.1f} µs/step (B = 1), "
        f"{row['us_per_traj_step_batch']:7.2f} µs/trajectory-step (B = {batch})")
    return row


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--links", type=int, nargs="+", default=[2, 3, 6], help="N of the autodiff arms (default 2 3 6)")
    p.add_argument("--t-final", type=float, default=2.0, help="horizon per run, s (default 2)")
    p.add_argument("--batch", type=int, default=64, help="batch size B of the batched runs (default 64)")
    p.add_argument("--repeat", type=int, default=3, help="warm runs per measurement; the best counts (default 3)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    args = p.parse_args(argv)
    if any(n < 2 for n in args.links):
        raise SystemExit(f"--links must all be >= 2, got {args.links}")
    opts = afx.SimOptions(t1=args.t_final, dt=1e-3)
    rows = [measure(label, n, s, opts, args.batch, args.repeat) for label, n, s in systems(args.links)]
    base = rows[0]
    for r in rows:
        r["ratio_single"] = r["us_per_step"] / base["us_per_step"]
        r["ratio_batch"] = r["us_per_traj_step_batch"] / base["us_per_traj_step_batch"]
    result = dict(
        workload=dict(t_final=args.t_final, dt=opts.dt, steps=opts.n_steps, batch=args.batch, dtype="float64",
                      solver="rk4", devices=jax.local_device_count()),
        machine=dict(cpu=platform.processor() or platform.machine(), jax=jax.__version__),
        rows=rows,
    )
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    print("| arm | N | compile (s) | µs/step, B = 1 | × N=2 closed form | µs/traj-step, B = "
          f"{args.batch} | × N=2 closed form |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['arm']} | {r['links']} | {r['compile_s']:.1f} | {r['us_per_step']:.1f} | "
              f"{r['ratio_single']:.1f} | {r['us_per_traj_step_batch']:.2f} | {r['ratio_batch']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
