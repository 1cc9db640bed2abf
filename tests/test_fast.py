"""The fast path (afxntsm_jax._fast) against its reference, jax.vmap: values and gradients.

Tolerances: a batch-minor program computes the same operations in the same order as the
vmapped one, except the transcendental substitutions (sin, cos, exp, log within 1 ulp of
libm, tests/test_elementary.py) and XLA's own fusion choices: 1e-13 relative on small
functions, 1e-10 on closed-loop metrics (the chattering 1e-6: a rounding difference can flip
sign(s) for one step), 1e-8 on closed-loop gradients.
"""

import dataclasses
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import afxntsm_jax as afx
from afxntsm_jax._batch import _unique_leaves
from afxntsm_jax._fast import batch_minor_vmap

from conftest import assert_allclose

ROBOTS = os.path.join(os.path.dirname(__file__), "..", "examples", "robots")


def f(A, v, c):
    """Exercises every rule: element-wise (with scalar and size-1 broadcasting), reductions,
    cumsum, rev, slice, reshape, transpose, broadcast, concatenate, pad, dot_general (matrix,
    vector, batch dims), dynamic slices, select, scan (a loop carry that becomes batched), a
    while loop, a checkpoint, a custom JVP (sincos), and a primitive without a rule (cholesky)."""
    M = A @ A.T + 3 * jnp.eye(3)
    L = jnp.linalg.cholesky(M)  # → the vmap fallback
    w = jnp.einsum("ij,j->i", M, v) + jnp.sum(A * v[:, None], axis=0) + jnp.cumsum(v[::-1])
    w = jnp.concatenate([w[:2], jnp.pad(w[2:], (1, 0))]).reshape(2, 2).T.reshape(-1)
    w = jnp.where(w > 0, jnp.sin(w), jnp.exp(-w * w)) * c + jnp.log1p(jnp.abs(w))
    e = jnp.einsum("bij,bj->bi", jnp.stack([M, M.T]), jnp.stack([v, -v]))
    s, _ = jax.lax.scan(lambda acc, x: (acc * 0.5 + x * c, None), 0.0, w)  # carry: unbatched, then batched
    t = jax.lax.fori_loop(0, 3, lambda i, x: x + jnp.cos(x) * 0.1, v)
    r = jax.checkpoint(lambda x: jnp.tanh(x) ** 2)(t)
    d = jax.lax.dynamic_slice(w, (1,), (2,)).sum() + jnp.max(L) + jnp.min(e)
    return {"w": w, "e": e, "s": s, "r": r, "d": d}


@pytest.fixture(scope="module")
def inputs():
    rng = np.random.default_rng(0)
    return (jnp.asarray(rng.normal(size=(5, 3, 3))), jnp.asarray(rng.normal(size=(5, 3))),
            jnp.asarray(rng.uniform(0.5, 1.5, size=5)))


@pytest.mark.parametrize("in_axes", [(0, 0, 0), (None, 0, None), (0, None, 0)])
def test_values_and_gradients_equal_vmap(inputs, in_axes):
    A, v, c = inputs
    args = [x if ax == 0 else x[0] for x, ax in zip(inputs, in_axes)]
    got, want = jax.jit(batch_minor_vmap(f, in_axes))(*args), jax.vmap(f, in_axes)(*args)
    for key in want:
        assert got[key].shape == want[key].shape and got[key].dtype == want[key].dtype, key
        assert_allclose(got[key], want[key], rtol=1e-13, atol=1e-14, err_msg=key)

    def loss(vm):
        return lambda *a: sum(jnp.sum(x ** 2) for x in jax.tree_util.tree_leaves(vm(f, in_axes)(*a)))

    for a, b in zip(jax.grad(loss(batch_minor_vmap), argnums=(0, 1, 2))(*args),
                    jax.grad(loss(jax.vmap), argnums=(0, 1, 2))(*args)):
        assert np.all(np.isfinite(a))
        assert_allclose(a, b, rtol=1e-12, atol=1e-13)


def test_batch_is_the_minor_axis():
    """Every batched operation acts on arrays whose last axis is the batch: the vmapped matrix
    product becomes products and sums (no dot_general, no transposes of the batch)."""
    A = jnp.asarray(np.random.default_rng(1).normal(size=(4, 3, 3)))
    jaxpr = jax.make_jaxpr(batch_minor_vmap(lambda a: a @ a))(A).jaxpr
    shapes = [v.aval.shape for e in jaxpr.eqns for v in e.outvars if v.aval.shape]
    assert "dot_general" not in {e.primitive.name for e in jaxpr.eqns}
    assert all(s[-1] == 4 for s in shapes[1:-1]), shapes  # (after the move to the last axis, before the move back)


def _physics(x):
    return jnp.sin(x) * 2.5 + x


@pytest.mark.parametrize("transform", ["batch_minor_vmap", "scalarize"])
def test_equations_keep_their_source(transform):
    """Re-emitted equations keep the source location of the code that wrote them (not the
    transformation's), so XLA dumps, profiles and errors name the physics: checked to fail before."""
    from jax.extend import source_info_util
    from afxntsm_jax._fast._scalarize import scalarize
    t = batch_minor_vmap(_physics) if transform == "batch_minor_vmap" else jax.vmap(scalarize(_physics))
    eqns = [e for e in jax.make_jaxpr(t)(jnp.ones((4, 3))).eqns if e.primitive.name in ("mul", "add")]
    line = _physics.__code__.co_firstlineno + 1
    assert eqns and all(source_info_util.summarize(e.source_info).startswith(f"{__file__}:{line}:") for e in eqns), \
        [source_info_util.summarize(e.source_info) for e in eqns]


@pytest.mark.parametrize("reverse", [False, True])
def test_cumsum_as_unpadded_window_sums(reverse):
    """A float cumulative sum becomes a window sum over a (−0.0)-padded operand, with no padding of
    its own (XLA's in-window padding compiles to masked loads): bitwise equal to `jax.vmap`'s, in
    value and gradient; an integer one keeps the primitive."""
    x = jnp.asarray(np.random.default_rng(2).normal(size=(8, 5, 3)))
    f = lambda x: jax.lax.cumsum(x * x, axis=0, reverse=reverse)  # noqa: E731
    windows = [e for e in jax.make_jaxpr(batch_minor_vmap(f))(x).eqns if e.primitive.name == "reduce_window_sum"]
    assert len(windows) == 1 and all(lo == hi == 0 for lo, hi in windows[0].params["padding"])
    np.testing.assert_array_equal(jax.jit(batch_minor_vmap(f))(x), jax.vmap(f)(x))
    np.testing.assert_array_equal(*(jax.grad(lambda x: jnp.sum(jnp.sin(vm(f)(x))))(x)
                                    for vm in (batch_minor_vmap, jax.vmap)))
    i = jnp.arange(24, dtype=jnp.int32).reshape(8, 3)
    g = lambda i: jax.lax.cumsum(i, axis=0, reverse=reverse)  # noqa: E731
    np.testing.assert_array_equal(jax.jit(batch_minor_vmap(g))(i), jax.vmap(g)(i))


def _shared(x):
    """s, a vector of cone 9 (9 element-wise equations), read by 4 equations; t read once; the
    single entries of y read 4 times each."""
    s = ((x * 2 + 1) * x - 3) * x + jnp.abs(x) * 0.5 - 1
    t = (x * 3 - 1) * x
    y = x[0] * 2 + 1
    return jnp.sin(s) + jnp.cumsum(s) + s * t + jnp.cos(s), y * y + y / 3 + jnp.exp(y) + jnp.sqrt(y * y)


def test_shared_cones_materialised():
    """A batched vector whose element-wise cone c is read by u equations is computed once
    (`afx_materialise`) where c·(u − 1) ≥ MATERIALISE_MIN_REUSE: s (9·3 = 27), not t (read once),
    not y (a single entry); values and gradients as `jax.vmap`'s. Checked to fail without
    the rule (no `afx_materialise`)."""
    from afxntsm_jax._fast import _batch_minor
    x = jnp.asarray(np.random.default_rng(3).normal(size=(6, 4)))
    eqns = jax.make_jaxpr(batch_minor_vmap(_shared))(x).eqns
    made = [e for e in eqns if e.primitive.name == "afx_materialise"]
    assert [e.outvars[0].aval.shape for e in made] == [(4, 6)]  # s alone ((4,) per member, batch last)
    assert _batch_minor.MATERIALISE_MIN_REUSE <= 9 * 3
    for got, want in zip(jax.jit(batch_minor_vmap(_shared))(x), jax.vmap(_shared)(x)):
        assert_allclose(got, want, rtol=1e-13, atol=1e-14)
    loss = lambda vm: lambda x: sum(jnp.sum(jnp.sin(o)) for o in vm(_shared)(x))  # noqa: E731
    assert_allclose(jax.grad(loss(batch_minor_vmap))(x), jax.grad(loss(jax.vmap))(x), rtol=1e-13, atol=1e-14)


def test_blocks_follow_the_joints_and_the_l2_cache(monkeypatch):
    """block_per_device: 1024 / n members as a power of two, capped at one member per
    BLOCK_L2_BYTES_PER_MEMBER (4 KiB in float64, 1 KiB in float32) of the core's L2 where it is
    known, never below BATCH_MINOR_MIN."""
    import afxntsm_jax._fast as fast

    real = fast.l2_cache_bytes()
    assert real is None or real > 0
    for l2, want in ((None, [512, 256, 128, 64]), (2**21, [512, 256, 128, 64]), (2**19, [128, 128, 128, 64]),
                     (2**16, [32, 32, 32, 32])):
        monkeypatch.setattr(fast, "l2_cache_bytes", lambda l2=l2: l2)
        assert [fast.block_per_device(n) for n in (2, 3, 6, 12)] == want, l2
    monkeypatch.setattr(fast, "l2_cache_bytes", lambda: 2**19)
    assert fast.block_per_device(2, itemsize=4) == 512 and fast.block_per_device(6, itemsize=4) == 128


def test_private_hooks_named():
    """The private JAX hooks the fast path relies on, so a JAX upgrade that removes one fails here by name."""
    from jax._src import xla_bridge
    from jax.extend import core

    assert callable(xla_bridge.backends_are_initialized)  # configure_xla_cpu's warning
    assert hasattr(core, "ClosedJaxpr") and hasattr(core, "Literal")  # both interpreters
    eqn = jax.make_jaxpr(lambda x: afx.numerics.safe_norm(x))(jnp.ones(2)).jaxpr.eqns[0]
    assert eqn.primitive.get_bind_params(eqn.params) is not None  # batch_minor's _bind
    square = jax.custom_jvp(lambda x: x * x)
    square.defjvp(lambda p, t: (p[0] * p[0], 2 * p[0] * t[0]))
    cj = jax.make_jaxpr(square)(1.0).jaxpr.eqns[0]
    assert cj.primitive is core.primitives.custom_jvp_call_p
    assert {"call_jaxpr", "jvp_jaxpr_fun", "num_consts"} <= set(cj.params)  # custom_jvp_call rules
    from jax.interpreters import ad, batching, mlir

    # _elementary's primitives: their lowering (a cached call), JVP and batching rules
    assert callable(mlir.core_call_lowering) and hasattr(ad, "primitive_jvps")
    assert hasattr(batching, "primitive_batchers")
    from jax._src.interpreters.ad import JVPTracer, LinearizeTracer  # batch_minor's differentiated constants

    seen = []
    jax.grad(lambda x: seen.append(type(x)) or x)(1.0)
    jax.jvp(lambda x: seen.append(type(x)) or x, (1.0,), (1.0,))
    assert len(seen) == 2 and all(issubclass(t, (JVPTracer, LinearizeTracer)) for t in seen)


def test_custom_jvp_rule_gets_symbolic_zeros():
    """A custom JVP rule inside `batch_minor_vmap` is told which tangents are zero (symbolic zeros), so
    a rule can take a cheaper branch for them: the forward-dynamics rule's closed form in the joint
    states applies only when the arm's parameters carry no tangent. Values and tangents as `jax.vmap`'s."""
    from jax.custom_derivatives import SymbolicZero

    seen = []

    @jax.custom_jvp
    def g(p, x):
        return jnp.sin(p * x)

    def g_jvp(primals, tangents):
        (p, x), (dp, dx) = primals, tangents
        seen.append((isinstance(dp, SymbolicZero), isinstance(dx, SymbolicZero)))
        out = jnp.cos(p * x) * (0.0 if isinstance(dx, SymbolicZero) else p * dx)
        return jnp.sin(p * x), out + (0.0 if isinstance(dp, SymbolicZero) else jnp.cos(p * x) * x * dp)

    g.defjvp(g_jvp, symbolic_zeros=True)
    p, xs = jnp.asarray(1.3), jnp.linspace(-1.0, 1.0, 6)
    for vm in (batch_minor_vmap, jax.vmap):
        seen.clear()
        got = jax.jvp(lambda x: vm(g, (None, 0))(p, x), (xs,), (jnp.ones(6),))
        assert seen and all(s == (True, False) for s in seen), (vm, seen)  # p's tangent a symbolic zero
        assert_allclose(got[1], jnp.cos(p * xs) * p, rtol=1e-13, atol=1e-15)
        seen.clear()
        grad = jax.grad(lambda x: jnp.sum(vm(g, (None, 0))(p, x)))(xs)
        assert seen and all(s == (True, False) for s in seen), (vm, seen)
        assert_allclose(grad, jnp.cos(p * xs) * p, rtol=1e-13, atol=1e-15)


def test_equal_leaves_passed_once():
    """The true arm and the nominal model of a URDF problem share their kinematic arrays, alone and
    in a batch of scenarios; in the batch, a leaf equal for every member is passed once, unbatched,
    and one that differs stays batched."""
    p = afx.load_problem(os.path.join(ROBOTS, "ur5.toml"))
    system = p.system()
    batched, unique, index, _ = _unique_leaves(system, None)
    leaves = jax.tree_util.tree_leaves(eqx.filter(system, eqx.is_array))
    assert batched == [] and len(index) == len(leaves) and len(unique) < len(leaves)
    for x, (_, i) in zip(leaves, index):
        assert np.array_equal(np.asarray(x), np.asarray(unique[i]))
    where = lambda leaf: next(k for k, x in enumerate(leaves) if x is leaf)  # noqa: E731
    assert index[where(system.plant.axis)] == index[where(system.nominal.axis)]
    assert index[where(system.plant.mass)] != index[where(system.nominal.mass)]  # (mass_ratio 1.25)

    sysB, _, _ = _batch(p, 4)
    sysB = eqx.tree_at(lambda s: s.fault.t_f, sysB, jnp.asarray([1.0, 2.0, 3.0, 4.0]))
    batched, shared, index, _ = _unique_leaves(sysB, 0)
    flat = jax.tree_util.tree_flatten_with_path(eqx.filter(sysB, eqx.is_array))[0]
    leaves = [x for _, x in flat]
    assert len(batched) < len(leaves) and shared
    for (path, x), (is_batched, i) in zip(flat, index):
        varies = not np.array_equal(np.asarray(x), np.broadcast_to(np.asarray(x)[:1], np.shape(x)))
        assert is_batched == varies, jax.tree_util.keystr(path)
        want = np.asarray(x) if is_batched else np.asarray(x)[0]
        assert np.array_equal(np.asarray((batched if is_batched else shared)[i]), want)
    assert index[where(sysB.plant.axis)] == index[where(sysB.nominal.axis)]
    assert index[where(sysB.fault.t_f)][0] and not index[where(sysB.controller.theta1)][0]


def _batch(problem, B, controller=None):
    rng = np.random.default_rng(3)
    if controller is not None:
        problem = problem.replace({"controller.name": controller})
    q0 = np.asarray(problem.initial["q0"]) + rng.uniform(-0.05, 0.05, (B, problem.n))
    inputs = afx.sample_inputs(problem.scenarios(), B, 0)
    inputs.update(q0=q0, dq0=np.zeros_like(q0))
    return afx.scenario_systems(inputs, problem.controller["name"], problem.system())


@pytest.mark.parametrize("case", ["ur5", pytest.param("planar3_afontsm", marks=pytest.mark.slow)])
def test_simulate_batch_equals_vmap_of_rollout(case):
    """simulate_batch (batch-minor, equal leaves deduplicated) against jax.vmap(rollout) — metrics
    and the gradient of the mean RMS w.r.t. the gains θ1, γ1 and q0 — on a URDF arm (AFxNTSM) and a
    3-link planar arm (AFONTSM: the fractional filter states)."""
    if case == "ur5":
        p, ctl, names = afx.load_problem(os.path.join(ROBOTS, "ur5.toml")), None, ("theta1", "gamma1")
    else:
        p = afx.Problem.from_dict({"robot": {"model": "planar", "links": 3}})
        ctl, names = "afontsm", ("k1", "k_s")
    system, q0, dq0 = _batch(p, 32, ctl)  # (32 members: batch-minor, `BATCH_MINOR_MIN`)
    opts = dataclasses.replace(p.options(t1=0.05), scalarize=False)
    got = afx.simulate_batch(system, q0, dq0, opts, system_axis=0)
    m, status, _ = jax.jit(jax.vmap(lambda s, a, b: afx.rollout(s, a, b, opts)))(system, q0, dq0)
    assert np.all(got.status == 0) and np.all(np.asarray(status) == 0)
    for name, a, b in zip(afx.Metrics._fields, got.metrics, m):
        assert_allclose(a, b, rtol=1e-6 if name == "chattering" else 1e-10, atol=1e-13, err_msg=name)

    def mean_rms(gains, q0, vm):
        s = eqx.tree_at(lambda s: tuple(getattr(s.controller, k) for k in names), system,
                        tuple(jnp.broadcast_to(g, (32,)) for g in gains))
        m, _, _ = vm(lambda s, a, b: afx.rollout(s, a, b, opts), (0, 0, 0))(s, q0, dq0)
        return jnp.mean(m.rms)

    gains = tuple(jnp.asarray(getattr(system.controller, k)[0]) for k in names)
    ga, gb = (jax.jit(jax.grad(lambda g, q, vm=vm: mean_rms(g, q, vm), argnums=(0, 1)))(gains, jnp.asarray(q0))
              for vm in (batch_minor_vmap, jax.vmap))
    for a, b in zip(jax.tree_util.tree_leaves(ga), jax.tree_util.tree_leaves(gb)):
        assert np.all(np.isfinite(a)) and np.any(a != 0)
        assert_allclose(a, b, rtol=1e-8, atol=1e-14)


def test_compiler_options_change_speed_not_results(monkeypatch):
    """From `NO_YNN_MIN` members per device simulate_batch compiles without YNNPACK fusions
    (`_fast.compiler_options`); the metrics equal those of the default compilation to 1e-12
    (the 2-DOF arm's array program, whose 2-vector products XLA would hand to YNNPACK; 64 members,
    0.05 s); below it, YNNPACK stays on."""
    import afxntsm_jax._batch as batch_module
    from afxntsm_jax._fast import NO_YNN_MIN, compiler_options

    ynn = "xla_cpu_experimental_ynn_fusion_type"
    assert ynn in compiler_options(NO_YNN_MIN) and ynn not in compiler_options(NO_YNN_MIN - 1)
    p = afx.paper_problem("paper2")
    system, q0, dq0 = _batch(p, NO_YNN_MIN)
    opts = dataclasses.replace(p.options(t1=0.05), scalarize=False)
    fast = afx.simulate_batch(system, q0, dq0, opts, system_axis=0)
    monkeypatch.setattr(batch_module, "compiler_options", lambda per_device: {})
    plain = afx.simulate_batch(system, q0, dq0, opts, system_axis=0)
    assert np.all(fast.status == 0)
    for name, a, b in zip(afx.Metrics._fields, fast.metrics, plain.metrics):
        assert_allclose(a, b, rtol=1e-12, atol=1e-14, err_msg=name)


#: A forward batch of the 2-DOF AFONTSM and AFxNTSM loops (64 members, 0.1 s) in a fresh process,
#: configured by `configure_xla_cpu(duplicate_fusions=...)`; prints the metrics as JSON.
_FUSION_SCRIPT = """
import json, sys
import afxntsm_jax as afx
afx.configure_xla_cpu(one_device_per_core=False, duplicate_fusions=sys.argv[1] == "1")
import jax, jax.numpy as jnp, numpy as np, equinox as eqx
from afxntsm_jax._fast import batch_vmap
jax.config.update("jax_enable_x64", True)
out = {}
for name in ("afontsm", "afxntsm"):
    p = afx.paper_problem("paper2").replace({"controller.name": name})
    inputs = afx.sample_inputs(p.scenarios(), 64, 0)
    system, q0, dq0 = afx.scenario_systems(inputs, name, p.system())
    r = afx.simulate_batch(system, q0, dq0, p.options(t1=0.1), system_axis=0)
    out[name] = {k: np.asarray(v).tolist() for k, v in r.metrics._asdict().items()} | {"status": np.asarray(r.status).tolist()}
# the gradient of the AFxNTSM loop's mean RMS w.r.t. θ1, γ1, λ1 (reverse mode through the scalarised step)
names = ("theta1", "gamma1", "lambda1")
def loss(g):
    s = eqx.tree_at(lambda s: tuple(getattr(s.controller, k) for k in names), system, tuple(jnp.broadcast_to(x, (64,)) for x in g))
    m, _, _ = batch_vmap(lambda s, q: afx.rollout(s, q, jnp.zeros_like(q), afx.SimOptions(t1=0.05)))(s, q0)
    return jnp.mean(m.rms)
out["grad"] = [float(x) for x in jax.grad(loss)([jnp.asarray(getattr(system.controller, k)[0]) for k in names])]
# a loop with two stacked outputs: is any fusion updating both stacks (then not in place: copied whole each step)?
loop = lambda x: jax.lax.scan(lambda c, _: (jax.numpy.sin(c) + 1.0, (c, c * 2.0)), x, None, length=100)
hlo = jax.jit(loop).lower(jax.numpy.ones(8)).compile().as_text()
out["stacks_merged"] = "(f64[100,8]{1,0}, f64[100,8]{1,0}) fusion(" in hlo
print(json.dumps(out))
"""


def test_fusion_without_duplication_changes_speed_not_results(monkeypatch):
    """`configure_xla_cpu(duplicate_fusions=False)` (XLA's fusion without copying producers into their
    consumers: the 2-DOF loops 1.1–1.3× faster, their gradients 1.7–2.6×) computes the same metrics as
    the default, to 1e-12 relative, and the same gradient, to 1e-10: both in fresh processes, the
    scalarised AFONTSM and AFxNTSM loops and the AFxNTSM loop's gradient.
    Without duplication, XLA's multi-output fusion pass is off (by its name, which a JAX upgrade may
    change: until session 20 the name was wrong), so a loop's stacked outputs are not updated by one
    fusion (which copies them whole at every step)."""
    import json
    import subprocess
    import sys

    from afxntsm_jax._fast import _xla

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    runs = [subprocess.run([sys.executable, "-c", _FUSION_SCRIPT, dup], env=env, capture_output=True, text=True,
                           check=True) for dup in ("1", "0")]
    dup, nodup = (json.loads(r.stdout.strip().splitlines()[-1]) for r in runs)
    assert nodup.pop("stacks_merged") is False
    dup.pop("stacks_merged")
    assert_allclose(nodup.pop("grad"), dup.pop("grad"), rtol=1e-10, atol=0)
    for name in dup:
        assert dup[name]["status"] == nodup[name]["status"] == [0] * 64
        for key in afx.Metrics._fields:
            assert_allclose(nodup[name][key], dup[name][key], rtol=1e-12, atol=1e-14, err_msg=f"{name} {key}")
    jax.devices()  # (this process's backend started, whichever tests ran before)
    for arg, switch, want in ((False, "1", True), (None, "0", True), (None, "1", False), (True, "0", False)):
        monkeypatch.setenv("XLA_FLAGS", "")
        monkeypatch.setenv("AFXNTSM_DUPLICATE_FUSIONS", switch)  # the CLI's switch, where the argument is None
        with pytest.warns(UserWarning, match="new process"):  # (this process's backend has started)
            _xla.configure_xla_cpu(one_device_per_core=False, duplicate_fusions=arg)
        flags = os.environ["XLA_FLAGS"]
        assert (_xla.NO_DUPLICATION_EXTRA_OPTIONS in flags) == want, (arg, switch, flags)
        (name, value), = _xla.NO_DUPLICATION_FLAGS.items()
        assert (f"--{name}={value}" in flags) == want, (arg, switch, flags)


#: `configure_xla_cpu()` and (argument "run") a forward batch of the 2-DOF loop (64 members, 0.05 s) in
#: a fresh process; prints its metrics, the compilation-cache hits and the cache folder as JSON.
_CACHE_SCRIPT = """
import json, sys
import afxntsm_jax as afx
afx.configure_xla_cpu(one_device_per_core=False)
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)  # (this small program compiles fast)
hits, rms = [], None
jax.monitoring.register_event_listener(lambda e, **_: hits.append(e) if e.endswith("/cache_hits") else None)
if sys.argv[1] == "run":
    p = afx.paper_problem("paper2")
    inputs = afx.sample_inputs(p.scenarios(), 64, 0)
    system, q0, dq0 = afx.scenario_systems(inputs, "afxntsm", p.system())
    rms = np.asarray(afx.simulate_batch(system, q0, dq0, p.options(t1=0.05), system_axis=0).metrics.rms).tolist()
print(json.dumps({"rms": rms, "hits": len(hits),
                  "dir": jax.config.jax_compilation_cache_dir}))
"""


def test_compilation_cache_kept_between_processes(tmp_path, monkeypatch):
    """`configure_xla_cpu` keeps compiled programs in AFXNTSM_CACHE_DIR: a second process finds
    the batch's program there and computes bitwise the same metrics; an empty AFXNTSM_CACHE_DIR
    means no cache, and a folder that cannot be made a warning and no cache. Without the variable
    the folder is $XDG_CACHE_HOME/afxntsm/xla."""
    import json
    import subprocess
    import sys

    from afxntsm_jax._fast import _xla

    def run(cache, what="run"):
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"} | {"AFXNTSM_CACHE_DIR": cache}
        out = subprocess.run([sys.executable, "-c", _CACHE_SCRIPT, what], env=env, capture_output=True, text=True,
                             check=True)
        return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr

    folder = str(tmp_path / "xla")
    (first, _), (second, _) = run(folder), run(folder)
    assert first["dir"] == second["dir"] == folder and os.listdir(folder)
    assert first["hits"] == 0 and second["hits"] >= 1
    assert second["rms"] == first["rms"] and len(first["rms"]) == 64  # bitwise
    assert run("", "configure")[0]["dir"] is None
    (tmp_path / "file").write_text("")
    bad, err = run(str(tmp_path / "file" / "xla"), "configure")  # (under a file: cannot be made)
    assert bad["dir"] is None and "no compilation cache: cannot make" in err
    env = dict(os.environ, AFXNTSM_CACHE_DIR=str(tmp_path / "file" / "xla"))  # the CLI: one line, and it runs
    cli = subprocess.run([sys.executable, "-c", "from afxntsm_jax.cli import run; raise SystemExit(run())", "bounds",
                          "--case", "paper2"], env=env, capture_output=True, text=True)
    assert cli.returncode == 0 and "T1" in cli.stdout
    assert [ln for ln in cli.stderr.splitlines() if "cache" in ln] == [
        f"afxntsm: warning: no compilation cache: cannot make {tmp_path / 'file' / 'xla'} (Not a directory)"]
    monkeypatch.delenv("AFXNTSM_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert _xla.cache_dir() == os.path.join(str(tmp_path), "afxntsm", "xla")


def test_shared_constants_cotangent_summed_once():
    """A differentiated scalar shared by the batch (a gain), and a vector computed from it, are
    broadcast before a loop that uses them: the reverse loop adds their cotangents up per member and
    sums them over the batch once, after the loop, with no reduction over the batch in the loop; the
    gradient equals jax.vmap's (1e-12 relative)."""
    def loss(vm):
        def one(x, c):
            w = c * jnp.arange(1.0, 3.0)
            body = lambda y, _: (y - 0.1 * c * jnp.sin(y) * c - 0.01 * jnp.sum(w * y), None)  # noqa: E731
            y, _ = jax.lax.scan(body, x, None, length=8)
            return y ** 2
        return lambda c, xs: jnp.sum(vm(one, (0, None))(xs, c))

    xs, c = jnp.linspace(0.1, 1.2, 12).reshape(6, 2), jnp.asarray(0.7)  # (a carry of 2 per member)

    def reductions(jaxpr, in_loop=False):  # over the batch (the axis of size 6), inside a loop
        n = 0
        for e in jaxpr.eqns:
            n += in_loop and e.primitive is jax.lax.reduce_sum_p and any(
                e.invars[0].aval.shape[a] == len(xs) for a in e.params["axes"])
            for v in e.params.values():
                inner = getattr(v, "jaxpr", v)
                if hasattr(inner, "eqns"):
                    n += reductions(inner, in_loop or e.primitive is jax.lax.scan_p)
        return n

    grad = jax.grad(loss(batch_minor_vmap))
    assert reductions(jax.make_jaxpr(grad)(c, xs).jaxpr) == 0
    assert reductions(jax.make_jaxpr(jax.grad(loss(jax.vmap)))(c, xs).jaxpr) > 0  # (the pattern avoided)
    assert_allclose(grad(c, xs), jax.grad(loss(jax.vmap))(c, xs), rtol=1e-12, atol=1e-15)


def test_short_loops_unrolled_in_differentiated_loops():
    """A loop of at most UNROLL_DIFFERENTIATED iterations (the array program's RK stages) inside a
    loop under differentiation is unrolled; in a forward pass it stays a loop. The gradient equals
    jax.vmap's (1e-12 relative)."""
    from afxntsm_jax._fast._batch_minor import UNROLL_DIFFERENTIATED

    def loss(vm):
        def one(x, c):
            stage = lambda k, a: (jnp.tanh(x0 + a * k) * c, None)  # noqa: E731
            def step(y, _):
                nonlocal x0
                x0 = y
                k, _ = jax.lax.scan(stage, y, jnp.linspace(0.1, 0.3, UNROLL_DIFFERENTIATED))
                return y + 0.01 * k, None
            x0 = x
            y, _ = jax.lax.scan(step, x, None, length=5)
            return jnp.sum(y ** 2)
        return lambda c, xs: jnp.sum(vm(one, (0, None))(xs, c))

    def inner_unroll(jaxpr):  # the unroll parameters of the loops of UNROLL_DIFFERENTIATED iterations
        out = []
        for e in jaxpr.eqns:
            if e.primitive is jax.lax.scan_p and e.params["length"] == UNROLL_DIFFERENTIATED:
                out.append(e.params["unroll"])
            for v in e.params.values():
                inner = getattr(v, "jaxpr", v)
                if hasattr(inner, "eqns"):
                    out += inner_unroll(inner)
        return out

    xs, c = jnp.linspace(0.1, 1.2, 12).reshape(6, 2), jnp.asarray(0.7)
    grad = jax.grad(loss(batch_minor_vmap))
    assert inner_unroll(jax.make_jaxpr(loss(batch_minor_vmap))(c, xs).jaxpr) == [1]
    unrolls = inner_unroll(jax.make_jaxpr(grad)(c, xs).jaxpr)
    assert unrolls and all(u is True or u >= UNROLL_DIFFERENTIATED for u in unrolls), unrolls
    assert_allclose(grad(c, xs), jax.grad(loss(jax.vmap))(c, xs), rtol=1e-12, atol=1e-15)
