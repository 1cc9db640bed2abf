"""AFONTSM (SPEC §3): construction, the α = 1 limit, the in-loop fractional surface, gradients."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import afxntsm_jax as afx
from afxntsm_jax.commands import simulate as simulate_cmd
from afxntsm_jax.cli import build_parser

Q0, DQ0 = jnp.asarray(afx.PAPER_Q0), jnp.asarray(afx.PAPER_DQ0)


def test_registered_with_fair_defaults():
    c = afx.make_controller("afontsm")
    g = afx.gains(c)
    assert isinstance(c, afx.AFONTSM)
    assert (g["k1"], g["beta"], g["alpha"], g["k_s"]) == (6.0, 0.8, 0.9, 50.0)
    assert (g["lambda1"], g["lambda2"], g["lambda3"], g["phi"]) == (20.0, 20.0, 20.0, 0.0)
    c2 = afx.make_controller("afontsm", k1=8.0, alpha=0.5, n_modes=10)
    assert float(c2.k1) == 8.0 and float(c2.alpha) == 0.5 and c2.n_modes == 10


@pytest.mark.parametrize("gain, value", [
    ("k1", 0.0), ("beta", 1.0), ("beta", 0.0), ("alpha", 0.0), ("alpha", 1.5), ("k_s", -1.0),
    ("lambda2", 0.0), ("phi", -0.1),
])
def test_rejects_inadmissible_gains(gain, value):
    with pytest.raises(ValueError, match=gain):
        afx.make_controller("afontsm", **{gain: value})


def test_cli_set_builds_afontsm():
    args = build_parser().parse_args(["simulate", "--controller", "afontsm", "--set", "k1=7.5",
                                      "--set", "alpha=0.6"])
    system = simulate_cmd.problem(args).system()
    assert isinstance(system.controller, afx.AFONTSM)
    assert float(system.controller.k1) == 7.5 and float(system.controller.alpha) == 0.6


def test_alpha_one_is_the_terminal_sliding_mode():
    """α = 1: s = ė + k1 sig^β(e) and u = −M0(Ω + k1 β|e|^{β−1} ė + k_s s + K̂ sign s), by hand."""
    c = afx.make_controller("afontsm", alpha=1.0)
    system = afx.paper_system(2, controller=c)
    t = jnp.asarray(0.3)
    q, dq = jnp.array([0.9, 1.6]), jnp.array([0.4, -0.2])
    z = afx.AFONTSMState(jnp.array([0.1, 0.2, 0.05]), jnp.full((2, c.n_modes + 1), 0.37))
    ref = system.reference(t)
    u, dz, s, _ = eqx.filter_jit(c)(t, q, dq, z, ref, system.nominal)
    qd, dqd, ddqd = ref
    e, de = q - qd, dq - dqd
    s_hand = de + 6.0 * np.abs(e) ** 0.8 * np.sign(e)
    K = 0.1 + 0.2 * np.linalg.norm(q) + 0.05 * np.sum(dq**2)
    v = 6.0 * 0.8 * np.abs(e) ** (-0.2) * de + 50.0 * s_hand + K * np.sign(s_hand)
    u_hand = afx.computed_torque(system.nominal, q, dq, ddqd - v)
    np.testing.assert_allclose(s, s_hand, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(u, u_hand, rtol=1e-12, atol=1e-10)
    ns = np.linalg.norm(s_hand)
    np.testing.assert_allclose(dz.xi_hat, [ns / 20, np.linalg.norm(q) * ns / 20, np.sum(dq**2) * ns / 20],
                               rtol=1e-13, atol=0)


def _rl_integral(t, w, mu, t_eval):
    """I^μ w(t_eval) for samples w on the uniform grid t: product trapezoid rule (w piecewise
    linear, kernel (t − τ)^{μ−1}/Γ(μ) integrated exactly on each segment)."""
    k = int(round(t_eval / (t[1] - t[0])))
    tk, wk = t[: k + 1], w[: k + 1]
    a, b = t_eval - tk[1:], t_eval - tk[:-1]  # distances to the segment ends
    h = tk[1:] - tk[:-1]
    m0 = (b**mu - a**mu) / mu  # ∫ r^{μ−1} dr over the segment
    m1 = b * m0 - (b ** (mu + 1) - a ** (mu + 1)) / (mu + 1)  # ∫ r^{μ−1}(τ − τ_k) dτ
    slope = (wk[1:] - wk[:-1]) / h
    return np.sum(wk[:-1] * m0 + slope * m1) / math.gamma(mu)


@pytest.fixture(scope="module")
def case2_short():
    """Case-2 AFONTSM run over 1.5 s (dense), float64."""
    system = afx.paper_system(2, controller=afx.make_controller("afontsm"))
    return system, afx.simulate(system, Q0, DQ0, afx.SimOptions(t1=1.5))


def test_in_loop_surface_is_the_fractional_integral(case2_short):
    """Along the closed loop, (s − ė)/k1 = I^{0.1}[sig^{0.8}(e)], checked against an independent
    product-trapezoid quadrature of the Riemann–Liouville integral of the sampled e(t):
    agreement to 5e-4 relative to max |I| at t ∈ {0.1, 0.5, 1.0, 1.5} s."""
    system, sol = case2_short
    tr = sol.trajectory
    assert sol.status == "ok"
    t = np.asarray(tr.t)
    dqd = np.asarray(jax.vmap(lambda s: system.reference(s)[1])(jnp.asarray(t)))
    e, de, s = np.asarray(tr.outputs.e), np.asarray(tr.dq) - dqd, np.asarray(tr.outputs.s)
    w = np.abs(e) ** 0.8 * np.sign(e)
    got = (s - de) / 6.0
    scale = np.max(np.abs(got), axis=0)
    for t_eval in (0.1, 0.5, 1.0, 1.5):
        k = int(round(t_eval / 1e-3))
        ref = [_rl_integral(t, w[:, j], 0.1, t_eval) for j in range(2)]
        np.testing.assert_allclose(got[k], ref, rtol=0, atol=5e-4 * scale.min(), err_msg=f"t = {t_eval}")


def test_rms_gradient_finite():
    """d(RMS e)/d(k1, α, β, k_s) over a 0.1 s rollout: finite (no NaN from |e|^{β−1} or the filter)."""
    base = afx.paper_system(2, controller=afx.make_controller("afontsm"))
    opts = afx.SimOptions(t1=0.1)

    @eqx.filter_jit
    def loss(p):
        c = eqx.tree_at(lambda c: (c.k1, c.alpha, c.beta, c.k_s), base.controller, tuple(p))
        m, _, _ = afx.rollout(eqx.tree_at(lambda s: s.controller, base, c), Q0, DQ0, opts)
        return jnp.sum(m.rms)

    p = [jnp.asarray(v) for v in (6.0, 0.9, 0.8, 50.0)]
    g = jax.grad(loss)(p)
    assert all(np.isfinite(float(x)) for x in g), g
    assert float(jnp.abs(g[0])) > 0  # k1 matters
