"""FxNTSM (eqs. 17–19) and AFxNTSM (eqs. 30–32) controllers, for n joints.

A controller is an immutable pytree of gains. It declares its own state z
(`init_state`) and maps (t, q, q̇, z, reference, nominal plant) to the torque
u, the state derivative ż and its sliding variable s. The closed loop composes
plant state + controller state without knowing which controller it holds.
"""

import abc
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp

from ._checks import above_one, check, in_unit_interval, positive, array_field
from ._numerics import abs_pow, safe_log_abs, safe_norm, sign
from ._sliding import FixedTimeSurface


#: Known bounds (Ξ1, Ξ2, Ξ3) of Assumption 1 (eq. 9). The paper gives none;
#: this default is our choice (SPEC §3).
DEFAULT_XI = (1.0, 0.5, 0.1)


class ControlOutput(NamedTuple):
    u: jnp.ndarray  # (n,) joint torques, N·m
    dz: object  # controller-state derivative, same pytree as z
    s: jnp.ndarray  # (n,) sliding variable
    #: (n,) q̈_ref where u = computed_torque(nominal, q, q̇, q̈_ref), else None: the nominal model's
    #: q̈ under u, so that the closed loop's Ξ̃ (eq. 7) needs no solve with M0.
    ddq_ref: jnp.ndarray | None = None

    @classmethod
    def computed_torque(cls, nominal, q, dq, ddq_ref, dz, s):
        """The output of a law u = `computed_torque`(nominal, q, q̇, q̈_ref), q̈_ref kept."""
        return cls(computed_torque(nominal, q, dq, ddq_ref), dz, s, ddq_ref)


class AbstractController(eqx.Module):
    """Interface of every controller."""

    @abc.abstractmethod
    def init_state(self, n: int):
        """Initial controller state z(0) for n joints (a pytree of arrays)."""

    @abc.abstractmethod
    def __call__(self, t, q, dq, z, ref, nominal) -> ControlOutput:
        """Control law. ``ref`` = (q_d, q̇_d, q̈_d); ``nominal`` is the plant model known to the controller."""

    def xi_hat(self, z):
        """Current bound estimates (Ξ̂1, Ξ̂2, Ξ̂3), or the fixed Ξ, or zeros."""
        return jnp.zeros(3)

    def prepared(self):
        """The same law with what depends on the gains alone computed once: `rollout` calls it
        before the time loop, so that it is not recomputed at every right-hand side (default: self)."""
        return self

    def xi_bound(self):
        """The (Ξ1, Ξ2, Ξ3) against which Assumption 1 (eq. 9) is checked."""
        return jnp.asarray(DEFAULT_XI)


def computed_torque(nominal, q, dq, ddq_ref):
    """u = C0 q̇ + G0 + M0 q̈_ref: the torque for which the nominal model gives q̈ = q̈_ref.

    Equivalent to −M0(Ω + v) of eqs. 18 and 31 with q̈_ref = q̈_d − v and
    Ω = −M0⁻¹(C0 q̇ + G0) − q̈_d (eq. 7), without forming M0⁻¹: the nominal model's inverse
    dynamics (for a rigid-body chain one RNEA pass, without M0).
    """
    return nominal.inverse_dynamics(q, dq, ddq_ref)


def _bound(xi, q, dq):
    """Ξ1 + Ξ2 ‖q‖ + Ξ3 ‖q̇‖² (eq. 9)."""
    xi1, xi2, xi3 = jnp.unstack(xi)
    return xi1 + xi2 * safe_norm(q) + xi3 * jnp.sum(dq * dq)


def adaptation_rates(s, q, dq, lam):
    """dΞ̂/dt = (‖s‖/λ1, ‖q‖‖s‖/λ2, ‖q̇‖²‖s‖/λ3) (eq. 32)."""
    ns = safe_norm(s)
    return jnp.stack([ns, safe_norm(q) * ns, jnp.sum(dq * dq) * ns]) / jnp.stack(lam)


class AbstractFixedTimeSMC(AbstractController):
    """Surface (eq. 8) and fixed-time reaching-law gains shared by FxNTSM and AFxNTSM.

    ``phi`` > 0 replaces sign(s) by s / (|s| + φ) (boundary layer, SPEC §3);
    φ = 0, the default, is the exact law. ``grad_floor`` δ > 0 changes only
    derivatives: |e_i|, |s_i| ≤ δ pass none through the fractional powers, whose
    derivatives ∝ |e|^{η1−2}, |s|^{γ10−1} are unbounded at 0 (`safe_log_abs`);
    the tuner trains the exact law with this surrogate gradient (SPEC §8).
    """

    theta1: jnp.ndarray = array_field()
    theta2: jnp.ndarray = array_field()
    eta1: jnp.ndarray = array_field()
    eta2: jnp.ndarray = array_field()
    gamma1: jnp.ndarray = array_field()
    gamma2: jnp.ndarray = array_field()
    gamma10: jnp.ndarray = array_field()
    gamma20: jnp.ndarray = array_field()

    def __check_init__(self):
        self.surface  # validates θ1, θ2, η1, η2
        positive("gamma1", self.gamma1)
        positive("gamma2", self.gamma2)
        in_unit_interval("gamma10", self.gamma10)
        above_one("gamma20", self.gamma20)

    @property
    def surface(self) -> FixedTimeSurface:
        return FixedTimeSurface(self.theta1, self.theta2, self.eta1, self.eta2)

    def law(self, K, phi, q, dq, ref):
        """u = −M0 (Ω + θ1 Π ė + θ2 η2 |e|^{η2−1} ė + K sign(s)
        + γ1 sig^{γ10}(s) + γ2 sig^{γ20}(s)) (eqs. 17–19 and 31) as u = `computed_torque`(nominal, q,
        q̇, q̈_ref); returns (q̈_ref, s)."""
        qd, dqd, ddqd = ref
        s, ds_minus_dde = self.surface(q - qd, dq - dqd, self.grad_floor)
        la = safe_log_abs(s, self.grad_floor)  # one log|s| for both powers
        powers = self.gamma1 * abs_pow(s, self.gamma10, la) + self.gamma2 * abs_pow(s, self.gamma20, la)
        v = ds_minus_dde + K * sign(s, phi) + powers * jnp.sign(s)
        return ddqd - v, s


class FxNTSM(AbstractFixedTimeSMC):
    """Fixed-time NTSM with known bounds Ξ1, Ξ2, Ξ3 ≥ 0 (eqs. 17–19)."""

    Xi1: jnp.ndarray = array_field()
    Xi2: jnp.ndarray = array_field()
    Xi3: jnp.ndarray = array_field()
    phi: jnp.ndarray = array_field(default=0.0)
    grad_floor: jnp.ndarray = array_field(default=0.0)

    def __check_init__(self):
        for name in ("Xi1", "Xi2", "Xi3", "phi", "grad_floor"):
            check(name, getattr(self, name), lambda v: v >= 0, f"{name} >= 0")

    def init_state(self, n):
        return jnp.zeros(0)

    def __call__(self, t, q, dq, z, ref, nominal):
        ddq_ref, s = self.law(_bound(self.xi_bound(), q, dq), self.phi, q, dq, ref)
        return ControlOutput.computed_torque(nominal, q, dq, ddq_ref, z, s)

    def xi_hat(self, z):
        return self.xi_bound()

    def xi_bound(self):
        return jnp.stack([self.Xi1, self.Xi2, self.Xi3])


class AFxNTSM(AbstractFixedTimeSMC):
    """Adaptive FxNTSM (eqs. 30–32): Ξ̂ replaces Ξ, with z = Ξ̂, Ξ̂(0) = 0 and

    dΞ̂1/dt = ‖s‖/λ1, dΞ̂2/dt = ‖q‖‖s‖/λ2, dΞ̂3/dt = ‖q̇‖²‖s‖/λ3 (eq. 32).
    """

    lambda1: jnp.ndarray = array_field()
    lambda2: jnp.ndarray = array_field()
    lambda3: jnp.ndarray = array_field()
    phi: jnp.ndarray = array_field(default=0.0)
    grad_floor: jnp.ndarray = array_field(default=0.0)

    def __check_init__(self):
        for name in ("lambda1", "lambda2", "lambda3"):
            positive(name, getattr(self, name))
        for name in ("phi", "grad_floor"):
            check(name, getattr(self, name), lambda v: v >= 0, f"{name} >= 0")

    def init_state(self, n):
        return jnp.zeros(3)

    def __call__(self, t, q, dq, z, ref, nominal):
        ddq_ref, s = self.law(_bound(z, q, dq), self.phi, q, dq, ref)
        dz = adaptation_rates(s, q, dq, (self.lambda1, self.lambda2, self.lambda3))
        return ControlOutput.computed_torque(nominal, q, dq, ddq_ref, dz, s)

    def xi_hat(self, z):
        return z


class NTSM(AbstractController):
    """Finite-time non-singular terminal SMC, the single-power contrast baseline.

    s = ė + θ1 sig^{η1}(e), 0 < η1 < 1 (eq. 8 with θ2 = 0), and the
    finite-time reaching law K sign(s) + γ1 sig^{γ10}(s) with K = Ξ1 + Ξ2‖q‖
    + Ξ3‖q̇‖²: u = −M0 (Ω + θ1 Π(e) ė + K sign(s) + γ1 sig^{γ10}(s)). Its
    settling time grows without bound with |e(0)| (no fixed-time property).
    """

    theta1: jnp.ndarray = array_field()
    eta1: jnp.ndarray = array_field()
    gamma1: jnp.ndarray = array_field()
    gamma10: jnp.ndarray = array_field()
    Xi1: jnp.ndarray = array_field()
    Xi2: jnp.ndarray = array_field()
    Xi3: jnp.ndarray = array_field()
    phi: jnp.ndarray = array_field(default=0.0)

    def __check_init__(self):
        positive("theta1", self.theta1)
        in_unit_interval("eta1", self.eta1)
        positive("gamma1", self.gamma1)
        in_unit_interval("gamma10", self.gamma10)
        for name in ("Xi1", "Xi2", "Xi3", "phi"):
            check(name, getattr(self, name), lambda v: v >= 0, f"{name} >= 0")

    def init_state(self, n):
        return jnp.zeros(0)

    def __call__(self, t, q, dq, z, ref, nominal):
        qd, dqd, ddqd = ref
        e, de = q - qd, dq - dqd
        la = safe_log_abs(e)
        p1 = abs_pow(e, self.eta1 - 1, la)
        s = de + self.theta1 * p1 * e
        K = _bound(self.xi_bound(), q, dq)
        v = self.theta1 * self.eta1 * p1 * de + K * sign(s, self.phi) + self.gamma1 * abs_pow(s, self.gamma10) * jnp.sign(s)
        return ControlOutput.computed_torque(nominal, q, dq, ddqd - v, z, s)

    def xi_hat(self, z):
        return self.xi_bound()

    def xi_bound(self):
        return jnp.stack([self.Xi1, self.Xi2, self.Xi3])


class CTC(AbstractController):
    """Computed-torque PD baseline on the nominal model: u = C0 q̇ + G0 + M0 (q̈_d − Kd ė − Kp e).

    Its "sliding variable" is reported as s = ė + (Kp/Kd) e.
    """

    Kp: jnp.ndarray = array_field()
    Kd: jnp.ndarray = array_field()

    def __check_init__(self):
        positive("Kp", self.Kp)
        positive("Kd", self.Kd)

    def init_state(self, n):
        return jnp.zeros(0)

    def __call__(self, t, q, dq, z, ref, nominal):
        qd, dqd, ddqd = ref
        e, de = q - qd, dq - dqd
        ddq_ref = ddqd - self.Kd * de - self.Kp * e
        return ControlOutput.computed_torque(nominal, q, dq, ddq_ref, z, de + (self.Kp / self.Kd) * e)
