"""The empirical settling-time study (issue 4): design, batching, bound check, CLI."""

import contextlib
import dataclasses
import io
import json
import math
import os

import jax.numpy as jnp
import numpy as np
import pytest

import afxntsm_jax as afx
from afxntsm_jax import cli
from conftest import assert_allclose
from experiments import settling as study

#: A small study the CI can afford: |e0| ∈ {1e-3, 1e-2} rad × 8 directions × t_f ∈ {none, 1 s}, T = 3 s.
TINY = ["--e0-min", "1e-3", "--e0-max", "1e-2", "--per-decade", "1", "--fault-times", "none,1",
        "--t-final", "3", "--dt-bands", "1:1e-3"]
TINY_CFG = study.StudyConfig(e0_min=1e-3, e0_max=1e-2, per_decade=1, fault_times=(math.inf, 1.0), t1=3.0,
                             dt_bands=((1.0, 1e-3),))


def _cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(argv)
    return rc, out.getvalue(), err.getvalue()


def test_default_design_spans_four_decades_both_signs_both_joints():
    cfg = study.StudyConfig()
    mags = cfg.magnitudes()
    assert mags[0] == pytest.approx(1e-3, rel=1e-12) and mags[-1] == pytest.approx(10.0, rel=1e-12)
    assert_allclose(np.diff(np.log10(mags)), 1 / 3, rtol=1e-9, atol=0)  # log-uniform, 3 per decade
    sc = study.scenarios(cfg)
    assert len(sc["t_f"]) == len(mags) * 8 * 4
    assert_allclose(np.max(np.abs(sc["e0"]), axis=1), sc["magnitude"], rtol=1e-15, atol=0)
    for j in (0, 1):  # each joint alone, both signs, and both joints together
        other = sc["e0"][:, 1 - j]
        assert np.any((sc["e0"][:, j] > 0) & (other == 0)) and np.any((sc["e0"][:, j] < 0) & (other == 0))
    assert np.any(np.all(sc["e0"] != 0, axis=1))
    assert set(np.unique(sc["dt"])) == {1e-3, 1e-4}
    assert np.all(sc["dt"][sc["magnitude"] > 1.0] == 1e-4)
    assert cfg.t1 > float(afx.T10(afx.make_controller("fxntsm")))
    with pytest.raises(ValueError, match="dt_bands"):
        study.StudyConfig(dt_bands=((1.0, 1e-3),))


def test_initial_states_have_zero_initial_error_rate():
    e0 = np.array([[1e-3, -2.0], [0.0, 5.0]])
    system, q0, dq0 = study._system(afx.make_controller("fxntsm"), TINY_CFG, np.array([math.inf, 1.0]), e0)
    qd, dqd, _ = afx.paper_reference()(jnp.asarray(0.0))
    assert_allclose(q0 - np.asarray(qd), e0, rtol=0, atol=1e-15)
    assert_allclose(dq0, np.broadcast_to(np.asarray(dqd), e0.shape), rtol=0, atol=0)
    assert_allclose(system.fault.t_f, [math.inf, 1.0], rtol=0, atol=0)


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("settling")
    rc, stdout, _ = _cli(["settling", "--out", str(out), "--json", *TINY])
    assert rc == 0
    return json.loads(stdout), out, dict(np.load(out / "settling.npz"))


def test_study_outputs(tiny_study):
    summary, out, _ = tiny_study
    keys = {"n_runs", "epsilon", "max_settling", "max_reaching", "T1", "T10", "T1_tight", "T10_tight",
            "assumption1_held", "violations"}
    assert keys <= set(summary) and keys <= set(summary["ntsm"])
    assert summary["n_runs"] == summary["ntsm"]["n_runs"] == 2 * 8 * 2
    assert summary["epsilon"] == 1e-3
    fx = afx.make_controller("fxntsm")
    for k, fn in (("T1", afx.T1), ("T10", afx.T10), ("T1_tight", afx.T1_tight), ("T10_tight", afx.T10_tight)):
        assert_allclose(summary[k], fn(fx), rtol=1e-14, atol=0)
    assert summary["ntsm"]["T10"] is None  # no fixed-time bound for the finite-time NTSM
    with open(out / "settling.json") as f:
        assert json.load(f)["n_runs"] == summary["n_runs"]
    for name in ("settling.png", "assumption1_margin.png"):
        with open(out / name, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"
        assert os.path.getsize(out / name) > 20_000


def test_bound_holds_where_assumption1_holds(tiny_study):
    summary, _, arrays = tiny_study
    for c in ("fxntsm", "ntsm"):
        ok = arrays[f"{c}_status"] == 0
        assert ok.all()
        held = arrays[f"{c}_margin"] >= 0
        assert held.sum() == (summary if c == "fxntsm" else summary["ntsm"])["assumption1_held"]
        # With the default Ξ, Assumption 1 holds for some unfaulted runs and for no faulted one.
        assert held.any() and not np.any(held & np.isfinite(arrays[f"{c}_t_f"]))
    settle = arrays["fxntsm_settling"]
    held = arrays["fxntsm_margin"] >= 0
    assert summary["violations"] == 0 and summary["violations_tight"] == 0
    assert np.all(settle[held] <= summary["T10_tight"])
    assert np.all(np.isfinite(settle))


def test_batched_fault_times_match_single_runs(tiny_study):
    _, _, arrays = tiny_study
    e0, t_f = arrays["fxntsm_e0"], arrays["fxntsm_t_f"]
    i = int(np.flatnonzero((t_f == 1.0) & np.all(e0 == [1e-2, -1e-2], axis=1))[0])
    j = int(np.flatnonzero(~np.isfinite(t_f) & np.all(e0 == [1e-2, -1e-2], axis=1))[0])
    assert arrays["fxntsm_margin"][i] < arrays["fxntsm_margin"][j] - 1.0  # the fault was applied
    system = afx.paper_system(controller=afx.make_controller("fxntsm"), fault=afx.gain_fault(1, 0.7, 1.0))
    qd, dqd, _ = system.reference(jnp.asarray(0.0))
    sol = afx.simulate(system, qd + e0[i], dqd, afx.SimOptions(t1=3.0, dt=1e-3))
    m = sol.metrics
    assert_allclose([m.settling_time, m.reaching_time, m.assumption1_margin],
                    [arrays["fxntsm_settling"][i], arrays["fxntsm_reaching"][i], arrays["fxntsm_margin"][i]],
                    rtol=1e-10, atol=1e-12)
    assert_allclose(sol.trajectory.outputs.a1_margin.min(), m.assumption1_margin, rtol=0, atol=0)


def test_results_do_not_move_when_dt_is_halved(tiny_study):
    _, _, arrays = tiny_study
    half = study.run_sweep(afx.make_controller("fxntsm"), dataclasses.replace(TINY_CFG, dt_scale=0.5))
    # Settling and reaching times are grid times: they may move by about one coarse step.
    assert_allclose(half["settling"], arrays["fxntsm_settling"], rtol=0, atol=2e-3)
    assert_allclose(half["reaching"], arrays["fxntsm_reaching"], rtol=0, atol=2e-3)
    # The sampled margin moves with the step (u chatters, and Ξ̃ contains u through the model
    # mismatch and the fault): the Assumption-1 verdict may flip only for borderline runs.
    a, b = arrays["fxntsm_margin"], half["margin"]
    clear = (np.abs(a) > 0.05) & (np.abs(b) > 0.05)
    assert clear.sum() >= len(a) - 2
    assert np.array_equal(a[clear] >= 0, b[clear] >= 0)


def test_settling_cli_rejects_bad_input(tmp_path):
    for argv, word in ((["--fault-times", "none,x"], "--fault-times"),
                       (["--dt-bands", "1:1e-3"], "dt_bands"),
                       (["--dt-bands", "10"], "--dt-bands"),
                       (["--per-decade", "0"], "--per-decade"),
                       (["--set", "gamma20=0.5"], "gamma20")):
        rc, out, err = _cli(["settling", "--out", str(tmp_path), *argv])
        assert rc == 2 and out == "" and word in err and len(err.strip().splitlines()) == 1, (argv, err)


@pytest.mark.slow
def test_large_errors_settle_the_same_at_half_the_step():
    """‖e0‖_∞ = 10 rad: settling times at dt = 1e-4 and 5e-5 s agree to within two fine steps."""
    cfg = study.StudyConfig(e0_min=10.0, e0_max=10.0, fault_times=(math.inf, 0.0), t1=3.0,
                            dt_bands=((10.0, 1e-4),))
    fx = afx.make_controller("fxntsm")
    a = study.run_sweep(fx, cfg)
    b = study.run_sweep(fx, dataclasses.replace(cfg, dt_scale=0.5))
    assert np.all(a["status"] == 0) and np.all(b["status"] == 0)
    assert_allclose(a["settling"], b["settling"], rtol=0, atol=1e-3)
    assert np.all(a["settling"] < float(afx.T1_tight(fx)))


def test_settling_study_of_per_joint_gains_against_the_arms_bound(tmp_path):
    """Per-joint gains (a problem file, as `afxntsm tune --per-joint` writes one): the study compares
    with the arm's bound, the largest of the joints' (`afx.per_joint_bounds`), and it holds."""
    path = tmp_path / "per_joint.toml"
    path.write_text('[controller]\nname = "fxntsm"\n[controller.gains]\ntheta1 = [6.0, 3.0]\ngamma1 = [2.0, 8.0]\n')
    rc, stdout, err = _cli(["settling", "--out", str(tmp_path / "out"), "--json", "--problem", str(path), *TINY])
    assert rc == 0, err
    summary = json.loads(stdout)
    joints = afx.per_joint_bounds(afx.make_controller("fxntsm", theta1=[6.0, 3.0], gamma1=[2.0, 8.0]))
    for k in ("T1", "T10", "T1_tight", "T10_tight"):
        assert_allclose(summary[k], np.max(joints[k]), rtol=1e-14, atol=0, err_msg=k)
    assert summary["gains"]["theta1"] == [6.0, 3.0]
    arrays = dict(np.load(tmp_path / "out" / "settling.npz"))
    held = arrays["fxntsm_margin"] >= 0
    assert held.any() and summary["violations"] == 0 and summary["violations_tight"] == 0
    assert np.all(arrays["fxntsm_settling"][held] <= summary["T10_tight"])
