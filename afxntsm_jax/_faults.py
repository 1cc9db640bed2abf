"""Actuator fault model f(t − t_f) F(q, q̇, u) (eqs. 4–5, SPEC §2)."""

import equinox as eqx
import jax.numpy as jnp

from ._checks import check, array_field


class ActuatorFault(eqx.Module):
    """F = gain ⊙ u + bias, switched on by the time profile f_i (eq. 5).

    All fields are arrays, so they batch under vmap:

    - ``t_f``: fault time, s (``inf`` = no fault), or one per joint ((n,), several faults);
    - ``zeta``: (n,) development rates ζ_i, 1/s; ``inf`` = abrupt (step);
    - ``gain``: (n,) actuator gain fault, added torque per unit of u_i
      (paper Case 2: (0, 0.7); negative = loss of effectiveness);
    - ``bias``: (n,) constant bias torque, N·m.
    """

    t_f: jnp.ndarray = array_field()
    zeta: jnp.ndarray = array_field()
    gain: jnp.ndarray = array_field()
    bias: jnp.ndarray = array_field()

    def __check_init__(self):
        check("fault_time", self.t_f, lambda v: v >= 0, "fault_time >= 0", allow_inf=True)
        check("fault_zeta", self.zeta, lambda v: v > 0, "fault_zeta > 0", allow_inf=True)
        check("fault_gain", self.gain, lambda v: v > -1, "fault_gain > -1 (total loss at -1)")
        check("fault_bias", self.bias, lambda v: True, "finite values")

    def profile(self, t):
        """f_i(t − t_f) = 0 for t < t_f, else 1 − e^{−ζ_i (t − t_f)} (eq. 5)."""
        on = t >= self.t_f
        abrupt = jnp.isinf(self.zeta)
        tau = jnp.where(on & ~abrupt, t - self.t_f, 0)
        z = jnp.where(abrupt, 0, self.zeta)
        developing = 1 - jnp.exp(-z * tau)
        return jnp.where(on, jnp.where(abrupt, 1.0, developing), 0.0)

    def __call__(self, t, q, dq, u):
        """Fault torque f(t − t_f) F(q, q̇, u), N·m."""
        return self.profile(t) * (self.gain * u + self.bias)


def no_fault(n: int = 2) -> ActuatorFault:
    """A fault that never occurs (t_f = ∞)."""
    z = jnp.zeros(n)
    return ActuatorFault(t_f=jnp.inf, zeta=jnp.full(n, jnp.inf), gain=z, bias=z)


def gain_fault(joint: int, gain: float, t_f: float, zeta=jnp.inf, n: int = 2) -> ActuatorFault:
    """Gain fault F_joint = gain · u_joint from t_f (0-based ``joint``)."""
    if not 0 <= joint < n:
        raise ValueError(f"fault_joint must be in 1..{n} for an {n}-joint arm, got {joint + 1}")
    g = jnp.zeros(n).at[joint].set(gain)
    return ActuatorFault(t_f=t_f, zeta=jnp.full(n, zeta), gain=g, bias=jnp.zeros(n))
