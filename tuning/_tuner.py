"""The gradient tuner, optax style: an explicit `TunerState` and a pure jitted `step` (SPEC §8).

    params, state, metrics = tuner.step(params, state, batch)

``params`` are the unconstrained parameters x (a dict of scalars, see
`GainSpace`), so every iterate maps onto admissible gains. The boundary layer
φ of the smoothed sign is annealed geometrically from φ0 (step 0) to φ1 (last
step): φ_k = φ0 (φ1/φ0)^{k/(K−1)}; φ0 = φ1 = 0 trains on the exact law.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import optax

from ._objective import Objective, Scenarios


class TunerState(NamedTuple):
    """Everything that changes between steps: the step count k and the optax state."""

    step: jnp.ndarray  # () int
    opt_state: optax.OptState


def default_optimizer(learning_rate: float = 0.2, max_norm: float = 1.0, decay_steps: int | None = None,
                      final_fraction: float = 0.01) -> optax.GradientTransformation:
    """clip_by_global_norm(max_norm) followed by adam, at ``learning_rate`` or, given ``decay_steps``,
    on a cosine decay from it to ``final_fraction`` of it over that many steps."""
    if decay_steps is not None:
        learning_rate = optax.cosine_decay_schedule(learning_rate, decay_steps, alpha=final_fraction)
    return optax.chain(optax.clip_by_global_norm(max_norm), optax.adam(learning_rate))


class Tuner(eqx.Module):
    """Objective + optimiser + φ schedule over ``n_steps`` steps."""

    objective: Objective
    optimizer: optax.GradientTransformation = eqx.field(static=True)
    n_steps: int = eqx.field(static=True)
    phi0: float = eqx.field(static=True, default=0.0)
    phi1: float = eqx.field(static=True, default=0.0)

    def __check_init__(self):
        if self.n_steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.n_steps}")
        if not (self.phi0 >= 0 and self.phi1 >= 0):
            raise ValueError(f"phi0 and phi1 must be >= 0, got {self.phi0} and {self.phi1}")
        if (self.phi0 == 0) != (self.phi1 == 0):
            raise ValueError(f"phi0 and phi1 must both be 0 or both > 0, got {self.phi0} and {self.phi1}")

    def phi(self, k):
        """φ_k, the boundary-layer width at step k (geometric from φ0 to φ1)."""
        if self.phi0 == 0:
            return jnp.zeros(())
        frac = jnp.asarray(k, float) / max(self.n_steps - 1, 1)
        return self.phi0 * (self.phi1 / self.phi0) ** jnp.clip(frac, 0, 1)

    def init(self, params) -> TunerState:
        return TunerState(jnp.zeros((), jnp.int32), self.optimizer.init(params))

    @eqx.filter_jit
    def step(self, params, state: TunerState, batch: Scenarios):
        """One optimiser step on J (with φ_k): returns (params, state, metrics).

        ``metrics``: loss J(x_k) before the step, the normalised terms, the fractions
        of failed members and of kept member gradients, whether the step was
        skipped, φ_k and the global gradient norm (before clipping).

        A step is skipped (x and the optimiser state kept) only when it carries no
        information: no member gradient kept, or a non-finite norm. A large gradient
        is clipped, never skipped: where a penalty is steep its gradient is what
        leads the iterate back (skipping every step with ‖∇J‖ > 10³ once left the
        tuner stuck where the chattering penalty had risen 2000-fold).
        """
        phi = self.phi(state.step)
        (loss, aux), grads = self.objective.value_and_grad(params, batch, phi)
        grad_norm = optax.global_norm(grads)
        skip = (aux["grad_kept"] == 0) | ~jnp.isfinite(grad_norm)
        safe_grads = jax.tree_util.tree_map(lambda g: jnp.where(skip, jnp.zeros_like(g), g), grads)
        updates, opt_state = self.optimizer.update(safe_grads, state.opt_state, params)
        new_params = optax.apply_updates(params, updates)
        keep_old = lambda new, old: jnp.where(skip, old, new)  # noqa: E731
        params = jax.tree_util.tree_map(keep_old, new_params, params)
        opt_state = jax.tree_util.tree_map(keep_old, opt_state, state.opt_state)
        metrics = dict(loss=loss, phi=phi, grad_norm=grad_norm, skipped=skip, **aux)
        return params, TunerState(state.step + 1, opt_state), metrics
