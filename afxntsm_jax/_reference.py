"""Desired trajectory q_d(t) and external disturbance T_d(t) (§6, SPEC §2)."""

import equinox as eqx
import jax
import jax.numpy as jnp


class PaperReference(eqx.Module):
    """q_d(t) = (1.45 − 1.4e^{−t} + 0.6e^{−4t}, 1.25 + e^{−t} − 0.5e^{−4t}) rad (§6)."""

    def q_d(self, t):
        e1, e4 = jnp.exp(-t), jnp.exp(-4 * t)
        return jnp.stack([1.45 - 1.4 * e1 + 0.6 * e4, 1.25 + e1 - 0.5 * e4])

    def __call__(self, t):
        """(q_d, q̇_d, q̈_d) at t, the derivatives by forward-mode autodiff (jvp)."""
        one = jnp.ones_like(t)

        def qd_and_dqd(t):
            return jax.jvp(self.q_d, (t,), (one,))

        (qd, dqd), (_, ddqd) = jax.jvp(qd_and_dqd, (t,), (one,))
        return qd, dqd, ddqd


class Disturbance(eqx.Module):
    """T_d(t) = amplitude ⊙ (1 − e^{−t}) N·m (§6: amplitude = (1, 1))."""

    amplitude: jnp.ndarray = eqx.field(converter=jnp.asarray)

    def __call__(self, t):
        return self.amplitude * (1 - jnp.exp(-t))
