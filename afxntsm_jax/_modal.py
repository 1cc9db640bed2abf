"""Diagonal linear states, ẋ = w − ω ⊙ x, read through linear functionals, in an explicit RK step.

The fractional filter (`FractionalOperator`) is such a state: N + 1 modes per joint, driven by
one input w per joint, read only through the functionals L x = (C x, (C ⊙ ω) x). An explicit RK
step forms each stage state from the one before (x_s = x + h Σ_r a_sr k_r, k_r = w_r − ω x_r):
a chain of element-wise operations through the stages, each read by the next stage and by the
readout, which the scalarised program recomputes (XLA's fusion copies) or reads entry by entry
in every fusion that uses it. For a diagonal linear state the chain has a closed form in the
step-start x and the stage inputs w_1 … w_{s−1}:

    x_s = p_s ⊙ x + Σ_{t<s} g_st ⊙ w_t,        p_1 = 1,
    p_s = 1 − h Σ_r a_sr ω p_r,     g_st = h a_st − h Σ_r a_sr ω g_rt,

and the step's result the same with the weights b; p and g depend on h and ω alone (NumPy, once
per program). So a stage's readout is L x_s = (L ⊙ p_s) x + Σ_t (L g_st) w_t: one product with the
carried x (one array product in the scalarised program, `_fast._scalarize.ARRAY_CONTRACTION`) and
scalars, and x_s itself is never formed. The same RK step algebraically (tests/test_modal.py).

`ModalRate` is such a state's derivative as the RK step sees it (its input w and readout L);
`ModalStage` a stage state as the law sees it (its readout only); `stage` forms either.
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


class ModalRate(eqx.Module):
    """ẋ = w[..., None] − ω ⊙ x, kept as its input ``w`` (...), with the state's ``readout`` L
    (k, N + 1) and ``omega`` (N + 1 floats, static)."""

    w: jnp.ndarray
    readout: jnp.ndarray
    omega: tuple = eqx.field(static=True)


class ModalStage(eqx.Module):
    """An RK stage state x_s of a `ModalRate` state, given by its readout ``value`` = x_s @ L.T."""

    value: jnp.ndarray


def read(x, L):
    """x @ L.T, (..., k), as k matrix–vector products (which XLA fuses as multiply–reduce in an
    array program, where one matrix product is a library call: the B = 64 AFONTSM loop 2× slower)."""
    return jnp.stack([x @ row for row in L], -1)


def is_rate(v) -> bool:
    return isinstance(v, ModalRate)


def diagonal_rate(w, omega, x):
    """ẋ = w − ω ⊙ x as an array: ``w`` (...), ``omega`` (N + 1,) constants, ``x`` (..., N + 1)."""
    return w[..., None] - jnp.asarray(np.asarray(omega), jnp.result_type(x)) * x


def materialise(dz, z):
    """``dz`` with each `ModalRate` replaced by the array w − ω ⊙ x (x its state in ``z``)."""
    return jax.tree_util.tree_map(lambda r, x: diagonal_rate(r.w, r.omega, x) if is_rate(r) else r, dz, z,
                                  is_leaf=is_rate)


@functools.lru_cache(maxsize=64)
def coefficients(a_lower: tuple, b: tuple, h: float, omega: tuple):
    """(p_s, (g_s1, …)) of stages 2 … S and, last, of the step's result (module docstring)."""
    om = np.asarray(omega, np.float64)
    zero = np.zeros_like(om)
    p, g, out = [np.ones_like(om)], [[]], []  # stage 1: x_1 = x
    for a in (*a_lower, b):
        ps = 1 - h * sum((a_r * om * p[r] for r, a_r in enumerate(a)), zero)
        gs = [h * a[t] - h * sum((a[r] * om * g[r][t] for r in range(t + 1, len(a))), zero) for t in range(len(a))]
        p.append(ps)
        g.append(gs)
        out.append((ps, gs))
    return tuple(out)


def stage(x, rates, a_lower, b, h: float):
    """From the step-start ``x`` and the `ModalRate`s of the stages so far: the `ModalStage` of
    the next stage, or, once every stage has its rate, the step's result x + h Σ b_r k_r."""
    key = (tuple(tuple(map(float, a)) for a in a_lower), tuple(map(float, b)), float(h), rates[0].omega)
    p, g = coefficients(*key)[len(rates) - 1]
    cast = lambda v: jnp.asarray(v, x.dtype)  # noqa: E731
    ws = [r.w[..., None] for r in rates]
    if len(rates) == len(b):
        return functools.reduce(jnp.add, (cast(gt) * w for gt, w in zip(g, ws)), cast(p) * x)
    L = rates[0].readout
    return ModalStage(functools.reduce(jnp.add, (w * (L @ cast(gt)) for gt, w in zip(g, ws)), read(x, cast(p) * L)))
