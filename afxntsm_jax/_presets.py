"""The paper's scenarios and gains (§6, SPEC §1–§3), and gain overrides by name (SPEC §9)."""

import dataclasses

import jax.numpy as jnp
import numpy as np

from ._closed_loop import ClosedLoop
from ._controllers import CTC, DEFAULT_XI, NTSM, AFxNTSM, FxNTSM
from ._afontsm import AFONTSM
from ._faults import gain_fault, no_fault
from ._plant import paper_plant
from ._reference import Disturbance

#: Surface and reaching-law gains of §6.1, shared by FxNTSM and AFxNTSM.
PAPER_GAINS = dict(theta1=6.0, theta2=1.0, eta1=0.8, eta2=1.5,
                   gamma1=50.0, gamma2=50.0, gamma10=0.65, gamma20=1.5)
#: Adaptation gains of §6.2 (eq. 32).
PAPER_LAMBDA = dict(lambda1=20.0, lambda2=20.0, lambda3=20.0)
#: Gains that may take one value per joint (the surface and reaching-law gains; the adaptation gains
#: λ and bounds Ξ are shared, since Ξ̂ are three scalars, eq. 32).
PER_JOINT_GAINS = ("theta1", "theta2", "eta1", "eta2", "gamma1", "gamma2", "gamma10", "gamma20",
                   "k1", "beta", "k_s", "Kp", "Kd")
#: Initial state of §6.
PAPER_Q0 = (1.0, 1.5)
PAPER_DQ0 = (0.0, 0.0)

CONTROLLERS = {
    "fxntsm": lambda: FxNTSM(**PAPER_GAINS, Xi1=DEFAULT_XI[0], Xi2=DEFAULT_XI[1], Xi3=DEFAULT_XI[2]),
    "afxntsm": lambda: AFxNTSM(**PAPER_GAINS, **PAPER_LAMBDA),
    # Contrast baselines: the single-power (finite-time) halves of the paper's gains,
    # and a critically damped computed-torque PD with the same linear rate θ1.
    "ntsm": lambda: NTSM(theta1=PAPER_GAINS["theta1"], eta1=PAPER_GAINS["eta1"],
                         gamma1=PAPER_GAINS["gamma1"], gamma10=PAPER_GAINS["gamma10"],
                         Xi1=DEFAULT_XI[0], Xi2=DEFAULT_XI[1], Xi3=DEFAULT_XI[2]),
    "ctc": lambda: CTC(Kp=36.0, Kd=12.0),
    # The paper's fractional-order comparison (SPEC §3), gains "fairly selected" against
    # AFxNTSM: k1 = θ1, β = η1, k_s = γ1, the same λ; α = 0.9.
    "afontsm": lambda: AFONTSM(k1=6.0, beta=0.8, alpha=0.9, k_s=50.0, **PAPER_LAMBDA),
}


def gain_names(controller) -> list[str]:
    """The gains of ``controller`` settable by name (its array fields)."""
    return [f.name for f in dataclasses.fields(controller)]


def gains(controller) -> dict:
    """{name: float, or a list for a per-joint gain} of every gain of ``controller``."""
    return {k: float(v) if np.ndim(v) == 0 else np.asarray(v).tolist()
            for k, v in ((k, getattr(controller, k)) for k in gain_names(controller))}


def make_controller(name: str, **overrides):
    """Controller ``name`` with the paper's gains, then ``overrides`` (validated, naming the gain)."""
    try:
        ctor = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; choose from {', '.join(CONTROLLERS)}") from None
    return set_gains(ctor(), **overrides)


def set_gains(controller, **overrides):
    """A copy of ``controller`` with gains replaced (a number, or one value per joint for the gains of
    `PER_JOINT_GAINS`); rebuilt, so admissibility is re-checked."""
    known = gain_names(controller)
    for k in overrides:
        if k not in known:
            raise ValueError(
                f"unknown gain {k!r} for {type(controller).__name__}; known: {', '.join(known)}"
            )
    return dataclasses.replace(controller, **{k: jnp.asarray(v, float) if np.ndim(v) else float(v)
                                              for k, v in overrides.items()})


def paper_system(case: int = 2, controller=None, *, fault=None, paper_literal: bool = False) -> ClosedLoop:
    """The §6 closed loop: true arm (0.5, 1.5) kg, nominal (0.4, 1.2) kg, T_d = (1 − e^{−t})(1, 1).

    Case 1: FxNTSM, no fault. Case 2: AFxNTSM, fault F = (0, 0.7 u2) from
    t_f = 2 s, abrupt (SPEC §2). ``controller`` and ``fault`` override the case's.
    """
    if case not in (1, 2):
        raise ValueError(f"case must be 1 or 2, got {case}")
    if controller is None:
        controller = make_controller("fxntsm" if case == 1 else "afxntsm")
    if fault is None:
        fault = no_fault(2) if case == 1 else gain_fault(joint=1, gain=0.7, t_f=2.0)
    return ClosedLoop(
        plant=paper_plant(paper_literal=paper_literal),
        nominal=paper_plant(nominal=True, paper_literal=paper_literal),
        controller=controller,
        fault=fault,
        disturbance=Disturbance(jnp.ones(2)),
    )
