"""Planar n-link arms from the Lagrangian by autodiff (issue 8).

- N = 2 equals the closed-form §6 arm (M, C, C q̇, G, energies; 1e-12);
- N = 3, 6 agree with an independent NumPy model built from the link Jacobians;
- M symmetric positive definite, Ṁ − 2C skew-symmetric (1e-10), C q̇ = `Cqdot`;
- energy conservation with u = 0 (RK4, dt = 1e-3 s, 5 s: relative drift < 1e-7);
- AFxNTSM tracks N = 3 and N = 6 with the Case-2 actuator fault (bound stated below);
- jit / vmap / grad; errors naming the parameter; `afxntsm simulate --links N`.
"""

import json
import types

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import afxntsm_jax as afx

from conftest import assert_allclose, run_cli


def random_states(n, k, seed=0, speed=3.0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.uniform(-np.pi, np.pi, (k, n))), jnp.asarray(rng.uniform(-speed, speed, (k, n)))


def reference_model(arm, q):
    """Independent NumPy model from the link Jacobians: (M, G, P) at one q (n,).

    ∂c_i/∂q_k = Σ_{k≤j<i} l_j (−sin φ_j, cos φ_j) + r_i (−sin φ_i, cos φ_i) for k ≤ i, φ_i = q_1 + … + q_i;
    M = Σ_i m_i J_{v,i}ᵀ J_{v,i} + J_i J_{ω,i}ᵀ J_{ω,i}; G_k = g Σ_i m_i ∂y_{c,i}/∂q_k.
    """
    m, l, r, J, g = (np.asarray(x, float) for x in (arm.m, arm.l, arm.r, arm.J, arm.g))
    q = np.asarray(q, float)
    n = q.size
    phi = np.cumsum(q)
    Jv = np.zeros((n, 2, n))
    Jw = np.zeros((n, n))
    yc = np.zeros(n)
    for i in range(n):
        yc[i] = sum(l[j] * np.sin(phi[j]) for j in range(i)) + r[i] * np.sin(phi[i])
        for k in range(i + 1):
            Jv[i, 0, k] = -sum(l[j] * np.sin(phi[j]) for j in range(k, i)) - r[i] * np.sin(phi[i])
            Jv[i, 1, k] = sum(l[j] * np.cos(phi[j]) for j in range(k, i)) + r[i] * np.cos(phi[i])
            Jw[i, k] = 1.0
    M = sum(m[i] * Jv[i].T @ Jv[i] + J[i] * np.outer(Jw[i], Jw[i]) for i in range(n))
    G = g * np.einsum("i,ik->k", m, Jv[:, 1, :])
    return M, G, g * np.sum(m * yc)


@eqx.filter_jit
def quantities(arm, q, dq):
    """Everything the invariant tests compare, for a batch of states (B, n): one compilation per n."""
    Mdot = jax.vmap(lambda a, b: jax.jvp(arm.M, (a,), (b,))[1])(q, dq)  # dM/dt = Σ_k ∂M/∂q_k q̇_k
    return dict(M=arm.M(q), C=arm.C(q, dq), Cqdot=arm.Cqdot(q, dq), G=arm.G(q), P=arm.potential_energy(q),
                T=arm.kinetic_energy(q, dq), energy=arm.energy(q, dq), ddq=arm.forward_dynamics(q, dq, dq),
                Mdot=Mdot)


# --- N = 2: the closed-form arm ----------------------------------------------------------------


@pytest.mark.parametrize("nominal", [False, True])
def test_two_links_equal_the_closed_form_arm(nominal):
    q, dq = random_states(2, 16, seed=1)
    auto = quantities(afx.nlink_plant(2, nominal=nominal), q, dq)
    closed = afx.paper_plant(nominal=nominal)
    for name, b in [
        ("M", closed.M(q)), ("C", closed.C(q, dq)), ("Cqdot", closed.Cqdot(q, dq)), ("G", closed.G(q)),
        ("P", closed.potential_energy(q)), ("energy", closed.energy(q, dq)),
        ("ddq", closed.forward_dynamics(q, dq, dq)),
    ]:
        assert_allclose(auto[name], b, rtol=0, atol=1e-12, err_msg=name)


def test_length_of_the_last_link_does_not_enter():
    q, dq = random_states(2, 16, seed=2)
    a, b = quantities(afx.nlink_plant(2), q, dq), quantities(afx.nlink_plant(2, l=(1.0, 7.3)), q, dq)
    for name in ("M", "Cqdot", "G"):
        assert_allclose(a[name], b[name], rtol=0, atol=1e-12, err_msg=name)
    assert_allclose(a["M"][..., 1, 1], 1.5 * 0.85**2 + 5.0, rtol=0, atol=1e-12)  # M22 = m2 r2² + J2


def test_two_link_closed_loop_is_the_paper_case_2():
    """nlink_system(2) is the §6 Case-2 loop: the same controller, fault, disturbance and reference
    (tested below), on arms whose M, C q̇, G equal the closed form (true and nominal, tested above)."""
    auto, closed = afx.nlink_system(2), afx.paper_system(2)
    for part in ("controller", "fault", "disturbance"):
        a, b = getattr(auto, part), getattr(closed, part)
        assert type(a) is type(b), part
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
            assert_allclose(x, y, rtol=0, atol=0, err_msg=part)
    assert_allclose(auto.nominal.m, [closed.nominal.m1, closed.nominal.m2], rtol=1e-15, atol=0)
    assert_allclose(auto.plant.m, [closed.plant.m1, closed.plant.m2], rtol=0, atol=0)


def test_default_reference_and_state_generalise_the_paper():
    t = jnp.asarray([0.0, 0.37, 3.0])
    both = jax.jit(jax.vmap(lambda t: (afx.nlink_reference(2)(t), afx.paper_reference()(t))))
    for a, b in zip(*both(t)):
        assert_allclose(a, b, rtol=0, atol=1e-15)
    assert afx.nlink_q0(2) == afx.PAPER_Q0 and afx.nlink_q0(5) == (1.0, 1.5, -1.5, 1.5, -1.5)
    ref = afx.nlink_reference(4)
    t = 0.6
    qd, dqd, ddqd = jax.jit(lambda t: ref(t))(jnp.asarray(t))
    e1, e4 = np.exp(-t), np.exp(-4 * t)
    a, b, c = (np.asarray(v) for v in (ref.a, ref.b, ref.c))
    assert_allclose(qd, a + b * e1 + c * e4, rtol=0, atol=1e-15)
    assert_allclose(dqd, -b * e1 - 4 * c * e4, rtol=0, atol=1e-14)
    assert_allclose(ddqd, b * e1 + 16 * c * e4, rtol=0, atol=1e-14)
    assert_allclose(ref.a, [1.45, 1.25, -1.25, 1.25], rtol=0, atol=0)


# --- N = 3, 6: invariants and an independent model ---------------------------------------------


@pytest.mark.parametrize("n", [3, 6])
def test_against_independent_jacobian_model(n):
    arm = afx.nlink_plant(n, nominal=True)
    q, dq = random_states(n, 16, seed=n)
    got = quantities(arm, q, dq)
    for i in range(len(q)):
        Mr, Gr, Pr = reference_model(arm, q[i])
        assert_allclose(got["M"][i], Mr, rtol=0, atol=1e-12 * np.abs(Mr).max())
        assert_allclose(got["G"][i], Gr, rtol=0, atol=1e-12 * np.abs(Gr).max())
        assert_allclose(got["P"][i], Pr, rtol=0, atol=1e-12 * np.abs(Gr).max())
        assert_allclose(got["T"][i], 0.5 * dq[i] @ Mr @ dq[i], rtol=1e-12, atol=0)


@pytest.mark.parametrize("n", [3, 6])
def test_closed_forms_equal_the_lagrangian_derivatives(n):
    """M, C q̇ and G in closed form against autodiff of T and P: M = ∂²T/∂q̇², C q̇ = Ṁ q̇ − ∂T/∂q,
    G = ∇P, on random link parameters and states, to 1e-12 relative."""
    rng = np.random.default_rng(10 + n)
    arm = afx.NLinkArm(m=rng.uniform(0.2, 3, n), l=rng.uniform(0.3, 1.5, n), r=rng.uniform(0.1, 0.9, n),
                       J=rng.uniform(0.01, 2, n), g=9.81)
    q, dq = random_states(n, 8, seed=n)
    for qi, dqi in zip(jnp.asarray(q), jnp.asarray(dq)):
        M = jax.hessian(arm._kinetic, argnums=1)(qi, jnp.zeros(n))
        dT = lambda q_, dqi=dqi: jax.grad(arm._kinetic, argnums=1)(q_, dqi)  # noqa: E731
        Cqdot = jax.jvp(dT, (qi,), (dqi,))[1] - jax.grad(arm._kinetic, argnums=0)(qi, dqi)
        G = jax.grad(arm._potential)(qi)
        assert_allclose(arm.M(qi), M, rtol=0, atol=1e-12 * np.abs(M).max())
        assert_allclose(arm.Cqdot(qi, dqi), Cqdot, rtol=0, atol=1e-12 * np.abs(Cqdot).max())
        assert_allclose(arm.G(qi), G, rtol=0, atol=1e-12 * np.abs(G).max())


@pytest.mark.parametrize("n", [2, 3, 6])
def test_M_spd_and_Mdot_minus_2C_skew(n):
    q, dq = random_states(n, 16, seed=10 + n)
    got = quantities(afx.nlink_plant(n), q, dq)
    M = np.asarray(got["M"])
    assert_allclose(M, np.swapaxes(M, -1, -2), rtol=0, atol=1e-14 * np.abs(M).max())
    assert np.linalg.eigvalsh(M).min() > 0
    S = got["Mdot"] - 2 * got["C"]
    assert_allclose(S + np.swapaxes(S, -1, -2), 0.0, rtol=0, atol=1e-10)
    assert_allclose(np.einsum("bij,bj->bi", got["C"], dq), got["Cqdot"], rtol=0, atol=1e-10)
    # Euler–Lagrange: M q̈ + C q̇ + G = τ (here τ = q̇)
    assert_allclose(np.einsum("bij,bj->bi", M, got["ddq"]) + got["Cqdot"] + got["G"], dq, rtol=0, atol=1e-10)


@eqx.filter_jit
def free_motion(arm, q0, dq0, dt, steps):
    """u = 0, classical RK4 at constant step dt: E(t_k) at every step k = 0..steps, and max |q̇|."""
    f = lambda y: (y[1], arm.forward_dynamics(y[0], y[1], jnp.zeros_like(y[0])))  # noqa: E731
    axpy = lambda y, k, c: jax.tree_util.tree_map(lambda a, b: a + c * b, y, k)  # noqa: E731

    def step(y, _):
        k1 = f(y)
        k2 = f(axpy(y, k1, dt / 2))
        k3 = f(axpy(y, k2, dt / 2))
        k4 = f(axpy(y, k3, dt))
        y = jax.tree_util.tree_map(lambda a, b, c, d, e: a + dt / 6 * (b + 2 * c + 2 * d + e), y, k1, k2, k3, k4)
        return y, (arm.energy(*y), jnp.max(jnp.abs(y[1])))

    _, (E, rate) = jax.lax.scan(step, (q0, dq0), None, length=steps)
    return jnp.concatenate([arm.energy(q0, dq0)[None], E]), jnp.max(rate)


@pytest.mark.parametrize("n", [3, 6])
def test_energy_is_conserved_without_input(n):
    """Relative drift max_k |E(t_k) − E(0)| / |E(0)| < 1e-7 over 5 s at the paper's RK4 step dt = 1e-3 s.

    Measured: 2.8e-11 (N = 3), 6.3e-11 (N = 6); the drift falls as dt⁴ (2.6e-7 / 9.9e-7 at dt = 1e-2).
    The start (arm raised, |q̇(0)| up to 2 rad/s) gives a chaotic swing with |q̇| up to 10–15 rad/s.
    """
    rng = np.random.default_rng(1)
    q0 = jnp.asarray(np.r_[1.0, rng.uniform(-1, 1, n - 1)])
    dq0 = jnp.asarray(rng.uniform(-2, 2, n))
    E, peak_rate = free_motion(afx.nlink_plant(n), q0, dq0, 1e-3, 5000)
    drift = float(jnp.max(jnp.abs(E - E[0])) / jnp.abs(E[0]))
    print(f"N = {n}: E(0) = {float(E[0]):.3f} J, max |q̇| = {float(peak_rate):.1f} rad/s, drift {drift:.2e}")
    assert float(peak_rate) > 5.0  # a real swing, not a state at rest
    assert drift < 1e-7


# --- closed loop: AFxNTSM with a fault ---------------------------------------------------------

TRACK_OPTS = afx.SimOptions(t1=3.0, dt=1e-3)
#: Bound on max_i |e_i(t)| for t_f = 1 s ≤ t ≤ 3 s (the initial errors are 0.25–0.35 rad; measured
#: peaks: 2.2e-4 rad for N = 3, 6.4e-3 rad for N = 6, both on the faulty joint 2). N = 6 does not
#: converge further under this fault (8e-3 rad on [8, 10] s; see afxntsm_jax/_nlink_presets.py), so
#: the bound is for this short horizon only.
POST_FAULT_BOUND = 1e-2


@pytest.mark.parametrize("n", [3, 6])
def test_afxntsm_tracks_with_a_fault(n):
    """Case-2 fault F_2 = 0.7 u_2 from t_f = 1 s, abrupt; AFxNTSM with the paper's gains; 3 s."""
    system = afx.nlink_system(n, fault=afx.gain_fault(joint=1, gain=0.7, t_f=1.0, n=n))
    sol = afx.simulate(system, jnp.asarray(afx.nlink_q0(n)), jnp.asarray(afx.nlink_dq0(n)), TRACK_OPTS,
                       dtype=jnp.float64)
    m = sol.metrics
    print(f"N = {n}: RMS {np.round(m.rms, 5).tolist()} rad, post-fault peak "
          f"{np.round(m.post_fault_peak, 5).tolist()} rad")
    assert sol.status == "ok"
    assert sol.trajectory.q.shape == (TRACK_OPTS.n_steps + 1, n) and m.rms.shape == (n,)
    assert np.all(m.post_fault_peak < POST_FAULT_BOUND), m.post_fault_peak
    assert np.all(np.abs(sol.trajectory.outputs.e[0]) > 0.2)  # it did have to converge
    assert float(np.asarray(m.xi_hat_final).min()) > 0  # the adaptive law (eq. 32) was active


# --- jit / vmap / grad -------------------------------------------------------------------------


def test_jit_vmap_and_grad():
    n = 3
    arm = afx.nlink_plant(n)
    q, dq = random_states(n, 4, seed=20)
    tau = jnp.ones(n)
    fd = jax.jit(lambda a, x, v: a.forward_dynamics(x, v, tau))
    # vmap over a batch of arms (masses) and states equals one arm at a time
    masses = jnp.asarray(np.random.default_rng(21).uniform(0.5, 2.0, (4, n)))
    arms = eqx.tree_at(lambda a: a.m, afx.broadcast_system(arm, 4), masses)
    batched = jax.jit(jax.vmap(fd))(arms, q, dq)
    for i in range(4):
        assert_allclose(batched[i], fd(eqx.tree_at(lambda a: a.m, arm, masses[i]), q[i], dq[i]),
                        rtol=1e-12, atol=1e-12)
    # gradients reach the parameters: E is linear in m, ∂E/∂m_i = ½ |ċ_i|² + g y_{c,i}
    # (the energy of a unit point mass at c_i, from the independent model)
    grad = jax.jit(jax.grad(lambda a, x, v: a.energy(x, v)))(arm, q[0], dq[0])
    expected = []
    for i in range(n):
        unit = types.SimpleNamespace(m=np.eye(n)[i], l=arm.l, r=arm.r, J=np.zeros(n), g=arm.g)
        Mr, _, Pr = reference_model(unit, q[0])
        expected.append(0.5 * dq[0] @ Mr @ dq[0] + Pr)
    assert_allclose(grad.m, expected, rtol=1e-12, atol=1e-12)
    assert np.all(np.isfinite(grad.l)) and np.all(np.isfinite(grad.r)) and np.all(np.isfinite(grad.J))


# --- validation --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        (dict(m=[1.0, -1.0]), "m"),
        (dict(l=[1.0, 0.0]), "l"),
        (dict(r=[0.5, np.nan]), "r"),
        (dict(J=[5.0, -5.0]), "J"),
        (dict(l=[1.0, 1.0, 1.0]), "l"),
        (dict(g=-9.8), "g"),
        (dict(g=[9.8, 9.8]), "g"),
        (dict(m=5.0, l=1.0, r=0.5, J=5.0), "m"),
    ],
)
def test_bad_parameters_are_named(kwargs, needle):
    p = dict(m=[0.5, 1.5], l=[1.0, 1.0], r=[0.5, 0.85], J=[5.0, 5.0], g=9.8)
    with pytest.raises(ValueError, match=rf"^{needle}\b"):
        afx.NLinkArm(**{**p, **kwargs})


def test_bad_presets_are_named():
    with pytest.raises(ValueError, match="links"):
        afx.nlink_plant(1)
    with pytest.raises(ValueError, match="^r needs 3 values"):
        afx.nlink_plant(3, r=(0.5, 0.5))
    with pytest.raises(ValueError, match="mass_ratio"):
        afx.nlink_plant(3, mass_ratio=0.0)
    with pytest.raises(ValueError, match="unknown link parameter"):
        afx.nlink_plant(3, mass=(1, 1, 1))
    with pytest.raises(ValueError, match="^fault must be for 3 joints"):
        afx.nlink_system(3, fault=afx.no_fault(2))
    with pytest.raises(ValueError, match="fault_joint"):
        afx.gain_fault(joint=3, gain=0.7, t_f=1.0, n=3)


# --- CLI: afxntsm simulate --links N -----------------------------------------------------------


def test_cli_links_json_lists_have_length_n(capsys):
    # same options as test_afxntsm_tracks_with_a_fault (N = 3), so the compiled rollout is shared
    code, out, err = run_cli(capsys, "simulate", "--links", "3", "--t-final", "3", "--fault-time", "1", "--json")
    assert code == 0, err
    obj = json.loads(out)
    for key in ("rms", "max_abs_u", "chattering", "post_fault_rms", "post_fault_peak"):
        assert len(obj[key]) == 3, key
    assert len(obj["xi_hat_final"]) == 3 and obj["status"] == "ok"
    prob = obj["problem"]
    assert prob["robot"]["links"] == 3 and prob["robot"]["model"] == "planar"
    assert prob["initial"]["q0"] == [1.0, 1.5, -1.5] and prob["initial"]["dq0"] == [0.0, 0.0, 0.0]
    assert max(obj["post_fault_peak"]) < POST_FAULT_BOUND


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--links", "1"], "--links"),
        (["--links", "3", "--q0", "1", "1.5"], "--q0"),
        (["--links", "3", "--dq0", "0", "0", "0", "0"], "--dq0"),
        (["--q0", "1", "1.5", "0.2"], "--q0"),
        (["--links", "3", "--fault-joint", "4"], "--fault-joint"),
        (["--links", "4", "--fault-joint", "0"], "--fault-joint"),
    ],
)
def test_cli_links_bad_input(capsys, argv, needle):
    code, out, err = run_cli(capsys, "simulate", "--t-final", "0.01", *argv)
    assert code == 2 and out == ""
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("usage:") and not ln.startswith("  ")]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, err
