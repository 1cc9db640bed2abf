"""Fractional-order operators D^{α−1} and D^{α} (0 < α ≤ 1) as linear filters in the ODE state.

Riemann–Liouville integral of order μ = 1 − α, from t = 0:

    D^{α−1} w(t) = I^{μ} w(t) = ∫_0^t k(t − τ) w(τ) dτ,   k(t) = t^{μ−1}/Γ(μ).

Diffusive (sum-of-exponentials) representation of the kernel,

    k(t) = (sin πμ / π) ∫_0^∞ ω^{−μ} e^{−ωt} dω,

discretised on the band [ω_min, ω_max] by the trapezoid rule in ln ω with
``n_modes`` geometrically spaced relaxation modes ω_j (the poles of a rational
approximation, as in Oustaloup's method), plus the two tails in closed form:

- ω < ω_min: one integrator mode (ω = 0) of weight sinc(1 − μ) ω_min^{1−μ}
  (exact for t ≪ 1/ω_min);
- ω > ω_max: a feedthrough d = sinc(μ) ω_max^{−μ} (the tail kernel is a
  pulse of width 1/ω_max; exact for t ≫ 1/ω_max).

State space, per joint: ẋ = A x + B w with A = −diag(0, ω_1 … ω_N), B = 1, and

    D^{α−1} w ≈ y = C x + d w,          (C = weights c_j)
    D^{α}   w ≈ ẏ = C (A x + B w) + d ẇ,

so D^{α} needs ẇ only through the small feedthrough d. α = 1 (μ = 0) gives
c = 0, d = 1: y = w exactly (the integer-order limit).

Accuracy (tests/test_fractional.py; RK4 at dt = 1e-3 s; default band
[1e-4, 1e3] rad/s, 22 modes, i.e. 3 per decade; max error on t ∈ [0.05, 10] s
relative to the peak of the exact result): ≤ 3e-5 for D^{α−1} and D^{α} of
t, t², sin t with α ∈ {0.3, 0.5, 0.9} (tested at 1e-4); with 5 / 8 modes on
the same band ≤ 0.18 / 0.03. The error falls geometrically with the number
of modes (trapezoid rule, ~ e^{−π²/h}, h the ln ω spacing) down to the band
floor (set by ω_min at large t and by ω_max at small t; t < 0.05 s lies
outside the tested window). Memory: n_modes + 1 states per joint, no history.
Stability of explicit RK4 needs ω_max·dt ≲ 2.7: the default band is meant
for dt ≤ 1e-3 s (raise omega_max only with a smaller dt).
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._checks import array_field, check
from ._modal import ModalRate, ModalStage, diagonal_rate, read


def _count(v) -> int:
    """Converter for an integral static field (rejects 2.5 instead of truncating it)."""
    if float(v) != int(float(v)):
        raise ValueError(f"n_modes must be a whole number, got {v}")
    return int(float(v))


def _x_over_expm1(x):
    """x / (e^x − 1), = 1 at x = 0 (value and gradient finite)."""
    nonzero = x != 0
    xs = jnp.where(nonzero, x, 1)
    return jnp.where(nonzero, xs / jnp.expm1(xs), 1)


class FractionalOperator(eqx.Module):
    """Band-limited diffusive realisation of D^{α−1} (fractional integral) and D^{α}.

    ``alpha`` ∈ (0, 1] (an array: gradients reach it); ``omega_min``,
    ``omega_max`` (rad/s) and ``n_modes`` fix the realisation (static). The
    filter state x has shape (..., n_modes + 1): column 0 is the integrator mode.
    """

    alpha: jnp.ndarray = array_field()
    omega_min: float = eqx.field(static=True, converter=float, default=1e-4)
    omega_max: float = eqx.field(static=True, converter=float, default=1e3)
    n_modes: int = eqx.field(static=True, converter=_count, default=22)

    def __check_init__(self):
        check("alpha", self.alpha, lambda v: (v > 0) & (v <= 1), "0 < alpha <= 1")
        check("omega_min", self.omega_min, lambda v: v > 0, "omega_min > 0")
        check("omega_max", self.omega_max, lambda v: v > self.omega_min, f"omega_max > omega_min = {self.omega_min}")
        check("n_modes", self.n_modes, lambda v: v >= 2, "n_modes >= 2")

    def poles(self):
        """ω = (0, ω_1 … ω_N), rad/s: geometric on [ω_min, ω_max], shape (N + 1,). A NumPy constant
        (the band is static), so no traced program evaluates these exponentials."""
        u = np.linspace(np.log(self.omega_min), np.log(self.omega_max), self.n_modes)
        return np.concatenate([np.zeros(1), np.exp(u)])

    def weights(self):
        """(C, d): output weights of the N + 1 modes and the feedthrough (module docstring).

        Trapezoid rule in u = ln ω on the infinite grid u_0 + jh, j ∈ ℤ (geometric
        accuracy): nodes below ω_min are lumped into the integrator mode, nodes
        above ω_max into d (both geometric series, summed in closed form).
        """
        mu = 1 - self.alpha
        lo, hi = jnp.log(self.omega_min), jnp.log(self.omega_max)
        h = (hi - lo) / (self.n_modes - 1)
        u = jnp.linspace(lo, hi, self.n_modes)
        scale = jnp.sinc(mu) * mu * h  # (sin πμ / π) h
        c_band = scale * jnp.exp((1 - mu) * u)
        c_int = scale * jnp.exp((1 - mu) * lo) / jnp.expm1((1 - mu) * h)  # Σ_{ω_j < ω_min} c_j
        d = jnp.sinc(mu) * jnp.exp(-mu * hi) * _x_over_expm1(mu * h)  # Σ_{ω_j > ω_max} c_j / ω_j
        return jnp.concatenate([c_int[None], c_band]), d

    def init_state(self, shape=()):
        """x(0) = 0 (the integral starts at t = 0), shape (*shape, N + 1)."""
        return jnp.zeros(tuple(shape) + (self.n_modes + 1,))

    def state_derivative(self, x, w):
        """ẋ = A x + B w: ẋ_j = w − ω_j x_j. ``x`` (..., N + 1), ``w`` (...)."""
        return diagonal_rate(w, self.poles(), x)

    def integral(self, x, w):
        """D^{α−1} w ≈ C x + d w, shape of ``w``."""
        C, d = self.weights()
        return x @ C + d * w

    def derivative(self, x, w, dw):
        """D^{α} w ≈ C (A x + B w) + d ẇ = d/dt of `integral`, shape of ``w``; ``dw`` = ẇ."""
        return self.outputs(x, w, dw)[1]

    def outputs(self, x, w, dw, weights=None):
        """(D^{α−1} w, D^{α} w) = (C x + d w, C ẋ + d ẇ), C ẋ = (Σ C) w − (C ⊙ ω) · x; with the
        weights (C, d) given or computed (`weights`). ``x`` an array or a `ModalStage`."""
        C, d = self.weights() if weights is None else weights
        F = x.value if isinstance(x, ModalStage) else read(x, self.readout(C))
        return F[..., 0] + d * w, w * jnp.sum(C) - F[..., 1] + d * dw

    def readout(self, C):
        """(C, C ⊙ ω): the functionals of x that `outputs` reads, (2, N + 1)."""
        return jnp.stack([C, jnp.asarray(self.poles(), jnp.result_type(C)) * C])

    def rate(self, w, C):
        """ẋ as a `ModalRate` (its input w), for an RK step that forms its stages directly."""
        return ModalRate(w, self.readout(C), tuple(map(float, self.poles())))
