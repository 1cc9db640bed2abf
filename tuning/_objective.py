"""The tuning objective: scenario batches, per-member costs, failed members masked (SPEC §8, §13).

For gains g(x) (`GainSpace`) and a batch of B scenarios (initial states, fault times, or any
sampled closed loop), with c_b a member's tracking cost and a superscript 0 its value at the
starting gains (`calibrate` stores them in the batch as ``ref``):

    J(x) = T(c) + Σ_{k ∈ E, U, C} w_k max(X_k / β_k − 1, 0)² + w_S max(S − β_S S⁰ + z_S SE, 0),
    X_k  = Σ_b m_{k,b} / Σ_b m_{k,b}⁰,   S = (1/B) Σ_b σ_b,   SE = sd_b(σ_b − σ_b⁰) / √B,

with failed members (status ≠ ok) replaced by their reference in every X_k and S. The tracking
term T is chosen by ``objective``:

- ``"rms"`` (the paper's): c_b = r̄_b, the per-joint RMS of e averaged over the joints, and
  T = Σ_b [ok_b c_b + (1 − ok_b) w_fail c_b⁰] / Σ_b c_b⁰;
- ``"peak"``: c_b the post-fault peak |e_i| averaged over the joints (every training fault must
  fall inside the training horizon), T as for ``"rms"``;
- ``"cvar"``: c_b = r̄_b, T = CVaR_α(c) / CVaR_α(c⁰), the mean of the ⌈(1 − α) B⌉ largest
  per-scenario costs (failed members at w_fail c_b⁰): the robust objective over the scenario
  distribution.

The penalised metrics are m_E = E = ∫‖u‖² dt, m_U = Ū the peak |u_i| averaged over the joints,
m_C = C̄ the chattering index (total variation of u_i per second) averaged over the joints
(SPEC §5), and σ_b the member's time saturated (fraction of T with |u_i| at the limit, averaged
over the joints). σ is piecewise constant in the gains, so its gradient is taken from a
surrogate (straight-through): σ + ō − sg(ō), with ō the time-mean overshoot of the commanded
|u_i| beyond the limit, relative to it (`Actuation.overshoot`: zero iff the actuator never
saturates, and differentiable) and sg the stop-gradient; the value is σ, the derivative ō's.
Every X_k is a batch-mean metric over the batch-mean metric of
the starting gains *on the same scenarios* (low variance from one minibatch to the next), so
J = 1 at the start and the budgets β_k (default 1) say "no more energy / peak torque /
chattering than the starting gains"; above its budget a penalty grows quadratically, so the
gains cannot grow without bound. The saturation penalty is exact (linear): no more time
saturated than β_S × the starting gains', less z_S standard errors SE of the paired difference
S − S⁰ (a one-sided upper confidence bound: the time saturated is a few samples per scenario, so
the mean of B scenarios carries a sampling error of the order of the margin itself, and gains that
merely ride S = β_S S⁰ on the training batch saturate more than the start on unseen scenarios
about as often as not).

A member whose rollout fails (RK4 unstable at large gains) costs the constant w_fail and
contributes *no* gradient: `Objective.value_and_grad` forms the gradient member by member and
discards a failed member's vector-Jacobian product by a select, so inf·0 in its backward pass can
never reach the batch gradient as NaN (use it rather than `jax.grad` of the value).

The sign of the reaching law may be smoothed to s/(|s| + φ) through the controllers' ``phi``
field (SPEC §3); φ is an argument (traced), so it can be annealed without recompiling. φ = 0 is
the exact law.
"""

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import afxntsm_jax as afx
from afxntsm_jax._fast import member_chunk, scalarize_vmapped
from afxntsm_jax._numerics import safe_norm
from afxntsm_jax._simulate import OK

from ._bijections import GainSpace

#: Names of the per-member cost terms, in the order of `Objective.terms`.
TERMS = ("tracking", "energy", "peak_torque", "chattering", "saturation")
#: The tracking terms T of J (module docstring).
OBJECTIVES = ("rms", "peak", "cvar")


class Scenarios(NamedTuple):
    """A batch of B scenarios: initial states (B, n), rad and rad/s, fault times t_f (B,), s,
    ``ref`` (B, 5), each member's raw terms (`TERMS`) at the starting gains (ones until `calibrate`),
    and optionally ``system``, each member's own closed loop (a `ClosedLoop` with a leading batch
    axis, from `afx.scenario_systems`; None: the objective's base system with t_f replaced)."""

    q0: jnp.ndarray
    dq0: jnp.ndarray
    t_f: jnp.ndarray
    ref: jnp.ndarray
    system: afx.ClosedLoop | None = None

    def take(self, idx) -> "Scenarios":
        """The members ``idx`` (an index array)."""
        return jax.tree_util.tree_map(lambda x: x[idx], self)


def problem_scenarios(config, batch: int, seed: int, controller, base, *, start: int = 0) -> Scenarios:
    """Scenarios start … start + B − 1 of ``seed`` drawn from a `ScenarioConfig` (`afx.sample_inputs`),
    each with its own closed loop built on ``base`` (`afx.scenario_systems`): the sampler of
    `afx.run_montecarlo` and of the settling study, so any sampled parameter (initial state, masses,
    faults, actuation) trains and evaluates."""
    inputs = afx.sample_inputs(config, batch, seed, start=start)
    system, q0, dq0 = afx.scenario_systems(inputs, controller, base)
    return Scenarios(q0, dq0, system.fault.t_f, jnp.ones((batch, len(TERMS)), q0.dtype), system)


def minibatch(pool: Scenarios, key, size: int) -> Scenarios:
    """``size`` distinct members of ``pool`` drawn by ``key`` (pure: a key gives one batch)."""
    n = pool.t_f.shape[0]
    if not 1 <= size <= n:
        raise ValueError(f"batch must be in 1..{n} (the pool size), got {size}")
    return pool.take(jax.random.permutation(key, n)[:size])


class Weights(NamedTuple):
    """Penalty weights w_E, w_U, w_C, budgets β_E, β_U, β_C (ratios to the starting gains), cost w_fail,
    and the weight w_S, budget β_S (a ratio to the starting gains) and margin z_S (standard errors)
    of the time saturated."""

    energy: float = 100.0
    peak_torque: float = 100.0
    chattering: float = 100.0
    energy_budget: float = 1.0
    peak_torque_budget: float = 1.0
    chattering_budget: float = 1.0
    failure: float = 10.0
    saturation: float = 1000.0
    saturation_budget: float = 1.0
    saturation_z: float = 0.0

    def penalty_weights(self):
        return jnp.asarray([self.energy, self.peak_torque, self.chattering])

    def budgets(self):
        return jnp.asarray([self.energy_budget, self.peak_torque_budget, self.chattering_budget])


def with_gains(system: afx.ClosedLoop, gains: dict, phi=None, grad_floor=None) -> afx.ClosedLoop:
    """``system`` with controller gains (and, if given, the boundary layer φ and the
    surrogate-gradient floor δ) replaced; traceable."""
    extra = {k: v for k, v in (("phi", phi), ("grad_floor", grad_floor)) if v is not None}
    values = {**gains, **extra}
    names = tuple(values)
    ctrl = eqx.tree_at(lambda c: tuple(getattr(c, k) for k in names), system.controller,
                       tuple(jnp.asarray(values[k]) for k in names))
    return eqx.tree_at(lambda s: s.controller, system, ctrl)


def member_metrics(gains, system, q0, dq0, t_f, phi, opts, grad_floor=None):
    """Metrics and status of one scenario (eq. 1 closed by the law with ``gains``)."""
    s = with_gains(system, gains, phi, grad_floor)
    s = eqx.tree_at(lambda s: s.fault.t_f, s, jnp.asarray(t_f, jnp.result_type(s.fault.t_f, float)))
    metrics, status, _ = afx.rollout(s, q0, dq0, opts)
    return metrics, status


def member_terms(metrics, objective: str = "rms"):
    """(c, E, Ū, C̄, σ) of one member: the raw cost terms, in the order of `TERMS` (σ with the
    overshoot's derivative, module docstring)."""
    tracking = jnp.mean(metrics.post_fault_peak if objective == "peak" else metrics.rms)
    overshoot = jnp.mean(metrics.overshoot)
    saturated = jnp.mean(metrics.saturated_fraction) + overshoot - jax.lax.stop_gradient(overshoot)
    return jnp.stack([tracking, metrics.energy, jnp.mean(metrics.max_abs_u), jnp.mean(metrics.chattering),
                      saturated])


def _terms_and_status(gains, system, q0, dq0, t_f, phi, opts, grad_floor, objective):
    metrics, status = member_metrics(gains, system, q0, dq0, t_f, phi, opts, grad_floor)
    return member_terms(metrics, objective), status


def cvar(c, alpha: float):
    """CVaR_α of the values c (B,): the mean of the ⌈(1 − α) B⌉ largest."""
    k = max(1, int(np.ceil((1 - alpha) * c.shape[0] - 1e-9)))
    return jnp.mean(jax.lax.top_k(c, k)[0])


def _aggregate(raw, status, ref, weights: Weights, objective: str = "rms", alpha: float = 0.9):
    """J from the raw terms (B, 5), status (B,) and references (B, 5) of a batch (module docstring)."""
    ok = status == OK
    okf = ok.astype(raw.dtype)
    safe = jnp.where(ok[:, None], raw, ref)  # failed members: their reference (neutral)
    total_ref = jnp.sum(ref, axis=0)
    cost = jnp.where(ok, safe[:, 0], weights.failure * ref[:, 0])
    tracking = (cvar(cost, alpha) / cvar(ref[:, 0], alpha) if objective == "cvar"
                else jnp.sum(cost) / total_ref[0])
    X = jnp.sum(safe[:, 1:4], axis=0) / total_ref[1:4]
    excess = jnp.maximum(X / weights.budgets() - 1, 0)
    d = safe[:, 4] - ref[:, 4]  # paired with the start, scenario by scenario
    se = safe_norm(d - jnp.mean(d), axis=0) / np.sqrt(max(d.shape[0] - 1, 1) * d.shape[0])
    saturated = jnp.mean(safe[:, 4]) - weights.saturation_budget * jnp.mean(ref[:, 4]) + weights.saturation_z * se
    loss = tracking + jnp.sum(weights.penalty_weights() * excess**2) + weights.saturation * jnp.maximum(saturated, 0)
    tracking_ok = jnp.sum(okf * safe[:, 0]) / jnp.maximum(jnp.sum(okf * ref[:, 0]), jnp.finfo(raw.dtype).tiny)
    aux = dict(terms=jnp.concatenate([tracking_ok[None], X, saturated[None]]), fail_fraction=1 - jnp.mean(okf))
    return loss, aux


def over_members(f, members, chunk: int):
    """``jax.vmap(f)(members)``, in chunks of ``chunk`` members (`jax.lax.map`) when there are more
    (`afxntsm_jax._fast.member_chunk`: the same values, a cache-sized working set). The members are
    padded to whole chunks with copies of the last (`lax.map` would trace a remainder apart, and
    vjp closures of two traces cannot be stacked); the copies' results are dropped."""
    B = jax.tree_util.tree_leaves(members)[0].shape[0]
    if B <= chunk:
        return jax.vmap(f)(members)
    pad = -B % chunk
    whole = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, 0)]), members)
    return jax.tree_util.tree_map(lambda x: x[:B], jax.lax.map(f, whole, batch_size=chunk))


def _select(keep, tree):
    """Zeroes the members (leading axis) of ``tree`` where ``keep`` is False; a select, so NaN-safe."""
    return jax.tree_util.tree_map(
        lambda x: jnp.where(keep.reshape(keep.shape + (1,) * (x.ndim - 1)), x, jnp.zeros_like(x)), tree)


class Objective(eqx.Module):
    """J(x) over a scenario batch (module docstring).

    ``system`` is the base closed loop (plant, fault profile and gain, disturbance;
    its controller supplies every gain that is not tuned); ``opts`` the
    simulation setting; ``objective`` the tracking term (`OBJECTIVES`) and ``alpha`` the CVaR level;
    ``outlier_factor`` κ and ``max_member_grad`` G_max the robust-gradient
    thresholds (`value_and_grad`); ``grad_floor`` δ the surrogate-gradient floor of the
    fractional powers (values unchanged; δ = 0, the default, gives the exact gradient).
    """

    system: afx.ClosedLoop
    space: GainSpace = eqx.field(static=True)
    opts: afx.SimOptions = eqx.field(static=True)
    weights: Weights = eqx.field(static=True)
    outlier_factor: float = eqx.field(static=True, default=10.0)
    max_member_grad: float = eqx.field(static=True, default=float("inf"))
    grad_floor: float = eqx.field(static=True, default=0.0)
    objective: str = eqx.field(static=True, default="rms")
    alpha: float = eqx.field(static=True, default=0.9)

    def _member(self, params, q0, dq0, t_f, system, phi):
        gains = self.space.to_gains(params)
        system = self.system if system is None else system
        return _terms_and_status(gains, system, q0, dq0, t_f, phi, self.opts, self.grad_floor, self.objective)

    def aggregate(self, raw, status, ref):
        return _aggregate(raw, status, ref, self.weights, self.objective, self.alpha)

    def _over_members(self, f, members):
        """f(*member) of every member of the tuple ``members`` (leading axis B; `over_members`)."""
        return over_members(lambda m: f(*m), members, member_chunk(self.system.n))

    @staticmethod
    def _scenarios(batch: Scenarios):
        return batch.q0, batch.dq0, batch.t_f, batch.system

    def terms(self, params, batch: Scenarios, phi=0.0):
        """Raw terms (B, 5) in the order of `TERMS`, and status (B,), of every member."""
        return self._over_members(lambda *m: self._member(params, *m, phi), self._scenarios(batch))

    def __call__(self, params, batch: Scenarios, phi=0.0):
        """J and aux = {terms: (Σ c / Σ c⁰ over ok members, X_E, X_U, X_C, S − β_S S⁰), fail_fraction}."""
        raw, status = self.terms(params, batch, phi)
        return self.aggregate(raw, status, batch.ref)

    def value_and_grad(self, params, batch: Scenarios, phi=0.0):
        """((J, aux), ∇_x J) with a per-member gradient that is robust by construction.

        ∇J = Σ_b (∂J/∂raw_b)·(∂raw_b/∂x) is formed member by member, g_b. A
        member's contribution is kept only if the member is ok, g_b is finite,
        ‖g_b‖ ≤ κ · median_b ‖g_b‖ (over the ok members) and, optionally,
        B ‖g_b‖ ≤ G_max (``max_member_grad``, default ∞ = off); the kept sum is
        rescaled by n_ok / n_kept. Failed members carry no gradient
        (their cost is the constant w_fail). The outlier rule exists because the
        discrete-time law has rare, huge derivative spikes: Π(e) = η1 |e|^{η1−1}
        (eq. 18) is sampled at a grid point close to a zero crossing of e, where
        ∂Π/∂e ∝ |e|^{η1−2}. aux gains ``grad_kept`` (n_kept / n_ok).
        """

        def one(q0, dq0, t_f, system):
            f = lambda p: self._member(p, q0, dq0, t_f, system, phi)  # noqa: E731
            raw, vjp_fn, status = jax.vjp(f, params, has_aux=True)
            return raw, status, vjp_fn

        raw, status, vjps = self._over_members(one, self._scenarios(batch))
        (loss, aux), ct = jax.value_and_grad(self.aggregate, has_aux=True)(raw, status, batch.ref)
        per = self._over_members(lambda v, c: v(c)[0], (vjps, ct))  # {name: (B,)}
        stacked = jnp.concatenate([x.reshape(x.shape[0], -1) for x in jax.tree_util.tree_leaves(per)], axis=-1)  # (B, P)
        ok = status == OK
        finite = jnp.all(jnp.isfinite(stacked), axis=-1)
        eligible = ok & finite
        norm = jnp.sqrt(jnp.sum(jnp.where(eligible[:, None], stacked, 0.0) ** 2, axis=-1))
        median = jnp.nanmedian(jnp.where(eligible, norm, jnp.nan))
        B = norm.shape[0]
        keep = eligible & (norm <= self.outlier_factor * median) & (B * norm <= self.max_member_grad)
        n_ok, n_keep = jnp.sum(ok), jnp.sum(keep)
        scale = jnp.where(n_keep > 0, n_ok / jnp.maximum(n_keep, 1), 0.0)
        grads = jax.tree_util.tree_map(lambda x: scale * jnp.sum(x, axis=0), _select(keep, per))
        aux = dict(aux, grad_kept=jnp.where(n_ok > 0, n_keep / jnp.maximum(n_ok, 1), 0.0))
        return (loss, aux), grads

    def metrics(self, params, batch: Scenarios, phi=0.0):
        """Full `afx.Metrics` (leading axis B) and status of every member."""
        gains = self.space.to_gains(params)
        def one(q0, dq0, t_f, system):
            return member_metrics(gains, self.system if system is None else system, q0, dq0, t_f, phi, self.opts)

        return self._over_members(one, self._scenarios(batch))


def make_objective(system, space: GainSpace, opts: afx.SimOptions, weights: Weights = Weights(),
                   outlier_factor: float = 10.0, max_member_grad: float = float("inf"),
                   grad_floor: float = 0.0, objective: str = "rms", alpha: float = 0.9) -> Objective:
    """The objective; batches must be `calibrate`d before use."""
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    if not 0 <= alpha < 1:
        raise ValueError(f"cvar alpha must be in [0, 1), got {alpha}")
    if not outlier_factor >= 1:
        raise ValueError(f"outlier_factor must be >= 1, got {outlier_factor}")
    if not max_member_grad > 0:
        raise ValueError(f"max_member_grad must be > 0, got {max_member_grad}")
    if not grad_floor >= 0:
        raise ValueError(f"grad_floor must be >= 0, got {grad_floor}")
    if opts.scalarize is None:  # the vmapped rollouts scalarised where the process is set up for it
        opts = dataclasses.replace(opts, scalarize=scalarize_vmapped())
    return Objective(system, space, opts, weights, outlier_factor, max_member_grad, grad_floor, objective, alpha)


@eqx.filter_jit
def _raw_terms(objective, params, batch, phi):
    return objective.terms(params, batch, phi)


def calibrate(objective: Objective, params, batch: Scenarios, phi=0.0) -> Scenarios:
    """``batch`` with ``ref`` = every member's raw terms at ``params`` (the starting gains).

    Raises ValueError if a member fails there or a reference is not positive (the time saturated
    may be 0: an actuator that never saturates).
    """
    raw, status = _raw_terms(objective, params, batch, phi)
    if not bool(jnp.all(status == OK)):
        raise ValueError(f"the starting gains fail (status != ok) on {int(jnp.sum(status != OK))} calibration scenarios")
    if objective.objective == "peak" and not bool(jnp.all(jnp.isfinite(raw[:, 0]))):
        t_f = np.asarray(batch.t_f)
        raise ValueError(f"objective peak needs every fault inside the horizon T = {objective.opts.t1:g} s; "
                         f"faults are drawn up to t = {np.max(t_f[np.isfinite(t_f)], initial=0):g} s "
                         f"(lengthen the training horizon)")
    bad = ~(raw[:, :4] > 0)
    if bool(jnp.any(bad)):
        name = TERMS[int(jnp.argmax(jnp.any(bad, axis=0)))]
        raise ValueError(f"reference {name} must be > 0 at the starting gains on every scenario")
    return batch._replace(ref=raw)
