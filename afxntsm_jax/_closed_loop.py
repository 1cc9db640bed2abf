"""The closed loop of Figure 1: reference → controller → fault → plant (eqs. 1, 7)."""

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp

from ._actuation import Actuation
from ._controllers import AbstractController, ControlOutput
from ._faults import ActuatorFault
from ._modal import materialise
from ._numerics import safe_norm
from ._plant import TwoLinkArm
from ._reference import AbstractReference, Disturbance, paper_reference


class Outputs(NamedTuple):
    """Signals observed at one time (all (n,) unless noted)."""

    q_d: jnp.ndarray
    e: jnp.ndarray  # q − q_d, rad
    s: jnp.ndarray  # sliding variable
    u: jnp.ndarray  # applied control torque sat(u), N·m (held between samples under digital control)
    xi_hat: jnp.ndarray  # (3,) Ξ̂ (or the fixed Ξ)
    a1_margin: jnp.ndarray  # () Ξ1 + Ξ2‖q‖ + Ξ3‖q̇‖² − ‖Ξ̃‖ (eq. 9); ≥ 0 iff Assumption 1 holds
    saturated: jnp.ndarray  # 1.0 on joints whose commanded |u| reaches the torque limit, else 0.0
    overshoot: jnp.ndarray  # max(|u| − limit, 0) / limit of the commanded u (0 where unlimited)


class ClosedLoop(eqx.Module):
    """Plant constants, controller gains and scenario; the state y = (q, q̇, z).

    ``plant`` is the true ("simulated") arm, ``nominal`` the model the
    controller knows (M0, C0, G0). ``actuation`` (SPEC §11; default ``None``: the
    paper's ideal loop) saturates the torque, adds friction to the true plant and
    samples the law (the rollout holds its output, see `evaluate`). The vector field
    is a plain ``(t, y, args)``.
    """

    plant: TwoLinkArm
    nominal: TwoLinkArm
    controller: AbstractController
    fault: ActuatorFault
    disturbance: Disturbance
    reference: AbstractReference = paper_reference()
    actuation: Actuation | None = None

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
        if self.actuation is not None and self.actuation.n != n:
            raise ValueError(f"actuation must have {n} entries per joint, got {self.actuation.n}")

    @property
    def n(self) -> int:
        return self.plant.n

    def initial_state(self, q0, dq0):
        return (q0, dq0, self.controller.init_state(self.n))

    def control(self, t, q, dq, z) -> ControlOutput:
        """The control law at (t, q, q̇, z) with the reference at t: (u, ż, s), ż as arrays."""
        u, dz, s, _ = self.controller(t, q, dq, z, self.reference(t), self.nominal)
        return ControlOutput(u, materialise(dz, z), s)  # held: q̈_ref is of the sampled state

    def evaluate(self, t, y, held: ControlOutput | None = None, noise=None, modal=False):
        """Returns (dy/dt, Outputs) at (t, y): eq. 1 closed by the control law.

        ``held``: the law's output of the last sample (digital control), else the law is
        evaluated at (t, y), on the measurement q + δq, q̇ + δq̇ when ``noise`` = (δq, δq̇).
        The actuator applies sat(u); the fault acts on it; friction opposes q̇ (SPEC §11).
        ``modal``: ż may hold `ModalRate`s (and z `ModalStage`s), for `explicit_rk_step`.
        """
        q, dq, z = y
        ref = self.reference(t)
        if held is None:
            qm, dqm = (q, dq) if noise is None else (q + noise[0], dq + noise[1])
            u, dz, s, ddq_ref = self.controller(t, qm, dqm, z, ref, self.nominal)
            dz = dz if modal else materialise(dz, z)
        else:
            u, dz, s, ddq_ref = held
        act = self.actuation
        saturated = jnp.zeros_like(u) if act is None else act.saturated(u)
        overshoot = jnp.zeros_like(u) if act is None else act.overshoot(u)
        u = u if act is None else act.saturate(u)
        tau = u + self.disturbance(t) + self.fault(t, q, dq, u)
        if act is not None:
            tau = tau - act.friction(dq)
        ddq = self.plant.forward_dynamics(q, dq, tau)
        # Ξ̃ = q̈ − q̈_d − M0⁻¹u − Ω = q̈ − M0⁻¹(u − C0 q̇ − G0) (eq. 7): the nominal model's q̈ under u,
        # which is the law's q̈_ref where u is its computed torque at (q, q̇) as applied (no solve).
        as_applied = held is None and noise is None and act is None and ddq_ref is not None
        xi_tilde = ddq - (ddq_ref if as_applied else self.nominal.forward_dynamics(q, dq, u))
        xi = self.controller.xi_bound().astype(q.dtype)
        margin = xi[0] + xi[1] * safe_norm(q) + xi[2] * jnp.sum(dq * dq) - safe_norm(xi_tilde)
        out = Outputs(ref[0], q - ref[0], s, u, self.controller.xi_hat(z).astype(q.dtype), margin, saturated,
                      overshoot)
        return (dq, ddq, dz), out

    def vector_field(self, t, y, args=None):
        return self.evaluate(t, y)[0]
