"""Problem-file and actuation throughput (issue 16), side by side in one run.

    python -m benchmarks.problems [--quick] [--json]

Workload: Case 2, B = 1024 scenarios (q0 within ±0.5 rad of the paper's, t_f uniform in [1, 5] s on
the step grid), RK4, dt = 1e-3 s, T = 10 s (``--quick``: T = 1 s), float64, through
`simulate_batch` as the CLI configures XLA. Rows:

- ``direct``: the loop built by hand, `paper_system(2)` broadcast with the t_f column (as before
  problem files);
- ``problem``: the same scenarios through the problem pipeline, ``examples/paper2.toml`` →
  `Problem.scenarios` → `sample_inputs` (q0, t_f replaced) → `scenario_systems` (must cost the same:
  it builds the same program, and agree bitwise);
- the problem with actuation on: a torque limit (300 N·m), friction, digital control at 1 kHz, and
  1 kHz with a one-sample delay and noise (1e-4 rad, 1e-3 rad/s).

Each row: best of 5 warm calls, timed round-robin (so the machine's drift hits every row alike),
reported as trajectory-steps per second and as a ratio to ``direct``.
"""

from afxntsm_jax.cli import configure_xla_cpu

configure_xla_cpu(cache=False)  # (compile times measured cold)

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import afxntsm_jax as afx  # noqa: E402

from .throughput import workload  # noqa: E402

ACTUATION = {
    "torque_limit_300": {"actuation.torque_limit": 300.0},
    "friction": {"actuation.viscous": 0.5, "actuation.coulomb": 0.3},
    "sampled_1kHz": {"actuation.sample_period": 1e-3},
    "sampled_1kHz_delay_noise": {"actuation.sample_period": 1e-3, "actuation.delay_samples": 1,
                                 "actuation.noise_q": 1e-4, "actuation.noise_dq": 1e-3},
}


def problem_batch(problem, q0, t_f):
    inputs = afx.sample_inputs(problem.scenarios(), len(q0), 0)
    inputs.update(q0=q0, dq0=np.zeros_like(q0), fault_time=t_f)
    return afx.scenario_systems(inputs, problem.controller["name"], problem.system())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="T = 1 s instead of 10 s")
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    B, t1 = args.batch, 1.0 if args.quick else 10.0
    opts = afx.SimOptions(t1=t1)
    N = opts.n_steps
    q0, _, t_f = workload(B)
    paper = afx.paper_problem("paper2")
    direct = eqx.tree_at(lambda s: s.fault.t_f, afx.broadcast_system(afx.paper_system(2), B), jnp.asarray(t_f))
    rows = {"direct": (direct, jnp.asarray(q0), jnp.zeros((B, 2))), "problem": problem_batch(paper, q0, t_f)}
    for name, changes in ACTUATION.items():
        rows[name] = problem_batch(paper.replace(changes), q0, t_f)
    calls = {name: (lambda s=s, a=a, b=b: afx.simulate_batch(s, a, b, opts, system_axis=0, chunk_size=B))
             for name, (s, a, b) in rows.items()}
    results = {}
    for name, f in calls.items():
        t = time.perf_counter()
        results[name] = f()
        print(f"{name}: first call {time.perf_counter() - t:.1f} s", file=sys.stderr)
    same = all(np.array_equal(a, b, equal_nan=True) for a, b in zip(results["direct"].metrics, results["problem"].metrics))
    best = dict.fromkeys(calls, np.inf)
    for _ in range(5):
        for name, f in calls.items():
            t = time.perf_counter()
            f()
            best[name] = min(best[name], time.perf_counter() - t)
    out = {"B": B, "t_final": t1, "dt": opts.dt, "problem_equals_direct_bitwise": bool(same),
           "traj_steps_per_s": {k: B * N / v for k, v in best.items()},
           "ratio_to_direct": {k: best["direct"] / v for k, v in best.items()},
           "rms_mean": {k: float(np.nanmean(r.metrics.rms)) for k, r in results.items()}}
    if args.json:
        json.dump(out, sys.stdout, indent=2)
        print()
        return
    print(f"B = {B}, T = {t1:g} s, dt = {opts.dt:g} s; problem pipeline bitwise equal to direct: {same}\n")
    print("| row | traj-steps/s | speed vs direct | mean RMS (rad) |\n|---|---|---|---|")
    for k in best:
        print(f"| {k} | {out['traj_steps_per_s'][k]:.3g} | {out['ratio_to_direct'][k]:.3f} | {out['rms_mean'][k]:.4g} |")


if __name__ == "__main__":
    main()
