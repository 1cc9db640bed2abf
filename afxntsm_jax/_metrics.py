"""Trajectory metrics accumulated on the output grid, without dense storage (SPEC §5).

`init` → `update` at every grid point → `finalize`. The same accumulator serves
one dense run and a batch, so a metric is defined once.
"""

from typing import NamedTuple

import jax.numpy as jnp

from ._numerics import safe_norm, safe_sqrt


class MetricState(NamedTuple):
    n_points: jnp.ndarray
    sum_e2: jnp.ndarray  # (n,) Σ e_k²
    max_abs_u: jnp.ndarray  # (n,)
    energy: jnp.ndarray  # ∫‖u‖² dt (trapezoid)
    total_variation: jnp.ndarray  # (n,) Σ |u_{k+1} − u_k|
    u_prev: jnp.ndarray  # (n,)
    post_sum_e2: jnp.ndarray  # (n,) over t_k ≥ t_f
    post_n: jnp.ndarray
    post_peak: jnp.ndarray  # (n,) max |e| over t_k ≥ t_f
    t_last_e_out: jnp.ndarray  # last t_k with max_i |e_i| > ε
    t_last_s_out: jnp.ndarray  # last t_k with ‖s‖ > ε_s
    min_margin: jnp.ndarray  # min_k Assumption-1 margin
    xi_hat: jnp.ndarray  # (3,) latest Ξ̂
    saturated_time: jnp.ndarray  # (n,) ∫ 1{|u_i| ≥ limit_i} dt (trapezoid)
    overshoot: jnp.ndarray  # (n,) ∫ max(|u_i| − limit_i, 0) / limit_i dt (trapezoid)


class Metrics(NamedTuple):
    """Per-trajectory metrics. Times in s, angles in rad, torques in N·m.

    ``post_fault_*`` are NaN when the fault never occurs within the horizon;
    ``settling_time``/``reaching_time`` are inf when the run never settles.
    """

    rms: jnp.ndarray  # (n,) RMS of e_i over the grid (the paper's metric)
    max_abs_u: jnp.ndarray  # (n,)
    energy: jnp.ndarray  # ∫‖u‖² dt, N²·m²·s
    chattering: jnp.ndarray  # (n,) total variation of u_i per second, N·m/s
    post_fault_rms: jnp.ndarray  # (n,)
    post_fault_peak: jnp.ndarray  # (n,)
    settling_time: jnp.ndarray  # first t with max_i |e_i| ≤ ε until T
    reaching_time: jnp.ndarray  # first t with ‖s‖ ≤ ε_s until T
    assumption1_margin: jnp.ndarray  # min over t of Ξ1 + Ξ2‖q‖ + Ξ3‖q̇‖² − ‖Ξ̃‖
    xi_hat_final: jnp.ndarray  # (3,)
    saturated_fraction: jnp.ndarray  # (n,) fraction of [0, T] with the actuator at its torque limit
    overshoot: jnp.ndarray  # (n,) time mean over [0, T] of the commanded |u_i| beyond the limit, / limit


def init(n: int, dtype) -> MetricState:
    z = jnp.zeros(n, dtype)
    zs = jnp.zeros((), dtype)
    return MetricState(
        n_points=zs, sum_e2=z, max_abs_u=z, energy=zs, total_variation=z, u_prev=z,
        post_sum_e2=z, post_n=zs, post_peak=z, t_last_e_out=zs - 1, t_last_s_out=zs - 1,
        min_margin=zs + jnp.inf, xi_hat=jnp.zeros(3, dtype), saturated_time=z, overshoot=z,
    )


def update(m: MetricState, t, out, weight, t_f, epsilon, epsilon_s) -> MetricState:
    """Adds grid point (t, out); ``weight`` is its trapezoid weight (dt/2 at the ends)."""
    e2, abs_u, u = out.e**2, jnp.abs(out.u), out.u
    first = m.n_points == 0
    post = t >= t_f
    return MetricState(
        n_points=m.n_points + 1,
        sum_e2=m.sum_e2 + e2,
        max_abs_u=jnp.maximum(m.max_abs_u, abs_u),
        energy=m.energy + weight * jnp.sum(u * u),
        total_variation=m.total_variation + jnp.where(first, 0, jnp.abs(u - m.u_prev)),
        u_prev=u,
        post_sum_e2=m.post_sum_e2 + jnp.where(post, e2, 0),
        post_n=m.post_n + post,
        post_peak=jnp.where(post, jnp.maximum(m.post_peak, jnp.abs(out.e)), m.post_peak),
        t_last_e_out=jnp.where(jnp.max(jnp.abs(out.e)) > epsilon, t, m.t_last_e_out),
        t_last_s_out=jnp.where(safe_norm(out.s) > epsilon_s, t, m.t_last_s_out),
        min_margin=jnp.minimum(m.min_margin, out.a1_margin),
        xi_hat=out.xi_hat,
        saturated_time=m.saturated_time + weight * out.saturated,
        overshoot=m.overshoot + weight * out.overshoot,
    )


def _first_time_inside(t_last_out, t_final, dt):
    """First grid time after the last one outside the band; inf if outside at T."""
    never_out = t_last_out < 0
    out_at_end = t_last_out >= t_final - dt / 2
    return jnp.where(never_out, 0.0, jnp.where(out_at_end, jnp.inf, t_last_out + dt))


def finalize(m: MetricState, t_final, dt) -> Metrics:
    post_n = jnp.where(m.post_n > 0, m.post_n, 1)
    has_post = m.post_n > 0
    return Metrics(
        rms=safe_sqrt(m.sum_e2 / m.n_points),
        max_abs_u=m.max_abs_u,
        energy=m.energy,
        chattering=m.total_variation / t_final,
        post_fault_rms=jnp.where(has_post, safe_sqrt(m.post_sum_e2 / post_n), jnp.nan),
        post_fault_peak=jnp.where(has_post, m.post_peak, jnp.nan),
        settling_time=_first_time_inside(m.t_last_e_out, t_final, dt),
        reaching_time=_first_time_inside(m.t_last_s_out, t_final, dt),
        assumption1_margin=m.min_margin,
        xi_hat_final=m.xi_hat,
        saturated_fraction=m.saturated_time / t_final,
        overshoot=m.overshoot / t_final,
    )
