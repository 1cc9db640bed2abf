"""Simulation: one jitted rollout, used for a single dense run and, vmapped, for batches (SPEC §4).

The default is the paper setting: classical RK4 (`RK4`, a diffrax solver) at a constant
step dt, metrics on the step grid. Each step is the explicit Runge–Kutta step
of a diffrax solver's Butcher tableau, written out inside a `lax.scan`, so
metrics accumulate in the scan carry and batch runs store no dense trajectory. ``adaptive=True`` integrates with `diffrax.diffeqsolve`
(Tsit5, PID step control, the fault time as a jump time) and evaluates the
same metrics on the saved grid. A system with a sample period (`Actuation`, SPEC §11)
runs under digital control: a controller clock in the scan carry (`_sampler`) evaluates
the law once per sample and holds its output between samples.
"""

import dataclasses
import math
import os
from typing import NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _metrics, _modal
from ._actuation import check_sampling
from ._checks import check, check_admissible
from ._closed_loop import ClosedLoop, Outputs
from ._dynamics import SAVED
from ._rk4 import RK4
from ._fast import scalarize, split_entries

#: Per-trajectory status codes.
STATUS = ("ok", "diverged", "non-finite", "solver failure")
OK, DIVERGED, NONFINITE, SOLVER_FAILURE = range(4)

_SOLVERS = {
    "euler": diffrax.Euler, "heun": diffrax.Heun, "midpoint": diffrax.Midpoint,
    "ralston": diffrax.Ralston, "rk4": RK4, "bosh3": diffrax.Bosh3,
    "tsit5": diffrax.Tsit5, "dopri5": diffrax.Dopri5, "dopri8": diffrax.Dopri8,
}


#: Solvers with an embedded error estimate (usable with ``adaptive=True``).
ADAPTIVE_SOLVERS = tuple(k for k, v in _SOLVERS.items() if getattr(getattr(v, "tableau", None), "b_error", None)
                         is not None)
#: What the per-step checkpoint of a reverse pass stores: M(q) and q̈ of each forward-dynamics call.
_REMAT_POLICY = jax.checkpoint_policies.save_only_these_names(*SAVED)
#: Most integration steps of one run (the step counter is a 32-bit integer).
MAX_STEPS = 2**31 - 1


@dataclasses.dataclass(frozen=True)
class SimOptions:
    """Static options of a rollout (changing one recompiles).

    - ``t1``: horizon T, s; ``dt``: integration step, s;
    - ``save_every``: outputs and metrics every ``save_every`` steps (output
      spacing ``dt * save_every``; default 1, the paper's grid);
    - ``solver``: a name in `SOLVERS` ("rk4" default);
    - ``adaptive``: diffeqsolve with PID step control (``rtol``, ``atol``,
      at most ``max_steps``), outputs still every ``dt``;
    - ``epsilon``: settling band on max_i |e_i|, rad; ``epsilon_s``: reaching
      band on ‖s‖;
    - ``divergence_bound``: a run with |q| or |q̇| above it is stopped as
      "diverged";
    - ``scalarize``: emit the fixed-step RK step entry by entry (`scalarize`),
      which vectorises over a vmapped batch (forward and gradient; at B = 64
      2.5–3× faster than the array program, for 2× its compile time; not
      AFONTSM's gradient, 1.6× slower than the array program's and 74 s of
      compilation against 12 s at B = 64: leave it off there);
      ``None`` (default) = on in `simulate_batch` from `SCALARIZE_MIN_BATCH`
      members per device, off elsewhere (pass True to a vmapped `rollout`).
    """

    t1: float = 10.0
    dt: float = 1e-3
    solver: str = "rk4"
    adaptive: bool = False
    rtol: float = 1e-8
    atol: float = 1e-8
    max_steps: int = 1_000_000
    epsilon: float = 1e-3
    epsilon_s: float = 1e-2
    divergence_bound: float = 1e6
    save_every: int = 1
    scalarize: bool | None = None

    def __post_init__(self):
        check("t_final", self.t1, lambda v: v > 0, "t_final > 0")
        check("dt", self.dt, lambda v: v > 0, "dt > 0")
        check("dt", self.dt, lambda v: v <= self.t1, f"dt <= t_final = {self.t1}")
        check("epsilon", self.epsilon, lambda v: v > 0, "epsilon > 0")
        check("epsilon_s", self.epsilon_s, lambda v: v > 0, "epsilon_s > 0")
        if not isinstance(self.save_every, int) or self.save_every < 1:
            raise ValueError(f"save_every must be a positive integer, got {self.save_every!r}")
        self.n_outputs  # t1 must be a whole number of output intervals
        if self.solver not in _SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}; choose from {', '.join(_SOLVERS)}")
        if self.adaptive and self.solver not in ADAPTIVE_SOLVERS:
            raise ValueError(f"solver {self.solver!r} has no error estimate for adaptive steps; choose from "
                             f"{', '.join(ADAPTIVE_SOLVERS)}")
        for name in ("rtol", "atol", "divergence_bound"):
            check(name, getattr(self, name), lambda v: v > 0, f"{name} > 0")
        if not isinstance(self.max_steps, int) or not 1 <= self.max_steps <= MAX_STEPS:
            raise ValueError(f"max_steps must be an integer in 1..{MAX_STEPS}, got {self.max_steps!r}")

    @property
    def n_steps(self) -> int:
        """Integration steps in [0, t1] (at most `MAX_STEPS`)."""
        ratio = self.t1 / self.dt
        if not ratio <= MAX_STEPS:
            raise ValueError(f"t_final / dt = {self.t1:g} / {self.dt:g} = {ratio:.3g} steps: more than the "
                             f"{MAX_STEPS} a run can take")
        n = round(ratio)
        if not math.isclose(n * self.dt, self.t1, rel_tol=1e-9):
            raise ValueError(f"t_final = {self.t1} must be a whole number of steps dt = {self.dt}")
        return n

    @property
    def n_outputs(self) -> int:
        """Output intervals N: the grid has N + 1 points t_k = k dt save_every."""
        if self.n_steps % self.save_every:
            raise ValueError(f"save_every = {self.save_every} must divide the {self.n_steps} steps")
        return self.n_steps // self.save_every

    @property
    def dt_out(self) -> float:
        return self.dt * self.save_every


class Trajectory(NamedTuple):
    """Dense outputs on the grid t_k = k dt, k = 0..N (leading axis N + 1)."""

    t: jnp.ndarray
    q: jnp.ndarray
    dq: jnp.ndarray
    outputs: Outputs  # q_d, e, s, u, xi_hat, a1_margin


def _tree_where(pred, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


def _health(y, bound):
    q, dq, _ = y
    leaves = jax.tree_util.tree_leaves(y)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
    big = jnp.maximum(jnp.max(jnp.abs(q)), jnp.max(jnp.abs(dq))) > bound
    return jnp.where(~finite, NONFINITE, jnp.where(big, DIVERGED, OK))


def explicit_rk_step(solver, f, t, y, h, k1, loop=False):
    """One step of the explicit Runge–Kutta method of ``solver`` (its diffrax Butcher tableau).

    Written out stage by stage (unrolled, zero coefficients skipped), so XLA
    fuses the whole step; diffrax's own `step` loops over stages instead.
    ``k1`` = f(t, y) is passed in because the rollout already evaluated it; ``h`` is a float (or a
    concrete array). Where ``f`` gives a `ModalRate` (a diagonal linear state's ẋ; unrolled stages
    only), that state's stages are formed from y and the stage inputs directly (`_modal`).
    ``loop``: where each stage uses only the one before (classical RK4, midpoint), the stages
    run as a `lax.scan` over their coefficients instead, so ``f`` is compiled once, not once
    per stage (the array program of a 6-DOF arm: a third of the compile time, as fast).
    Equals `diffrax.diffeqsolve` with the same solver at constant step (tested).
    """
    tab = getattr(solver, "tableau", None)
    if tab is None:  # Euler
        return jax.tree_util.tree_map(lambda y_, k_: y_ + h * k_, y, k1)
    add = lambda c, u, v: jax.tree_util.tree_map(lambda u_, v_: u_ + c * v_, u, v)  # noqa: E731

    if loop and not any(np.any(a[:-1]) for a in tab.a_lower):
        def stage(carry, coeffs):  # k_{i+1} = f(t + c_i h, y + h a_i k_i), Σ b_i k_i accumulated
            k, acc = carry
            a_i, c_i, b_i = coeffs
            k = f(t + c_i * h, add(h * a_i, y, k))
            return (k, add(b_i, acc, k)), None

        dtype = jnp.result_type(*jax.tree_util.tree_leaves(y))
        coeffs = jnp.asarray(np.array([[a[-1] for a in tab.a_lower], tab.c, tab.b_sol[1:]]), dtype)
        acc = jax.tree_util.tree_map(lambda k_: float(tab.b_sol[0]) * k_, k1)
        (_, acc), _ = jax.lax.scan(stage, (k1, acc), coeffs.T)
        return add(h, y, acc)

    def combine(coeffs, ks):  # a `ModalRate` leaf of k: its stage from y and the stage inputs (`_modal`)
        def leaf(y_, *k_):
            if _modal.is_rate(k_[0]):
                return _modal.stage(y_, k_, tab.a_lower, tab.b_sol, h)
            return y_ + h * sum(float(c) * kk for c, kk in zip(coeffs, k_) if c != 0)
        return jax.tree_util.tree_map(leaf, y, *ks)

    ks = [k1]
    for a_i, c_i in zip(tab.a_lower, tab.c):
        ks.append(f(t + float(c_i) * h, combine(a_i, ks)))
    return combine(tab.b_sol, ks)


def rollout(system: ClosedLoop, q0, dq0, opts: SimOptions = SimOptions(), *, dense: bool = False):
    """Simulates one trajectory: returns (Metrics, status, Trajectory or None).

    Pure and differentiable in every array of ``system``, ``q0`` and ``dq0``;
    vmap it for batches. A member whose state leaves the finite range or
    ``opts.divergence_bound`` is frozen at its last good state and flagged, so
    it never produces NaN.
    """
    system, q0, dq0 = prepare(system, q0, dq0)
    system = eqx.tree_at(lambda s: s.controller, system, system.controller.prepared())
    dtype = q0.dtype
    N, dt, se, dt_out = opts.n_outputs, opts.dt, opts.save_every, opts.dt_out
    y0 = system.initial_state(q0, dq0)
    y0 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), y0)
    t_f = jnp.min(system.fault.t_f)  # post-fault metrics from the first fault (t_f may be per joint)
    m0 = _metrics.init(system.n, dtype)
    step_t = lambda i: jnp.asarray(i * dt, dtype)  # noqa: E731  (time of step i)
    grid_t = lambda k: step_t(k * se)  # noqa: E731  (time of output k)

    def observe(m, k, y, out=None):
        t = grid_t(k)
        if out is None:
            _, out = system.evaluate(t, y)
        w = jnp.where((k == 0) | (k == N), dt_out / 2, dt_out).astype(dtype)  # trapezoid weights
        return _metrics.update(m, t, out, w, t_f, opts.epsilon, opts.epsilon_s), out

    solver = _SOLVERS[opts.solver]()
    act = system.actuation
    sampled, noisy = act is not None and act.sampled, act is not None and act.noisy

    if not opts.adaptive:
        h = dt  # a Python float: static, as `_modal` needs it
        control, ctl0 = _sampler(system, y0, dt, dtype)

        def advance(y, status, i, ctl, loop):
            ctl, kw = control(i, y, ctl)
            kw = dict(kw, modal=not loop and hasattr(solver, "tableau"))
            k1, out = system.evaluate(step_t(i), y, **kw)  # outputs at t_i and RK stage 1
            field = lambda t, y_: system.evaluate(t, y_, **kw)[0]  # noqa: E731
            y1 = explicit_rk_step(solver, field, step_t(i), y, h, k1, loop)
            status = jnp.where(status == OK, _health(y1, opts.divergence_bound), status)
            return _tree_where(status == OK, y1, y), status, ctl, out

        def step_body(loop):
            def body(carry, k):
                y0_k, status, m, ctl = carry
                y, status, ctl, out = advance(y0_k, status, k * se, ctl, loop)
                m, _ = observe(m, k, y0_k, out)
                if se > 1:
                    sub = lambda j, c: advance(c[0], c[1], k * se + j, c[2], loop)[:3]  # noqa: E731
                    y, status, ctl = jax.lax.fori_loop(1, se, sub, (y, status, ctl))
                return (y, status, m, ctl), ((y0_k, out) if dense else None)
            return body

        # Every carry leaf made to depend on q0 (by a 0 that XLA folds away), so that under vmap
        # the scan is batched in one pass: its batching rule re-batches the whole body each time
        # a carry turns out batched (3 passes, 40 % of the scalarised step's trace time).
        dep = jnp.where(q0[0] == q0[0], 0, 0)
        carry0 = jax.tree_util.tree_map(lambda x: x + dep.astype(x.dtype), (y0, jnp.asarray(OK), m0, ctl0))
        scalarized = opts.scalarize and not (sampled or noisy)  # (random bits and integer sampling clocks)
        # Scalarised, the RK stages are unrolled (at B = 4096 1.1–1.4× faster than looped, and a
        # cheaper gradient); as an array program (larger systems) they are looped (a third of the
        # compile time, as fast).
        if scalarized:  # the carry as entries (see split_entries)
            carry0, rebuild = split_entries(carry0)

            def on_entries(body_arrays):
                def body(entries, k):
                    carry, out = body_arrays(rebuild(entries), k)
                    return split_entries(carry)[0], out
                return body

            body = scalarize(on_entries(step_body(loop=False)), otherwise=on_entries(step_body(loop=True)))
        else:
            body = step_body(loop=True)
        body = jax.checkpoint(body, prevent_cse=False, policy=_REMAT_POLICY)  # prevent_cse: safe inside scan
        carry, stacked = jax.lax.scan(body, carry0, jnp.arange(N))
        yN, status, m, ctl = rebuild(carry) if scalarized else carry
        _, kw = control(N * se, yN, ctl)
        m, out_N = observe(m, N, yN, system.evaluate(grid_t(N), yN, **kw)[1])
    else:
        if sampled or noisy:
            raise ValueError("actuation.sample_period and noise need fixed steps (adaptive = false)")
        term = diffrax.ODETerm(system.vector_field)
        ts = grid_t(jnp.arange(N + 1))
        controller = diffrax.ClipStepSizeController(
            diffrax.PIDController(rtol=opts.rtol, atol=opts.atol), jump_ts=jnp.ravel(system.fault.t_f)
        )
        sol = diffrax.diffeqsolve(
            term, solver, ts[0], ts[-1], dt, y0, saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=controller, max_steps=opts.max_steps, throw=False,
        )
        ys = jax.tree_util.tree_map(lambda x: jnp.where(jnp.isfinite(x), x, 0), sol.ys)  # past a failure

        def body(m, k_y):
            k, y = k_y
            m, out = observe(m, k, y)
            return m, ((y, out) if dense else None)

        y_init = jax.tree_util.tree_map(lambda x: x[:-1], ys)
        yN = jax.tree_util.tree_map(lambda x: x[-1], ys)
        m, stacked = jax.lax.scan(body, m0, (jnp.arange(N), y_init))
        status = jnp.where(sol.result == diffrax.RESULTS.successful, _health(yN, opts.divergence_bound), SOLVER_FAILURE)
        m, out_N = observe(m, N, yN)

    metrics = _metrics.finalize(m, opts.t1, dt_out)
    if not dense:
        return metrics, status, None
    ys, outs = stacked
    append = lambda a, b: jnp.concatenate([a, b[None]], 0)  # noqa: E731
    ys = jax.tree_util.tree_map(append, ys, yN)
    outs = jax.tree_util.tree_map(append, outs, out_N)
    traj = Trajectory(grid_t(jnp.arange(N + 1)), ys[0], ys[1], outs)
    return metrics, status, traj


def _sampler(system: ClosedLoop, y0, dt, dtype):
    """The controller clock of the rollout: (control, ctl0) (SPEC §11).

    ``control(i, y, ctl) -> (ctl, kw)`` runs before integration step i and gives the keyword
    arguments of `ClosedLoop.evaluate` for that step. Continuous control (no actuation or no
    sample period): the law is evaluated at every RK stage, on the state plus the noise of step
    i if any. Digital control: at steps i ≡ 0 mod T_s/dt the law is evaluated once on the
    measurement of d samples earlier (a FIFO of d measurements in ``ctl``) and its output
    (u, ż, s) is held; the carry ``ctl`` is (held, FIFO), () when there is no clock.
    """
    act = system.actuation
    if act is None or not (act.sampled or act.noisy):
        return lambda i, y, ctl: (ctl, {}), ()
    if not act.sampled:
        return lambda i, y, ctl: (ctl, {"noise": act.noise(i, dtype)}), ()
    m = act.samples_per_period(dt)
    d = act.delay_samples

    def measure(i, y):
        q, dq, _ = y
        t = jnp.asarray(i * dt, dtype)
        if act.noisy:
            nq, ndq = act.noise(i // m, dtype)
            q, dq = q + nq, dq + ndq
        return t, q, dq

    def control(i, y, ctl):
        held, fifo = ctl
        meas = measure(i, y)
        if d:
            seen = jax.tree_util.tree_map(lambda b: b[0], fifo)
            pushed = jax.tree_util.tree_map(lambda b, x: jnp.concatenate([b[1:], x[None]]), fifo, meas)
        else:
            seen, pushed = meas, fifo
        t, q, dq = seen
        new = system.control(t, q, dq, y[2])
        now = i % m == 0
        held, fifo = _tree_where(now, new, held), _tree_where(now, pushed, fifo)
        return (held, fifo), {"held": held}

    meas0 = measure(0, y0)
    held0 = jax.eval_shape(lambda: system.control(*meas0, y0[2]))
    held0 = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), held0)
    fifo0 = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (d,) + x.shape), meas0) if d else ()
    return control, (held0, fifo0)


def cast(tree, dtype):
    """Casts every floating-point array of a pytree (system, state) to ``dtype``."""

    def f(x):
        if eqx.is_array(x) and jnp.issubdtype(x.dtype, jnp.floating):
            return x.astype(dtype)
        return x

    return jax.tree_util.tree_map(f, tree)


def mask_failed(metrics, status):
    """NumPy metrics with NaN wherever ``status`` is not "ok" (a failed run has no metrics)."""
    bad = np.asarray(status) != OK

    def f(x):
        x = np.asarray(x)
        x = x.astype(np.result_type(x.dtype, np.float32))
        x[bad] = np.nan
        return x

    return jax.tree_util.tree_map(f, metrics)


class Solution(NamedTuple):
    """A single simulated run, as NumPy: metrics (NaN if the run failed), status string, dense trajectory."""

    metrics: _metrics.Metrics
    status: str
    trajectory: Trajectory


def _check_state(name, x, n, batched=False):
    """``x`` as a floating-point array of shape (n,) (or (B, n) when ``batched``), finite, named in errors.

    Integers are cast to the default float type; bool, complex and non-numeric values are refused."""
    try:
        x = jnp.asarray(x)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of real numbers, got {type(x).__name__}") from None
    if x.dtype == bool or not (jnp.issubdtype(x.dtype, jnp.floating) or jnp.issubdtype(x.dtype, jnp.integer)):
        raise ValueError(f"{name} must hold real numbers, got dtype {x.dtype}")
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    want = f"(B, {n})" if batched else f"({n},)"
    if x.ndim != (2 if batched else 1) or x.shape[-1] != n:
        raise ValueError(f"{name} must have shape {want} (one entry per joint), got shape {tuple(x.shape)}")
    check(name, x, lambda v: np.isfinite(v), "finite values")
    return x


def prepare(system: ClosedLoop, q0, dq0, dtype=None, *, batched=False):
    """(system, q0, dq0) checked and in one floating dtype: ``dtype``, else that of q0 and dq0 together.

    The whole system is held to its construction checks (`check_admissible`, host-side, skipped for
    traced values), q0 and dq0 to `_check_state`."""
    check_admissible(system)
    q0, dq0 = _check_state("q0", q0, system.n, batched), _check_state("dq0", dq0, system.n, batched)
    if batched and q0.shape != dq0.shape:
        raise ValueError(f"q0 and dq0 must have the same shape (B, {system.n}), got {q0.shape} and {dq0.shape}")
    dtype = jnp.result_type(q0, dq0) if dtype is None else dtype
    return cast((system, q0, dq0), dtype)


@eqx.filter_jit
def _rollout_dense(system, q0, dq0, opts):
    return rollout(system, q0, dq0, opts, dense=True)


def simulate(system: ClosedLoop, q0, dq0, opts: SimOptions = SimOptions(), *, dtype=None) -> Solution:
    """One trajectory with dense outputs on the grid (jit-compiled once per shape/options).

    ``dtype`` (e.g. ``jnp.float32``) casts the system and initial state; by
    default the floating dtype of ``q0`` and ``dq0`` is used (integers: the default
    float, float64 when x64 is enabled). A run whose dense outputs would not fit in
    memory is refused before it starts, with the estimate.
    """
    system, q0, dq0 = prepare(system, q0, dq0, dtype)
    check_sampling(system.actuation, opts.dt, adaptive=opts.adaptive)
    _check_dense_memory(system, q0, dq0, opts)
    metrics, status, traj = _rollout_dense(system, q0, dq0, opts)
    traj = jax.tree_util.tree_map(np.asarray, traj)
    return Solution(mask_failed(metrics, status), STATUS[int(status)], traj)


def _available_memory() -> int:
    """Bytes of memory available now (MemAvailable on Linux, else the physical size)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 2**63


def _check_dense_memory(system, q0, dq0, opts):
    """Refuses a dense run whose outputs (state and `Outputs` at every grid point, about three copies
    while the scan stacks and the trajectory is assembled) exceed the memory available now."""
    y = system.initial_state(q0, dq0)
    out = jax.eval_shape(lambda y: system.evaluate(jnp.zeros((), q0.dtype), y)[1], y)
    per_point = sum(int(np.prod(x.shape)) * x.dtype.itemsize for x in jax.tree_util.tree_leaves((y, out)))
    need = 3 * per_point * (opts.n_outputs + 1)
    have = _available_memory()
    if need > have:
        raise ValueError(f"the dense trajectory of {opts.n_outputs + 1} points needs about {need / 2**30:.3g} GiB, "
                         f"more than the {have / 2**30:.3g} GiB available: shorten t_final, raise dt or save_every, "
                         f"or use simulate_batch (metrics only)")
