"""scalarize: the same function, re-emitted entry by entry (afxntsm_jax._fast._scalarize)."""

import jax
import jax.numpy as jnp
import numpy as np

from afxntsm_jax._fast._elementary import exp, sincos
from afxntsm_jax._fast._scalarize import scalar_op_count, scalarize, split_entries

from conftest import assert_allclose


def f(A, v, k):
    """Exercises slice/squeeze/reshape/broadcast/concatenate/stack/unstack/transpose/dot_general/reductions/iota/select."""
    M = A @ A.T + jnp.eye(2)
    v0, v1 = jnp.unstack(v)
    w = jnp.stack([v1, -v0]) / jnp.trace(M) + jnp.stack(jnp.unstack(A, axis=1))[:, 0]
    x = jnp.concatenate([w, v[:1] ** 3, jnp.sin(v[1:])])
    y = jnp.where(x > 0, jnp.sqrt(jnp.abs(x)), jax.nn.relu(-x))  # custom_jvp (relu) inlined
    z = jnp.einsum("ij,jk->ik", M, A).reshape(-1)[::-1]
    big = jnp.max(z) + jnp.sum(jnp.arange(3.0) * x[:3]) + jnp.all(x < 10) * k
    inner = jax.jit(lambda a: jnp.tanh(a) * jnp.exp(-a ** 2))(y)  # nested jit
    return {"x": x, "y": inner, "big": big, "T": jnp.transpose(jnp.broadcast_to(z, (2, 4)))}


def test_values_and_gradients_equal():
    rng = np.random.default_rng(1)
    A, v = jnp.asarray(rng.normal(size=(2, 2))), jnp.asarray(rng.normal(size=2))
    k = jnp.asarray(0.7)
    got, want = scalarize(f)(A, v, k), f(A, v, k)
    for key in want:
        assert got[key].shape == want[key].shape and got[key].dtype == want[key].dtype
        assert_allclose(got[key], want[key], rtol=1e-14, atol=1e-15, err_msg=key)

    loss = lambda g: lambda A, v: jnp.sum(g(A, v, k)["y"]) + g(A, v, k)["big"]  # noqa: E731
    for gs, gf in zip(jax.grad(loss(scalarize(f)), argnums=(0, 1))(A, v), jax.grad(loss(f), argnums=(0, 1))(A, v)):
        assert_allclose(gs, gf, rtol=1e-13, atol=1e-15)


def test_vmap_gives_minor_axis_free_program():
    """Under vmap, no op of the scalarised function acts on a joint axis: only (B,) element-wise ops."""
    g = jax.vmap(scalarize(lambda A, v: A @ v + jnp.sum(v)), in_axes=(None, 0))
    A = jnp.asarray([[1.0, 2.0], [3.0, 4.0]])
    V = jnp.asarray(np.random.default_rng(2).normal(size=(5, 2)))
    assert_allclose(g(A, V), V @ A.T + V.sum(1, keepdims=True), rtol=1e-15, atol=1e-15)
    prims = {e.primitive.name for e in jax.make_jaxpr(g)(A, V).jaxpr.eqns}
    assert not prims & {"dot_general", "reduce_sum", "concatenate"}, prims


def test_scan_is_kept_as_a_loop_with_a_scalarised_body():
    """A lax.scan (carry, consts, xs and ys) stays one loop whose body is scalarised: values,
    gradients and vmap equal the array program (1e-14); under vmap no op inside the loop body acts
    on a joint axis."""
    def g(A, v, cs):
        def body(carry, c):
            x, acc = carry
            x = jnp.tanh(A @ x) * c[0] + c[1:]
            return (x, acc + jnp.sum(x * x)), x[0]
        (x, acc), ys = jax.lax.scan(body, (v, jnp.zeros(())), cs)
        return x, acc, ys

    rng = np.random.default_rng(4)
    A, v, cs = (jnp.asarray(rng.normal(size=s)) for s in ((2, 2), (2,), (5, 3)))
    for got, want in zip(scalarize(g)(A, v, cs), g(A, v, cs)):
        assert got.shape == want.shape
        assert_allclose(got, want, rtol=1e-14, atol=1e-15)
    loss = lambda h: lambda A, v: jnp.sum(h(A, v, cs)[0]) + h(A, v, cs)[1] + jnp.sum(h(A, v, cs)[2])  # noqa: E731
    for a, b in zip(jax.grad(loss(scalarize(g)), argnums=(0, 1))(A, v), jax.grad(loss(g), argnums=(0, 1))(A, v)):
        assert_allclose(a, b, rtol=1e-13, atol=1e-15)
    V = jnp.asarray(rng.normal(size=(4, 2)))
    vg = jax.vmap(scalarize(g), in_axes=(None, 0, None))
    for got, want in zip(vg(A, V, cs), jax.vmap(g, in_axes=(None, 0, None))(A, V, cs)):
        assert_allclose(got, want, rtol=1e-14, atol=1e-15)
    scan = next(e for e in jax.make_jaxpr(vg)(A, V, cs).jaxpr.eqns if e.primitive.name == "scan")
    prims = {e.primitive.name for e in scan.params["jaxpr"].jaxpr.eqns}
    assert not prims & {"dot_general", "reduce_sum", "concatenate"}, prims


def test_fallback_primitive_without_rule():
    """cumsum has no entry rule: it runs on the re-assembled array, with the same result."""
    h = lambda x: jnp.cumsum(x * 2.0)[1:] + 1  # noqa: E731
    x = jnp.asarray([1.0, -2.0, 3.5])
    assert_allclose(scalarize(h)(x), h(x), rtol=0, atol=0)
    assert_allclose(jax.grad(lambda x: scalarize(h)(x).sum())(x), jax.grad(lambda x: h(x).sum())(x), rtol=0, atol=0)


def test_custom_jvp_rules_are_kept():
    """A custom JVP inside the function keeps its rule (scalarised), not the derivative of its
    primal: the rules of sincos, exp and log give their own values bitwise (the polynomial
    kernels' derivatives would be a few ulp off), and the sin, cos, exp, log primitives are
    substituted by those functions; also under vmap (the batched program)."""
    x = jnp.asarray(np.random.default_rng(3).uniform(0.1, 3.0, 7))
    s, c = sincos(x)
    cases = {
        "sincos": (lambda v: sincos(v)[0], c), "sin": (jnp.sin, c), "cos": (jnp.cos, -s),
        "exp": (jnp.exp, exp(x)), "log": (jnp.log, 1 / x),
    }
    for name, (fn, want) in cases.items():
        g = jax.grad(scalarize(lambda v: jnp.sum(fn(v))))(x)
        np.testing.assert_array_equal(np.asarray(g), np.asarray(want), err_msg=name)
        gb = jax.vmap(jax.grad(scalarize(lambda v: fn(v))))(x)
        np.testing.assert_array_equal(np.asarray(gb), np.asarray(want), err_msg=name)


def test_split_entries_round_trip():
    tree = ({"a": jnp.arange(6.0).reshape(2, 3)}, jnp.asarray(2.5), jnp.zeros(0), jnp.asarray([1, 2]))
    flat, rebuild = split_entries(tree)
    assert len(flat) == 6 + 1 + 0 + 2 and all(e.shape == () for e in flat)
    for a, b in zip(jax.tree_util.tree_leaves(rebuild(flat)), jax.tree_util.tree_leaves(tree)):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_common_subexpressions_once():
    """An element-wise operation on the same entries is emitted once, also across inlined calls and
    through the sin/cos → sincos substitution (the trigonometry that M, C and G each compute), and
    not shared into a traced body (a scan's, whose values cannot leave it); the values unchanged."""
    def g(q):
        a = jnp.sin(q) * jnp.cos(q) + jax.jit(lambda r: jnp.sin(r) + (r * 2.0))(q) + q * 2.0
        carry, _ = jax.lax.scan(lambda c, _: (c + jnp.sin(q) + (q * 2.0), None), a, None, length=2)
        return carry

    q = jnp.asarray([0.3, -1.2])
    jaxpr = jax.make_jaxpr(scalarize(g))(q).jaxpr
    count = lambda j, name: sum(e.primitive.name == name for e in j.eqns)  # noqa: E731
    (scan,) = [e for e in jaxpr.eqns if e.primitive.name == "scan"]
    body = scan.params["jaxpr"].jaxpr
    assert count(jaxpr, "afx_sincos") == 2 and count(jaxpr, "mul") == 2 + 2  # per entry: sin·cos and q·2
    assert count(body, "afx_sincos") == 2 and count(body, "mul") == 2
    assert_allclose(scalarize(g)(q), g(q), rtol=1e-15, atol=0)


def test_long_contractions_stay_array_products():
    """A dot_general summing more than ARRAY_CONTRACTION terms stays one array product in the
    scalarised program (its operand read as one block); a short one becomes explicit sums. Values
    and gradients equal the array program's (1e-14)."""
    from afxntsm_jax._fast._scalarize import ARRAY_CONTRACTION

    n = ARRAY_CONTRACTION + 1
    g = lambda X, c, A, v: (jnp.sin(X) @ c, A @ v)  # noqa: E731  (n terms; 2 terms)
    rng = np.random.default_rng(4)
    args = [jnp.asarray(rng.normal(size=s)) for s in ((2, n), (n,), (2, 2), (2,))]
    dots = [e.params["dimension_numbers"] for e in jax.make_jaxpr(scalarize(g))(*args).jaxpr.eqns
            if e.primitive.name == "dot_general"]
    assert len(dots) == 1 and dots[0][0][0] == (1,)
    for a, b in zip(scalarize(g)(*args), g(*args)):
        assert_allclose(a, b, rtol=1e-14, atol=1e-15)
    loss = lambda h: lambda *a: jnp.sum(h(*a)[0] ** 2) + jnp.sum(h(*a)[1])  # noqa: E731
    for a, b in zip(jax.grad(loss(scalarize(g)), argnums=(0, 1))(*args), jax.grad(loss(g), argnums=(0, 1))(*args)):
        assert_allclose(a, b, rtol=1e-14, atol=1e-15)


def test_op_count_looks_inside_custom_jvp():
    """A custom JVP's primal counts as what it emits (before: as its outputs only, so a rigid-body
    step wrapped in custom-JVP functions counted 4 495 operations instead of 926 499 and was
    scalarised, its compile then running for over 5 minutes): the same count with or without the
    rule, and ``scalarize`` falls back to ``otherwise`` above ``max_ops`` either way."""
    def body(A):
        return jnp.tanh(A @ A @ A).sum(axis=0)

    wrapped = jax.custom_jvp(body)
    wrapped.defjvp(lambda p, t: jax.jvp(body, p, t))
    A = jnp.ones((12, 12))
    plain_n, rule_n = (scalar_op_count(jax.make_jaxpr(g)(A).jaxpr) for g in (body, wrapped))
    assert rule_n == plain_n > 2 * 12 ** 3
    fell_back = []
    otherwise = lambda A: fell_back.append(1) or body(A)  # noqa: E731
    np.testing.assert_array_equal(scalarize(wrapped, max_ops=1000, otherwise=otherwise)(A), body(A))
    assert fell_back == [1]
