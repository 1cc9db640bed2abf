"""Default n-joint scenario: reference, initial state and closed loop for `NLinkArm` (§6 generalised).

For n = 2 everything here is the paper's Case 2 (§6), built on the autodiff arm:

- reference: per joint q_d,i(t) = a_i + b_i e^{−t} + c_i e^{−4t}; joint 1 is the
  paper's joint 1, (1.45, −1.4, 0.6); joints i ≥ 2 follow the paper's joint 2,
  (1.25, 1, −0.5), with the sign (−1)^i (joints 2, 4, … as printed, joints 3,
  5, … mirrored), so that the arm zig-zags instead of curling up;
- q(0) = (1, 1.5, −1.5, 1.5, …) rad (the same alternation), q̇(0) = 0: every
  joint starts with the initial error of the paper's joint 1 or 2 (±0.35 or
  ∓0.25 rad);
- true arm: `nlink_plant` (link 1 the paper's link 1, links 2…n its link 2);
  nominal arm: masses / 1.25 (the §6 ratio); T_d,i(t) = 1 − e^{−t} N·m on
  every joint;
- controller: AFxNTSM with the paper's gains (§6; every gain is a scalar
  shared by the joints, so none depends on n); fault: F_2 = 0.7 u_2 from
  t_f = 2 s, abrupt (the Case-2 fault).

The paper's gains were checked unchanged on 10 s runs (RK4, dt = 1e-3 s):
N = 3 settles (max |e_i| ≤ 1e-3 rad) at 0.46 s and stays there through the
fault; N = 6 settles at 0.46 s without a fault, but with the joint-2 gain
fault its error stays bounded without converging (max |e_2| 6e-3 rad on
[2, 3] s, 8e-3 rad on [8, 10] s). The actuator gain fault enters as
M⁻¹(I + F)M0, whose symmetric part is indefinite for N ≥ 3 (min eigenvalue
−11 for N = 6 at q_d(5 s)), so the element-wise sign(s) law cannot reject it
fully; larger γ1 = γ2 = 200 shrinks the residual to 1.4e-3 rad, faster
adaptation (λ = 2) diverges. The defaults stay the paper's.
"""

import jax.numpy as jnp
import numpy as np

from ._closed_loop import ClosedLoop
from ._faults import gain_fault
from ._nlink import PAPER_MASS_RATIO, default_links, nlink_plant
from ._presets import PAPER_DQ0, PAPER_Q0, make_controller, paper_system
from ._reference import Disturbance, ExponentialReference


def _signs(n):
    """(1, 1, −1, 1, −1, …): joint 1 and 2 as printed, then alternating."""
    return np.array([1.0] + [(-1.0) ** i for i in range(2, n + 1)])


def nlink_reference(n: int) -> ExponentialReference:
    """The default n-joint q_d (module docstring); n = 2 is the §6 q_d."""
    default_links(n)  # validates n
    s = _signs(n)
    coef = np.array([(1.45, -1.4, 0.6)] + [(1.25, 1.0, -0.5)] * (n - 1)) * s[:, None]
    return ExponentialReference(*coef.T)


def nlink_q0(n: int) -> tuple:
    """Default q(0) = (1, 1.5, −1.5, 1.5, …) rad; n = 2 is the §6 q(0)."""
    default_links(n)
    return tuple(float(x) for x in np.r_[PAPER_Q0[0], np.full(n - 1, PAPER_Q0[1])] * _signs(n))


def nlink_dq0(n: int) -> tuple:
    """Default q̇(0) = 0 rad/s."""
    default_links(n)
    return (PAPER_DQ0[0],) * n


def nlink_system(n: int, controller=None, fault=None, *, mass_ratio=PAPER_MASS_RATIO, reference=None,
                 disturbance=None, g: float = 9.8, **links) -> ClosedLoop:
    """The default n-link closed loop (module docstring).

    ``controller`` (default AFxNTSM, paper gains), ``fault`` (default F_2 = 0.7 u_2
    from 2 s), ``reference`` (default `nlink_reference`), ``disturbance``
    (amplitudes (n,), default 1 N·m per joint) override the defaults; ``links``
    (m, l, r, J, length n; ``m`` the true masses) override the arm (`nlink_plant`).
    """
    plant = nlink_plant(n, mass_ratio=mass_ratio, g=g, **links)
    nominal = nlink_plant(n, nominal=True, mass_ratio=mass_ratio, g=g, **links)
    if controller is None:
        controller = make_controller("afxntsm")
    if fault is None:
        fault = gain_fault(joint=1, gain=0.7, t_f=2.0, n=n)
    if reference is None:
        reference = nlink_reference(n)
    amp = jnp.ones(n) if disturbance is None else jnp.asarray(disturbance, float)
    for name, got in (("fault", jnp.shape(fault.gain)), ("reference", (reference(jnp.zeros(()))[0].shape)),
                      ("disturbance", jnp.shape(amp))):
        if got != (n,):
            raise ValueError(f"{name} must be for {n} joints, got shape {got}")
    return ClosedLoop(plant=plant, nominal=nominal, controller=controller, fault=fault,
                      disturbance=Disturbance(amp), reference=reference)


def arm_system(n: int, controller=None, fault=None) -> ClosedLoop:
    """The default closed loop for an n-joint arm: the §6 Case-2 loop on the closed-form
    `TwoLinkArm` for n = 2, `nlink_system` (autodiff arm) for n > 2."""
    if n == 2:
        return paper_system(2, controller, fault=fault)
    return nlink_system(n, controller, fault)
