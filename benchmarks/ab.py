"""This tree against another commit, on this machine: throughput and compile time (issue 18).

    python -m benchmarks.ab REV [--pairs 2] [--calls 6] [--loops afxntsm,afontsm,planar6]
                                [--batch 4096] [--t-final 1] [--json]

A target set on one machine cannot be read on another (the 2-core machines of this project
differ 2–5× per loop), and one machine's speed drifts up to 2× within minutes. What holds is a
ratio of calls made back to back: REV is checked out into a temporary git worktree, and the same
workload (`WORKLOAD`, the public API only, so that it runs on older trees) is compiled in two
fresh processes, one per tree, with the CLI's XLA configuration (process-wide, so that flags
compare too) and no compilation cache; the two processes then call it alternately, ABBA,
``--calls`` times each, and that ``--pairs`` times. Reported: the speed-up (the median of the
per-call ratios), the median traj-steps/s (each process's best call) and compile seconds (JAX's
trace, lowering and compile events of the first call) of each tree. Both trees must give the
same mean RMS (1e-9 relative), or the run stops. (Session 31, one change, 6 planar links: four
pairs of processes run one after the other gave 0.87–1.10×; two processes called alternately,
1.04×, the median of 12 per-call ratios.)

Loops (B members, T s, RK4 at dt = 1e-3 s, float64): ``afxntsm`` (Case 2, q0 within ±0.5 rad of
the paper's, t_f uniform in [1, 5] s), ``afontsm`` (the same with AFONTSM), ``planarN`` (the
default N-link arm, q0 within ±0.2 rad), ``urdf6`` (examples/robots/ur5.toml; n/a on trees
without URDF arms).
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: The loops besides ``planarN``.
LOOPS = ("afxntsm", "afontsm", "urdf6")

#: Run as ``python -c WORKLOAD LOOP B T`` with the tree under test first on PYTHONPATH; prints one
#: JSON object (traj_steps_per_s, compile_s, mean_rms) or {"error": ...}.
WORKLOAD = r"""
import json, os, sys, time
loop, B, T = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
from afxntsm_jax.cli import configure_xla_cpu
configure_xla_cpu()
import jax, jax.numpy as jnp, numpy as np, equinox as eqx
jax.config.update("jax_enable_x64", True)
import afxntsm_jax as afx
events = []
jax.monitoring.register_event_duration_secs_listener(
    lambda e, s, **_: events.append(s) if e.startswith("/jax/core/compile/") else None)
opts, rng = afx.SimOptions(t1=T, dt=1e-3), np.random.default_rng(0)
try:
    if loop in ("afxntsm", "afontsm"):
        s = afx.paper_system(2, controller=afx.make_controller(loop))
        q0 = jnp.asarray(np.asarray(afx.PAPER_Q0) + rng.uniform(-0.5, 0.5, (B, 2)))
        t_f = np.round(rng.uniform(1.0, 5.0, B) / 1e-3) * 1e-3
        s = eqx.tree_at(lambda s: s.fault.t_f, afx.broadcast_system(s, B), jnp.asarray(t_f))
        run = lambda: afx.simulate_batch(s, q0, jnp.zeros_like(q0), opts, system_axis=0)
    elif loop.startswith("planar"):
        n = int(loop[6:])
        s = afx.nlink_system(n)
        q0 = jnp.asarray(np.asarray(afx.nlink_q0(n)) + rng.uniform(-0.2, 0.2, (B, n)))
        run = lambda: afx.simulate_batch(s, q0, jnp.zeros_like(q0), opts)
    elif loop == "urdf6":
        p = afx.load_problem(os.path.join(os.environ["AB_ROOT"], "examples", "robots", "ur5.toml"))
        inputs = afx.sample_inputs(p.scenarios(), B, 0)
        inputs.update(q0=np.asarray(p.initial["q0"]) + rng.uniform(-0.05, 0.05, (B, p.n)), dq0=np.zeros((B, p.n)))
        s, q0, _ = afx.scenario_systems(inputs, p.controller["name"], p.system())
        run = lambda: afx.simulate_batch(s, q0, jnp.zeros_like(q0), opts, system_axis=0)
    else:
        raise ValueError(f"unknown loop {loop!r}")
except (AttributeError, ImportError, OSError, TypeError) as e:  # an older tree without this loop
    print(json.dumps({"error": f"{type(e).__name__}: {e}"}))
    sys.exit(0)
out = run()
print(json.dumps({"compile_s": sum(events), "mean_rms": float(np.nanmean(np.asarray(out.metrics.rms)))}), flush=True)
for _ in sys.stdin:  # one call per line read (simulate_batch returns host arrays: it has finished)
    t0 = time.perf_counter()
    run()
    print(json.dumps({"traj_steps_per_s": B * opts.n_steps / (time.perf_counter() - t0)}), flush=True)
"""


class Workload:
    """`WORKLOAD` of ``loop`` compiled in a fresh process of ``tree``: ``info`` (compile_s, mean_rms,
    or error), then `call` runs it once and returns its traj-steps/s."""

    def __init__(self, tree, loop, batch, t_final):
        env = dict(os.environ, PYTHONPATH=tree, AFXNTSM_CACHE_DIR="", AB_ROOT=ROOT)
        self.where = f"{loop} in {tree}"
        self.err = tempfile.TemporaryFile("w+")  # (a pipe left unread could fill and stall the process)
        self.proc = subprocess.Popen([sys.executable, "-c", WORKLOAD, loop, str(batch), str(t_final)], cwd=tree, env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.err, text=True)
        self.info = self._read()

    def _read(self):
        line = self.proc.stdout.readline()
        while line and not line.startswith("{"):
            line = self.proc.stdout.readline()
        if not line:
            self.proc.kill()
            self.err.seek(0)
            raise SystemExit(f"{self.where} failed (exit {self.proc.wait()}):\n{self.err.read()[-2000:]}")
        return json.loads(line)

    def call(self):
        self.proc.stdin.write("go\n")
        self.proc.stdin.flush()
        return self._read()["traj_steps_per_s"]

    def close(self):
        self.proc.stdin.close()
        self.proc.wait()
        self.err.close()


def interleaved(a, b, calls):
    """([a's traj-steps/s], [b's]): ``calls`` calls each, alternated a b b a a b …"""
    out = ([], [])
    for i in range(calls):
        for k in ((0, 1) if i % 2 == 0 else (1, 0)):
            out[k].append((a, b)[k].call())
    return out


def compare(rev, loops, pairs, batch, t_final, calls=6, log=print):
    """{loop: {"this": [runs], "rev": [runs], "ratios": [this / rev per call]}}: ``pairs`` process
    pairs per loop, each compiled, then called alternately (`interleaved`); a run is one process
    (compile_s, mean_rms, traj_steps_per_s = its best call) or an error (a tree without the loop)."""
    tmp = tempfile.mkdtemp(prefix="afxntsm-ab-")
    other = os.path.join(tmp, "tree")
    added = subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", other, rev], capture_output=True, text=True)
    if added.returncode != 0:
        shutil.rmtree(tmp, ignore_errors=True)
        raise ValueError(f"cannot check out {rev!r}: {(added.stderr.strip() or 'git failed').splitlines()[-1]}")
    try:
        runs = {loop: {"this": [], "rev": [], "ratios": []} for loop in loops}
        for loop in loops:
            for _ in range(pairs):
                this = Workload(ROOT, loop, batch, t_final)  # compiled one after the other
                if "error" in this.info:
                    raise SystemExit(f"{loop} failed in this tree: {this.info['error']}")
                other_w = Workload(other, loop, batch, t_final)
                try:
                    if "error" in other_w.info:  # only the older tree may lack a loop
                        runs[loop]["this"].append(dict(this.info, traj_steps_per_s=max(this.call() for _ in range(calls))))
                        runs[loop]["rev"].append(other_w.info)
                        log(f"{loop:8s} rev  {other_w.info['error']}")
                        continue
                    tps, tps_rev = interleaved(this, other_w, calls)
                finally:
                    this.close()
                    other_w.close()
                runs[loop]["ratios"] += [x / y for x, y in zip(tps, tps_rev)]
                for side, w, xs in (("this", this, tps), ("rev", other_w, tps_rev)):
                    runs[loop][side].append(dict(w.info, traj_steps_per_s=max(xs)))
                    log(f"{loop:8s} {side:4s} {max(xs):.3g} traj-steps/s (best of {calls}), compile {w.info['compile_s']:.1f} s")
            ok = [r for side in ("this", "rev") for r in runs[loop][side] if "error" not in r]
            rms = [r["mean_rms"] for r in ok]
            if rms and max(rms) - min(rms) > 1e-9 * abs(rms[0]):
                raise SystemExit(f"{loop}: the trees disagree on the mean RMS: {sorted(set(rms))}")
        return runs
    finally:
        subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", other], capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


def summary(runs):
    """{loop: medians of each tree, the speed-up (the median per-call ratio this / rev where the
    calls were interleaved, else the ratio of the medians) and the compile ratio}; None where a
    tree lacks the loop."""
    out = {}
    for loop, sides in runs.items():
        med = {side: None if any("error" in r for r in sides[side]) else
               {k: statistics.median(r[k] for r in sides[side]) for k in ("traj_steps_per_s", "compile_s")}
               for side in ("this", "rev")}
        both = med["this"] is not None and med["rev"] is not None
        speedup = (statistics.median(sides["ratios"]) if sides.get("ratios") else
                   med["this"]["traj_steps_per_s"] / med["rev"]["traj_steps_per_s"]) if both else None
        out[loop] = dict(med, speedup=speedup,
                         compile_ratio=med["this"]["compile_s"] / med["rev"]["compile_s"] if both else None)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev", help="the commit to compare with (any git revision)")
    ap.add_argument("--loops", default="afxntsm,afontsm,planar6", help="comma-separated (default afxntsm,afontsm,planar6)")
    ap.add_argument("--pairs", type=int, default=2, help="process pairs per loop (default 2)")
    ap.add_argument("--calls", type=int, default=6, help="interleaved calls of each process of a pair (default 6)")
    ap.add_argument("--batch", type=int, default=4096, help="members B (default 4096)")
    ap.add_argument("--t-final", type=float, default=1.0, help="horizon T, s (default 1)")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    args = ap.parse_args(argv)
    if args.pairs < 1 or args.calls < 1 or args.batch < 1 or not args.t_final > 0:
        ap.error(f"--pairs, --calls and --batch must be >= 1 and --t-final > 0, got {args.pairs}, {args.calls}, "
                 f"{args.batch}, {args.t_final}")
    loops = args.loops.split(",")
    unknown = [lp for lp in loops if lp not in LOOPS and not (lp.startswith("planar") and lp[6:].isdigit() and int(lp[6:]) >= 2)]
    if unknown:
        ap.error(f"unknown loop(s) {', '.join(map(repr, unknown))}; choose from {', '.join(LOOPS)}, planarN (N >= 2)")
    try:
        runs = compare(args.rev, loops, args.pairs, args.batch, args.t_final, args.calls,
                       log=lambda *a: print(*a, file=sys.stderr, flush=True))
    except ValueError as e:
        ap.error(str(e))
    res = summary(runs)
    if args.json:
        json.dump(dict(rev=args.rev, batch=args.batch, t_final=args.t_final, pairs=args.pairs, calls=args.calls, loops=res), sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    print(f"| loop | this tree, traj-steps/s | {args.rev} | speed-up | compile, s (this / {args.rev}) |")
    print("|---|---|---|---|---|")
    for loop, r in res.items():
        fmt = lambda m, k, f: "n/a" if m is None else format(m[k], f)  # noqa: E731
        ratio = "n/a" if r["speedup"] is None else f"{r['speedup']:.2f}×"
        print(f"| {loop} | {fmt(r['this'], 'traj_steps_per_s', '.3g')} | {fmt(r['rev'], 'traj_steps_per_s', '.3g')} | "
              f"{ratio} | {fmt(r['this'], 'compile_s', '.1f')} / {fmt(r['rev'], 'compile_s', '.1f')} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
