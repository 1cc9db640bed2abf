"""Reference trajectories q_d(t) (SPEC §2): derivatives, knots, CSV input, dtypes, the §6 q_d."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_allclose
from scipy.interpolate import CubicSpline

import afxntsm_jax as afx

QUINTIC_T = (0.0, 0.7, 1.5, 3.0)
QUINTIC_W = ((0.0, 1.0, -0.5), (1.2, -0.3, 0.25), (0.4, 0.9, 0.25), (-1.0, 0.0, 2.0))
SPLINE_T = (0.0, 0.3, 1.0, 1.7, 2.0, 3.5)
SPLINE_Y = np.column_stack([np.sin(np.array(SPLINE_T) * 2.1), np.array(SPLINE_T) ** 2 / 4 - 0.5])
H = 1e-6  # finite-difference step, s


def quintic():
    return afx.QuinticReference(QUINTIC_T, QUINTIC_W)


def spline():
    return afx.SplineReference(SPLINE_T, SPLINE_Y)


def sinusoid():
    return afx.SinusoidReference(amplitude=[0.5, 1.2, -0.3], frequency=[0.25, 1.0, 2.0], phase=[0.0, 1.0, -2.0],
                                 offset=0.1)


REFERENCES = {"exponential": afx.paper_reference, "sinusoid": sinusoid, "quintic": quintic, "spline": spline}
KNOTS = {"exponential": (), "sinusoid": (), "quintic": QUINTIC_T, "spline": SPLINE_T}


@eqx.filter_jit
def _vmapped(ref, ts):
    return jax.vmap(ref)(ts)


def _eval(ref, ts):
    """(q_d, q̇_d, q̈_d) at each of ts, each (len(ts), n), jit-compiled (a reference is static)."""
    return _vmapped(ref, jnp.asarray(ts))


@eqx.filter_jit
def _grad_of_acceleration(ref, ts):
    return jax.vmap(jax.grad(lambda t: jnp.sum(ref(t)[2])))(ts)


def _sample_times(knots, seed=0):
    """Random t in [−0.5, 4] plus t = knot ± (1e-4, 1e-3, 1e-2), none within 10 h of a knot."""
    rng = np.random.default_rng(seed)
    ts = np.concatenate([rng.uniform(-0.5, 4.0, 200)] + [np.array(knots) + d for d in (1e-4, -1e-4, 1e-3, -1e-3, 1e-2)])
    if len(knots):
        ts = ts[np.min(np.abs(ts[:, None] - np.array(knots)[None]), axis=1) > 10 * H]
    return ts


@pytest.mark.parametrize("name", REFERENCES)
def test_derivatives_match_central_differences(name):
    """q̇_d ≈ (q_d(t+h) − q_d(t−h))/2h and q̈_d ≈ same of q̇_d, h = 1e-6 s, away from knots by > 10 h.

    Error ≲ h²|q'''|/6 + ε|q̇|/h: at most 1.3e-8 seen here (sinusoid q̈); rtol 1e-8, atol 1e-7."""
    ref = REFERENCES[name]()
    ts = _sample_times(KNOTS[name])
    _, dq, ddq = _eval(ref, ts)
    up, down = _eval(ref, ts + H), _eval(ref, ts - H)
    assert_allclose(dq, (up[0] - down[0]) / (2 * H), rtol=1e-8, atol=1e-7)
    assert_allclose(ddq, (up[1] - down[1]) / (2 * H), rtol=1e-8, atol=1e-7)


def test_exponential_reference_unchanged():
    """paper_reference()(t) = the §6 q_d and its closed-form derivatives, to 1e-14."""
    ts = np.linspace(0.0, 10.0, 101)
    qd, dqd, ddqd = _eval(afx.paper_reference(), ts)
    e1, e4 = np.exp(-ts), np.exp(-4 * ts)
    assert_allclose(qd, np.column_stack([1.45 - 1.4 * e1 + 0.6 * e4, 1.25 + e1 - 0.5 * e4]), rtol=0, atol=1e-14)
    assert_allclose(dqd, np.column_stack([1.4 * e1 - 2.4 * e4, -e1 + 2.0 * e4]), rtol=0, atol=1e-14)
    assert_allclose(ddqd, np.column_stack([-1.4 * e1 + 9.6 * e4, e1 - 8.0 * e4]), rtol=0, atol=1e-14)
    assert isinstance(afx.paper_reference(), afx.AbstractReference)
    assert afx.paper_reference().n == 2


def test_abstract_reference_is_abstract():
    with pytest.raises(TypeError):
        afx.AbstractReference()


def test_sinusoid_closed_form():
    ref = sinusoid()
    ts = np.linspace(-1.0, 5.0, 301)
    qd, dqd, ddqd = _eval(ref, ts)
    a, f, p = np.array([0.5, 1.2, -0.3]), np.array([0.25, 1.0, 2.0]), np.array([0.0, 1.0, -2.0])
    w, arg = 2 * np.pi * f, 2 * np.pi * f * ts[:, None] + p
    assert_allclose(qd, 0.1 + a * np.sin(arg), rtol=0, atol=1e-12)
    assert_allclose(dqd, a * w * np.cos(arg), rtol=0, atol=1e-12)
    assert_allclose(ddqd, -a * w**2 * np.sin(arg), rtol=0, atol=1e-12)


def test_sinusoid_broadcasting_and_validation():
    ref = afx.SinusoidReference(0.5, 2.0, n_joints=4)
    assert ref.n == 4 and ref.amplitude == (0.5,) * 4 and ref.phase == (0.0,) * 4
    assert afx.SinusoidReference([1.0, 2.0], 1.0).frequency == (1.0, 1.0)
    with pytest.raises(ValueError, match=r"reference\.phase must have 1 or n = 2 entries, got \[0.0, 1.0, 2.0\]"):
        afx.SinusoidReference([1.0, 2.0], 1.0, phase=[0.0, 1.0, 2.0], n_joints=2)
    with pytest.raises(ValueError, match=r"reference\.amplitude must be finite, got \[1.0, nan\]"):
        afx.SinusoidReference([1.0, np.nan], 1.0)
    with pytest.raises(ValueError, match=r"reference\.frequency must be a number or a 1-D sequence"):
        afx.SinusoidReference(1.0, [[1.0]])
    with pytest.raises(ValueError, match=r"reference\.offset must be numbers"):
        afx.SinusoidReference(1.0, 1.0, offset="x")
    with pytest.raises(ValueError, match=r"reference\.n_joints must be an integer >= 1, got 0"):
        afx.SinusoidReference(1.0, 1.0, n_joints=0)


def test_quintic_hits_waypoints_at_rest():
    """q_d(times[k]) == waypoints[k] exactly; q̇_d = q̈_d = 0 there (atol 1e-12)."""
    qd, dqd, ddqd = _eval(quintic(), QUINTIC_T)
    assert np.array_equal(np.asarray(qd), np.array(QUINTIC_W))
    assert_allclose(dqd, 0, rtol=0, atol=1e-12)
    assert_allclose(ddqd, 0, rtol=0, atol=1e-12)


def test_quintic_held_outside_and_continuous():
    """Constant before times[0] and after times[-1]; q, q̇, q̈ continuous at t_k ± 1e-9 (atol 1e-6)."""
    ref = quintic()
    before, after = _eval(ref, [-5.0, -1e-9]), _eval(ref, [3.0 + 1e-9, 10.0, 1e6])
    for got, w in ((before, QUINTIC_W[0]), (after, QUINTIC_W[-1])):
        assert np.array_equal(np.asarray(got[0]), np.broadcast_to(w, got[0].shape))
        assert np.all(np.asarray(got[1]) == 0) and np.all(np.asarray(got[2]) == 0)
    left, right = _eval(ref, np.array(QUINTIC_T) - 1e-9), _eval(ref, np.array(QUINTIC_T) + 1e-9)
    for lft, rgt in zip(left, right):  # |q'''| ≤ 60 Δq / T³ ≈ 200: jumps over 2e-9 s ≲ 1e-6
        assert_allclose(lft, rgt, rtol=0, atol=1e-6)
    # a segment's midpoint: q = (q_a + q_b)/2 (w(1/2) = 1/2), q̈ = 0
    qd, _, ddqd = _eval(ref, [(QUINTIC_T[1] + QUINTIC_T[2]) / 2])
    assert_allclose(qd[0], (np.array(QUINTIC_W[1]) + QUINTIC_W[2]) / 2, rtol=0, atol=1e-15)
    assert_allclose(ddqd, 0, rtol=0, atol=1e-12)


@pytest.mark.parametrize("times, waypoints, match", [
    ([0.0, 2.0, 1.0], [[0.0]] * 3,
     r"reference\.times must be strictly increasing, got \[0\.0, 2\.0, 1\.0\] "
     r"\(reference\.times\[2\] = 1\.0 <= reference\.times\[1\] = 2\.0\)$"),
    ([0.0, 1.0, 1.0], [[0.0]] * 3, r"reference\.times must be strictly increasing, got \[0\.0, 1\.0, 1\.0\]"),
    ([1.0], [[0.0]], r"reference\.times must be a 1-D sequence of at least 2 times \(s\), got \[1\.0\]"),
    ([0.0, np.inf], [[0.0]] * 2, r"reference\.times must be finite, got \[0\.0, inf\]"),
    ([-1.0, 1.0], [[0.0]] * 2, r"reference\.times must start at or after 0 s, got \[-1\.0, 1\.0\]"),
    ([0.0, 1.0], [[0.0, np.nan], [1.0, 1.0]], r"reference\.waypoints must be finite, got \[\[0\.0, nan\]"),
    ([0.0, 1.0, 2.0], [[0.0, 1.0], [1.0, 2.0]], r"reference\.waypoints must have shape \(3, n\).*got shape \(2, 2\)"),
    ([0.0, 1.0], [0.0, 1.0], r"reference\.waypoints must have shape \(2, n\)"),
    ([0.0, 1.0], [[0.0], [1.0, 2.0]], r"reference\.waypoints must be numbers"),
])
def test_quintic_validation(times, waypoints, match):
    with pytest.raises(ValueError, match=match):
        afx.QuinticReference(times, waypoints)


def test_spline_interpolates_natural_c2_and_linear_beyond():
    ref = spline()
    t = np.array(SPLINE_T)
    qd, _, ddqd = _eval(ref, t)
    assert_allclose(qd, SPLINE_Y, rtol=0, atol=1e-12)
    assert_allclose(ddqd[np.array([0, -1])], 0, rtol=0, atol=1e-12)  # natural end conditions
    # left/right limits at t_k ± 1e-9 s: |q'''| ≤ 11 here, so q̈ jumps ≲ 2.2e-8 (atol 1e-7)
    left, right = _eval(ref, t - 1e-9), _eval(ref, t + 1e-9)
    for lft, rgt in zip(left, right):
        assert_allclose(lft, rgt, rtol=0, atol=1e-7)
    # SciPy's natural cubic spline, inside
    ts = np.linspace(0.0, 3.5, 71)
    cs = CubicSpline(t, SPLINE_Y, bc_type="natural")
    inside = _eval(ref, ts)
    for k in range(3):
        assert_allclose(inside[k], cs(ts, k), rtol=1e-12, atol=1e-12)
    # beyond the ends: the line through the end with the end's slope
    for t_end, ts_out in ((t[0], np.array([-3.0, -0.5, -1e-6])), (t[-1], np.array([3.5 + 1e-6, 4.0, 20.0]))):
        out = _eval(ref, ts_out)
        slope = cs(t_end, 1)
        assert_allclose(out[0], cs(t_end) + (ts_out - t_end)[:, None] * slope, rtol=1e-12, atol=1e-12)
        assert_allclose(out[1], np.broadcast_to(slope, out[1].shape), rtol=1e-12, atol=1e-12)
        assert np.all(np.asarray(out[2]) == 0)


def test_spline_two_samples_is_a_line():
    ref = afx.SplineReference([1.0, 3.0], [[0.0, 1.0], [1.0, -1.0]])
    qd, dqd, ddqd = _eval(ref, [0.0, 1.0, 2.0, 3.0, 4.0])
    assert_allclose(qd, [[-0.5, 2.0], [0.0, 1.0], [0.5, 0.0], [1.0, -1.0], [1.5, -2.0]], rtol=0, atol=1e-15)
    assert_allclose(dqd, np.broadcast_to([0.5, -1.0], (5, 2)), rtol=0, atol=1e-15)
    assert np.all(np.asarray(ddqd) == 0)


@pytest.mark.parametrize("header", [True, False])
def test_csv_round_trip(tmp_path, header):
    path = tmp_path / "ref.csv"
    rows = "\n".join(",".join(repr(float(x)) for x in (t, *q)) for t, q in zip(SPLINE_T, SPLINE_Y))
    path.write_text(("\ufefft, q1, q2\n" if header else "") + rows + "\n\n", encoding="utf-8")  # with a BOM
    ref = afx.SplineReference.from_csv(path)
    assert ref == spline() and hash(ref) == hash(spline())
    assert ref.n == 2 and ref.times == SPLINE_T


@pytest.mark.parametrize("text, match", [
    ("t,q1\n0,0\n1,nan\n", r"line 3, column 2: value must be finite, got 'nan'"),
    ("t,q1\n0,0\ninf,1\n", r"line 3, column 1: value must be finite, got 'inf'"),
    ("0,0\n1,1\n1,2\n", r"line 3, column 1: time must be strictly increasing, got 1\.0 after 1\.0 \(line 2\)"),
    ("0,0\n2,1\n1,2\n", r"line 3, column 1: time must be strictly increasing, got 1\.0 after 2\.0"),
    ("t,q1,q2\n0,0,0\n1,1\n", r"line 3: expected 3 columns \(t, q1, q2\), got 2: '1,1'"),
    ("0,0,0,0\n1,1,1\n", r"line 2: expected 4 columns \(t, q1 … q3\), got 3"),
    ("t\n0\n1\n", r"line 1: needs at least 2 columns \(t, q1, …, qn\), got 1: 't'"),
    ("0\n1\n", r"line 1: needs at least 2 columns"),
    ("t,q1\n0,0\n", r"needs at least 2 data rows \(t, q1, …, qn\), got 1"),
    ("", r"needs at least 2 data rows \(t, q1, …, qn\), got 0"),
    ("t,q1\n0,0\n1,abc\n", r"line 3, column 2: not a number: 'abc'"),
    ("0,abc\n1,0\n2,1\n", r"line 1, column 2: not a number: 'abc'"),  # not a header: it has a number
    ("t,q1\n", r"needs at least 2 data rows \(t, q1, …, qn\), got 0"),
])
def test_csv_bad_files(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=r"^.*bad\.csv: " + match) as info:
        afx.SplineReference.from_csv(path)
    assert "\n" not in str(info.value)


def test_csv_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        afx.SplineReference.from_csv(tmp_path / "missing.csv")


@pytest.mark.parametrize("times, values, match", [
    ([0.0, 2.0, 1.0], [[0.0]] * 3, r"reference\.times must be strictly increasing, got \[0\.0, 2\.0, 1\.0\]"),
    ([0.0, 1.0], [[0.0], [np.nan]], r"reference\.values must be finite, got \[\[0\.0\], \[nan\]\]"),
    ([0.0, 1.0], [[0.0, 1.0]], r"reference\.values must have shape \(2, n\)"),
])
def test_spline_validation(times, values, match):
    with pytest.raises(ValueError, match=match):
        afx.SplineReference(times, values)


@pytest.mark.parametrize("name", REFERENCES)
def test_float32_and_finite_gradients_at_knots(name):
    """In the dtype of t (float32 ≈ float64 to 1e-5 relative to the scale); grad and jvp finite at knots."""
    ref = REFERENCES[name]()
    ts = np.concatenate([np.linspace(-0.5, 4.0, 19), KNOTS[name]])
    out32 = _eval(ref, ts.astype(np.float32))
    out64 = _eval(ref, ts)
    for a, b in zip(out32, out64):
        assert a.dtype == jnp.float32 and a.shape == (ts.size, ref.n)
        scale = float(jnp.max(jnp.abs(b))) + 1
        assert_allclose(a, b, rtol=0, atol=1e-5 * scale)
    if name == "quintic":  # waypoints hit exactly in float32 too
        assert np.array_equal(np.asarray(_eval(ref, np.float32(QUINTIC_T))[0]), np.float32(QUINTIC_W))
    for dtype in (jnp.float32, jnp.float64):
        g = _grad_of_acceleration(ref, jnp.asarray(ts, dtype))  # d(Σ q̈_d)/dt: third derivative
        assert g.dtype == dtype and bool(jnp.all(jnp.isfinite(g)))


@pytest.mark.parametrize("name", REFERENCES)
def test_static_hashable_and_jit_friendly(name):
    ref = REFERENCES[name]()
    assert hash(ref) == hash(REFERENCES[name]()) and ref == REFERENCES[name]()
    assert jax.tree_util.tree_leaves(ref) == []  # all static: nothing to cast, vmap or differentiate
    f = eqx.filter_jit(lambda r, t: r(t))
    assert_allclose(f(ref, jnp.asarray(0.25))[0], ref(jnp.asarray(0.25))[0], rtol=0, atol=1e-15)  # jit may fuse (1 ulp)


def test_plugs_into_the_closed_loop():
    """A quintic reference swapped into the §6 loop: 0.05 s simulated, outputs.q_d = the reference."""
    ref = afx.QuinticReference([0.0, 0.04], [afx.PAPER_Q0, [1.2, 1.4]])
    system = eqx.tree_at(lambda s: s.reference, afx.paper_system(2), ref)
    sol = afx.simulate(system, jnp.array(afx.PAPER_Q0), jnp.array(afx.PAPER_DQ0), afx.SimOptions(t1=0.05))
    assert sol.status == "ok"
    assert_allclose(sol.trajectory.outputs.q_d, _eval(ref, sol.trajectory.t)[0], rtol=0, atol=1e-15)
