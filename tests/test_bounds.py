"""Fixed-time bounds (SPEC §6): eqs. 16/28/29/43 by hand, T* against quadrature and simulation."""

import contextlib
import io
import json
import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from scipy.integrate import quad

import afxntsm_jax as afx
from afxntsm_jax import cli
from afxntsm_jax._numerics import sig

from conftest import assert_allclose

PAPER = afx.PAPER_GAINS


def quad_settling(a, p, b, q, x0=math.inf):
    """∫₀^{x0} dx/(a x^p + b x^q) by QUADPACK, independent of the closed forms.

    [0, x_c] with the x^{−p} singularity as an algebraic weight; beyond x_c = (a/b)^{1/(q−p)}
    via x = 1/y, ∫ y^{q−2}/(a y^{q−p} + b) dy, again with an algebraic weight at y = 0.
    """
    xc = (a / b) ** (1 / (q - p))
    kw = dict(epsabs=0.0, epsrel=1e-13, limit=500)

    def head(c):
        return quad(lambda x: 1 / (a + b * x ** (q - p)), 0, c, weight="alg", wvar=(-p, 0), **kw)[0]

    def tail(c):
        return quad(lambda y: 1 / (a * y ** (q - p) + b), 0, c, weight="alg", wvar=(q - 2, 0), **kw)[0]

    if x0 <= xc:
        return head(x0)
    return head(xc) + tail(1 / xc) - (tail(1 / x0) if math.isfinite(x0) else 0.0)


def random_laws(n, seed):
    rng = np.random.default_rng(seed)
    a, b = np.exp(rng.uniform(np.log(0.1), np.log(100.0), (2, n)))
    return list(zip(a, rng.uniform(0.05, 0.95, n), b, rng.uniform(1.05, 4.0, n)))


@pytest.fixture(scope="module")
def fx():
    return afx.make_controller("fxntsm")


def test_paper_bounds_by_hand(fx):
    th1, th2, e1, e2 = PAPER["theta1"], PAPER["theta2"], PAPER["eta1"], PAPER["eta2"]
    g1, g2, g10, g20 = PAPER["gamma1"], PAPER["gamma2"], PAPER["gamma10"], PAPER["gamma20"]
    T1 = math.sqrt(2) / (2 ** (e1 / 2) * th1 * (1 - e1)) + math.sqrt(2) / (2 ** (e2 / 2) * th2 * (e2 - 1))  # eq. 16
    pa, pb = (g10 + 1) / 2, (g20 + 1) / 2
    T2 = 1 / (2**pa * g1 * (1 - pa)) + 1 / (2**pb * g2 * (pb - 1))  # eq. 28
    T10 = (math.sqrt(2) / (2 ** (g10 / 2) * g1 * (1 - g10)) + math.sqrt(2) / (2 ** (g20 / 2) * g2 * (g20 - 1))
           + T1)  # eq. 29, as printed
    assert_allclose(afx.T1(fx), T1, rtol=1e-13, atol=0)
    assert_allclose(afx.T2(fx), T2, rtol=1e-13, atol=0)
    assert_allclose(afx.T10(fx), T10, rtol=1e-13, atol=0)
    assert_allclose([afx.T1(fx), afx.T2(fx), afx.T10(fx)], [2.575, 0.098, 2.673], rtol=0, atol=5e-4)
    # T20 (eq. 43) reduces to T10 at Φ/V_a = 0 and, at Φ/V_a = r, scales eq. 42's σ's by (1 − r)^{exponent}.
    assert_allclose(afx.T20(fx, 0.0), T10, rtol=1e-13, atol=0)
    r = 0.7
    s1, s2 = 2**pa * g1 * (1 - r) ** pa, 2**pb * g2 * (1 - r) ** pb
    assert_allclose(afx.T20(fx, r), 2 / (s1 * (1 - g10)) + 2 / (s2 * (g20 - 1)) + T1, rtol=1e-13, atol=0)
    # AFxNTSM has the same surface and reaching law.
    assert_allclose(afx.T10(afx.make_controller("afxntsm")), T10, rtol=1e-13, atol=0)


def test_t20_grows_without_bound_as_ratio_tends_to_one(fx):
    t = np.asarray(afx.T20(fx, jnp.array([0.0, 0.5, 0.9, 0.99, 0.999])))
    assert np.all(np.diff(t) > 0)
    assert t[-1] > 10 * t[0]
    with pytest.raises(ValueError, match="ratio"):
        afx.T20(fx, 1.0)
    with pytest.raises(ValueError, match="ratio"):
        afx.T20(fx, -0.1)


def test_tight_bound_matches_quadrature():
    for a, p, b, q in random_laws(25, seed=0) + [(6.0, 0.8, 1.0, 1.5), (50.0, 0.65, 50.0, 1.5)]:
        assert_allclose(afx.tight_bound(a, p, b, q), quad_settling(a, p, b, q), rtol=1e-8, atol=0,
                        err_msg=f"a={a}, p={p}, b={b}, q={q}")


def test_scalar_settling_time_matches_quadrature_and_tends_to_tight_bound():
    x0 = np.array([1e-3, 0.3, 1.0, 30.0, 1e3, 1e6])
    for a, p, b, q in random_laws(10, seed=1):
        T = np.asarray(afx.scalar_settling_time(a, p, b, q, jnp.asarray(x0)))
        assert_allclose(T, [quad_settling(a, p, b, q, x) for x in x0], rtol=1e-8, atol=0,
                        err_msg=f"a={a}, p={p}, b={b}, q={q}")
        Tstar = float(afx.tight_bound(a, p, b, q))
        assert np.all(np.diff(T) >= 0) and np.all(T <= Tstar * (1 + 1e-13))  # = T* to rounding at 1e6
        # T* − T(x0) = ∫_{x0}^∞ ≤ ∫_{x0}^∞ dx/(b x^q) = x0^{1−q}/(b(q − 1)) (+ rounding of T*·I_z).
        assert np.all(Tstar - T <= x0 ** (1 - q) / (b * (q - 1)) + 1e-12 * Tstar)


def test_tight_bounds_are_below_lemma1_bounds(fx):
    for a, p, b, q in random_laws(25, seed=2):
        assert float(afx.tight_bound(a, p, b, q)) < float(afx.lemma1_bound(a, p, b, q))
    assert float(afx.T1_tight(fx)) < float(afx.T1(fx))
    assert float(afx.T2_tight(fx)) < float(afx.T2(fx))
    assert_allclose(afx.T10_tight(fx), afx.T1_tight(fx) + afx.T2_tight(fx), rtol=1e-15, atol=0)
    assert_allclose(afx.T1_tight(fx), afx.tight_bound(6.0, 0.8, 1.0, 1.5), rtol=1e-15, atol=0)
    assert_allclose(afx.T2_tight(fx), afx.tight_bound(50.0, 0.65, 50.0, 1.5), rtol=1e-15, atol=0)


@pytest.fixture(scope="module")
def simulate_scalar():
    """Time for ẋ = −a sig^p(x) − b sig^q(x) to reach |x| = ε, by Tsit5 with an event (vmapped over x0)."""

    @jax.jit
    @jax.vmap
    def time_to_eps(law, x0, eps):
        a, p, b, q = law
        term = diffrax.ODETerm(lambda t, x, args: -a * sig(x, p) - b * sig(x, q))
        event = diffrax.Event(lambda t, y, args, **kw: jnp.abs(y) - eps,
                              root_finder=optx.Newton(rtol=1e-12, atol=1e-14))
        dt0 = 1e-4 / (a * jnp.abs(x0) ** (p - 1) + b * jnp.abs(x0) ** (q - 1))  # 1e-4 of the initial time scale
        sol = diffrax.diffeqsolve(
            term, diffrax.Tsit5(), 0.0, 1e3, dt0, x0, event=event,
            stepsize_controller=diffrax.PIDController(rtol=1e-9, atol=0.0),
            saveat=diffrax.SaveAt(t1=True), max_steps=20_000, throw=False,
        )
        return sol.ts[-1], sol.result == diffrax.RESULTS.event_occurred

    return time_to_eps


def test_simulated_scalar_systems_settle_before_tight_bound(simulate_scalar):
    laws = [(6.0, 0.8, 1.0, 1.5), (50.0, 0.65, 50.0, 1.5)] + [
        (a, p, b, q) for a, p, b, q in random_laws(8, seed=3) if p <= 0.8]
    x0 = np.array([1e-2, -1.0, 1e2, -1e4, 1e6])
    eps = 1e-12
    L = np.repeat(np.asarray(laws), len(x0), 0)
    X = np.tile(x0, len(laws))
    t, hit = simulate_scalar(tuple(jnp.asarray(L.T)), jnp.asarray(X), jnp.full(len(X), eps))
    t, hit = np.asarray(t).reshape(len(laws), -1), np.asarray(hit).reshape(len(laws), -1)
    assert hit.all()
    for (a, p, b, q), ti in zip(laws, t):
        Tstar = float(afx.tight_bound(a, p, b, q))
        exact = np.asarray(afx.scalar_settling_time(a, p, b, q, jnp.asarray(x0))
                           - afx.scalar_settling_time(a, p, b, q, eps))
        assert_allclose(ti, exact, rtol=1e-6, atol=0, err_msg=f"law {(a, p, b, q)}")
        assert np.all(ti <= Tstar * (1 + 1e-7)), (a, p, b, q, ti, Tstar)  # 1e-7: integration error (rtol 1e-9)
        assert np.all(np.diff(ti[np.argsort(np.abs(x0))]) > -1e-7 * Tstar)  # non-decreasing in |x0|
        # ... and approaches T*: the gap is at most ∫_{|x0|}^∞ b⁻¹x^{−q} + ∫_0^ε a⁻¹x^{−p}.
        gap = np.abs(x0) ** (1 - q) / (b * (q - 1)) + eps ** (1 - p) / (a * (1 - p))
        assert np.all(Tstar - ti <= gap + 1e-6 * Tstar), (a, p, b, q)
    # For the paper's sliding law the largest x0 comes within 1% of T*.
    assert t[0, -1] > 0.99 * float(afx.tight_bound(6.0, 0.8, 1.0, 1.5))


def test_inadmissible_gains_are_rejected_naming_the_parameter(fx):
    with pytest.raises(ValueError, match="p must satisfy 0 < p < 1"):
        afx.lemma1_bound(1.0, 1.2, 1.0, 2.0)
    with pytest.raises(ValueError, match="q must satisfy q > 1"):
        afx.tight_bound(1.0, 0.5, 1.0, 0.9)
    with pytest.raises(ValueError, match="a must satisfy a > 0"):
        afx.tight_bound(-1.0, 0.5, 1.0, 2.0)
    with pytest.raises(ValueError, match="b must satisfy b > 0"):
        afx.scalar_settling_time(1.0, 0.5, 0.0, 2.0, 1.0)
    # Gains put in behind the constructor's back are still checked by name.
    for name, value in (("eta1", 1.1), ("eta2", 0.9), ("theta2", -1.0)):
        bad = eqx.tree_at(lambda c: getattr(c, name), fx, jnp.asarray(value))
        with pytest.raises(ValueError, match=name):
            afx.T1(bad)
    for name, value in (("gamma10", 1.0), ("gamma20", 1.0), ("gamma1", 0.0)):
        bad = eqx.tree_at(lambda c: getattr(c, name), fx, jnp.asarray(value))
        with pytest.raises(ValueError, match=name):
            afx.T10_tight(bad)
    with pytest.raises(TypeError, match="NTSM"):
        afx.T10(afx.make_controller("ntsm"))


def test_bounds_are_differentiable_and_batch(fx):
    # dT1/dθ1 = −√2/(2^{η1/2} θ1² (1 − η1)) (eq. 16).
    g = jax.grad(lambda th: afx.T10(eqx.tree_at(lambda c: c.theta1, fx, th)))(6.0)
    assert_allclose(g, -math.sqrt(2) / (2**0.4 * 36 * 0.2), rtol=1e-12, atol=0)
    # ∂T*/∂a = −(q − 1)/(q − p) · T*/a, inside jit (traced gains are not checked).
    a, p, b, q = 3.0, 0.6, 2.0, 2.5
    da = jax.jit(jax.grad(afx.tight_bound))(a, p, b, q)
    assert_allclose(da, -(q - 1) / (q - p) * afx.tight_bound(a, p, b, q) / a, rtol=1e-12, atol=0)
    grads = jax.grad(lambda c: afx.T10_tight(c))(fx)
    assert np.isfinite(float(grads.gamma20)) and float(grads.theta2) < 0
    laws = np.asarray(random_laws(5, seed=4)).T
    batched = np.asarray(afx.tight_bound(*map(jnp.asarray, laws)))
    assert_allclose(batched, [float(afx.tight_bound(*law)) for law in laws.T], rtol=1e-14, atol=0)


def _cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(argv)
    return rc, out.getvalue(), err.getvalue()


def test_bounds_cli(fx):
    rc, out, _ = _cli(["bounds", "--json", "--set", "theta1=3"])
    assert rc == 0
    d = json.loads(out)
    assert {"T1", "T2", "T10", "T1_tight", "T2_tight", "T10_tight", "gains"} <= set(d)
    ctrl = afx.make_controller("fxntsm", theta1=3.0)
    assert d["gains"]["theta1"] == 3.0
    for key, fn in (("T1", afx.T1), ("T10", afx.T10), ("T1_tight", afx.T1_tight), ("T10_tight", afx.T10_tight)):
        assert_allclose(d[key], fn(ctrl), rtol=1e-14, atol=0)
    assert_allclose(d["T10_tight"], d["T1_tight"] + d["T2_tight"], rtol=1e-14, atol=0)
    rc, out, err = _cli(["bounds", "--set", "eta2=0.5"])
    assert rc == 2 and out == "" and "eta2" in err and len(err.strip().splitlines()) == 1
    rc, out, err = _cli(["bounds", "--ratio", "1.5"])
    assert rc == 2 and "ratio" in err


def test_per_joint_bounds_are_each_joints_own_and_the_arm_takes_the_largest(tmp_path):
    """Per-joint gains: joint i's bounds are those of the shared gains of joint i (the laws act joint
    by joint); the arm's are the largest, T10 = max_i (T1_i + T2_i); T20 takes the smallest γ1, γ2."""
    per = dict(theta1=[4.0, 9.0], theta2=[3.0, 0.5], gamma1=[2.0, 6.0], gamma2=[5.0, 1.5])
    ctrl = afx.make_controller("afxntsm", **per)
    joints = afx.per_joint_bounds(ctrl)
    for i in range(2):
        own = afx.fixed_time_bounds(afx.make_controller("afxntsm", **{k: v[i] for k, v in per.items()}))
        for k, v in own.items():
            assert_allclose(joints[k][i], v, rtol=1e-14, atol=0, err_msg=f"{k}, joint {i + 1}")
    arm = afx.fixed_time_bounds(ctrl)
    for k, v in joints.items():
        assert v.shape == (2,) and float(arm[k]) == float(np.max(v)), k
    assert float(arm["T10"]) < float(arm["T1"] + arm["T2"])  # the maxima lie on different joints here
    smallest = afx.make_controller("afxntsm", **{k: min(v) for k, v in per.items() if k.startswith("gamma")},
                                   theta1=per["theta1"], theta2=per["theta2"])
    assert_allclose(afx.T20(ctrl, 0.5), afx.T20(smallest, 0.5), rtol=1e-14, atol=0)
    with pytest.raises(ValueError, match="gamma10"):
        afx.T20(afx.make_controller("afxntsm", gamma10=[0.5, 0.6]), 0.5)
    # the CLI on a problem with per-joint gains (as `afxntsm tune --per-joint` writes them)
    path = tmp_path / "per_joint.toml"
    path.write_text("[controller]\nname = \"afxntsm\"\n[controller.gains]\n"
                    + "".join(f"{k} = {v}\n" for k, v in per.items()))
    rc, out, err = _cli(["bounds", "--problem", str(path), "--json"])
    assert rc == 0, err
    d = json.loads(out)
    assert_allclose(d["per_joint"]["T10"], joints["T10"], rtol=1e-14, atol=0)
    assert d["T10"] == max(d["per_joint"]["T10"]) and d["gains"]["theta1"] == per["theta1"]
