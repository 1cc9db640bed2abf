"""The outer tuning loop: I/O only — progress, atomic checkpoints, exact resume, history, plots, evaluation.

Training: Case-2 closed loop (fault F = (0, 0.7 u2), abrupt; with ``links`` N > 2
the default N-link loop `afx.nlink_system`, fault on joint 2 alike) on a batch of
B scenarios (initial states spread around the default q(0), fault times spread),
by default the same B at every step (full-batch: the penalties then see the batch's
own energy, not a minibatch's noisy estimate of it); with ``pool`` > B, a fresh
minibatch of B from a pool at every step (drawn from the seed and the step).
The training setting is cheaper than the paper's (default T = 4 s, dt = 1e-3 s);
adam with a cosine-decayed learning rate (0.2 → 0.002 by default). The law trained
is the exact one by default (φ0 = φ1 = 0; its fractional powers with the surrogate
gradient δ of ``grad_floor``); φ0, φ1 > 0 train the smoothed sign s/(|s| + φ), φ
annealed from φ0 to φ1. The energy penalty is softer than the others (w_E = 10) and
its budget β_E = 0.97 leaves a margin for unseen scenarios. Evaluation: the exact
law (φ = 0) on a held-out batch drawn with another key, at the paper setting
(T = 10 s, dt = 1e-3 s), for the starting gains, the tuned gains and the
derivative-free baseline given the same number of simulated trajectories.

A checkpoint (``checkpoint.npz``: x_k, the optax state, k, the history and the
configuration) is written every ``checkpoint_every`` steps to a temporary file
then moved into place with `os.replace`, so a kill at any time leaves either the
previous or the next checkpoint. Batches are pure functions of the seed and the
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

from ._baseline import nelder_mead
from ._bijections import DEFAULT_TUNED, TUNED, GainSpace
from ._objective import Scenarios, Weights, calibrate, make_objective, minibatch, problem_scenarios
from ._tuner import Tuner, default_optimizer

CHECKPOINT = "checkpoint.npz"
#: Index of the first held-out scenario of a problem's draws (training uses 0 … pool − 1).
HELDOUT_START = 2**31
#: Files a run writes in its output folder.
OUTPUT_FILES = (CHECKPOINT, "history.json", "history.csv", "loss.png", "gains.png", "result.json", "heldout.parquet")


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Everything that defines a tuning run (a resumed run must have the same)."""

    controller: str = "afxntsm"
    gains: tuple = ()  # names of the tuned gains; () = DEFAULT_TUNED[controller]
    links: int = 2
    steps: int = 300
    batch: int = 16
    pool: int | None = None  # None: the B training scenarios at every step; > batch: minibatches from a pool
    seed: int = 0
    learning_rate: float = 0.2
    lr_final_fraction: float = 0.01
    max_grad_norm: float = 1.0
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
    weights: Weights = Weights(energy=10.0, energy_budget=0.97)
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
            p.gains_for(self.controller if self.controller in TUNED else "afxntsm",
                        shared="tune shares each gain over the joints")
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
        if not (isinstance(self.links, int) and self.links >= 2):
            raise ValueError(f"--links must be an integer >= 2, got {self.links!r}")
        for name in ("steps", "batch", "checkpoint_every", "heldout_batch", "seed"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < (0 if name == "seed" else 1):
                raise ValueError(f"{name} must be an integer >= {0 if name == 'seed' else 1}, got {v!r}")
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
        return d

    @classmethod
    def from_json(cls, d: dict) -> "TuneConfig":
        return cls(**{**d, "weights": Weights(**d["weights"]), "gains": tuple(d.get("gains", ()))})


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


class Setup:
    """The objects a run needs, rebuilt identically from a `TuneConfig`."""

    def __init__(self, cfg: TuneConfig):
        self.cfg = cfg
        problem = case2_problem(cfg) if cfg.problem is None else afx.Problem.from_dict(cfg.problem)
        controller = afx.make_controller(cfg.controller, **problem.gains_for(cfg.controller))
        self.system = eqx.tree_at(lambda s: s.controller, problem.system(), controller)
        names = tuple(cfg.gains) or DEFAULT_TUNED[cfg.controller]
        self.initial_gains = {k: v for k, v in afx.gains(controller).items() if k in names}
        self.space = GainSpace.from_gains(self.initial_gains, names)
        self.x0 = self.space.to_params(self.initial_gains)
        self.key = jax.random.PRNGKey(cfg.seed)
        draw = lambda size, start: problem_scenarios(problem.scenarios(), size, cfg.seed, controller,  # noqa: E731
                                                     self.system, start=start)
        pool, heldout = draw(cfg.pool or cfg.batch, 0), draw(cfg.heldout_batch, HELDOUT_START)
        train_opts = afx.SimOptions(t1=cfg.train_t1, dt=cfg.train_dt, divergence_bound=cfg.divergence_bound)
        self.objective = make_objective(self.system, self.space, train_opts, cfg.weights, cfg.outlier_factor,
                                        grad_floor=cfg.grad_floor)
        self.pool = calibrate(self.objective, self.x0, pool)
        #: The fixed batch of the derivative-free baseline (and of the reported training loss).
        self.train_batch = self.pool.take(jnp.arange(cfg.batch))
        self.heldout_raw = heldout
        optimizer = default_optimizer(cfg.learning_rate, cfg.max_grad_norm, cfg.steps, cfg.lr_final_fraction)
        self.tuner = Tuner(self.objective, optimizer, cfg.steps, cfg.phi0, cfg.phi1)

    def heldout(self):
        """(objective, calibrated batch) of the held-out evaluation."""
        opts = afx.SimOptions(t1=self.cfg.heldout_t1, dt=self.cfg.heldout_dt,
                              divergence_bound=self.cfg.divergence_bound)
        obj = make_objective(self.system, self.space, opts, self.cfg.weights, self.cfg.outlier_factor)
        return obj, calibrate(obj, self.x0, self.heldout_raw)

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
    """Writes x_k, the optax state (its leaves in tree order), the history and the configuration."""
    arrays = {f"x_{k}": np.asarray(v) for k, v in params.items()}
    arrays.update({f"state_{i}": np.asarray(v) for i, v in enumerate(jax.tree_util.tree_leaves(state))})
    save_arrays(os.path.join(out_dir, CHECKPOINT), arrays, dict(config=cfg.to_json(), history=history))


def read_checkpoint(path, cfg: TuneConfig) -> tuple[dict, list]:
    """(arrays, history) of a checkpoint of the run ``cfg``; ValueError naming the file (and the
    differing settings) if it is corrupt, of another run, or holds non-finite values."""
    arrays, meta = load_arrays(path)
    if not (isinstance(meta.get("config"), dict) and isinstance(meta.get("history"), list)):
        raise CorruptFileError(path, "not a tuning checkpoint (no config and history in its header)")
    config, want = meta["config"], cfg.to_json()
    diff = differing_keys(config, want)
    if diff:
        shown = "; ".join(f"{k} = {config.get(k)!r} there, {want.get(k)!r} now" for k in diff)
        raise ValueError(f"{path} was written by another tuning run ({shown}); resume with the same settings "
                         f"or use another --out")
    for name, x in arrays.items():
        if not np.all(np.isfinite(x)):
            raise CorruptFileError(path, f"holds non-finite values ({name}); it cannot be resumed")
    return arrays, meta["history"]


def load_checkpoint(path, setup: Setup):
    """(params, state, history) from a checkpoint of this configuration (see `read_checkpoint`)."""
    arrays, history = read_checkpoint(path, setup.cfg)
    treedef = jax.tree_util.tree_structure(setup.tuner.init(setup.x0))
    try:
        params = {k: jnp.asarray(arrays[f"x_{k}"]) for k in setup.space.names}
        state = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(arrays[f"state_{i}"])
                                                       for i in range(treedef.num_leaves)])
    except KeyError as err:
        raise CorruptFileError(path, f"not a checkpoint of this tuner (no array {err})") from None
    if not 0 <= int(state.step) <= setup.cfg.steps or len(history) != int(state.step):
        raise CorruptFileError(path, f"step {int(state.step)} with {len(history)} history rows")
    return params, state, history


def write_history(out_dir, history):
    write_text(os.path.join(out_dir, "history.json"), json.dumps(history, indent=1))
    if not history:
        return
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(history[0]))
    w.writeheader()
    w.writerows(history)
    write_text(os.path.join(out_dir, "history.csv"), buf.getvalue())


def _row(k, params, metrics, space):
    terms = np.asarray(metrics["terms"]).tolist()
    row = dict(step=k, loss=float(metrics["loss"]), rms_ratio=terms[0], energy_ratio=terms[1],
               peak_torque_ratio=terms[2], chattering_ratio=terms[3],
               fail_fraction=float(metrics["fail_fraction"]), grad_kept=float(metrics["grad_kept"]),
               skipped=int(metrics["skipped"]), grad_norm=float(metrics["grad_norm"]), phi=float(metrics["phi"]))
    row.update({k: float(v) for k, v in space.to_gains(params).items()})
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
    checkpointing into ``out_dir``; returns (x_K, history)."""
    cfg = setup.cfg
    os.makedirs(out_dir, exist_ok=True)
    if checkpoint is not None:
        params, state, history = load_checkpoint(checkpoint, setup)
    else:
        params, state, history = setup.x0, setup.tuner.init(setup.x0), []
    start = int(state.step)
    from tqdm.auto import tqdm

    bar = tqdm(total=cfg.steps, initial=start, desc="tuning", unit="step", file=sys.stderr, disable=not progress)
    for k in range(start, cfg.steps):
        new_params, state, metrics = setup.tuner.step(params, state, setup.batch(k))
        history.append(_row(k, params, metrics, setup.space))
        params = new_params
        bar.update(1)
        bar.set_postfix(loss=f"{history[-1]['loss']:.4f}", kept=f"{history[-1]['grad_kept']:.2f}",
                        skipped=sum(r["skipped"] for r in history))
        if (k + 1) % cfg.checkpoint_every == 0 or k + 1 == cfg.steps:
            save_checkpoint(out_dir, cfg, params, state, history)
            write_history(out_dir, history)
    bar.close()
    if start == cfg.steps:
        write_history(out_dir, history)
    return params, history


def _summary(objective, params, batch, evaluated=None):
    m, status = _metrics(objective, params, batch) if evaluated is None else evaluated
    ok = np.asarray(status) == 0
    mean = lambda x: float(np.mean(np.asarray(x)[ok])) if ok.any() else float("nan")  # noqa: E731
    return dict(
        rms_mean=mean(np.mean(m.rms, axis=-1)), energy_mean=mean(m.energy),
        peak_torque_mean=mean(np.mean(m.max_abs_u, axis=-1)), chattering_mean=mean(np.mean(m.chattering, axis=-1)),
        rms_per_joint=[mean(np.asarray(m.rms)[:, j]) for j in range(m.rms.shape[-1])],
        loss=float(_value(objective, params, batch)), n_failed=int((~ok).sum()),
    )


def derivative_free(setup: Setup, budget_trajectories: int):
    """Nelder–Mead on J (exact law, φ = 0) over a fixed batch of B pool scenarios, ⌊budget / B⌋ evaluations."""
    names = setup.space.names
    obj, batch = setup.objective, setup.train_batch
    to_params = lambda v: {k: jnp.asarray(v[i]) for i, k in enumerate(names)}  # noqa: E731
    f = lambda v: float(_value(obj, to_params(v), batch))  # noqa: E731
    x0 = np.array([float(setup.x0[k]) for k in names])
    res = nelder_mead(f, x0, max_evaluations=budget_trajectories // setup.cfg.batch)
    return to_params(res.x), res



def plot_loss(history, path, *, batch, df_history=None, final_exact=None):
    """J against simulated trajectories: the gradient tuner (J with φ_k) and Nelder–Mead (best so far, φ = 0).

    The J axis spans the bulk of the values; rare spikes above it (a step into a chattering
    region, undone by the next) are clipped, and their count is in the legend."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    steps = np.array([r["step"] for r in history])
    loss = np.array([r["loss"] for r in history])
    smoothed = any(r["phi"] > 0 for r in history)
    values = np.concatenate([loss, df_history or []])
    top = max(1.15 * values[0], np.quantile(values, 0.98)) if len(values) else 1.0
    n_clipped = int(np.sum(loss > top))
    label = "gradient (adam), J" + (" with annealed φ" if smoothed else ", exact law")
    label += f" ({n_clipped} spike{'s' * (n_clipped > 1)} above the axis)" if n_clipped else ""
    ax.plot((steps + 1) * batch, loss, lw=1.3, label=label)
    if final_exact is not None and len(history):
        ax.plot([(steps[-1] + 1) * batch], [final_exact], "o", color="C0", label="gradient, final, exact law (φ = 0)")
    if df_history:
        n = np.arange(1, len(df_history) + 1) * batch
        ax.plot(n, df_history, lw=1.3, color="C1", label="Nelder–Mead, best so far, exact law")
    ax.set_ylim(0.98 * values.min() if len(values) else 0.0, top)
    ax.set_xlabel("simulated trajectories")
    ax.set_ylabel("training objective J (dimensionless)")
    ax.set_title("Gain tuning: objective vs simulation budget")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def plot_gains(history, final_gains, initial_gains, path):
    """Every tuned gain divided by its starting value, against step (log scale)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    steps = [r["step"] for r in history] + [len(history)]
    for k in final_gains:
        ratio = [r[k] / initial_gains[k] for r in history] + [final_gains[k] / initial_gains[k]]
        ax.plot(steps, ratio, lw=1.2, label=k, ls="-" if k.startswith(("theta", "gamma")) else "--")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("gain / starting gain (dimensionless)")
    ax.set_title("Tuned gains relative to the paper's")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def tune(cfg: TuneConfig, out_dir, *, resume=False, progress=True, evaluate=True, force=False) -> dict:
    """Trains, then (``evaluate``) runs the baseline and the held-out evaluation; writes plots and result.json.

    ``out_dir`` is claimed for this configuration before any work (`claim_folder`: a folder of
    another command or run is refused unless ``force``)."""
    t_start = time.time()
    claim_folder(out_dir, "tune", cfg.to_json(), force=force, files=OUTPUT_FILES)
    checkpoint = checkpoint_to_resume(out_dir, resume=resume, force=force)
    if checkpoint is not None:
        read_checkpoint(checkpoint, cfg)  # a corrupt or foreign checkpoint fails before the set-up compiles
    setup = Setup(cfg)
    x, history = train(setup, out_dir, checkpoint=checkpoint, progress=progress)
    n_sim = cfg.steps * cfg.batch
    gains = lambda p: {k: float(v) for k, v in setup.space.to_gains(p).items()}  # noqa: E731
    result = dict(
        controller=cfg.controller,
        initial_gains=dict(setup.initial_gains), tuned_gains=gains(x),
        train_loss=[float(_value(setup.objective, setup.x0, setup.train_batch)),
                    float(_value(setup.objective, x, setup.train_batch))],
        n_simulations=n_sim, heldout=None, derivative_free=None,
    )
    df_history = None
    if evaluate:
        if progress:
            print(f"derivative-free baseline (Nelder–Mead, {n_sim} trajectories)...", file=sys.stderr)
        x_df, res = derivative_free(setup, n_sim)
        df_history = res.history
        result["derivative_free"] = dict(gains=gains(x_df), train_loss=res.value,
                                         n_evaluations=res.n_evaluations,
                                         n_simulations=res.n_evaluations * cfg.batch)
        if progress:
            print(f"held-out evaluation ({cfg.heldout_batch} scenarios, exact law, "
                  f"T = {cfg.heldout_t1:g} s, dt = {cfg.heldout_dt:g} s)...", file=sys.stderr)
        ho, ho_batch = setup.heldout()
        sets = dict(initial=setup.x0, tuned=x, derivative_free=x_df)
        evaluated = {name: jax.tree_util.tree_map(np.asarray, _metrics(ho, p, ho_batch)) for name, p in sets.items()}
        result["heldout"] = {name: _summary(ho, p, ho_batch, evaluated[name]) for name, p in sets.items()}
        inputs = {"q0": np.asarray(ho_batch.q0), "dq0": np.asarray(ho_batch.dq0), "fault_time": np.asarray(ho_batch.t_f)}
        afx.write_parquet(afx.scenario_table(inputs, {k: v[0] for k, v in evaluated.items()},
                                             {k: v[1] for k, v in evaluated.items()},
                                             {"run_id": afx.identity_hash(cfg.to_json())}),
                          os.path.join(out_dir, "heldout.parquet"))
    plot_loss(history, os.path.join(out_dir, "loss.png"), batch=cfg.batch, df_history=df_history,
              final_exact=result["train_loss"][1])
    plot_gains(history, result["tuned_gains"], setup.initial_gains, os.path.join(out_dir, "gains.png"))
    result["config"] = cfg.to_json()
    result["wall_time_s"] = time.time() - t_start
    write_text(os.path.join(out_dir, "result.json"), json.dumps(result, indent=2, allow_nan=True))
    return result
