"""Monte Carlo sampler and runner (issue 6): determinism, chunk/device invariance, resume after a kill."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import afxntsm_jax as afx
from afxntsm_jax import cli
from afxntsm_jax._scenarios import ScenarioConfig, parse_sample_flag, sample_inputs, scenario_systems

from conftest import assert_allclose

#: Every parameter sampled, all faults within the short horizon.
TOML = """
[scenario.q0]
dist = "uniform"
low = [0.5, 1.0]
high = [1.5, 2.0]
[scenario.dq0]
dist = "normal"
mean = 0.0
std = 0.2
low = -0.5
high = 0.5
[scenario.fault_time]
dist = "uniform"
low = 0.2
high = 0.8
[scenario.fault_joint]
dist = "choice"
values = [1, 2]
[scenario.fault_gain]
dist = "uniform"
low = -0.5
high = 0.9
[scenario.fault_bias]
dist = "normal"
mean = 0.0
std = 0.5
[scenario.fault_zeta]
dist = "choice"
values = [inf, 10.0]
[scenario.mass_ratio]
dist = "normal"
mean = 1.25
std = 0.1
low = 0.8
high = 1.7
[scenario.disturbance]
dist = "uniform"
low = 0.0
high = 2.0
"""
N, SEED, CHUNK = 60, 3, 5
OPTS = afx.SimOptions(t1=1.0, dt=2e-3)
CLI_ARGS = ["--n", str(N), "--seed", str(SEED), "--t-final", "1", "--dt", "0.002", "--chunk-size", str(CHUNK),
            "--no-figures", "--no-progress", "--json"]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    d = tmp_path_factory.mktemp("mc")
    (d / "mc.toml").write_text(TOML)
    return d


@pytest.fixture(scope="module")
def config(tmp):
    return afx.load_scenario_config(tmp / "mc.toml")[0]


#: argv: chunk folder, pid. SIGKILLs the pid as soon as a chunk file exists (or after 300 s).
_KILL_AT_FIRST_CHUNK = """
import os, signal, sys, time
folder, pid, deadline = sys.argv[1], int(sys.argv[2]), time.monotonic() + 300
while time.monotonic() < deadline:
    if os.path.isdir(folder) and any(f.endswith(".npz") for f in os.listdir(folder)):
        break
    time.sleep(0.001)
os.kill(pid, signal.SIGKILL)
"""


@pytest.fixture(scope="module", autouse=True)
def launched(tmp):
    """Starts the two CLI subprocesses first, so that they compile while this process does.

    - "two": the run on 2 forced CPU devices;
    - "killed": a run SIGKILLed by a watcher process as soon as its first chunk file exists.
    """
    two = _cli_subprocess(["--config", str(tmp / "mc.toml"), "--out", str(tmp / "two"), *CLI_ARGS],
                          {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"})
    killed = _cli_subprocess(["--config", str(tmp / "mc.toml"), "--out", str(tmp / "killed"), *CLI_ARGS])
    chunks = tmp / "killed" / "chunks"
    state = {}
    # The watcher is its own process: a thread here shares the GIL with this process's tracing and
    # compiling, and could see the first chunk only after the run had written all of them.
    poller = subprocess.Popen([sys.executable, "-c", _KILL_AT_FIRST_CHUNK, str(chunks), str(killed.pid)])

    def watch():
        while poller.poll() is None:
            if killed.poll() is not None:  # ended by itself (an error): stop the poller
                poller.kill()
                break
            time.sleep(0.01)
        poller.wait()
        killed.send_signal(signal.SIGKILL)
        killed.communicate()
        state["saved"] = sorted(f for f in os.listdir(chunks) if f.endswith(".npz")) if chunks.is_dir() else []
        state["results_existed"] = (tmp / "killed" / "results.npz").exists()

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    yield dict(two=two, killed_watcher=watcher, killed_state=state)
    for p in (two, killed):
        if p.poll() is None:
            p.kill()
            p.communicate()


@pytest.fixture(scope="module")
def ref(tmp, config):
    """The uninterrupted single-device reference run (chunks of 5, the last of 12 full)."""
    return afx.run_montecarlo(config, N, SEED, ("afxntsm",), OPTS, out=str(tmp / "ref"), chunk_size=CHUNK)


def _cli_subprocess(args, env_extra=None):
    env = dict(os.environ)
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=1"  # the CLI would otherwise use every core
    env.update(env_extra or {})
    return subprocess.Popen([sys.executable, "-m", "afxntsm_jax.cli", "montecarlo", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _assert_same_npz(path_a, path_b, *, rtol, atol):
    """The arrays of two results.npz files (their headers hold the checksum of those arrays)."""
    a, _ = afx.load_arrays(path_a)
    b, _ = afx.load_arrays(path_b)
    assert sorted(a) == sorted(b)
    for k in a:
        if a[k].dtype.kind in "fc":
            assert_allclose(a[k], b[k], rtol=rtol, atol=atol, err_msg=k)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _same(ra, rb, *, rtol, atol, name="afxntsm"):
    np.testing.assert_array_equal(ra.status[name], rb.status[name])
    for f in afx.Metrics._fields:
        assert_allclose(getattr(ra.metrics[name], f), getattr(rb.metrics[name], f), rtol=rtol, atol=atol, err_msg=f)


# --- sampler -------------------------------------------------------------------------------------


def test_sampler_is_keyed_per_scenario(config):
    a = sample_inputs(config, 50, 7)
    b = sample_inputs(config, 50, 7)
    head = sample_inputs(config, 20, 7)
    tail = sample_inputs(config, 30, 7, start=20)
    other = sample_inputs(config, 50, 8)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        np.testing.assert_array_equal(a[k][:20], head[k], err_msg=k)
        np.testing.assert_array_equal(a[k][20:], tail[k], err_msg=k)
    for k in ("q0", "dq0", "fault_time", "fault_gain", "mass_ratio", "disturbance"):
        assert not np.any(a[k] == other[k]), k
    # Changing one parameter's distribution leaves the others' draws unchanged.
    c = sample_inputs(config.replace(fault_time={"dist": "uniform", "low": 0.0, "high": 5.0}), 50, 7)
    np.testing.assert_array_equal(a["q0"], c["q0"])
    assert not np.any(a["fault_time"] == c["fault_time"])


def test_sampler_distributions(config):
    n = 4000
    x = sample_inputs(config, n, 11)
    assert x["q0"].shape == (n, 2) and x["mass_ratio"].shape == (n, 2) and x["fault_time"].shape == (n,)
    lo, hi = np.array([0.5, 1.0]), np.array([1.5, 2.0])
    assert np.all((x["q0"] >= lo) & (x["q0"] <= hi))
    # Means within 5 standard errors: uniform (lo + hi)/2 with σ = (hi − lo)/√12.
    assert_allclose(x["q0"].mean(0), (lo + hi) / 2, rtol=0, atol=5 * (1 / np.sqrt(12)) / np.sqrt(n))
    assert_allclose(x["fault_bias"].mean(), 0.0, rtol=0, atol=5 * 0.5 / np.sqrt(n))
    assert_allclose(x["fault_bias"].std(), 0.5, rtol=0, atol=5 * 0.5 / np.sqrt(2 * n))
    assert np.all((x["mass_ratio"] >= 0.8) & (x["mass_ratio"] <= 1.7))
    assert np.all(np.abs(x["dq0"]) <= 0.5)
    assert set(np.unique(x["fault_joint"])) == {1, 2}
    assert set(np.unique(x["fault_zeta"]).tolist()) == {10.0, np.inf}
    assert_allclose(np.mean(x["fault_joint"] == 2), 0.5, rtol=0, atol=5 * 0.5 / np.sqrt(n))
    weighted = config.replace(fault_joint={"dist": "choice", "values": [1, 2], "p": [0.9, 0.1]})
    assert_allclose(np.mean(sample_inputs(weighted, n, 11)["fault_joint"] == 1), 0.9, rtol=0,
                    atol=5 * 0.3 / np.sqrt(n))
    # The default config is the paper's Case 2, fixed.
    d = sample_inputs(ScenarioConfig.from_dict(), 3, 0)
    assert_allclose(d["q0"], [[1.0, 1.5]] * 3, rtol=0, atol=0)
    assert_allclose(d["mass_ratio"], 1.25, rtol=0, atol=0)
    assert np.all(np.isinf(d["fault_zeta"])) and np.all(d["fault_joint"] == 2)


def test_inverse_normal_cdf_against_scipy():
    from scipy import special

    from afxntsm_jax._scenarios import _ndtr, _ndtri

    p = np.concatenate([np.geomspace(1e-300, 0.4999, 500), 1 - np.geomspace(1e-16, 0.4999, 500),
                        np.linspace(0.001, 0.999, 999)])
    assert_allclose(_ndtri(p), special.ndtri(p), rtol=1e-13, atol=1e-13)
    x = np.linspace(-30, 8, 381)
    assert_allclose(_ndtr(x), special.ndtr(x), rtol=1e-12, atol=0)


def test_scenario_systems_map_inputs(config):
    """Member i equals the Case-2 loop built by hand from scenario i's inputs."""
    x = sample_inputs(config, 3, 5)
    system, q0, dq0 = scenario_systems(x, "afxntsm")
    nominal = afx.paper_plant(nominal=True)
    for i in range(3):
        j = int(x["fault_joint"][i]) - 1
        fault = afx.ActuatorFault(
            t_f=x["fault_time"][i], zeta=jnp.full(2, x["fault_zeta"][i]),
            gain=jnp.zeros(2).at[j].set(x["fault_gain"][i]), bias=jnp.zeros(2).at[j].set(x["fault_bias"][i]),
        )
        plant = dataclasses.replace(nominal, m1=0.4 * x["mass_ratio"][i, 0], m2=1.2 * x["mass_ratio"][i, 1])
        want = dataclasses.replace(afx.paper_system(2, fault=fault), plant=plant,
                                   disturbance=afx.Disturbance(jnp.asarray(x["disturbance"][i])))
        got = jax.tree_util.tree_map(lambda v: v[i] if eqx.is_array(v) else v, system)
        assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
            assert_allclose(a, b, rtol=1e-15, atol=0)
    assert_allclose(q0, x["q0"], rtol=0, atol=0)
    assert_allclose(dq0, x["dq0"], rtol=0, atol=0)


@pytest.mark.parametrize("spec, match", [
    ({"q0": {"dist": "gamma"}}, "q0: dist must be one of"),
    ({"q0": {"dist": "uniform", "low": 2.0}}, "q0: dist = 'uniform' needs high"),
    ({"q0": {"dist": "uniform", "low": 2.0, "high": 1.0}}, "q0: uniform needs low <= high"),
    ({"q0": {"dist": "uniform", "low": 0, "high": 1, "std": 1}}, "q0: unknown key"),
    ({"fault_time": {"dist": "normal", "mean": 1.0, "std": 0.0}}, "fault_time: normal needs"),
    ({"fault_joint": {"dist": "uniform", "low": 1, "high": 2}}, "fault_joint: use dist"),
    ({"fault_joint": {"dist": "choice", "values": [1, 3]}}, "fault_joint must satisfy"),
    ({"fault_joint": {"dist": "choice", "values": [1, 2], "p": [0.5, 0.6]}}, "fault_joint: choice p"),
    ({"mass_ratio": {"dist": "normal", "mean": 0.1, "std": 1.0}}, "mass_ratio must satisfy"),
    ({"fault_gain": -1.5}, "fault_gain must satisfy"),
    ({"masses": 1.0}, "unknown scenario parameter"),
])
def test_bad_config_names_the_value(spec, match):
    with pytest.raises(ValueError, match=match):
        sample_inputs(ScenarioConfig.from_dict(spec), 200, 0)


def test_sample_flag_parses_toml():
    assert parse_sample_flag("fault_time=3") == ("fault_time", 3)
    assert parse_sample_flag("q0=[1, 2]") == ("q0", [1, 2])
    assert parse_sample_flag('fault_zeta={dist = "choice", values = [inf, 2]}')[1] == {
        "dist": "choice", "values": [float("inf"), 2]}
    with pytest.raises(ValueError, match="--sample q0"):
        parse_sample_flag("q0={dist = uniform}")


# --- runner --------------------------------------------------------------------------------------


def test_same_seed_identical_and_equal_to_simulate_batch(ref, config):
    again = afx.run_montecarlo(config, N, SEED, ("afxntsm",), OPTS, chunk_size=CHUNK)
    _same(ref, again, rtol=0, atol=0)
    for k in ref.inputs:
        np.testing.assert_array_equal(ref.inputs[k], again.inputs[k])
    # The runner is simulate_batch on the sampled scenarios, chunk for chunk.
    system, q0, dq0, _ = afx.sample_scenarios(config, N, SEED, "afxntsm")
    direct = afx.simulate_batch(system, q0, dq0, OPTS, system_axis=0, chunk_size=CHUNK)
    np.testing.assert_array_equal(direct.status, ref.status["afxntsm"])
    for f in afx.Metrics._fields:
        assert_allclose(getattr(direct.metrics, f), getattr(ref.metrics["afxntsm"], f), rtol=0, atol=0, err_msg=f)
    assert ref.summary["n_ok"] + ref.summary["n_failed"] == N
    ok = ref.status["afxntsm"] == afx._simulate.OK
    assert ok.sum() >= N // 2  # the scenarios are mostly benign: statistics are over many runs
    rms1 = ref.metrics["afxntsm"].rms[ok, 0]
    s = ref.summary["metrics"]["rms_e1"]
    assert_allclose([s["mean"], s["p50"], s["max"]], [rms1.mean(), np.median(rms1), rms1.max()], rtol=1e-15, atol=0)


def test_chunk_size_does_not_change_results(ref, config):
    # Chunks of 40 (the last one padded) and of 60 run the same program (batch-minor, from
    # BATCH_MINOR_MIN members per device): bitwise for most fields; accumulated sums may differ by
    # a few ulps between vectorisations.
    array = dataclasses.replace(OPTS, scalarize=False)
    same = afx.run_montecarlo(config, N, SEED, ("afxntsm",), array, chunk_size=N)
    _same(afx.run_montecarlo(config, N, SEED, ("afxntsm",), array, chunk_size=40), same, rtol=1e-12, atol=1e-12)
    # The reference's chunks of 5 run jax.vmap of the array program (below BATCH_MINOR_MIN), and by
    # default a chunk of 60 (≥ SCALARIZE_MIN_BATCH per device) the scalarised step: equal to rounding,
    # which the sign(s) switching amplifies in the chattering (measured: energy 3e-12 and 7e-10,
    # chattering 1.1e-7 relative).
    _same(ref, same, rtol=1e-6, atol=1e-8)
    scal = afx.run_montecarlo(config, N, SEED, ("afxntsm",), OPTS, chunk_size=N)
    _same(ref, scal, rtol=1e-6, atol=1e-8)


def test_resume_in_process_and_manifest(ref, tmp, config):
    d = tmp / "partial"
    # Copy 5 of the reference's 12 chunks, as if a run had stopped there.
    (d / "chunks").mkdir(parents=True)
    (d / "manifest.json").write_bytes((tmp / "ref" / "manifest.json").read_bytes())
    for k in (0, 1, 2, 7, 11):
        name = f"afxntsm-{k:06d}.npz"
        (d / "chunks" / name).write_bytes((tmp / "ref" / "chunks" / name).read_bytes())
    afx.run_montecarlo(config, N, SEED, ("afxntsm",), OPTS, out=str(d), chunk_size=CHUNK)
    _assert_same_npz(d / "results.npz", tmp / "ref" / "results.npz", rtol=0, atol=0)
    with pytest.raises(ValueError, match="differs in: seed"):
        afx.run_montecarlo(config, N, SEED + 1, ("afxntsm",), OPTS, out=str(d), chunk_size=CHUNK)


def test_two_forced_cpu_devices_equal_one(ref, tmp, launched):
    stdout, stderr = launched["two"].communicate(timeout=300)
    assert launched["two"].returncode == 0, stderr
    summary = json.loads(stdout)
    assert summary["devices"] == 2 and summary["n"] == N
    # Bitwise but for a few ulps in accumulated sums (energy, chattering, Ξ̂) between vectorisations.
    _assert_same_npz(tmp / "two" / "results.npz", tmp / "ref" / "results.npz", rtol=1e-12, atol=1e-12)


def test_killed_run_resumes_to_same_results(ref, tmp, launched):
    launched["killed_watcher"].join(timeout=300)
    state = launched["killed_state"]
    saved = state["saved"]
    assert 1 <= len(saved) < N // CHUNK, saved  # killed mid-run
    assert not state["results_existed"]
    chunks = tmp / "killed" / "chunks"
    before = {f: (chunks / f).stat().st_mtime_ns for f in saved}
    args = ["--config", str(tmp / "mc.toml"), "--out", str(tmp / "killed"), *CLI_ARGS]
    assert cli.main(["montecarlo", *args]) == 0
    assert {f: (chunks / f).stat().st_mtime_ns for f in saved} == before  # loaded, not recomputed
    assert len(os.listdir(chunks)) == N // CHUNK
    _assert_same_npz(tmp / "killed" / "results.npz", tmp / "ref" / "results.npz", rtol=0, atol=0)


#: Kill points (K-th write of a matching file, phase), drawn once from a seeded RNG over the 12 chunk
#: writes and the results file; one run is killed at each in turn, each resuming the one before.
_RNG = np.random.default_rng(1)
KILL_POINTS = [(r"^afxntsm-\d+\.npz$", int(k), ph) for k, ph in
               zip(_RNG.integers(1, 5, 4), ("during", "before", "after", "during"))]
KILL_POINTS.append((r"^results\.npz$", 1, "during"))


@pytest.mark.slow  # 6 CLI processes (~2 min on 2 cores); run with -m slow
def test_sigkill_at_five_points_resumes_bitwise(ref, tmp):
    """SIGKILL at each of `KILL_POINTS` (through tests/_crash.py, 5 runs, each resuming the last;
    two kills in the middle of a chunk write, one in the middle of the results), then a run to the end:
    the results equal the uninterrupted run bitwise, and no temporary file is left."""
    out = tmp / "killed5"
    args = ["montecarlo", "--config", str(tmp / "mc.toml"), "--out", str(out), *CLI_ARGS]
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=1")
    crash = os.path.join(ROOT, "tests", "_crash.py")
    n_chunks = []
    for pattern, k, phase in KILL_POINTS:
        p = subprocess.run([sys.executable, crash, pattern, str(k), phase, *args], cwd=ROOT, env=env,
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == -signal.SIGKILL, p.stderr[-2000:]
        n_chunks.append(len([f for f in os.listdir(out / "chunks") if f.endswith(".npz")]))
    assert n_chunks == sorted(n_chunks) and n_chunks[-1] == N // CHUNK, n_chunks  # progress kept across kills
    assert any(f.endswith(".tmp") for f in os.listdir(out))  # the killed results write left its temporary
    assert cli.main(args) == 0
    _assert_same_npz(out / "results.npz", tmp / "ref" / "results.npz", rtol=0, atol=0)
    leftovers = [f for d in (out, out / "chunks") for f in os.listdir(d) if f.endswith(".tmp")]
    assert leftovers == []


def test_cli_two_controllers(ref, tmp, capsys):
    out = tmp / "cli"
    rc = cli.main(["montecarlo", "--config", str(tmp / "mc.toml"), "--controller", "afxntsm,ctc",
                   "--out", str(out), *[a for a in CLI_ARGS if a != "--no-figures"]])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["controllers"] == ["afxntsm", "ctc"]
    for key in ("n_ok", "n_failed", "metrics"):
        assert set(summary[key]) == {"afxntsm", "ctc"}
    assert set(summary["metrics"]["ctc"]) == {"rms_e1", "rms_e2", "post_fault_peak", "settling_time",
                                              "max_abs_u", "energy", "chattering", "saturated_fraction"}
    assert set(summary["metrics"]["ctc"]["energy"]) == {"n", "mean", "std", "p5", "p50", "p95", "max"}
    assert summary["n_ok"]["afxntsm"] == ref.summary["n_ok"]
    assert summary["metrics"]["afxntsm"] == ref.summary["metrics"]
    assert summary["devices"] == 1 and summary["wall_s"] > 0
    for f in ("results.npz", "results.parquet", "summary.json", "cdf.png", "hist.png"):
        assert (out / f).stat().st_size > 0
    with np.load(out / "results.npz") as z:
        assert z["ctc.rms"].shape == (N, 2) and z["input.q0"].shape == (N, 2)
        np.testing.assert_array_equal(z["afxntsm.rms"], ref.metrics["afxntsm"].rms)
    # the parquet table: one row per scenario × controller, every sampled parameter and metric a column
    import pandas as pd

    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 2 * N and set(df["controller"]) == {"afxntsm", "ctc"}
    assert {"scenario", "status", "q0_1", "q0_2", "fault_time", "rms_1", "rms_2", "settling_time",
            "saturated_fraction_2", "run_id"} <= set(df.columns)
    mine = df[df["controller"] == "afxntsm"].sort_values("scenario")
    np.testing.assert_array_equal(mine["rms_2"].to_numpy(), ref.metrics["afxntsm"].rms[:, 1])
    np.testing.assert_array_equal(mine["q0_1"].to_numpy(), ref.inputs["q0"][:, 0])
    by = df.groupby(["controller", df["fault_time"] > 2], observed=True)["rms_1"].mean()
    assert by.notna().all() and len(by) >= 2


@pytest.mark.parametrize("argv, match", [
    (["--n", "4", "--controller", "afxntsm,nope"], "unknown controller 'nope'"),
    (["--n", "4", "--sample", "mass_ratio={dist='normal', mean=0.1, std=1.0}"], "mass_ratio must satisfy"),
    (["--n", "4", "--sample", "fault_time=oops"], "--sample fault_time"),
    (["--n", "4", "--set", "k_s=3", "--controller", "afxntsm"], "k_s belong to none"),
    (["--n", "4", "--links", "1"], "--links must be >= 2, got 1"),
    (["--n", "4", "--links", "3", "--sample", "q0=[1.0, 1.5]"], "q0.value must be a scalar or have shape (3,)"),
])
def test_cli_bad_input_one_line_error(argv, match, capsys):
    assert cli.main(["montecarlo", *argv, "--json"]) == 2
    err = capsys.readouterr()
    assert err.out == ""
    last = err.err.strip().splitlines()[-1]
    assert last.startswith("afxntsm montecarlo: error:") and match in last, err.err
    assert "Traceback" not in err.err


def test_cli_three_links(tmp, capsys):
    """--links 3: the default 3-link arm, per-joint inputs and metrics of length 3, sampled masses reach it."""
    out = tmp / "links3"
    rc = cli.main(["montecarlo", "--links", "3", "--n", "4", "--seed", "1", "--t-final", "0.2", "--dt", "2e-3",
                   "--sample", "mass_ratio={dist = 'uniform', low = 1.0, high = 1.5}", "--out", str(out),
                   "--no-progress", "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["links"] == 3 and summary["n_ok"] == 4
    assert [k for k in summary["metrics"] if k.startswith("rms_e")] == ["rms_e1", "rms_e2", "rms_e3"]
    assert (out / "cdf.png").is_file() and (out / "hist.png").is_file()  # 9 panels: a third row
    assert json.loads((out / "manifest.json").read_text())["identity"]["links"] == 3
    with np.load(out / "results.npz") as z:
        for k in ("input.q0", "input.dq0", "input.mass_ratio", "input.disturbance", "afxntsm.rms",
                  "afxntsm.max_abs_u", "afxntsm.post_fault_peak"):
            assert z[k].shape == (4, 3), k
        assert_allclose(z["input.q0"], np.broadcast_to(afx.nlink_q0(3), (4, 3)), rtol=0, atol=0)
        ratio = z["input.mass_ratio"]
        assert_allclose(summary["metrics"]["rms_e3"]["mean"], z["afxntsm.rms"][:, 2].mean(), rtol=1e-14, atol=0)
    assert np.all((ratio >= 1.0) & (ratio <= 1.5)) and np.unique(ratio).size == 12
    config = ScenarioConfig.from_dict({"mass_ratio": {"dist": "uniform", "low": 1.0, "high": 1.5}}, 3)
    system, q0, _ = scenario_systems(sample_inputs(config, 4, 1), "afxntsm")
    assert_allclose(system.plant.m, system.nominal.m * ratio, rtol=0, atol=0)
    assert_allclose(system.nominal.m[0], np.array(afx.default_links(3)["m"]) / 1.25, rtol=1e-15, atol=0)


@pytest.mark.slow
def test_two_processes_jax_distributed_equal_one(ref, tmp):
    """Two JAX processes (jax.distributed, coordinator on localhost) split the chunks; process 0
    assembles a results.npz equal to the single-process one."""
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    out = tmp / "multi"
    args = ["--config", str(tmp / "mc.toml"), "--out", str(out), *CLI_ARGS,
            "--coordinator", f"localhost:{port}", "--num-processes", "2"]
    procs = [_cli_subprocess([*args, "--process-id", str(i)]) for i in (1, 0)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [e for _, e in outs]
    assert json.loads(outs[0][0]) == {"process": 1, "processes": 2, "out": str(out)}
    assert json.loads(outs[1][0])["processes"] == 2
    _assert_same_npz(out / "results.npz", tmp / "ref" / "results.npz", rtol=0, atol=0)


def test_constant_scenarios_warned(tmp, capsys):
    """A study that samples nothing (every distribution fixed, no measurement noise: the paper's
    Case 2 as a problem file) runs, but says that its N scenarios are one run; any distribution or
    measurement noise makes the scenarios differ, and the warning goes."""
    base = afx.paper_problem("paper2").scenarios()
    assert base.constant
    assert not base.replace(noise_q=1e-4).constant
    assert not base.replace(mass_ratio={"dist": "uniform", "low": 1.0, "high": 1.5}).constant
    assert not base.replace(fault_joint={"dist": "choice", "values": [1, 2]}).constant
    args = ["montecarlo", "--case", "paper2", "--n", "2", "--t-final", "0.02", "--dt", "0.002", "--no-progress",
            "--json"]
    assert cli.main(args) == 0
    err = capsys.readouterr().err
    assert "all 2 scenarios are the same run" in err, err
    assert cli.main([*args, "--sample", "mass_ratio={dist = 'uniform', low = 1.0, high = 1.5}"]) == 0
    assert "same run" not in capsys.readouterr().err
