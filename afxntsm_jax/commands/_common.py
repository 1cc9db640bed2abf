"""Shared CLI plumbing: --set parsing, scenario options, JSON output."""

import json
import math
import sys

import jax.numpy as jnp
import numpy as np


def add_set_option(p):
    p.add_argument(
        "--set", dest="gains", metavar="NAME=VALUE", action="append", default=[],
        help="override a gain (theta1 theta2 eta1 eta2 gamma1 gamma2 gamma10 gamma20 "
        "lambda1 lambda2 lambda3 Xi1 Xi2 Xi3, k1 beta alpha k_s for afontsm); repeatable",
    )


def parse_sets(items) -> dict:
    """['theta1=6', ...] → {'theta1': 6.0}; a malformed item raises ValueError naming it."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ValueError(f"--set expects NAME=VALUE, got {item!r}")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--set {name}: value {value!r} is not a number") from None
    return out


def to_jsonable(x):
    """NumPy/JAX arrays and scalars → lists/floats; NaN and ±inf → null."""
    if isinstance(x, dict):
        return {k: to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):
        return to_jsonable(np.asarray(x).tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def print_json(obj):
    json.dump(to_jsonable(obj), sys.stdout, indent=2)
    sys.stdout.write("\n")


def metrics_dict(metrics) -> dict:
    """Metrics NamedTuple → plain dict of Python values."""
    return {k: to_jsonable(v) for k, v in metrics._asdict().items()}


def vector(name, values, n):
    """A CLI vector option, checked for length and finiteness."""
    v = np.asarray(values, dtype=float)
    if v.shape != (n,):
        raise ValueError(f"{name} needs {n} values, got {len(v)}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v.tolist()}")
    return jnp.asarray(v)
