"""Smooth bijections between unconstrained reals and admissible gains (SPEC §8).

Admissible gains (SPEC §6): θ1, θ2, γ1, γ2, λ1..3 > 0; 0 < η1, γ10 < 1 < η2, γ20.

- `Positive`: g = c·softplus(x), onto (0, ∞); the scale c (the starting gain)
  makes an optimiser step in x a *relative* change of g.
- `UnitInterval`: g = sigmoid(x), onto (0, 1).
- `AboveOne`: g = 1 + c·softplus(x), onto (1, ∞).

In floating point these maps saturate in the far tails (softplus(−1e3) = 0,
sigmoid(1e3) = 1 exactly). The image is therefore clamped to the nearest
*representable admissible* value (the smallest normal number above 0, the
float just below or above 1), so every unconstrained x, however extreme, gives
an admissible gain with a finite (there zero) gradient. The maps invert exactly
wherever they do not saturate.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


def _floor_positive(g):
    return jnp.maximum(g, jnp.finfo(g.dtype).tiny)


def _softplus_inv(y):
    """softplus⁻¹(y) = log(e^y − 1) = y + log(1 − e^{−y}), y > 0, stable for large y."""
    return y + jnp.log(-jnp.expm1(-y))


def _scale(c):
    """A scale as a hashable float or tuple of floats (one per joint)."""
    return float(c) if np.ndim(c) == 0 else tuple(float(v) for v in np.ravel(c))


def _float(x):
    """x as a floating array with a strong (not weak) dtype, so jit sees one signature."""
    x = jnp.asarray(x)
    dtype = x.dtype if jnp.issubdtype(x.dtype, jnp.floating) else jax.dtypes.canonicalize_dtype(float)
    return jnp.asarray(x, dtype=dtype)


@dataclasses.dataclass(frozen=True)
class Positive:
    """g = c·softplus(x) ∈ (0, ∞), c > 0 (a float, or one per joint)."""

    scale: float | tuple = 1.0

    def forward(self, x):
        x = _float(x)
        return _floor_positive(jnp.asarray(self.scale, x.dtype) * jax.nn.softplus(x))

    def inverse(self, g):
        g = _float(g)
        return _softplus_inv(g / jnp.asarray(self.scale, g.dtype))


@dataclasses.dataclass(frozen=True)
class UnitInterval:
    """g = sigmoid(x) ∈ (0, 1)."""

    def forward(self, x):
        x = _float(x)
        g = jax.nn.sigmoid(x)
        return jnp.clip(g, jnp.finfo(g.dtype).tiny, jnp.nextafter(jnp.ones((), g.dtype), 0))

    def inverse(self, g):
        g = _float(g)
        return jnp.log(g) - jnp.log1p(-g)


@dataclasses.dataclass(frozen=True)
class AboveOne:
    """g = 1 + c·softplus(x) ∈ (1, ∞), c > 0 (a float, or one per joint)."""

    scale: float | tuple = 1.0

    def forward(self, x):
        x = _float(x)
        g = 1 + jnp.asarray(self.scale, x.dtype) * jax.nn.softplus(x)
        return jnp.maximum(g, jnp.nextafter(jnp.ones((), g.dtype), 2))

    def inverse(self, g):
        g = _float(g)
        return _softplus_inv((g - 1) / jnp.asarray(self.scale, g.dtype))


#: The admissible range of every tunable gain (SPEC §6, §9 names).
RANGES = {
    "theta1": "positive", "theta2": "positive", "eta1": "unit", "eta2": "above_one",
    "gamma1": "positive", "gamma2": "positive", "gamma10": "unit", "gamma20": "above_one",
    "lambda1": "positive", "lambda2": "positive", "lambda3": "positive",
}

#: Gains that can be tuned, per controller.
TUNED = {
    "fxntsm": ("theta1", "theta2", "eta1", "eta2", "gamma1", "gamma2", "gamma10", "gamma20"),
    "afxntsm": ("theta1", "theta2", "eta1", "eta2", "gamma1", "gamma2", "gamma10", "gamma20",
                "lambda1", "lambda2", "lambda3"),
}
#: Gains tuned by default: θ, γ and λ; the surface exponents η stay at the paper's. With η free,
#: η1 falls, Π(e) ∝ |e|^{η1−1} (eq. 18) sharpens and the discrete-time law's sensitivities blow up
#: (measured, with the earlier smoothed-sign training: gradient norms 1e12…1e65); tune them with
#: ``gains=`` at your own risk.
DEFAULT_TUNED = {c: tuple(k for k in names if not k.startswith("eta")) for c, names in TUNED.items()}
#: Gains a controller holds one per joint if asked (eqs. 8, 17): the surface and reaching-law gains
#: and exponents; the adaptation rates λ (eq. 32) act on norms over the joints and stay shared.
PER_JOINT = ("theta1", "theta2", "eta1", "eta2", "gamma1", "gamma2", "gamma10", "gamma20")


def _bijection(name, g0):
    kind = RANGES.get(name)
    if kind is None:
        raise ValueError(f"gain {name!r} is not tunable; tunable: {', '.join(RANGES)}")
    if kind == "positive":
        return Positive(_scale(g0))
    if kind == "unit":
        return UnitInterval()
    return AboveOne(_scale(np.asarray(g0) - 1))


@dataclasses.dataclass(frozen=True)
class GainSpace:
    """Maps a dict of unconstrained parameters {name: x} to admissible gains {name: g} and back.

    Positive gains (and η2 − 1, γ20 − 1) are scaled by their starting values
    (`from_gains`), so the starting point sits at x = softplus⁻¹(1) for them. A per-joint
    gain is an (n,) parameter mapped elementwise (SPEC §13). Hashable: it may be a static
    field of a jitted module.
    """

    bijections: tuple  # ((name, bijection), ...)
    shapes: tuple = ()  # (shape, ...) aligned with ``bijections``; () = all shared

    @classmethod
    def from_gains(cls, initial_gains: dict, names=None, *, per_joint=(), n: int | None = None) -> "GainSpace":
        """The space of ``names`` (default: all) around ``initial_gains``; the gains in ``per_joint``,
        and those given one value per joint, get one parameter per joint (n of them)."""
        names = tuple(initial_gains) if names is None else tuple(names)
        bijections, shapes = [], []
        for k in names:
            g0 = np.asarray(initial_gains[k], float)
            if k in per_joint or g0.ndim:
                if n is None:
                    raise ValueError("per-joint gains need the number of joints n")
                if k not in PER_JOINT:
                    raise ValueError(f"gain {k!r} cannot be per joint; per-joint gains: {', '.join(PER_JOINT)}")
                g0 = np.broadcast_to(g0, (n,))
            bijections.append((k, _bijection(k, g0)))
            shapes.append(g0.shape)
        return cls(tuple(bijections), tuple(shapes))

    @property
    def names(self) -> tuple:
        return tuple(k for k, _ in self.bijections)

    def to_gains(self, params: dict) -> dict:
        """Admissible gains from unconstrained parameters (jit/grad-able)."""
        return {k: b.forward(params[k]) for k, b in self.bijections}

    def to_params(self, gains: dict) -> dict:
        """Unconstrained parameters of admissible gains (the inverse map); a per-joint gain given as
        one number is that value on every joint."""
        return {k: jnp.broadcast_to(b.inverse(gains[k]), self.shape(k)) for k, b in self.bijections}

    def shape(self, name) -> tuple:
        """() for a shared gain, (n,) for a per-joint one."""
        return dict(zip(self.names, self.shapes)).get(name, ())

    @property
    def size(self) -> int:
        """The number of tuned numbers."""
        return sum(int(np.prod(self.shape(k))) for k in self.names)
