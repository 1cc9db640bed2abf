"""Desired trajectories q_d(t) (§6, SPEC §2; sinusoids, waypoints, sampled splines) and the
external disturbance T_d(t).

Every reference is an `AbstractReference`: ``q_d(t)`` gives the n joint angles (rad) at the
scalar time t (s), in the dtype of t; calling it gives (q_d, q̇_d, q̈_d). Coefficients are
static (tuples of Python floats, compile-time constants in the dtype of t), so a reference is
hashable, adds no leaves to a system and is shared by every member of a batch.
"""

import abc
import csv
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._checks import check


def _coefficients(v) -> tuple:
    return tuple(float(x) for x in np.ravel(np.asarray(v, dtype=float)))


def _as_float_array(key: str, value) -> np.ndarray:
    """``value`` as a float64 NumPy array; a ValueError naming ``key`` if it is not numeric/rectangular."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{key} must be numbers (a rectangular array), got {value!r}") from None


def _show(v: np.ndarray):
    return v.item() if v.ndim == 0 else v.tolist()


def _rows(a: np.ndarray) -> tuple:
    """A 2-D array as a tuple of tuples of floats (hashable, static)."""
    return tuple(tuple(float(x) for x in row) for row in a)


def _float_dtype(t):
    """The dtype of t; the default float for integer t."""
    dt = jnp.result_type(t)
    return dt if jnp.issubdtype(dt, jnp.floating) else jnp.result_type(float)


def _check_times(key: str, times, *, nonnegative: bool) -> np.ndarray:
    """(K,) finite, strictly increasing, K >= 2 (and times[0] >= 0 if ``nonnegative``)."""
    t = _as_float_array(key, times)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"{key} must be a 1-D sequence of at least 2 times (s), got {_show(t)}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{key} must be finite, got {_show(t)}")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise ValueError(f"{key} must be strictly increasing, got {_show(t)} "
                         f"({key}[{k}] = {float(t[k])!r} <= {key}[{k - 1}] = {float(t[k - 1])!r})")
    if nonnegative and t[0] < 0:
        raise ValueError(f"{key} must start at or after 0 s, got {_show(t)}")
    return t


def _check_samples(key: str, values, k: int) -> np.ndarray:
    """(K, n) finite, n >= 1, one row per time."""
    v = _as_float_array(key, values)
    if v.ndim != 2 or v.shape[0] != k or v.shape[1] < 1:
        raise ValueError(f"{key} must have shape ({k}, n): one row of n >= 1 joint angles (rad) per time, "
                         f"got shape {v.shape}: {_show(v)}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{key} must be finite, got {_show(v)}")
    return v


class AbstractReference(eqx.Module):
    """A desired joint trajectory q_d(t), rad, for n joints.

    Subclasses implement `q_d` (elementwise smooth in t, twice differentiable) and `n`;
    `__call__` adds the derivatives.
    """

    @abc.abstractmethod
    def q_d(self, t):
        """q_d(t), rad: (n,) in the dtype of the scalar time t (s)."""

    @property
    @abc.abstractmethod
    def n(self) -> int:
        """Number of joints."""

    def __call__(self, t):
        """(q_d, q̇_d, q̈_d) at t, each (n,), the derivatives by forward-mode autodiff (jvp)."""
        one = jnp.ones_like(t)

        def qd_and_dqd(t):
            return jax.jvp(self.q_d, (t,), (one,))

        (qd, dqd), (_, ddqd) = jax.jvp(qd_and_dqd, (t,), (one,))
        return qd, dqd, ddqd


class ExponentialReference(AbstractReference):
    """q_d,i(t) = a_i + b_i e^{−t} + c_i e^{−4t} rad, per joint (the form of the §6 q_d).

    ``a``, ``b``, ``c``: n coefficients each. They are static (compile-time
    constants in the dtype of t), so a batch built by `broadcast_system` shares one
    reference instead of recomputing it for every member.
    """

    a: tuple = eqx.field(static=True, converter=_coefficients)
    b: tuple = eqx.field(static=True, converter=_coefficients)
    c: tuple = eqx.field(static=True, converter=_coefficients)

    def __check_init__(self):
        if not (len(self.a) == len(self.b) == len(self.c) >= 1):
            raise ValueError(f"reference coefficients a, b, c must all have n entries, got "
                             f"{len(self.a)}, {len(self.b)}, {len(self.c)}")

    @property
    def n(self) -> int:
        return len(self.a)

    def q_d(self, t):
        a, b, c = (jnp.asarray(v, jnp.result_type(t)) for v in (self.a, self.b, self.c))
        return a + b * jnp.exp(-t) + c * jnp.exp(-4 * t)


def paper_reference() -> ExponentialReference:
    """The §6 trajectory q_d(t) = (1.45 − 1.4e^{−t} + 0.6e^{−4t}, 1.25 + e^{−t} − 0.5e^{−4t}) rad."""
    return ExponentialReference(a=(1.45, 1.25), b=(-1.4, 1.0), c=(0.6, -0.5))


class SinusoidReference(AbstractReference):
    """q_d,i(t) = offset_i + amplitude_i · sin(2π · frequency_i · t + phase_i) rad, per joint.

    ``amplitude`` (rad), ``frequency`` (Hz), ``phase`` (rad), ``offset`` (rad): each a scalar
    or n values, broadcast to n = ``n_joints`` (default: the longest of them). Stored as
    static tuples of n floats.
    """

    amplitude: tuple = eqx.field(static=True)
    frequency: tuple = eqx.field(static=True)
    phase: tuple = eqx.field(static=True)
    offset: tuple = eqx.field(static=True)

    def __init__(self, amplitude, frequency, phase=0.0, offset=0.0, *, n_joints: int | None = None):
        given = {"amplitude": amplitude, "frequency": frequency, "phase": phase, "offset": offset}
        arrays = {}
        for name, value in given.items():
            key = f"reference.{name}"
            v = _as_float_array(key, value)
            if v.ndim > 1 or v.size == 0:
                raise ValueError(f"{key} must be a number or a 1-D sequence of n numbers, got {_show(v)}")
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{key} must be finite, got {_show(v)}")
            arrays[name] = np.atleast_1d(v)
        if n_joints is None:
            n = max(v.size for v in arrays.values())
        elif isinstance(n_joints, (int, np.integer)) and not isinstance(n_joints, bool) and n_joints >= 1:
            n = int(n_joints)
        else:
            raise ValueError(f"reference.n_joints must be an integer >= 1, got {n_joints!r}")
        for name, v in arrays.items():
            if v.size not in (1, n):
                raise ValueError(f"reference.{name} must have 1 or n = {n} entries, got {_show(v)}")
            setattr(self, name, tuple(float(x) for x in np.broadcast_to(v, (n,))))

    @property
    def n(self) -> int:
        return len(self.amplitude)

    def q_d(self, t):
        dtype = _float_dtype(t)
        t = jnp.asarray(t, dtype)
        omega = jnp.asarray(2 * np.pi * np.asarray(self.frequency), dtype)  # rad/s, rounded once
        amp, phase, offset = (jnp.asarray(v, dtype) for v in (self.amplitude, self.phase, self.offset))
        return offset + amp * jnp.sin(omega * t + phase)


class QuinticReference(AbstractReference):
    """Rest-to-rest minimum-jerk moves through waypoints, rad.

    ``times`` (K,), s: strictly increasing, K >= 2, times[0] >= 0; ``waypoints`` (K, n), rad.
    On [t_a, t_b] = [times[k], times[k+1]]: q_d = (1 − w)·q_a + w·q_b with
    w(τ) = 10τ³ − 15τ⁴ + 6τ⁵, τ = (t − t_a)/(t_b − t_a) clipped to [0, 1], so q_d holds
    waypoints[0] before times[0] and waypoints[-1] after times[-1]. q_d, q̇_d, q̈_d are
    continuous; q̇_d = q̈_d = 0 at every waypoint, which is hit exactly at its time.
    """

    times: tuple = eqx.field(static=True)
    waypoints: tuple = eqx.field(static=True)

    def __init__(self, times, waypoints):
        t = _check_times("reference.times", times, nonnegative=True)
        w = _check_samples("reference.waypoints", waypoints, t.size)
        self.times = tuple(float(x) for x in t)
        self.waypoints = _rows(w)

    @property
    def n(self) -> int:
        return len(self.waypoints[0])

    def q_d(self, t):
        dtype = _float_dtype(t)
        t = jnp.asarray(t, dtype)
        knots = jnp.asarray(self.times, dtype)
        points = jnp.asarray(self.waypoints, dtype)
        k = jnp.clip(jnp.searchsorted(knots, t, side="right") - 1, 0, len(self.times) - 2)
        t_a, t_b = knots[k], knots[k + 1]
        span = t_b - t_a
        span = jnp.where(span > 0, span, jnp.ones_like(span))  # knots merged by rounding (float32)
        tau = jnp.clip((t - t_a) / span, 0, 1)
        w = tau**3 * (10 + tau * (-15 + 6 * tau))
        return (1 - w) * points[k] + w * points[k + 1]


def _natural_spline(t: np.ndarray, y: np.ndarray):
    """Segment table of the natural cubic spline through (t_k, y_k), float64, linear beyond the ends.

    Returns ``anchors`` (K+1,) and ``coef`` (K+1, 4, n): on row i (i = searchsorted(t, x, 'right')),
    q = a + b s + c s² + d s³ with s = x − anchors[i]; row 0 is the line before t_0, row K the
    line after t_{K−1} (both with the end's value and slope), rows 1…K−1 the cubic segments.
    """
    k, n = y.shape
    h = np.diff(t)  # (K−1,)
    delta = np.diff(y, axis=0) / h[:, None]  # (K−1, n) secant slopes
    m = np.zeros((k, n))  # second derivatives; 0 at both ends (natural)
    if k > 2:  # tridiagonal system for M_1 … M_{K−2}, by the Thomas algorithm (diagonally dominant)
        sub, diag, sup = h[:-1], 2 * (h[:-1] + h[1:]), h[1:]
        rhs = 6 * (delta[1:] - delta[:-1])
        cp, dp = np.empty(k - 2), np.empty((k - 2, n))
        cp[0], dp[0] = sup[0] / diag[0], rhs[0] / diag[0]
        for i in range(1, k - 2):
            denom = diag[i] - sub[i] * cp[i - 1]
            cp[i] = sup[i] / denom
            dp[i] = (rhs[i] - sub[i] * dp[i - 1]) / denom
        m[k - 2] = dp[-1]
        for i in range(k - 4, -1, -1):
            m[i + 1] = dp[i] - cp[i] * m[i + 2]
    hc = h[:, None]
    b = delta - hc * (2 * m[:-1] + m[1:]) / 6  # slope at the left end of each segment
    slope_end = delta[-1] + h[-1] * (m[-2] + 2 * m[-1]) / 6
    cubic = np.stack([y[:-1], b, m[:-1] / 2, (m[1:] - m[:-1]) / (6 * hc)], axis=1)  # (K−1, 4, n)
    zero = np.zeros(n)
    left = np.stack([y[0], b[0], zero, zero])[None]
    right = np.stack([y[-1], slope_end, zero, zero])[None]
    coef = np.concatenate([left, cubic, right])
    anchors = np.concatenate([t[:1], t])
    return anchors, coef


def _is_number(field: str) -> bool:
    try:
        float(field)
    except ValueError:
        return False
    return True


class SplineReference(AbstractReference):
    """Natural cubic spline through samples (t_k, q_k), rad, extrapolated linearly beyond the ends.

    ``times`` (K,), s: strictly increasing, finite, K >= 2; ``values`` (K, n), rad. The spline is
    C² with q̈_d = 0 at both ends (natural), so the linear continuation (the end's value and
    slope) keeps q_d C² everywhere. Coefficients are computed once in NumPy (float64) and
    stored static; q_d is evaluated by `jnp.searchsorted` and Horner's rule. K = 2 gives the line.
    """

    times: tuple = eqx.field(static=True)
    values: tuple = eqx.field(static=True)
    anchors: tuple = eqx.field(static=True, repr=False)
    coefficients: tuple = eqx.field(static=True, repr=False)  # (K+1) × (a, b, c, d) × n

    def __init__(self, times, values):
        t = _check_times("reference.times", times, nonnegative=False)
        y = _check_samples("reference.values", values, t.size)
        anchors, coef = _natural_spline(t, y)
        self.times = tuple(float(x) for x in t)
        self.values = _rows(y)
        self.anchors = tuple(float(x) for x in anchors)
        self.coefficients = tuple(_rows(c) for c in coef)

    @classmethod
    def from_csv(cls, path) -> "SplineReference":
        """Reads columns t (s), q1 … qn (rad) from a comma-separated file.

        An optional header (a first line none of whose fields is a number, e.g. ``t,q1,q2``);
        blank lines are skipped; at least 2 data rows and 2 columns (t and one joint). Raises
        ValueError('PATH: line L[, column C]: problem') for a malformed file; OSError (e.g.
        FileNotFoundError) propagates.
        """
        name = os.fspath(path)
        with open(path, newline="", encoding="utf-8-sig") as f:
            lines = list(enumerate(csv.reader(f), start=1))
        lines = [(i, row) for i, row in lines if any(field.strip() for field in row)]
        header = lines.pop(0) if lines and not any(_is_number(x) for x in lines[0][1]) else None
        first = header or (lines[0] if lines else None)
        if first is not None and len(first[1]) < 2:
            raise ValueError(f"{name}: line {first[0]}: needs at least 2 columns (t, q1, …, qn), "
                             f"got {len(first[1])}: {','.join(first[1])!r}")
        width = len(first[1]) if first is not None else 2
        rows = []
        for i, row in lines:
            if len(row) != width:
                joints = ", ".join(f"q{j}" for j in range(1, width)) if width <= 3 else f"q1 … q{width - 1}"
                raise ValueError(f"{name}: line {i}: expected {width} columns (t, {joints}), "
                                 f"got {len(row)}: {','.join(row)!r}")
            numbers = []
            for j, field in enumerate(row, start=1):
                try:
                    x = float(field)
                except ValueError:
                    raise ValueError(f"{name}: line {i}, column {j}: not a number: {field.strip()!r}") from None
                if not np.isfinite(x):
                    raise ValueError(f"{name}: line {i}, column {j}: value must be finite, got {field.strip()!r}")
                numbers.append(x)
            if rows and numbers[0] <= rows[-1][1][0]:
                raise ValueError(f"{name}: line {i}, column 1: time must be strictly increasing, got "
                                 f"{numbers[0]!r} after {rows[-1][1][0]!r} (line {rows[-1][0]})")
            rows.append((i, numbers))
        if len(rows) < 2:
            raise ValueError(f"{name}: needs at least 2 data rows (t, q1, …, qn), got {len(rows)}")
        data = np.array([numbers for _, numbers in rows])
        return cls(data[:, 0], data[:, 1:])

    @property
    def n(self) -> int:
        return len(self.values[0])

    def q_d(self, t):
        dtype = _float_dtype(t)
        t = jnp.asarray(t, dtype)
        knots = jnp.asarray(self.times, dtype)
        i = jnp.searchsorted(knots, t, side="right")  # 0 … K: row of the segment table
        a, b, c, d = jnp.asarray(self.coefficients, dtype)[i]
        s = t - jnp.asarray(self.anchors, dtype)[i]
        return a + s * (b + s * (c + s * d))


class Disturbance(eqx.Module):
    """T_d(t) = amplitude ⊙ (1 − e^{−t}) N·m (§6: amplitude = (1, 1))."""

    amplitude: jnp.ndarray = eqx.field(converter=jnp.asarray)

    def __check_init__(self):
        check("disturbance", self.amplitude, lambda v: True, "finite values")

    def __call__(self, t):
        return self.amplitude * (1 - jnp.exp(-t))
