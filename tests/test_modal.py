"""Diagonal linear states in an RK step (afxntsm_jax._modal): the closed-form stages equal the RK chain."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import afxntsm_jax as afx
from afxntsm_jax import _modal
from afxntsm_jax._simulate import _SOLVERS

from conftest import assert_allclose

TABLEAUS = [name for name, cls in _SOLVERS.items() if hasattr(cls(), "tableau")]


@pytest.mark.parametrize("solver", TABLEAUS)
def test_stages_equal_the_rk_chain(solver):
    """For every tableau: x_s = x + h Σ a_sr (w_r − ω x_r) formed stage by stage (NumPy) against
    `_modal.stage` from x and the stage inputs: each stage's readout L x_s and the step's result to
    1e-13 (relative and absolute, values of order 1; Tsit5's large coefficients reach 1.6e-13
    relative on one entry); h ω from 0 (the integrator mode) to 2 (the filter's stiffest at dt = 2e-3)."""
    tab = _SOLVERS[solver]().tableau
    rng = np.random.default_rng(0)
    h, omega = 2e-3, np.concatenate([[0.0], np.geomspace(1e-4, 1e3, 9)])
    x, L = rng.normal(size=(2, omega.size)), rng.normal(size=(2, omega.size))
    ws = rng.normal(size=(len(tab.b_sol), 2))  # the stage inputs (the law's; any values)
    xs = [x]
    for a in tab.a_lower:
        xs.append(x + h * sum(a_r * (ws[r][:, None] - omega * xs[r]) for r, a_r in enumerate(a)))
    x1 = x + h * sum(b_r * (ws[r][:, None] - omega * xs[r]) for r, b_r in enumerate(tab.b_sol))
    rates = [_modal.ModalRate(jnp.asarray(w), jnp.asarray(L), tuple(map(float, omega))) for w in ws]
    for s in range(1, len(tab.b_sol)):
        got = _modal.stage(jnp.asarray(x), rates[:s], tab.a_lower, tab.b_sol, h)
        assert isinstance(got, _modal.ModalStage)
        assert_allclose(got.value, xs[s] @ L.T, rtol=1e-13, atol=1e-13, err_msg=f"stage {s + 1}")
    assert_allclose(_modal.stage(jnp.asarray(x), rates, tab.a_lower, tab.b_sol, h), x1, rtol=1e-13, atol=1e-13)


def test_rate_materialises_to_the_filter_derivative():
    """Outside an unrolled RK step a `ModalRate` becomes the array ẋ = w − ω x (ClosedLoop.evaluate):
    the prepared AFONTSM law's ż equals the unprepared law's, bitwise."""
    c = afx.make_controller("afontsm")
    system = afx.paper_system(2, controller=c)
    q, dq = jnp.array([0.9, 1.6]), jnp.array([0.4, -0.2])
    z = afx.AFONTSMState(jnp.array([0.1, 0.2, 0.05]), jnp.asarray(np.random.default_rng(1).normal(size=(2, 23))))
    t = jnp.asarray(0.3)
    plain = system.evaluate(t, (q, dq, z))[0]
    prepared = eqx.tree_at(lambda s: s.controller, system, c.prepared())
    lazy = prepared.evaluate(t, (q, dq, z), modal=True)[0]
    assert isinstance(lazy[2].x, _modal.ModalRate)
    np.testing.assert_array_equal(_modal.materialise(lazy, (q, dq, z))[2].x, plain[2].x)
    np.testing.assert_array_equal(prepared.evaluate(t, (q, dq, z))[0][2].x, plain[2].x)
