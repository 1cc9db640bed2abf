"""The outer tuning loop: I/O only — progress, atomic checkpoints, exact resume, history, plots, evaluation.

Training: Case-2 closed loop (fault F = (0, 0.7 u2), abrupt; with ``links`` N > 2
the default N-link loop `afx.nlink_system`, fault on joint 2 alike) on a batch of
B scenarios (initial states spread around the default q(0), fault times spread),
by default the same B at every step (full-batch: the penalties then see the batch's
own energy, not a minibatch's noisy estimate of it); with ``pool`` > B, a fresh
minibatch of B from a pool at every step (drawn from the seed and the step).
The training setting is cheaper than the paper's (default T = 4 s, dt = 1e-3 s);
adam with a learning rate warmed up over 5 steps then cosine-decayed (0.2 → 0.002 by default), with step
rejection on the fixed batch (`tuning._tuner`; the result is then the last accepted iterate). The law trained
is the exact one by default (φ0 = φ1 = 0; its fractional powers with the surrogate
gradient δ of ``grad_floor``); φ0, φ1 > 0 train the smoothed sign s/(|s| + φ), φ
annealed from φ0 to φ1. The energy penalty is softer than the others (w_E = 10) and
its budget β_E = 0.97 leaves a margin for unseen scenarios; so does β_S = 0.9 for the time
saturated under a torque limit. The tuner rides that constraint, and on the UR5 problem
(B = 32, seed 5) β_S = 1 left 10 % more time saturated than the start on 256 unseen scenarios;
β_S = 0.9 left 5 % less, at 2.72× lower RMS instead of 2.80×. Evaluation: the exact
law (φ = 0) on a held-out batch drawn with another key, at the paper setting
(T = 10 s, dt = 1e-3 s), for the starting gains, the tuned gains and the
derivative-free baseline given the same number of simulated trajectories.

A checkpoint (``checkpoint.npz``: x_k and the `TunerState` (k, the optax state, the anchor, the step scale) serialised by
`equinox.tree_serialise_leaves`, the history and the configuration) is written every
``checkpoint_every`` steps to a temporary file then moved into place with `os.replace`, so a
kill at any time leaves either the previous or the next checkpoint. Batches are pure functions of the seed and the
step is deterministic, so a resumed run reproduces an uninterrupted one exactly.
"""

import csv
import dataclasses
import io
import json
import os
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import afxntsm_jax as afx
from afxntsm_jax import CorruptFileError, claim_folder, differing_keys, load_arrays, save_arrays, write_text
from afxntsm_jax._checks import is_finite_number
from afxntsm_jax.plotting import pyplot, save_figure

from ._baseline import BASELINES, cmaes, nelder_mead
from ._bijections import DEFAULT_TUNED, PER_JOINT, TUNED, GainSpace
from ._objective import OBJECTIVES, Scenarios, Weights, calibrate, make_objective, minibatch, problem_scenarios
from ._tuner import Tuner, default_optimizer, init_state

CHECKPOINT = "checkpoint.npz"
#: Index of the first held-out scenario of a problem's draws (training uses 0 … pool − 1).
HELDOUT_START = 2**31
#: Files a run writes in its output folder.
OUTPUT_FILES = (CHECKPOINT, "history.json", "history.csv", "loss.png", "gains.png", "result.json", "heldout.parquet",
                "tuned.json")


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Everything that defines a tuning run (a resumed run must have the same)."""

    controller: str = "afxntsm"
    gains: tuple = ()  # names of the tuned gains; () = DEFAULT_TUNED[controller]
    per_joint: tuple = ()  # tuned gains with one value per joint (and those the problem gives per joint)
    objective: str = "rms"  # the tracking term of J: rms | peak | cvar (`OBJECTIVES`)
    cvar_alpha: float = 0.9  # CVaR level α of objective cvar
    links: int = 2
    steps: int = 300
    batch: int = 16
    pool: int | None = None  # None: the B training scenarios at every step; > batch: minibatches from a pool
    seed: int = 0
    learning_rate: float = 0.2
    lr_final_fraction: float = 0.01
    warmup_steps: int = 5  # linear warm-up of the learning rate from learning_rate / (warmup_steps + 1)
    max_grad_norm: float = 1.0
    #: ρ of the step rejection (`tuning._tuner`): x_k with J > (1 + ρ) J(anchor) is undone and the step
    #: halved; inf: off. Only where J is comparable between steps (no pool, no φ annealing).
    step_rejection: float = 0.02
    phi0: float = 0.0
    phi1: float = 0.0
    train_t1: float = 4.0
    train_dt: float = 1e-3
    heldout_batch: int = 32
    heldout_t1: float = 10.0
    heldout_dt: float = 1e-3
    q0_spread: float = 0.25
    dq0_spread: float = 0.1
    t_f_min: float = 1.0
    t_f_max: float = 3.0
    checkpoint_every: int = 10
    weights: Weights = Weights(energy=10.0, chattering=30.0, energy_budget=0.97, saturation_budget=0.9,
                               saturation_z=2.0)
    outlier_factor: float = 10.0
    grad_floor: float = 1e-3
    divergence_bound: float = 1e3
    #: A resolved problem (`afx.Problem.to_dict`) whose system and ``[scenario.*]`` draws replace the
    #: Case-2 problem with the spreads above (`case2_problem`). Either way training uses scenarios
    #: 0 … P − 1 of ``seed``, the held-out set those from `HELDOUT_START` on (disjoint keys).
    problem: dict | None = None

    def __post_init__(self):
        if self.problem is not None:
            p = afx.Problem.from_dict(self.problem, where="problem")
            if p.n != self.links:
                raise ValueError(f"links = {self.links} but the problem has {p.n} joints")
            afx.check_sampling(p.system().actuation, self.train_dt)
            afx.check_sampling(p.system().actuation, self.heldout_dt)
        if self.controller not in TUNED:
            raise ValueError(f"--controller must be one of {', '.join(TUNED)}, got {self.controller!r}")
        unknown = [g for g in self.gains if g not in TUNED[self.controller]]
        if unknown:
            raise ValueError(f"--gains: {', '.join(unknown)} not tunable for {self.controller}; "
                             f"choose from {', '.join(TUNED[self.controller])}")
        tuned = self.gains or DEFAULT_TUNED[self.controller]
        for g in self.per_joint:
            if g not in PER_JOINT:
                raise ValueError(f"--per-joint: {g} cannot be per joint; choose from {', '.join(PER_JOINT)}")
            if g not in tuned:
                raise ValueError(f"--per-joint: {g} is not tuned (tuned: {', '.join(tuned)}); add it to --gains")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"--objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        if not (is_finite_number(self.cvar_alpha) and 0 <= self.cvar_alpha < 1):
            raise ValueError(f"--cvar-alpha must be in [0, 1), got {self.cvar_alpha!r}")
        if not (isinstance(self.links, int) and self.links >= 2):
            raise ValueError(f"--links must be an integer >= 2, got {self.links!r}")
        for name in ("steps", "batch", "checkpoint_every", "heldout_batch", "seed", "warmup_steps"):
            v, least = getattr(self, name), 0 if name in ("seed", "warmup_steps") else 1
            if not isinstance(v, int) or isinstance(v, bool) or v < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {v!r}")
        if self.pool is not None and not (isinstance(self.pool, int) and self.pool >= self.batch):
            raise ValueError(f"pool must be an integer >= batch = {self.batch}, got {self.pool!r}")
        positive = ("learning_rate", "train_t1", "train_dt", "heldout_t1", "heldout_dt", "outlier_factor",
                    "divergence_bound", "max_grad_norm")
        nonnegative = ("phi0", "phi1", "q0_spread", "dq0_spread", "grad_floor", "t_f_min", "t_f_max")
        for name in positive + nonnegative:
            v = getattr(self, name)
            if not is_finite_number(v) or (v <= 0 if name in positive else v < 0):
                raise ValueError(f"{name} must be a finite number {'> 0' if name in positive else '>= 0'}, got {v!r}")
        for name, v in self.weights._asdict().items():
            if not is_finite_number(v) or (v <= 0 if name.endswith("budget") else v < 0):
                raise ValueError(f"weights.{name} must be a finite number {'> 0' if name.endswith('budget') else '>= 0'}, "
                                 f"got {v!r}")
        if not (isinstance(self.step_rejection, (int, float)) and self.step_rejection >= 0):
            raise ValueError(f"step_rejection must be a number >= 0 (inf: off), got {self.step_rejection!r}")
        if not 0 <= self.lr_final_fraction <= 1:
            raise ValueError(f"lr_final_fraction must be in [0, 1], got {self.lr_final_fraction}")
        if not self.t_f_min <= self.t_f_max:
            raise ValueError(f"need t_f_min <= t_f_max, got {self.t_f_min}, {self.t_f_max}")
        afx.SimOptions(t1=self.train_t1, dt=self.train_dt)  # whole numbers of steps, named
        afx.SimOptions(t1=self.heldout_t1, dt=self.heldout_dt)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["weights"] = self.weights._asdict()
        d["gains"] = list(self.gains)
        d["per_joint"] = list(self.per_joint)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "TuneConfig":
        return cls(**{**d, "weights": Weights(**d["weights"]), "gains": tuple(d.get("gains", ())),
                      "per_joint": tuple(d.get("per_joint", ()))})


def case2_problem(cfg: TuneConfig) -> afx.Problem:
    """The default training problem: Case 2 (the ``links``-joint planar arm for links > 2, its fault on
    joint 2) with q(0) uniform in q0 ± ``q0_spread``, q̇(0) in ± ``dq0_spread`` and t_f in
    [``t_f_min``, ``t_f_max``]."""
    p = afx.paper_problem("paper2")
    if cfg.links != 2:
        p = p.replace({"robot.model": "planar", "robot.links": cfg.links})
    q0 = np.asarray(p.initial["q0"])
    uniform = lambda lo, hi: {"dist": "uniform", "low": np.atleast_1d(lo).tolist(),  # noqa: E731
                              "high": np.atleast_1d(hi).tolist()}
    return p.replace({"scenario": {"q0": uniform(q0 - cfg.q0_spread, q0 + cfg.q0_spread),
                                   "dq0": uniform(-cfg.dq0_spread, cfg.dq0_spread),
                                   "fault_time": {"dist": "uniform", "low": cfg.t_f_min, "high": cfg.t_f_max}}})


def _start(cfg: TuneConfig):
    """(problem, controller, gain space, x0, optimiser) of a run: everything but the simulations."""
    problem = case2_problem(cfg) if cfg.problem is None else afx.Problem.from_dict(cfg.problem)
    controller = afx.make_controller(cfg.controller, **problem.gains_for(cfg.controller))
    names = tuple(cfg.gains) or DEFAULT_TUNED[cfg.controller]
    initial = {k: v for k, v in afx.gains(controller).items() if k in names}
    space = GainSpace.from_gains(initial, names, per_joint=cfg.per_joint, n=problem.n)
    optimizer = default_optimizer(cfg.learning_rate, cfg.max_grad_norm, cfg.steps, cfg.lr_final_fraction,
                                  cfg.warmup_steps)
    return problem, controller, space, space.to_params(initial), optimizer


class Setup:
    """The objects a run needs, rebuilt identically from a `TuneConfig`."""

    def __init__(self, cfg: TuneConfig):
        self.cfg = cfg
        self.problem, self.controller, self.space, self.x0, optimizer = _start(cfg)
        problem, controller = self.problem, self.controller
        self.system = eqx.tree_at(lambda s: s.controller, problem.system(), controller)
        self.key = jax.random.PRNGKey(cfg.seed)
        draw = lambda size, start: problem_scenarios(problem.scenarios(), size, cfg.seed, controller,  # noqa: E731
                                                     self.system, start=start)
        pool, heldout = draw(cfg.pool or cfg.batch, 0), draw(cfg.heldout_batch, HELDOUT_START)
        train_opts = afx.SimOptions(t1=cfg.train_t1, dt=cfg.train_dt, divergence_bound=cfg.divergence_bound)
        self.objective = make_objective(self.system, self.space, train_opts, cfg.weights, cfg.outlier_factor,
                                        grad_floor=cfg.grad_floor, objective=cfg.objective, alpha=cfg.cvar_alpha)
        self.pool = calibrate(self.objective, self.x0, pool)
        t_f = np.asarray(self.pool.t_f)
        late = t_f[np.isfinite(t_f) & (t_f >= cfg.train_t1)]
        if late.size:
            print(f"tune: warning: {late.size} training fault time(s) at or after the training horizon "
                  f"T = {cfg.train_t1:g} s (up to {late.max():g} s): the tuner never sees their post-fault "
                  f"response; lengthen --train-t-final", file=sys.stderr)
        #: The fixed batch of the derivative-free baseline (and of the reported training loss).
        self.train_batch = self.pool.take(jnp.arange(cfg.batch))
        self.heldout_raw = heldout
        # Steps are rejected (`TuneConfig.step_rejection`) only where J is comparable between steps:
        # the same batch at every step and the exact law.
        comparable = cfg.pool in (None, cfg.batch) and cfg.phi0 == 0
        self.tuner = Tuner(self.objective, optimizer, cfg.steps, cfg.phi0, cfg.phi1,
                           cfg.step_rejection if comparable else float("inf"))

    @property
    def rejects(self) -> bool:
        """Whether steps are rejected: then the result is the last accepted iterate."""
        return self.tuner.rejection < float("inf")

    def heldout(self):
        """(objective, calibrated batch) of the held-out evaluation."""
        opts = afx.SimOptions(t1=self.cfg.heldout_t1, dt=self.cfg.heldout_dt,
                              divergence_bound=self.cfg.divergence_bound)
        obj = make_objective(self.system, self.space, opts, self.cfg.weights, self.cfg.outlier_factor,
                             objective=self.cfg.objective, alpha=self.cfg.cvar_alpha)
        return obj, calibrate(obj, self.x0, self.heldout_raw)

    def all_gains(self, params) -> dict:
        """Every gain of the controller (tuned or not) at ``params``: lists for per-joint gains."""
        tuned = {k: np.asarray(v).tolist() for k, v in self.space.to_gains(params).items()}
        return afx.gains(afx.set_gains(self.controller, **tuned))

    def tuned_problem(self, params) -> dict:
        """The training problem with the controller's gains at ``params`` (a problem file's dict)."""
        return self.problem.replace({"controller.name": self.cfg.controller,
                                     "controller.gains": self.all_gains(params)}).to_dict()

    def batch(self, k) -> Scenarios:
        """The batch of step k (a pure function of the seed and k)."""
        if self.cfg.pool in (None, self.cfg.batch):
            return self.train_batch
        return _minibatch(self.pool, jax.random.fold_in(jax.random.fold_in(self.key, 2), k), self.cfg.batch)


_minibatch = jax.jit(minibatch, static_argnums=2)


@eqx.filter_jit
def _value(objective, params, batch):
    return objective(params, batch, 0.0)[0]


@eqx.filter_jit
def _metrics(objective, params, batch):
    return objective.metrics(params, batch, 0.0)


def save_checkpoint(out_dir, cfg, params, state, history):
    """Writes (x_k, `TunerState`) serialised by `equinox.tree_serialise_leaves` (one byte array), the
    history and the configuration (`save_arrays`: atomic, checksummed, no pickle)."""
    buf = io.BytesIO()
    eqx.tree_serialise_leaves(buf, (params, state))
    save_arrays(os.path.join(out_dir, CHECKPOINT), {"tree": np.frombuffer(buf.getvalue(), np.uint8)},
                dict(config=cfg.to_json(), history=history))


def read_checkpoint(path, cfg: TuneConfig) -> tuple[dict, object, list]:
    """(params, state, history) of a checkpoint of the run ``cfg`` (no simulation is compiled);
    ValueError naming the file (and the differing settings) if it is corrupt, of another run, or
    holds non-finite values."""
    arrays, meta = load_arrays(path)
    if not (isinstance(meta.get("config"), dict) and isinstance(meta.get("history"), list)):
        raise CorruptFileError(path, "not a tuning checkpoint (no config and history in its header)")
    config, want = meta["config"], cfg.to_json()
    diff = differing_keys(config, want)
    if diff:
        shown = "; ".join(f"{k} = {config.get(k)!r} there, {want.get(k)!r} now" for k in diff)
        raise ValueError(f"{path} was written by another tuning run ({shown}); resume with the same settings "
                         f"or use another --out")
    if "tree" not in arrays:
        raise CorruptFileError(path, "holds no serialised tuner state (an earlier version's checkpoint?); start over "
                                     "with --force")
    *_, x0, optimizer = _start(cfg)
    like = (x0, init_state(optimizer, x0))
    try:
        params, state = eqx.tree_deserialise_leaves(io.BytesIO(arrays["tree"].tobytes()), like)
    except Exception as err:  # noqa: BLE001  (a foreign stream fails in NumPy's reader: any error)
        raise CorruptFileError(path, f"not a checkpoint of this tuner ({type(err).__name__})") from None
    for where, x in jax.tree_util.tree_leaves_with_path((params, state)):
        if not np.all(np.isfinite(np.asarray(x))):
            raise CorruptFileError(path, f"holds non-finite values ({_leaf_name(where)}); it cannot be resumed")
    history = meta["history"]
    if not 0 <= int(state.step) <= cfg.steps or len(history) != int(state.step):
        raise CorruptFileError(path, f"step {int(state.step)} with {len(history)} history rows")
    return params, state, history


def _leaf_name(path) -> str:
    """'x_theta1' for the parameters' leaf theta1, else the optimiser state's key path."""
    if path[0].idx == 0:
        return f"x_{path[1].key}"
    return "state" + jax.tree_util.keystr(path[1:])


def write_history(out_dir, history):
    write_text(os.path.join(out_dir, "history.json"), json.dumps(history, indent=1))
    if not history:
        return
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(history[0]))
    w.writeheader()
    w.writerows(history)
    write_text(os.path.join(out_dir, "history.csv"), buf.getvalue())


def flat_gains(gains: dict) -> dict:
    """{name: float} with a per-joint gain as name_1 … name_n (1-based joints)."""
    out = {}
    for k, v in gains.items():
        v = np.asarray(v, float)
        out.update({k: float(v)} if v.ndim == 0 else {f"{k}_{j + 1}": float(x) for j, x in enumerate(v)})
    return out


def _row(k, params, metrics, space, seconds):
    terms = np.asarray(metrics["terms"]).tolist()
    row = dict(step=k, loss=float(metrics["loss"]), tracking_ratio=terms[0], energy_ratio=terms[1],
               peak_torque_ratio=terms[2], chattering_ratio=terms[3], saturated_excess=terms[4],
               fail_fraction=float(metrics["fail_fraction"]), grad_kept=float(metrics["grad_kept"]),
               skipped=int(metrics["skipped"]), rejected=int(metrics["rejected"]),
               step_scale=float(metrics["step_scale"]), grad_norm=float(metrics["grad_norm"]), phi=float(metrics["phi"]),
               seconds=seconds)
    row.update(flat_gains(space.to_gains(params)))
    return row


def checkpoint_to_resume(out_dir, *, resume=False, force=False):
    """The checkpoint a run in ``out_dir`` starts from (None: step 0). An existing checkpoint needs
    ``resume`` (or ``force``, which starts over); ``resume`` without one says so on stderr."""
    ckpt = os.path.join(out_dir, CHECKPOINT)
    exists = os.path.lexists(ckpt)
    if exists and not resume:
        if force:
            return None
        raise FileExistsError(f"{ckpt} exists: pass --resume to continue it, --force to start over, "
                              f"or choose another --out")
    if resume and not exists:
        print(f"tune: --resume: no {CHECKPOINT} in {out_dir}; starting at step 0", file=sys.stderr)
    return ckpt if exists else None


def train(setup: Setup, out_dir, *, checkpoint=None, progress=True):
    """Runs the gradient tuner from step 0 or from ``checkpoint`` (see `checkpoint_to_resume`),
    checkpointing into ``out_dir``; returns (x, history): x the last accepted iterate where steps are
    rejected (`Setup.rejects`; its J is known), else x_K.

    History rows carry ``seconds``, the training wall time after the step, compilation excluded
    (the step is compiled by one discarded call first: it is pure, so the run is unchanged)."""
    cfg = setup.cfg
    os.makedirs(out_dir, exist_ok=True)
    if checkpoint is not None:
        params, state, history = read_checkpoint(checkpoint, cfg)
    else:
        params, state, history = setup.x0, setup.tuner.init(setup.x0), []
    start = int(state.step)
    from tqdm.auto import tqdm

    if start < cfg.steps:
        jax.block_until_ready(setup.tuner.step(params, state, setup.batch(start)))
    seconds = history[-1]["seconds"] if history else 0.0
    bar = tqdm(total=cfg.steps, initial=start, desc="tuning", unit="step", file=sys.stderr, disable=not progress)
    for k in range(start, cfg.steps):
        t = time.perf_counter()
        new_params, state, metrics = jax.block_until_ready(setup.tuner.step(params, state, setup.batch(k)))
        seconds += time.perf_counter() - t
        history.append(_row(k, params, metrics, setup.space, seconds))
        params = new_params
        bar.update(1)
        bar.set_postfix(loss=f"{history[-1]['loss']:.4f}", kept=f"{history[-1]['grad_kept']:.2f}",
                        skipped=sum(r["skipped"] for r in history), rejected=sum(r["rejected"] for r in history))
        if (k + 1) % cfg.checkpoint_every == 0 or k + 1 == cfg.steps:
            save_checkpoint(out_dir, cfg, params, state, history)
            write_history(out_dir, history)
    bar.close()
    if start == cfg.steps:
        write_history(out_dir, history)
    return (state.anchor.params if setup.rejects else params), history


def _summary(objective, params, batch, evaluated=None):
    m, status = _metrics(objective, params, batch) if evaluated is None else evaluated
    ok = np.asarray(status) == 0
    mean = lambda x: float(np.mean(np.asarray(x)[ok])) if ok.any() else float("nan")  # noqa: E731
    return dict(
        rms_mean=mean(np.mean(m.rms, axis=-1)), energy_mean=mean(m.energy),
        peak_torque_mean=mean(np.mean(m.max_abs_u, axis=-1)), chattering_mean=mean(np.mean(m.chattering, axis=-1)),
        post_fault_peak_mean=mean(np.mean(m.post_fault_peak, axis=-1)),
        saturated_mean=mean(np.mean(m.saturated_fraction, axis=-1)),
        rms_per_joint=[mean(np.asarray(m.rms)[:, j]) for j in range(m.rms.shape[-1])],
        loss=float(_value(objective, params, batch)), n_failed=int((~ok).sum()),
    )


def derivative_free(setup: Setup, method: str, budget_trajectories: int, *, max_seconds=np.inf, seed=None):
    """Baseline ``method`` (`BASELINES`) on J (exact law, φ = 0) over the fixed training batch of B
    scenarios, from the tuner's start: ⌊budget / B⌋ evaluations at most (and ``max_seconds``, compilation
    excluded). Returns (params, `BaselineResult`).

    CMA-ES evaluates its population member by member: one XLA program for the whole population
    (λ·B trajectories, vmapped) measured 4.4× slower on the UR5 problem (15.6 s against 3.5 s for
    λ = 14, B = 16, T = 2 s: the small-reduction kernels of issue 18), so the baseline gets the
    faster one."""
    from jax.flatten_util import ravel_pytree

    obj, batch = setup.objective, setup.train_batch
    x0, unravel = ravel_pytree(setup.x0)
    x0 = np.asarray(x0)
    evaluations = budget_trajectories // setup.cfg.batch
    f = lambda v: float(_value(obj, unravel(jnp.asarray(v)), batch))  # noqa: E731
    f(x0)  # compile
    if method == "nelder-mead":
        res = nelder_mead(f, x0, max_evaluations=evaluations, max_seconds=max_seconds)
    elif method == "cmaes":
        popsize = min(4 + int(3 * np.log(x0.size)), max(evaluations, 2))  # Hansen's λ, or what the budget allows
        res = cmaes(lambda X: [f(x) for x in X], x0, max_evaluations=evaluations, popsize=popsize,
                    max_seconds=max_seconds, seed=setup.cfg.seed if seed is None else seed)
    else:
        raise ValueError(f"unknown baseline {method!r}; choose from {', '.join(BASELINES)}")
    return unravel(jnp.asarray(res.x)), res



def plot_loss(history, path, *, batch, baselines=None, final_exact=None):
    """J against simulated trajectories (left) and training seconds (right): the gradient tuner
    (J with φ_k) and each derivative-free baseline (best so far, φ = 0).

    The J axis spans the bulk of the values; rare spikes above it (a step into a chattering
    region, undone by the next) are clipped, and their count is in the legend."""
    plt = pyplot()
    baselines = baselines or {}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    steps = np.array([r["step"] for r in history])
    loss = np.array([r["loss"] for r in history])
    seconds = np.array([r.get("seconds", np.nan) for r in history])
    smoothed = any(r["phi"] > 0 for r in history)
    values = np.concatenate([loss] + [np.asarray(res.history) for res in baselines.values()])
    values = values[np.isfinite(values)]
    top = max(1.15 * values[0], np.quantile(values, 0.98)) if len(values) else 1.0
    n_clipped = int(np.sum(loss > top))
    label = "gradient (adam), J" + (" with annealed φ" if smoothed else ", exact law")
    label += f" ({n_clipped} spike{'s' * (n_clipped > 1)} above the axis)" if n_clipped else ""
    for ax, x_tuner, xlabel in ((axes[0], (steps + 1) * batch, "simulated trajectories"),
                                (axes[1], seconds, "training wall time, s (compilation excluded)")):
        ax.plot(x_tuner, loss, lw=1.3, label=label)
        if final_exact is not None and len(history):
            ax.plot([x_tuner[-1]], [final_exact], "o", color="C0", label="gradient, final, exact law (φ = 0)")
        for i, (name, res) in enumerate(baselines.items()):
            x = (np.arange(1, len(res.history) + 1) * batch if ax is axes[0] else np.asarray(res.seconds))
            ax.plot(x, res.history, lw=1.3, color=f"C{i + 1}", label=f"{name}, best so far, exact law")
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(0.98 * values.min() if len(values) else 0.0, top)
    axes[0].set_ylabel("training objective J (dimensionless)")
    axes[0].legend(fontsize=8)
    fig.suptitle("Gain tuning: objective vs simulation budget and vs time")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def plot_gains(history, final_gains, initial_gains, path):
    """Every tuned gain divided by its starting value, against step (log scale)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    steps = [r["step"] for r in history] + [len(history)]
    final_gains, initial_gains = flat_gains(final_gains), flat_gains(initial_gains)
    for k in final_gains:
        ratio = [r[k] / initial_gains[k] for r in history] + [final_gains[k] / initial_gains[k]]
        ax.plot(steps, ratio, lw=1.2, label=k, ls="-" if k.startswith(("theta", "gamma")) else "--")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("gain / starting gain (dimensionless)")
    ax.set_title("Tuned gains relative to the paper's")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8 if len(final_gains) <= 16 else 6, loc="center left", bbox_to_anchor=(1.01, 0.5),
              ncol=1 + len(final_gains) // 20)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def tune(cfg: TuneConfig, out_dir, *, resume=False, progress=True, evaluate=True, force=False,
         baselines=BASELINES) -> dict:
    """Trains, then (``evaluate``) runs the ``baselines`` (`BASELINES`, each given the tuner's number of
    simulated trajectories) and the held-out evaluation; writes plots, result.json and tuned.json (the
    training problem with the tuned gains: a problem file).

    ``out_dir`` is claimed for this configuration before any work (`claim_folder`: a folder of
    another command or run is refused unless ``force``)."""
    unknown = [b for b in baselines if b not in BASELINES]
    if unknown:
        raise ValueError(f"--baselines: unknown {unknown[0]!r}; choose from {', '.join(BASELINES)}")
    t_start = time.time()
    claim_folder(out_dir, "tune", cfg.to_json(), force=force, files=OUTPUT_FILES)
    checkpoint = checkpoint_to_resume(out_dir, resume=resume, force=force)
    if checkpoint is not None:
        read_checkpoint(checkpoint, cfg)  # a corrupt or foreign checkpoint fails before the set-up compiles
    setup = Setup(cfg)
    x, history = train(setup, out_dir, checkpoint=checkpoint, progress=progress)
    n_sim = cfg.steps * cfg.batch
    result = dict(
        controller=cfg.controller, n_parameters=setup.space.size,
        initial_gains=afx.gains(setup.controller), tuned_gains=setup.all_gains(x),
        train_loss=[float(_value(setup.objective, setup.x0, setup.train_batch)),
                    float(_value(setup.objective, x, setup.train_batch))],
        n_simulations=n_sim, train_seconds=history[-1]["seconds"] if history else 0.0, heldout=None, baselines={},
    )
    runs = {}
    if evaluate:
        for name in baselines:
            if progress:
                print(f"baseline {name} ({n_sim} trajectories)...", file=sys.stderr)
            x_b, res = derivative_free(setup, name, n_sim)
            result["baselines"][name] = dict(
                gains=setup.all_gains(x_b), train_loss=res.value, n_evaluations=res.n_evaluations,
                n_simulations=res.n_evaluations * cfg.batch, train_seconds=res.seconds[-1] if res.seconds else 0.0,
                history=res.history, seconds=res.seconds)
            runs[name] = (x_b, res)
        if progress:
            print(f"held-out evaluation ({cfg.heldout_batch} scenarios, exact law, "
                  f"T = {cfg.heldout_t1:g} s, dt = {cfg.heldout_dt:g} s)...", file=sys.stderr)
        ho, ho_batch = setup.heldout()
        sets = dict(initial=(setup.x0, 0), tuned=(x, n_sim),
                    **{name: (p, res.n_evaluations * cfg.batch) for name, (p, res) in runs.items()})
        evaluated = {name: jax.tree_util.tree_map(np.asarray, _metrics(ho, p, ho_batch)) for name, (p, _) in sets.items()}
        result["heldout"] = {name: dict(_summary(ho, p, ho_batch, evaluated[name]), n_simulations=n)
                             for name, (p, n) in sets.items()}
        inputs = {"q0": np.asarray(ho_batch.q0), "dq0": np.asarray(ho_batch.dq0), "fault_time": np.asarray(ho_batch.t_f)}
        afx.write_parquet(afx.scenario_table(inputs, {k: v[0] for k, v in evaluated.items()},
                                             {k: v[1] for k, v in evaluated.items()},
                                             {"run_id": afx.identity_hash(cfg.to_json())}),
                          os.path.join(out_dir, "heldout.parquet"))
    plot_loss(history, os.path.join(out_dir, "loss.png"), batch=cfg.batch,
              baselines={k: r for k, (_, r) in runs.items()}, final_exact=result["train_loss"][1])
    plot_gains(history, setup.space.to_gains(x), setup.space.to_gains(setup.x0), os.path.join(out_dir, "gains.png"))
    write_text(os.path.join(out_dir, "tuned.json"), json.dumps(setup.tuned_problem(x), indent=2))
    result["config"] = cfg.to_json()
    result["wall_time_s"] = time.time() - t_start
    write_text(os.path.join(out_dir, "result.json"), json.dumps(result, indent=2, allow_nan=True))
    return result
