"""Monte Carlo scenarios: distributions over initial state, fault, masses and disturbance (SPEC §1–§2).

A `ScenarioConfig` holds one `Distribution` per scenario parameter (`PARAMETERS`).
Scenario i of seed S is drawn from uniforms of its own key, fold_in(fold_in(key(S), i), crc32(name)),
so it does not depend on the number of scenarios, on chunking, on devices or on
the other parameters: the first k scenarios of a run of n > k are those of a
run of k. Parameters and defaults for an arm of n joints (`ScenarioConfig.n_joints`,
default 2: the paper's Case 2, §6; n > 2: the default scenario of `_nlink_presets`):

============  =====  ==========  ==========================================================
name          shape  default     meaning
============  =====  ==========  ==========================================================
q0            (n,)   nlink_q0    initial joint angles q(0), rad: (1, 1.5), (1, 1.5, −1.5), …
dq0           (n,)   0           initial joint rates q̇(0), rad/s
fault_time    ()     2           fault time t_f, s (``inf``: no fault) (eq. 5)
fault_joint   ()     2           faulty joint, 1-based: F = gain · u_j on that joint only
fault_gain    ()     0.7         actuator gain fault (> −1; negative: loss of effectiveness)
fault_bias    ()     0           constant bias torque on the faulty joint, N·m
fault_zeta    ()     inf         development rate ζ of f (eq. 5), 1/s (``inf``: abrupt)
mass_ratio    (n,)   1.25        true / nominal mass of each link (m1/m10, m2/m20, …)
disturbance   (n,)   1           amplitude a of T_d(t) = a ⊙ (1 − e^{−t}), N·m
torque_limit  (n,)   inf         actuator torque limit, N·m (SPEC §11)
sample_period ()     0           digital control period T_s, s (0: continuous; all or none)
noise_q       (n,)   0           std of the measurement noise on q, rad
noise_dq      (n,)   0           std of the measurement noise on q̇, rad/s
viscous       (n,)   0           viscous friction b, N·m·s/rad
coulomb       (n,)   0           Coulomb friction F_c, N·m
============  =====  ==========  ==========================================================

A problem file (`Problem.scenarios`) replaces these defaults by its own values. Scenario i's
measurement noise is drawn from fold_in(actuation key, i).

Distributions (a TOML table, `Distribution.from_spec`): ``{dist = "uniform", low,
high}``, ``{dist = "normal", mean, std, low = -inf, high = inf}`` (a normal
truncated to [low, high]), ``{dist = "choice", values, p}`` (scalar parameters),
``{dist = "fixed", value}`` or a bare number/array (fixed). Bounds may be
scalars or per-component arrays.
"""

import dataclasses
import functools
import math
import tomllib
import zlib
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._actuation import actuation
from ._batch import broadcast_system
from ._nlink import NLinkArm, default_links
from ._rigid_body import RigidBodyArm
from ._nlink_presets import arm_system, nlink_q0
from ._presets import make_controller

#: name → (shape, where n is the number of joints: "n" or an int; default, or a function of n
#: giving it; unit/meaning).
PARAMETERS = {
    "q0": ("n", nlink_q0, "rad"),
    "dq0": ("n", 0.0, "rad/s"),
    "fault_time": ((), 2.0, "s"),
    "fault_joint": ((), 2, "1-based joint"),
    "fault_gain": ((), 0.7, "torque per unit u"),
    "fault_bias": ((), 0.0, "N·m"),
    "fault_zeta": ((), math.inf, "1/s"),
    "mass_ratio": ("n", 1.25, "true/nominal"),
    "disturbance": ("n", 1.0, "N·m"),
    "torque_limit": ("n", math.inf, "N·m"),
    "sample_period": ((), 0.0, "s"),
    "noise_q": ("n", 0.0, "rad"),
    "noise_dq": ("n", 0.0, "rad/s"),
    "viscous": ("n", 0.0, "N·m·s/rad"),
    "coulomb": ("n", 0.0, "N·m"),
}
#: The parameters of `Actuation` (SPEC §11).
ACTUATION_PARAMETERS = ("torque_limit", "sample_period", "noise_q", "noise_dq", "viscous", "coulomb")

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
            if isinstance(v, (bool, str)) or (isinstance(v, list) and any(isinstance(x, (bool, str, list, dict))
                                                                          for x in v)):
                raise ValueError(f"{name}.{k} must be a number or a list of numbers, got {v!r}")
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

    def transform(self, u):
        """Draws from uniforms ``u`` in (0, 1), shape (B, *shape), by the inverse CDF (NumPy).

        normal: z = Φ⁻¹(Φ(a) + u (Φ(b) − Φ(a))) with a, b the standardised bounds,
        evaluated on the side of the lower tail (a > 0 is reflected) so that one-sided
        truncations stay accurate; choice: the first value whose cumulative weight exceeds u.
        """
        a = {k: np.asarray(v, u.dtype) for k, v in self.args}
        if self.kind == "fixed":
            return np.broadcast_to(a["value"], u.shape).copy()
        if self.kind == "uniform":
            return a["low"] + (a["high"] - a["low"]) * u
        if self.kind == "normal":
            lo = np.broadcast_to((a["low"] - a["mean"]) / a["std"], u.shape)
            hi = np.broadcast_to((a["high"] - a["mean"]) / a["std"], u.shape)
            flip = lo > 0
            lo, hi = np.where(flip, -hi, lo), np.where(flip, -lo, hi)
            cl, ch = _ndtr(lo), _ndtr(hi)
            z = np.clip(_ndtri(cl + u * (ch - cl)), lo, hi)
            return a["mean"] + a["std"] * np.where(flip, -z, z)
        cum = np.cumsum(a["p"]) if "p" in a else np.arange(1, a["values"].size + 1) / a["values"].size
        return a["values"][np.minimum(np.searchsorted(cum, u, side="right"), a["values"].size - 1)]

    def to_spec(self) -> dict:
        """The TOML/JSON table this distribution was read from (inverse of `from_spec`)."""
        return {"dist": self.kind, **{k: (list(v) if isinstance(v, tuple) else v) for k, v in self.args}}


@dataclasses.dataclass(frozen=True)
class ScenarioConfig:
    """A `Distribution` per name of `PARAMETERS` for an arm of ``n_joints`` joints; missing names take
    the default fixed value (the paper's for 2 joints)."""

    dists: tuple  # sorted ((name, Distribution), ...)
    n_joints: int = 2

    @classmethod
    def from_dict(cls, table: dict | None = None, n_joints: int = 2) -> "ScenarioConfig":
        table = dict(table or {})
        unknown = sorted(set(table) - set(PARAMETERS))
        if unknown:
            raise ValueError(f"unknown scenario parameter(s) {', '.join(unknown)}; "
                             f"known: {', '.join(PARAMETERS)}")
        default_links(n_joints)  # validates n_joints: an integer >= 2
        dists = {}
        for name, (_, default, _) in PARAMETERS.items():
            spec = table[name] if name in table else (default(n_joints) if callable(default) else default)
            dists[name] = d = Distribution.from_spec(name, spec)
            shape = _shape(name, n_joints)
            for k, v in d.args:
                if k not in ("values", "p") and not _broadcasts(np.shape(v), shape):
                    raise ValueError(f"{name}.{k} must be a scalar or have shape {shape} "
                                     f"({n_joints} joints), got {list(v)}")
        j = dists["fault_joint"]
        if j.kind in ("uniform", "normal"):
            raise ValueError(f"fault_joint: use dist = \"choice\" (e.g. values = [1, 2]) or a fixed joint, "
                             f"not {j.kind!r}")
        return cls(tuple(sorted(dists.items())), n_joints)

    def __getitem__(self, name) -> Distribution:
        return dict(self.dists)[name]

    @property
    def constant(self) -> bool:
        """Whether every scenario is the same run: every distribution fixed, no measurement noise."""
        return (all(d.kind == "fixed" for _, d in self.dists)
                and not any(np.any(dict(self[k].args)["value"]) for k in ("noise_q", "noise_dq")))

    def replace(self, **specs) -> "ScenarioConfig":
        """A copy with some parameters given new specs (as in `Distribution.from_spec`)."""
        table = {k: d.to_spec() for k, d in self.dists}
        table.update(specs)
        return ScenarioConfig.from_dict(table, self.n_joints)

    def to_dict(self) -> dict:
        return {k: d.to_spec() for k, d in self.dists}


def read_toml(path) -> dict:
    """A TOML file as a dict; ValueError naming the file if it is not UTF-8 or not TOML (OSError if unreadable)."""
    with open(path, "rb") as f:
        data = f.read()
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not UTF-8 text (byte {err.start})") from None
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: not valid TOML: {err}") from None


def load_config(path, n_joints: int | None = None, *, check_run=None) -> tuple[ScenarioConfig, dict]:
    """Reads a Monte Carlo TOML file: ``[scenario.NAME]`` tables and an optional ``[run]`` table.

    Returns (scenario config for ``n_joints`` joints, default ``[run] links`` or 2; run
    options dict as written in the file, passed first to ``check_run(run, path)`` if given).
    Errors name the file and the key.
    """
    doc = read_toml(path)
    unknown = sorted(set(doc) - {"run", "scenario"})
    if unknown:
        raise ValueError(f"{path}: unknown table(s) {', '.join(unknown)} (expected [run] and [scenario.NAME])")
    for table in ("run", "scenario"):
        if not isinstance(doc.get(table, {}), dict):
            raise ValueError(f"{path}: {table} must be a table ([{table}]), got {doc[table]!r}")
    run = dict(doc.get("run", {}))
    if check_run is not None:
        check_run(run, path)
    links = run.get("links", 2) if n_joints is None else n_joints
    try:
        return ScenarioConfig.from_dict(doc.get("scenario", {}), links), run
    except ValueError as err:
        raise ValueError(f"{path}: [scenario] {err}") from None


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


def _broadcasts(shape, to) -> bool:
    """Whether an array of ``shape`` broadcasts to exactly ``to``."""
    try:
        return np.broadcast_shapes(shape, to) == to
    except ValueError:
        return False


def sample_inputs(config: ScenarioConfig, n: int, seed: int, *, start: int = 0) -> dict:
    """Draws scenarios start … start + n − 1 of ``seed``: {name: NumPy array with leading axis n},
    per-joint parameters for ``config.n_joints`` joints.

    Each draw is checked against the model's admissible range, naming the parameter.
    """
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not (isinstance(seed, int) and 0 <= seed < 2**32):
        raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}")
    n_joints = config.n_joints
    layout = tuple((zlib.crc32(name.encode()), int(np.prod(_shape(name, n_joints), dtype=int)))
                   for name, _ in config.dists)
    u = _uniforms(seed, start, n, layout)
    out = {}
    for (name, dist), ui in zip(config.dists, u):
        out[name] = dist.transform(np.asarray(ui)).reshape((n,) + _shape(name, n_joints))
    out["fault_joint"] = out["fault_joint"].astype(np.int64)
    _check_inputs(out, n_joints, config)
    out["index"] = np.arange(start, start + n, dtype=np.int64)
    return out


_BLOCK = 4096  # scenarios per call of the uniform generator (one compilation for every n)


def _uniforms(seed, start, n, layout):
    """Per scenario i and parameter h: uniforms in (0, 1) from key fold_in(fold_in(key(seed), i), h)."""
    blocks = []
    for b in range(start, start + n, _BLOCK):
        idx = jnp.arange(b, b + _BLOCK, dtype=jnp.uint32)
        blocks.append([np.asarray(x)[: start + n - b] for x in _uniform_block(jnp.uint32(seed), idx, layout)])
    return [np.concatenate(xs, 0) for xs in zip(*blocks)]


@functools.partial(jax.jit, static_argnums=2)
def _uniform_block(seed, idx, layout):
    dtype = jnp.result_type(float)
    half_ulp = 0.5 * jnp.finfo(dtype).eps  # the [0, 1) grid of jax.random.uniform → the open (0, 1)
    root = jax.random.key(seed)

    def one(i):
        k = jax.random.fold_in(root, i)
        return tuple(jax.random.uniform(jax.random.fold_in(k, h), (size,), dtype) + half_ulp for h, size in layout)

    return jax.vmap(one)(idx)


_erfc = np.frompyfunc(math.erfc, 1, 1)


def _ndtr(x):
    """Standard normal CDF Φ(x) = erfc(−x/√2)/2 (NumPy, double precision)."""
    return 0.5 * _erfc(-np.asarray(x, float) / math.sqrt(2)).astype(float)


def _ndtri(p):
    """Φ⁻¹(p) for p in (0, 1): Acklam's rational approximation (relative error 1e-9), then one
    Halley step on Φ(x) − p, which brings it to double precision."""
    p = np.asarray(p, float)
    a = (-3.969683028665376e01, 2.209460984245205e02, -2.759285104469687e02, 1.383577518672690e02,
         -3.066479806614716e01, 2.506628277459239e00)
    b = (-5.447609879822406e01, 1.615858368580409e02, -1.556989798598866e02, 6.680131188771972e01,
         -1.328068155288572e01)
    c = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e00, -2.549732539343734e00,
         4.374664141464968e00, 2.938163982698783e00)
    d = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e00, 3.754408661907416e00)
    poly = lambda cs, x: functools.reduce(lambda acc, k: acc * x + k, cs, 0.0)  # noqa: E731
    tail = np.minimum(p, 1 - p)
    r = np.sqrt(-2 * np.log(np.clip(tail, 1e-300, 0.5)))
    x_tail = poly(c, r) / (poly(d, r) * r + 1)
    x_tail = np.where(p < 0.5, x_tail, -x_tail)
    q = p - 0.5
    q2 = q * q
    x_mid = poly(a, q2) * q / (poly(b, q2) * q2 + 1)
    x = np.where(tail < 0.02425, x_tail, x_mid)
    e = np.where(p < 0.5, _ndtr(x) - p, (1 - p) - _ndtr(-x))  # Φ(x) − p without cancellation near 1
    u = e * math.sqrt(2 * math.pi) * np.exp(x * x / 2)
    return x - u / (1 + x * u / 2)


def _check(name, x, ok, requirement, *, allow_inf=False):
    """Rejects draws outside the admissible range, showing the first offending one and the count."""
    x = np.asarray(x)
    good = (~np.isnan(x) if allow_inf else np.isfinite(x)) & ok(np.where(np.isnan(x), 0, x))
    if not good.all():
        bad = x[~good]
        raise ValueError(f"{name} must satisfy {requirement}, got {bad.flat[0]:.6g} ({bad.size} of {x.size} "
                         f"draws); narrow or truncate its distribution")


def _check_inputs(x, n_joints, config):
    _check("q0", x["q0"], np.isfinite, "finite values")
    _check("dq0", x["dq0"], np.isfinite, "finite values")
    _check("fault_time", x["fault_time"], lambda v: v >= 0, "fault_time >= 0", allow_inf=True)
    _check("fault_joint", x["fault_joint"], lambda v: (v >= 1) & (v <= n_joints), f"1 <= fault_joint <= {n_joints}")
    jv = config["fault_joint"]
    vals = np.atleast_1d(jv.arg("values") if jv.kind == "choice" else jv.arg("value"))
    _check("fault_joint", vals, lambda v: v == np.round(v), "whole joint numbers")
    _check("fault_gain", x["fault_gain"], lambda v: v > -1, "fault_gain > -1 (total loss at -1)")
    _check("fault_bias", x["fault_bias"], np.isfinite, "finite values")
    _check("fault_zeta", x["fault_zeta"], lambda v: v > 0, "fault_zeta > 0", allow_inf=True)
    _check("mass_ratio", x["mass_ratio"], lambda v: v > 0, "mass_ratio > 0 (truncate a normal with low)")
    _check("disturbance", x["disturbance"], np.isfinite, "finite values")
    _check("torque_limit", x["torque_limit"], lambda v: v > 0, "torque_limit > 0", allow_inf=True)
    for name in ("sample_period", "noise_q", "noise_dq", "viscous", "coulomb"):
        _check(name, x[name], lambda v: v >= 0, f"{name} >= 0")
    ts = x["sample_period"]
    if (ts > 0).any() and not (ts > 0).all():
        raise ValueError("sample_period must be > 0 in every scenario or 0 (continuous) in every one, got "
                         f"{int((ts == 0).sum())} of {ts.size} draws at 0")


def scenario_systems(inputs: dict, controller, base=None):
    """(batched `ClosedLoop` with ``system_axis=0``, q0s (B, n), dq0s (B, n)) from sampled inputs.

    ``base`` (default: for n = 2 joints the §6 Case-2 loop, for n > 2 `nlink_system`)
    supplies the nominal model and the reference; its true masses are replaced by
    ratio × nominal, its fault by F = f(t − t_f)(gain · u_j + bias) on joint j (a
    one-hot gain vector, eq. 5), its disturbance amplitude by the sample.
    """
    if isinstance(controller, str):
        controller = make_controller(controller)
    B, n = inputs["q0"].shape
    if base is None:
        base = arm_system(n, controller)
    else:
        base = eqx.tree_at(lambda s: s.controller, base, controller)
    if base.n != n:
        raise ValueError(f"the scenarios are for {n} joints but the base arm has {base.n}")
    dtype = jnp.result_type(float)
    f = lambda k: jnp.asarray(inputs[k], dtype)  # noqa: E731
    onehot = jax.nn.one_hot(jnp.asarray(inputs["fault_joint"]) - 1, n, dtype=dtype)
    system = broadcast_system(base, B)
    ratio = f("mass_ratio")
    if isinstance(base.plant, NLinkArm):
        masses = lambda s: (s.plant.m,)  # noqa: E731
        mass_values = (system.nominal.m * ratio,)
    elif isinstance(base.plant, RigidBodyArm):  # a URDF arm
        masses = lambda s: (s.plant.mass,)  # noqa: E731
        mass_values = (system.nominal.mass * ratio,)
    else:  # the closed-form TwoLinkArm
        masses = lambda s: (s.plant.m1, s.plant.m2)  # noqa: E731
        mass_values = (system.nominal.m1 * ratio[:, 0], system.nominal.m2 * ratio[:, 1])
    leaves = lambda s: (*masses(s), s.fault.t_f, s.fault.zeta, s.fault.gain,  # noqa: E731
                        s.fault.bias, s.disturbance.amplitude)
    values = (
        *mass_values, f("fault_time"),
        jnp.broadcast_to(f("fault_zeta")[:, None], (B, n)), onehot * f("fault_gain")[:, None],
        onehot * f("fault_bias")[:, None], f("disturbance"),
    )
    system = eqx.tree_at(leaves, system, values)
    return _with_actuation(system, base, inputs, f), f("q0"), f("dq0")


def _with_actuation(system, base, inputs, f):
    """The batched system with the sampled actuation: none if every draw has its default and the
    base has none; a sample period only if the draws have one (all do); noise only if some std > 0,
    scenario i's from fold_in(key, i)."""
    drawn = {k: inputs[k] for k in ACTUATION_PARAMETERS if k in inputs}
    defaults = {k: PARAMETERS[k][1] for k in drawn}
    if base.actuation is None and all(np.all(v == defaults[k]) for k, v in drawn.items()):
        return system
    B, n = inputs["q0"].shape
    act = base.actuation if base.actuation is not None else actuation(n)
    ts = drawn.get("sample_period", np.zeros(B))
    noisy = any(np.any(drawn.get(k, 0) > 0) for k in ("noise_q", "noise_dq"))
    index = jnp.asarray(inputs.get("index", np.arange(B)), jnp.uint32)
    act = eqx.tree_at(lambda a: (a.sample_period, a.noise_q, a.noise_dq, a.key), act, (
        f("sample_period") if np.all(ts > 0) else None,
        f("noise_q") if noisy else None, f("noise_dq") if noisy else None,
        jax.vmap(lambda i: jax.random.fold_in(act.key, i))(index)), is_leaf=lambda x: x is None)
    act = eqx.tree_at(lambda a: (a.torque_limit, a.viscous, a.coulomb, a.coulomb_velocity), act, (
        f("torque_limit"), f("viscous"), f("coulomb"), jnp.broadcast_to(act.coulomb_velocity, (B, n))))
    return eqx.tree_at(lambda s: s.actuation, system, act, is_leaf=lambda x: x is None)


def sample_scenarios(config: ScenarioConfig, n: int, seed: int, controller="afxntsm", base=None):
    """Draws n scenarios: (batched ClosedLoop (system_axis=0), q0s, dq0s, inputs dict)."""
    inputs = sample_inputs(config, n, seed)
    system, q0, dq0 = scenario_systems(inputs, controller, base)
    return system, q0, dq0, inputs
