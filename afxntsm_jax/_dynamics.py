"""Forward dynamics of an n-joint arm with its analytical derivative (eq. 1), and C(q, q̇) from M.

q̈ = FD(p, q, q̇, τ) = M(q)⁻¹ (τ − ID(q, q̇, 0)), with p the arm's parameters, M the CRBA and ID
the RNEA of the arm. Differentiating the identity ID(p, q, q̇, FD(p, q, q̇, τ)) = τ gives

    M(q) dq̈ = dτ − ∂ID/∂(p, q, q̇) · d(p, q, q̇),   the partials taken at the computed q̈

(Carpentier & Mansard, "Analytical derivatives of rigid body dynamics algorithms", RSS 2018):
one tangent RNEA and one more solve with M, instead of differentiating the CRBA and the
factorisation of M. That tangent is the arm's own ``inverse_dynamics`` differentiated in the
moving leaves (`jvp_in_moving`): `RigidBodyArm`'s has a custom JVP of its own, the tangent RNEA in
closed form (no derivative of the poses) where only the joint states move (`joint_tangents`).
The identity holds for physical parameters (a symmetric inertia: a non-symmetric one makes M(q)
differ from ∂ID/∂q̈). The rule is a `jax.custom_jvp`, so forward and reverse mode both use it,
and only the inputs that carry a tangent are differentiated (symbolic zeros).

M(q) and q̈ are named (`SAVED`) for the rollout's rematerialisation policy: a reverse pass
through the time loop stores them per step and recomputes the rest of the step, so it runs no
CRBA and no factorisation of M again. Measured on the UR5 tuning objective (16 members,
T = 2 s, 1 kHz sampled law, one device): the gradient 0.93–1.00 s with autodiff of the formula,
0.93 s with the rule, 0.78 s with the rule and `SAVED` (the forward 0.20 s), compiled in 34 s
rather than 55–65 s; equal to autodiff of the formula to 2e-16 of its largest entry.
"""

import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name
from jax.custom_derivatives import SymbolicZero

from ._numerics import solve_small

#: Names (`jax.ad_checkpoint.checkpoint_name`) of the values a rematerialised reverse pass stores.
SAVED = ("fd_M", "fd_ddq")


def coriolis_matrix(M, q, dq):
    """C(q, q̇)_ij = Σ_k Γ_ijk q̇_k from the Christoffel symbols of the inertia matrix function ``M``,
    Γ_ijk = ½ (∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i) (so Ṁ − 2C is skew), batched over leading axes."""
    def one(q, dq):
        dM = jax.jacfwd(M)(q)  # dM[i, j, k] = ∂M_ij/∂q_k
        return 0.5 * (dM @ dq + jnp.einsum("ikj,k->ij", dM, dq) - jnp.einsum("jki,k->ij", dM, dq))

    return jnp.vectorize(one, signature="(n),(n)->(n,n)")(q, dq)


def _solve(M, b):
    M, b = jnp.broadcast_arrays(M, b[..., None])
    return jnp.vectorize(solve_small, signature="(n,n),(n)->(n)")(M, b[..., 0])


def M_and_ddq(arm, q, dq, tau):
    """(M(q), q̈ = M(q)⁻¹ (τ − ID(q, q̇, 0))), differentiated by autodiff (no rule); M(q) on and
    below its diagonal only (the arm's ``M_lower``: what `solve_small` reads)."""
    M = arm.M_lower(q)
    return M, _solve(M, tau - arm.inverse_dynamics(q, dq, None))


@jax.custom_jvp
def forward_dynamics(arm, q, dq, tau):
    """q̈ = M(q)⁻¹ (τ − ID(q, q̇, 0)) for an ``arm`` with ``M_lower(q)`` and ``inverse_dynamics(q, q̇, q̈)``
    (q̈ = None: zero), states (..., n); its derivative by the rule of the module docstring."""
    return M_and_ddq(arm, q, dq, tau)[1]


def _is_zero(t):
    return isinstance(t, SymbolicZero)


def jvp_in_moving(fn, primals, tangents):
    """``jax.jvp(fn, primals, tangents)`` in the leaves whose tangents are not symbolic zeros only
    (the others held fixed): (fn(*primals), its tangent)."""
    leaves, treedef = jax.tree_util.tree_flatten(primals)
    dleaves = jax.tree_util.tree_leaves(tangents, is_leaf=_is_zero)
    moving = [i for i, t in enumerate(dleaves) if not _is_zero(t)]

    def f(*values):
        full = list(leaves)
        for i, v in zip(moving, values):
            full[i] = v
        return fn(*jax.tree_util.tree_unflatten(treedef, full))

    return jax.jvp(f, [leaves[i] for i in moving], [dleaves[i] for i in moving])


def joint_tangents(arm_tangent, *state_tangents):
    """The state tangents (None for a symbolic zero) when the arm's parameters carry none (so a
    closed-form rule in the joint states applies), else None."""
    if not all(map(_is_zero, jax.tree_util.tree_leaves(arm_tangent, is_leaf=_is_zero))):
        return None
    return tuple(None if _is_zero(t) else t for t in state_tangents)


def _jvp(primals, tangents):
    arm, q, dq, tau = primals
    M, ddq = (checkpoint_name(x, name) for x, name in zip(M_and_ddq(*primals), SAVED))
    rhs = jnp.zeros_like(ddq) if _is_zero(tangents[3]) else tangents[3]
    if not all(map(_is_zero, jax.tree_util.tree_leaves(tangents[:3], is_leaf=_is_zero))):
        # ∂ID/∂(p, q, q̇) by the arm's own inverse dynamics (a rule of its own where it has one)
        rhs = rhs - jvp_in_moving(lambda a, q_, dq_: a.inverse_dynamics(q_, dq_, ddq), (arm, q, dq), tangents[:3])[1]
    return ddq, _solve(M, rhs)


forward_dynamics.defjvp(_jvp, symbolic_zeros=True)
