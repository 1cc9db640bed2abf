"""The closed loop of Figure 1: reference → controller → fault → plant (eqs. 1, 7)."""

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp

from ._controllers import AbstractController
from ._faults import ActuatorFault
from ._numerics import safe_norm, solve_small
from ._plant import TwoLinkArm
from ._reference import Disturbance, ExponentialReference, paper_reference


class Outputs(NamedTuple):
    """Signals observed at one time (all (n,) unless noted)."""

    q_d: jnp.ndarray
    e: jnp.ndarray  # q − q_d, rad
    s: jnp.ndarray  # sliding variable
    u: jnp.ndarray  # control torque, N·m
    xi_hat: jnp.ndarray  # (3,) Ξ̂ (or the fixed Ξ)
    a1_margin: jnp.ndarray  # () Ξ1 + Ξ2‖q‖ + Ξ3‖q̇‖² − ‖Ξ̃‖ (eq. 9); ≥ 0 iff Assumption 1 holds


class ClosedLoop(eqx.Module):
    """Plant constants, controller gains and scenario; the state y = (q, q̇, z).

    ``plant`` is the true ("simulated") arm, ``nominal`` the model the
    controller knows (M0, C0, G0). The vector field is a plain ``(t, y, args)``.
    """

    plant: TwoLinkArm
    nominal: TwoLinkArm
    controller: AbstractController
    fault: ActuatorFault
    disturbance: Disturbance
    reference: ExponentialReference = paper_reference()

    def __check_init__(self):
        n = self.plant.n
        if self.nominal.n != n or self.reference.n != n:
            raise ValueError(f"plant, nominal model and reference must have the same number of joints, got "
                             f"{n}, {self.nominal.n}, {self.reference.n}")
        for name in ("zeta", "gain", "bias"):
            if jnp.shape(getattr(self.fault, name))[-1:] != (n,):
                raise ValueError(f"fault_{name} must have {n} entries (one per joint), got shape "
                                 f"{jnp.shape(getattr(self.fault, name))}")
        if jnp.shape(self.disturbance.amplitude)[-1:] not in ((n,), ()):
            raise ValueError(f"disturbance must have {n} entries (one per joint), got shape "
                             f"{jnp.shape(self.disturbance.amplitude)}")

    @property
    def n(self) -> int:
        return self.plant.n

    def initial_state(self, q0, dq0):
        return (q0, dq0, self.controller.init_state(self.n))

    def evaluate(self, t, y):
        """Returns (dy/dt, Outputs) at (t, y): eq. 1 closed by the control law."""
        q, dq, z = y
        ref = self.reference(t)
        u, dz, s = self.controller(t, q, dq, z, ref, self.nominal)
        tau = u + self.disturbance(t) + self.fault(t, q, dq, u)
        ddq = self.plant.forward_dynamics(q, dq, tau)
        # Ξ̃ = q̈ − q̈_d − M0⁻¹u − Ω = q̈ − M0⁻¹(u − C0 q̇ − G0) (eq. 7).
        nom = self.nominal
        xi_tilde = ddq - solve_small(nom.M(q), u - nom.Cqdot(q, dq) - nom.G(q))
        xi = self.controller.xi_bound().astype(q.dtype)
        margin = xi[0] + xi[1] * safe_norm(q) + xi[2] * jnp.sum(dq * dq) - safe_norm(xi_tilde)
        out = Outputs(ref[0], q - ref[0], s, u, self.controller.xi_hat(z).astype(q.dtype), margin)
        return (dq, ddq, dz), out

    def vector_field(self, t, y, args=None):
        return self.evaluate(t, y)[0]
