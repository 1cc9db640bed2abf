"""Empirical settling-time study against the fixed-time bounds (SPEC §5–§6, issue 4).

Batched closed-loop runs of the paper's arm over initial errors e0 spread log-uniformly in
‖e0‖_∞ (both signs, each joint alone and both together) and over several fault times of
the Case-2 fault F = (0, 0.7 u2) (abrupt), for FxNTSM and, for contrast, the finite-time
NTSM (the single-power half of the same gains). Initial states: q0 = q_d(0) + e0,
q̇0 = q̇_d(0), so ė(0) = 0 and s(0) = θ1 sig^{η1}(e0) + θ2 sig^{η2}(e0).

Measured per run (`afx.Metrics`): settling time (max_i |e_i| ≤ ε until T), reaching time
(‖s‖ ≤ ε_s until T) and the Assumption-1 margin min_t Ξ1 + Ξ2‖q‖ + Ξ3‖q̇‖² − ‖Ξ̃‖ (≥ 0 iff
Assumption 1, eq. 9, held on the whole grid). Compared with T1, T10 (eqs. 16, 29) and
T1_tight, T10_tight (`afx.tight_bound`).

Step size: the RK4 is stable at dt = 1e-3 s for every ‖e0‖_∞ ≤ 10 rad, but the discrete
sign(s) term makes s chatter with amplitude ≈ K·dt, K = Ξ1 + Ξ2‖q‖ + Ξ3‖q̇‖², and q̇ reaches
θ1|e0|^{η1} + θ2|e0|^{η2} ≈ 70 rad/s from 10 rad (K ≈ 10³). Runs are therefore grouped in
bands of ‖e0‖_∞ with their own dt (`StudyConfig.dt_bands`); see `afxntsm settling --help`.

Run: ``afxntsm settling --out DIR`` (or ``python -m experiments.settling --out DIR``).
"""

import dataclasses
import math
import os
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import afxntsm_jax as afx
from afxntsm_jax.plotting import pyplot, save_figure

#: Unit directions of e0 in the ∞-norm: each joint alone (both signs) and both together.
DIRECTIONS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """Design of the sweep. Times in s, angles in rad.

    ``dt_bands``: ((max ‖e0‖_∞, dt), ...) in increasing order: a run uses the dt of the
    first band that contains its ‖e0‖_∞; ``dt_scale`` multiplies every dt (0.5 = the
    halved-step check).
    """

    e0_min: float = 1e-3
    e0_max: float = 10.0
    per_decade: int = 3
    directions: tuple = DIRECTIONS
    fault_times: tuple = (math.inf, 0.0, 1.0, 2.0)
    fault_joint: int = 2
    fault_gain: float = 0.7
    t1: float = 5.0
    dt_bands: tuple = ((1.0, 1e-3), (10.0, 1e-4))
    dt_scale: float = 1.0
    epsilon: float = 1e-3
    epsilon_s: float = 1e-2
    chunk_size: int = 512
    dense_e0: tuple = (1e-3, 1e-2, 1e-1, 1.0, 10.0)
    dense_every: int = 10
    #: A resolved 2-joint problem (`afx.Problem.to_dict`): its arm, reference, disturbance, actuation
    #: and ``[scenario.*]`` draws; the grid above sets q(0), t_f and the fault. None: the paper's Case 2.
    problem: dict | None = None

    def __post_init__(self):
        if self.problem is not None and afx.Problem.from_dict(self.problem, where="problem").n != 2:
            raise ValueError("the settling study is for 2-joint problems (its initial errors are 2-vectors)")
        if not 0 < self.e0_min <= self.e0_max:
            raise ValueError(f"need 0 < e0_min <= e0_max, got {self.e0_min}, {self.e0_max}")
        if self.per_decade < 1:
            raise ValueError(f"per_decade must be >= 1, got {self.per_decade}")
        if not self.fault_times:
            raise ValueError("fault_times must not be empty")
        for t_f in self.fault_times:
            if not t_f >= 0:
                raise ValueError(f"fault times must be >= 0 (inf = no fault), got {t_f}")
        uppers = [b for b, _ in self.dt_bands]
        if uppers != sorted(uppers) or not self.dt_bands or self.e0_max > uppers[-1] * (1 + 1e-12):
            raise ValueError(f"dt_bands must be increasing and cover e0_max = {self.e0_max}, got {self.dt_bands}")
        if not self.dt_scale > 0:
            raise ValueError(f"dt_scale must be > 0, got {self.dt_scale}")

    def magnitudes(self) -> np.ndarray:
        """‖e0‖_∞ values, log-uniform from e0_min to e0_max, ``per_decade`` per decade."""
        decades = math.log10(self.e0_max / self.e0_min)
        n = max(1, round(decades * self.per_decade)) + 1 if decades > 0 else 1
        return np.geomspace(self.e0_min, self.e0_max, n)

    def dt_for(self, magnitude: float) -> float:
        for upper, dt in self.dt_bands:
            if magnitude <= upper * (1 + 1e-12):
                return dt * self.dt_scale
        raise ValueError(f"no dt band covers |e0| = {magnitude}")


def scenarios(cfg: StudyConfig) -> dict:
    """Flat arrays over runs: e0 (B, 2), magnitude (B,), t_f (B,), dt (B,)."""
    mags = cfg.magnitudes()
    dirs = np.asarray(cfg.directions, dtype=float)
    tfs = np.asarray(cfg.fault_times, dtype=float)
    M, D, F = np.meshgrid(np.arange(len(mags)), np.arange(len(dirs)), np.arange(len(tfs)), indexing="ij")
    M, D, F = M.ravel(), D.ravel(), F.ravel()
    return dict(e0=mags[M, None] * dirs[D], magnitude=mags[M], t_f=tfs[F],
                dt=np.array([cfg.dt_for(m) for m in mags])[M])


def problem(cfg: StudyConfig) -> afx.Problem:
    """The study's problem: ``cfg.problem``, or the paper's Case 2."""
    return afx.paper_problem("paper2") if cfg.problem is None else afx.Problem.from_dict(cfg.problem)


def _system(controller, cfg: StudyConfig, t_f, e0):
    """(batch of closed loops, q0, q̇0) of the grid runs: the problem's scenarios (`afx.sample_inputs`,
    `afx.scenario_systems`, as Monte Carlo draws them) with q0 = q_d(0) + e0, q̇0 = q̇_d(0) (so
    ė(0) = 0) and the fault F_j = gain · u_j of ``cfg`` at times t_f."""
    prob = problem(cfg)
    B = len(t_f)
    inputs = afx.sample_inputs(prob.scenarios(), B, prob.run["seed"])
    qd, dqd, _ = prob.reference_object()(jnp.asarray(0.0))
    inputs.update(q0=np.asarray(qd) + e0, dq0=np.broadcast_to(np.asarray(dqd), e0.shape).copy(),
                  fault_time=np.asarray(t_f, float), fault_joint=np.full(B, cfg.fault_joint),
                  fault_gain=np.full(B, cfg.fault_gain), fault_bias=np.zeros(B), fault_zeta=np.full(B, np.inf))
    return afx.scenario_systems(inputs, controller, prob.system())


def _opts(cfg, dt):
    return afx.SimOptions(t1=cfg.t1, dt=float(dt), epsilon=cfg.epsilon, epsilon_s=cfg.epsilon_s)


def run_sweep(controller, cfg: StudyConfig, *, progress=False) -> dict:
    """Simulates every scenario with ``controller`` (one batch per dt band).

    Returns the scenario arrays plus settling, reaching, margin (Assumption-1 margin) and
    status per run; metrics of failed runs are NaN.
    """
    sc = scenarios(cfg)
    B = len(sc["t_f"])
    out = dict(sc, settling=np.full(B, np.nan), reaching=np.full(B, np.nan),
               margin=np.full(B, np.nan), status=np.zeros(B, dtype=int))
    for dt in np.unique(sc["dt"]):
        idx = np.flatnonzero(sc["dt"] == dt)
        system, q0, dq0 = _system(controller, cfg, sc["t_f"][idx], sc["e0"][idx])
        if progress:
            print(f"  {type(controller).__name__}: {len(idx)} runs at dt = {dt:g} s", file=sys.stderr)
        res = afx.simulate_batch(system, q0, dq0, _opts(cfg, dt), system_axis=0,
                                 chunk_size=cfg.chunk_size, progress=progress)
        out["settling"][idx] = res.metrics.settling_time
        out["reaching"][idx] = res.metrics.reaching_time
        out["margin"][idx] = res.metrics.assumption1_margin
        out["status"][idx] = res.status
    return out


@eqx.filter_jit
def _dense_margins(system, q0, dq0, opts):
    def one(s, a, b):
        return afx.rollout(s, a, b, opts, dense=True)[2].outputs.a1_margin

    return jax.vmap(one)(system, q0, dq0)


def margin_traces(controller, cfg: StudyConfig, fault_time: float) -> list:
    """Assumption-1 margin over time for e0 = m·(1, 1), m in ``cfg.dense_e0`` (those inside
    [e0_min, e0_max]; e0_min and e0_max if none is).

    All traces use one step, the smallest dt of their bands: after a fault the sampled
    margin depends on the step (the chattering of u enters Ξ̃ through F = 0.7 u2), so
    curves at different steps would not be comparable. Returns (dt, [(m, t (K,),
    margin (K,))]), the margin reduced to its minimum over blocks of ``cfg.dense_every``
    ms (no excursion below 0 is lost).
    """
    mags = np.asarray([m for m in cfg.dense_e0 if cfg.e0_min <= m <= cfg.e0_max]
                      or sorted({cfg.e0_min, cfg.e0_max}), dtype=float)
    dt = min(cfg.dt_for(m) for m in mags)
    system, q0, dq0 = _system(controller, cfg, np.full(len(mags), fault_time), mags[:, None] * np.ones(2))
    margin = np.asarray(_dense_margins(system, jnp.asarray(q0), jnp.asarray(dq0), _opts(cfg, dt)))
    t = np.arange(margin.shape[1]) * dt
    k = max(1, int(round(cfg.dense_every * 1e-3 / dt)))
    n = (margin.shape[1] // k) * k
    return dt, [(float(m), t[:n:k], row[:n].reshape(-1, k).min(axis=1)) for m, row in zip(mags, margin)]


def summarize(res: dict, cfg: StudyConfig, bounds: dict | None, reference_T10: float) -> dict:
    """The settling.json entry of one controller.

    ``bounds`` holds T1, T10, T1_tight, T10_tight (None for the finite-time NTSM, which has
    none); ``violations`` counts runs where Assumption 1 held throughout and the settling
    time exceeded T10 (``reference_T10``: the FxNTSM's T10 for both controllers).
    """
    ok = res["status"] == 0
    held = ok & (res["margin"] >= 0)
    settle, reach = res["settling"], res["reaching"]
    T10 = reference_T10
    T10_tight = bounds["T10_tight"] if bounds else None

    def mx(x, mask):
        return float(np.max(x[mask])) if np.any(mask) else None

    no_fault = ~np.isfinite(res["t_f"])
    out = {
        "n_runs": int(len(settle)),
        "epsilon": cfg.epsilon,
        "max_settling": mx(settle, ok),
        "max_reaching": mx(reach, ok),
        "T1": bounds["T1"] if bounds else None,
        "T10": bounds["T10"] if bounds else None,
        "T1_tight": bounds["T1_tight"] if bounds else None,
        "T10_tight": T10_tight,
        "assumption1_held": int(held.sum()),
        "violations": int(np.sum(held & (settle > T10))),
        "violations_against": f"T10 = {T10:.6g} s of the FxNTSM gains",
        "n_failed": int(np.sum(~ok)),
        "n_not_settled": int(np.sum(ok & ~np.isfinite(settle))),
        "exceeded_T10_any": int(np.sum(ok & (settle > T10))),
        "max_settling_held": mx(settle, held),
        "max_reaching_held": mx(reach, held),
        "max_e0_held_no_fault": mx(res["magnitude"], held & no_fault),
        "min_margin": float(np.min(res["margin"][ok])) if np.any(ok) else None,
        "assumption1_held_by_fault_time": {
            ("none" if not np.isfinite(t) else f"{t:g}"): int(np.sum(held & (res["t_f"] == t)))
            for t in np.unique(res["t_f"])
        },
    }
    if T10_tight is not None:
        out["violations_tight"] = int(np.sum(held & (settle > T10_tight)))
        ms = out["max_settling"]
        out["max_settling_over_T10"] = ms / T10 if ms is not None else None
        out["max_settling_over_T10_tight"] = ms / T10_tight if ms is not None else None
    return out



def plot_settling(fx: dict, nt: dict, bounds: dict, controller, cfg: StudyConfig, path):
    """Settling and reaching time against ‖e0‖_∞ (log axis) with the bound lines, plus the
    exact sliding-phase laws (`afx.scalar_settling_time`, `afx.finite_time_settling`) to 1e6 rad."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(17, 5.2))
    # (label, results, colour, marker, x offset factor: the two controllers side by side)
    styles = (("FxNTSM", fx, "tab:blue", "o", 1 / 1.08), ("NTSM (finite-time)", nt, "tab:orange", "s", 1.08))
    for ax, key, title in ((axes[0], "settling", f"settling time (max$_i$|e$_i$| ≤ {cfg.epsilon:g} rad)"),
                           (axes[1], "reaching", f"reaching time (‖s‖ ≤ {cfg.epsilon_s:g})")):
        for label, r, color, marker, shift in styles:
            ok = r["status"] == 0
            held = ok & (r["margin"] >= 0)
            x, y = r["magnitude"] * shift, r[key]
            ax.scatter(x[held], y[held], s=28, color=color, marker=marker, label=f"{label}, Assumption 1 held")
            ax.scatter(x[ok & ~held], y[ok & ~held], s=28, facecolors="none", edgecolors=color,
                       marker=marker, label=f"{label}, Assumption 1 violated")
        ax.set_xscale("log")
        ax.set_xlabel("initial error ‖e(0)‖$_\\infty$ (rad; FxNTSM / NTSM markers offset ∓8%)")
        ax.set_ylabel(f"{key} time (s)")
        ax.set_title(title)
        ax.grid(alpha=0.3, which="both")
    lines0 = (("T10 (eq. 29)", bounds["T10"], "k", "-"), ("T1 (eq. 16)", bounds["T1"], "k", "--"),
              ("T10_tight", bounds["T10_tight"], "tab:red", "-"), ("T1_tight", bounds["T1_tight"], "tab:red", "--"))
    for label, v, c, ls in lines0:
        axes[0].axhline(v, color=c, ls=ls, lw=1.2, label=f"{label} = {v:.3f} s")
    for label, v, c, ls in (("T2 (eq. 28)", bounds["T2"], "k", "--"), ("T2_tight", bounds["T2_tight"], "tab:red", "--")):
        axes[1].axhline(v, color=c, ls=ls, lw=1.2, label=f"{label} = {v:.3f} s")
    axes[0].set_ylim(0, 1.12 * bounds["T10"])
    axes[1].set_yscale("log")
    axes[0].legend(fontsize=7.5, loc="upper left")
    axes[1].legend(fontsize=7.5, loc="upper left")

    # Exact settling time of the sliding-phase laws (ė = −θ1 sig^η1(e) [− θ2 sig^η2(e)]) to ε.
    # One curve per distinct law of the joints (one with shared gains).
    c = controller
    per = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, float)) for v in (c.theta1, c.eta1, c.theta2, c.eta2)))
    laws = {}
    for j, law in enumerate(zip(*(p.tolist() for p in per))):
        laws.setdefault(law, []).append(j + 1)
    x = np.geomspace(max(cfg.epsilon, cfg.e0_min), 1e6, 300)
    ax = axes[2]
    ntt_max = 0.0
    for i, ((th1, e1, th2, e2), joints) in enumerate(laws.items()):
        fxt = np.asarray(afx.scalar_settling_time(th1, e1, th2, e2, x) - afx.scalar_settling_time(th1, e1, th2, e2, cfg.epsilon))
        ntt = np.asarray(afx.finite_time_settling(th1, e1, x) - afx.finite_time_settling(th1, e1, cfg.epsilon))
        which = f", joint {', '.join(map(str, joints))}" if len(laws) > 1 else ""
        ax.plot(x, fxt, color="tab:blue", ls=("-", "-.", ":")[i % 3],
                label=f"FxNTSM surface{which} (→ T1_tight − T(ε) as |e(0)| → ∞)")
        ax.plot(x, ntt, color="tab:orange", ls=("-", "-.", ":")[i % 3], label=f"NTSM surface{which} (θ2 = 0: unbounded)")
        ntt_max = max(ntt_max, float(ntt[np.searchsorted(x, 1e4)]))
    ax.axhline(bounds["T1_tight"], color="tab:red", ls="--", lw=1.2, label=f"T1_tight = {bounds['T1_tight']:.3f} s")
    ax.axhline(bounds["T1"], color="k", ls="--", lw=1.2, label=f"T1 (eq. 16) = {bounds['T1']:.3f} s")
    ax.axvspan(cfg.e0_min, cfg.e0_max, color="0.9", label="range simulated on the arm")
    ax.set_xscale("log")
    ax.set_ylim(0, max(1.1 * bounds["T1"], 1.05 * ntt_max))
    ax.set_xlabel("initial error |e(0)| (rad)")
    ax.set_ylabel("time from e(0) to |e| ≤ ε on s = 0 (s)")
    ax.set_title("exact sliding-phase law (scalar, per joint)")
    ax.legend(fontsize=7.5, loc="upper left")
    ax.grid(alpha=0.3, which="both")
    fig.suptitle(f"Empirical settling of the 2-DOF arm: {len(fx['t_f'])} runs per controller, horizon {cfg.t1:g} s, "
                 f"fault F = (0, {cfg.fault_gain:g} u{cfg.fault_joint}) at t_f ∈ "
                 f"{{{', '.join('none' if not np.isfinite(t) else f'{t:g}' for t in cfg.fault_times)}}} s")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def plot_margin(panels: list, cfg: StudyConfig, path):
    """Assumption-1 margin Ξ1 + Ξ2‖q‖ + Ξ3‖q̇‖² − ‖Ξ̃‖ over time (symlog), one panel per fault time."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 5), squeeze=False, sharey=True)
    cmap = plt.get_cmap("viridis")
    for ax, (title, t_f, (dt, traces)) in zip(axes[0], panels):
        for i, (m, t, margin) in enumerate(traces):
            ax.plot(t, margin, color=cmap(i / max(1, len(traces) - 1)), lw=1.1, label=f"e(0) = {m:g}·(1, 1) rad")
        ax.axhline(0, color="k", lw=1)
        if np.isfinite(t_f):
            ax.axvline(t_f, color="gray", ls=":", lw=1.2, label=f"fault at t_f = {t_f:g} s")
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_xlabel("time (s)")
        ax.set_title(f"{title} (RK4, dt = {dt:g} s)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8, loc="lower right")
    axes[0, 0].set_ylabel("Assumption-1 margin Ξ1 + Ξ2‖q‖ + Ξ3‖q̇‖² − ‖Ξ̃‖ (rad/s²)")
    fig.suptitle(f"FxNTSM: Assumption 1 (eq. 9) holds where the margin is ≥ 0 "
                 f"(minimum over each {cfg.dense_every:g} ms shown)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def _bounds_floats(controller) -> dict:
    return {k: float(v) for k, v in afx.fixed_time_bounds(controller).items()}


def controllers(gains: dict | None = None):
    """(FxNTSM, NTSM): paper gains with ``gains`` overrides; the NTSM takes those it shares."""
    gains = dict(gains or {})
    fx = afx.make_controller("fxntsm", **gains)
    nt_names = set(afx.gain_names(afx.make_controller("ntsm")))
    nt = afx.make_controller("ntsm", **{k: v for k, v in gains.items() if k in nt_names})
    return fx, nt


#: Files `run_study` writes.
OUTPUT_FILES = ("settling.png", "assumption1_margin.png", "settling.json", "settling.npz", "settling.parquet")


def run_study(out_dir, cfg: StudyConfig = StudyConfig(), gains: dict | None = None, *,
              check_dt: bool = False, progress: bool = False, force: bool = False) -> dict:
    """The whole study: sweeps, summary, settling.json, settling.npz and the two figures.

    ``check_dt`` reruns both sweeps at half the step and reports how much the results move.
    ``out_dir`` is claimed first (`afx.claim_folder`, ``force`` to take over another run's folder).
    """
    t_start = time.time()
    fx_ctrl, nt_ctrl = controllers(gains)
    identity = dict(study=dataclasses.asdict(cfg), gains=afx.gains(fx_ctrl), check_dt=check_dt)
    afx.claim_folder(out_dir, "settling", identity, force=force, files=OUTPUT_FILES)
    bounds = _bounds_floats(fx_ctrl)
    fx = run_sweep(fx_ctrl, cfg, progress=progress)
    nt = run_sweep(nt_ctrl, cfg, progress=progress)
    summary = summarize(fx, cfg, bounds, bounds["T10"])
    summary["ntsm"] = summarize(nt, cfg, None, bounds["T10"])
    summary.update(
        T2=bounds["T2"], T2_tight=bounds["T2_tight"], gains=afx.gains(fx_ctrl), ntsm_gains=afx.gains(nt_ctrl),
        t_final=cfg.t1, epsilon_s=cfg.epsilon_s, dt_bands=[[b, dt * cfg.dt_scale] for b, dt in cfg.dt_bands],
        fault={"joint": cfg.fault_joint, "gain": cfg.fault_gain,
               "times": ["none" if not np.isfinite(t) else t for t in cfg.fault_times]},
        magnitudes=cfg.magnitudes().tolist(), n_directions=len(cfg.directions),
    )
    halved = {}
    if check_dt:
        half = dataclasses.replace(cfg, dt_scale=cfg.dt_scale / 2)
        halved = {"fxntsm": run_sweep(fx_ctrl, half, progress=progress),
                  "ntsm": run_sweep(nt_ctrl, half, progress=progress)}
        summary["dt_check"] = {"fxntsm": _dt_change(fx, halved["fxntsm"]), "ntsm": _dt_change(nt, halved["ntsm"])}
    traces = [("no fault", math.inf, margin_traces(fx_ctrl, cfg, math.inf))]
    t_fault = max((t for t in cfg.fault_times if np.isfinite(t)), default=None)
    if t_fault is not None:
        traces.append((f"fault F = (0, {cfg.fault_gain:g} u{cfg.fault_joint}) at t_f = {t_fault:g} s",
                       t_fault, margin_traces(fx_ctrl, cfg, t_fault)))
    files = {k: os.path.join(out_dir, v) for k, v in
             (("settling_png", "settling.png"), ("margin_png", "assumption1_margin.png"),
              ("json", "settling.json"), ("npz", "settling.npz"))}
    plot_settling(fx, nt, bounds, fx_ctrl, cfg, files["settling_png"])
    plot_margin(traces, cfg, files["margin_png"])
    arrays = {f"{name}_{k}": v for name, r in (("fxntsm", fx), ("ntsm", nt)) for k, v in r.items()}
    arrays.update({f"half_dt_{name}_{k}": v for name, r in halved.items() for k, v in r.items()})
    afx.save_arrays(files["npz"], arrays)
    files["parquet"] = os.path.join(out_dir, "settling.parquet")
    afx.write_parquet(table(fx, nt, identity), files["parquet"])
    summary["files"] = files
    summary["wall_s"] = time.time() - t_start
    afx.write_json(files["json"], summary)
    return summary


def table(fx: dict, nt: dict, identity: dict):
    """One row per run × controller: e0, |e0|, t_f, dt, settling and reaching time, Assumption-1 margin,
    status, and the run identity (`afx.scenario_table`)."""
    inputs = {k: fx[k] for k in ("e0", "magnitude", "t_f", "dt")}
    metrics = {name: {"settling_time": r["settling"], "reaching_time": r["reaching"],
                      "assumption1_margin": r["margin"]} for name, r in (("fxntsm", fx), ("ntsm", nt))}
    return afx.scenario_table(inputs, metrics, {"fxntsm": fx["status"], "ntsm": nt["status"]},
                              {"run_id": afx.identity_hash(identity)})


def _dt_change(a: dict, b: dict) -> dict:
    """How much per-run results move between two sweeps (same scenarios, other dt)."""
    ok = (a["status"] == 0) & (b["status"] == 0)

    def dmax(key, sel=True):
        x, y = a[key][ok & sel], b[key][ok & sel]
        both = np.isfinite(x) & np.isfinite(y)
        return float(np.max(np.abs(x[both] - y[both]))) if np.any(both) else None

    held_a, held_b = ok & (a["margin"] >= 0), ok & (b["margin"] >= 0)

    def dmax_sel(sel):
        return {f"max_abs_change_{k}": dmax(k, sel) for k in ("settling", "reaching")}

    return {
        "by_dt": {f"{dt:g}": dmax_sel(a["dt"] == dt) for dt in np.unique(a["dt"])},
        "by_fault_time": {("none" if not np.isfinite(t) else f"{t:g}"): dmax_sel(a["t_f"] == t)
                          for t in np.unique(a["t_f"])},
        "dt_scale_halved": True,
        "max_abs_change_settling": dmax("settling"),
        "max_abs_change_reaching": dmax("reaching"),
        "max_abs_change_margin": dmax("margin"),
        "settled_status_changed": int(np.sum(np.isfinite(a["settling"][ok]) != np.isfinite(b["settling"][ok]))),
        "assumption1_verdict_changed": int(np.sum(held_a != held_b)),
        "max_settling": [float(np.max(a["settling"][ok])), float(np.max(b["settling"][ok]))],
        "max_reaching": [float(np.max(a["reaching"][ok])), float(np.max(b["reaching"][ok]))],
    }


if __name__ == "__main__":
    from afxntsm_jax.cli import main

    sys.exit(main(["settling", *sys.argv[1:]]))
