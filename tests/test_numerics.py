"""Gradient-safe numerics: finite value and gradient at 0 (SPEC §3)."""

import jax
import numpy as np
import jax.numpy as jnp
import pytest
from conftest import assert_allclose

from afxntsm_jax import numerics as nm

X = jnp.array([-2.0, -1e-300, 0.0, 1e-300, 0.5, 3.0])


@pytest.mark.parametrize("p", [0.3, 0.8, 1.0, 1.5, -0.2])
def test_abs_pow_matches_and_is_zero_at_zero(p):
    v = nm.abs_pow(X, p)
    normal = jnp.abs(X) > 1e-60
    # exp(p log|x|) carries a relative error ~ |p log x| · eps.
    assert_allclose(v[normal], jnp.abs(X[normal]) ** p, rtol=1e-13, atol=0)
    assert float(v[2]) == 0.0
    # below the floor x_min = tiny^{1/4} ≈ 1e-77, |x|^p is |x_min|^p: tiny for p > 0, finite for p < 0
    assert bool(jnp.all(jnp.isfinite(v)))
    if p > 0:
        x_min = float(jnp.finfo(jnp.float64).tiny) ** 0.25
        assert float(jnp.max(v[~normal])) <= x_min**p * (1 + 1e-12)


@pytest.mark.parametrize(
    "fn",
    [
        lambda x: nm.abs_pow(x, 0.65), lambda x: nm.abs_pow(x, -0.2), lambda x: nm.sig(x, 0.8),
        lambda x: nm.sig(x, 1.5), lambda x: nm.sign(x),
        lambda x: nm.safe_sqrt(jnp.abs(x)),
    ],
)
def test_gradients_finite_everywhere_including_zero(fn):
    g = jax.vmap(jax.grad(fn))(X)
    assert bool(jnp.all(jnp.isfinite(g))), g
    assert float(g[2]) == 0.0


def test_power_gradient_wrt_exponent_finite_at_zero():
    g = jax.grad(lambda p: jnp.sum(nm.sig(X, p)))(0.7)
    assert bool(jnp.isfinite(g))


def test_safe_norm_value_and_gradient():
    assert_allclose(nm.safe_norm(jnp.array([3.0, 4.0])), 5.0, rtol=1e-15, atol=0)
    g = jax.grad(nm.safe_norm)(jnp.zeros(3))
    assert bool(jnp.all(g == 0))


def test_smoothed_sign_is_boundary_layer():
    assert_allclose(nm.sign(jnp.array(0.1), 0.1), 0.5, rtol=1e-15, atol=0)
    g = jax.vmap(jax.grad(lambda x: nm.sign(x, 0.1)))(X)
    assert_allclose(g[2], 10.0, rtol=1e-15, atol=0)  # slope 1/φ at 0
    assert bool(jnp.all(jnp.isfinite(g)))
    assert_allclose(nm.sign(jnp.array([-3.0, 0.0, 2.0])), jnp.array([-1.0, 0.0, 1.0]), rtol=0, atol=0)


def test_solve_small_matches_linalg():
    A = jnp.array([[[4.0, 1.0], [1.0, 3.0]], [[2.0, -0.5], [-0.5, 1.0]]])
    b = jnp.array([[1.0, 2.0], [0.3, -0.7]])
    assert_allclose(nm.solve_small(A, b), jnp.linalg.solve(A, b[..., None])[..., 0], rtol=1e-13, atol=0)
    A3 = jnp.eye(3) * 2 + 0.1
    assert_allclose(nm.solve_small(A3, jnp.ones(3)), jnp.linalg.solve(A3, jnp.ones(3)), rtol=1e-13, atol=0)


@pytest.mark.parametrize("n", [2, 6, nm.UNROLL_MAX_N + 1])  # closed form, LDLᵀ, Cholesky
def test_solve_small_reads_the_lower_triangle_only(n):
    """The arms pass M(q) on and below its diagonal only (`M_lower`): entries above it are ignored."""
    rng = np.random.default_rng(n)
    X = rng.normal(size=(n, n))
    A = X @ X.T + n * np.eye(n)
    b = rng.normal(size=n)
    garbage = np.tril(A) + np.triu(rng.normal(size=(n, n)) * 1e3, 1)
    assert_allclose(nm.solve_small(jnp.asarray(garbage), jnp.asarray(b)), np.linalg.solve(A, b), rtol=1e-12, atol=0)
