"""Vectorisable sin/cos, exp, log (afxntsm_jax._fast._elementary) against libm, in value and derivative."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend import core

from afxntsm_jax._fast._elementary import exp, log, sincos

from conftest import assert_allclose

RNG = np.random.default_rng(0)


def ulp_err(got, want):
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    return np.max(np.abs(got - want) / np.spacing(np.maximum(np.abs(want), np.finfo(np.float64).tiny)))


def test_sincos_float64():
    x = np.concatenate([RNG.uniform(-10, 10, 20000), RNG.uniform(-1e5, 1e5, 20000),
                        np.arange(-200, 201) * np.pi / 2, [0.0, -0.0, 1e-300, 5e-324]])
    s, c = jax.jit(sincos)(x)
    # absolute 1.2e-16 (≤ 1.1 ulp of 1): relative error is unbounded near the zeros of sin/cos for any libm.
    assert np.max(np.abs(np.asarray(s) - np.sin(x))) <= 1.2e-16
    assert np.max(np.abs(np.asarray(c) - np.cos(x))) <= 1.2e-16
    small = np.abs(x) < 0.7  # |sin x| ~ |x|: relative accuracy where the reduction is exact
    assert ulp_err(np.asarray(s)[small], np.sin(x[small])) <= 1


def test_sincos_float32_and_large_arguments():
    x = RNG.uniform(-10, 10, 20000).astype(np.float32)
    s, c = jax.jit(sincos)(x)
    assert s.dtype == jnp.float32
    assert np.max(np.abs(np.asarray(s, np.float64) - np.sin(x.astype(np.float64)))) <= 2 * np.finfo(np.float32).eps
    assert np.max(np.abs(np.asarray(c, np.float64) - np.cos(x.astype(np.float64)))) <= 2 * np.finfo(np.float32).eps
    # beyond the exact-reduction range: backward-stable, error a few ulp of x
    big = RNG.uniform(1e6, 1e12, 2000)
    s, _ = jax.jit(sincos)(big)
    assert np.all(np.abs(np.asarray(s) - np.sin(big)) <= 8 * np.spacing(big))


@pytest.mark.parametrize("dtype, tol_ulp", [(np.float64, 1), (np.float32, 1)])
def test_log(dtype, tol_ulp):
    fi = np.finfo(dtype)  # positive normal numbers (subnormals are documented as not exact)
    x = np.exp(RNG.uniform(0.99 * np.log(fi.tiny), 0.99 * np.log(fi.max), 40000)).astype(dtype)
    x = np.concatenate([x, np.array([1.0, 2.0, 0.5, np.finfo(dtype).max, np.finfo(dtype).tiny], dtype)])
    got = np.asarray(jax.jit(log)(x))
    assert got.dtype == dtype
    want = np.log(x.astype(np.float64)).astype(dtype)
    keep = want != 0
    assert np.max(np.abs(got - want)[keep] / np.spacing(np.abs(want[keep]))) <= tol_ulp
    assert got[x == 1.0][0] == 0.0
    specials = jax.jit(log)(jnp.asarray([np.inf, 0.0, -1.0, np.nan], dtype))
    np.testing.assert_array_equal(np.asarray(specials), [np.inf, -np.inf, np.nan, np.nan])


def test_exp():
    x = np.concatenate([RNG.uniform(-708, 709, 40000), RNG.uniform(-1, 1, 10000), [0.0, 1.0, -1.0]])
    got = np.asarray(jax.jit(exp)(x))
    assert ulp_err(got, np.exp(x)) <= 1
    specials = jax.jit(exp)(jnp.asarray([np.inf, -np.inf, np.nan, 800.0, -800.0]))
    np.testing.assert_array_equal(np.asarray(specials), [np.inf, 0.0, np.nan, np.inf, 0.0])
    assert exp(jnp.float32(1.0)).dtype == jnp.float32  # float32 keeps XLA's own (vectorised) exp


def test_derivatives():
    """All three have exact rules on their own values, bitwise: d sin = cos, d cos = −sin,
    d exp x = exp x, d log x = 1/x (differentiating the kernels instead would be a few ulp off)."""
    x = jnp.asarray(np.concatenate([RNG.uniform(-10, 10, 500), np.exp(RNG.uniform(-50, 50, 500))]))
    xs = x[:500]
    s, c = sincos(xs)
    ds = jax.vmap(jax.grad(lambda v: sincos(v)[0]))(xs)
    dc = jax.vmap(jax.grad(lambda v: sincos(v)[1]))(xs)
    np.testing.assert_array_equal(np.asarray(ds), np.asarray(c))
    np.testing.assert_array_equal(np.asarray(dc), -np.asarray(s))
    d2 = jax.vmap(jax.grad(jax.grad(lambda v: sincos(v)[0])))(xs)  # the rule is itself differentiable
    np.testing.assert_array_equal(np.asarray(d2), -np.asarray(s))
    xp = jnp.abs(x) + 1e-3
    np.testing.assert_array_equal(np.asarray(jax.vmap(jax.grad(log))(xp)), 1 / np.asarray(xp))
    xe = x[:500]
    np.testing.assert_array_equal(np.asarray(jax.vmap(jax.grad(exp))(xe)), np.asarray(exp(xe)))
    assert_allclose(exp(xe), np.exp(np.asarray(xe)), rtol=3e-16, atol=0)  # ≤ 1 ulp, as above


def test_one_equation_per_call():
    """Each is one primitive equation with no inner program, in value and in its gradient's program
    (so a transformation costs one rule per call; a `jax.custom_jvp` carries its kernel's 50–60
    equations, which every transformation re-traces); vmapped over any axis and eagerly as jitted."""
    x = jnp.linspace(0.1, 3.0, 12).reshape(3, 4)
    for name, f in {"exp": exp, "log": log, "sin": lambda v: sincos(v)[0], "cos": lambda v: sincos(v)[1]}.items():
        for g in (f, jax.grad(lambda v: f(v).sum())):
            eqns = jax.make_jaxpr(g)(x).jaxpr.eqns
            assert len(eqns) <= 5 and not any(isinstance(v, core.ClosedJaxpr | core.Jaxpr)
                                              for e in eqns for v in e.params.values()), name
        want = np.asarray(jax.jit(f)(x))
        np.testing.assert_array_equal(np.asarray(jax.vmap(f, in_axes=1, out_axes=1)(x)), want, err_msg=name)
        np.testing.assert_array_equal(np.asarray(f(x)), want, err_msg=name)
