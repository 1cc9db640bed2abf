"""Serial rigid-body chains: M(q) by CRBA, C(q, q̇)q̇ and G(q) by RNEA, in JAX (SPEC §12).

`RigidBodyArm` has the interface of `TwoLinkArm` / `NLinkArm` (``n``, ``M``, ``C``,
``Cqdot``, ``G``, ``forward_dynamics``, energies), so every controller and
metric works on it; `afxntsm_jax._urdf.load_urdf` builds one from a URDF file.

Model. Bodies 1…n form one chain; body 0 is the fixed base. Joint i connects body
i−1 (its parent) to body i. The frame of body i is placed in the frame of body i−1
by the fixed joint placement (``joint_rotation[i]`` E_i, ``joint_translation[i]``
t_i: p_parent = E_i p_joint + t_i, as a URDF joint ``<origin>``) followed by the
joint motion about/along the unit ``axis[i]`` a_i (in the joint frame, which is the
body frame at q_i = 0):

- revolute:  R_i(q) = E_i Rot(a_i, q_i),  p_i(q) = t_i;
- prismatic: R_i(q) = E_i,                p_i(q) = t_i + E_i a_i q_i.

Body i carries ``mass[i]`` m_i (kg), its centre of mass ``com[i]`` c_i (m, body
frame) and ``inertia[i]`` Ī_i, its 3×3 rotational inertia about the centre of mass
in body-frame axes (kg·m²). Gravity ``g`` (m/s², base frame; default (0, 0, −9.81)).
Joint coordinates are rad (revolute) or m (prismatic); τ is N·m or N.

Spatial algebra (Featherstone, *Rigid Body Dynamics Algorithms*, 2008, ch. 2) as pairs
of 3-vectors, all expressed in base coordinates: motion m̂ = (ω, v_O) (v_O the velocity
of the body point passing through the base origin), force f̂ = (n_O, f). A spatial
inertia is held as (m, h, I_O) with h = m c⁰ the first moment and I_O = Ī⁰ + m(|c⁰|²1 −
c⁰c⁰ᵀ) the rotational inertia about the base origin (parallel axes); then
Î (ω, v) = (I_O ω + h × v, m v + ω × h). This form is linear in the inertial
parameters, so composite inertias are sums.

Algorithms: RNEA (Featherstone Table 5.1) for inverse dynamics τ = ID(q, q̇, q̈), with
gravity as a fictitious base acceleration a₀ = (0, −g); G(q) = ID(q, 0, 0) and
C(q, q̇)q̇ = ID(q, q̇, 0) − G(q) (computed as one RNEA with gravity off, the same
thing); CRBA (Table 6.2) for M(q); q̈ by a Cholesky solve of M q̈ = τ − ID(q, q̇, 0);
C(q, q̇) from the Christoffel symbols of M by autodiff (jacfwd), so Ṁ − 2C is
skew-symmetric. In base coordinates the outward and inward recursions of RNEA and
CRBA are cumulative sums over the chain (vᵢ = Σ_{j≤i} Sⱼ q̇ⱼ, …), so every step is one
vectorised operation over the n joints and only the base-frame poses are composed
joint by joint: the compiled graph barely grows with n. No square root or division:
every method is finite in value and gradient everywhere.

Statics vs leaves: ``joint_types`` (tuple of 'revolute'/'prismatic'), ``joint_names``,
``link_names`` and ``limits`` (`JointLimits`) are static (part of the tree structure);
``mass``, ``com``, ``inertia``, ``joint_rotation``, ``joint_translation``, ``axis``
and ``g`` are array leaves, so grad and vmap reach them (``axis`` must stay a unit
vector and ``joint_rotation`` a rotation: nothing renormalises them). Methods take
(…, n) states (leading axes broadcast); the parameters are one arm: vmap over the
arm (e.g. ``jax.vmap(lambda arm, q: arm.M(q))(arms, qs)``) for batches of arms.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._checks import check, is_concrete
from ._dynamics import coriolis_matrix, forward_dynamics, joint_tangents, jvp_in_moving
from ._numerics import mirror_lower, reverse_cumsum

JOINT_TYPES = ("revolute", "prismatic")


class JointLimits(NamedTuple):
    """Per moving joint, in chain order (tuples of floats; SI units: N·m or N, rad/s or m/s,
    rad or m, N·m·s/rad or N·s/m, N·m or N). From the URDF ``<limit effort velocity lower
    upper>`` and ``<dynamics damping friction>``; absent values are ±inf (limits) and 0
    (damping, friction)."""

    effort: tuple
    velocity: tuple
    lower: tuple
    upper: tuple
    damping: tuple
    friction: tuple

    @classmethod
    def unlimited(cls, n: int) -> "JointLimits":
        inf, zero = (float("inf"),) * n, (0.0,) * n
        return cls(inf, inf, (-float("inf"),) * n, inf, zero, zero)


# --- vectorised 3-vector algebra: arrays (..., 3) and (..., 3, 3) -------------------------

def _cross(a, b):
    a0, a1, a2 = jnp.unstack(a, axis=-1)
    b0, b1, b2 = jnp.unstack(b, axis=-1)
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def _mv(A, a):
    """A a, batched (element-wise products and a sum: XLA fuses them, where a dot would be
    its own kernel, slower to compile and no faster at 3×3)."""
    return jnp.sum(A * a[..., None, :], axis=-1)


def _mm(A, B):
    """A B for batched 3×3 matrices (as `_mv`)."""
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def _skew(a):
    """[a]× such that [a]× b = a × b."""
    a0, a1, a2 = jnp.unstack(a, axis=-1)
    z = jnp.zeros_like(a0)
    return jnp.stack([jnp.stack([z, -a2, a1], -1), jnp.stack([a2, z, -a0], -1),
                      jnp.stack([-a1, a0, z], -1)], -2)


def _inertia_times(inertia, m):
    """Î m̂ = (I_O ω + h × v, m v + ω × h) for spatial inertias (m, h, I_O) and motions (ω, v)."""
    mass, h, I_O = inertia
    w, v = m
    return _mv(I_O, w) + _cross(h, v), mass[..., None] * v + _cross(w, h)


def _crm(m, u):
    """m̂ × û (motion cross product)."""
    (w, v), (wu, vu) = m, u
    return _cross(w, wu), _cross(w, vu) + _cross(v, wu)


def _crf(m, f):
    """m̂ ×* f̂ (force cross product)."""
    (w, v), (n, fl) = m, f
    return _cross(w, n) + _cross(v, fl), _cross(w, fl)


def _dot6(m, f):
    return _dot(m[0], f[0]) + _dot(m[1], f[1])


def _cumsum(x, reverse=False):
    """Σ_{j ≤ i} x_j (or Σ_{j ≥ i}) along the joint axis (−2) of (..., n, 3) arrays."""
    return reverse_cumsum(x, -2) if reverse else jnp.cumsum(x, axis=-2)


class RigidBodyArm(eqx.Module):
    """Serial chain of n revolute/prismatic joints (module docstring). Units: kg, m, kg·m², m/s².

    Array leaves (leading axes of a batched arm allowed): ``mass`` (n,), ``com`` (n, 3),
    ``inertia`` (n, 3, 3) about the centre of mass, ``joint_rotation`` (n, 3, 3),
    ``joint_translation`` (n, 3), ``axis`` (n, 3) unit vectors, ``g`` (3,). Static:
    ``joint_types`` (n strings 'revolute'/'prismatic'), ``joint_names``, ``link_names``
    (default 'joint1'…, 'link1'…), ``limits`` (`JointLimits`, default unlimited).
    """

    mass: jnp.ndarray
    com: jnp.ndarray
    inertia: jnp.ndarray
    joint_rotation: jnp.ndarray
    joint_translation: jnp.ndarray
    axis: jnp.ndarray
    g: jnp.ndarray
    joint_types: tuple = eqx.field(static=True)
    joint_names: tuple = eqx.field(static=True)
    link_names: tuple = eqx.field(static=True)
    limits: JointLimits = eqx.field(static=True)

    def __init__(self, mass, com, inertia, joint_rotation, joint_translation, axis, joint_types,
                 g=(0.0, 0.0, -9.81), joint_names=None, link_names=None, limits=None):
        self.mass = jnp.asarray(mass, dtype=float)
        self.com = jnp.asarray(com, dtype=float)
        self.inertia = jnp.asarray(inertia, dtype=float)
        self.joint_rotation = jnp.asarray(joint_rotation, dtype=float)
        self.joint_translation = jnp.asarray(joint_translation, dtype=float)
        self.axis = jnp.asarray(axis, dtype=float)
        self.g = jnp.asarray(g, dtype=float)
        self.joint_types = tuple(str(t) for t in joint_types)
        n = len(self.joint_types)
        self.joint_names = tuple(joint_names) if joint_names is not None else tuple(
            f"joint{i + 1}" for i in range(n))
        self.link_names = tuple(link_names) if link_names is not None else tuple(
            f"link{i + 1}" for i in range(n))
        self.limits = JointLimits(*(tuple(float(x) for x in f) for f in limits)) if limits is not None \
            else JointLimits.unlimited(n)

    def __check_init__(self):
        n = len(self.joint_types)
        if n < 1:
            raise ValueError("a RigidBodyArm needs at least one moving joint")
        bad = [t for t in self.joint_types if t not in JOINT_TYPES]
        if bad:
            raise ValueError(f"joint_types must be 'revolute' or 'prismatic', got {bad[0]!r}")
        for name, tail in (("mass", (n,)), ("com", (n, 3)), ("inertia", (n, 3, 3)),
                           ("joint_rotation", (n, 3, 3)), ("joint_translation", (n, 3)),
                           ("axis", (n, 3)), ("g", (3,))):
            shape = jnp.shape(getattr(self, name))
            if shape[len(shape) - len(tail):] != tail:
                raise ValueError(f"{name} must have shape (..., {', '.join(map(str, tail))}) "
                                 f"for {n} joints, got {shape}")
        for name in ("joint_names", "link_names"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} needs {n} entries, got {len(getattr(self, name))}")
        if any(len(f) != n for f in self.limits):
            raise ValueError(f"limits need {n} entries per field")
        check("mass", self.mass, lambda v: v >= 0, "mass >= 0")
        check("g", self.g, lambda v: True, "finite")
        if is_concrete(self.axis):
            norm = np.linalg.norm(np.asarray(self.axis), axis=-1)
            check("axis", norm, lambda v: np.abs(v - 1) < 1e-9, "|axis| = 1 (unit vectors)")

    @property
    def n(self) -> int:
        """Number of moving joints."""
        return len(self.joint_types)

    # --- kinematics and spatial quantities in base coordinates --------------------------

    def _mask(self, kind):
        return np.array([t == kind for t in self.joint_types], dtype=float)

    def _world(self, q):
        """Pose of every body in the base frame, R⁰ᵢ (..., n, 3, 3) and p⁰ᵢ (..., n, 3), composed
        from the joint poses Rᵢ = Eᵢ Rot(aᵢ, qᵢ) (Rodrigues: 1 + sin q [a]× + (1 − cos q) [a]×²)
        and pᵢ = tᵢ + Eᵢ aᵢ qᵢ (the motion factor of the other joint type is masked out)."""
        rev, pri = self._mask("revolute"), self._mask("prismatic")
        s, c = jnp.sin(q), jnp.cos(q)
        E, K = self.joint_rotation, _skew(self.axis)
        EK = _mm(E, K)
        R = E + (s * rev)[..., None, None] * EK + ((1 - c) * rev)[..., None, None] * _mm(EK, K)
        p = self.joint_translation + _mv(E, self.axis) * (q * pri)[..., None]
        Rs, ps = jnp.unstack(R, axis=-3), jnp.unstack(p, axis=-2)
        R_w, p_w = [Rs[0]], [ps[0]]
        for Ri, pi in zip(Rs[1:], ps[1:]):
            p_w.append(p_w[-1] + _mv(R_w[-1], pi))
            R_w.append(_mm(R_w[-1], Ri))
        return jnp.stack(R_w, axis=-3), jnp.stack(p_w, axis=-2)

    def _spatial(self, q):
        """Motion subspaces Sᵢ and spatial inertias Îᵢ = (mᵢ, hᵢ, I_O,ᵢ) in base coordinates.

        Sᵢ = (u rev, u pri + p⁰ × u rev) with u = R⁰ aᵢ; hᵢ = mᵢ c⁰ᵢ and
        I_O,ᵢ = R⁰ Īᵢ R⁰ᵀ + mᵢ(|c⁰ᵢ|² 1 − c⁰ᵢ c⁰ᵢᵀ) with c⁰ᵢ = R⁰ cᵢ + p⁰ (parallel axes)."""
        R_w, p_w = self._world(q)
        rev, pri = self._mask("revolute")[:, None], self._mask("prismatic")[:, None]
        u = _mv(R_w, self.axis)
        S = (u * rev, u * pri + _cross(p_w, u) * rev)
        c = _mv(R_w, self.com) + p_w
        m = self.mass
        I_O = (_mm(_mm(R_w, self.inertia), jnp.swapaxes(R_w, -1, -2))
               + m[..., None, None] * (_dot(c, c)[..., None, None] * jnp.eye(3) - c[..., :, None] * c[..., None, :]))
        return S, (jnp.broadcast_to(m, c.shape[:-1]), m[..., None] * c, I_O)

    def _rnea(self, q, dq=None, ddq=None, gravity=True):
        """Recursive Newton–Euler (Featherstone 2008, Table 5.1) in base coordinates, where the
        recursions are sums over the chain: vᵢ = Σ_{j≤i} Sⱼ q̇ⱼ, aᵢ = a₀ + Σ_{j≤i} (Sⱼ q̈ⱼ + vⱼ × Sⱼ q̇ⱼ)
        with a₀ = (0, −g), fᵢ = Îᵢ aᵢ + vᵢ ×* Îᵢ vᵢ, τᵢ = Sᵢ · Σ_{k≥i} fₖ. None for q̇ or q̈: zero."""
        S, inertia = self._spatial(q)
        shape = S[0].shape
        a_w, a_v = jnp.zeros(shape), jnp.zeros(shape)
        if dq is not None:
            vJ = (S[0] * dq[..., None], S[1] * dq[..., None])
            v = (_cumsum(vJ[0]), _cumsum(vJ[1]))
            dw, dv = _crm(v, vJ)
            a_w, a_v = a_w + _cumsum(dw), a_v + _cumsum(dv)
        if ddq is not None:
            a_w, a_v = a_w + _cumsum(S[0] * ddq[..., None]), a_v + _cumsum(S[1] * ddq[..., None])
        f = _inertia_times(inertia, (a_w, a_v))
        if gravity:  # fᵢ += Îᵢ (0, a₀) = (hᵢ × a₀, mᵢ a₀), not a₀ in every aᵢ (slow unbatched: PERFORMANCE.md)
            a0 = -self.g[..., None, :]
            f = (f[0] + _cross(inertia[1], a0), f[1] + inertia[0][..., None] * a0)
        if dq is not None:
            fc = _crf(v, _inertia_times(inertia, v))
            f = (f[0] + fc[0], f[1] + fc[1])
        return _dot6(S, (_cumsum(f[0], reverse=True), _cumsum(f[1], reverse=True)))

    def inverse_dynamics_jvp(self, q, dq, ddq, tq=None, tdq=None, tddq=None):
        """(τ, δτ): τ = ID(q, q̇, q̈) and its tangent for joint tangents δq = ``tq``, δq̇ = ``tdq``,
        δq̈ = ``tddq`` (None: zero), the arm's parameters fixed, in closed form over the chain (no
        derivative of the poses).

        Moving joint j by δqⱼ turns every body k ≥ j about Sⱼ, so each base-frame quantity of body i
        moves with the virtual velocity δVᵢ = Σ_{j≤i} Sⱼ δqⱼ: δSᵢ = δVᵢ × Sᵢ and δÎᵢ = δVᵢ ×* Îᵢ − Îᵢ δVᵢ×
        (Featherstone 2008, ch. 2: a quantity fixed in a body moving at v̂ changes at v̂ × ·, an inertia
        at v̂ ×* Î − Î v̂ ×). Then, from the recursions of `_rnea` (δa₀ = 0: gravity is fixed in the base),
        δvᵢ = Σ_{j≤i} (δSⱼ q̇ⱼ + Sⱼ δq̇ⱼ), δaᵢ = Σ_{j≤i} (δSⱼ q̈ⱼ + Sⱼ δq̈ⱼ + δvⱼ × Sⱼ q̇ⱼ + vⱼ × (δSⱼ q̇ⱼ + Sⱼ δq̇ⱼ)),
        δfᵢ = δVᵢ ×* Îᵢaᵢ + Îᵢ(δaᵢ − δVᵢ × aᵢ) + δvᵢ ×* Îᵢvᵢ + vᵢ ×* (δVᵢ ×* Îᵢvᵢ + Îᵢ(δvᵢ − δVᵢ × vᵢ)),
        δτᵢ = δSᵢ · Fᵢ + Sᵢ · Σ_{k≥i} δfₖ. Linear in the tangents with the primal quantities as its
        coefficients, so reverse mode transposes this O(n) program instead of the pose composition
        (`inverse_dynamics` and `forward_dynamics` use it when the parameters carry no tangent)."""
        S, inertia = self._spatial(q)
        times = lambda x: _inertia_times(inertia, x)  # noqa: E731
        add = lambda a, b: (a[0] + b[0], a[1] + b[1])  # noqa: E731
        sub = lambda a, b: (a[0] - b[0], a[1] - b[1])  # noqa: E731
        scale = lambda m, x: (m[0] * x[..., None], m[1] * x[..., None])  # noqa: E731
        cum = lambda m, reverse=False: (_cumsum(m[0], reverse), _cumsum(m[1], reverse))  # noqa: E731
        vJ = scale(S, dq)
        v = cum(vJ)
        a = (jnp.zeros(S[0].shape), jnp.zeros(S[0].shape) - self.g[..., None, :])  # (as `_rnea` sums)
        a = add(add(a, cum(_crm(v, vJ))), cum(scale(S, ddq)))
        Ia, Iv = times(a), times(v)
        F = cum(add(Ia, _crf(v, Iv)), reverse=True)
        zero = (jnp.zeros(S[0].shape), jnp.zeros(S[0].shape))
        dV = cum(scale(S, tq)) if tq is not None else zero
        dS = _crm(dV, S)
        dvJ = add(scale(dS, dq), scale(S, tdq) if tdq is not None else zero)
        dv = cum(dvJ)
        daJ = add(scale(dS, ddq), add(_crm(dv, vJ), _crm(v, dvJ)))
        da = cum(add(daJ, scale(S, tddq)) if tddq is not None else daJ)
        dIv = add(_crf(dV, Iv), times(sub(dv, _crm(dV, v))))
        df = add(add(_crf(dV, Ia), times(sub(da, _crm(dV, a)))), add(_crf(dv, Iv), _crf(v, dIv)))
        return _dot6(S, F), _dot6(dS, F) + _dot6(S, cum(df, reverse=True))

    def M_lower(self, q):
        """M(q) on and below its diagonal by the composite-rigid-body algorithm (Featherstone 2008,
        Table 6.2) in base coordinates: composite inertias Îᶜᵢ = Σ_{k≥i} Îₖ, Fᵢ = Îᶜᵢ Sᵢ,
        M_ij = Sⱼ · Fᵢ for j ≤ i; the entries above the diagonal are not M's (as `NLinkArm.M_lower`)."""
        S, (m, h, I_O) = self._spatial(q)
        comp = (reverse_cumsum(m, -1), _cumsum(h, reverse=True), reverse_cumsum(I_O, -3))
        F = _inertia_times(comp, S)
        return jnp.einsum("...ik,...jk->...ij", F[0], S[0]) + jnp.einsum("...ik,...jk->...ij", F[1], S[1])

    # --- the TwoLinkArm interface ----------------------------------------------------------

    def M(self, q):
        """Inertia matrix M(q) by CRBA, shape (..., n, n), symmetric positive definite."""
        return mirror_lower(self.M_lower(q))

    def C(self, q, dq):
        """Coriolis matrix C(q, q̇) from the Christoffel symbols of M (Ṁ − 2C is skew), (..., n, n)."""
        return coriolis_matrix(self.M, q, dq)

    def Cqdot(self, q, dq):
        """C(q, q̇) q̇ = RNEA(q, q̇, 0) − G(q) (one RNEA pass without gravity), shape (..., n)."""
        return self._rnea(q, dq, None, gravity=False)

    def G(self, q):
        """Gravity vector G(q) = RNEA(q, 0, 0) = ∇P(q), shape (..., n), N·m or N."""
        return self._rnea(q, None, None, gravity=True)

    def inverse_dynamics(self, q, dq, ddq):
        """τ = M(q) q̈ + C(q, q̇) q̇ + G(q) by RNEA, shape (..., n) (q̈ = None: zero); differentiated
        in closed form (`inverse_dynamics_jvp`) where the arm's parameters carry no tangent."""
        if dq is None or ddq is None:
            return self._rnea(q, dq, ddq, gravity=True)
        return _inverse_dynamics(self, q, dq, ddq)

    def forward_dynamics(self, q, dq, tau):
        """q̈ = M(q)⁻¹ (τ − C(q, q̇) q̇ − G(q)) (eq. 1; CRBA, RNEA, then an LDLᵀ solve), shape (..., n);
        differentiated by the analytical rule of `afxntsm_jax._dynamics`."""
        return forward_dynamics(self, q, dq, tau)

    def kinetic_energy(self, q, dq):
        """T = ½ Σ v̂ᵢ · Îᵢ v̂ᵢ = ½ q̇ᵀ M q̇ (body velocities as in RNEA), J."""
        S, inertia = self._spatial(q)
        v = (_cumsum(S[0] * dq[..., None]), _cumsum(S[1] * dq[..., None]))
        return 0.5 * jnp.sum(_dot6(v, _inertia_times(inertia, v)), axis=-1)

    def potential_energy(self, q):
        """P = −Σ mᵢ g · c⁰ᵢ(q) (c⁰ᵢ the centre of mass in the base frame), with G = ∇P; zero with
        every centre of mass at the base origin, J."""
        R_w, p_w = self._world(q)
        h = self.mass[..., None] * (_mv(R_w, self.com) + p_w)
        return -jnp.sum(_dot(self.g[..., None, :], h), axis=-1)

    def energy(self, q, dq):
        """Total energy T + P, J."""
        return self.kinetic_energy(q, dq) + self.potential_energy(q)


@jax.custom_jvp
def _inverse_dynamics(arm, q, dq, ddq):
    """`RigidBodyArm.inverse_dynamics` with q̇ and q̈ given, differentiated by `_inverse_dynamics_jvp`."""
    return arm._rnea(q, dq, ddq, gravity=True)


def _inverse_dynamics_jvp(primals, tangents):
    arm, q, dq, ddq = primals
    joints = joint_tangents(*tangents)
    if joints is None:  # the parameters move: autodiff of the RNEA
        return jvp_in_moving(lambda a, q_, dq_, ddq_: a._rnea(q_, dq_, ddq_, gravity=True), primals, tangents)
    return arm.inverse_dynamics_jvp(q, dq, ddq, *joints)


_inverse_dynamics.defjvp(_inverse_dynamics_jvp, symbolic_zeros=True)
