"""The fixed-time non-singular terminal sliding surface (eq. 8)."""

import equinox as eqx
import jax.numpy as jnp

from ._checks import above_one, in_unit_interval, positive, array_field
from ._numerics import abs_pow, safe_log_abs


class FixedTimeSurface(eqx.Module):
    """s = ė + θ1 sig^{η1}(e) + θ2 sig^{η2}(e), θ1, θ2 > 0, 0 < η1 < 1 < η2 (eq. 8)."""

    theta1: jnp.ndarray = array_field()
    theta2: jnp.ndarray = array_field()
    eta1: jnp.ndarray = array_field()
    eta2: jnp.ndarray = array_field()

    def __check_init__(self):
        positive("theta1", self.theta1)
        positive("theta2", self.theta2)
        in_unit_interval("eta1", self.eta1)
        above_one("eta2", self.eta2)

    def __call__(self, e, de, grad_floor=0.0):
        """Returns (s, ṡ − ë), both (n,).

        ṡ − ë = θ1 Π(e) ė + θ2 η2 |e|^{η2−1} ė with Π(e) = η1 |e|^{η1−1}, 0 at
        e = 0 (eq. 18). One log|e| is shared by all four powers; ``grad_floor``
        as in `safe_log_abs` (values unchanged).
        """
        la = safe_log_abs(e, grad_floor)
        sgn = jnp.sign(e)
        p1 = abs_pow(e, self.eta1 - 1, la)  # |e|^{η1−1}
        p2 = abs_pow(e, self.eta2 - 1, la)  # |e|^{η2−1}
        abs_e = jnp.abs(e)
        s = de + (self.theta1 * p1 + self.theta2 * p2) * abs_e * sgn
        ds_minus_dde = (self.theta1 * self.eta1 * p1 + self.theta2 * self.eta2 * p2) * de
        return s, ds_minus_dde
