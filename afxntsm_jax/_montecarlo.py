"""Monte Carlo runner: sampled scenarios × controllers, in resumable chunks (SPEC §4, issue 6).

Scenarios 0 … n − 1 are cut into chunks [k·c, (k + 1)·c) of ``chunk_size`` c
(independent of the device count). Each chunk runs through `simulate_batch`
(padded to a multiple of the local device count, so one compilation serves
every chunk; sharded over all local devices) and is saved atomically to
``out/chunks/CONTROLLER-KKKKKK.npz`` with its own identity (the run's hash, its
controller, seed and index range) and the checksum of its arrays. The output
folder records the run identity (``out/manifest.json``, `claim_folder`): a run
given the folder of the same run loads the chunks that match it and recomputes
any other (foreign, truncated or altered: said on stderr), so an interrupted run
resumes where it stopped and gives the same ``results.npz``. Under `jax.distributed` (several processes), process p runs
the chunks with task index ≡ p (mod P), then process 0 runs whatever is still
missing (in reverse order) and assembles the results; ``out`` must be a
directory shared by all processes.
"""

import dataclasses
import json
import os
import sys
import time
from typing import NamedTuple

import jax
import numpy as np

from ._batch import simulate_batch
from ._version import __version__
from ._io import MANIFEST, CorruptFileError, claim_folder, identity_hash, load_arrays, save_arrays, write_text
from ._metrics import Metrics
from ._presets import gain_names, gains, make_controller
from ._scenarios import ScenarioConfig, sample_inputs, scenario_systems
from ._simulate import OK, STATUS, SimOptions

#: Summary metrics besides the per-joint RMS (`summary_metrics`): name → scalar per trajectory from
#: `Metrics` (leading axis B), per-joint quantities reduced by the maximum over joints.
_REDUCED = {
    "post_fault_peak": lambda m: np.max(m.post_fault_peak, axis=1),
    "settling_time": lambda m: m.settling_time,
    "max_abs_u": lambda m: np.max(m.max_abs_u, axis=1),
    "energy": lambda m: m.energy,
    "chattering": lambda m: np.max(m.chattering, axis=1),
    "saturated_fraction": lambda m: np.max(m.saturated_fraction, axis=1),
}
#: Units of the summary metrics, for figures (rms_e<j>: rad).
UNITS = {"post_fault_peak": "rad", "settling_time": "s", "max_abs_u": "N·m", "energy": "N²·m²·s",
         "chattering": "N·m/s", "saturated_fraction": "of T"}


def summary_metrics(n: int) -> dict:
    """Summary metric name → scalar per trajectory of an n-joint arm: the RMS of e_j for every joint
    (rms_e1 … rms_en), then `_REDUCED`."""
    rms = {f"rms_e{j + 1}": (lambda m, j=j: m.rms[:, j]) for j in range(n)}
    return {**rms, **_REDUCED}


def _unit(metric: str) -> str:
    return "rad" if metric.startswith("rms_e") else UNITS[metric]


_FORMAT = 4
#: Files a run writes at the top of its output folder.
OUTPUT_FILES = ("results.npz", "results.parquet", "summary.json", "cdf.png", "hist.png")


class MonteCarloResult(NamedTuple):
    """Sampled inputs {name: (n, ...)}, and per controller: `Metrics` (NumPy, NaN where not ok) and status (n,)."""

    controllers: tuple
    inputs: dict
    metrics: dict
    status: dict
    summary: dict


def stats(x) -> dict:
    """mean, std (population), p5, p50, p95, max of the finite values of ``x``, and their count ``n``."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return dict(n=0, mean=None, std=None, p5=None, p50=None, p95=None, max=None)
    p5, p50, p95 = np.percentile(x, [5, 50, 95])
    return dict(n=int(x.size), mean=float(x.mean()), std=float(x.std()), p5=float(p5), p50=float(p50),
                p95=float(p95), max=float(x.max()))


def summarize(metrics: Metrics, status) -> dict:
    """{n, n_ok, n_failed, status_counts, metrics: {name: stats over ok runs}} for one controller.

    ``metrics.<name>.n`` counts the ok runs with a finite value: runs that never
    settle (settling_time = inf) or whose fault comes after T (post_fault_peak
    = NaN) are left out of that metric's statistics.
    """
    status = np.asarray(status)
    ok = status == OK
    return dict(
        n=int(status.size), n_ok=int(ok.sum()), n_failed=int((~ok).sum()),
        status_counts={name: int((status == i).sum()) for i, name in enumerate(STATUS)},
        metrics={k: stats(f(metrics)[ok]) for k, f in summary_metrics(np.shape(metrics.rms)[-1]).items()},
    )


def _controllers(names, overrides):
    """{name: controller with the paper's gains and those of ``overrides`` it has}."""
    ctrls = {name: make_controller(name) for name in names}
    used = set()
    for name, c in ctrls.items():
        mine = {k: v for k, v in overrides.items() if k in gain_names(c)}
        used |= set(mine)
        ctrls[name] = make_controller(name, **mine)
    unused = sorted(set(overrides) - used)
    if unused:
        raise ValueError(f"gain(s) {', '.join(unused)} belong to none of the controllers {', '.join(names)}")
    return ctrls


def _identity(config, n, seed, ctrls, opts, chunk_size, dtype, problem=None) -> dict:
    """Everything the results depend on (the run identity of the output folder and of every chunk)."""
    return dict(
        problem=None if problem is None else problem.to_dict(),
        n=n, seed=seed, chunk_size=chunk_size, links=config.n_joints, scenario=config.to_dict(),
        controllers={k: gains(c) for k, c in ctrls.items()}, options=dataclasses.asdict(opts),
        dtype=str(np.dtype(dtype)) if dtype is not None else str(np.dtype(float if jax.config.jax_enable_x64 else np.float32)),
        program=dict(afxntsm=__version__, jax=jax.__version__, chunk_format=_FORMAT),
    )


def _wait_for_manifest(out, run_id, timeout=600.0):
    """A worker process of a multi-process run waits until process 0 has claimed ``out`` for this run."""
    path, deadline = os.path.join(out, MANIFEST), time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with open(path, encoding="utf-8") as f:
                if json.load(f).get("run_id") == run_id:
                    return
        except (OSError, ValueError):
            pass
        time.sleep(0.1)
    raise ValueError(f"{path}: process 0 did not claim {out} for this run within {timeout:g} s")


def _load_chunk(path, size, expected):
    """(metrics, status) of a chunk file of this run and slice, or None (missing, or said why on stderr)."""
    if not os.path.lexists(path):
        return None
    try:
        z, _ = load_arrays(path, expected)
        metrics = Metrics(**{k: z[k] for k in Metrics._fields})
        status = z["status"]
        if status.shape != (size,) or any(np.shape(x)[:1] != (size,) for x in metrics):
            raise CorruptFileError(path, f"holds {status.shape} members, expected {size}")
    except (CorruptFileError, KeyError) as err:
        reason = err if isinstance(err, CorruptFileError) else f"{path}: has no array {err}"
        print(f"monte carlo: {reason}; recomputing it", file=sys.stderr)
        return None
    return metrics, status


def _run_chunk(inputs, sl, padded, controller, base, opts, dtype):
    """One chunk: inputs[sl] padded to ``padded`` members, through `simulate_batch` (one call, one shape)."""
    size = sl.stop - sl.start
    part = {k: v[sl] for k, v in inputs.items()}
    part = {k: np.concatenate([v, np.repeat(v[-1:], padded - size, axis=0)]) for k, v in part.items()}
    system, q0, dq0 = scenario_systems(part, controller, base)
    res = simulate_batch(system, q0, dq0, opts, system_axis=0, chunk_size=padded, dtype=dtype)
    return jax.tree_util.tree_map(lambda x: x[:size], (res.metrics, res.status))


def run_montecarlo(
    config: ScenarioConfig,
    n: int,
    seed: int,
    controllers=("afxntsm",),
    opts: SimOptions = SimOptions(),
    *,
    out=None,
    chunk_size: int = 1024,
    gains_override=None,
    base=None,
    problem=None,
    dtype=None,
    progress: bool = False,
    force: bool = False,
):
    """Runs n scenarios of ``seed`` for each controller; returns a `MonteCarloResult`.

    ``controllers``: names in `CONTROLLERS`, all run on the same scenarios, on the arm of
    ``config.n_joints`` joints (``base``, default as in `scenario_systems`; or ``problem``'s
    system, a `Problem`, which then is part of the run identity).
    ``gains_override`` ({name: value}) applies to every controller having that
    gain. ``out``: a directory for chunks (resume), ``results.npz`` and
    ``summary.json``; without it nothing is written and nothing resumes. ``out`` must be new,
    empty or hold this same run (then it resumes: every chunk file carries the run identity, its
    controller and index range and a checksum, and one that does not match is recomputed, said
    on stderr); ``force`` takes over a folder of another run or command.
    Under several JAX processes, only process 0 returns a result (others
    return None after their share of chunks).
    """
    t_start = time.perf_counter()
    names = tuple(controllers)
    if not names:
        raise ValueError("no controller given")
    if len(set(names)) != len(names):
        raise ValueError(f"controller listed twice in {', '.join(names)}")
    if not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    if problem is not None:
        if base is not None:
            raise ValueError("give base or problem, not both")
        base = problem.system()
    if base is not None and base.n != config.n_joints:
        raise ValueError(f"base has {base.n} joints but the scenario config is for {config.n_joints}")
    ctrls = _controllers(names, dict(gains_override or {}))
    inputs = sample_inputs(config, n, seed)
    cs = min(chunk_size, n)
    nd = jax.local_device_count()
    padded = -(-cs // nd) * nd
    bounds = [(k, slice(s, min(s + cs, n))) for k, s in enumerate(range(0, n, cs))]
    tasks = [(name, k, sl) for name in names for k, sl in bounds]
    pi, pc = jax.process_index(), jax.process_count()
    if pc > 1 and out is None:
        raise ValueError("a multi-process run needs an output directory shared by all processes")

    chunk_dir, run_id = None, None
    if out is not None:
        identity = _identity(config, n, seed, ctrls, opts, chunk_size, dtype, problem)
        run_id = identity_hash(identity)
        chunk_dir = os.path.join(out, "chunks")
        if pi == 0:
            claim_folder(out, "montecarlo", identity, force=force, files=OUTPUT_FILES, subfolders=("chunks",))
        else:
            _wait_for_manifest(out, run_id)
    path = lambda name, k: os.path.join(chunk_dir, f"{name}-{k:06d}.npz")  # noqa: E731

    def load(name, k, sl):
        expected = dict(run_id=run_id, controller=name, start=sl.start, stop=sl.stop, seed=seed)
        return _load_chunk(path(name, k), sl.stop - sl.start, expected)

    done = {}
    if chunk_dir is not None:
        for name, k, sl in tasks:
            got = load(name, k, sl)
            if got is not None:
                done[name, k] = got
    mine = [t for i, t in enumerate(tasks) if i % pc == pi and (t[0], t[1]) not in done]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        total = sum(sl.stop - sl.start for _, _, sl in tasks)
        initial = sum(sl.stop - sl.start for (name, k, sl) in tasks if (name, k) in done)
        bar = tqdm(total=total, initial=initial, desc="monte carlo", unit="traj", file=sys.stderr,
                   dynamic_ncols=True)

    def work(todo, skip_existing):
        for name, k, sl in todo:
            if skip_existing and (name, k) not in done:
                got = load(name, k, sl)
                if got is not None:
                    done[name, k] = got
                    continue
            if bar is not None:
                bar.set_postfix_str(f"{name} chunk {k + 1}/{len(bounds)}", refresh=False)
            res = _run_chunk(inputs, sl, padded, ctrls[name], base, opts, dtype)
            if chunk_dir is not None:
                metrics, status = res
                save_arrays(path(name, k), dict(status=status, **metrics._asdict()),
                            dict(run_id=run_id, controller=name, start=sl.start, stop=sl.stop, seed=seed))
            done[name, k] = res
            if bar is not None:
                bar.update(sl.stop - sl.start)

    work(mine, False)
    if pi != 0:
        if bar is not None:
            bar.close()
        return None
    work([t for t in reversed(tasks) if (t[0], t[1]) not in done], True)
    if bar is not None:
        bar.close()

    metrics, status = {}, {}
    for name in names:
        parts = [done[name, k] for k, _ in bounds]
        metrics[name] = Metrics(*(np.concatenate(xs, 0) for xs in zip(*(p[0] for p in parts))))
        status[name] = np.concatenate([p[1] for p in parts], 0)
    per = {name: summarize(metrics[name], status[name]) for name in names}
    if len(names) == 1:
        head = {k: per[names[0]][k] for k in ("n_ok", "n_failed", "status_counts", "metrics")}
    else:
        head = {k: {name: per[name][k] for name in names} for k in ("n_ok", "n_failed", "status_counts", "metrics")}
    summary = dict(
        n=n, seed=seed, links=config.n_joints, controllers=list(names), **head, chunk_size=cs,
        wall_s=time.perf_counter() - t_start, devices=jax.device_count(),
        platform=jax.devices()[0].platform, processes=pc,
    )
    result = MonteCarloResult(names, inputs, metrics, status, summary)
    if out is not None:
        save_results(result, out, run_id)
    return result


def table(result: MonteCarloResult, run_id=None):
    """The results as a DataFrame, one row per scenario × controller (`scenario_table`)."""
    from ._tables import scenario_table

    return scenario_table(result.inputs, result.metrics, result.status,
                          {"seed": result.summary["seed"], "run_id": run_id or ""})


def save_results(result: MonteCarloResult, out, run_id=None):
    """Writes ``out/results.npz`` (inputs as ``input.NAME``, metrics as ``CONTROLLER.FIELD``, status
    as ``CONTROLLER.status``), ``out/results.parquet`` (`table`) and ``out/summary.json``, atomically."""
    from ._tables import write_parquet

    arrays = dict(controllers=np.array(result.controllers), status_names=np.array(STATUS),
                  seed=np.int64(result.summary["seed"]), n=np.int64(result.summary["n"]))
    arrays.update({f"input.{k}": v for k, v in result.inputs.items()})
    for name in result.controllers:
        arrays.update({f"{name}.{k}": v for k, v in result.metrics[name]._asdict().items()})
        arrays[f"{name}.status"] = result.status[name]
    os.makedirs(out, exist_ok=True)
    save_arrays(os.path.join(out, "results.npz"), arrays)
    write_parquet(table(result, run_id), os.path.join(out, "results.parquet"))
    write_text(os.path.join(out, "summary.json"), json.dumps(result.summary, indent=2, allow_nan=False) + "\n")


def plot_distributions(result: MonteCarloResult, out) -> list:
    """Writes ``out/cdf.png`` (empirical CDFs) and ``out/hist.png`` (histograms) of `summary_metrics`
    over the ok runs, one curve per controller; returns the paths.

    Runs without a finite value (never settled, no fault within T) are left
    out, so a CDF ends at the fraction of runs that have one.
    """
    from .plotting import pyplot, save_figure

    plt = pyplot()
    names = result.controllers
    vals = {}
    metrics = summary_metrics(np.shape(result.metrics[names[0]].rms)[-1])
    for name in names:
        ok = result.status[name] == OK
        vals[name] = {k: np.asarray(f(result.metrics[name]), float)[ok] for k, f in metrics.items()}
    n = result.summary["n"]
    rows = -(-len(metrics) // 4)
    paths = []
    for kind in ("cdf", "hist"):
        fig, axes = plt.subplots(rows, 4, figsize=(18, 3.75 * rows), squeeze=False)
        for ax in axes.flat[len(metrics):]:
            ax.set_visible(False)
        for ax, metric in zip(axes.flat, metrics):
            finite = np.concatenate([v[metric][np.isfinite(v[metric])] for v in vals.values()])
            logx = finite.size > 0 and finite.min() > 0 and finite.max() / finite.min() > 30
            for name in names:
                x = vals[name][metric]
                x = np.sort(x[np.isfinite(x)])
                label = f"{name} ({x.size}/{n})"
                if kind == "cdf":
                    ax.step(x, np.arange(1, x.size + 1) / n, where="post", label=label, lw=1.4)
                elif finite.size:
                    lo, hi = finite.min(), finite.max()
                    bins = np.geomspace(lo, hi, 50) if logx else np.linspace(lo, hi if hi > lo else lo + 1, 50)
                    ax.hist(x, bins=bins, histtype="step", lw=1.4, label=label)
            if logx:
                ax.set_xscale("log")
            ax.set_xlabel(f"{metric} ({_unit(metric)})")
            ax.set_ylabel("fraction of runs ≤ x" if kind == "cdf" else "runs per bin")
            ax.set_title(metric)
            ax.grid(alpha=0.3)
            if finite.size:
                ax.legend(fontsize=8, loc="best")
            else:
                ax.text(0.5, 0.5, "no finite values\n(e.g. no fault within T)", ha="center", va="center",
                        transform=ax.transAxes, color="gray")
        what = "empirical CDFs" if kind == "cdf" else "histograms"
        fig.suptitle(f"Monte Carlo {what}: {n} scenarios, seed {result.summary['seed']}")
        fig.tight_layout()
        p = os.path.join(out, f"{kind}.png")
        save_figure(fig, p, dpi=110)
        paths.append(p)
    return paths
