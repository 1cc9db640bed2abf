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

Spatial algebra (Featherstone, *Rigid Body Dynamics Algorithms*, 2008, ch. 2), in
body coordinates, as pairs of 3-vectors: motion m̂ = (ω, v_O) (v_O the velocity of
the body point at the frame origin), force f̂ = (n_O, f). A spatial inertia is
held as (m, h, I_O) with h = m c the first moment and I_O = Ī + m(|c|²1 − c cᵀ) the
rotational inertia about the frame origin; then Î (ω, v) = (I_O ω + h × v, m v + ω × h).
This form is linear in the inertial parameters, so composite inertias are sums.

Algorithms: RNEA (Featherstone Table 5.1) for inverse dynamics τ = ID(q, q̇, q̈), with
gravity as a fictitious base acceleration a_0 = (0, −g); G(q) = ID(q, 0, 0) and
C(q, q̇)q̇ = ID(q, q̇, 0) − G(q) (computed as one RNEA with gravity off, the same
thing); CRBA (Table 6.2) for M(q); C(q, q̇) from the Christoffel symbols of M by
autodiff, so Ṁ − 2C is skew-symmetric. No square root or division: every method is
finite in value and gradient everywhere.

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
from ._elementary import sincos
from ._numerics import solve_small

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


# --- 3-vector helpers (one body, no batch axes) ----------------------------------------

def _skew(a):
    """[a]× such that [a]× b = a × b."""
    a0, a1, a2 = jnp.unstack(a, axis=-1)
    z = jnp.zeros_like(a0)
    return jnp.stack([jnp.stack([z, -a2, a1], -1), jnp.stack([a2, z, -a0], -1),
                      jnp.stack([-a1, a0, z], -1)], -2)


def _motion_to_child(R, p, m):
    """ᶦX_λ m̂: a motion vector in parent coordinates to child coordinates, child pose (R, p)."""
    w, v = m
    return R.T @ w, R.T @ (v + jnp.cross(w, p))


def _force_to_parent(R, p, f):
    """λX*_i f̂: a force vector in child coordinates to parent coordinates."""
    n, f = f
    Rf = R @ f
    return R @ n + jnp.cross(p, Rf), Rf


def _inertia_times(inertia, m):
    """Î m̂ for a spatial inertia (mass, h, I_O) and a motion vector (ω, v)."""
    mass, h, I_O = inertia
    w, v = m
    return I_O @ w + jnp.cross(h, v), mass * v + jnp.cross(w, h)


def _inertia_to_parent(R, p, inertia):
    """λX*_i Î ᶦX_λ: a spatial inertia (mass, h, I_O) in child coordinates to parent ones.

    With a = R h: h' = a + m p and I'_O = R I_O Rᵀ − [a]×[p]× − [p]×[a]× − m [p]×²
    (the parallel-axis theorem, from I_O = Ī − m [c]×² and c' = R c + p)."""
    mass, h, I_O = inertia
    a, P = R @ h, _skew(p)
    A = _skew(a)
    return mass, a + mass * p, R @ I_O @ R.T - A @ P - P @ A - mass * (P @ P)


def _crm(m, u):
    """m̂ ×  û (motion cross product)."""
    w, v = m
    wu, vu = u
    return jnp.cross(w, wu), jnp.cross(w, vu) + jnp.cross(v, wu)


def _crf(m, f):
    """m̂ ×* f̂ (force cross product)."""
    w, v = m
    n, fl = f
    return jnp.cross(w, n) + jnp.cross(v, fl), jnp.cross(w, fl)


def _add(x, y):
    return tuple(a + b for a, b in zip(x, y))


def _dot(m, f):
    return m[0] @ f[0] + m[1] @ f[1]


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

    # --- per-state building blocks (q, dq: (n,)) ------------------------------------------

    def _poses(self, q):
        """Pose (R_i, p_i) of body i in body i−1, i = 1…n (Featherstone's X_J X_T)."""
        s, c = sincos(q)
        poses = []
        for i, kind in enumerate(self.joint_types):
            E, t, a = self.joint_rotation[i], self.joint_translation[i], self.axis[i]
            if kind == "revolute":
                K = _skew(a)  # Rodrigues: Rot(a, q) = 1 + sin q [a]× + (1 − cos q) [a]×²
                poses.append((E + s[i] * (E @ K) + (1 - c[i]) * (E @ K @ K), t))
            else:
                poses.append((E, t + (E @ a) * q[i]))
        return poses

    def _S(self, i):
        """Motion subspace Sᵢ (constant in body coordinates): (a, 0) revolute, (0, a) prismatic."""
        a = self.axis[i]
        z = jnp.zeros_like(a)
        return (a, z) if self.joint_types[i] == "revolute" else (z, a)

    def _body_inertia(self, i):
        """Spatial inertia (m, h, I_O) of body i about its frame origin."""
        m, c = self.mass[i], self.com[i]
        C = _skew(c)
        return m, m * c, self.inertia[i] - m * (C @ C)

    def _rnea(self, q, dq, ddq, gravity: bool):
        """Recursive Newton–Euler (Featherstone 2008, Table 5.1): τ = M q̈ + C q̇ + [G]."""
        poses = self._poses(q)
        z = jnp.zeros(3, dtype=self.mass.dtype)
        v, a = (z, z), (z, -self.g if gravity else z)
        forces = []
        for i in range(self.n):
            R, p = poses[i]
            S = self._S(i)
            vJ = (S[0] * dq[i], S[1] * dq[i])
            v = _add(_motion_to_child(R, p, v), vJ)
            a = _add(_add(_motion_to_child(R, p, a), (S[0] * ddq[i], S[1] * ddq[i])), _crm(v, vJ))
            inertia = self._body_inertia(i)
            forces.append(_add(_inertia_times(inertia, a), _crf(v, _inertia_times(inertia, v))))
        tau = [None] * self.n
        for i in reversed(range(self.n)):
            tau[i] = _dot(self._S(i), forces[i])
            if i > 0:
                forces[i - 1] = _add(forces[i - 1], _force_to_parent(*poses[i], forces[i]))
        return jnp.stack(tau)

    def _M(self, q):
        """Composite-rigid-body algorithm (Featherstone 2008, Table 6.2)."""
        poses = self._poses(q)
        comp = [self._body_inertia(i) for i in range(self.n)]
        for i in reversed(range(1, self.n)):
            comp[i - 1] = _add(comp[i - 1], _inertia_to_parent(*poses[i], comp[i]))
        rows = [[None] * self.n for _ in range(self.n)]
        for i in range(self.n):
            F = _inertia_times(comp[i], self._S(i))
            rows[i][i] = _dot(self._S(i), F)
            for j in reversed(range(i)):
                F = _force_to_parent(*poses[j + 1], F)
                rows[i][j] = rows[j][i] = _dot(self._S(j), F)
        return jnp.stack([jnp.stack(r) for r in rows])

    def _C(self, q, dq):
        dM = jax.jacfwd(self._M)(q)  # dM[i, j, k] = ∂M_ij/∂q_k
        Mdot = dM @ dq
        b = jnp.einsum("ikj,k->ij", dM, dq)
        c = jnp.einsum("jki,k->ij", dM, dq)
        return 0.5 * (Mdot + b - c)

    def _kinetic(self, q, dq):
        """T = ½ Σ v̂ᵢ · Îᵢ v̂ᵢ (body velocities by the RNEA forward pass), J."""
        poses = self._poses(q)
        z = jnp.zeros(3, dtype=self.mass.dtype)
        v, T = (z, z), 0.0
        for i in range(self.n):
            S = self._S(i)
            v = _add(_motion_to_child(*poses[i], v), (S[0] * dq[i], S[1] * dq[i]))
            T = T + 0.5 * _dot(v, _inertia_times(self._body_inertia(i), v))
        return T

    def _potential(self, q):
        """P = −Σ mᵢ g · cᵢ (cᵢ the centre of mass in the base frame; zero at the base origin), J."""
        R_w, p_w, P = jnp.eye(3, dtype=self.mass.dtype), jnp.zeros(3, dtype=self.mass.dtype), 0.0
        for i, (R, p) in enumerate(self._poses(q)):
            R_w, p_w = R_w @ R, p_w + R_w @ p
            P = P - self.g @ (R_w @ (self.mass[i] * self.com[i]) + self.mass[i] * p_w)
        return P

    def _fd(self, q, dq, tau):
        return solve_small(self._M(q), tau - self._rnea(q, dq, jnp.zeros_like(q), True))

    # --- the TwoLinkArm interface ----------------------------------------------------------

    def M(self, q):
        """Inertia matrix M(q) by CRBA, shape (..., n, n), symmetric positive definite."""
        return jnp.vectorize(self._M, signature="(n)->(n,n)")(q)

    def C(self, q, dq):
        """Coriolis matrix C(q, q̇) from the Christoffel symbols of M (Ṁ − 2C is skew), (..., n, n)."""
        return jnp.vectorize(self._C, signature="(n),(n)->(n,n)")(q, dq)

    def Cqdot(self, q, dq):
        """C(q, q̇) q̇ = RNEA(q, q̇, 0) − G(q) (one RNEA pass without gravity), shape (..., n)."""
        return jnp.vectorize(lambda q, dq: self._rnea(q, dq, jnp.zeros_like(q), False),
                             signature="(n),(n)->(n)")(q, dq)

    def G(self, q):
        """Gravity vector G(q) = RNEA(q, 0, 0) = ∇P(q), shape (..., n), N·m or N."""
        return jnp.vectorize(lambda q: self._rnea(q, jnp.zeros_like(q), jnp.zeros_like(q), True),
                             signature="(n)->(n)")(q)

    def inverse_dynamics(self, q, dq, ddq):
        """τ = M(q) q̈ + C(q, q̇) q̇ + G(q) by RNEA, shape (..., n)."""
        return jnp.vectorize(lambda q, dq, ddq: self._rnea(q, dq, ddq, True),
                             signature="(n),(n),(n)->(n)")(q, dq, ddq)

    def forward_dynamics(self, q, dq, tau):
        """q̈ = M(q)⁻¹ (τ − C(q, q̇) q̇ − G(q)) (eq. 1; CRBA + RNEA + Cholesky), shape (..., n)."""
        return jnp.vectorize(self._fd, signature="(n),(n),(n)->(n)")(q, dq, tau)

    def kinetic_energy(self, q, dq):
        """T(q, q̇) = ½ q̇ᵀ M q̇, J."""
        return jnp.vectorize(self._kinetic, signature="(n),(n)->()")(q, dq)

    def potential_energy(self, q):
        """P(q) = −Σ mᵢ g · cᵢ(q), with G = ∇P (zero with every centre of mass at the base origin), J."""
        return jnp.vectorize(self._potential, signature="(n)->()")(q)

    def energy(self, q, dq):
        """Total energy T + P, J."""
        return self.kinetic_energy(q, dq) + self.potential_energy(q)
