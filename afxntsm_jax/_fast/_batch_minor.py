"""Batch-minor vmap: ``f`` mapped over a batch held on the *last* axis of every array (issue 18).

`jax.vmap` puts the batch on a leading axis, so that the closed loop of an n-joint arm works
on (B, n, 3, 3) arrays whose minor axis is 3: XLA on CPU cannot vectorise those loops. Here
``f`` is traced once to a jaxpr and re-emitted with every batched value of shape S + (B,):
element-wise primitives run unchanged on the broadcast operands, primitives whose parameters
name axes of S (reductions, cumulative reductions, concatenation, unstack, …) keep them, shape-
carrying ones (broadcast, reshape, slice, transpose, pad) get the batch axis appended, and
`dot_general` becomes products and sums over its contracting axes, a float cumulative sum a window
sum without in-window padding (`_cumsum`); sin, cos, exp and log become
the vectorisable polynomials of `_elementary` (XLA's are scalar library calls on CPU). Every fused loop then runs
over the batch, contiguous, in SIMD; the program has the size of ``f``'s jaxpr whatever n is.
Loops (`scan`, `while` with an unbatched predicate), checkpoints and custom JVP rules are kept
as such, with interpreted bodies (a loop's differentiated unbatched constants, the gains of a
gradient, broadcast to the batch before it); any other primitive runs under `jax.vmap` with the batch
axis moved to the front and back (correct, only not batch-minor).

The same operations in the same order as ``f`` (a `dot_general` sums left to right), so the
results agree with ``jax.vmap(f)`` to rounding.
"""

import collections
import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax._src.interpreters.ad import JVPTracer, LinearizeTracer  # (private: tests/test_fast.py names them)
from jax.custom_derivatives import SymbolicZero
from jax.extend import core

from . import _primitives as P
from ._elementary import SUBSTITUTE, materialise


#: The tracers of forward- and reverse-mode differentiation (`jax.jvp`; `jax.linearize`, `jax.grad`).
_TANGENT_TRACERS = (JVPTracer, LinearizeTracer)


class _Batched:
    """Marks an array whose last axis is the batch; ``cone``: the element-wise equations it is
    computed by since its last materialised operand (`_materialised`)."""

    __slots__ = ("x", "cone")

    def __init__(self, x, cone=frozenset()):
        self.x = x
        self.cone = cone


def _is_b(v):
    return isinstance(v, _Batched)


def _raw(v):
    return v.x if _is_b(v) else v


def _to_batched(v, shape, B):
    """v (batched or not) as an array of shape ``shape`` + (B,). Its own shape (without the batch)
    is ``shape``, () or of ``shape``'s rank with 1s (the implicit broadcasting of element-wise ops)."""
    shape = tuple(shape)
    x = v.x if _is_b(v) else jnp.asarray(v)
    own = x.shape[:-1] if _is_b(v) else x.shape
    if _is_b(v) and own == shape:
        return x
    dims = tuple(range(len(shape))) if len(own) == len(shape) else ()
    return lax.broadcast_in_dim(x, shape + (B,), dims + ((len(shape),) if _is_b(v) else ()))


def _bind(eqn, args, as_list=False):
    """The equation's primitive applied to ``args`` (as `jax.core.eval_jaxpr` does)."""
    out = eqn.primitive.bind(*args, **eqn.primitive.get_bind_params(eqn.params))
    return (out if eqn.primitive.multiple_results else [out]) if as_list else out


def _elementwise(eqn, ins, B):
    if not any(map(_is_b, ins)):
        return None
    shape = eqn.outvars[0].aval.shape
    sub, index = SUBSTITUTE.get(eqn.primitive, (None, None))
    if sub is not None and not eqn.params.get("accuracy"):
        out = sub(_to_batched(ins[0], shape, B))
        return [_Batched(out[index] if index is not None else out)]
    return [_Batched(o) for o in _bind(eqn, [_to_batched(v, shape, B) for v in ins], True)]


def _same_params(eqn, ins, B):
    if not any(map(_is_b, ins)):
        return None
    xs = [_to_batched(v, var.aval.shape, B) for v, var in zip(ins, eqn.invars)]
    return [_Batched(o) for o in _bind(eqn, xs, True)]


def _broadcast_in_dim(eqn, ins, B):
    (x,), p = ins, eqn.params
    if not _is_b(x):
        return None
    shape = tuple(p["shape"])
    return [_Batched(lax.broadcast_in_dim(x.x, shape + (B,), tuple(p["broadcast_dimensions"]) + (len(shape),)))]


def _reshape(eqn, ins, B):
    if not _is_b(ins[0]):
        return None
    return [_Batched(jnp.reshape(ins[0].x, tuple(eqn.outvars[0].aval.shape) + (B,)))]


def _transpose(eqn, ins, B):
    (x,) = ins
    if not _is_b(x):
        return None
    perm = tuple(eqn.params["permutation"])
    return [_Batched(lax.transpose(x.x, perm + (len(perm),)))]


def _slice(eqn, ins, B):
    (x,), p = ins, eqn.params
    if not _is_b(x):
        return None
    strides = p["strides"] or (1,) * len(p["start_indices"])
    return [_Batched(lax.slice(x.x, tuple(p["start_indices"]) + (0,), tuple(p["limit_indices"]) + (B,),
                               tuple(strides) + (1,)))]


def _pad(eqn, ins, B):
    x, value = ins
    if _is_b(value):
        return None  # (a batched padding value: fallback)
    if not _is_b(x):
        return None
    return [_Batched(lax.pad(x.x, value, tuple(eqn.params["padding_config"]) + ((0, 0, 0),)))]


def _dot_general(eqn, ins, B):
    """Σ over the contracting axes of broadcast products (the small contractions of a step)."""
    lhs, rhs = ins
    if not (_is_b(lhs) or _is_b(rhs)):
        return None
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    la, ra = eqn.invars[0].aval, eqn.invars[1].aval
    L, R = _to_batched(lhs, la.shape, B), _to_batched(rhs, ra.shape, B)
    lf = [d for d in range(la.ndim) if d not in (*lc, *lb)]
    rf = [d for d in range(ra.ndim) if d not in (*rc, *rb)]
    nb, nl, nr, nc = len(lb), len(lf), len(rf), len(lc)
    L = lax.transpose(L, (*lb, *lf, *lc, la.ndim))  # (b, lf, c, B)
    R = lax.transpose(R, (*rb, *rf, *rc, ra.ndim))  # (b, rf, c, B)
    L = lax.expand_dims(L, tuple(range(nb + nl, nb + nl + nr)))  # (b, lf, 1…, c, B)
    R = lax.expand_dims(R, tuple(range(nb, nb + nl)))  # (b, 1…, rf, c, B)
    dtype = eqn.outvars[0].aval.dtype
    prod = L * R
    if nc:
        prod = jnp.sum(prod, axis=tuple(range(nb + nl + nr, nb + nl + nr + nc)))
    return [_Batched(prod.astype(dtype))]


def _dynamic_slice(eqn, ins, B):
    x, *idx = ins
    if any(map(_is_b, idx)) or not _is_b(x):
        return None
    sizes = tuple(eqn.params["slice_sizes"]) + (B,)
    return [_Batched(lax.dynamic_slice(x.x, [*idx, 0], sizes))]


def _dynamic_update_slice(eqn, ins, B):
    x, upd, *idx = ins
    if any(map(_is_b, idx)) or not (_is_b(x) or _is_b(upd)):
        return None
    X = _to_batched(x, eqn.invars[0].aval.shape, B)
    U = _to_batched(upd, eqn.invars[1].aval.shape, B)
    return [_Batched(lax.dynamic_update_slice(X, U, [*idx, 0]))]


def _cumsum(eqn, ins, B):
    """A cumulative sum over an axis of S as a window sum over the operand padded with −0.0
    (``VALID`` windows; x + (−0.0) = x, so the sums are bitwise those of `lax.cumsum`). XLA's
    own reduce-window pads inside its windows, an in-bounds test per window element that LLVM
    turns into masked loads: 834 in the UR5 loop, 10 % of its time on an AVX2 machine (`perf`),
    274 after (benchmarks/PERFORMANCE.md)."""
    (x,) = ins
    if not (_is_b(x) and jnp.issubdtype(x.x.dtype, jnp.floating)):
        return _same_params(eqn, ins, B)
    X, axis = x.x, eqn.params["axis"]
    n = X.shape[axis]
    padding, window = [(0, 0, 0)] * X.ndim, [1] * X.ndim
    padding[axis], window[axis] = ((0, n - 1, 0) if eqn.params["reverse"] else (n - 1, 0, 0)), n
    padded = lax.pad(X, np.array(-0.0, X.dtype), padding)
    return [_Batched(lax.reduce_window(padded, np.array(0, X.dtype), lax.add, window, (1,) * X.ndim, "VALID"))]


_RULES = {
    P.CUMSUM: _cumsum,
    P.BROADCAST_IN_DIM: _broadcast_in_dim, P.RESHAPE: _reshape, P.TRANSPOSE: _transpose, P.SLICE: _slice,
    P.PAD: _pad, P.DOT_GENERAL: _dot_general, P.DYNAMIC_SLICE: _dynamic_slice,
    P.DYNAMIC_UPDATE_SLICE: _dynamic_update_slice,
}


def _vmapped(eqn, ins, B):
    """Any primitive: `jax.vmap` of it, batch axis moved to the front and back."""
    flags = [_is_b(v) for v in ins]
    if not any(flags):
        return None
    args = [jnp.moveaxis(v.x, -1, 0) if f else v for v, f in zip(ins, flags)]

    def one(*a):
        return _bind(eqn, a, True)

    outs = jax.vmap(one, in_axes=[0 if f else None for f in flags], out_axes=-1, axis_size=B)(*args)
    return [_Batched(o) for o in outs]


def _mark(xs, flags):
    """``xs`` with the flagged ones marked batched."""
    return [_Batched(x) if f else x for x, f in zip(xs, flags)]


def _lift(values, shapes, flags, B):
    """``values`` with the flagged ones broadcast to batched arrays of ``shapes`` + (B,)."""
    return [_to_batched(v, s, B) if f else v for v, s, f in zip(values, shapes, flags)]


def _closed(j):
    if isinstance(j, core.ClosedJaxpr):
        return j.jaxpr, j.consts
    return j, ()


def _loop_flags(body_jaxpr, consts, n_const, n_carry, in_flags, B):
    """Batched flags of a loop carry: the least fixed point containing ``in_flags`` (as vmap)."""
    carry = list(in_flags[n_const:n_const + n_carry])
    avals = [v.aval for v in body_jaxpr.invars]
    while not all(carry):
        flags = []

        def probe():
            ins = [_Batched(jnp.zeros(tuple(a.shape) + (B,), a.dtype)) if f else jnp.zeros(a.shape, a.dtype)
                   for a, f in zip(avals, in_flags[:n_const] + carry + in_flags[n_const + n_carry:])]
            flags[:] = [_is_b(o) for o in _eval(body_jaxpr, consts, ins, B)]
            return 0

        jax.eval_shape(probe)
        new = [a or b for a, b in zip(carry, flags[:n_carry])]
        if new == carry:
            break
        carry = new
    return carry


def _differentiated(v, max_size):
    """An unbatched float array of at most ``max_size`` entries under differentiation (a gain)."""
    return isinstance(v, _TANGENT_TRACERS) and np.size(v) <= max_size and jnp.issubdtype(v.dtype, jnp.inexact)


#: A loop of at most this many iterations inside a loop under differentiation is unrolled: the array
#: program's RK stages (`explicit_rk_step(loop=True)`, 3 iterations). Measured, UR5, B = 64, T = 1 s,
#: 11 gains, one process: gradient 7.40 → 5.61 s (forward 1.10 s), first call 42 → 48 s, gradients
#: equal to 1e-15. A forward pass keeps them looped (a third of its compile time).
UNROLL_DIFFERENTIATED = 4
_IN_DIFFERENTIATED_LOOP = False  # (while tracing the body of a loop whose inputs are under differentiation)


def _scan(eqn, ins, B):
    p = eqn.params
    if not any(map(_is_b, ins)):
        return None
    jaxpr, jconsts = _closed(p["jaxpr"])
    nc, nk = p["num_consts"], p["num_carry"]
    # The loop's differentiated unbatched constants (gains, and what the loop precomputes from them)
    # broadcast to the batch before it: in reverse mode their cotangents then add up per member in
    # the loop and are summed over the batch once, after it, not at every use in every step (2-DOF
    # gradient, 11 gains: 92 reductions per step; compile 16 s against 25–33 s). Those no larger than
    # the loop's carry only (the reverse loop's carry at most doubles), and not in a forward pass,
    # which is faster with them shared (2-DOF loop, one shared system: 15 %).
    carry_size = sum(v.aval.size for v in eqn.invars[nc:nc + nk])
    ins = [_Batched(_to_batched(v, np.shape(v), B)) if i < nc and _differentiated(v, carry_size) else v
           for i, v in enumerate(ins)]
    flags = [_is_b(v) for v in ins]
    carry_flags = _loop_flags(jaxpr, jconsts, nc, nk, flags, B)
    consts, init, xs = ins[:nc], ins[nc:nc + nk], ins[nc + nk:]
    init = _lift(init, [v.aval.shape for v in eqn.invars[nc:nc + nk]], carry_flags, B)
    xs_flags = flags[nc + nk:]
    xs = [_raw(v) for v in xs]
    y_flags = []

    outer = _IN_DIFFERENTIATED_LOOP
    differentiated = outer or any(isinstance(_raw(v), _TANGENT_TRACERS) for v in ins)
    unroll = True if outer and p["length"] <= UNROLL_DIFFERENTIATED else p["unroll"]

    def body(carry, x):
        global _IN_DIFFERENTIATED_LOOP
        _IN_DIFFERENTIATED_LOOP = differentiated
        try:
            outs = _eval(jaxpr, jconsts, list(consts) + _mark(carry, carry_flags) + _mark(x, xs_flags), B)
        finally:
            _IN_DIFFERENTIATED_LOOP = outer
        c_out = _lift(outs[:nk], [v.aval.shape for v in jaxpr.outvars[:nk]], carry_flags, B)
        y_flags[:] = [_is_b(o) for o in outs[nk:]]
        return c_out, [_raw(o) for o in outs[nk:]]

    carry, ys = lax.scan(body, [_raw(v) for v in init], xs, length=p["length"], reverse=p["reverse"],
                         unroll=unroll)
    return _mark(carry, carry_flags) + _mark(ys, y_flags)


def _while(eqn, ins, B):
    p = eqn.params
    flags = [_is_b(v) for v in ins]
    if not any(flags):
        return None
    cj, cconsts = _closed(p["cond_jaxpr"])
    bj, bconsts = _closed(p["body_jaxpr"])
    nc, nb = p["cond_nconsts"], p["body_nconsts"]
    c_consts, b_consts, init = ins[:nc], ins[nc:nc + nb], ins[nc + nb:]
    nk = len(init)
    carry_flags = _loop_flags(bj, bconsts, nb, nk, flags[nc:], B)
    avals = [v.aval for v in eqn.invars[nc + nb:]]
    shapes = [a.shape for a in avals]
    wrap = lambda cs: _mark(cs, carry_flags)  # noqa: E731
    pred_batched = []

    def cond(carry):
        (pred,) = _eval(cj, cconsts, list(c_consts) + wrap(carry), B)
        pred_batched.append(_is_b(pred))
        return _raw(pred) if not _is_b(pred) else jnp.any(pred.x)

    def body(carry):
        return _lift(_eval(bj, bconsts, list(b_consts) + wrap(carry), B), shapes, carry_flags, B)

    jax.eval_shape(lambda: cond([jnp.zeros(tuple(a.shape) + ((B,) if f else ()), a.dtype)
                                 for a, f in zip(avals, carry_flags)]))
    if pred_batched[-1]:  # a per-member trip count: vmap's semantics
        return _vmapped(eqn, ins, B)
    init = _lift(init, shapes, carry_flags, B)
    return wrap(lax.while_loop(cond, body, [_raw(v) for v in init]))


def _checkpoint(eqn, ins, B):
    """`jax.checkpoint` kept, around the interpreted body (so reverse mode still recomputes)."""
    p = eqn.params
    flags = [_is_b(v) for v in ins]
    if not any(flags):
        return None
    jaxpr, consts = _closed(p["jaxpr"])
    out_flags = []

    def fn(*xs):
        outs = _eval(jaxpr, consts, _mark(xs, flags), B)
        out_flags[:] = [_is_b(o) for o in outs]
        return [_raw(o) for o in outs]

    outs = jax.checkpoint(fn, prevent_cse=p["prevent_cse"], policy=p["policy"])(*map(_raw, ins))
    return _mark(outs, out_flags)


def _custom_jvp_call(eqn, ins, B):
    """A `jax.custom_jvp` function kept as one, its rule interpreted too; the unbatched operands
    (an arm's parameters) stay unbatched, and so do their tangents (of the same shapes)."""
    if not any(map(_is_b, ins)):
        return None
    p = eqn.params
    call, nc, jvp_fun = p["call_jaxpr"], p["num_consts"], p["jvp_jaxpr_fun"]
    flags = [_is_b(v) for v in ins]
    xs = [_raw(v) for v in ins]
    out_shapes = [v.aval.shape for v in eqn.outvars]
    batched = lambda vals, shapes: [_to_batched(v, s, B) for v, s in zip(vals, shapes)]  # noqa: E731

    @jax.custom_jvp
    def f(*xs):
        return batched(_eval(call.jaxpr, call.consts, _mark(xs, flags), B), out_shapes)

    def f_jvp(primals, tangents):  # the rule's program for the nonzero tangents only (symbolic zeros)
        zeros = [isinstance(t, SymbolicZero) for t in tangents[nc:]]
        jvp_jaxpr, consts, out_zeros = jvp_fun.call_wrapped(*zeros)
        moving = [i for i, z in enumerate(zeros, nc) if not z]
        args = _mark(primals[nc:], flags[nc:]) + _mark([tangents[i] for i in moving], [flags[i] for i in moving])
        outs = _eval(jvp_jaxpr, consts, args, B)
        primal, nonzero = batched(outs[:len(out_zeros)], out_shapes), iter(outs[len(out_zeros):])
        tangent = [jnp.zeros_like(o) if z else _to_batched(next(nonzero), s, B)
                   for o, z, s in zip(primal, out_zeros, out_shapes)]
        return primal, tangent

    f.defjvp(f_jvp, symbolic_zeros=True)
    return [_Batched(o) for o in f(*xs)]


def _custom_vjp_call(eqn, ins, B):
    """A custom VJP's primal, interpreted (its rule is for unbatched operands)."""
    jaxpr, consts = _closed(eqn.params.get("call_jaxpr") or eqn.params["fun_jaxpr"])
    return _eval(jaxpr, consts, ins[len(ins) - len(jaxpr.invars):], B)


#: Least |cone| × (uses − 1) of a batched array (not a single entry) that `_materialised` computes
#: once. Measured (B = 4096, T = 1 s, in one process, benchmarks/PERFORMANCE.md, session 27):
#: 8 → 1.07× (6 planar links) and 1.04× (UR5), 14 → 1.11× and 1.13×, 20 → 1.11× and 1.08×,
#: 60 (the sliding variable s alone) → 1.09× and 1.01×; single entries as well (the LDLᵀ's pivots):
#: 6 planar links 0.95–0.99×.
MATERIALISE_MIN_REUSE = 14


def _materialised(eqn, ins, outs, uses):
    """``outs`` with their cones, and computed once (`materialise`) where XLA would recompute them
    in each consumer. XLA's loop fusion copies a cheap producer into every fusion that reads it, so
    a value of cone c (element-wise operations since its materialised operands) read by u
    equations costs up to c·u operations per entry; one read by many (the sliding variable, in
    the law, the adaptation and the metrics; the bodies' poses) is computed once when c·(u − 1)
    reaches `MATERIALISE_MIN_REUSE`. Single entries (scalarised programs, an unstacked matrix)
    are left to XLA."""
    prim = eqn.primitive
    if prim in P.CALLS or prim in P.IDENTITY:
        return outs  # (cones as the inner equations left them)
    cone = frozenset()
    if prim in P.MOVES or (prim in P.ELEMENTWISE and prim not in P.NOT_DUPLICATED):
        cone = cone.union(*(v.cone for v in ins if _is_b(v)))
        if prim in P.ELEMENTWISE:
            cone = cone | {id(eqn)}
        if len(cone) > MATERIALISE_MIN_REUSE:  # (enough to decide: the trace stays linear in the program)
            cone = frozenset(itertools.islice(cone, MATERIALISE_MIN_REUSE))
    new = []
    for var, o in zip(eqn.outvars, outs):
        if _is_b(o):
            if (var.aval.ndim and len(cone) * (uses[var] - 1) >= MATERIALISE_MIN_REUSE
                    and jnp.issubdtype(o.x.dtype, jnp.floating)):
                o = _Batched(materialise(o.x))
            else:
                o = _Batched(o.x, cone)
        new.append(o)
    return new


_CONTROL = {P.SCAN: _scan, P.WHILE: _while, P.CHECKPOINT: _checkpoint, P.CUSTOM_JVP: _custom_jvp_call,
            P.CUSTOM_VJP: _custom_vjp_call}


def _eval(jaxpr, consts, args, B):
    env = {}
    names = lambda vs: {v for v in vs if not isinstance(v, core.Literal)}  # noqa: E731
    uses = collections.Counter(v for e in jaxpr.eqns for v in names(e.invars))  # (readers of each variable)
    uses.update(names(jaxpr.outvars))

    def read(v):
        return v.val if isinstance(v, core.Literal) else env[v]

    for v, x in zip(jaxpr.constvars, consts):
        env[v] = x
    for v, x in zip(jaxpr.invars, args):
        env[v] = x
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        prim = eqn.primitive
        with P.user_context(eqn):
            if prim in P.CALLS:
                inner, inner_consts = _closed(eqn.params.get("jaxpr") or eqn.params["call_jaxpr"])
                outs = _eval(inner, inner_consts, ins, B)
            elif prim in P.IDENTITY:
                outs = ins
            else:
                rule = (_CONTROL.get(prim) or _RULES.get(prim)
                        or (_elementwise if prim in P.ELEMENTWISE else None)
                        or (_same_params if prim in P.AXIS_NAMING else None) or _vmapped)
                outs = rule(eqn, ins, B)
                if outs is None:  # nothing batched: the primitive as it is
                    outs = _bind(eqn, ins, True)
            outs = _materialised(eqn, ins, outs, uses)
        for v, o in zip(eqn.outvars, outs):
            env[v] = o
    return [read(v) for v in jaxpr.outvars]


def batch_minor_vmap(f, in_axes=0, out_axes=0):
    """``jax.vmap(f, in_axes, out_axes)`` computed with the batch on the last axis (module docstring).

    ``in_axes``: a pytree prefix of the arguments with 0 (batched on the leading axis) or None;
    outputs carry the batch on ``out_axes`` = 0. Same values as `jax.vmap`, to rounding.
    """
    if out_axes != 0:
        raise ValueError("batch_minor_vmap supports out_axes=0 only")

    @functools.wraps(f)
    def wrapped(*args):
        axes = in_axes if isinstance(in_axes, (tuple, list)) else (in_axes,) * len(args)
        flat, flags = [], []
        for a, ax in zip(args, axes):
            leaves = jax.tree_util.tree_leaves(a)
            ax_leaves = jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda _: ax, a)) if ax is not None \
                else [None] * len(leaves)
            flat += leaves
            flags += [x is not None for x in ax_leaves]
        sizes = {np.shape(x)[0] for x, fl in zip(flat, flags) if fl}
        if len(sizes) != 1:
            raise ValueError(f"batch_minor_vmap: batched arguments need one leading size, got {sorted(sizes)}")
        (B,) = sizes
        treedef = jax.tree_util.tree_structure(args)
        unb = [jax.ShapeDtypeStruct(np.shape(x)[1:] if fl else np.shape(x), jnp.result_type(x))
               for x, fl in zip(flat, flags)]
        closed, out_shape = jax.make_jaxpr(lambda *xs: f(*treedef.unflatten(xs)), return_shape=True)(*unb)
        ins = [_Batched(jnp.moveaxis(jnp.asarray(x), 0, -1)) if fl else jnp.asarray(x)
               for x, fl in zip(flat, flags)]
        outs = _eval(closed.jaxpr, closed.consts, ins, B)
        outs = [jnp.moveaxis(_to_batched(o, v.aval.shape, B), -1, 0) for o, v in zip(outs, closed.jaxpr.outvars)]
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(out_shape), outs)

    return wrapped
