"""Gain tuning (tuning/, SPEC §8): bijections, objective gradients, masking, baseline, CLI resume."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import afxntsm_jax as afx
import tuning
from tuning import AboveOne, GainSpace, Positive, UnitInterval

from conftest import assert_allclose

EXTREME = np.array([-1e3, -750.0, -100.0, -40.0, -1.0, 0.0, 1.0, 40.0, 100.0, 750.0, 1e3])



def _draw(system, batch, seed, t_f_range=(1.0, 3.0)):
    """B Case-2 scenarios of ``seed``: the default training spreads (`tuning.case2_problem`)."""
    cfg = tuning.TuneConfig(t_f_min=t_f_range[0], t_f_max=t_f_range[1])
    return tuning.problem_scenarios(tuning.case2_problem(cfg).scenarios(), batch, seed, system.controller, system)

def _admissible(kind, g):
    return {"positive": g > 0, "unit": (g > 0) & (g < 1), "above_one": g > 1}[kind]


@pytest.mark.parametrize("kind,bij", [("positive", Positive(50.0)), ("unit", UnitInterval()),
                                      ("above_one", AboveOne(0.5))])
def test_bijection_extremes_finite_admissible_and_inverse(kind, bij):
    g = np.asarray(bij.forward(jnp.asarray(EXTREME)))
    assert np.all(np.isfinite(g)) and np.all(_admissible(kind, g)), g
    grads = np.asarray(jax.vmap(jax.grad(bij.forward))(jnp.asarray(EXTREME)))
    assert np.all(np.isfinite(grads))
    # x → g → x where the forward map is well conditioned in float64.
    x = np.linspace(-10.0, 10.0, 81)  # beyond, sigmoid rounds 1 − g (|x| > ~17) or softplus(x) underflows
    assert_allclose(bij.inverse(bij.forward(jnp.asarray(x))), x, rtol=0, atol=1e-9)
    # g → x → g over admissible gains spanning decades.
    gs = {"positive": np.logspace(-6, 6, 25), "unit": np.linspace(1e-6, 1 - 1e-6, 25),
          "above_one": 1 + np.logspace(-6, 6, 25)}[kind]
    assert_allclose(bij.forward(bij.inverse(jnp.asarray(gs))), gs, rtol=1e-12, atol=0)


def test_gain_space_extremes_pass_the_controllers_own_checks():
    ctrl = afx.make_controller("afxntsm")
    space = GainSpace.from_gains(afx.gains(ctrl), tuning.TUNED["afxntsm"])
    x0 = space.to_params(afx.gains(ctrl))
    assert_allclose(x0["theta1"], np.log(np.expm1(1.0)), rtol=1e-14, atol=0)
    for v in (-1e3, 1e3):
        gains = {k: float(g) for k, g in space.to_gains({k: jnp.asarray(v) for k in space.names}).items()}
        afx.set_gains(ctrl, **gains)  # raises ValueError naming the gain if inadmissible


def test_per_joint_gain_space_shapes_round_trip_and_admissible():
    ctrl = afx.make_controller("afxntsm")
    g0 = afx.gains(ctrl)
    space = GainSpace.from_gains(g0, tuning.DEFAULT_TUNED["afxntsm"], per_joint=("theta1", "gamma10"), n=6)
    assert space.shape("theta1") == (6,) and space.shape("gamma10") == (6,) and space.shape("lambda1") == ()
    assert space.size == 2 * 6 + 7
    x0 = space.to_params(g0)
    assert x0["theta1"].shape == (6,)
    rng = np.random.default_rng(2)
    x = {k: v + 30.0 * rng.standard_normal(np.shape(v)) for k, v in x0.items()}  # far into the tails
    gains = {k: np.asarray(v).tolist() for k, v in space.to_gains(x).items()}
    afx.set_gains(ctrl, **gains)  # admissible, per joint too (raises naming the gain otherwise)
    back = space.to_params(space.to_gains(x0))
    for k in x0:
        assert_allclose(back[k], x0[k], rtol=0, atol=1e-12, err_msg=k)
    # a gain given per joint stays per joint; a shared-only gain cannot be
    assert GainSpace.from_gains({**g0, "theta2": [1.0, 2.0]}, ("theta2",), n=2).shape("theta2") == (2,)
    with pytest.raises(ValueError, match="lambda1"):
        GainSpace.from_gains(g0, ("lambda1",), per_joint=("lambda1",), n=2)
    with pytest.raises(ValueError, match="--per-joint: theta1 is not tuned"):
        tuning.TuneConfig(gains=("gamma1",), per_joint=("theta1",))


def test_cvar_is_the_mean_of_the_worst_tail():
    c = jnp.asarray(np.random.default_rng(0).permutation(np.arange(1.0, 21.0)))
    assert_allclose(tuning.cvar(c, 0.9), np.mean([19.0, 20.0]), rtol=1e-15, atol=0)  # ⌈0.1·20⌉ = 2 worst
    assert_allclose(tuning.cvar(c, 0.0), np.mean(np.arange(1.0, 21.0)), rtol=1e-15, atol=0)
    assert_allclose(tuning.cvar(c, 0.99), 20.0, rtol=0, atol=0)
    g = jax.grad(lambda c: tuning.cvar(c, 0.75))(c)  # the 5 worst carry weight 1/5 each
    assert_allclose(np.sort(np.asarray(g)), [0.0] * 15 + [0.2] * 5, rtol=1e-15, atol=0)


def test_overshoot_is_zero_inside_the_limit_and_relative_beyond():
    act = afx.actuation(3, torque_limit=[10.0, 20.0, np.inf])
    u = jnp.asarray([-15.0, 5.0, 1e6])
    assert_allclose(act.overshoot(u), [0.5, 0.0, 0.0], rtol=0, atol=0)
    g = jax.jacobian(act.overshoot)(u)
    assert np.all(np.isfinite(np.asarray(g))) and float(g[0, 0]) == -0.1


# --- objective ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def short_setup():
    """Case-2 AFxNTSM, 2 scenarios, T = 0.3 s at dt = 2e-3 s (calibrated at the paper gains).

    Energy penalty on; peak-torque and chattering penalties off here, because max_k |u_k| and
    Σ_k |u_{k+1} − u_k| have kinks that central differences straddle (their AD is checked for NaN
    in the random-draw tests, which use the default weights).
    """
    system = afx.paper_system(2)
    g0 = afx.gains(system.controller)
    space = GainSpace.from_gains(g0, tuning.TUNED["afxntsm"])
    opts = afx.SimOptions(t1=0.3, dt=2e-3, divergence_bound=1e3)
    obj = tuning.make_objective(system, space, opts, tuning.Weights(peak_torque=0.0, chattering=0.0))
    raw = _draw(system, 2, 3, t_f_range=(0.1, 0.3))
    x0 = space.to_params(g0)
    batch = tuning.calibrate(obj, x0, raw)
    vg = eqx.filter_jit(lambda o, x, b, phi: o.value_and_grad(x, b, phi))
    val = eqx.filter_jit(lambda o, x, b, phi: o(x, b, phi)[0])
    return obj, x0, batch, vg, val


def test_objective_is_one_at_the_starting_gains(short_setup):
    obj, x0, batch, vg, val = short_setup
    assert_allclose(val(obj, x0, batch, jnp.asarray(0.0)), 1.0, rtol=1e-12, atol=0)


def test_objective_gradient_matches_central_differences(short_setup):
    obj, x0, batch, vg, val = short_setup
    rng = np.random.default_rng(1)
    x = {k: v + 0.15 * rng.standard_normal() for k, v in x0.items()}
    h = 1e-5
    for phi in (jnp.asarray(0.0), jnp.asarray(0.05)):  # exact and smoothed sign
        (loss, aux), g = vg(obj, x, batch, phi)
        assert float(aux["grad_kept"]) == 1.0
        assert float(aux["terms"][1]) > 1.0  # the energy penalty is active at x
        assert_allclose(loss, val(obj, x, batch, phi), rtol=1e-13, atol=0)
        for k in x:
            xp, xm = dict(x), dict(x)
            xp[k], xm[k] = x[k] + h, x[k] - h
            fd = (float(val(obj, xp, batch, phi)) - float(val(obj, xm, batch, phi))) / (2 * h)
            # atol: the tiny λ components (~1e-4) meet FD error ~1e-9 from the exact sign's jumps
            assert_allclose(g[k], fd, rtol=1e-5, atol=1e-7, err_msg=f"{k}, phi = {float(phi)}")


def test_members_in_chunks_give_the_same_values_and_gradients(short_setup, monkeypatch):
    """`over_members` in chunks (with a remainder) equals one vmap, also for vjp closures; the
    objective's value, per-member gradient and metrics with chunks of one member equal the whole batch's."""
    from tuning._objective import over_members

    xs = (jnp.arange(5.0), jnp.arange(10.0).reshape(5, 2))
    f = lambda m: (jnp.sin(m[0]) * m[1], jax.vjp(lambda y: jnp.sum(y**3), m[1])[1])  # noqa: E731
    (a, vjps), (b, vjps_b) = over_members(f, xs, 2), jax.vmap(f)(xs)
    assert_allclose(a, b, rtol=0, atol=0)
    assert_allclose(over_members(lambda v: v(1.0)[0], vjps, 2), jax.vmap(lambda v: v(1.0)[0])(vjps_b), rtol=0, atol=0)
    obj, x0, batch, vg, val = short_setup
    x = {k: v + 0.1 for k, v in x0.items()}
    (J, aux), g = vg(obj, x, batch, jnp.asarray(0.0))
    monkeypatch.setattr(tuning._objective, "member_chunk", lambda n: 1)
    (J1, aux1), g1 = eqx.filter_jit(lambda o, x, b: o.value_and_grad(x, b, 0.0))(obj, x, batch)
    assert_allclose(J1, J, rtol=1e-14, atol=0)
    for k in g:
        assert_allclose(g1[k], g[k], rtol=1e-12, atol=1e-15, err_msg=k)


def test_objective_scalarised_in_the_paper_arm_mode_equals_the_array_program(short_setup, monkeypatch):
    """In a process set up for the paper's 2-DOF arm (`configure_xla_cpu(duplicate_fusions=False)`) the
    objective's vmapped rollouts are scalarised (`scalarize_vmapped`): J and its gradient as the array
    program's (this process duplicates fusions, so it runs the array program by default)."""
    from afxntsm_jax._fast._xla import NO_DUPLICATION_EXTRA_OPTIONS

    obj, x0, batch, vg, val = short_setup
    assert obj.opts.scalarize is None
    monkeypatch.setenv("XLA_FLAGS", f"--xla_backend_extra_options={NO_DUPLICATION_EXTRA_OPTIONS}")
    scal = tuning.make_objective(obj.system, obj.space, dataclasses.replace(obj.opts, scalarize=None), obj.weights)
    assert scal.opts.scalarize is True
    x = {k: v + 0.1 for k, v in x0.items()}
    (J, _), g = vg(obj, x, batch, jnp.asarray(0.0))
    (Js, _), gs = vg(scal, x, batch, jnp.asarray(0.0))
    assert_allclose(Js, J, rtol=1e-12, atol=0)
    for k in g:
        assert_allclose(gs[k], g[k], rtol=1e-10, atol=1e-14, err_msg=k)


def test_failed_member_is_masked_and_penalised(short_setup):
    obj, x0, batch, vg, val = short_setup
    x = dict(x0)
    x["gamma2"] = x0["gamma2"] + 2e4  # γ2 ≈ 1e6: RK4 at dt = 2e-3 s goes unstable
    (loss, aux), g = vg(obj, x, batch, jnp.asarray(0.0))
    assert_allclose(loss, obj.weights.failure, rtol=1e-14, atol=0)
    assert_allclose(aux["fail_fraction"], 1.0, rtol=0, atol=0)
    assert all(np.isfinite(float(v)) and float(v) == 0.0 for v in g.values())


def test_step_rejection_backtracks_to_the_anchor_and_off_is_plain_optax(short_setup):
    """A step of sgd far too long (every gain × e^±~10: the rollout fails, J = w_fail) is rejected:
    the next iterate is the anchor's update at half the length, and so on until J ≤ (1 + ρ) J⁰;
    then the step regrows ×2 (`GROW`). With ρ = ∞ the same steps are plain sgd."""
    import optax

    obj, x0, batch, vg, val = short_setup
    lr = 20.0
    (J0, _), g0 = vg(obj, x0, batch, jnp.asarray(0.0))
    full = {k: x0[k] - lr * g0[k] for k in x0}  # the first step
    tuner = tuning.Tuner(obj, optax.sgd(lr), 20, rejection=0.02)
    x, state, m = tuner.step(x0, tuner.init(x0), batch)
    aval = lambda tree: jax.tree_util.tree_map(lambda a: (a.shape, a.dtype, a.weak_type), tree)  # noqa: E731
    assert aval((x, state)) == aval((x0, tuner.init(x0)))  # the step's own types: no recompilation at step 1
    assert not bool(m["rejected"]) and float(m["step_scale"]) == 1.0
    assert_allclose(float(state.anchor.loss), float(J0), rtol=1e-14, atol=0)
    for k in x0:
        assert_allclose(x[k], full[k], rtol=1e-14, atol=0)
    scale, rejections = 1.0, 0
    while True:
        x, state, m = tuner.step(x, state, batch)
        if not bool(m["rejected"]):
            break
        rejections += 1
        scale /= 2
        assert float(m["loss"]) > 1.02 * float(J0) and float(m["step_scale"]) == scale
        for k in x0:  # from the anchor x⁰ with its gradient, at the halved length
            assert_allclose(x[k], x0[k] - scale * lr * g0[k], rtol=1e-13, atol=1e-15)
        assert rejections < 15
    assert rejections >= 1 and float(m["loss"]) <= 1.02 * float(J0)
    assert float(m["step_scale"]) == min(1.0, tuning._tuner.GROW * scale)
    # off: the plain sgd iterates, J ignored
    plain = tuning.Tuner(obj, optax.sgd(lr), 20)
    x1, st, m1 = plain.step(x0, plain.init(x0), batch)
    x2, st, m2 = plain.step(x1, st, batch)
    (_, _), g1 = vg(obj, x1, batch, jnp.asarray(0.0))
    assert float(m2["loss"]) > 1.02 * float(J0) and not bool(m2["rejected"])
    for k in x0:
        assert_allclose(x2[k], x1[k] - lr * g1[k], rtol=1e-13, atol=1e-15)


def test_warmup_raises_the_learning_rate_linearly_then_decays():
    """adam under a constant gradient steps exactly its learning rate (m̂/√v̂ = 1, up to ε = 1e-8;
    the schedule in float32):
    lr (k + 1)/(W + 1) for k ≤ W, then the cosine decay to lr × final_fraction at the last step;
    W = 0 is the plain cosine decay."""
    import optax

    lr, W, K = 0.3, 5, 40
    for warm in (W, 0):
        opt = tuning.default_optimizer(lr, 1e9, K, 0.01, warmup_steps=warm)
        x, g = {"a": jnp.asarray(1.0)}, {"a": jnp.asarray(0.5)}
        state, steps = opt.init(x), []
        for _ in range(K):
            u, state = opt.update(g, state, x)
            steps.append(-float(u["a"]))
        decay = optax.cosine_decay_schedule(lr, K - warm, alpha=0.01)
        want = [lr * (k + 1) / (W + 1) for k in range(W)] if warm else []
        want += [float(decay(k)) for k in range(K - len(want))]
        assert_allclose(steps, want, rtol=1e-6, atol=0)  # optax evaluates the schedule in float32
    short = tuning.default_optimizer(lr, 1e9, 3, 0.01, warmup_steps=W)  # the warm-up clipped to K − 1 = 2 steps
    state = short.init(x)
    for k in range(3):
        u, state = short.update(g, state, x)
        assert_allclose(-float(u["a"]), lr * (k + 1) / 3, rtol=1e-6, atol=0)


@pytest.fixture(scope="module")
def limited_setup():
    """Case-2 AFxNTSM with a 150 N·m limit on joint 1 (the paper gains command 1400–2200 N·m there),
    θ1 and γ1 per joint, T = 0.3 s at dt = 2e-3 s, 3 scenarios."""
    problem = tuning.case2_problem(tuning.TuneConfig(t_f_min=0.1, t_f_max=0.2)).replace(
        {"actuation.torque_limit": [150.0, 1e6]})
    system = problem.system()
    g0 = afx.gains(system.controller)
    opts = afx.SimOptions(t1=0.3, dt=2e-3, divergence_bound=1e3)
    raw = tuning.problem_scenarios(problem.scenarios(), 3, 7, system.controller, system)
    per = GainSpace.from_gains(g0, ("theta1", "gamma1", "lambda1"), per_joint=("theta1", "gamma1"), n=2)
    shared = GainSpace.from_gains(g0, ("theta1", "gamma1", "lambda1"))
    w = tuning.Weights(peak_torque=0.0, chattering=0.0)
    objs = {name: tuning.make_objective(system, space, opts, w._replace(saturation=ws), objective=o)
            for name, space, o, ws in (("per", per, "rms", 1e3), ("shared", shared, "rms", 1e3),
                                       ("cvar", per, "cvar", 1e3), ("peak", per, "peak", 1e3),
                                       ("smooth", per, "rms", 0.0))}
    batches = {k: tuning.calibrate(o, o.space.to_params(g0), raw) for k, o in objs.items()}
    vg = eqx.filter_jit(lambda o, x, b: o.value_and_grad(x, b, 0.0))
    val = eqx.filter_jit(lambda o, x, b: o(x, b, 0.0)[0])
    return objs, batches, g0, vg, val


def test_per_joint_gradient_sums_to_the_shared_one_and_matches_differences(limited_setup):
    """At equal per-joint values, ∂J/∂x (shared) = Σ_j ∂J/∂x_j (chain rule), to 1e-10 relative, with the
    saturation penalty active (the gains grown 30 %: longer at the limit than at the start); each
    per-joint component against central differences (h = 1e-5) at rtol 1e-5 where J is smooth (no
    saturation penalty: the time saturated is piecewise constant, its derivative a surrogate's)."""
    objs, batches, g0, vg, val = limited_setup
    per, shared, smooth = objs["per"], objs["shared"], objs["smooth"]
    xs = {k: v + 0.26 for k, v in shared.space.to_params(g0).items()}  # softplus(0.54 + 0.26) ≈ 1.3 softplus(0.54)
    xp = {k: jnp.broadcast_to(v, per.space.shape(k)) for k, v in xs.items()}
    (ls, aux_s), gs = vg(shared, xs, batches["shared"])
    (lp, aux_p), gp = vg(per, xp, batches["per"])
    assert float(aux_p["terms"][4]) > 0  # longer saturated than the starting gains
    assert_allclose(lp, ls, rtol=1e-13, atol=0)
    for k in xs:
        assert_allclose(np.sum(gp[k]), gs[k], rtol=1e-10, atol=1e-14, err_msg=k)
    (_, _), g = vg(smooth, xp, batches["smooth"])
    h = 1e-5
    for k in ("theta1", "gamma1"):
        for j in range(2):
            e = jnp.zeros(2).at[j].set(h)
            fd = (float(val(smooth, {**xp, k: xp[k] + e}, batches["smooth"]))
                  - float(val(smooth, {**xp, k: xp[k] - e}, batches["smooth"]))) / (2 * h)
            assert_allclose(g[k][j], fd, rtol=1e-5, atol=1e-9, err_msg=f"{k}[{j}]")


def test_saturation_penalty_value_is_time_saturated_and_gradient_the_overshoots(limited_setup):
    """S (the batch-mean time saturated) in the value; w_S ∂ō/∂x (the mean relative overshoot) in the
    gradient, where the penalty is active: J − J_smooth and ∇J − ∇J_smooth against them, to 1e-12."""
    objs, batches, g0, vg, val = limited_setup
    per, smooth = objs["per"], objs["smooth"]
    x = {k: jnp.broadcast_to(v + 0.26, per.space.shape(k)) for k, v in per.space.to_params(g0).items()}
    (lp, _), gp = vg(per, x, batches["per"])
    (ls, _), g_s = vg(smooth, x, batches["smooth"])
    m, _ = per.metrics(x, batches["per"])
    S = float(np.mean(np.mean(np.asarray(m.saturated_fraction), axis=-1)))
    assert_allclose(lp - ls, per.weights.saturation * (S - float(jnp.mean(batches["per"].ref[:, 4]))),
                    rtol=1e-12, atol=0)
    mean_overshoot = lambda x: jnp.mean(per.metrics(x, batches["per"])[0].overshoot)  # noqa: E731
    d = jax.grad(mean_overshoot)(x)
    for k in x:
        assert_allclose(gp[k] - g_s[k], per.weights.saturation * d[k], rtol=1e-9, atol=1e-12, err_msg=k)


def test_every_objective_is_one_at_the_start_and_penalises_overshoot(limited_setup):
    objs, batches, g0, vg, val = limited_setup
    for name in ("per", "cvar", "peak"):
        o = objs[name]
        x0 = o.space.to_params(g0)
        assert_allclose(val(o, x0, batches[name]), 1.0, rtol=1e-12, atol=0, err_msg=name)
    o = objs["per"]
    x = {k: v + 0.26 for k, v in o.space.to_params(g0).items()}
    raw, status = o.terms(x, batches["per"])
    loss, aux = o(x, batches["per"])
    excess = float(jnp.mean(raw[:, 4]) - o.weights.saturation_budget * jnp.mean(batches["per"].ref[:, 4]))
    assert excess > 0 and float(jnp.max(batches["per"].ref[:, 4])) > 0  # the limit is reached at the start too
    tracking = float(jnp.sum(raw[:, 0]) / jnp.sum(batches["per"].ref[:, 0]))
    energy = float(jnp.sum(raw[:, 1]) / jnp.sum(batches["per"].ref[:, 1]))
    expected = tracking + o.weights.energy * max(energy - 1, 0) ** 2 + o.weights.saturation * excess
    assert_allclose(loss, expected, rtol=1e-12, atol=0)


def test_saturation_margin_is_z_standard_errors_of_the_paired_difference():
    """With z_S > 0 the saturation excess gains z_S · sd_b(σ_b − σ_b⁰) / √B (to 1e-12 against NumPy);
    where every member saturates as long as its reference (zero variance) the value is the z_S = 0
    one and the gradient finite; elsewhere the gradient matches central differences (rtol 1e-6)."""
    from tuning._objective import _aggregate

    rng = np.random.default_rng(3)
    ref = jnp.asarray(rng.uniform(0.5, 1.5, (6, 5)))
    raw = ref.at[:, 4].add(jnp.asarray(rng.uniform(-0.01, 0.03, 6)) * ref[:, 4])
    status = jnp.zeros(6, int)
    w = tuning.Weights(saturation_z=2.0, saturation_budget=1.0)
    J = lambda r, w=w: _aggregate(r, status, ref, w)[0]  # noqa: E731
    d = np.asarray(raw[:, 4] - ref[:, 4])
    margin = 2.0 * np.std(d, ddof=1) / np.sqrt(6)
    assert_allclose(J(raw) - J(raw, w._replace(saturation_z=0.0)), w.saturation * margin, rtol=1e-12, atol=0)
    g = jax.grad(J)(ref)  # σ = σ⁰: zero variance, on the kink of max(·, 0)
    assert np.all(np.isfinite(np.asarray(g)))
    assert_allclose(J(ref), J(ref, w._replace(saturation_z=0.0)), rtol=0, atol=0)
    g = np.asarray(jax.grad(J)(raw))[:, 4]
    h = 1e-7
    for b in range(6):
        fd = (float(J(raw.at[b, 4].add(h))) - float(J(raw.at[b, 4].add(-h)))) / (2 * h)
        assert_allclose(g[b], fd, rtol=1e-6, atol=0, err_msg=f"member {b}")


def test_peak_objective_needs_the_fault_inside_the_horizon():
    system = afx.paper_system(2)
    g0 = afx.gains(system.controller)
    space = GainSpace.from_gains(g0, ("theta1",))
    o = tuning.make_objective(system, space, afx.SimOptions(t1=0.1, dt=5e-3), objective="peak")
    with pytest.raises(ValueError, match="objective peak needs every fault inside the horizon T = 0.1 s"):
        tuning.calibrate(o, space.to_params(g0), _draw(system, 2, 0, t_f_range=(0.5, 1.0)))


def _draws(x0, n, scale, seed):
    rng = np.random.default_rng(seed)
    return {k: jnp.asarray(v + scale * rng.standard_normal(n)) for k, v in x0.items()}


def _default_objective(t1, seed):
    system = afx.paper_system(2)
    g0 = afx.gains(system.controller)
    space = GainSpace.from_gains(g0, tuning.TUNED["afxntsm"])
    obj = tuning.make_objective(system, space, afx.SimOptions(t1=t1, dt=2e-3, divergence_bound=1e3))
    x0 = space.to_params(g0)
    return obj, x0, tuning.calibrate(obj, x0, _draw(system, 2, seed))


def _check_draws(obj, x0, batch, n, seed):
    many = eqx.filter_jit(jax.vmap(lambda x: obj.value_and_grad(x, batch, 0.0)))
    (loss, aux), g = many(_draws(x0, n, 1.5, seed))
    g = np.stack([np.asarray(v) for v in g.values()], -1)
    assert np.all(np.isfinite(np.asarray(loss)))
    assert np.all(np.isfinite(g)), np.argwhere(~np.isfinite(g))
    return np.asarray(aux["fail_fraction"])


def test_no_nan_gradient_over_random_admissible_gains():
    fail = _check_draws(*_default_objective(0.2, seed=4), 200, seed=0)
    assert fail.max() > 0  # the draws do reach gains where RK4 fails, so the masking is exercised


@pytest.mark.slow
def test_no_nan_gradient_over_1000_draws_longer_horizon():
    _check_draws(*_default_objective(3.0, seed=5), 1000, seed=1)


def test_nelder_mead_converges_within_budget():
    f = lambda x: float(np.sum((x - np.array([1.0, -2.0, 0.5])) ** 2))  # noqa: E731
    res = tuning.nelder_mead(f, np.zeros(3), max_evaluations=300)
    assert res.n_evaluations == 300 and len(res.history) == 300 == len(res.seconds)
    assert_allclose(res.x, [1.0, -2.0, 0.5], rtol=0, atol=1e-4)
    assert np.all(np.diff(res.history) <= 0) and np.all(np.diff(res.seconds) >= 0)


def test_cmaes_converges_in_whole_generations_within_budget():
    """CMA-ES (the `cma` package) on a 10-D ill-conditioned quadratic: whole generations of λ = 10,
    never above the budget, best-so-far monotone, and the optimum to 1e-3."""
    target = np.linspace(-1, 1, 10)
    scales = np.logspace(0, 2, 10)
    f = lambda X: np.sum((scales * (np.asarray(X) - target)) ** 2, axis=-1)  # noqa: E731
    res = tuning.cmaes(f, np.zeros(10), max_evaluations=3005, popsize=10, seed=3)
    assert res.n_evaluations == 3000 and np.all(np.diff(res.history) <= 0)
    assert_allclose(res.x, target, rtol=0, atol=1e-3)
    assert tuning.cmaes(f, np.zeros(10), max_evaluations=9, popsize=10).n_evaluations == 0


# --- CLI: kill and resume -------------------------------------------------------------------

TINY = ["--steps", "60", "--batch", "2", "--pool", "4", "--train-t-final", "1.0", "--train-dt", "5e-3",
        "--checkpoint-every", "3", "--per-joint", "theta1", "--quiet", "--json"]
AFXNTSM = [sys.executable, "-m", "afxntsm_jax.cli", "tune"]


def _env(tmp_path):
    env = dict(os.environ)
    env["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path / "jax_cache")
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    env["JAX_PLATFORMS"] = "cpu"
    return env


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    """The uninterrupted CLI run: (its JSON output, its folder, the environment with the compile cache)."""
    tmp = tmp_path_factory.mktemp("tune")
    env = _env(tmp)
    # held-out at the training setting and size: its objective reuses the compiled training one
    full = subprocess.run(AFXNTSM + TINY + ["--out", str(tmp / "full"), "--heldout-batch", "2",
                                            "--heldout-t-final", "1.0", "--heldout-dt", "5e-3",
                                            "--baselines", "cmaes,nelder-mead"],
                          capture_output=True, text=True, env=env, timeout=300)
    assert full.returncode == 0, full.stderr[-2000:]
    return json.loads(full.stdout), tmp / "full", env


def test_cli_tune_sigkill_then_resume_equals_uninterrupted(full_run, tmp_path):
    ref, full_dir, env = full_run
    assert set(ref) >= {"initial_gains", "tuned_gains", "train_loss", "heldout", "n_simulations"}
    assert set(ref["heldout"]) == {"initial", "tuned", "cmaes", "nelder-mead"}
    for name, h in ref["heldout"].items():
        assert set(h) >= {"rms_mean", "energy_mean", "loss", "n_simulations", "saturated_mean"}, name
    assert ref["n_simulations"] == 60 * 2 == ref["heldout"]["tuned"]["n_simulations"]
    assert ref["heldout"]["nelder-mead"]["n_simulations"] == 60 * 2
    assert 0 < ref["heldout"]["cmaes"]["n_simulations"] <= 60 * 2  # whole generations of λ = 10
    assert ref["n_parameters"] == 10  # θ1 per joint (2) + 8 shared
    # every gain of the controller, θ1 per joint; tuned.json is a problem file with them
    assert set(ref["tuned_gains"]) == set(afx.gains(afx.make_controller("afxntsm")))
    assert len(ref["tuned_gains"]["theta1"]) == 2 and ref["tuned_gains"]["eta1"] == 0.8
    tuned = afx.load_problem(str(full_dir / "tuned.json"))
    assert tuned.controller["gains"] == ref["tuned_gains"]
    history = json.load(open(full_dir / "history.json"))
    assert len(history) == 60
    for row in history:  # every iterate admissible
        assert row["theta1_1"] > 0 and row["theta1_2"] > 0 and row["gamma2"] > 0 and row["lambda3"] > 0
        assert 0 < row["gamma10"] < 1 < row["gamma20"]
        assert "eta1" not in row  # the surface exponents are not tuned by default (DEFAULT_TUNED)

    out = tmp_path / "killed"
    args = AFXNTSM + TINY + ["--out", str(out), "--no-eval"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    ckpt = out / "checkpoint.npz"
    deadline = time.time() + 240
    while not ckpt.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(30) == -signal.SIGKILL
    done = len(tuning.read_checkpoint(ckpt, tuning.TuneConfig(
        steps=60, batch=2, pool=4, train_t1=1.0, train_dt=5e-3, checkpoint_every=3, per_joint=("theta1",)))[2])
    assert 0 < done < 60  # killed mid-run

    resumed = subprocess.run(args + ["--resume"], capture_output=True, text=True, env=env, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    got = json.loads(resumed.stdout)["tuned_gains"]
    for k, v in ref["tuned_gains"].items():
        assert_allclose(got[k], v, rtol=1e-12, atol=1e-12, err_msg=k)
    assert len(json.load(open(out / "history.json"))) == 60


def test_resume_with_step_rejection_equals_uninterrupted(tmp_path):
    """The fixed batch (rejection on) at a learning rate that overshoots: a run checkpointed at step 5
    by hand and resumed by `tuning.train` ends on bitwise the gains of an uninterrupted run; the
    result is the anchor, the last accepted iterate (its J the last accepted row's)."""
    cfg = tuning.TuneConfig(steps=12, batch=2, train_t1=0.5, train_dt=5e-3, checkpoint_every=4, learning_rate=2.0,
                            heldout_batch=2)
    setup = tuning.Setup(cfg)
    assert setup.rejects
    x_full, history = tuning.train(setup, tmp_path / "full", progress=False)
    assert sum(r["rejected"] for r in history) >= 1
    accepted = [r["loss"] for r in history if not r["rejected"]]
    assert_allclose(float(tuning._loop._value(setup.objective, x_full, setup.train_batch)), accepted[-1], rtol=1e-13, atol=0)
    params, state = setup.x0, setup.tuner.init(setup.x0)
    rows = []
    for k in range(5):
        new, state, m = setup.tuner.step(params, state, setup.batch(k))
        rows.append(tuning._loop._row(k, params, m, setup.space, 0.0))
        params = new
    os.makedirs(tmp_path / "killed")
    tuning.save_checkpoint(tmp_path / "killed", cfg, params, state, rows)
    x_resumed, resumed = tuning.train(setup, tmp_path / "killed", checkpoint=tmp_path / "killed" / tuning.CHECKPOINT,
                                      progress=False)
    assert [r["loss"] for r in resumed] == [r["loss"] for r in history]
    for k in x_full:
        assert float(x_resumed[k]) == float(x_full[k]), k


#: Kill points (K-th write of the checkpoint, phase), drawn once from a seeded RNG: 5 runs, each
#: resuming the last (a run writes 20 checkpoints: every 3 of 60 steps).
_RNG = np.random.default_rng(15)
KILL_POINTS = list(zip(_RNG.choice(np.arange(1, 5), 5).tolist(), ("during", "before", "after", "during", "during")))


@pytest.mark.slow  # 6 CLI processes (~2 min on 2 cores); run with -m slow
def test_cli_tune_sigkill_at_five_points_resumes_bitwise(full_run, tmp_path):
    """SIGKILL at each of `KILL_POINTS` (tests/_crash.py), then a run to the end: bitwise the gains of
    the uninterrupted run, and no temporary file left."""
    ref, _, env = full_run
    out = tmp_path / "killed5"
    args = TINY + ["--out", str(out), "--no-eval"]
    crash = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_crash.py")
    steps = []
    for k, phase in KILL_POINTS:
        p = subprocess.run([sys.executable, crash, r"^checkpoint\.npz$", str(k), phase, "tune", *args,
                            *(["--resume"] if steps else [])], capture_output=True, text=True, env=env, timeout=300)
        assert p.returncode == -signal.SIGKILL, p.stderr[-2000:]
        steps.append(len(json.load(open(out / "history.json"))) if (out / "history.json").exists() else 0)
    assert steps == sorted(steps) and 0 < steps[-1] < 60, steps
    resumed = subprocess.run(AFXNTSM + args + ["--resume"], capture_output=True, text=True, env=env, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    got = json.loads(resumed.stdout)["tuned_gains"]
    assert got == ref["tuned_gains"]  # bitwise: the JSON floats round-trip exactly
    assert [f for f in os.listdir(out) if f.endswith(".tmp")] == []


def test_cli_tune_rejects_existing_checkpoint_and_bad_values(tmp_path):
    from afxntsm_jax import cli

    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "checkpoint.npz").write_bytes(b"")
    assert cli.main(["tune", "--out", str(tmp_path / "x"), "--steps", "1"]) == 2
    assert cli.main(["tune", "--out", str(tmp_path / "y"), "--batch", "0"]) == 2
    assert cli.main(["tune", "--out", str(tmp_path / "y"), "--batch", "4", "--pool", "2"]) == 2


def test_cli_tune_step_rejection_bad_values_are_one_line_and_touch_nothing(tmp_path, capsys):
    from afxntsm_jax import cli

    for value in ("-1", "nan", "x"):
        assert cli.main(["tune", "--out", str(tmp_path / "z"), "--step-rejection", value]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--step-rejection" in err[0] and repr(value) in err[0], err
    assert not (tmp_path / "z").exists()


def test_tune_three_links(capsys):
    """links = 3: the default 3-link loop, 3-joint scenarios around its q(0), per-joint metrics of length 3
    (no optimiser step: compiling the N = 3 gradient takes ~1 min on this machine)."""
    from afxntsm_jax import cli

    cfg = tuning.TuneConfig(links=3, steps=2, batch=2, pool=2, heldout_batch=2, train_t1=0.2, train_dt=5e-3)
    setup = tuning.Setup(cfg)
    assert isinstance(setup.system.plant, afx.NLinkArm) and setup.system.n == 3
    for batch in (setup.pool, setup.heldout_raw):
        assert batch.q0.shape == (2, 3) and batch.dq0.shape == (2, 3)
        assert_allclose(batch.q0, np.broadcast_to(afx.nlink_q0(3), (2, 3)), rtol=0, atol=cfg.q0_spread)
    assert np.all(np.isfinite(setup.pool.ref)) and np.all(np.asarray(setup.pool.ref)[:, :4] > 0)
    assert np.all(np.asarray(setup.pool.ref)[:, 4] == 0)  # no torque limit: no overshoot
    assert setup.batch(5) is setup.train_batch  # pool = batch: the same scenarios at every step
    metrics, status = eqx.filter_jit(lambda o, x, b: o.metrics(x, b, 0.0))(setup.objective, setup.x0, setup.train_batch)
    assert metrics.rms.shape == (2, 3) and np.all(np.asarray(status) == 0) and np.all(np.isfinite(metrics.rms))
    assert cfg.to_json()["links"] == 3 and tuning.TuneConfig.from_json(json.loads(json.dumps(cfg.to_json()))) == cfg
    assert cli.main(["tune", "--links", "1", "--out", "unused"]) == 2
    assert "--links must be an integer >= 2, got 1" in capsys.readouterr().err
