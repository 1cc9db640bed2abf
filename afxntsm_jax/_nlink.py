"""Planar n-link arms: M, C q̇, G in closed form from the link kinematics (eq. 1, SPEC §1).

Link i (1-based) has mass m_i, length l_i, centre-of-mass distance r_i from
its proximal joint and inertia J_i about its centre of mass. Joint angles are
relative, measured as in the 2-link model of §6 (angles from the horizontal):
the absolute angle of link i is φ_i = q_1 + … + q_i, and its centre of mass is

    c_i = Σ_{j<i} l_j (cos φ_j, sin φ_j) + r_i (cos φ_i, sin φ_i).

The Lagrangian T(q, q̇) = ½ Σ_i (m_i |ċ_i|² + J_i φ̇_i²), P(q) = g Σ_i m_i y_{c,i} gives
eq. 1; its terms come from the planar (2-D) rigid-body algorithms in base coordinates, the
`RigidBodyArm` recursions with 3-component spatial vectors (ω, v_x, v_y), as sums over the chain:

- M(q) = ∂²T/∂q̇² by the composite-rigid-body algorithm;
- C q̇ + G and τ = M q̈ + C q̇ + G by recursive Newton–Euler (G = ∇P);
- C(q, q̇)_ij = Σ_k Γ_ijk q̇_k with the Christoffel symbols of M by autodiff,
  Γ_ijk = ½ (∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i), so Ṁ − 2C is skew-symmetric.

They equal the Lagrangian's autodiff derivatives (tested) at O(n) operations for C q̇ + G and
O(n²) for M, so the batched closed loop stays small.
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
from ._dynamics import coriolis_matrix, forward_dynamics
from ._numerics import mirror_lower, reverse_cumsum

_PER_LINK = ("m", "l", "r", "J")


def _exclusive_cumsum(x):
    """(0, x_1, x_1 + x_2, …, x_1 + … + x_{n−1}) along the last axis."""
    return jnp.concatenate([jnp.zeros_like(x[..., :1]), jnp.cumsum(x[..., :-1], axis=-1)], axis=-1)


def _inertia_times(inertia, w, vx, vy):
    """Î (ω, v) = (I_O ω + h × v, m v + ω ẑ × h) for planar inertias (m, h_x, h_y, I_O)."""
    m, hx, hy, I_O = inertia
    return I_O * w + hx * vy - hy * vx, m * vx - w * hy, m * vy + w * hx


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

    def _spatial(self, q):
        """Planar motion subspaces and spatial inertias in base coordinates (the 2-D case of
        `RigidBodyArm._spatial`; Featherstone 2008, ch. 2): a motion (ω, v) with v the velocity of
        the body point at the base origin, so joint i (about p_i = Σ_{l<i} l_l (cos φ_l, sin φ_l))
        has S_i = (1, p_{y,i}, −p_{x,i}); body i the inertia (m_i, h_i = m_i c_i, I_O = J_i + m_i |c_i|²).
        Returns ((S_x, S_y), (m, h_x, h_y, I_O)), each (..., n)."""
        phi = jnp.cumsum(q, axis=-1)
        c, s = jnp.cos(phi), jnp.sin(phi)
        px, py = _exclusive_cumsum(self.l * c), _exclusive_cumsum(self.l * s)
        cx, cy = px + self.r * c, py + self.r * s
        m = jnp.broadcast_to(self.m, cx.shape)
        return (py, -px), (m, m * cx, m * cy, self.J + m * (cx * cx + cy * cy))

    def _rnea(self, q, dq=None, ddq=None, gravity=True):
        """Recursive Newton–Euler in base coordinates, as `RigidBodyArm._rnea` in the plane:
        vᵢ = Σ_{j≤i} Sⱼ q̇ⱼ, aᵢ = (0, 0, g) + Σ_{j≤i} (Sⱼ q̈ⱼ + vⱼ × Sⱼ q̇ⱼ), fᵢ = Îᵢ aᵢ + vᵢ ×* Îᵢ vᵢ,
        τᵢ = Sᵢ · Σ_{k≥i} fₖ (Î(ω, v) = (I_O ω + h × v, m v + ω ẑ × h); (ω, v) × (ω', v') =
        (0, ω ẑ × v' − ω' ẑ × v); (ω, v) ×* (n, f) = (v × f, ω ẑ × f)). None for q̇ or q̈: zero."""
        (Sx, Sy), inertia = self._spatial(q)
        zero = jnp.zeros_like(Sx)
        aw, ax, ay = zero, zero, zero + (jnp.asarray(self.g)[..., None] if gravity else 0.0)
        if dq is not None:
            vw, vx, vy = jnp.cumsum(dq, -1), jnp.cumsum(Sx * dq, -1), jnp.cumsum(Sy * dq, -1)
            ax = ax + jnp.cumsum(dq * vy - vw * Sy * dq, -1)
            ay = ay + jnp.cumsum(vw * Sx * dq - dq * vx, -1)
        if ddq is not None:
            aw, ax, ay = aw + jnp.cumsum(ddq, -1), ax + jnp.cumsum(Sx * ddq, -1), ay + jnp.cumsum(Sy * ddq, -1)
        fn, fx, fy = _inertia_times(inertia, aw, ax, ay)
        if dq is not None:
            _, pfx, pfy = _inertia_times(inertia, vw, vx, vy)  # (its moment: ω ẑ × n = 0 in the plane)
            fn, fx, fy = fn + vx * pfy - vy * pfx, fx - vw * pfy, fy + vw * pfx
        Fn, Fx, Fy = (reverse_cumsum(f) for f in (fn, fx, fy))
        return Fn + Sx * Fx + Sy * Fy

    def M_lower(self, q):
        """M(q) on and below its diagonal by the composite-rigid-body algorithm in the plane:
        Îᶜᵢ = Σ_{k≥i} Îₖ, Fᵢ = Îᶜᵢ Sᵢ, M_ij = Sⱼ · Fᵢ for j ≤ i (= ∂²T/∂q̇², tested), shape (..., n, n);
        the entries above the diagonal are not M's. What the forward dynamics' solve reads (the
        symmetric `M` evaluates both triangles' expressions in every entry)."""
        (Sx, Sy), inertia = self._spatial(q)
        Fn, Fx, Fy = _inertia_times([reverse_cumsum(x) for x in inertia], 1.0, Sx, Sy)
        return Fn[..., :, None] + Fx[..., :, None] * Sx[..., None, :] + Fy[..., :, None] * Sy[..., None, :]

    # --- the TwoLinkArm interface ----------------------------------------------------------

    def M(self, q):
        """Inertia matrix M(q) = ∂²T/∂q̇² (CRBA), shape (..., n, n), symmetric positive definite."""
        return mirror_lower(self.M_lower(q))

    def C(self, q, dq):
        """Coriolis matrix C(q, q̇) from the Christoffel symbols of M (Ṁ − 2C is skew), (..., n, n)."""
        return coriolis_matrix(self.M, q, dq)

    def Cqdot(self, q, dq):
        """C(q, q̇) q̇ = Ṁ q̇ − ∂T/∂q (RNEA without gravity), shape (..., n)."""
        return self._rnea(q, dq, None, gravity=False)

    def G(self, q):
        """Gravity vector G(q) = ∇P(q) (RNEA at rest), shape (..., n), N·m."""
        return self._rnea(q)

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
        """τ = M(q) q̈ + C(q, q̇) q̇ + G(q) (eq. 1) by one RNEA, shape (..., n) (q̈ = None: zero)."""
        return self._rnea(q, dq, ddq)

    def forward_dynamics(self, q, dq, tau):
        """q̈ = M(q)⁻¹ (τ − C(q, q̇) q̇ − G(q)) (eq. 1; CRBA, RNEA, an LDLᵀ solve), shape (..., n),
        differentiated by the rule of `afxntsm_jax._dynamics`."""
        return forward_dynamics(self, q, dq, tau)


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
