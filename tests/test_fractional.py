"""The fractional operator D^{α−1}, D^{α} against exact results (Riemann–Liouville, from t = 0).

The filter is integrated exactly as in the closed loop: classical RK4 at dt = 1e-3 s.
Exact values: I^{μ} t^n = n! t^{n+μ}/Γ(n+1+μ) (μ = 1 − α for D^{α−1}, μ = −α for
D^{α}), and for sin t the term-by-term series of its Taylor expansion.
"""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import afxntsm_jax as afx

DT, T = 1e-3, 10.0
WINDOW = (0.05, T)  # errors are measured on t ∈ [0.05, 10] s
ALPHAS = (0.3, 0.5, 0.9)
FUNCTIONS = ("t", "t^2", "sin t")


def _riemann_liouville(order, t, fn):
    """I^{order} f(t) for order > −1 (negative = derivative D^{−order}), f(0) = 0."""
    g = lambda k, p: math.factorial(k) / math.gamma(k + 1 + p)  # noqa: E731  I^p t^k = g t^{k+p}
    if fn == "t":
        return g(1, order) * t ** (1 + order)
    if fn == "t^2":
        return g(2, order) * t ** (2 + order)
    return sum((-1) ** k / math.gamma(2 * k + 2 + order) * t ** (2 * k + 1 + order) for k in range(60))


def _inputs(t):
    """w(t), ẇ(t) for the three test functions, shape (3,)."""
    return jnp.stack([t, t**2, jnp.sin(t)]), jnp.stack([jnp.ones_like(t), 2 * t, jnp.cos(t)])


@pytest.fixture(scope="module")
def filtered():
    """{n_modes: (t, x)}: filter states for the three inputs, RK4 at dt = 1e-3 s over [0, 10] s.

    The states do not depend on α (only the output weights do), so one solve per order serves
    every α.
    """
    ts = jnp.arange(round(T / DT) + 1) * DT
    ops = {n: afx.FractionalOperator(0.5, n_modes=n) for n in (5, 8, 22)}

    def field(t, xs, args):
        w = _inputs(t)[0]
        return {n: op.state_derivative(xs[n], w) for n, op in ops.items()}

    x0 = {n: op.init_state((3,)) for n, op in ops.items()}
    sol = diffrax.diffeqsolve(diffrax.ODETerm(field), afx.RK4(), 0.0, T, DT, x0,
                              saveat=diffrax.SaveAt(ts=ts), max_steps=None)
    return {n: (ts, sol.ys[n]) for n in ops}


def _errors(filtered, alpha, n_modes):
    """Max error on the window, relative to the peak of the exact result: (D^{α−1}, D^{α}) × 3 functions."""
    ts, xs = filtered[n_modes]
    op = afx.FractionalOperator(alpha, n_modes=n_modes)
    w, dw = jax.vmap(_inputs)(ts)
    integral = np.asarray(jax.vmap(op.integral)(xs, w))
    derivative = np.asarray(jax.vmap(op.derivative)(xs, w, dw))
    t = np.asarray(ts)
    m = (t >= WINDOW[0]) & (t <= WINDOW[1])
    errs = {}
    for i, fn in enumerate(FUNCTIONS):
        for name, got, order in (("D^(a-1)", integral, 1 - alpha), ("D^a", derivative, -alpha)):
            exact = _riemann_liouville(order, t[m], fn)
            errs[name, fn] = np.max(np.abs(got[m, i] - exact)) / np.max(np.abs(exact))
    return errs


@pytest.mark.parametrize("alpha", ALPHAS)
def test_matches_exact_results(filtered, alpha):
    """Default realisation (band [1e-4, 1e3] rad/s, 22 modes): relative error ≤ 1e-4 on [0.05, 10] s."""
    for key, err in _errors(filtered, alpha, 22).items():
        assert err <= 1e-4, f"alpha = {alpha}, {key}: relative error {err:.2e}"


@pytest.mark.parametrize("alpha", ALPHAS)
def test_error_shrinks_with_order(filtered, alpha):
    """Within the same band, 5 → 8 → 22 modes: the worst error falls by ≥ 5× at each step."""
    worst = [max(_errors(filtered, alpha, n).values()) for n in (5, 8, 22)]
    assert worst[1] <= worst[0] / 5, worst
    assert worst[2] <= worst[1] / 5, worst


def test_alpha_one_is_the_identity():
    """α = 1: D^{0} w = w and D^{1} w = ẇ exactly (C = 0, d = 1), whatever the filter state."""
    op = afx.FractionalOperator(1.0)
    x = jnp.linspace(-1.0, 2.0, 2 * (op.n_modes + 1)).reshape(2, -1)
    w, dw = jnp.array([0.3, -0.7]), jnp.array([1.5, 2.0])
    np.testing.assert_allclose(op.integral(x, w), w, rtol=0, atol=1e-15)
    np.testing.assert_allclose(op.derivative(x, w, dw), dw, rtol=0, atol=1e-15)


def test_weights_positive_and_gradients_finite():
    """All weights > 0 for 0 < α < 1; gradients in α finite at α ∈ {1e-3, 0.5, 1} and w = 0."""
    for a in (0.01, 0.5, 0.99):
        C, d = afx.FractionalOperator(a).weights()
        assert np.all(np.asarray(C) > 0) and float(d) > 0

    def f(alpha, w):
        op = afx.FractionalOperator(alpha)
        x = jnp.ones((2, op.n_modes + 1))
        return jnp.sum(op.integral(x, w) + op.derivative(x, w, w))

    grad_f = jax.jit(jax.grad(f, argnums=(0, 1)))
    for a in (1e-3, 0.5, 1.0):
        g = grad_f(jnp.asarray(a), jnp.zeros(2))
        assert all(np.all(np.isfinite(np.asarray(v))) for v in g), (a, g)


@pytest.mark.parametrize("kwargs, name", [
    (dict(alpha=0.0), "alpha"), (dict(alpha=1.2), "alpha"), (dict(alpha=0.5, n_modes=2.5), "n_modes"),
    (dict(alpha=0.5, n_modes=1), "n_modes"), (dict(alpha=0.5, omega_min=10.0, omega_max=1.0), "omega_max"),
])
def test_rejects_bad_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        afx.FractionalOperator(**kwargs)
