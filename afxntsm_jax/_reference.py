"""Desired trajectory q_d(t) and external disturbance T_d(t) (§6, SPEC §2)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._checks import check


def _coefficients(v) -> tuple:
    return tuple(float(x) for x in np.ravel(np.asarray(v, dtype=float)))


class ExponentialReference(eqx.Module):
    """q_d,i(t) = a_i + b_i e^{−t} + c_i e^{−4t} rad, per joint (the form of the §6 q_d).

    ``a``, ``b``, ``c``: n coefficients each. They are static (compile-time
    constants in the dtype of t), so a batch built by `broadcast_system` shares one
    reference instead of recomputing it for every member.
    """

    a: tuple = eqx.field(static=True, converter=_coefficients)
    b: tuple = eqx.field(static=True, converter=_coefficients)
    c: tuple = eqx.field(static=True, converter=_coefficients)

    def __check_init__(self):
        if not (len(self.a) == len(self.b) == len(self.c) >= 1):
            raise ValueError(f"reference coefficients a, b, c must all have n entries, got "
                             f"{len(self.a)}, {len(self.b)}, {len(self.c)}")

    @property
    def n(self) -> int:
        return len(self.a)

    def q_d(self, t):
        a, b, c = (jnp.asarray(v, jnp.result_type(t)) for v in (self.a, self.b, self.c))
        return a + b * jnp.exp(-t) + c * jnp.exp(-4 * t)

    def __call__(self, t):
        """(q_d, q̇_d, q̈_d) at t, each (n,), the derivatives by forward-mode autodiff (jvp)."""
        one = jnp.ones_like(t)

        def qd_and_dqd(t):
            return jax.jvp(self.q_d, (t,), (one,))

        (qd, dqd), (_, ddqd) = jax.jvp(qd_and_dqd, (t,), (one,))
        return qd, dqd, ddqd


def paper_reference() -> ExponentialReference:
    """The §6 trajectory q_d(t) = (1.45 − 1.4e^{−t} + 0.6e^{−4t}, 1.25 + e^{−t} − 0.5e^{−4t}) rad."""
    return ExponentialReference(a=(1.45, 1.25), b=(-1.4, 1.0), c=(0.6, -0.5))


class Disturbance(eqx.Module):
    """T_d(t) = amplitude ⊙ (1 − e^{−t}) N·m (§6: amplitude = (1, 1))."""

    amplitude: jnp.ndarray = eqx.field(converter=jnp.asarray)

    def __check_init__(self):
        check("disturbance", self.amplitude, lambda v: True, "finite values")

    def __call__(self, t):
        return self.amplitude * (1 - jnp.exp(-t))
