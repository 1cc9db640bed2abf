"""Vectorisable sin/cos, exp and log, substituted by `scalarize` (issue 7).

XLA on CPU lowers ``sin``/``cos`` to scalar libm calls and its float64 ``exp``
and ``log`` to slow expansions, which left the batched closed loop bound by
them. These versions are plain element-wise arithmetic that XLA fuses and
vectorises: Cody–Waite reduction by π/2 and the fdlibm/Cephes minimax kernels
(sin/cos), Cody–Waite by ln 2 and a Taylor kernel (exp), and the fdlibm kernel on
the mantissa obtained by bit manipulation (log). Each result is "materialised"
(`_materialise`; exp's last step is a divide already; sin/cos their two polynomials, before the
quadrant's selects, and for several angles per member the results as well) so that XLA computes it
once rather than once per consumer: a divide, which XLA will not duplicate (without it the loops run 2.6× slower;
cheaper barriers, a one-term reduce or a size-1 reduce-window, are simplified away before fusion).

Accuracy (tests/test_elementary.py): float64 sin/cos within 1.2e-16 absolute of
libm for |x| ≤ 1e5, log within 1 ulp; float32 within 2 ulp of float64 libm.
For |x| beyond ~1e6 the reduction is backward-stable rather than exact (the
error is a few ulp of x, the conditioning of sin itself there).

Each is a primitive of its own (`_primitive`): one equation in a traced program, whatever its
kernel's length, lowered as a call of one function per shape and dtype (which XLA inlines), with
the exact derivative rule on its own values (d(sin, cos) = (cos, −sin) dx, d exp x = exp(x) dx,
d log x = dx / x), so a gradient evaluates no further polynomial. (As `jax.custom_jvp` functions,
each call's kernel was re-traced by every transformation, `scalarize`, `batch_minor_vmap` and
reverse mode: the 2-DOF gradient's trace took 25 s, against 3–4 s as primitives.)
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir

# π/2 split for Cody–Waite: k·P1 and k·P2 are exact for |k| < 2^20 (float64), 2^15 (float32).
_PIO2 = {
    np.dtype("float64"): (1.57079632673412561417e00, 6.07710050630396597660e-11, 2.02226624879595063154e-21),
    np.dtype("float32"): (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8),
}
# sin r ≈ r + r³ S(r²), cos r ≈ 1 − r²/2 + r⁴ C(r²) on |r| ≤ π/4 (fdlibm __kernel_sin/cos; Cephes sinf/cosf).
_SIN = {
    np.dtype("float64"): (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
                          2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10),
    np.dtype("float32"): (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4),
}
_COS = {
    np.dtype("float64"): (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
                          -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11),
    np.dtype("float32"): (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5),
}
# log(1 + f) = f − f²/2 + s (f²/2 + R(s²)), s = f / (2 + f) (fdlibm __ieee754_log; musl logf).
_LOG = {
    np.dtype("float64"): (6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01,
                          2.222219843214978396e-01, 1.818357216161805012e-01, 1.531383769920937332e-01,
                          1.479819860511658591e-01),
    np.dtype("float32"): (0.66666662693, 0.40000972152, 0.28498786688, 0.24279078841),
}
_LN2 = {
    np.dtype("float64"): (6.93147180369123816490e-01, 1.90821492927058770002e-10),
    np.dtype("float32"): (6.9313812256e-01, 9.0580006145e-06),
}
# exp r ≈ Σ_{j ≤ 13} r^j / j! on |r| ≤ ln2 / 2 (truncation < 4e-18 relative); float64 only.
_EXP = tuple(1 / math.factorial(j) for j in range(14))
# 1.5·2^p, p the mantissa bits: for an integer-valued float |j| < 2^(p−1), the bits of j + 1.5·2^p
# end in those of j (two's complement), so a shift left by p puts j in the exponent field.
_MAGIC = {np.dtype("float64"): 1.5 * 2.0**52, np.dtype("float32"): 1.5 * 2.0**23}
# (integer type, mantissa bits, bit pattern of √2/2)
_BITS = {
    np.dtype("float64"): (jnp.int64, 52, 0x3FE6A09E667F3BCD),
    np.dtype("float32"): (jnp.int32, 23, 0x3F3504F3),
}


def _materialise(x, *ys):
    """ys unchanged, but divided by a runtime 1: XLA counts a divide as expensive and will
    not duplicate it (and the polynomial before it) into every consumer fusion."""
    one = 1 + 0 * jnp.where(jnp.isfinite(x), x, 0)
    return tuple(y / one for y in ys) if len(ys) > 1 else ys[0] / one


def _horner(z, coeffs):
    acc = coeffs[-1]
    for c in coeffs[-2::-1]:
        acc = c + z * acc
    return acc


def _primitive(name, kernel, jvp, n_out=1):
    """An element-wise primitive computing ``kernel`` (float arrays), differentiated by
    ``jvp(x, outs, dx)`` → tangents of the outputs, batched element-wise."""
    p = Primitive(name)
    p.multiple_results = n_out > 1
    p.def_impl(jax.jit(kernel))
    p.def_abstract_eval(lambda x: [x] * n_out if n_out > 1 else x)

    @functools.cache
    def closed(aval):
        return jax.make_jaxpr(kernel)(jax.ShapeDtypeStruct(aval.shape, aval.dtype))

    def lower(ctx, x):  # a call of one function per aval in the module (mlir caches it), inlined by XLA
        return mlir.core_call_lowering(ctx, x, name=name, call_jaxpr=closed(ctx.avals_in[0]))

    def jvp_rule(primals, tangents):
        (x,), (dx,) = primals, tangents
        outs = p.bind(x)
        return outs, jvp(x, outs, dx)

    mlir.register_lowering(p, lower)
    ad.primitive_jvps[p] = jvp_rule
    batching.primitive_batchers[p] = lambda args, dims: (p.bind(*args), [dims[0]] * n_out if n_out > 1 else dims[0])
    return p


def _sincos(x):
    dt = np.dtype(x.dtype)
    P1, P2, P3 = _PIO2[dt]
    k = jnp.round(x * (2 / np.pi))
    r = ((x - k * P1) - k * P2) - k * P3
    z = r * r
    sin_r = r + r * z * _horner(z, _SIN[dt])
    hz = 0.5 * z
    w = 1 - hz
    cos_r = w + (((1 - w) - hz) + z * z * _horner(z, _COS[dt]))
    # the two kernels materialised, not the results: XLA fuses each output with its own copy of
    # what it reads, so that materialised s and c each evaluated both polynomials (the quadrant's
    # selects are cheap to copy; the same bits)
    sin_r, cos_r = _materialise(x, sin_r, cos_r)
    quadrant = k - 4 * jnp.floor(k * 0.25)  # k mod 4, in {0, 1, 2, 3}
    odd = (quadrant == 1) | (quadrant == 3)
    s = jnp.where(odd, cos_r, sin_r)
    c = jnp.where(odd, sin_r, cos_r)
    s = jnp.where(quadrant >= 2, -s, s)
    c = jnp.where((quadrant == 1) | (quadrant == 2), -c, c)
    if x.ndim >= 2:  # several angles per member (a batch-minor (n, B) array): the results materialised
        s, c = _materialise(x, s, c)  # too, else XLA copies the selects into every fusion that reads them
    return s, c  # NaN for non-finite x, through r


sincos_p = _primitive("afx_sincos", _sincos, lambda x, sc, dx: [sc[1] * dx, -sc[0] * dx], n_out=2)


def sincos(x):
    """(sin x, cos x), element-wise; float32 or float64 (other dtypes use jnp)."""
    x = jnp.asarray(x)
    if np.dtype(x.dtype) not in _SIN:
        return jnp.sin(x), jnp.cos(x)
    return tuple(sincos_p.bind(x))


def _pow2(j, dt):
    """2^j for integer j (an integer array, or an integer-valued float one) within the normal
    exponent range, by bit assembly. A float j is not converted to an integer: the low bits of
    j + 1.5·2^p (p the mantissa bits) are j's (`_MAGIC`), since AVX2 has no vector float64 → int64
    conversion (LLVM emits one scalar conversion per lane: exp 1.35× slower on an AVX2 machine)."""
    itype, mbits, _ = _BITS[dt]
    one = lax.bitcast_convert_type(jnp.asarray(1, dt), itype)
    if jnp.issubdtype(j.dtype, jnp.floating):
        j = lax.bitcast_convert_type(j + _MAGIC[dt], itype)
    return lax.bitcast_convert_type(one + (j << mbits), dt)


def _exp(x):
    dt = np.dtype(x.dtype)
    hi, lo = _LN2[dt]
    xc = jnp.clip(x, -750.0, 710.0)
    k = jnp.round(xc * (1 / math.log(2)))
    r = (xc - k * hi) - k * lo
    half = jnp.floor(0.5 * k)
    # × 2^(k − half) as ÷ 2^(half − k): exact either way, so the same bits; the divide is the
    # materialisation (`_materialise`) itself, one divide fewer per call (NaN through r)
    return (_horner(r, _EXP) * _pow2(half, dt)) / _pow2(half - k, dt)


exp_p = _primitive("afx_exp", _exp, lambda x, y, dx: y * dx)


def exp(x):
    """e^x, element-wise. float64: 2^k e^r with r = x − k ln2 (Cody–Waite) and a
    degree-13 Taylor kernel; overflow to inf, underflow to 0. Other dtypes: jnp.exp
    (XLA's float32 exp already vectorises)."""
    x = jnp.asarray(x)
    return exp_p.bind(x) if np.dtype(x.dtype) == np.float64 else jnp.exp(x)


def _log(x):
    dt = np.dtype(x.dtype)
    itype, mbits, sqrt_half = _BITS[dt]
    bits = lax.bitcast_convert_type(x, itype)
    k = (bits - sqrt_half) >> mbits  # x = 2^k m with m in [√2/2, √2)
    m = x * _pow2(-(k >> 1), dt) * _pow2((k >> 1) - k, dt)  # × 2^{−k} in two exact halves
    k = k.astype(dt)
    f = m - 1
    s = f / (2 + f)
    z = s * s
    R = z * _horner(z, _LOG[dt])
    hfsq = 0.5 * f * f
    hi, lo = _LN2[dt]
    out = k * hi - ((hfsq - (s * (hfsq + R) + k * lo)) - f)
    special = jnp.where(x == 0, -jnp.inf, jnp.where(x == jnp.inf, jnp.inf, jnp.nan))
    return _materialise(x, jnp.where((x > 0) & (x < jnp.inf), out, special))


log_p = _primitive("afx_log", _log, lambda x, y, dx: dx / x)


def log(x):
    """Natural log, element-wise; exact for positive normal x, ±inf, NaN, 0 and x < 0 as jnp.log.

    Subnormal x is not handled exactly (the simulator floors |x| at tiny^{1/4} before logs).
    """
    x = jnp.asarray(x)
    return log_p.bind(x) if np.dtype(x.dtype) in _LOG else jnp.log(x)


materialise_p = _primitive("afx_materialise", lambda x: _materialise(x, x), None)
ad.deflinear2(materialise_p, lambda ct, x: [ct])  # the identity: tangents materialised, cotangents as they are


def materialise(x):
    """x, computed once: XLA will not recompute it (and what it depends on) in each of its consumer
    fusions (`_materialise`). Float arrays; linear, the identity to differentiation."""
    return materialise_p.bind(x)


#: The primitives of this module: element-wise, to the program transformations of `_fast`.
PRIMITIVES = frozenset({sincos_p, exp_p, log_p, materialise_p})


#: Element-wise primitives replaced by these implementations in `scalarize` and `batch_minor_vmap`:
#: (function, the index of the output to take or None).
SUBSTITUTE = {lax.sin_p: (sincos, 0), lax.cos_p: (sincos, 1), lax.exp_p: (exp, None), lax.log_p: (log, None)}
