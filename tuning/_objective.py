"""The tuning objective: scenario batches, per-member costs, failed members masked (SPEC §8).

For gains g(x) (`GainSpace`) and a batch of B scenarios (initial states and
fault times),

    J(x) = (1/B) Σ_b j_b,
    j_b  = r̄_b / r_ref + w_E E_b / E_ref + w_U Ū_b / U_ref + w_C C̄_b / C_ref   if member b is ok,
    j_b  = w_fail                                                            otherwise,

with r̄ the per-joint RMS of e averaged over the joints, E = ∫‖u‖² dt, Ū the
peak |u_i| averaged over the joints and C̄ the chattering index (total
variation of u_i per second) averaged over the joints (SPEC §5). The
references (r_ref, E_ref, U_ref, C_ref) are the batch means at the starting
gains (`calibrate`), so J = 1 + w_E + w_U + w_C there and the weights are
dimensionless.

A member whose rollout fails (RK4 unstable at large gains: status ≠ ok) costs
the constant w_fail and contributes *no* gradient: its vector-Jacobian product
is discarded by a select inside a custom VJP, so inf·0 in the failed member's
backward pass can never reach the batch gradient as NaN.

The sign of the reaching law may be smoothed to s/(|s| + φ) through the
controllers' ``phi`` field (SPEC §3); φ is an argument (traced), so it can be
annealed without recompiling. φ = 0 is the exact law.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

import afxntsm_jax as afx
from afxntsm_jax._simulate import OK

from ._bijections import GainSpace

#: Names of the per-member cost terms, in the order of `Objective.terms`.
TERMS = ("rms", "energy", "peak_torque", "chattering")


class Scenarios(NamedTuple):
    """A batch of B scenarios: initial states (B, n), rad and rad/s, and fault times t_f (B,), s."""

    q0: jnp.ndarray
    dq0: jnp.ndarray
    t_f: jnp.ndarray


def make_scenarios(key, batch: int, *, q0=afx.PAPER_Q0, q0_spread: float = 0.25, dq0_spread: float = 0.1,
                   t_f_range=(1.0, 3.0), dtype=None) -> Scenarios:
    """B scenarios drawn uniformly: q(0) ∈ q0 ± q0_spread, q̇(0) ∈ ±dq0_spread, t_f ∈ t_f_range.

    Pure in ``key`` (a `jax.random` key), so a seed reproduces the batch exactly.
    """
    dtype = jnp.asarray(0.0).dtype if dtype is None else dtype
    k1, k2, k3 = jax.random.split(key, 3)
    n = len(q0)
    q = jnp.asarray(q0, dtype) + q0_spread * jax.random.uniform(k1, (batch, n), dtype, -1, 1)
    dq = dq0_spread * jax.random.uniform(k2, (batch, n), dtype, -1, 1)
    t_f = jax.random.uniform(k3, (batch,), dtype, t_f_range[0], t_f_range[1])
    return Scenarios(q, dq, t_f)


class Weights(NamedTuple):
    """Dimensionless penalty weights w_E, w_U, w_C and the cost w_fail of a failed member."""

    energy: float = 1.0
    peak_torque: float = 0.0
    chattering: float = 0.0
    failure: float = 10.0

    def vector(self):
        return jnp.asarray([1.0, self.energy, self.peak_torque, self.chattering])


def with_gains(system: afx.ClosedLoop, gains: dict, phi=None) -> afx.ClosedLoop:
    """``system`` with controller gains (and, if given, the boundary layer φ) replaced; traceable."""
    names = tuple(gains)
    ctrl = eqx.tree_at(lambda c: tuple(getattr(c, k) for k in names), system.controller,
                       tuple(jnp.asarray(gains[k]) for k in names))
    if phi is not None:
        ctrl = eqx.tree_at(lambda c: c.phi, ctrl, jnp.asarray(phi))
    return eqx.tree_at(lambda s: s.controller, system, ctrl)


def member_metrics(gains, system, q0, dq0, t_f, phi, opts):
    """Metrics and status of one scenario (eq. 1 closed by the law with ``gains``)."""
    s = with_gains(system, gains, phi)
    s = eqx.tree_at(lambda s: s.fault.t_f, s, jnp.asarray(t_f, jnp.result_type(s.fault.t_f, float)))
    metrics, status, _ = afx.rollout(s, q0, dq0, opts)
    return metrics, status


def member_terms(metrics):
    """(r̄, E, Ū, C̄) of one member: the raw cost terms, in the order of `TERMS`."""
    return jnp.stack([jnp.mean(metrics.rms), metrics.energy, jnp.mean(metrics.max_abs_u),
                      jnp.mean(metrics.chattering)])


def _terms_and_status(gains, system, q0, dq0, t_f, phi, opts):
    metrics, status = member_metrics(gains, system, q0, dq0, t_f, phi, opts)
    return member_terms(metrics), status


@eqx.filter_custom_vjp
def _masked_terms(gains, system, q0, dq0, t_f, phi, opts):
    """Terms and status of one member; the gradient w.r.t. ``gains`` is 0 when status ≠ ok."""
    return _terms_and_status(gains, system, q0, dq0, t_f, phi, opts)


@_masked_terms.def_fwd
def _masked_terms_fwd(perturbed, gains, system, q0, dq0, t_f, phi, opts):
    f = lambda g: _terms_and_status(g, system, q0, dq0, t_f, phi, opts)  # noqa: E731
    terms, vjp_fn, status = jax.vjp(f, gains, has_aux=True)
    return (terms, status), (vjp_fn, status)


@_masked_terms.def_bwd
def _masked_terms_bwd(residuals, grad_obj, perturbed, gains, system, q0, dq0, t_f, phi, opts):
    vjp_fn, status = residuals
    ct_terms = grad_obj[0]
    if ct_terms is None:
        return jax.tree_util.tree_map(jnp.zeros_like, gains)
    (g,) = vjp_fn(ct_terms)
    ok = status == OK
    return jax.tree_util.tree_map(lambda x: jnp.where(ok, x, jnp.zeros_like(x)), g)


class Objective(eqx.Module):
    """J(x) over a scenario batch (module docstring); `__call__` returns (J, aux).

    ``system`` is the base closed loop (plant, fault profile and gain, disturbance;
    its controller supplies every gain that is not tuned); ``opts`` the
    simulation setting; ``scales`` the references (r_ref, E_ref, U_ref, C_ref).
    """

    system: afx.ClosedLoop
    space: GainSpace = eqx.field(static=True)
    opts: afx.SimOptions = eqx.field(static=True)
    weights: Weights = eqx.field(static=True)
    scales: jnp.ndarray

    def terms(self, params, batch: Scenarios, phi=0.0):
        """Raw terms (B, 4) (order `TERMS`) and status (B,) of every member, failed members masked for grad."""
        gains = self.space.to_gains(params)
        one = lambda q0, dq0, t_f: _masked_terms(gains, self.system, q0, dq0, t_f, phi, self.opts)  # noqa: E731
        return jax.vmap(one)(batch.q0, batch.dq0, batch.t_f)

    def __call__(self, params, batch: Scenarios, phi=0.0):
        """J and aux = {terms: batch means of the normalised terms over ok members, fail_fraction}."""
        raw, status = self.terms(params, batch, phi)
        ok = status == OK
        normalised = jnp.where(ok[:, None], raw / self.scales, 0.0)
        cost = jnp.where(ok, normalised @ self.weights.vector(), self.weights.failure)
        n_ok = jnp.maximum(jnp.sum(ok), 1)
        aux = dict(
            terms=jnp.sum(normalised, axis=0) / n_ok,
            fail_fraction=1 - jnp.mean(ok.astype(raw.dtype)),
        )
        return jnp.mean(cost), aux

    def metrics(self, params, batch: Scenarios, phi=0.0):
        """Full `afx.Metrics` (leading axis B) and status of every member (no gradient masking)."""
        gains = self.space.to_gains(params)
        one = lambda q0, dq0, t_f: member_metrics(gains, self.system, q0, dq0, t_f, phi, self.opts)  # noqa: E731
        return jax.vmap(one)(batch.q0, batch.dq0, batch.t_f)


def make_objective(system, space: GainSpace, opts: afx.SimOptions, weights: Weights = Weights()) -> Objective:
    """An uncalibrated objective (unit scales); see `calibrate`."""
    return Objective(system, space, opts, weights, jnp.ones(len(TERMS)))


@eqx.filter_jit
def _mean_terms(objective, params, batch, phi):
    raw, status = objective.terms(params, batch, phi)
    ok = status == OK
    return jnp.sum(jnp.where(ok[:, None], raw, 0.0), 0) / jnp.maximum(jnp.sum(ok), 1), jnp.all(ok)


def calibrate(objective: Objective, params, batch: Scenarios, phi=0.0) -> Objective:
    """Sets the references to the batch means of the raw terms at ``params`` (the starting gains).

    Raises ValueError if a member fails there or a reference is not positive.
    """
    mean, all_ok = _mean_terms(objective, params, batch, phi)
    if not bool(all_ok):
        raise ValueError("the starting gains fail (status != ok) on the calibration batch")
    for name, v in zip(TERMS, mean.tolist()):
        if not v > 0:
            raise ValueError(f"reference {name} must be > 0 at the starting gains, got {v}")
    return eqx.tree_at(lambda o: o.scales, objective, mean)
