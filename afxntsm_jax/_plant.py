"""The 2-DOF manipulator of the paper (eq. 1, §6; SPEC §1).

`M(q) q̈ + C(q, q̇) q̇ + G(q) = τ`. Model constants are an immutable pytree;
the state (q, q̇) is passed in, never stored.
"""

import equinox as eqx
import jax.numpy as jnp

from ._checks import positive, array_field
from ._numerics import solve_small


def _joints(x):
    """The two joint components of x (..., 2). `jnp.unstack`, not indexing: its
    transpose is one stack, where that of x[..., i] is a pad per component."""
    return jnp.unstack(x, axis=-1)


class TwoLinkArm(eqx.Module):
    """Planar 2-link arm. Units: kg, m, kg·m², m/s².

    ``paper_literal=True`` uses the paper's printed M11 = m1 r1² + m1(r1² + l1²)
    + …, a typo (SPEC §1); the default is the Lagrangian
    M11 = m1 r1² + m2(l1² + r2²) + 2 m2 l1 r2 cos q2 + J1 + J2.
    """

    m1: jnp.ndarray = array_field()
    m2: jnp.ndarray = array_field()
    l1: jnp.ndarray = array_field()
    r1: jnp.ndarray = array_field()
    r2: jnp.ndarray = array_field()
    J1: jnp.ndarray = array_field()
    J2: jnp.ndarray = array_field()
    g: jnp.ndarray = array_field()
    paper_literal: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        for name in ("m1", "m2", "l1", "r1", "r2", "J1", "J2"):
            positive(name, getattr(self, name))

    @property
    def n(self) -> int:
        return 2

    @staticmethod
    def trig(q):
        """(sin q1, cos q1, sin q2, cos q2, sin(q1 + q2), cos(q1 + q2)) from sin q and cos q
        (M, C, G and P all call it; XLA merges the identical calls)."""
        s, c = jnp.sin(q), jnp.cos(q)
        (s1, s2), (c1, c2) = _joints(s), _joints(c)
        return s1, c1, s2, c2, s1 * c2 + c1 * s2, c1 * c2 - s1 * s2

    def _h(self, q):
        return self.m2 * self.r2 * self.l1 * self.trig(q)[2]

    def M(self, q):
        """Inertia matrix M(q), shape (..., 2, 2), symmetric positive definite."""
        c2 = self.trig(q)[3]
        a = self.m2 * self.r2 * self.l1 * c2
        if self.paper_literal:
            m11_0 = self.m1 * self.r1**2 + self.m1 * (self.r1**2 + self.l1**2)
        else:
            m11_0 = self.m1 * self.r1**2 + self.m2 * (self.l1**2 + self.r2**2)
        m11 = m11_0 + 2 * a + self.J1 + self.J2
        m12 = self.m2 * self.r2**2 + a + self.J2
        m22 = jnp.broadcast_to(self.m2 * self.r2**2 + self.J2, m12.shape)
        return jnp.stack(
            [jnp.stack([m11, m12], -1), jnp.stack([m12, m22], -1)], -2
        )

    def C(self, q, dq):
        """Coriolis matrix C(q, q̇) (Christoffel form: Ṁ − 2C is skew)."""
        h = self._h(q)
        dq1, dq2 = _joints(dq)
        zero = jnp.zeros_like(h)
        return jnp.stack(
            [
                jnp.stack([-h * dq2, -h * (dq1 + dq2)], -1),
                jnp.stack([h * dq1, zero], -1),
            ],
            -2,
        )

    def Cqdot(self, q, dq):
        """C(q, q̇) q̇ = [−h q̇1 q̇2 − h (q̇1 + q̇2) q̇2, h q̇1²], h = m2 r2 l1 sin q2."""
        h = self._h(q)
        dq1, dq2 = _joints(dq)
        return jnp.stack([-h * dq1 * dq2 - h * (dq1 + dq2) * dq2, h * dq1**2], -1)

    def G(self, q):
        """Gravity vector G(q) = ∂P/∂q (§6)."""
        _, c1, _, _, _, c12 = self.trig(q)
        g2 = self.m2 * self.r2 * self.g * c12
        g1 = (self.m1 * self.r1 + self.m2 * self.l1) * self.g * c1 + g2
        return jnp.stack([g1, g2], -1)

    def potential_energy(self, q):
        """P(q), with G = ∇P (zero at q = 0, angles from the horizontal)."""
        s1, _, _, _, s12, _ = self.trig(q)
        return self.g * ((self.m1 * self.r1 + self.m2 * self.l1) * s1 + self.m2 * self.r2 * s12)

    def energy(self, q, dq):
        """Total energy ½ q̇ᵀ M q̇ + P(q), J."""
        kin = 0.5 * jnp.einsum("...i,...ij,...j->...", dq, self.M(q), dq)
        return kin + self.potential_energy(q)

    def inverse_dynamics(self, q, dq, ddq):
        """τ = C(q, q̇) q̇ + G(q) + M(q) q̈ (eq. 1), shape (..., n)."""
        return self.Cqdot(q, dq) + self.G(q) + (self.M(q) @ ddq[..., None])[..., 0]

    def forward_dynamics(self, q, dq, tau):
        """q̈ = M(q)⁻¹ (τ − C(q, q̇) q̇ − G(q)) (eq. 1)."""
        return solve_small(self.M(q), tau - self.Cqdot(q, dq) - self.G(q))


def paper_plant(*, nominal: bool = False, paper_literal: bool = False) -> TwoLinkArm:
    """The §6 arm: true masses (0.5, 1.5) kg, or nominal (0.4, 1.2) kg."""
    m1, m2 = (0.4, 1.2) if nominal else (0.5, 1.5)
    return TwoLinkArm(
        m1=m1, m2=m2, l1=1.0, r1=0.5, r2=0.85, J1=5.0, J2=5.0, g=9.8,
        paper_literal=paper_literal,
    )
