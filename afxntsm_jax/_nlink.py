"""Planar n-link arms: M, C q̇, G in closed form from the link kinematics (eq. 1, SPEC §1).

Link i (1-based) has mass m_i, length l_i, centre-of-mass distance r_i from
its proximal joint and inertia J_i about its centre of mass. Joint angles are
relative, measured as in the 2-link model of §6 (angles from the horizontal):
the absolute angle of link i is φ_i = q_1 + … + q_i, and its centre of mass is

    c_i = Σ_{j<i} l_j (cos φ_j, sin φ_j) + r_i (cos φ_i, sin φ_i).

From these kinematics, with the Jacobians J_i = ∂c_i/∂q (lower triangular in the joints):

- T(q, q̇) = ½ Σ_i (m_i |ċ_i|² + J_i φ̇_i²), ċ_i = J_i q̇;
- M(q) = ∂²T/∂q̇² = Σ_i m_i J_iᵀ J_i + J_i 1_{j,k ≤ i};
- C q̇ = Σ_i m_i J_iᵀ c̈_i|_{q̈=0} (the centripetal accelerations of the centres of mass);
- C(q, q̇)_ij = Σ_k Γ_ijk q̇_k with the Christoffel symbols of M by autodiff,
  Γ_ijk = ½ (∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i), so Ṁ − 2C is skew-symmetric;
- P(q) = g Σ_i m_i y_{c,i} and G = ∇P = g Σ_i m_i ∂y_{c,i}/∂q.

The closed forms are the Lagrangian's (tested against its autodiff derivatives) at a
fraction of their operations, so the batched closed loop stays small.
For n = 2 this is the closed-form `TwoLinkArm` (the length of the last link
never enters M, C or G). Every method takes (…, n) arrays (leading axes
broadcast; the parameters are one arm: vmap the arm for batches of arms) and is
jit/vmap/grad-compatible in the parameters and the state.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._checks import array_field, check, positive
from ._numerics import solve_small

_PER_LINK = ("m", "l", "r", "J")


def _exclusive_cumsum(x):
    """(0, x_1, x_1 + x_2, …, x_1 + … + x_{n−1}) along the last axis."""
    return jnp.concatenate([jnp.zeros_like(x[..., :1]), jnp.cumsum(x[..., :-1], axis=-1)], axis=-1)


class NLinkArm(eqx.Module):
    """Planar n-link arm (module docstring). Units: kg, m, kg·m², m/s².

    ``m``, ``l``, ``r``, ``J``: (n,) arrays, all > 0; ``g`` ≥ 0, a scalar.
    """

    m: jnp.ndarray = array_field()
    l: jnp.ndarray = array_field()  # noqa: E741
    r: jnp.ndarray = array_field()
    J: jnp.ndarray = array_field()
    g: jnp.ndarray = array_field()

    def __check_init__(self):
        shape = jnp.shape(self.m)
        if len(shape) < 1 or shape[-1] < 1:
            raise ValueError(f"m must have one entry per link (shape (n,)), got shape {shape}")
        for name in _PER_LINK:
            if jnp.shape(getattr(self, name)) != shape:
                raise ValueError(f"{name} must have the shape of m {shape} (one entry per link), "
                                 f"got shape {jnp.shape(getattr(self, name))}")
            positive(name, getattr(self, name))
        if jnp.shape(self.g) != shape[:-1]:  # a scalar (or one per member of a batched arm)
            raise ValueError(f"g must be a scalar, got shape {jnp.shape(self.g)}")
        check("g", self.g, lambda v: v >= 0, "g >= 0")

    @property
    def n(self) -> int:
        """Number of links (joints)."""
        return jnp.shape(self.m)[-1]

    # --- kinematics and energies, on one state (n,) ---------------------------------------

    def _com(self, q):
        """Centres of mass (x_c, y_c), each (n,), m."""
        phi = jnp.cumsum(q, axis=-1)
        c, s = jnp.cos(phi), jnp.sin(phi)
        return _exclusive_cumsum(self.l * c) + self.r * c, _exclusive_cumsum(self.l * s) + self.r * s

    def _kinetic(self, q, dq):
        """T(q, q̇) = ½ Σ (m_i |ċ_i|² + J_i φ̇_i²), J."""
        _, (vx, vy) = jax.jvp(self._com, (q,), (dq,))
        omega = jnp.cumsum(dq, axis=-1)
        return 0.5 * jnp.sum(self.m * (vx**2 + vy**2) + self.J * omega**2, axis=-1)

    def _potential(self, q):
        """P(q) = g Σ m_i y_{c,i}, J (zero with all links horizontal)."""
        return self.g * jnp.sum(self.m * self._com(q)[1], axis=-1)

    def _jacobians(self, q):
        """(Jx, Jy, s, c): ∂c_i/∂q_j (n, n), zero for j > i, and sin φ, cos φ.

        With P_i = Σ_{l<i} l_l (sin φ_l, cos φ_l): ∂x_{c,i}/∂q_j = −(P^s_i − P^s_j + r_i sin φ_i),
        ∂y_{c,i}/∂q_j = P^c_i − P^c_j + r_i cos φ_i for j ≤ i."""
        phi = jnp.cumsum(q, axis=-1)
        s, c = jnp.sin(phi), jnp.cos(phi)
        lower = np.tril(np.ones((q.shape[-1],) * 2))
        Ps, Pc = _exclusive_cumsum(self.l * s), _exclusive_cumsum(self.l * c)
        Jx = -lower * (Ps[..., :, None] - Ps[..., None, :] + (self.r * s)[..., :, None])
        Jy = lower * (Pc[..., :, None] - Pc[..., None, :] + (self.r * c)[..., :, None])
        return Jx, Jy, s, c

    def _M(self, q):
        """M = Σ_i m_i (J_{x,i}ᵀ J_{x,i} + J_{y,i}ᵀ J_{y,i}) + J_i 1_{j,k ≤ i} (= ∂²T/∂q̇²)."""
        Jx, Jy, _, _ = self._jacobians(q)
        lower = np.tril(np.ones((q.shape[-1],) * 2))
        mJx, mJy = self.m[..., :, None] * Jx, self.m[..., :, None] * Jy
        return (jnp.swapaxes(Jx, -1, -2) @ mJx + jnp.swapaxes(Jy, -1, -2) @ mJy
                + (lower.T * self.J[..., None, :]) @ lower)

    def _C(self, q, dq):
        dM = jax.jacfwd(self._M)(q)  # dM[i, j, k] = ∂M_ij/∂q_k
        Mdot = dM @ dq  # Σ_k ∂M_ij/∂q_k q̇_k
        b = jnp.einsum("ikj,k->ij", dM, dq)  # Σ_k ∂M_ik/∂q_j q̇_k
        c = jnp.einsum("jki,k->ij", dM, dq)  # Σ_k ∂M_jk/∂q_i q̇_k
        return 0.5 * (Mdot + b - c)

    def _Cqdot(self, q, dq):
        """C q̇ = Σ_i m_i J_iᵀ c̈_i(q̈ = 0), c̈_i = −Σ_{l<i} l_l φ̇_l² (cos φ_l, sin φ_l) − r_i φ̇_i² (cos φ_i, sin φ_i)
        (the rotational terms J_i φ̈_i carry no velocity product in the plane)."""
        Jx, Jy, s, c = self._jacobians(q)
        w2 = jnp.cumsum(dq, axis=-1) ** 2
        ax = -(_exclusive_cumsum(self.l * w2 * c) + self.r * w2 * c)
        ay = -(_exclusive_cumsum(self.l * w2 * s) + self.r * w2 * s)
        return (self.m * ax) @ Jx + (self.m * ay) @ Jy

    def _G(self, q):
        """G = ∇P = g Σ_i m_i ∂y_{c,i}/∂q."""
        return self.g * (self.m @ self._jacobians(q)[1])

    # --- the TwoLinkArm interface ----------------------------------------------------------

    def M(self, q):
        """Inertia matrix M(q) = ∂²T/∂q̇², shape (..., n, n), symmetric positive definite."""
        return jnp.vectorize(self._M, signature="(n)->(n,n)")(q)

    def C(self, q, dq):
        """Coriolis matrix C(q, q̇) from the Christoffel symbols of M (Ṁ − 2C is skew), (..., n, n)."""
        return jnp.vectorize(self._C, signature="(n),(n)->(n,n)")(q, dq)

    def Cqdot(self, q, dq):
        """C(q, q̇) q̇ = Ṁ q̇ − ∂T/∂q, shape (..., n)."""
        return jnp.vectorize(self._Cqdot, signature="(n),(n)->(n)")(q, dq)

    def G(self, q):
        """Gravity vector G(q) = ∇P(q), shape (..., n), N·m."""
        return jnp.vectorize(self._G, signature="(n)->(n)")(q)

    def kinetic_energy(self, q, dq):
        """T(q, q̇) = ½ q̇ᵀ M q̇, J."""
        return jnp.vectorize(self._kinetic, signature="(n),(n)->()")(q, dq)

    def potential_energy(self, q):
        """P(q) = g Σ m_i y_{c,i}, with G = ∇P (zero with all links horizontal), J."""
        return jnp.vectorize(self._potential, signature="(n)->()")(q)

    def energy(self, q, dq):
        """Total energy T + P, J."""
        return self.kinetic_energy(q, dq) + self.potential_energy(q)

    def inverse_dynamics(self, q, dq, ddq):
        """τ = C(q, q̇) q̇ + G(q) + M(q) q̈ (eq. 1), shape (..., n)."""
        return self.Cqdot(q, dq) + self.G(q) + (self.M(q) @ ddq[..., None])[..., 0]

    def forward_dynamics(self, q, dq, tau):
        """q̈ = M(q)⁻¹ (τ − C(q, q̇) q̇ − G(q)) (eq. 1), shape (..., n)."""

        def one(q, dq, tau):
            return solve_small(self._M(q), tau - self._Cqdot(q, dq) - self._G(q))

        return jnp.vectorize(one, signature="(n),(n),(n)->(n)")(q, dq, tau)


#: Link parameters of the §6 arm: link 1 and link 2 (true masses).
PAPER_LINKS = dict(m=(0.5, 1.5), l=(1.0, 1.0), r=(0.5, 0.85), J=(5.0, 5.0))
#: Nominal / true mass ratio of §6 (m10 = 0.4 = 0.5 / 1.25, m20 = 1.2 = 1.5 / 1.25).
PAPER_MASS_RATIO = 1.25


def default_links(n: int) -> dict:
    """Per-link parameters of the default n-link arm: link 1 is the paper's link 1, links 2…n
    copies of the paper's link 2 (true masses). n = 2 is the §6 arm."""
    if not (isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= 2):
        raise ValueError(f"links must be an integer >= 2, got {n!r}")
    return {k: (v[0],) + (v[1],) * (n - 1) for k, v in PAPER_LINKS.items()}


def nlink_plant(n: int, *, nominal: bool = False, mass_ratio=PAPER_MASS_RATIO, g: float = 9.8, **links) -> NLinkArm:
    """The default n-link arm (`default_links`), true or nominal (masses / ``mass_ratio``).

    ``links`` (m, l, r, J as length-n sequences) override the defaults; ``m``
    is the true masses. n = 2 gives the §6 arm with its nominal masses (0.4, 1.2) kg.
    """
    unknown = sorted(set(links) - set(_PER_LINK))
    if unknown:
        raise ValueError(f"unknown link parameter(s) {', '.join(unknown)}; known: {', '.join(_PER_LINK)}")
    p = {**default_links(n), **links}
    for k in _PER_LINK:
        if np.shape(p[k]) != (n,):
            raise ValueError(f"{k} needs {n} values (one per link), got shape {np.shape(p[k])}")
    positive("mass_ratio", mass_ratio)
    m = jnp.asarray(p["m"], dtype=float)
    if nominal:
        m = m / mass_ratio
    return NLinkArm(m=m, l=jnp.asarray(p["l"], float), r=jnp.asarray(p["r"], float),
                    J=jnp.asarray(p["J"], float), g=g)
