"""The gradient tuner, optax style: an explicit `TunerState` and a pure jitted `step` (SPEC §8).

    params, state, metrics = tuner.step(params, state, batch)

``params`` are the unconstrained parameters x (a dict of scalars, see
`GainSpace`), so every iterate maps onto admissible gains. The boundary layer
φ of the smoothed sign is annealed geometrically from φ0 (step 0) to φ1 (last
step): φ_k = φ0 (φ1/φ0)^{k/(K−1)}; φ0 = φ1 = 0 trains on the exact law.

Step rejection (backtracking, ``rejection`` = ρ < ∞): an iterate whose J exceeds (1 + ρ) J of
the anchor, the last accepted iterate, is rejected, and the next update starts again from the
anchor (its gradient and optax state) with the step size halved; each accepted iterate doubles
it, up to the optimiser's own (a trust region's radius rule; the optax state, and so its
learning-rate schedule, advances with the accepted iterates only). It keeps the tuner off the
cliffs of the sampled law, where one step of every gain at once makes the loop chatter and J jump
2–20-fold (the chattering penalty's cliffs: the tracking term still falls at a rejected iterate):
adam, which scales its steps by the root mean square of the past gradients, otherwise carries
such a gradient for the rest of the run (the UR5 problem, seed 1, 60 steps: J 0.74 without at
learning rate 0.1, 0.57 with at 0.15; at 0.1, the best J of 20 steps 0.88 without, of 30 steps
0.67 with). J must be comparable between steps: the same batch every step and a fixed φ.
Doubling rather than ×1.25, with the learning rate warmed up over 5 steps
(`TuneConfig.warmup_steps`), reached a lower J after 10 and 60 steps on the UR5 problem (B = 32,
β_S = 1, seeds 1 and 2, best J after 10 / 20 / 60 steps: 0.698 / 0.630 / 0.573 and
0.785 / 0.700 / 0.596, against 0.791 / 0.624 / 0.592 and 0.833 / 0.718 / 0.618).
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import optax

from ._objective import Objective, Scenarios


class TunerState(NamedTuple):
    """Everything that changes between steps: the step count k, the optax state, the anchor
    (the last accepted iterate) and the step-size factor of the next update."""

    step: jnp.ndarray  # () int
    opt_state: optax.OptState
    anchor: "Anchor"
    scale: jnp.ndarray  # () float, in (0, 1]


class Anchor(NamedTuple):
    """The last accepted iterate: x, J(x), ∇J(x) and the optax state its update started from."""

    params: dict
    loss: jnp.ndarray
    grads: dict
    opt_state: optax.OptState


#: Step-size factors after a rejected step (×) and after an accepted one (×, up to 1).
SHRINK, GROW = 0.5, 2.0


def default_optimizer(learning_rate: float = 0.2, max_norm: float = 1.0, decay_steps: int | None = None,
                      final_fraction: float = 0.01, warmup_steps: int = 0) -> optax.GradientTransformation:
    """clip_by_global_norm(max_norm) followed by adam, at ``learning_rate`` or, given ``decay_steps``,
    on a cosine decay from it to ``final_fraction`` of it over that many steps, after a linear
    warm-up from ``learning_rate / (warmup_steps + 1)`` over the first ``warmup_steps`` (at most
    ``decay_steps`` − 1: a short run warms up for all but its last step)."""
    if decay_steps is not None:
        warmup_steps = min(warmup_steps, decay_steps - 1)
        learning_rate = optax.warmup_cosine_decay_schedule(
            learning_rate / (warmup_steps + 1), learning_rate, warmup_steps, decay_steps, learning_rate * final_fraction)
    elif warmup_steps:
        learning_rate = optax.linear_schedule(learning_rate / (warmup_steps + 1), learning_rate, warmup_steps)
    return optax.chain(optax.clip_by_global_norm(max_norm), optax.adam(learning_rate))


def init_state(optimizer: optax.GradientTransformation, params) -> TunerState:
    """The state at step 0 (no anchor yet: J = ∞)."""
    opt_state = optimizer.init(params)
    zeros = jax.tree_util.tree_map(jnp.zeros_like, params)
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(params))  # strong types, as the step returns them
    return TunerState(jnp.zeros((), jnp.int32), opt_state, Anchor(params, jnp.full((), jnp.inf, dtype), zeros, opt_state),
                      jnp.ones((), dtype))


class Tuner(eqx.Module):
    """Objective + optimiser + φ schedule over ``n_steps`` steps."""

    objective: Objective
    optimizer: optax.GradientTransformation = eqx.field(static=True)
    n_steps: int = eqx.field(static=True)
    phi0: float = eqx.field(static=True, default=0.0)
    phi1: float = eqx.field(static=True, default=0.0)
    rejection: float = eqx.field(static=True, default=float("inf"))

    def __check_init__(self):
        if self.n_steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.n_steps}")
        if not (self.phi0 >= 0 and self.phi1 >= 0):
            raise ValueError(f"phi0 and phi1 must be >= 0, got {self.phi0} and {self.phi1}")
        if (self.phi0 == 0) != (self.phi1 == 0):
            raise ValueError(f"phi0 and phi1 must both be 0 or both > 0, got {self.phi0} and {self.phi1}")
        if not self.rejection >= 0:
            raise ValueError(f"step rejection must be >= 0 (inf: off), got {self.rejection}")

    def phi(self, k):
        """φ_k, the boundary-layer width at step k (geometric from φ0 to φ1)."""
        if self.phi0 == 0:
            return jnp.zeros(())
        frac = jnp.asarray(k, float) / max(self.n_steps - 1, 1)
        return self.phi0 * (self.phi1 / self.phi0) ** jnp.clip(frac, 0, 1)

    def init(self, params) -> TunerState:
        return init_state(self.optimizer, params)

    @eqx.filter_jit
    def step(self, params, state: TunerState, batch: Scenarios):
        """One optimiser step on J (with φ_k): returns (params, state, metrics).

        ``metrics``: loss J(x_k) before the step, the normalised terms, the fractions
        of failed members and of kept member gradients, whether the step was
        skipped or x_k rejected, φ_k, the global gradient norm (before clipping)
        and the step-size factor of the update made.

        A step is skipped (x and the optimiser state kept) only when it carries no
        information: no member gradient kept, or a non-finite norm. A large gradient
        is clipped, never skipped: where a penalty is steep its gradient is what
        leads the iterate back (skipping every step with ‖∇J‖ > 10³ once left the
        tuner stuck where the chattering penalty had risen 2000-fold). An x_k rejected
        (module docstring; also when J is not finite) is replaced by the anchor.
        """
        phi = self.phi(state.step)
        (loss, aux), grads = self.objective.value_and_grad(params, batch, phi)
        grad_norm = optax.tree.norm(grads)
        reject = (~(loss <= (1 + self.rejection) * state.anchor.loss) if self.rejection < float("inf")
                  else jnp.zeros((), bool))
        skip = ~reject & ((aux["grad_kept"] == 0) | ~jnp.isfinite(grad_norm))
        where = lambda c, a, b: jax.tree_util.tree_map(lambda u, v: jnp.where(c, u, v), a, b)  # noqa: E731
        anchor = where(reject | skip, state.anchor, Anchor(params, loss, grads, state.opt_state))
        scale = jnp.where(reject, SHRINK * state.scale, jnp.where(skip, state.scale, jnp.minimum(1.0, GROW * state.scale)))
        safe_grads = where(skip, jax.tree_util.tree_map(jnp.zeros_like, grads), anchor.grads)
        updates, opt_state = self.optimizer.update(safe_grads, anchor.opt_state, anchor.params)
        new_params = optax.apply_updates(anchor.params, jax.tree_util.tree_map(lambda u: scale * u, updates))
        params = where(skip, params, new_params)
        opt_state = where(skip, state.opt_state, opt_state)
        metrics = dict(loss=loss, phi=phi, grad_norm=grad_norm, skipped=skip, rejected=reject, step_scale=scale, **aux)
        return params, TunerState(state.step + 1, opt_state, anchor, scale), metrics
