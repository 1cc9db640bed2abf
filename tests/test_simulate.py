"""Closed-loop simulation (SPEC §4, §5, §7): paper numbers, gradients, batching, dtypes, failures."""

import dataclasses
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_allclose

import afxntsm_jax as afx

Q0, DQ0 = jnp.array(afx.PAPER_Q0), jnp.array(afx.PAPER_DQ0)
TUNABLE = ["theta1", "theta2", "eta1", "eta2", "gamma1", "gamma2", "gamma10", "gamma20",
           "lambda1", "lambda2", "lambda3"]


@pytest.fixture(scope="module")
def case2():
    return afx.simulate(afx.paper_system(2), Q0, DQ0)


def test_paper_case2_rms_within_2_percent(case2):
    assert case2.status == "ok"
    assert_allclose(case2.metrics.rms, [0.0294, 0.0208], rtol=0.02, atol=0)


def test_paper_case1_rms_same_band():
    sol = afx.simulate(afx.paper_system(1), Q0, DQ0)
    assert sol.status == "ok"
    assert_allclose(sol.metrics.rms, [0.0294, 0.0208], rtol=0.02, atol=0)


def test_dense_outputs_consistent_with_metrics(case2):
    tr, m = case2.trajectory, case2.metrics
    assert tr.t.shape == (10001,) and tr.q.shape == (10001, 2)
    assert_allclose(tr.t[-1], 10.0, rtol=1e-15, atol=0)
    assert_allclose(np.sqrt(np.mean(tr.outputs.e**2, axis=0)), m.rms, rtol=1e-12, atol=0)
    assert_allclose(np.max(np.abs(tr.outputs.u), axis=0), m.max_abs_u, rtol=1e-12, atol=0)
    assert_allclose(tr.outputs.e, tr.q - tr.outputs.q_d, rtol=0, atol=1e-15)
    post = tr.t >= 2.0
    assert_allclose(np.sqrt(np.mean(tr.outputs.e[post] ** 2, axis=0)), m.post_fault_rms, rtol=1e-12, atol=0)
    # Ξ̂ starts at 0 and never decreases (eq. 32)
    assert np.all(tr.outputs.xi_hat[0] == 0) and np.all(np.diff(tr.outputs.xi_hat, axis=0) >= 0)
    # settling: inside the band from settling_time on, outside just before
    k = int(round(m.settling_time / 1e-3))
    assert np.max(np.abs(tr.outputs.e[k:])) <= 1e-3 < np.max(np.abs(tr.outputs.e[k - 1]))


def test_recompile_guard():
    """A second call with new array values (same shapes/options) must not trace again."""
    traces = []
    f = eqx.filter_jit(lambda s, q: (traces.append(1), afx.rollout(s, q, DQ0, afx.SimOptions(t1=0.01))[0])[1])
    f(afx.paper_system(2), Q0)
    f(afx.paper_system(2, afx.make_controller("afxntsm", theta1=5.0)), Q0 + 0.1)
    assert len(traces) == 1


# -- gradients ---------------------------------------------------------------------------------

GRAD_OPTS = afx.SimOptions(t1=1.0)


def _batch_loss(ctrl, q0s, dq0s):
    """Batch-mean RMS (both joints) over initial states (B, 2)."""
    sys = afx.paper_system(2, ctrl)
    m, _, _ = jax.vmap(lambda q, dq: afx.rollout(sys, q, dq, GRAD_OPTS))(q0s, dq0s)
    return jnp.mean(m.rms)


@pytest.fixture(scope="module")
def grad_fns():
    return jax.jit(_batch_loss), jax.jit(jax.value_and_grad(_batch_loss, argnums=(0, 1)))


Q0S = Q0 + jnp.array([[0.0, 0.0], [0.1, -0.2]])
DQ0S = jnp.zeros((2, 2))


@pytest.mark.parametrize("phi", [0.05, 0.0])
def test_gradient_matches_finite_differences(grad_fns, phi):
    """Smoothed law (φ = 0.05): rtol 1e-4 on every gain whose gradient is resolvable
    (|g| > 1e-8); the exact law (φ = 0) agrees to the same tolerance here too."""
    loss, grad = grad_fns
    ctrl = afx.make_controller("afxntsm", phi=phi)
    _, (g, _) = grad(ctrl, Q0S, DQ0S)
    for name in TUNABLE:
        v = float(getattr(ctrl, name))
        h = 1e-5 * max(abs(v), 1.0)
        up, down = (loss(afx.set_gains(ctrl, **{name: v + d}), Q0S, DQ0S) for d in (h, -h))
        fd = (up - down) / (2 * h)
        ad = float(getattr(g, name))
        assert np.isfinite(ad), name
        # central FD error ≈ h² f''' + eps·f/h: ~1e-14 absolute for these scales
        assert_allclose(ad, fd, rtol=1e-4 if abs(fd) > 1e-8 else 0, atol=1e-12, err_msg=name)


def test_no_nan_starting_on_reference(grad_fns):
    """e(0) = 0 and ė(0) = 0: s = 0, Π(0) = 0; value and gradient (gains and q0) finite."""
    qd, dqd, _ = afx.paper_reference()(jnp.asarray(0.0))
    _, grad = grad_fns
    val, (gc, gq) = grad(afx.make_controller("afxntsm"), jnp.stack([qd, qd]), jnp.stack([dqd, dqd]))
    leaves = [val, gq] + jax.tree_util.tree_leaves(gc)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in leaves)
    assert float(val) < 1e-3  # the disturbance pushes it off the reference only slightly


def test_no_nan_when_s_crosses_zero(case2, grad_fns):
    """s crosses 0 on both joints in Case 2 (exact sign); every signal stays finite."""
    o = case2.trajectory.outputs
    crossings = np.sum(np.diff(np.sign(o.s), axis=0) != 0, axis=0)
    assert np.all(crossings > 0), crossings
    assert all(np.all(np.isfinite(x)) for x in o)
    # and through such crossings (t1 = 1 s from the paper start), the gradient is finite
    _, grad = grad_fns
    _, (gc, _) = grad(afx.make_controller("afxntsm"), Q0S, DQ0S)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(gc))


# -- batching ----------------------------------------------------------------------------------

BATCH_OPTS = afx.SimOptions(t1=2.0)


@pytest.fixture(scope="module")
def batch_inputs():
    key = jax.random.PRNGKey(1)
    q0s = Q0 + jax.random.uniform(key, (5, 2), minval=-0.5, maxval=0.5)
    dq0s = jnp.zeros((5, 2))
    sys = afx.paper_system(2)
    sysB = afx.broadcast_system(sys, 5)
    sysB = eqx.tree_at(lambda s: s.fault.t_f, sysB, jnp.array([0.5, 1.0, 1.5, 0.2, 3.0]))
    return sysB, q0s, dq0s


def test_batch_equals_loop(batch_inputs):
    sysB, q0s, dq0s = batch_inputs
    res = afx.simulate_batch(sysB, q0s, dq0s, BATCH_OPTS, system_axis=0, chunk_size=2)  # 3 chunks, padded
    for i in range(5):
        sys_i = jax.tree_util.tree_map(lambda x: x[i] if eqx.is_array(x) else x, sysB)
        sol = afx.simulate(sys_i, q0s[i], dq0s[i], BATCH_OPTS)
        for name, a, b in zip(afx.Metrics._fields, res.metrics, sol.metrics):
            assert_allclose(a[i], b, rtol=1e-12, atol=1e-15, err_msg=name)
    assert np.all(res.status == 0)


def _widest_in_time_loop(jaxpr, inside=False):
    """The largest value (entries) computed inside the rollout's `lax.scan`, at any depth."""
    widest = 0
    for e in jaxpr.eqns:
        loop = inside or e.primitive.name == "scan"
        if inside:
            widest = max([widest] + [int(np.prod(v.aval.shape)) for v in e.outvars if hasattr(v.aval, "shape")])
        for p in e.params.values():
            sub = getattr(p, "jaxpr", p)
            if hasattr(sub, "eqns"):
                widest = max(widest, _widest_in_time_loop(sub, loop))
    return widest


@pytest.mark.parametrize("controller, names", [("afxntsm", ("theta1", "gamma1")), ("afontsm", ("k1", "k_s"))])
def test_scalarised_program_equals_array_program(batch_inputs, controller, names):
    """The scalarised step (simulate_batch's default from SCALARIZE_MIN_BATCH members per device)
    against the array program: metrics equal to rounding (1e-10 relative; the chattering 1e-6, as
    a rounding difference can flip sign(s) for a step), and so is the gradient of the mean RMS with
    respect to two gains at (6, 50) (1e-9; reverse mode through both programs). AFONTSM: its 46
    fractional states scalarised too, their RK stages in closed form (`_modal`), its filter weights
    computed once per rollout."""
    sysB, q0s, dq0s = batch_inputs
    ctrl = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (5, *jnp.shape(x))), afx.make_controller(controller))
    sysB = eqx.tree_at(lambda s: s.controller, sysB, ctrl)
    opts = afx.SimOptions(t1=0.5)
    runs = [afx.simulate_batch(sysB, q0s, dq0s, dataclasses.replace(opts, scalarize=s), system_axis=0)
            for s in (False, True)]
    assert np.all(runs[0].status == 0) and np.all(runs[1].status == 0)
    for name, a, b in zip(afx.Metrics._fields, runs[0].metrics, runs[1].metrics):
        rtol = 1e-6 if name == "chattering" else 1e-10
        assert_allclose(b, a, rtol=rtol, atol=1e-15, err_msg=name)
    one = jax.tree_util.tree_map(lambda x: x[0], sysB)  # the scalarised time loop holds no vectors
    widest = {s: _widest_in_time_loop(jax.make_jaxpr(lambda q, s=s: afx.rollout(one, q, dq0s[0], dataclasses.replace(
        opts, scalarize=s))[0])(q0s[0]).jaxpr) for s in (False, True)}
    # (AFONTSM: its filter state, stacked whole for the readout products, `ARRAY_CONTRACTION`)
    assert widest[False] > 1 and widest[True] == (1 if controller == "afxntsm" else 2 * 23)

    def mean_rms(gains, scal):
        s = eqx.tree_at(lambda s: tuple(getattr(s.controller, k) for k in names), sysB,
                        tuple(jnp.broadcast_to(g, (5,)) for g in gains))
        o = dataclasses.replace(opts, scalarize=scal)
        m, _, _ = jax.vmap(lambda s, q, dq: afx.rollout(s, q, dq, o))(s, q0s, dq0s)
        return jnp.mean(m.rms)

    gains = (jnp.asarray(6.0), jnp.asarray(50.0))
    ga, gs = (jax.jit(jax.grad(lambda g, s=s: mean_rms(g, s)))(gains) for s in (False, True))
    for a, b in zip(ga, gs):
        assert np.isfinite(a) and a != 0
        assert_allclose(b, a, rtol=1e-9, atol=0)


def test_float32_within_one_percent(case2):
    sol = afx.simulate(afx.paper_system(2), Q0, DQ0, dtype=jnp.float32)
    assert sol.trajectory.q.dtype == np.float32 and sol.status == "ok"
    assert_allclose(sol.metrics.rms, case2.metrics.rms, rtol=0.01, atol=0)


def test_adaptive_solver_agrees_with_rk4():
    opts = afx.SimOptions(t1=3.0, solver="tsit5", adaptive=True, rtol=1e-8, atol=1e-10)
    a = afx.simulate(afx.paper_system(2), Q0, DQ0, opts)
    b = afx.simulate(afx.paper_system(2), Q0, DQ0, afx.SimOptions(t1=3.0))
    assert a.status == "ok"
    assert_allclose(a.metrics.rms, b.metrics.rms, rtol=1e-4, atol=0)


def test_diverging_member_is_flagged_and_others_unchanged():
    """θ1 = 1e6 with dt = 1e-2 blows up explicit RK4; its neighbours are untouched."""
    opts = afx.SimOptions(t1=1.0, dt=1e-2)
    sys = afx.paper_system(2)
    sysB = eqx.tree_at(lambda s: s.controller.theta1, afx.broadcast_system(sys, 3), jnp.array([6.0, 1e6, 6.0]))
    q0s = jnp.stack([Q0, Q0, Q0 + 0.1])
    res = afx.simulate_batch(sysB, q0s, jnp.zeros((3, 2)), opts, system_axis=0)
    assert afx.STATUS[res.status[1]] in ("diverged", "non-finite")
    assert np.all(np.isnan(res.metrics.rms[1]))
    for i in (0, 2):
        solo = afx.simulate(sys, q0s[i], jnp.zeros(2), opts)
        assert res.status[i] == 0
        assert_allclose(res.metrics.rms[i], solo.metrics.rms, rtol=1e-12, atol=0)


# -- bad input at the API ----------------------------------------------------------------------

@pytest.mark.parametrize(
    "gains, name",
    [({"eta1": 1.2}, "eta1"), ({"eta2": 0.9}, "eta2"), ({"gamma10": 0.0}, "gamma10"),
     ({"theta1": -1.0}, "theta1"), ({"lambda1": 0.0}, "lambda1"), ({"bogus": 1.0}, "bogus")],
)
def test_bad_gains_rejected_naming_the_gain(gains, name):
    with pytest.raises(ValueError, match=name):
        afx.make_controller("afxntsm", **gains)


def test_bad_options_and_states_rejected():
    with pytest.raises(ValueError, match="dt"):
        afx.SimOptions(dt=0.0)
    with pytest.raises(ValueError, match="t_final"):
        afx.SimOptions(t1=-1.0)
    with pytest.raises(ValueError, match="q0"):
        afx.simulate(afx.paper_system(2), jnp.array([jnp.nan, 1.0]), DQ0)
    with pytest.raises(ValueError, match="controller"):
        afx.make_controller("pid")
    with pytest.raises(ValueError, match="fault_joint"):
        afx.gain_fault(joint=2, gain=0.7, t_f=2.0)


# -- integrator ----------------------------------------------------------------------------------

@pytest.mark.parametrize("solver", ["rk4", "tsit5", "heun"])
def test_fused_rk_step_equals_diffrax_diffeqsolve(solver):
    """The unrolled explicit-RK step equals diffrax.diffeqsolve with the same tableau, constant step."""
    import diffrax

    sys, opts = afx.paper_system(2), afx.SimOptions(t1=0.5, solver=solver)
    ours = afx.simulate(sys, Q0, DQ0, opts).trajectory
    y0 = sys.initial_state(Q0, DQ0)
    ts = jnp.linspace(0.0, 0.5, 501)
    ref = diffrax.diffeqsolve(diffrax.ODETerm(sys.vector_field), afx._simulate._SOLVERS[solver](), 0.0, 0.5, 1e-3, y0,
                              saveat=diffrax.SaveAt(ts=ts), stepsize_controller=diffrax.ConstantStepSize())
    assert_allclose(ours.q, ref.ys[0], rtol=0, atol=1e-12)
    assert_allclose(ours.outputs.xi_hat, ref.ys[2], rtol=0, atol=1e-12)


@pytest.mark.parametrize("solver", ["rk4", "heun", "tsit5"])
def test_looped_rk_stages_equal_the_unrolled_step(solver):
    """explicit_rk_step(loop=True) (one stage body in a scan: RK4, Heun) equals the unrolled step,
    on the paper loop from a state away from the surface, to rounding (1e-14 relative); Tsit5's
    dense tableau ignores ``loop``."""
    from afxntsm_jax._simulate import explicit_rk_step

    sys = afx.paper_system(2)
    y = sys.initial_state(Q0 + 0.1, DQ0 + 0.2)
    f = lambda t, y_: sys.vector_field(t, y_)  # noqa: E731
    h = jnp.asarray(1e-3)
    k1 = f(0.3, y)
    solver_ = afx._simulate._SOLVERS[solver]()
    looped, unrolled = (explicit_rk_step(solver_, f, 0.3, y, h, k1, loop) for loop in (True, False))
    for a, b in zip(jax.tree_util.tree_leaves(looped), jax.tree_util.tree_leaves(unrolled)):
        assert_allclose(a, b, rtol=1e-14, atol=1e-15)


def test_rk4_is_fourth_order_on_a_smooth_loop():
    """Computed-torque PD, no fault: a smooth closed loop, so RK4's error must fall as dt⁴.
    Slope of log error vs log dt over dt = 1e-2 … 2.5e-3 (same output grid via save_every): 4 ± 0.3."""
    sys = afx.paper_system(1, afx.make_controller("ctc"))
    grid = 0.02
    finals = {}
    for se in (2, 4, 8, 64):
        opts = afx.SimOptions(t1=1.0, dt=grid / se, save_every=se)
        finals[se] = afx.simulate(sys, Q0, DQ0, opts).trajectory.q
    errs = [np.max(np.abs(finals[se] - finals[64])) for se in (2, 4, 8)]
    slope = np.polyfit(np.log([grid / 2, grid / 4, grid / 8]), np.log(errs), 1)[0]
    assert abs(slope - 4) < 0.3, (slope, errs)


def test_independent_numpy_reference_agrees():
    """benchmarks/numpy_closed_loop.py re-implements Case 2 in plain NumPy (no shared code)."""
    from benchmarks.numpy_closed_loop import simulate_rk4

    q0 = np.asarray(Q0) + np.array([[0.0, 0.0], [0.3, -0.2], [-0.4, 0.1]])
    t_f = np.array([0.3, 0.6, 2.0])
    sysB = eqx.tree_at(lambda s: s.fault.t_f, afx.broadcast_system(afx.paper_system(2), 3), jnp.asarray(t_f))
    ours = afx.simulate_batch(sysB, jnp.asarray(q0), jnp.zeros((3, 2)), afx.SimOptions(t1=1.0), system_axis=0)
    ref = simulate_rk4(q0, np.zeros((3, 2)), t_f, t1=1.0)
    assert_allclose(ours.metrics.rms, ref, rtol=1e-12, atol=0)


def test_save_every_keeps_the_output_grid():
    a = afx.simulate(afx.paper_system(2), Q0, DQ0, afx.SimOptions(t1=0.5, dt=5e-4, save_every=2))
    assert a.trajectory.t.shape == (501,)
    assert_allclose(a.trajectory.t[1], 1e-3, rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="save_every"):
        afx.SimOptions(t1=0.5, dt=1e-3, save_every=3)


def test_chunks_share_one_program(monkeypatch):
    """Chunks are cut after the equal leaves are grouped over the whole batch, so two leaves that
    happen to be equal within one chunk (θ1 and t_f here, in the first) do not give that chunk a
    program of its own; the chunked metrics equal the unchunked ones (1e-12)."""
    import afxntsm_jax._batch as batch

    traces = []
    original = batch._rollout_batch
    monkeypatch.setattr(batch, "_rollout_batch", lambda *a: traces.append(1) or original(*a))
    batch._compiled_rollout_batch.cache_clear()
    sysB = afx.broadcast_system(afx.paper_system(2), 4)
    sysB = eqx.tree_at(lambda s: (s.fault.t_f, s.controller.theta1), sysB,
                       (jnp.array([1.0, 1.0, 2.0, 3.0]), jnp.array([1.0, 1.0, 6.0, 6.0])))
    q0s, opts = jnp.tile(Q0, (4, 1)), afx.SimOptions(t1=0.05)
    chunked = afx.simulate_batch(sysB, q0s, jnp.zeros((4, 2)), opts, system_axis=0, chunk_size=2)
    assert len(traces) == 1
    whole = afx.simulate_batch(sysB, q0s, jnp.zeros((4, 2)), opts, system_axis=0)
    for name, a, b in zip(afx.Metrics._fields, chunked.metrics, whole.metrics):
        assert_allclose(a, b, rtol=1e-12, atol=1e-15, err_msg=name)
    batch._compiled_rollout_batch.cache_clear()


class _WithoutReference(afx.AbstractController):
    """A controller's law returned without its q̈_ref (as a user's law may): Ξ̃ by the solve."""

    law: afx.AbstractController

    def init_state(self, n):
        return self.law.init_state(n)

    def __call__(self, t, q, dq, z, ref, nominal):
        return afx.ControlOutput(*self.law(t, q, dq, z, ref, nominal)[:3])

    def xi_hat(self, z):
        return self.law.xi_hat(z)

    def xi_bound(self):
        return self.law.xi_bound()


@pytest.mark.parametrize("name", ["afxntsm", "fxntsm", "afontsm", "ntsm", "ctc"])
def test_xi_tilde_from_the_laws_reference_acceleration(name):
    """Ξ̃ = q̈ − M0⁻¹(u − C0 q̇ − G0) (eq. 7) of the ideal loop taken as q̈ − q̈_ref, the law's u being
    `computed_torque`(nominal, q, q̇, q̈_ref): the Assumption-1 margin equals the nominal model's
    solve to 1e-12 relative (the paper's arm and 3 planar links, off the reference)."""
    for system in (afx.paper_system(2, controller=afx.make_controller(name)),
                   afx.nlink_system(3, controller=afx.make_controller(name))):
        n = system.n
        q = jnp.linspace(0.3, -0.4, n) + jnp.asarray(afx.nlink_q0(n) if n > 2 else afx.PAPER_Q0)
        y = (q, jnp.linspace(-0.5, 0.7, n), system.controller.init_state(n))
        out = system.controller(0.3, y[0], y[1], y[2], system.reference(0.3), system.nominal)
        assert out.ddq_ref is not None
        assert_allclose(out.u, afx.computed_torque(system.nominal, y[0], y[1], out.ddq_ref), rtol=0, atol=0)
        by_solve = eqx.tree_at(lambda s: s.controller, system, _WithoutReference(system.controller))
        (dy, o), (dy_s, o_s) = system.evaluate(0.3, y), by_solve.evaluate(0.3, y)
        assert_allclose(o.a1_margin, o_s.a1_margin, rtol=1e-12, atol=1e-12 * abs(float(o_s.a1_margin)))
        assert_allclose(dy[1], dy_s[1], rtol=0, atol=0)
