"""Monte Carlo scenarios: distributions over initial state, fault, masses and disturbance (SPEC §1–§2).

A `ScenarioConfig` holds one `Distribution` per scenario parameter (`PARAMETERS`).
Scenario i of seed S is drawn from its own key, fold_in(fold_in(key(S), crc32(name)), i),
so it does not depend on the number of scenarios, on chunking, on devices or on
the other parameters: the first k scenarios of a run of n > k are those of a
run of k. Parameters and defaults (the paper's Case 2, §6):

============  =====  ==========  ==========================================================
name          shape  default     meaning
============  =====  ==========  ==========================================================
q0            (n,)   (1, 1.5)    initial joint angles q(0), rad
dq0           (n,)   0           initial joint rates q̇(0), rad/s
fault_time    ()     2           fault time t_f, s (``inf``: no fault) (eq. 5)
fault_joint   ()     2           faulty joint, 1-based: F = gain · u_j on that joint only
fault_gain    ()     0.7         actuator gain fault (> −1; negative: loss of effectiveness)
fault_bias    ()     0           constant bias torque on the faulty joint, N·m
fault_zeta    ()     inf         development rate ζ of f (eq. 5), 1/s (``inf``: abrupt)
mass_ratio    (2,)   1.25        true / nominal masses (m1/m10, m2/m20) of the arm
disturbance   (n,)   1           amplitude a of T_d(t) = a ⊙ (1 − e^{−t}), N·m
============  =====  ==========  ==========================================================

Distributions (a TOML table, `Distribution.from_spec`): ``{dist = "uniform", low,
high}``, ``{dist = "normal", mean, std, low = -inf, high = inf}`` (a normal
truncated to [low, high]), ``{dist = "choice", values, p}`` (scalar parameters),
``{dist = "fixed", value}`` or a bare number/array (fixed). Bounds may be
scalars or per-component arrays.
"""

import dataclasses
import math
import tomllib
import zlib
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._batch import broadcast_system
from ._checks import check
from ._presets import PAPER_Q0, make_controller, paper_system

#: name → (shape, where n is the number of joints: "n" or an int; default; unit/meaning).
PARAMETERS = {
    "q0": ("n", PAPER_Q0, "rad"),
    "dq0": ("n", 0.0, "rad/s"),
    "fault_time": ((), 2.0, "s"),
    "fault_joint": ((), 2, "1-based joint"),
    "fault_gain": ((), 0.7, "torque per unit u"),
    "fault_bias": ((), 0.0, "N·m"),
    "fault_zeta": ((), math.inf, "1/s"),
    "mass_ratio": ((2,), 1.25, "true/nominal"),
    "disturbance": ("n", 1.0, "N·m"),
}

_KINDS = {
    "fixed": ("value",),
    "uniform": ("low", "high"),
    "normal": ("mean", "std", "low", "high"),
    "choice": ("values", "p"),
}


@dataclasses.dataclass(frozen=True)
class Distribution:
    """One parameter's distribution: ``kind`` in fixed/uniform/normal/choice and its arguments.

    ``args`` maps argument names to floats or tuples (per component).
    """

    kind: str
    args: tuple  # sorted ((name, value), ...) so the dataclass is hashable and comparable

    @classmethod
    def from_spec(cls, name: str, spec) -> "Distribution":
        """From a TOML value: a number/array (fixed) or a table with ``dist``; errors name ``name``."""
        if not isinstance(spec, dict):
            spec = {"dist": "fixed", "value": spec}
        spec = dict(spec)
        kind = spec.pop("dist", None)
        if kind not in _KINDS:
            raise ValueError(f"{name}: dist must be one of {', '.join(_KINDS)}, got {kind!r}")
        unknown = sorted(set(spec) - set(_KINDS[kind]))
        if unknown:
            raise ValueError(f"{name}: unknown key(s) {', '.join(unknown)} for dist = {kind!r} "
                             f"(expected {', '.join(_KINDS[kind])})")
        required = {"fixed": ("value",), "uniform": ("low", "high"), "normal": ("mean", "std"),
                    "choice": ("values",)}[kind]
        missing = [k for k in required if k not in spec]
        if missing:
            raise ValueError(f"{name}: dist = {kind!r} needs {', '.join(missing)}")
        args = {}
        for k, v in spec.items():
            try:
                a = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{name}.{k} must be a number or an array of numbers, got {v!r}") from None
            if np.isnan(a).any():
                raise ValueError(f"{name}.{k} must not be NaN, got {v!r}")
            args[k] = a.item() if a.ndim == 0 else tuple(a.tolist())
        if kind == "normal":
            args.setdefault("low", -math.inf)
            args.setdefault("high", math.inf)
        dist = cls(kind, tuple(sorted(args.items())))
        dist._validate(name)
        return dist

    def arg(self, key):
        return dict(self.args)[key]

    def _validate(self, name):
        a = {k: np.asarray(v) for k, v in self.args}
        if self.kind == "uniform":
            if not (np.isfinite(a["low"]).all() and np.isfinite(a["high"]).all()):
                raise ValueError(f"{name}: uniform low and high must be finite")
            if not (a["low"] <= a["high"]).all():
                raise ValueError(f"{name}: uniform needs low <= high, got low = {self.arg('low')}, "
                                 f"high = {self.arg('high')}")
        elif self.kind == "normal":
            if not (np.isfinite(a["mean"]).all() and (a["std"] > 0).all() and np.isfinite(a["std"]).all()):
                raise ValueError(f"{name}: normal needs a finite mean and 0 < std < inf, got "
                                 f"mean = {self.arg('mean')}, std = {self.arg('std')}")
            if not (a["low"] < a["high"]).all():
                raise ValueError(f"{name}: normal needs low < high, got low = {self.arg('low')}, "
                                 f"high = {self.arg('high')}")
        elif self.kind == "choice":
            v = a["values"]
            if v.ndim != 1 or v.size == 0:
                raise ValueError(f"{name}: choice needs a non-empty list of values, got {self.arg('values')}")
            if "p" in a:
                p = a["p"]
                if p.shape != v.shape or (p < 0).any() or not math.isclose(p.sum(), 1.0, rel_tol=1e-9):
                    raise ValueError(f"{name}: choice p must be {v.size} non-negative weights summing "
                                     f"to 1, got {self.arg('p')}")

    def sample(self, key, shape, dtype):
        """One draw of ``shape`` from ``key`` (pure JAX; vmapped over scenarios by `sample_inputs`)."""
        a = {k: jnp.asarray(v, dtype) for k, v in self.args}
        if self.kind == "fixed":
            return jnp.broadcast_to(a["value"], shape)
        if self.kind == "uniform":
            lo, hi = jnp.broadcast_to(a["low"], shape), jnp.broadcast_to(a["high"], shape)
            return lo + (hi - lo) * jax.random.uniform(key, shape, dtype)
        if self.kind == "normal":
            mean, std = jnp.broadcast_to(a["mean"], shape), jnp.broadcast_to(a["std"], shape)
            lo, hi = (a["low"] - a["mean"]) / a["std"], (a["high"] - a["mean"]) / a["std"]
            if np.all(np.isinf(self.arg("low"))) and np.all(np.isinf(self.arg("high"))):
                z = jax.random.normal(key, shape, dtype)
            else:
                z = jax.random.truncated_normal(key, lo, hi, shape, dtype)
            return mean + std * z
        p = a.get("p")
        return jax.random.choice(key, a["values"], shape, p=p)

    def to_spec(self) -> dict:
        """The TOML/JSON table this distribution was read from (inverse of `from_spec`)."""
        return {"dist": self.kind, **{k: (list(v) if isinstance(v, tuple) else v) for k, v in self.args}}


@dataclasses.dataclass(frozen=True)
class ScenarioConfig:
    """A `Distribution` per name of `PARAMETERS`; missing names take the paper's fixed value."""

    dists: tuple  # sorted ((name, Distribution), ...)

    @classmethod
    def from_dict(cls, table: dict | None = None) -> "ScenarioConfig":
        table = dict(table or {})
        unknown = sorted(set(table) - set(PARAMETERS))
        if unknown:
            raise ValueError(f"unknown scenario parameter(s) {', '.join(unknown)}; "
                             f"known: {', '.join(PARAMETERS)}")
        dists = {name: Distribution.from_spec(name, table.get(name, default))
                 for name, (_, default, _) in PARAMETERS.items()}
        j = dists["fault_joint"]
        if j.kind in ("uniform", "normal"):
            raise ValueError(f"fault_joint: use dist = \"choice\" (e.g. values = [1, 2]) or a fixed joint, "
                             f"not {j.kind!r}")
        return cls(tuple(sorted(dists.items())))

    def __getitem__(self, name) -> Distribution:
        return dict(self.dists)[name]

    def replace(self, **specs) -> "ScenarioConfig":
        """A copy with some parameters given new specs (as in `Distribution.from_spec`)."""
        table = {k: d.to_spec() for k, d in self.dists}
        table.update(specs)
        return ScenarioConfig.from_dict(table)

    def to_dict(self) -> dict:
        return {k: d.to_spec() for k, d in self.dists}


def load_config(path) -> tuple[ScenarioConfig, dict]:
    """Reads a Monte Carlo TOML file: ``[scenario.NAME]`` tables and an optional ``[run]`` table.

    Returns (scenario config, run options dict as written in the file).
    """
    with open(path, "rb") as f:
        try:
            doc = tomllib.load(f)
        except tomllib.TOMLDecodeError as err:
            raise ValueError(f"{path}: not valid TOML: {err}") from None
    unknown = sorted(set(doc) - {"run", "scenario"})
    if unknown:
        raise ValueError(f"{path}: unknown table(s) {', '.join(unknown)} (expected [run] and [scenario.NAME])")
    return ScenarioConfig.from_dict(doc.get("scenario", {})), dict(doc.get("run", {}))


def parse_sample_flag(item: str) -> tuple[str, Any]:
    """``NAME=SPEC`` with SPEC a TOML value (number, array or inline table) → (name, spec)."""
    name, sep, value = item.partition("=")
    name = name.strip()
    if not sep or not name:
        raise ValueError(f"--sample expects NAME=SPEC, got {item!r}")
    try:
        spec = tomllib.loads(f"x = {value}")["x"]
    except tomllib.TOMLDecodeError:
        raise ValueError(f"--sample {name}: {value!r} is not a TOML value (e.g. 2.0, [1, 2] or "
                         f"{{dist = \"uniform\", low = 1, high = 3}})") from None
    return name, spec


def _shape(name, n):
    shape = PARAMETERS[name][0]
    return (n,) if shape == "n" else shape


def sample_inputs(config: ScenarioConfig, n: int, seed: int, *, start: int = 0, n_joints: int = 2) -> dict:
    """Draws scenarios start … start + n − 1 of ``seed``: {name: NumPy array with leading axis n}.

    Each draw is checked against the model's admissible range, naming the parameter.
    """
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not (isinstance(seed, int) and 0 <= seed < 2**32):
        raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}")
    dtype = jnp.result_type(float)
    root = jax.random.key(seed)
    idx = jnp.arange(start, start + n, dtype=jnp.uint32)
    out = {}
    for name, dist in config.dists:
        kp = jax.random.fold_in(root, zlib.crc32(name.encode()))
        keys = jax.vmap(lambda i: jax.random.fold_in(kp, i))(idx)
        shape = _shape(name, n_joints)
        out[name] = np.asarray(jax.vmap(lambda k: dist.sample(k, shape, dtype))(keys))
    out["fault_joint"] = out["fault_joint"].astype(np.int64)
    _check_inputs(out, n_joints, config)
    return out


def _check_inputs(x, n_joints, config):
    check("q0", x["q0"], np.isfinite, "finite values")
    check("dq0", x["dq0"], np.isfinite, "finite values")
    check("fault_time", x["fault_time"], lambda v: v >= 0, "fault_time >= 0", allow_inf=True)
    check("fault_joint", x["fault_joint"], lambda v: (v >= 1) & (v <= n_joints), f"1 <= fault_joint <= {n_joints}")
    jv = config["fault_joint"]
    vals = np.atleast_1d(jv.arg("values") if jv.kind == "choice" else jv.arg("value"))
    check("fault_joint", vals, lambda v: v == np.round(v), "whole joint numbers")
    check("fault_gain", x["fault_gain"], lambda v: v > -1, "fault_gain > -1 (total loss at -1)")
    check("fault_bias", x["fault_bias"], np.isfinite, "finite values")
    check("fault_zeta", x["fault_zeta"], lambda v: v > 0, "fault_zeta > 0", allow_inf=True)
    check("mass_ratio", x["mass_ratio"], lambda v: v > 0, "mass_ratio > 0 (truncate a normal with low)")
    check("disturbance", x["disturbance"], np.isfinite, "finite values")


def scenario_systems(inputs: dict, controller, base=None):
    """(batched `ClosedLoop` with ``system_axis=0``, q0s (B, n), dq0s (B, n)) from sampled inputs.

    ``base`` (default: the §6 Case-2 loop) supplies the nominal model and the
    reference; its true masses are replaced by ratio × nominal, its fault by
    F = f(t − t_f)(gain · u_j + bias) on joint j (a one-hot gain vector, eq. 5),
    its disturbance amplitude by the sample.
    """
    if isinstance(controller, str):
        controller = make_controller(controller)
    base = paper_system(2, controller) if base is None else eqx.tree_at(lambda s: s.controller, base, controller)
    B = inputs["q0"].shape[0]
    n = base.n
    dtype = jnp.result_type(float)
    f = lambda k: jnp.asarray(inputs[k], dtype)  # noqa: E731
    onehot = jax.nn.one_hot(jnp.asarray(inputs["fault_joint"]) - 1, n, dtype=dtype)
    system = broadcast_system(base, B)
    ratio = f("mass_ratio")
    leaves = lambda s: (s.plant.m1, s.plant.m2, s.fault.t_f, s.fault.zeta, s.fault.gain,  # noqa: E731
                        s.fault.bias, s.disturbance.amplitude)
    values = (
        system.nominal.m1 * ratio[:, 0], system.nominal.m2 * ratio[:, 1], f("fault_time"),
        jnp.broadcast_to(f("fault_zeta")[:, None], (B, n)), onehot * f("fault_gain")[:, None],
        onehot * f("fault_bias")[:, None], f("disturbance"),
    )
    system = eqx.tree_at(leaves, system, values)
    return system, f("q0"), f("dq0")


def sample_scenarios(config: ScenarioConfig, n: int, seed: int, controller="afxntsm", base=None):
    """Draws n scenarios: (batched ClosedLoop (system_axis=0), q0s, dq0s, inputs dict)."""
    inputs = sample_inputs(config, n, seed)
    system, q0, dq0 = scenario_systems(inputs, controller, base)
    return system, q0, dq0, inputs
