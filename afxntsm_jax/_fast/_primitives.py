"""The primitives the fast path's program transformations dispatch on, as objects (issue 18).

`scalarize` and `batch_minor_vmap` read a traced jaxpr and re-emit it, choosing a rule by
``eqn.primitive``. They compare primitive *objects*, taken from JAX's public modules
(`jax.extend.core.primitives`, `jax.lax`), not names, which JAX renames between versions
(``pjit`` → ``jit``); a primitive a JAX upgrade removes fails this module's import by its
name, where a name-keyed rule would silently stop matching. Both re-emit each equation under
its own source location (`user_context`).
"""

from jax import lax
from jax.extend import source_info_util
from jax.extend.core import primitives as P

from ._elementary import PRIMITIVES as ELEMENTARY, SUBSTITUTE


#: Element-wise primitives: each output entry from the same entry of each operand (with `_elementary`'s own).
ELEMENTWISE = ELEMENTARY | frozenset({
    P.abs_p, P.add_jaxvals_p, P.acos_p, P.acosh_p, P.add_p, P.and_p, P.asin_p, P.asinh_p, P.atan_p, P.atan2_p,
    P.atanh_p, P.bitcast_convert_type_p, P.cbrt_p, P.ceil_p, P.clamp_p, P.convert_element_type_p, P.copy_p,
    P.cos_p, P.cosh_p, P.div_p, P.eq_p, P.erf_p, P.erf_inv_p, P.erfc_p, P.exp_p, P.exp2_p,
    P.expm1_p, P.floor_p, P.ge_p, P.gt_p, P.imag_p, P.integer_pow_p, P.is_finite_p, P.le_p, P.lgamma_p,
    P.digamma_p, P.log_p, P.log1p_p, P.logistic_p, P.lt_p, P.max_p, P.min_p, P.mul_p, P.name_p, P.ne_p,
    P.neg_p, P.nextafter_p, P.not_p, P.or_p, P.pow_p, P.population_count_p, P.real_p, P.reduce_precision_p,
    P.rem_p, P.round_p, P.rsqrt_p, P.select_n_p, P.shift_left_p, P.shift_right_arithmetic_p,
    P.shift_right_logical_p, P.sign_p, P.sin_p, P.sinh_p, P.sqrt_p, P.square_p, P.stop_gradient_p, P.sub_p,
    P.tan_p, P.tanh_p, P.xor_p,
})

#: Element-wise primitives XLA computes once whatever their consumers (expensive to it: not copied
#: into each consumer fusion), `_elementary`'s and those it substitutes included.
NOT_DUPLICATED = ELEMENTARY | frozenset(SUBSTITUTE) | frozenset({
    P.div_p, P.sqrt_p, P.rsqrt_p, P.rem_p, P.pow_p, P.cbrt_p, P.tanh_p, P.atan2_p})

#: Reductions, with the binary operation they fold.
REDUCERS = {
    P.reduce_sum_p: lax.add, P.reduce_max_p: lax.max, P.reduce_min_p: lax.min, P.reduce_prod_p: lax.mul,
    P.reduce_and_p: lax.bitwise_and, P.reduce_or_p: lax.bitwise_or,
}

#: Primitives whose parameters name axes of their (unbatched) operands.
AXIS_NAMING = frozenset({
    *REDUCERS, P.reduce_xor_p, P.argmax_p, P.argmin_p, P.cumsum_p, P.cumprod_p, P.cummax_p, P.cummin_p,
    P.cumlogsumexp_p, P.rev_p, P.concatenate_p, lax.unstack_p, lax.stack_p, P.squeeze_p, lax.split_p, P.sort_p,
})

#: Primitives that return their operands.
IDENTITY = frozenset({P.device_put_p, lax.optimization_barrier_p, P.sharding_constraint_p})

#: Calls whose inner jaxpr is evaluated inline.
CALLS = frozenset({P.jit_p, P.closed_call_p})

#: `jax.checkpoint` (``remat``) and the custom-derivative calls.
CHECKPOINT, CUSTOM_JVP, CUSTOM_VJP = P.remat_p, P.custom_jvp_call_p, P.custom_vjp_call_p

#: Loops and the structural primitives with rules of their own.
SCAN, WHILE, CUMSUM = P.scan_p, P.while_p, P.cumsum_p
(SLICE, SQUEEZE, RESHAPE, BROADCAST_IN_DIM, CONCATENATE, STACK, TRANSPOSE, REV, IOTA, SPLIT, UNSTACK, DOT_GENERAL,
 PAD, DYNAMIC_SLICE, DYNAMIC_UPDATE_SLICE) = (
    P.slice_p, P.squeeze_p, P.reshape_p, P.broadcast_in_dim_p, P.concatenate_p, lax.stack_p, P.transpose_p,
    P.rev_p, P.iota_p, lax.split_p, lax.unstack_p, P.dot_general_p, P.pad_p, P.dynamic_slice_p,
    P.dynamic_update_slice_p)


#: Primitives that only move entries (a value's element-wise cone passes through them).
MOVES = frozenset({SLICE, SQUEEZE, RESHAPE, BROADCAST_IN_DIM, CONCATENATE, STACK, TRANSPOSE, REV, UNSTACK, PAD})


def user_context(eqn):
    """The context to re-emit ``eqn`` in: its own source location and name stack under the
    current one (as `jax.core.eval_jaxpr`), so that compiled programs, profiles and errors name
    the physics code that wrote the equation rather than the transformation re-emitting it."""
    return source_info_util.user_context(
        eqn.source_info.traceback, name_stack=source_info_util.current_name_stack() + eqn.source_info.name_stack)
