"""Shared CLI plumbing: --set parsing, scenario options, JSON output."""

import argparse
import json
import math
import sys
import tomllib

import jax.numpy as jnp
import numpy as np

from afxntsm_jax._io import to_jsonable
from afxntsm_jax._problem import case_path, read_problem_file


def _number(text, kind):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    if (kind == "positive" and v <= 0) or (kind == "nonnegative" and v < 0):
        raise argparse.ArgumentTypeError(f"must be {'> 0' if kind == 'positive' else '>= 0'}, got {text!r}")
    return v


def _integer(text, low):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < low:
        raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}")
    return v


#: argparse types: every numeric flag is checked where it is read, and argparse names the flag.
def finite(text):
    return _number(text, "finite")


def positive(text):
    return _number(text, "positive")


def nonnegative(text):
    return _number(text, "nonnegative")


def nonnegative_or_inf(text):
    """A number >= 0, or inf (off)."""
    return math.inf if text.strip().lower() in ("inf", "infinity") else nonnegative(text)


def count(text):
    """An integer >= 1."""
    return _integer(text, 1)


def natural(text):
    """An integer >= 0."""
    return _integer(text, 0)


def add_set_option(p):
    p.add_argument(
        "--set", dest="gains", metavar="NAME=VALUE", nargs="+", action="extend", default=[],
        help="override gains (theta1 theta2 eta1 eta2 gamma1 gamma2 gamma10 gamma20 "
        "lambda1 lambda2 lambda3 Xi1 Xi2 Xi3, k1 beta alpha k_s for afontsm): --set a=1 b=2, or repeated",
    )


def add_out_option(p, *, required=True, what="output folder"):
    p.add_argument("--out", required=required, metavar="DIR",
                   help=f"{what}; it must be new, empty or hold this same run (see --force)")
    p.add_argument("--force", action="store_true",
                   help="take over an output folder that holds another command's or another run's outputs")


def parse_sets(items) -> dict:
    """['theta1=6', ...] → {'theta1': 6.0}; a malformed, non-finite or repeated item raises ValueError naming it."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--set expects NAME=VALUE, got {item!r}")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"--set {name}: value {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"--set {name}: value must be finite, got {value!r}")
        if name in out and out[name] != v:
            raise ValueError(f"--set {name} given twice ({out[name]:g} and {v:g})")
        out[name] = v
    return out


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


def add_problem_options(p, *, case_default=None):
    """--problem FILE, --case NAME (a shipped problem) and --param SECTION.KEY=VALUE (any key of SCHEMA)."""
    g = p.add_argument_group("problem (SPEC §10; flags override the file)")
    g.add_argument("--problem", metavar="FILE", help="problem file (.toml, or the .json a command printed)")
    g.add_argument("--case", choices=("paper1", "paper2"), default=None,
                   help=f"a shipped problem, examples/NAME.toml (default {case_default or 'paper2'})")
    g.add_argument("--param", metavar="SECTION.KEY=VALUE", nargs="+", action="extend", default=[],
                   help="set any key of the problem, VALUE a TOML value: actuation.torque_limit=300, "
                   "actuation.sample_period=1e-3, reference.kind='\"sinusoid\"', robot.m=[0.6,1.4]")


def load_problem_args(args, default_case="paper2", first=None):
    """The `Problem` of --problem or --case (one of them), then the changes ``first`` (a command's own
    flags that others depend on, e.g. --robot) together with the --param changes."""
    from afxntsm_jax import load_problem, paper_problem

    if args.problem is not None and args.case is not None:
        raise ValueError("give --problem FILE or --case NAME, not both")
    problem = load_problem(args.problem) if args.problem is not None else paper_problem(args.case or default_case)
    changes = dict(first or {}, **param_changes(args.param))
    return problem.replace(changes) if changes else problem


def param_changes(items) -> dict:
    """{"SECTION.KEY": value} of --param SECTION.KEY=VALUE items, VALUE a TOML value or a bare string."""
    changes = {}
    for item in items:
        name, sep, value = item.partition("=")
        sec, dot, key = name.strip().partition(".")
        if not sep or not dot or not key:
            raise ValueError(f"--param expects SECTION.KEY=VALUE, got {item!r}")
        try:
            v = tomllib.loads(f"x = {value}")["x"]
        except tomllib.TOMLDecodeError:
            v = value  # a bare string
        changes[f"{sec}.{key}"] = v
    return changes


def links_robot(links: int) -> dict:
    """The [robot] changes of --links N: the paper's closed-form arm for 2, the planar arm beyond."""
    return {"robot.model": "paper2dof" if links == 2 else "planar", "robot.links": links}


def problem_shape(args, default_case="paper2") -> tuple[str | None, bool]:
    """(model, digital) of the problem a command's flags describe (--problem or --case, --param,
    --links, --robot), read without JAX, so that the CLI can set XLA's flags by it before JAX starts
    (`duplicate_fusions_for`). model: [robot] model ("paper2dof", "planar", "urdf"; --links 2 the
    paper's arm, more the planar arm), None where --links and the problem disagree (the commands
    differ in which wins) or where the problem cannot be read (the command reports why); digital: a
    sample period or measurement noise in [actuation]."""
    if getattr(args, "robot", None):
        return "urdf", False
    try:
        doc = read_problem_file(getattr(args, "problem", None) or case_path(getattr(args, "case", None) or default_case))
        tables = {sec: dict(doc.get(sec, {})) for sec in ("robot", "actuation")}
        for key, v in param_changes(getattr(args, "param", None) or []).items():
            sec, _, name = key.partition(".")
            if sec in tables:
                tables[sec][name] = v
    except (OSError, ValueError, AttributeError, TypeError):
        return None, False
    robot, act = tables["robot"], tables["actuation"]
    digital = act.get("sample_period") is not None or act.get("noise_q") is not None
    model = robot.get("model", "paper2dof")
    joints = None if model == "urdf" else 2 if model == "paper2dof" else robot.get("links", 2)
    links = getattr(args, "links", None)
    if links is not None and links != joints:  # --links overrides a --case; a --problem or --param, in
        given = getattr(args, "problem", None) or getattr(args, "param", None)  # some commands only
        model = None if given else links_robot(links)["robot.model"]
    return model, digital
