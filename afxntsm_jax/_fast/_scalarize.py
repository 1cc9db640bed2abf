"""Scalarisation: a function of small arrays re-emitted as scalar operations (issue 7).

Vmapped over a batch, the closed loop's joint-space arrays (q ∈ R², M ∈ R^{2×2},
Ξ̂ ∈ R³) put a tiny minor axis on every value: XLA on CPU then builds them with
concatenates and reduces over that axis, and those loops do not vectorise.
`scalarize(f)` traces ``f`` to a jaxpr and evaluates it entry by entry: an array
of shape S becomes a NumPy object array of shape S holding 0-d JAX values;
element-wise primitives apply per entry, structural ones (slice, reshape,
broadcast, concatenate, transpose, …) only move entries, and reductions and
`dot_general` become explicit sums. Under `jax.vmap` each entry is one (B,)
vector and each fusion a plain SIMD loop over the batch; sin, cos, exp and log
are emitted as the vectorisable polynomials of `_elementary` (XLA's own are
scalar library calls on CPU).

The result computes the same operations in the same order as ``f`` (sums
left to right; sin, cos, exp, log within 1 ulp of libm), so it agrees with ``f``
to rounding. A primitive without a rule
runs on re-assembled arrays: correct, only not scalarised. Costs trace and
compile time proportional to the number of entries, so it is meant for the
per-step function of small systems.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core

from . import _primitives as P
from ._elementary import SUBSTITUTE


def _entries(x):
    """An array as an object array of its 0-d entries."""
    shape = np.shape(x)
    out = np.empty(shape, dtype=object)
    for idx in np.ndindex(shape):
        out[idx] = x[idx] if shape else x
    return out


def _assemble(obj, aval):
    """The inverse of `_entries`: one JAX array of ``aval``'s shape and dtype."""
    if obj.shape == ():
        return jnp.asarray(obj[()], aval.dtype)
    if obj.size == 0:
        return jnp.zeros(obj.shape, aval.dtype)
    return jnp.stack([jnp.asarray(v, aval.dtype) for v in obj.ravel()]).reshape(obj.shape)


def _elementwise(eqn, ins, memo):
    """Per entry; an operation already applied to the same entries (the same objects) is taken
    from ``memo`` (common subexpressions: the trigonometry of M, C and G, or sin and cos of one q,
    computed once)."""
    shape = eqn.outvars[0].aval.shape
    ins = [np.broadcast_to(a, shape) for a in ins]
    outs = [np.empty(shape, dtype=object) for _ in eqn.outvars]
    sub, index = SUBSTITUTE.get(eqn.primitive, (None, None)) if not eqn.params.get("accuracy") else (None, None)
    fn = (lambda x: sub(jnp.asarray(x))) if sub else functools.partial(eqn.primitive.bind, **eqn.params)
    try:
        op = (sub,) if sub else (eqn.primitive, *sorted(eqn.params.items()))
        hash(op)
    except TypeError:
        op = None
    for idx in np.ndindex(shape):
        args = [a[idx] for a in ins]
        key = op and (op, *map(id, args))
        if key in memo:
            values = memo[key][1]
        else:
            values = fn(*args)
            if key:
                memo[key] = (args, values)  # (the operands kept alive: their ids stay theirs)
        values = values[index] if index is not None else values
        for o, v in zip(outs, values if eqn.primitive.multiple_results else [values]):
            o[idx] = v
    return outs if eqn.primitive.multiple_results else outs[0]


def _reduce(op):
    def rule(eqn, ins):
        (x,), axes = ins, tuple(eqn.params["axes"])
        if any(x.shape[a] == 0 for a in axes):
            return _fallback(eqn, ins)
        keep = [d for d in range(x.ndim) if d not in axes]
        x = np.transpose(x, keep + list(axes))
        out_shape = x.shape[: len(keep)]
        out = np.empty(out_shape, dtype=object)
        for idx in np.ndindex(out_shape):
            out[idx] = functools.reduce(op, x[idx].ravel())
        return out

    return rule


#: A `dot_general` summing more terms than this stays one array product (`_fallback`): its operand
#: is then read once, as one (k, B) block, not entry by entry in every fusion that uses an output
#: (the fractional filter's readouts, 23 terms: the 2-DOF AFONTSM loop ×1.6, benchmarks/PERFORMANCE.md).
ARRAY_CONTRACTION = 8


def _dot_general(eqn, ins):
    lhs, rhs = ins
    if math.prod(lhs.shape[d] for d in eqn.params["dimension_numbers"][0][0]) > ARRAY_CONTRACTION:
        return _fallback(eqn, ins)
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    lc, rc, lb, rb = map(list, (lc, rc, lb, rb))
    lf = [d for d in range(lhs.ndim) if d not in lc + lb]
    rf = [d for d in range(rhs.ndim) if d not in rc + rb]
    L, R = np.transpose(lhs, lb + lf + lc), np.transpose(rhs, rb + rf + rc)
    nb = len(lb)
    bs, lfs, rfs = L.shape[:nb], L.shape[nb: nb + len(lf)], R.shape[nb: nb + len(rf)]
    cs = L.shape[nb + len(lf):]
    dtype = eqn.outvars[0].aval.dtype
    out = np.empty(bs + lfs + rfs, dtype=object)
    for b in np.ndindex(bs):
        for i in np.ndindex(lfs):
            for j in np.ndindex(rfs):
                terms = [lax.mul(L[b + i + c], R[b + j + c]) for c in np.ndindex(cs)]
                out[b + i + j] = lax.convert_element_type(functools.reduce(lax.add, terms), dtype)
    return out


def _broadcast_in_dim(eqn, ins):
    (x,), shape, dims = ins, eqn.params["shape"], eqn.params["broadcast_dimensions"]
    expanded = [x.shape[dims.index(d)] if d in dims else 1 for d in range(len(shape))]
    return np.broadcast_to(x.reshape(expanded), shape)


def _iota(eqn, ins):
    p = eqn.params
    out = np.empty(p["shape"], dtype=object)
    for idx in np.ndindex(p["shape"]):
        out[idx] = np.asarray(idx[p["dimension"]], p["dtype"])
    return out


def _split(eqn, ins):
    (x,), p = ins, eqn.params
    return np.split(x, np.cumsum(p["sizes"])[:-1], axis=p["axis"])


_STRUCTURAL = {
    P.SLICE: lambda e, i: i[0][tuple(slice(s, l, st) for s, l, st in zip(
        e.params["start_indices"], e.params["limit_indices"], e.params["strides"] or [1] * i[0].ndim))],
    P.SQUEEZE: lambda e, i: i[0].reshape(e.outvars[0].aval.shape),
    P.RESHAPE: lambda e, i: i[0].reshape(e.outvars[0].aval.shape),
    P.BROADCAST_IN_DIM: _broadcast_in_dim,
    P.CONCATENATE: lambda e, i: np.concatenate(i, axis=e.params["dimension"]),
    P.STACK: lambda e, i: np.stack(i, axis=e.params["axis"]),
    P.TRANSPOSE: lambda e, i: np.transpose(i[0], e.params["permutation"]),
    P.REV: lambda e, i: np.flip(i[0], axis=tuple(e.params["dimensions"])),
    P.IOTA: _iota,
    P.SPLIT: _split,
    P.UNSTACK: lambda e, i: [np.squeeze(np.take(i[0], [j], e.params["axis"]), e.params["axis"])
                             for j in range(i[0].shape[e.params["axis"]])],
    P.DOT_GENERAL: _dot_general,
}


def _fallback(eqn, ins):
    arrays = [_assemble(x, v.aval) for x, v in zip(ins, eqn.invars)]
    outs = eqn.primitive.bind(*arrays, **eqn.params)
    if eqn.primitive.multiple_results:
        return [_entries(o) for o in outs]
    return _entries(outs)


def _inner_jaxpr(eqn):
    """(jaxpr, consts) of a call-like primitive evaluated inline (jit, remat, custom rules' primal)."""
    for key in ("jaxpr", "call_jaxpr", "fun_jaxpr"):
        j = eqn.params.get(key)
        if isinstance(j, core.ClosedJaxpr):
            return j.jaxpr, j.consts
        if isinstance(j, core.Jaxpr):
            return j, ()
    return None


#: Calls evaluated inline (a checkpoint and a custom VJP too: the scalarised step is differentiated as is).
_INLINE = P.CALLS | {P.CHECKPOINT, P.CUSTOM_VJP}


def _unflatten(values, shapes):
    """Consecutive runs of ``values`` as object arrays of ``shapes``."""
    values, out = iter(values), []
    for shape in shapes:
        o = np.empty(shape, dtype=object)
        for idx in np.ndindex(shape):
            o[idx] = next(values)
        out.append(o)
    return out


def _custom_jvp_call(eqn, ins):
    """A `jax.custom_jvp` function kept as one: its primal and its JVP rule both scalarised.

    (Inlining the primal would differentiate, e.g., sincos's polynomial kernels instead of
    applying its rule d(sin, cos) = (cos, −sin) dx.)
    """
    p = eqn.params
    call, nc, jvp_fun = p["call_jaxpr"], p["num_consts"], p["jvp_jaxpr_fun"]
    in_shapes = [np.shape(x) for x in ins]
    out_shapes = [v.aval.shape for v in eqn.outvars]
    flat = lambda objs: [x for o in objs for x in o.ravel()]  # noqa: E731

    @jax.custom_jvp
    def f(*xs):
        return flat(_eval(call.jaxpr, call.consts, _unflatten(xs, in_shapes)))

    @f.defjvp
    def f_jvp(xs, dxs):
        jvp_jaxpr, consts, out_zeros = jvp_fun.call_wrapped(*[False] * (len(ins) - nc))
        args = _unflatten(xs, in_shapes)[nc:] + _unflatten(dxs, in_shapes)[nc:]
        outs = _eval(jvp_jaxpr, consts, args)
        primal, nonzero = outs[:len(out_zeros)], iter(outs[len(out_zeros):])
        tangent = [np.vectorize(jnp.zeros_like, otypes=[object])(o) if z else next(nonzero)
                   for o, z in zip(primal, out_zeros)]
        return flat(primal), flat(tangent)

    return _unflatten(f(*flat(ins)), out_shapes)


def _scan(eqn, ins):
    """A `lax.scan` kept as one loop, its body scalarised: the carry and the per-iteration slices
    of ``xs`` travel as entries (so a loop over RK stages emits its stage once)."""
    p = eqn.params
    body, nc, ncar = p["jaxpr"], p["num_consts"], p["num_carry"]
    consts, carry, xs = ins[:nc], ins[nc:nc + ncar], ins[nc + ncar:]
    flat = lambda objs: [x for o in objs for x in o.ravel()]  # noqa: E731
    avals = [v.aval for v in eqn.outvars]
    dtypes = [a.dtype for a, o in zip(avals[:ncar], carry) for _ in range(o.size)]
    shapes = [o.shape for o in consts + carry] + [x.shape[1:] for x in xs]
    xs_flat = [jnp.stack(list(x[(slice(None),) + idx])) for x in xs for idx in np.ndindex(x.shape[1:])]

    def step(carry_flat, x_flat):
        objs = _unflatten(flat(consts) + list(carry_flat) + list(x_flat), shapes)
        outs = _eval(body.jaxpr, body.consts, objs)
        new = [jnp.asarray(v, d) for v, d in zip(flat(outs[:ncar]), dtypes)]
        return new, flat(outs[ncar:])

    carry_out, ys = lax.scan(step, [jnp.asarray(v, d) for v, d in zip(flat(carry), dtypes)], xs_flat,
                             length=p["length"], reverse=p["reverse"])
    ys = [[y[i] for i in range(p["length"])] for y in ys]  # per entry, its L values
    y_objs = []
    for a in avals[ncar:]:
        o = np.empty(a.shape, dtype=object)
        for idx in np.ndindex(a.shape[1:]):
            values = ys.pop(0)
            for i in range(a.shape[0]):
                o[(i,) + idx] = values[i]
        y_objs.append(o)
    return _unflatten(carry_out, [o.shape for o in carry]) + y_objs


def _eval(jaxpr, consts, args, memo=None):
    """``jaxpr`` on object arrays of entries; ``memo``: the element-wise results of this trace
    level so far (`_elementwise`), shared with inlined calls, new in every traced body."""
    env, memo = {}, {} if memo is None else memo

    def read(v):
        if isinstance(v, core.Literal):  # one object per constant, so that its uses match in memo
            x = np.asarray(v.val, v.aval.dtype)
            key = ("literal", x.dtype, x.shape, x.tobytes())
            if key not in memo:
                memo[key] = _entries(x)
            return memo[key]
        return env[v]

    for v, x in zip(jaxpr.constvars, consts):
        env[v] = _entries(x)
    for v, x in zip(jaxpr.invars, args):
        env[v] = x
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        prim = eqn.primitive
        inner = _inner_jaxpr(eqn) if prim in _INLINE else None
        with P.user_context(eqn):
            if inner is not None:
                outs = _eval(inner[0], inner[1], ins[len(ins) - len(inner[0].invars):], memo)
            elif prim is P.CUSTOM_JVP:
                outs = _custom_jvp_call(eqn, ins)
            elif prim is P.SCAN:
                outs = _scan(eqn, ins)
            elif prim in P.IDENTITY:
                outs = ins
            elif prim in P.ELEMENTWISE:
                outs = _elementwise(eqn, ins, memo)
            elif prim in P.REDUCERS:
                outs = _reduce(P.REDUCERS[prim])(eqn, ins)
            elif prim in _STRUCTURAL:
                outs = _STRUCTURAL[prim](eqn, ins)
            else:
                outs = _fallback(eqn, ins)
        if not prim.multiple_results and prim not in P.IDENTITY:
            outs = [outs]
        for v, o in zip(eqn.outvars, outs):
            env[v] = o
    return [read(v) for v in jaxpr.outvars]


def scalar_op_count(jaxpr) -> int:
    """The number of scalar operations `scalarize` would emit for ``jaxpr``."""
    n = 0
    for eqn in jaxpr.eqns:  # a custom JVP counts as its primal (it is emitted inline too)
        inner = _inner_jaxpr(eqn) if eqn.primitive in _INLINE or eqn.primitive is P.CUSTOM_JVP else None
        if inner is not None:
            n += scalar_op_count(inner[0])
            continue
        if eqn.primitive is P.SCAN:  # emitted once, looped
            n += scalar_op_count(eqn.params["jaxpr"].jaxpr)
            continue
        size = sum(math.prod(v.aval.shape) for v in eqn.outvars if hasattr(v.aval, "shape"))
        if eqn.primitive in P.REDUCERS or eqn.primitive is P.DOT_GENERAL:
            size = max(size, 1) * max(math.prod(v.aval.shape) for v in eqn.invars if hasattr(v.aval, "shape"))
        n += size
    return n


def split_entries(tree):
    """(the 0-d entries of every array leaf of ``tree``, in order; a function rebuilding such a tree).

    A `lax.scan` whose carry is these entries (under `jax.vmap`: one (B,) vector each) and
    whose `scalarize`d body rebuilds and re-splits the tree moves no data between steps: the
    splitting and rebuilding are structural and vanish from the scalarised program, and the
    carry's cotangents stay per-entry vectors (a carry of (B, n) arrays costs each step a
    pad-and-add of n slices in the gradient, which XLA cannot vectorise).
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    avals = [(np.shape(x), jnp.result_type(x)) for x in leaves]
    flat = [e for x in leaves for e in jnp.unstack(jnp.reshape(x, -1))]

    def rebuild(entries):
        entries, out = iter(entries), []
        for shape, dtype in avals:
            part = [next(entries) for _ in range(math.prod(shape))]
            # (an empty leaf, e.g. FxNTSM's controller state, has no entries)
            out.append(jnp.reshape(jnp.stack(part), shape) if part else jnp.zeros(shape, dtype))
        return jax.tree_util.tree_unflatten(treedef, out)

    return flat, rebuild


def scalarize(f, max_ops: int = 8_000, otherwise=None):
    """``f`` re-emitted entry by entry (see the module docstring); same signature and results.

    If that would take more than ``max_ops`` scalar operations (large systems:
    many joints, fractional-order states), the array program of ``otherwise`` (default ``f``,
    a function with the same results) is used instead: the unrolled program would cost more in
    compile time than it saves.
    (Counted on the RK4 step with its metrics: the two-link AFxNTSM loop ≈ 2 700 operations,
    AFONTSM's, with 46 fractional states and its filter weights computed once per rollout
    (`AbstractController.prepared`), ≈ 5 800; planar arms of 3, 4, 5, 6 links ≈ 5 500, 7 400,
    9 300, 11 400, 3 links under AFONTSM ≈ 9 900. From 5 links the batch-minor array program is
    the faster: 6 links scalarised ran at 0.74–0.86× of it, with 54–80 s of compilation.)
    A custom JVP inside ``f`` keeps its rule (`_custom_jvp_call`) and counts towards ``max_ops`` as
    its primal does; a custom VJP is inlined (its primal differentiated).
    """

    @functools.wraps(f)
    def wrapped(*args):
        flat, treedef = jax.tree_util.tree_flatten(args)
        closed, out_shape = jax.make_jaxpr(lambda *xs: f(*treedef.unflatten(xs)), return_shape=True)(*flat)
        if scalar_op_count(closed.jaxpr) > max_ops:
            return (otherwise or f)(*args)
        else:
            outs = _eval(closed.jaxpr, closed.consts, [_entries(x) for x in flat])
            outs = [_assemble(o, v.aval) for o, v in zip(outs, closed.jaxpr.outvars)]
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(out_shape), outs)

    return wrapped
