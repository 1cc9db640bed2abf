"""Throughput benchmark (issue 7): this project against NumPy RK4 and scipy, side by side, one run.

    python -m benchmarks.throughput [--quick] [--json]

Workload: Case 2 (AFxNTSM, fault gain 0.7 on joint 2), q0 uniform within
±0.5 rad of the paper's, t_f uniform in [1, 5] s, RK4, dt = 1e-3, T = 10 s
(``--quick``: T = 1 s). Reported as trajectory-steps per second (B·N / wall
time of the best of `WARM_CALLS` warm calls, JAX's and NumPy's, 2 for scipy: the shared machine's
speed varies by up to 2× from one second to the next) and as ratios; compile
times are JAX's own trace, lowering and XLA-compile events of the first call. Before
measuring, the harness checks that all three implementations agree on the RMS (1e-6
relative, float64), and that the gradient of the scalarised and of the array program agree.

XLA is configured as the `afxntsm` CLI configures it (`configure_xla_cpu`: `CODEGEN_FLAGS`,
i.e. 512-bit vectors and each time loop compiled as one kernel, and one XLA device per
core, so `simulate_batch` shards each chunk over all cores), but without its compilation cache
(every compile time is a cold one); flags already in XLA_FLAGS are kept. NumPy runs
single-threaded element-wise ops as a user's script would. The rows
``api_plain_f64_B4096`` and ``api_configured_f64_B4096`` run the README's batch example (4096
fault times, T = 2 s) as a user's plain script in a fresh process without XLA_FLAGS, without and
with `afx.configure_xla_cpu()` first (JSON ``api_path``: first-call seconds, devices), the
latter twice with one new compilation cache (``configured`` compiles, ``configured_cached`` finds
the program in the cache, as a second run of the same study does).
"""

import os

from afxntsm_jax.cli import configure_xla_cpu

configure_xla_cpu(cache=False)  # before JAX starts its backend

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import afxntsm_jax as afx  # noqa: E402
from afxntsm_jax._fast import batch_vmap  # noqa: E402
from tuning import TUNED  # noqa: E402

from . import numpy_closed_loop as npcl  # noqa: E402


#: Warm calls of each throughput row, the best reported: within one process the same program's
#: calls spread over 1.15–1.40e6 traj-steps/s (6 planar links, 16 calls, session 30), so that the best
#: of 2 (the robot rows until then) reported the machine's moment as much as the program.
WARM_CALLS = 5


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def workload(B, seed=0, dt=1e-3):
    """q0 within ±0.5 rad of the paper's; t_f uniform in [1, 5] s, on the step grid (so a
    fixed-step RK4 never straddles the fault switch and all three methods can agree to 1e-6)."""
    rng = np.random.default_rng(seed)
    q0 = np.asarray(afx.PAPER_Q0) + rng.uniform(-0.5, 0.5, (B, 2))
    t_f = np.round(rng.uniform(1.0, 5.0, B) / dt) * dt
    return q0, np.zeros((B, 2)), t_f


def robot_batch(system, q0s, opts):
    """The forward batch of a `robot_workloads` row, from rest."""
    return lambda: afx.simulate_batch(system, q0s, jnp.zeros_like(q0s), opts, system_axis=0)


def jax_batch(q0, dq0, t_f, opts, dtype):
    B = len(q0)
    sysB = eqx.tree_at(lambda s: s.fault.t_f, afx.broadcast_system(afx.paper_system(2), B), jnp.asarray(t_f))
    return lambda: afx.simulate_batch(sysB, jnp.asarray(q0), jnp.asarray(dq0), opts, system_axis=0, dtype=dtype)


#: Seconds of every JAX trace (top level), lowering and XLA compilation, as JAX reports them.
_COMPILE_EVENTS = []
jax.monitoring.register_event_duration_secs_listener(
    lambda event, secs, **_: _COMPILE_EVENTS.append(secs) if event.startswith("/jax/core/compile/") else None)


def timed(fn, repeat=1):
    """(first-call seconds, best warm seconds, result, compile seconds within the first call).

    Compile time is the sum of JAX's trace, lowering and XLA-compile events of the first call (not
    first − warm, which also counts the first execution's variance: up to 2× on this machine)."""
    n = len(_COMPILE_EVENTS)
    t = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t
    compiled = sum(_COMPILE_EVENTS[n:])
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return first, best, out, compiled


def paired(fwd, grad, pairs=7):
    """(best forward s, best gradient s, median of the per-pair ratios gradient / forward) of warm
    calls alternated pair by pair, so that the ratio compares the two programs within the same
    stretch of the machine's speed, which drifts 30–50 % over minutes (session 29: the best of 5
    calls of each gave the 2-DOF ratio as 2.58 in one harness run and 3.48 in the next)."""
    f, g = [], []
    for _ in range(pairs):
        for fn, out in ((fwd, f), (grad, g)):
            t = time.perf_counter()
            jax.block_until_ready(fn())
            out.append(time.perf_counter() - t)
    return min(f), min(g), float(np.median(np.asarray(g) / np.asarray(f)))


def robot_workloads(B, seed=0):
    """(key, batched system, q0s): 2-DOF AFONTSM (Case 2's loop), a 6-link planar arm and the 6-DOF
    URDF arm (examples/robots/ur5.toml), each AFxNTSM unless named, q0 within ±0.05 rad."""
    rng = np.random.default_rng(seed)
    robots = os.path.join(os.path.dirname(__file__), "..", "examples", "robots")
    problems = {"afontsm": afx.paper_problem("paper2").replace({"controller.name": "afontsm"}),
                "planar6": afx.Problem.from_dict({"robot": {"model": "planar", "links": 6}}),
                "urdf6": afx.load_problem(os.path.join(robots, "ur5.toml"))}
    for key, p in problems.items():
        inputs = afx.sample_inputs(p.scenarios(), B, seed)
        inputs.update(q0=np.asarray(p.initial["q0"]) + rng.uniform(-0.05, 0.05, (B, p.n)), dq0=np.zeros((B, p.n)))
        system, q0s, _ = afx.scenario_systems(inputs, p.controller["name"], p.system())
        yield key, system, q0s


#: The README's batch example (4096 fault times, T = 2 s) as a user's plain script: ``configured``
#: calls `afx.configure_xla_cpu()` first, ``plain`` does not (JAX's defaults: one CPU device).
API_SCRIPT = """
import json, sys, time
import afxntsm_jax as afx
if sys.argv[1].startswith("configured"):
    afx.configure_xla_cpu()  # (its compilation cache: AFXNTSM_CACHE_DIR)
import jax, jax.numpy as jnp, equinox as eqx
jax.config.update("jax_enable_x64", True)
system = afx.paper_system(2)
B = 4096
systems = eqx.tree_at(lambda s: s.fault.t_f, afx.broadcast_system(system, B), jnp.linspace(0.5, 5, B))
q0, dq0, opts = jnp.tile(jnp.array(afx.PAPER_Q0), (B, 1)), jnp.zeros((B, 2)), afx.SimOptions(t1=2.0)
run = lambda: afx.simulate_batch(systems, q0, dq0, opts, system_axis=0)
t = time.perf_counter(); run(); first = time.perf_counter() - t
warm = []
for _ in range(3):
    t = time.perf_counter(); run(); warm.append(time.perf_counter() - t)
print(json.dumps({"first_s": first, "traj_steps_per_s": B * opts.n_steps / min(warm), "devices": len(jax.devices())}))
"""


#: The 2-DOF rows (forward, and the B = 64 gradient) in a process configured as the CLI configures one
#: for the paper's 2-DOF arm (`configure_xla_cpu(duplicate_fusions=False)`, `duplicate_fusions_for`; JSON
#: ``no_duplication``).
TWO_JOINT_SCRIPT = """
import json, sys
from afxntsm_jax.cli import configure_xla_cpu
configure_xla_cpu(duplicate_fusions=False, cache=False)
import jax
jax.config.update("jax_enable_x64", True)
from benchmarks import throughput as bt
t1 = float(sys.argv[1])
out = bt.forward_rows(t1)
detail, grads = bt.grad_rows(t1, programs=(("scalarised", True),))
out["grad"] = (detail["scalarised"], [g.tolist() for g in grads["scalarised"]])
print(json.dumps(out))
"""


def forward_rows(t1):
    """{row: (traj-steps/s, compile s, RMS of every member)} of the 2-DOF AFxNTSM and AFONTSM loops,
    B = 4096, float64, as the main rows measure them."""
    opts, out = afx.SimOptions(t1=t1), {}
    q0, dq0, t_f = workload(4096)
    _, system, q0s = next(w for w in robot_workloads(4096) if w[0] == "afontsm")
    for row, run in (("jax_f64_B4096", jax_batch(q0, dq0, t_f, opts, jnp.float64)),
                     ("jax_f64_B4096_afontsm", robot_batch(system, q0s, opts))):
        _, warm, r, compiled = timed(run, repeat=WARM_CALLS)
        out[row] = (4096 * opts.n_steps / warm, compiled, np.asarray(r.metrics.rms).tolist())
    return out


def grad_rows(t1, programs=(("scalarised", True), ("array", False)), dt=1e-3):
    """({program: {forward_s, grad_s, compile_grad_s}}, {program: gradient}) of the batch-mean RMS of
    the 2-DOF AFxNTSM loop w.r.t. its 11 gains (θ, η, γ, λ; not the boundary layer φ or the surrogate
    floor δ), B = 64, on one device. Reverse mode through the scalarised step (the fastest forward
    program at this B), one jax.checkpoint per step; the array program's beside it."""
    opts = afx.SimOptions(t1=t1, dt=dt)
    B = 64
    q0, dq0, t_f = workload(B)
    sys0 = afx.paper_system(2)
    names = TUNED["afxntsm"]

    def loss(gains, opts):
        ctrl = eqx.tree_at(lambda c: tuple(getattr(c, k) for k in names), sys0.controller, tuple(gains))
        s = eqx.tree_at(lambda s: s.controller, sys0, ctrl)
        m, _, _ = batch_vmap(lambda q, tf: afx.rollout(eqx.tree_at(lambda s: s.fault.t_f, s, tf), q, jnp.zeros(2), opts))(
            jnp.asarray(q0), jnp.asarray(t_f))
        return jnp.mean(m.rms)

    gains = [jnp.asarray(afx.gains(sys0.controller)[k]) for k in names]
    grads, detail = {}, {}
    for program, scal in programs:
        o = dataclasses.replace(opts, scalarize=scal)
        fwd = jax.jit(lambda g, o=o: loss(g, o))
        grad = jax.jit(jax.grad(lambda g, o=o: loss(g, o)))
        jax.block_until_ready(fwd(gains))
        _, _, grads[program], g_compiled = timed(lambda: jax.block_until_ready(grad(gains)))
        f_warm, g_warm, ratio = paired(lambda: fwd(gains), lambda: grad(gains))
        grads[program] = [np.asarray(g) for g in grads[program]]
        detail[program] = {"forward_s": f_warm, "grad_s": g_warm, "ratio": ratio, "compile_grad_s": g_compiled}
        log(f"grad B={B} ({len(names)} gains), {program} program: forward {f_warm:.3f} s, grad {g_warm:.3f} s, "
            f"ratio {ratio:.2f} (paired), grad compile {g_compiled:.1f} s")
    return detail, grads


def api_path(mode, cache_dir=""):
    """The README's batch example run as a plain script in a fresh process without XLA_FLAGS,
    with `configure_xla_cpu`'s compilation cache in ``cache_dir`` ("": none)."""
    return _fresh_process(API_SCRIPT, mode, env={"AFXNTSM_CACHE_DIR": cache_dir})


def _fresh_process(script, *args, env=None):
    """The last line of ``script``'s stdout as JSON, run in a new process without XLA_FLAGS (and
    with the variables ``env``)."""
    import subprocess

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"} | (env or {})
    out = subprocess.run([sys.executable, "-c", script, *map(str, args)], env=env, capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def machine():
    """The CPU as the figures depend on it: model, cores, widest vector ISA, L2 per core."""
    model, isa = platform.processor() or platform.machine(), "?"
    try:
        with open("/proc/cpuinfo") as f:
            info = f.read()
        model = next((ln.split(":", 1)[1].strip() for ln in info.splitlines() if ln.startswith("model name")), model)
        flags = next((ln.split(":", 1)[1].split() for ln in info.splitlines() if ln.startswith("flags")), [])
        isa = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "SSE"
    except OSError:
        pass
    l2 = afx._fast.l2_cache_bytes()
    return f"{model}, {os.cpu_count()} cores, {isa}, L2 {l2 // 1024 if l2 else '?'} KiB per core"


def scipy_single(q0, t_f, t1, dt):
    """scipy solve_ivp (RK45, max_step = dt, tight tolerances) on the NumPy right-hand side, B = 1."""
    from scipy.integrate import solve_ivp

    grid = np.linspace(0.0, t1, round(t1 / dt) + 1)
    y0 = np.concatenate([q0, [0.0, 0.0], np.zeros(3)])
    f = lambda t, y: npcl.rhs(t, y[:, None], np.array([t_f]), 0.7)[0][:, 0]  # noqa: E731
    sol = solve_ivp(f, (0.0, t1), y0, method="RK45", t_eval=grid, max_step=dt, rtol=1e-10, atol=1e-12)
    qd1 = 1.45 - 1.4 * np.exp(-grid) + 0.6 * np.exp(-4 * grid)
    qd2 = 1.25 + np.exp(-grid) - 0.5 * np.exp(-4 * grid)
    e = np.stack([sol.y[0] - qd1, sol.y[1] - qd2])
    return np.sqrt(np.mean(e**2, axis=1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="T = 1 s instead of 10 s")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    args = ap.parse_args(argv)
    t1 = 1.0 if args.quick else 10.0
    dt = 1e-3
    opts = afx.SimOptions(t1=t1, dt=dt)
    N = opts.n_steps
    log(f"devices: {jax.devices()}; T = {t1} s, dt = {dt} s, N = {N} steps")
    res = {"xla_flags": os.environ["XLA_FLAGS"], "t_final": t1, "dt": dt, "machine": machine(),
           "devices": len(jax.devices()), "jax": jax.__version__}
    sps, compile_s, rms = {}, {}, {}

    # --- agreement (float64): JAX vs NumPy (same RK4) on 16 members, JAX vs scipy on one ---------
    # RK4 at dt = 1e-3 carries a truncation error of ~3e-6 in the RMS on this non-smooth loop
    # (|e|^{η1−1}, sign s); against scipy (RK45, rtol 1e-10) the JAX run therefore uses dt/4 on the
    # same output grid (save_every = 4), where it agrees to < 1e-6. Both gaps are reported.
    q0, dq0, t_f = workload(16)
    jr = jax_batch(q0, dq0, t_f, opts, jnp.float64)().metrics.rms
    nr = npcl.simulate_rk4(q0, dq0, t_f, t1=t1, dt=dt)
    fine = afx.SimOptions(t1=t1, dt=dt / 4, save_every=4)
    jr_fine = jax_batch(q0[:1], dq0[:1], t_f[:1], fine, jnp.float64)().metrics.rms[0]
    first, again, sr, _ = timed(lambda: scipy_single(q0[0], t_f[0], t1, dt), repeat=1)
    scipy_s = min(first, again)  # nothing to compile: both calls count
    agree = {
        "jax_vs_numpy": float(np.max(np.abs(jr / nr - 1))),
        "jax_vs_scipy": float(np.max(np.abs(jr_fine / sr - 1))),
        "rk4_dt1e-3_truncation_vs_scipy": float(np.max(np.abs(jr[0] / sr - 1))),
    }
    log(f"RMS agreement (max relative): {agree}")
    if max(agree["jax_vs_numpy"], agree["jax_vs_scipy"]) > 1e-6:
        raise SystemExit(f"implementations disagree on the RMS: {agree}")
    res["rms_agreement"] = agree
    sps["scipy_single"] = N / scipy_s
    log(f"scipy solve_ivp RK45 single: {scipy_s:.2f} s")

    # --- JAX batched --------------------------------------------------------------------------
    for B in (1, 256, 4096):
        q0, dq0, t_f = workload(B)
        for name, dtype in (("f64", jnp.float64), ("f32", jnp.float32)):
            if B == 4096:  # its compile time measured afresh (B = 256 may have compiled the same block)
                jax.clear_caches()
            first, warm, out, compiled = timed(jax_batch(q0, dq0, t_f, opts, dtype), repeat=WARM_CALLS)
            sps[f"jax_{name}_B{B}"] = B * N / warm
            rms[f"jax_{name}_B{B}"] = np.asarray(out.metrics.rms)
            if B == 4096 and name == "f64":
                compile_s["forward"] = compiled
            log(f"jax {name} B={B}: first {first:.2f} s (compile {compiled:.2f} s), warm {warm:.3f} s, "
                f"{B * N / warm:.3g} traj-steps/s")

    # --- other robots and controllers (issue 18): B = 4096, f64 -----------------------------------
    for key, system, q0s in robot_workloads(4096):
        first, warm, out, compiled = timed(robot_batch(system, q0s, opts), repeat=WARM_CALLS)
        sps[f"jax_f64_B4096_{key}"] = 4096 * N / warm
        rms[f"jax_f64_B4096_{key}"] = np.asarray(out.metrics.rms)
        compile_s[f"forward_{key}"] = compiled
        log(f"jax f64 B=4096 {key}: compile {compiled:.1f} s, warm {warm:.3f} s, {4096 * N / warm:.3g} traj-steps/s")

    # --- NumPy RK4 vectorised over the batch ------------------------------------------------------
    q0, dq0, t_f = workload(4096)
    n_np = min(N, 1000)  # NumPy's cost per step is constant: time 1 s of simulated time
    _, np_s, _, _ = timed(lambda: npcl.simulate_rk4(q0, dq0, t_f, t1=n_np * dt, dt=dt), repeat=WARM_CALLS)
    sps["numpy_f64_B4096"] = 4096 * n_np / np_s
    log(f"numpy B=4096: {np_s:.2f} s for {n_np} steps, {sps['numpy_f64_B4096']:.3g} traj-steps/s")

    # --- gradient of the batch-mean RMS w.r.t. all gains (B = 64) -------------------------------
    detail, grads = grad_rows(t1)
    gap = max(float(np.max(np.abs(a - b) / np.abs(b))) for a, b in zip(grads["scalarised"], grads["array"]))
    log(f"gradients of the two programs agree to {gap:.1e} (max relative)")
    if gap > 1e-6:  # rounding differences, grown over T = 10 s of a chattering loop (1e-12 at T = 1 s)
        raise SystemExit(f"the scalarised and array gradients disagree: {gap:.2e}")
    compile_s["grad_dup"] = detail["scalarised"]["compile_grad_s"]
    res["grad_over_forward_dup"] = detail["scalarised"]["ratio"]
    res["grad_array_over_forward"] = detail["array"]["grad_s"] / detail["scalarised"]["forward_s"]
    res["grad_detail"] = detail
    res["grad_agreement"] = gap
    res["grad_adjoint"] = "reverse mode through lax.scan of the scalarised RK4 step, one jax.checkpoint per step"

    # --- the 2-DOF rows as the CLI runs the paper's arm: a process without fusion duplication ------------
    two = _fresh_process(TWO_JOINT_SCRIPT, t1)
    g_detail, g = two.pop("grad")
    g_gap = max(float(np.max(np.abs(np.asarray(a) / b - 1))) for a, b in zip(g, grads["scalarised"]))
    res["grad_over_forward"] = g_detail["ratio"]
    compile_s["grad"] = g_detail["compile_grad_s"]
    res["no_duplication"] = {"grad_detail": g_detail, "grad_agreement": g_gap}
    log(f"grad B=64, duplicate_fusions=False: forward {g_detail['forward_s']:.3f} s, grad {g_detail['grad_s']:.3f} s, "
        f"ratio {res['grad_over_forward']:.2f}, grad compile {g_detail['compile_grad_s']:.1f} s; "
        f"gradient agrees to {g_gap:.1e}")
    if g_gap > 1e-8:  # rounding only (fusion decides where values are computed, not how)
        raise SystemExit(f"the gradient without fusion duplication disagrees: {g_gap:.2e}")
    for row, (v, compiled, r) in two.items():
        gap = float(np.max(np.abs(np.asarray(r) / rms[row] - 1)))
        sps[f"{row}_nodup"] = v
        res["no_duplication"][row] = {"compile_s": compiled, "rms_agreement": gap}
        log(f"{row}, duplicate_fusions=False: compile {compiled:.1f} s, {v:.3g} traj-steps/s "
            f"({v / sps[row]:.2f}x), RMS agrees to {gap:.1e}")
        if gap > 1e-8:
            raise SystemExit(f"{row}: the run without fusion duplication disagrees on the RMS: {gap:.2e}")

    # --- gradient through the 6-DOF URDF loop (B = 64, the 11 gains), batch-minor, as the forward pass ---
    names = TUNED["afxntsm"]
    _, system, q0s = next(w for w in robot_workloads(64) if w[0] == "urdf6")
    o = dataclasses.replace(opts, t1=min(t1, 1.0))

    def urdf_loss(gains, vmap=batch_vmap):
        s = eqx.tree_at(lambda s: tuple(getattr(s.controller, k) for k in names), system,
                        tuple(jnp.broadcast_to(g, (64,)) for g in gains))
        m, _, _ = vmap(lambda s, q: afx.rollout(s, q, jnp.zeros_like(q), o))(s, q0s)
        return jnp.mean(m.rms)

    ugains = [jnp.asarray(getattr(system.controller, k)[0]) for k in names]
    fwd, grad = jax.jit(urdf_loss), jax.jit(jax.grad(urdf_loss))
    f_compiled = timed(lambda: jax.block_until_ready(fwd(ugains)))[3]
    _, _, g, g_compiled = timed(lambda: jax.block_until_ready(grad(ugains)))
    f_warm, g_warm, u_ratio = paired(lambda: fwd(ugains), lambda: grad(ugains), pairs=3)
    g_vmap = jax.jit(jax.grad(lambda gains: urdf_loss(gains, jax.vmap)))(ugains)  # the batch-major program
    res["grad_over_forward_urdf6"] = u_ratio
    g, g_vmap = np.asarray(g), np.asarray(g_vmap)
    res["grad_agreement_urdf6"] = float(np.max(np.abs(g - g_vmap)) / np.max(np.abs(g_vmap)))
    if res["grad_agreement_urdf6"] > 1e-8:
        raise SystemExit(f"the batch-minor and jax.vmap UR5 gradients disagree: {res['grad_agreement_urdf6']:.2e}")
    compile_s["grad_urdf6"] = g_compiled
    log(f"grad B=64 urdf6 (T = {o.t1} s): forward {f_warm:.3f} s, grad {g_warm:.3f} s, ratio {u_ratio:.2f} (paired), "
        f"compile {f_compiled:.1f} / {g_compiled:.1f} s; equal to jax.vmap's gradient to "
        f"{res['grad_agreement_urdf6']:.1e} (of the largest entry)")

    # --- the Python API as a user's script runs it (issue 18 item 5), beside the CLI's configuration ---
    with tempfile.TemporaryDirectory() as cache:
        res["api_path"] = {mode: api_path(mode, cache if mode != "plain" else "")
                           for mode in ("plain", "configured", "configured_cached")}
    for mode, r in res["api_path"].items():
        sps[f"api_{mode}_f64_B4096"] = r["traj_steps_per_s"]
        log(f"API script ({mode}, README batch example, T = 2 s): {r['devices']} device(s), first call "
            f"{r['first_s']:.1f} s, warm {r['traj_steps_per_s']:.3g} traj-steps/s")

    res["traj_steps_per_s"] = sps
    res["ratio_jax_f64_vs_numpy"] = sps["jax_f64_B4096"] / sps["numpy_f64_B4096"]
    res["ratio_jax_f32_vs_numpy"] = sps["jax_f32_B4096"] / sps["numpy_f64_B4096"]
    res["ratio_single_vs_scipy"] = sps["jax_f64_B1"] / sps["scipy_single"]
    res["compile_s"] = compile_s
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if args.json:
        json.dump(res, sys.stdout, indent=2)
        print()
    else:
        print("| measure | value |\n|---|---|")
        for k, v in sps.items():
            print(f"| {k} traj-steps/s | {v:.3g} |")
        for k in ("ratio_jax_f64_vs_numpy", "ratio_jax_f32_vs_numpy", "ratio_single_vs_scipy", "grad_over_forward",
                  "grad_over_forward_dup", "grad_array_over_forward", "grad_over_forward_urdf6"):
            print(f"| {k} | {res[k]:.2f} |")
        print(f"| compile forward / grad (s) | {compile_s['forward']:.1f} / {compile_s['grad']:.1f} |")
        print(f"| peak RSS (MB) | {res['peak_rss_mb']:.0f} |")


if __name__ == "__main__":
    main()
