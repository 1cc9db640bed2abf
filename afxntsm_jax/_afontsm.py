"""AFONTSM: adaptive fractional-order non-singular terminal SMC, the paper's comparison (SPEC §3).

The paper cites it (its ref. [10]) without printing the law; this is our
baseline, built from the same pieces as AFxNTSM:

- surface s = ė + k1 D^{α−1}[sig^{β}(e)], 0 < α ≤ 1, 0 < β < 1
  (D^{α−1} = I^{1−α}, a fractional integral; α = 1 gives the TSM
  s = ė + k1 sig^{β}(e));
- ṡ = ë + k1 D^{α}[sig^{β}(e)], with D^{α} from the same filter states;
- finite-time reaching law ṡ = −k_s s − K̂ sign(s), K̂ = Ξ̂1 + Ξ̂2‖q‖ + Ξ̂3‖q̇‖²,
  with the adaptive laws of AFxNTSM (eq. 32), Ξ̂(0) = 0;
- u = −M0 (Ω + k1 D^{α}[sig^{β}(e)] + k_s s + K̂ sign(s)) (cf. eq. 31).

D^{α−1}, D^{α} are the band-limited diffusive filters of `FractionalOperator`,
carried in the controller state next to Ξ̂.
"""

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
import equinox as eqx

from ._checks import array_field, check, in_unit_interval, positive
from ._controllers import AbstractController, ControlOutput, _bound, adaptation_rates
from ._fractional import FractionalOperator, _count
from ._numerics import abs_pow, safe_log_abs, sign


class AFONTSMState(NamedTuple):
    """Controller state z: Ξ̂ (3,) and the fractional-filter states x (n, n_modes + 1)."""

    xi_hat: jnp.ndarray
    x: jnp.ndarray


class AFONTSM(AbstractController):
    """Adaptive fractional-order NTSM (module docstring). Gains:

    ``k1`` > 0, ``beta`` ∈ (0, 1), ``alpha`` ∈ (0, 1], ``k_s`` > 0,
    ``lambda1..3`` > 0 (eq. 32), ``phi`` ≥ 0 (boundary layer of sign(s);
    0 = exact law). ``omega_min``, ``omega_max`` (rad/s) and ``n_modes`` set
    the fractional filter (static; see `FractionalOperator`).
    """

    k1: jnp.ndarray = array_field()
    beta: jnp.ndarray = array_field()
    alpha: jnp.ndarray = array_field()
    k_s: jnp.ndarray = array_field()
    lambda1: jnp.ndarray = array_field()
    lambda2: jnp.ndarray = array_field()
    lambda3: jnp.ndarray = array_field()
    phi: jnp.ndarray = array_field(default=0.0)
    omega_min: float = eqx.field(static=True, converter=float, default=1e-4)
    omega_max: float = eqx.field(static=True, converter=float, default=1e3)
    n_modes: int = eqx.field(static=True, converter=_count, default=22)

    def __check_init__(self):
        positive("k1", self.k1)
        in_unit_interval("beta", self.beta)
        positive("k_s", self.k_s)
        for name in ("lambda1", "lambda2", "lambda3"):
            positive(name, getattr(self, name))
        check("phi", self.phi, lambda v: v >= 0, "phi >= 0")
        self.operator  # validates alpha and the band

    @property
    def operator(self) -> FractionalOperator:
        return FractionalOperator(self.alpha, self.omega_min, self.omega_max, self.n_modes)

    def init_state(self, n):
        return AFONTSMState(jnp.zeros(3), self.operator.init_state((n,)))

    def __call__(self, t, q, dq, z, ref, nominal):
        qd, dqd, ddqd = ref
        e, de = q - qd, dq - dqd
        la = safe_log_abs(e)
        w = abs_pow(e, self.beta, la) * jnp.sign(e)  # sig^β(e)
        dw = self.beta * abs_pow(e, self.beta - 1, la) * de  # d/dt sig^β(e), 0 at e = 0 (as Π, eq. 18)
        integral, derivative = self.operator.outputs(z.x, w, dw, self.filter_weights())
        s = de + self.k1 * integral
        K = _bound(z.xi_hat, q, dq)
        v = self.k1 * derivative + self.k_s * s + K * sign(s, self.phi)
        dxi = adaptation_rates(s, q, dq, (self.lambda1, self.lambda2, self.lambda3))  # eq. 32
        dz = AFONTSMState(dxi, self.filter_rate(z.x, w))
        return ControlOutput.computed_torque(nominal, q, dq, ddqd - v, dz, s)

    def xi_hat(self, z):
        return z.xi_hat

    def filter_weights(self):
        """(C, d) of the fractional filter (`FractionalOperator.weights`), functions of α alone."""
        return self.operator.weights()

    def filter_rate(self, x, w):
        """ẋ of the fractional filter (`FractionalOperator.state_derivative`)."""
        return self.operator.state_derivative(x, w)

    def prepared(self):
        return _PreparedAFONTSM(**{f.name: getattr(self, f.name) for f in dataclasses.fields(self)},
                                weights=self.filter_weights())


class _PreparedAFONTSM(AFONTSM):
    """AFONTSM with its filter weights computed once per rollout (`AbstractController.prepared`):
    23 exponentials of α per right-hand side otherwise, half the scalarised RK4 step's operations.
    Its filter's ẋ is a `ModalRate`, so that an unrolled RK step forms the filter's stage states
    directly (`_modal`; `ClosedLoop.evaluate` turns it into an array otherwise)."""

    weights: tuple = None

    def filter_weights(self):
        return self.weights

    def filter_rate(self, x, w):
        return self.operator.rate(w, self.weights[0])

    def prepared(self):
        return self
