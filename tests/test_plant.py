"""Physics invariants of the 2-DOF arm (SPEC §1): SPD inertia, skew Ṁ − 2C, G = ∇P, energy conservation."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_allclose

import afxntsm_jax as afx

PLANTS = [afx.paper_plant(), afx.paper_plant(nominal=True), afx.paper_plant(paper_literal=True)]


@pytest.fixture(scope="module")
def states():
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    q = jax.random.uniform(k1, (64, 2), minval=-np.pi, maxval=np.pi)
    dq = jax.random.normal(k2, (64, 2)) * 3.0
    return q, dq


@pytest.mark.parametrize("plant", PLANTS[:2])
def test_inertia_symmetric_positive_definite(plant, states):
    q, _ = states
    M = plant.M(q)
    assert_allclose(M, jnp.swapaxes(M, -1, -2), rtol=0, atol=1e-14)
    assert float(jnp.min(jnp.linalg.eigvalsh(M))) > 1.0  # ≥ J2 = 5 kg·m² minus coupling


@pytest.mark.parametrize("plant", PLANTS[:2])
def test_mdot_minus_2c_is_skew(plant, states):
    q, dq = states
    Mdot = jax.vmap(lambda q, dq: jax.jvp(plant.M, (q,), (dq,))[1])(q, dq)
    N = Mdot - 2 * plant.C(q, dq)
    assert_allclose(N, -jnp.swapaxes(N, -1, -2), rtol=0, atol=1e-10)


@pytest.mark.parametrize("plant", PLANTS[:2])
def test_coriolis_matrix_matches_vector(plant, states):
    q, dq = states
    assert_allclose(jnp.einsum("bij,bj->bi", plant.C(q, dq), dq), plant.Cqdot(q, dq), rtol=0, atol=1e-12)


@pytest.mark.parametrize("plant", PLANTS)
def test_gravity_is_gradient_of_potential(plant, states):
    q, _ = states
    assert_allclose(jax.vmap(jax.grad(plant.potential_energy))(q), plant.G(q), rtol=0, atol=1e-12)


def test_paper_literal_m11_differs_as_documented():
    q = jnp.array([0.3, 0.7])
    lit, lag = afx.paper_plant(paper_literal=True), afx.paper_plant()
    # m1(r1² + l1²) replaces m2(l1² + r2²) in M11: 0.5·1.25 − 1.5·1.7225
    assert_allclose(lit.M(q)[0, 0] - lag.M(q)[0, 0], 0.5 * 1.25 - 1.5 * 1.7225, rtol=1e-12, atol=0)


def test_energy_conserved_without_input():
    """u = 0, no disturbance: total energy drift < 1e-7 (relative) over 5 s with RK4, dt = 1e-3."""
    plant = afx.paper_plant()

    def f(t, y, args):
        q, dq = y
        return dq, plant.forward_dynamics(q, dq, jnp.zeros(2))

    y0 = (jnp.array([1.0, 1.5]), jnp.array([0.5, -1.0]))
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(f), afx.RK4(), 0.0, 5.0, 1e-3, y0,
        saveat=diffrax.SaveAt(ts=jnp.linspace(0, 5, 51)), max_steps=6000,
    )
    E = plant.energy(*sol.ys)
    drift = float(jnp.max(jnp.abs(E - E[0])) / jnp.abs(E[0]))
    assert drift < 1e-7, drift
    assert float(jnp.max(jnp.abs(sol.ys[1]))) > 0.5  # the arm actually moved


def test_forward_dynamics_inverts_equation_of_motion(states):
    plant = afx.paper_plant()
    q, dq = states
    tau = jnp.sin(q) * 10
    ddq = plant.forward_dynamics(q, dq, tau)
    lhs = jnp.einsum("bij,bj->bi", plant.M(q), ddq) + plant.Cqdot(q, dq) + plant.G(q)
    assert_allclose(lhs, tau, rtol=0, atol=1e-10)
