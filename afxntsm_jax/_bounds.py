"""Fixed-time settling bounds: T1 (eq. 16), T2 (eq. 28), T10 (eq. 29), T20 (eq. 43), and the
exact least upper bound T* (SPEC §6).

All functions are pure `jax.numpy` (differentiable in every gain, vmappable). Concrete
inadmissible gains raise ValueError naming the gain; traced values are not checked (they
were checked where the controller was built, as everywhere in this package).

Two families of bounds, both for the model scalar system ẋ = −a sig^p(x) − b sig^q(x),
a, b > 0, 0 < p < 1 < q:

- `lemma1_bound`: Lemma 1 (eq. 11), T ≤ 1/(a(1 − p)) + 1/(b(q − 1)) for
  V̇ ≤ −a V^p − b V^q. The paper applies it to V = ½‖x‖², which gives T1, T2, T10, T20.
- `tight_bound`: T* = sup over x0 of the settling time of ẋ = −a sig^p(x) − b sig^q(x),
  in closed form (Aldana-López, Gómez-Gutiérrez et al., IJRNC 2019). Per joint, the
  sliding phase (eq. 12) is exactly this system (a = θ1, p = η1, b = θ2, q = η2); under
  Assumption 1 the reaching phase is dominated by it joint by joint (a = γ1, p = γ10,
  b = γ2, q = γ20; the K sign(s) term only helps), so T10_tight = T1_tight + T2_tight
  bounds the settling time too.

Per-joint gains (arrays of n, SPEC §13): both laws act joint by joint (eq. 12, and the reaching
law under Assumption 1), so the scalar argument holds for each joint with its own gains
(Lemma 1 on V_i = ½ x_i² gives the same formulas). `per_joint_bounds` gives each joint's bounds,
the others the arm's: the largest over the joints (T10 = max_i (T1_i + T2_i) ≤ T1 + T2). With
shared gains every joint has the same bound, the paper's. T20 (eq. 43) rests on one Lyapunov
function of the whole arm (the adaptation couples the joints): with per-joint γ1, γ2 it holds
with their smallest values; per-joint γ10, γ20 are refused there.
"""

import jax.numpy as jnp
import jax.scipy.special as jss

from ._checks import check, in_unit_interval, positive, above_one
from ._controllers import AbstractFixedTimeSMC
from ._sliding import FixedTimeSurface


def _check_scalar_law(a, p, b, q):
    positive("a", a)
    in_unit_interval("p", p)
    positive("b", b)
    above_one("q", q)


def lemma1_bound(a, p, b, q):
    """Lemma 1 (eq. 11): T ≤ 1/(a(1 − p)) + 1/(b(q − 1)) when V̇ ≤ −a V^p − b V^q,
    a, b > 0, 0 < p < 1 < q. Time in the units of 1/a."""
    _check_scalar_law(a, p, b, q)
    return 1 / (a * (1 - p)) + 1 / (b * (q - 1))


def tight_bound(a, p, b, q):
    """T* = π / ((q − p) sin(π(1 − p)/(q − p))) · a^{−(q−1)/(q−p)} · b^{−(1−p)/(q−p)}: the
    least upper bound over x0 of the settling time of ẋ = −a sig^p(x) − b sig^q(x)
    (= ∫₀^∞ dx/(a x^p + b x^q); SPEC §6)."""
    _check_scalar_law(a, p, b, q)
    r = q - p
    alpha = (1 - p) / r
    return jnp.pi / (r * jnp.sin(jnp.pi * alpha)) * a ** (-(q - 1) / r) * b ** (-alpha)


def scalar_settling_time(a, p, b, q, x0):
    """Exact settling time T(x0) = ∫₀^{|x0|} dx/(a x^p + b x^q) of ẋ = −a sig^p(x) − b sig^q(x).

    Closed form: T(x0) = T* · I_z(α, 1 − α), α = (1 − p)/(q − p), z = y/(1 + y),
    y = (b/a)|x0|^{q−p}, with I the regularized incomplete beta function; T(x0) ↑ T*
    as |x0| → ∞. Element-wise in x0; differentiable in x0.
    """
    _check_scalar_law(a, p, b, q)
    r = q - p
    alpha = (1 - p) / r
    y = (b / a) * jnp.abs(x0) ** r
    return tight_bound(a, p, b, q) * jss.betainc(alpha, 1 - alpha, y / (1 + y))


def finite_time_settling(a, p, x0):
    """Settling time |x0|^{1−p}/(a(1 − p)) of the finite-time law ẋ = −a sig^p(x) (the
    NTSM sliding phase, θ2 = 0): it grows without bound with |x0|."""
    positive("a", a)
    in_unit_interval("p", p)
    return jnp.abs(x0) ** (1 - p) / (a * (1 - p))


def _surface(ctrl) -> FixedTimeSurface:
    if isinstance(ctrl, FixedTimeSurface):
        s = ctrl
    elif isinstance(ctrl, AbstractFixedTimeSMC):
        s = FixedTimeSurface(ctrl.theta1, ctrl.theta2, ctrl.eta1, ctrl.eta2)  # re-validates
    else:
        raise TypeError(
            f"fixed-time bounds need an FxNTSM or AFxNTSM controller (or a FixedTimeSurface), "
            f"got {type(ctrl).__name__}"
        )
    return s


def _reaching(ctrl: AbstractFixedTimeSMC):
    if not isinstance(ctrl, AbstractFixedTimeSMC):
        raise TypeError(f"fixed-time bounds need an FxNTSM or AFxNTSM controller, got {type(ctrl).__name__}")
    positive("gamma1", ctrl.gamma1)
    positive("gamma2", ctrl.gamma2)
    in_unit_interval("gamma10", ctrl.gamma10)
    above_one("gamma20", ctrl.gamma20)
    return ctrl.gamma1, ctrl.gamma10, ctrl.gamma2, ctrl.gamma20


def _lemma1_on_half_square(a, p, b, q, scale=1.0):
    """Lemma 1 applied to V = ½ x² for ẋ = −a sig^p(x) − b sig^q(x) (eqs. 15, 27):
    V̇ ≤ −2^{(p+1)/2} a V^{(p+1)/2} − 2^{(q+1)/2} b V^{(q+1)/2}; ``scale`` multiplies both
    gains (eq. 41's (1 − Φ/V_a)^{·} factors enter through a and b). The gains were checked
    (and named) by the caller; the factors 2^{·} scale^{·} divide the terms rather than multiply
    a and b, so that huge admissible gains give a small bound instead of overflowing."""
    pv, qv = (p + 1) / 2, (q + 1) / 2
    return (2.0**-pv * scale**-pv) / (a * (1 - pv)) + (2.0**-qv * scale**-qv) / (b * (qv - 1))


def _T1(ctrl):
    s = _surface(ctrl)
    return _lemma1_on_half_square(s.theta1, s.eta1, s.theta2, s.eta2)


def _T2(ctrl):
    return _lemma1_on_half_square(*_reaching(ctrl))


def _T1_tight(ctrl):
    s = _surface(ctrl)
    return tight_bound(s.theta1, s.eta1, s.theta2, s.eta2)


def _T2_tight(ctrl):
    return tight_bound(*_reaching(ctrl))


def per_joint_bounds(ctrl) -> dict:
    """{"T1", "T2", "T10", "T1_tight", "T2_tight", "T10_tight"}, each joint's (shape of the gains:
    () for shared gains, (n,) for per-joint ones), s."""
    t1, t2, t1_tight, t2_tight = _T1(ctrl), _T2(ctrl), _T1_tight(ctrl), _T2_tight(ctrl)
    return dict(T1=t1, T2=t2, T10=t1 + t2, T1_tight=t1_tight, T2_tight=t2_tight, T10_tight=t1_tight + t2_tight)


def T1(ctrl):
    """Sliding-phase bound (eq. 16), s:
    T1 = √2 / (2^{η1/2} θ1 (1 − η1)) + √2 / (2^{η2/2} θ2 (η2 − 1)) (the largest over the joints)."""
    return jnp.max(_T1(ctrl))


def T2(ctrl):
    """Reaching-phase bound (eq. 28), s: T2 = 1/(2^{(γ10+1)/2} γ1 (1 − (γ10+1)/2))
    + 1/(2^{(γ20+1)/2} γ2 ((γ20+1)/2 − 1)) (the largest over the joints)."""
    return jnp.max(_T2(ctrl))


def T10(ctrl):
    """Fixed settling-time bound of FxNTSM, T10 = T1 + T2 (eq. 29; max_i (T1_i + T2_i) per joint), s."""
    return jnp.max(_T1(ctrl) + _T2(ctrl))


def T20(ctrl, ratio):
    """AFxNTSM bound (eq. 43) as a function of the ratio Φ/V_a (eqs. 33, 40), s:

    T20 = 2/(σ1(1 − γ10)) + 2/(σ2(γ20 − 1)) + T1, σ1 = 2^{(γ10+1)/2} γ1 (1 − Φ/V_a)^{(γ10+1)/2},
    σ2 = 2^{(γ20+1)/2} γ2 (1 − Φ/V_a)^{(γ20+1)/2} (eqs. 42–43); per-joint γ1, γ2 enter by their
    smallest values, γ10 and γ20 must be shared (module docstring).

    Φ/V_a ∈ [0, 1) is a property of the state, not of the gains: T20 equals T10 at 0 (shared gains) and
    diverges as Φ/V_a → 1 (i.e. as s → 0 with an adaptation error left), so eq. 43 is
    not a fixed time unless Φ/V_a is bounded away from 1. Element-wise in ``ratio``.
    """
    check("ratio", ratio, lambda v: (v >= 0) & (v < 1), "0 <= ratio = Phi/V_a < 1")
    a, p, b, q = _reaching(ctrl)
    for name, v in (("gamma10", p), ("gamma20", q)):
        if jnp.ndim(v) > 0:
            raise ValueError(f"T20 (eq. 43) needs one {name} for the whole arm, got one per joint")
    return _lemma1_on_half_square(jnp.min(a), p, jnp.min(b), q, scale=1 - jnp.asarray(ratio)) + T1(ctrl)


def T1_tight(ctrl):
    """Least upper bound of the sliding-phase settling time, T*(θ1, η1, θ2, η2) (the largest over
    the joints), s."""
    return jnp.max(_T1_tight(ctrl))


def T2_tight(ctrl):
    """Least upper bound of the reaching time of ṡ = −γ1 sig^{γ10}(s) − γ2 sig^{γ20}(s) per
    joint, T*(γ1, γ10, γ2, γ20) (the largest over the joints), s: a bound on the reaching time
    under Assumption 1."""
    return jnp.max(_T2_tight(ctrl))


def T10_tight(ctrl):
    """T10_tight = T1_tight + T2_tight (max_i over the joints' sums), s: a settling-time bound
    tighter than T10 (eq. 29)."""
    return jnp.max(_T1_tight(ctrl) + _T2_tight(ctrl))


def fixed_time_bounds(ctrl) -> dict:
    """{"T1", "T2", "T10", "T1_tight", "T2_tight", "T10_tight"} of the arm (the largest over the
    joints of `per_joint_bounds`), as JAX scalars."""
    return {k: jnp.max(v) for k, v in per_joint_bounds(ctrl).items()}
