"""Desired trajectory q_d(t) and external disturbance T_d(t) (§6, SPEC §2)."""

import equinox as eqx
import jax
import jax.numpy as jnp


class ExponentialReference(eqx.Module):
    """q_d,i(t) = a_i + b_i e^{−t} + c_i e^{−4t} rad, per joint (the form of the §6 q_d).

    ``a``, ``b``, ``c``: (n,) arrays (gradients and vmap reach them).
    """

    a: jnp.ndarray = eqx.field(converter=jnp.asarray)
    b: jnp.ndarray = eqx.field(converter=jnp.asarray)
    c: jnp.ndarray = eqx.field(converter=jnp.asarray)

    def __check_init__(self):
        if not (jnp.ndim(self.a) == 1 and jnp.shape(self.b) == jnp.shape(self.a) == jnp.shape(self.c)):
            raise ValueError(f"reference coefficients a, b, c must all be (n,), got shapes "
                             f"{jnp.shape(self.a)}, {jnp.shape(self.b)}, {jnp.shape(self.c)}")

    @property
    def n(self) -> int:
        return jnp.shape(self.a)[-1]

    def q_d(self, t):
        return self.a + self.b * jnp.exp(-t) + self.c * jnp.exp(-4 * t)

    def __call__(self, t):
        """(q_d, q̇_d, q̈_d) at t, each (n,), the derivatives by forward-mode autodiff (jvp)."""
        one = jnp.ones_like(t)

        def qd_and_dqd(t):
            return jax.jvp(self.q_d, (t,), (one,))

        (qd, dqd), (_, ddqd) = jax.jvp(qd_and_dqd, (t,), (one,))
        return qd, dqd, ddqd


def paper_reference() -> ExponentialReference:
    """The §6 trajectory q_d(t) = (1.45 − 1.4e^{−t} + 0.6e^{−4t}, 1.25 + e^{−t} − 0.5e^{−4t}) rad."""
    return ExponentialReference(a=jnp.array([1.45, 1.25]), b=jnp.array([-1.4, 1.0]), c=jnp.array([0.6, -0.5]))


class Disturbance(eqx.Module):
    """T_d(t) = amplitude ⊙ (1 − e^{−t}) N·m (§6: amplitude = (1, 1))."""

    amplitude: jnp.ndarray = eqx.field(converter=jnp.asarray)

    def __call__(self, t):
        return self.amplitude * (1 - jnp.exp(-t))
