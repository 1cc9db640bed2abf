"""`afxntsm study actuation` and one problem with actuation on through every command (issue 16)."""

import json
import os

import numpy as np
import pandas as pd
import pytest

from conftest import run_cli

REALISTIC = os.path.join(os.path.dirname(__file__), "..", "examples", "realistic_2dof.toml")


def test_actuation_study_cli(capsys, tmp_path):
    """A 2 × 2 grid (no limit / 50 N·m × continuous / 250 Hz), one controller, 0.3 s: every file
    written, the parquet table one row per cell, the 50 N·m cells saturated and bounded."""
    out = tmp_path / "study"
    code, stdout, err = run_cli(capsys, "study", "actuation", "--out", str(out), "--limits", "none,50",
                                "--rates", "cont,250", "--noise", "0", "--controllers", "afxntsm",
                                "--dt", "1e-3", "--t-final", "0.3", "--json")
    assert code == 0, err
    summary = json.loads(stdout)
    for f in ("actuation.json", "actuation.parquet", "tracking.png", "settling.png", "torque.png"):
        assert (out / f).stat().st_size > 0, f
    df = pd.read_parquet(out / "actuation.parquet")
    assert len(df) == 4 and set(df["status"]) == {"ok"}
    limited = df[df["torque_limit"] == 50.0]
    assert np.all(limited[["max_abs_u_1", "max_abs_u_2"]].to_numpy() <= 50.0)
    assert np.all(limited["saturated_fraction_1"] > 0)
    assert np.all(df.loc[df["torque_limit"] == np.inf, "saturated_fraction_1"] == 0)
    assert len(summary["cells"]) == 4 and summary["T10"]["afxntsm"] > 2.6


def test_realistic_problem_simulate_and_montecarlo(capsys, tmp_path):
    """examples/realistic_2dof.toml (torque limits, 1 kHz with delay, noise, friction) through
    simulate and montecarlo (short horizon): limits respected, both controllers, the table groups."""
    code, out, err = run_cli(capsys, "simulate", "--problem", REALISTIC, "--t-final", "0.5", "--json")
    assert code == 0, err
    obj = json.loads(out)
    assert obj["status"] == "ok" and obj["max_abs_u"] == [300.0, 100.0] and obj["saturated_fraction"][0] > 0
    assert obj["problem"]["actuation"]["sample_period"] == 1e-3
    mc = tmp_path / "mc"
    code, out, err = run_cli(capsys, "montecarlo", "--problem", REALISTIC, "--n", "4", "--t-final", "0.5",
                             "--out", str(mc), "--no-progress", "--no-figures", "--json")
    assert code == 0, err
    df = pd.read_parquet(mc / "results.parquet")
    assert len(df) == 8 and set(df["controller"]) == {"afxntsm", "afontsm"}
    assert np.all(df["torque_limit_1"] == 300.0) and np.all(df["sample_period"] == 1e-3)
    assert df["fault_time"].between(1.0, 3.0).all() and df["mass_ratio_1"].between(1.1, 1.4).all()
    assert np.all(df["max_abs_u_2"] <= 100.0)


@pytest.mark.slow
def test_realistic_problem_tune_and_settling(capsys, tmp_path):
    """The same file through tune (2 steps) and settling (a 2-magnitude grid)."""
    code, out, err = run_cli(capsys, "tune", "--problem", REALISTIC, "--steps", "2", "--batch", "2",
                             "--heldout-batch", "2", "--train-t-final", "0.3", "--heldout-t-final", "0.5",
                             "--out", str(tmp_path / "tune"), "--quiet", "--json")
    assert code == 0, err
    res = json.loads(out)
    assert set(res["heldout"]) == {"initial", "tuned", "cmaes", "nelder-mead"}
    df = pd.read_parquet(tmp_path / "tune" / "heldout.parquet")
    assert len(df) == 8 and set(df["status"]) == {"ok"}  # 4 gain sets × 2 scenarios
    code, out, err = run_cli(capsys, "settling", "--problem", REALISTIC, "--out", str(tmp_path / "settle"),
                             "--e0-min", "1e-2", "--e0-max", "1e-1", "--per-decade", "1", "--fault-times", "none",
                             "--t-final", "1", "--dt-bands", "1:1e-3", "--json")
    assert code == 0, err
    df = pd.read_parquet(tmp_path / "settle" / "settling.parquet")
    assert len(df) == 2 * 16 and set(df["controller"]) == {"fxntsm", "ntsm"}


@pytest.mark.slow
def test_robots_experiment_end_to_end(tmp_path):
    """experiments.robots on the UR5 over a short horizon: every controller runs, the figure and
    the table are written."""
    from experiments import robots

    problem, sols = robots.run_arm("ur5", 0.2)
    assert set(sols) == set(robots.CONTROLLERS) and all(s.status == "ok" for s in sols.values())
    path = tmp_path / "ur5.png"
    robots.figure("ur5", problem, sols, str(path))
    assert path.stat().st_size > 10_000
    assert robots.table("ur5", sols).count("\n") == 1 + len(sols)
