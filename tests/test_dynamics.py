"""The analytical derivative of forward dynamics (afxntsm_jax._dynamics) against autodiff of the
formula it replaces, M⁻¹(τ − ID(q, q̇, 0)) differentiated through the CRBA and the LDLᵀ solve.

Both are exact derivatives of the same function, so they agree to rounding: 1e-10 relative to the
largest entry (the two differ in the order of operations only), in forward mode (jvp, jacfwd)
and reverse mode (grad), in every input — the arm's parameters, q, q̇, τ — and at q = q̇ = τ = 0 (the inertia tangents symmetric, as every physical inertia: for a
non-symmetric one M(q) is no longer ∂ID/∂q̈, and the two formulas differ off that manifold);
on a URDF arm (UR5, revolute) and a random chain with prismatic joints, and on a 4-link planar
arm; also through the batch-minor fast path, whose unbatched arm stays unbatched.
"""

import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_allclose

import afxntsm_jax as afx
from afxntsm_jax._dynamics import M_and_ddq, forward_dynamics
from afxntsm_jax._fast import batch_minor_vmap
from afxntsm_jax._nlink import nlink_plant
from afxntsm_jax._urdf import load_urdf_string

ROBOTS = os.path.join(os.path.dirname(__file__), "..", "examples", "robots")
RTOL = 1e-10


def plain(arm, q, dq, tau):
    """The formula, differentiated by autodiff (no rule)."""
    return M_and_ddq(arm, q, dq, tau)[1]


def _arms():
    from test_urdf import PATTERNS, random_chain_urdf

    rng = np.random.default_rng(3)
    prismatic = next(k for k in PATTERNS if "prismatic" in k)
    return {"ur5": afx.load_urdf(os.path.join(ROBOTS, "ur5.urdf")),
            "chain": load_urdf_string(random_chain_urdf(rng, prismatic)),
            "planar4": nlink_plant(4)}


ARMS = _arms()


def symmetric(tree):
    """``tree`` (an arm's cotangent or tangent) with the inertia's antisymmetric part removed."""
    if not hasattr(tree, "inertia"):
        return tree
    return eqx.tree_at(lambda a: a.inertia, tree, 0.5 * (tree.inertia + jnp.swapaxes(tree.inertia, -1, -2)))


def close(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        scale = float(np.max(np.abs(np.asarray(y)), initial=0.0))
        assert np.all(np.isfinite(np.asarray(x)))
        assert_allclose(x, y, rtol=RTOL, atol=RTOL * max(scale, 1e-300))


def fd(a, q, dq, t):
    """The rule, called directly: the URDF arm's `forward_dynamics`; the planar arm's own uses autodiff."""
    return forward_dynamics(a, q, dq, t)


@eqx.filter_jit
def derivatives(f, primals, tangents):
    """f's value, gradient of Σ sin f in every input, jvp in each input alone and in all, and jacfwd in q."""
    loss = lambda *a: jnp.sum(jnp.sin(f(*a)))  # noqa: E731
    value, grad = f(*primals), jax.grad(loss, argnums=(0, 1, 2, 3))(*primals)

    def alone(i):  # a tangent in input i, the others symbolic zeros
        def f_i(x):
            args = list(primals)
            args[i] = x
            return f(*args)
        return jax.jvp(f_i, (primals[i],), (tangents[i],))[1]

    jvps = [alone(i) for i in range(4)] + [jax.jvp(f, primals, tangents)[1]]
    return value, grad, jvps, jax.jacfwd(f, argnums=1)(*primals)


@pytest.mark.parametrize("name", list(ARMS))
@pytest.mark.parametrize("at_zero", [False, True])
def test_rule_equals_autodiff(name, at_zero):
    arm = ARMS[name]
    n = arm.n
    rng = np.random.default_rng(11)
    q, dq, tau = (jnp.zeros(n),) * 3 if at_zero else tuple(jnp.asarray(rng.uniform(-1.5, 1.5, n)) for _ in range(3))
    tangents = [jax.tree_util.tree_map(lambda x: jnp.asarray(rng.normal(size=np.shape(x))), v)
                for v in (arm, q, dq, tau)]
    tangents = (symmetric(tangents[0]), *tangents[1:])
    got = derivatives(fd, (arm, q, dq, tau), tangents)
    want = derivatives(plain, (arm, q, dq, tau), tangents)
    (value, grad, jvps, jac), (value0, grad0, jvps0, jac0) = got, want
    close(value, value0)
    close((symmetric(grad[0]),) + grad[1:], (symmetric(grad0[0]),) + grad0[1:])
    close(jvps, jvps0)
    close(jac, jac0)


def test_leading_axes_and_batch_minor():
    """States with leading axes (τ broadcast), and the batch-minor program with the arm unbatched:
    values and the gradient in (q, the arm) as `jax.vmap` of the plain formula."""
    arm = ARMS["ur5"]
    rng = np.random.default_rng(5)
    q, dq = (jnp.asarray(rng.uniform(-1, 1, (4, arm.n))) for _ in range(2))
    tau = jnp.asarray(rng.uniform(-1, 1, arm.n))
    close(arm.forward_dynamics(q, dq, tau), plain(arm, q, dq, tau))

    def loss(vm, f):
        return lambda a, q: jnp.sum(vm(lambda q_, dq_: f(a, q_, dq_, tau) ** 2)(q, dq))

    got = jax.jit(jax.grad(loss(batch_minor_vmap, lambda *a: a[0].forward_dynamics(*a[1:])), argnums=(0, 1)))(arm, q)
    want = jax.jit(jax.grad(loss(jax.vmap, plain), argnums=(0, 1)))(arm, q)
    close((symmetric(got[0]), got[1]), (symmetric(want[0]), want[1]))


def rnea(arm, q, dq, ddq):
    """The RNEA, differentiated by autodiff (no rule)."""
    return arm._rnea(q, dq, ddq, gravity=True)


@pytest.mark.parametrize("name", ["ur5", "chain"])
def test_inverse_dynamics_rule_equals_autodiff(name):
    """The closed-form tangent of ID (`RigidBodyArm.inverse_dynamics_jvp`: the joint states move, the
    parameters do not) and its autodiff fallback (the parameters move too) against autodiff of the
    RNEA: value, gradient in every input, jvp in each input alone and in all, jacfwd in q (1e-10)."""
    arm = ARMS[name]
    rng = np.random.default_rng(17)
    primals = (arm, *(jnp.asarray(rng.uniform(-1.5, 1.5, arm.n)) for _ in range(3)))
    tangents = [jax.tree_util.tree_map(lambda x: jnp.asarray(rng.normal(size=np.shape(x))), v) for v in primals]
    tangents = (symmetric(tangents[0]), *tangents[1:])
    got = derivatives(lambda a, q, dq, ddq: a.inverse_dynamics(q, dq, ddq), primals, tangents)
    want = derivatives(rnea, primals, tangents)
    (value, grad, jvps, jac), (value0, grad0, jvps0, jac0) = got, want
    close(value, value0)
    close((symmetric(grad[0]),) + grad[1:], (symmetric(grad0[0]),) + grad0[1:])
    close(jvps, jvps0)
    close(jac, jac0)
    # the closed form itself, with every joint tangent and with some of them zero (None)
    q, dq, ddq = primals[1:]
    for ts in (tangents[1:], (tangents[1], None, None), (None, tangents[2], None), (None, None, tangents[3])):
        want_t = jax.jvp(lambda *x: rnea(arm, *x), (q, dq, ddq), tuple(jnp.zeros(arm.n) if t is None else t for t in ts))[1]
        close(arm.inverse_dynamics_jvp(q, dq, ddq, *ts), (value0, want_t))
    # and `inverse_dynamics` differentiates by it (the same operations, so the same bits) when only q moves
    jv = jax.jvp(lambda q_: arm.inverse_dynamics(q_, dq, ddq), (q,), (tangents[1],))[1]
    np.testing.assert_array_equal(np.asarray(jv), np.asarray(arm.inverse_dynamics_jvp(q, dq, ddq, tangents[1])[1]))
