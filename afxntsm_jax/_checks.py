"""Admissibility checks for gains and options, raised early, naming the value."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


def is_concrete(x) -> bool:
    """True when x has a value now (not a tracer inside jit/grad/vmap)."""
    return not isinstance(x, jax.core.Tracer)


def check(name: str, value, ok, requirement: str, *, allow_inf: bool = False):
    """Raise ValueError('name must satisfy requirement, got value') unless ok(value).

    NaN is always rejected, ±inf unless ``allow_inf``. Traced values are not
    checked (they were checked where they were created).
    """
    if not is_concrete(value):
        return
    v = np.asarray(value)
    finite = ~np.isnan(v) if allow_inf else np.isfinite(v)
    if not np.all(finite) or not np.all(ok(v)):
        shown = v.item() if v.size == 1 else v.tolist()
        raise ValueError(f"{name} must satisfy {requirement}, got {shown}")


def is_finite_number(v) -> bool:
    """A finite int or float (bools and strings are not numbers), as read from a flag, TOML or JSON."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)


def positive(name, value):
    check(name, value, lambda v: v > 0, f"{name} > 0")


def in_unit_interval(name, value):
    check(name, value, lambda v: (v > 0) & (v < 1), f"0 < {name} < 1")


def above_one(name, value):
    check(name, value, lambda v: v > 1, f"{name} > 1")


def array_field(**kwargs):
    """A dataclass field converted to a JAX array (a leaf that grad and vmap reach)."""
    return eqx.field(converter=jnp.asarray, **kwargs)


def check_admissible(tree):
    """Re-runs the construction checks (``__check_init__`` of every class in each module's MRO) of
    every `eqx.Module` in ``tree``, host-side: a system edited with `eqx.tree_at` (which builds no
    module anew) is held to the same ranges as a constructed one. Traced leaves are skipped (see
    `check`); batched leaves are checked element-wise. Raises ValueError naming the field."""
    if isinstance(tree, eqx.Module):
        for cls in reversed(type(tree).__mro__):
            f = cls.__dict__.get("__check_init__")
            if f is not None:
                f(tree)
        for field in dataclasses.fields(tree):
            check_admissible(getattr(tree, field.name, None))
    elif isinstance(tree, (list, tuple)):
        for x in tree:
            check_admissible(x)
    elif isinstance(tree, dict):
        for x in tree.values():
            check_admissible(x)
