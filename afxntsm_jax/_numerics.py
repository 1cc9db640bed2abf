"""Gradient-safe numerics: powers, sig, sign, norms (SPEC §3).

Every function here is finite in value *and* gradient at 0, by the double
`jnp.where` trick: the unsafe branch is evaluated on a substituted, harmless
argument, so its (discarded) derivative cannot be NaN.
"""

import jax.numpy as jnp
from jax import lax
import jax.scipy.linalg as jsl


def reverse_cumsum(x, axis=-1):
    """Suffix sums Σ_{k≥i} x_k along ``axis`` (the inward pass of the rigid-body recursions)."""
    return jnp.flip(jnp.cumsum(jnp.flip(x, axis), axis=axis), axis)


def mirror_lower(A):
    """The symmetric matrix with A's entries on and below its diagonal (the arms' ``M_lower``)."""
    return jnp.tril(A) + jnp.swapaxes(jnp.tril(A, -1), -1, -2)


def safe_log_abs(x, grad_floor=0.0):
    """(log max(|x|, x_min), x ≠ 0): the log shared by every power of x.

    Zero entries get log 1 = 0 (their powers are masked to 0). |x| is floored at
    x_min = tiny^{1/4} of the dtype (≈1e-77 in float64, ≈1e-9.5 in float32) so
    that negative powers such as Π(e) ∝ |e|^{η1−1} and their gradients cannot
    overflow; the absolute change of |x|^p for p > 0 is below x_min^p.

    ``grad_floor`` δ > 0 makes the derivative a surrogate: entries with |x| ≤ δ
    pass no derivative through the log (so d|x|^p/dx = 0 there, and at most
    p δ^{p−1} in magnitude outside); values are unchanged.
    """
    nonzero = x != 0
    x_min = jnp.finfo(jnp.result_type(x)).tiny ** 0.25
    x = jnp.where(jnp.abs(x) > grad_floor, x, lax.stop_gradient(x))
    return jnp.log(jnp.maximum(jnp.abs(jnp.where(nonzero, x, 1)), x_min)), nonzero


def abs_pow(x, p, log_abs=None):
    """|x|^p element-wise, defined as 0 at x = 0 for every p.

    For p < 0 this is the convention of Π(e) (eq. 18): the singular value at
    e = 0 is replaced by 0. Pass ``log_abs = safe_log_abs(x)`` to share one log
    between several powers of the same x.
    """
    la, nonzero = safe_log_abs(x) if log_abs is None else log_abs
    return jnp.where(nonzero, jnp.exp(p * la), 0)


def sign(x, phi=0.0):
    """sign(x); with a boundary-layer width φ > 0 the smoothed x / (|x| + φ).

    φ = 0 gives the exact sign (0 at x = 0, zero gradient elsewhere); φ may be
    a traced array, so it can be annealed during tuning.
    """
    smooth = phi > 0
    phi_s = jnp.where(smooth, phi, 1)
    return jnp.where(smooth, x / (jnp.abs(x) + phi_s), jnp.sign(x))


def sig(x, p, log_abs=None):
    """sig^p(x) = |x|^p sign(x) (eq. 8), 0 at x = 0."""
    return abs_pow(x, p, log_abs) * jnp.sign(x)


def safe_norm(x, axis=-1):
    """Euclidean norm ‖x‖ with gradient 0 (not NaN) at x = 0."""
    sq = jnp.sum(x * x, axis=axis)
    nonzero = sq > 0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1)), 0)


def safe_sqrt(x):
    """√x for x ≥ 0 with gradient 0 at x = 0."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1)), 0)


#: Largest n for which `solve_small` unrolls its factorisation (beyond: LAPACK's Cholesky).
UNROLL_MAX_N = 12


def solve_small(A, b):
    """A⁻¹ b for a small symmetric positive-definite A (n×n), batched over leading axes, reading
    A on and below its diagonal only (the arms' ``M_lower``).

    n = 2 uses the closed-form inverse; n ≤ `UNROLL_MAX_N` an unrolled LDLᵀ factorisation
    (no square root) with forward and back substitution, as element-wise operations on the
    entries (entries by `jnp.unstack`, whose transpose is one stack rather than a pad per
    entry): on CPU a LAPACK call per batch member costs more than the whole solve, and these
    vectorise over a batch. Larger n use a Cholesky solve.
    """
    n = A.shape[-1]
    if n == 2:
        (a, _), (c, d) = (jnp.unstack(row, axis=-1) for row in jnp.unstack(A, axis=-2))
        b0, b1 = jnp.unstack(b, axis=-1)
        det = a * d - c * c
        return jnp.stack([(d * b0 - c * b1) / det, (a * b1 - c * b0) / det], axis=-1)
    if n > UNROLL_MAX_N:
        L = jnp.linalg.cholesky(A, symmetrize_input=False)
        return jsl.cho_solve((L, True), b)
    a = [jnp.unstack(row, axis=-1) for row in jnp.unstack(A, axis=-2)]  # lower triangle used
    L, D = [[None] * n for _ in range(n)], [None] * n
    for j in range(n):
        LD = [L[j][k] * D[k] for k in range(j)]  # L_jk D_k
        D[j] = a[j][j] - sum((LD[k] * L[j][k] for k in range(j)), jnp.zeros_like(a[j][j]))
        for i in range(j + 1, n):
            L[i][j] = (a[i][j] - sum((L[i][k] * LD[k] for k in range(j)), jnp.zeros_like(a[i][j]))) / D[j]
    y = list(jnp.unstack(b, axis=-1))
    for i in range(n):  # L y = b
        for k in range(i):
            y[i] = y[i] - L[i][k] * y[k]
    x = [y[i] / D[i] for i in range(n)]
    for i in reversed(range(n)):  # Lᵀ x = D⁻¹ y
        for k in range(i + 1, n):
            x[i] = x[i] - L[k][i] * x[k]
    return jnp.stack(x, axis=-1)
