"""`afxntsm simulate` (SPEC §9): JSON keys, presets and overrides, one-line errors with exit code 2."""

import json
import os
import subprocess
import sys

import pytest

from conftest import run_cli

_EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "examples")


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--set", "eta1=1.2"], "eta1"),
        (["--set", "eta2=0.9"], "eta2"),
        (["--set", "gamma10=0"], "gamma10"),
        (["--set", "theta1=-1"], "theta1"),
        (["--set", "lambda1=0"], "lambda1"),
        (["--set", "bogus=1"], "bogus"),
        (["--set", "theta1"], "theta1"),
        (["--dt", "0"], "dt"),
        (["--dt", "-1e-3"], "dt"),
        (["--t-final", "0"], "--t-final"),
        (["--q0", "nan", "1"], "q0"),
        (["--controller", "pid"], "pid"),
        (["--fault-joint", "3"], "fault-joint"),
        (["--fault-zeta", "-1"], "--fault-zeta"),
    ],
)
def test_bad_input_one_line_error_exit_2(capsys, argv, needle):
    code, out, err = run_cli(capsys, "simulate", "--t-final", "0.01", *argv) if "--t-final" not in argv else run_cli(capsys, "simulate", *argv)
    assert code == 2
    assert out == ""
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("usage:") and not ln.startswith("  ")]
    assert len(lines) == 1 and "error" in lines[0] and needle in lines[0], err
    assert "Traceback" not in err


def test_bad_input_from_a_real_process_has_no_traceback():
    p = subprocess.run([sys.executable, "-m", "afxntsm_jax.cli", "simulate", "--set", "eta1=1.2"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "eta1" in p.stderr
    assert p.stdout == ""


def test_parser_starts_no_jax_backend():
    """Building the CLI's parser (every subcommand's defaults) computes nothing with JAX, so XLA flags
    can still be set after it; in a float32 session too (the actuation study's default 1e-4 s period
    at dt = 1e-4 s was once rejected there, and checked on import)."""
    code = ("from afxntsm_jax import cli; cli.build_parser(); "
            f"cli.duplicate_fusions(['montecarlo', '--problem', {os.path.join(_EXAMPLES, 'robots', 'ur5.toml')!r}, '--out', 'x']); "
            "from jax._src import xla_bridge; print(xla_bridge.backends_are_initialized())")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == "False", p.stderr


@pytest.mark.parametrize("argv, dup", [
    (["paper", "--out", "x"], False),
    (["tune", "--case", "paper2", "--out", "x"], False),
    (["montecarlo", "--problem", os.path.join(_EXAMPLES, "paper2.toml"), "--out", "x"], False),
    (["montecarlo", "--problem", os.path.join(_EXAMPLES, "realistic_2dof.toml"), "--out", "x"], True),  # digital
    (["simulate", "--param", "actuation.sample_period=1e-3"], True),
    (["study", "actuation", "--out", "x"], True),
    (["simulate", "--param", 'robot.model="planar"', "robot.links=2"], True),  # a rigid-body recursion
    (["montecarlo", "--problem", os.path.join(_EXAMPLES, "robots/ur5.toml"), "--out", "x"], True),  # a URDF arm
    (["tune", "--problem", os.path.join(_EXAMPLES, "robots/ur5_tune.toml"), "--out", "x"], True),
    (["montecarlo", "--links", "3", "--out", "x"], True),
    (["simulate", "--param", 'robot.model="planar"', "robot.links=3"], True),
    (["montecarlo", "--problem", os.path.join(_EXAMPLES, "paper2.toml"), "--links", "4", "--out", "x"], True),  # they disagree
    (["montecarlo", "--problem", "missing.toml", "--out", "x"], True),  # unreadable: the safe mode
])
def test_fusion_mode_chosen_by_the_arm(argv, dup, monkeypatch):
    """The console script sets XLA's fusion mode by the problem the flags describe, read before JAX
    starts: no duplication for the paper's 2-DOF arm under a continuous law (a scalarised step),
    duplication for the rigid-body arms, digital control and where the arm is unknown;
    AFXNTSM_DUPLICATE_FUSIONS, where set, decides instead."""
    from afxntsm_jax import cli

    monkeypatch.delenv("AFXNTSM_DUPLICATE_FUSIONS", raising=False)
    assert cli.duplicate_fusions(argv) is dup
    monkeypatch.setenv("AFXNTSM_DUPLICATE_FUSIONS", "1")
    assert cli.duplicate_fusions(argv) is None


def test_json_keys_and_overrides_after_preset(capsys, tmp_path):
    png = tmp_path / "run.png"
    code, out, err = run_cli(
        capsys, "simulate", "--case", "paper2", "--t-final", "0.5", "--fault-time", "0.2",
        "--set", "theta1=5", "--json", "--plot", str(png),
    )
    assert code == 0
    obj = json.loads(out)  # exactly one JSON object on stdout
    for key in ("rms", "max_abs_u", "energy", "settling_time", "reaching_time", "xi_hat_final",
                "post_fault_rms", "post_fault_peak", "saturated_fraction", "status", "gains", "problem"):
        assert key in obj, key
    assert len(obj["rms"]) == 2 and len(obj["xi_hat_final"]) == 3
    prob = obj["problem"]
    assert prob["controller"]["name"] == "afxntsm" and prob["fault"][0]["time"] == 0.2
    assert prob["controller"]["gains"] == {"theta1": 5.0} and obj["gains"]["theta1"] == 5.0
    assert obj["gains"]["lambda1"] == 20.0 and prob["run"]["t_final"] == 0.5
    assert obj["status"] == "ok" and png.stat().st_size > 10_000


def test_case1_has_no_fault_and_fixed_xi(capsys):
    code, out, _ = run_cli(capsys, "simulate", "--case", "paper1", "--t-final", "0.5", "--json")
    obj = json.loads(out)
    assert code == 0 and obj["problem"]["controller"]["name"] == "fxntsm" and obj["problem"]["fault"] == []
    assert obj["xi_hat_final"] == [1.0, 0.5, 0.1]
    assert obj["post_fault_rms"] == [None, None]  # no fault within the horizon


@pytest.mark.parametrize("command", ["montecarlo", "tune"])
def test_progress_bar_off_by_either_spelling(command):
    """``--quiet`` and ``--no-progress`` both turn the progress bar off, in every command that has one."""
    from afxntsm_jax import cli

    parser, base = cli.build_parser(), [command, "--out", "unused"]
    off = lambda args: vars(args).get("quiet", vars(args).get("no_progress"))  # noqa: E731
    assert off(parser.parse_args(base)) is False
    for flag in ("--quiet", "--no-progress"):
        assert off(parser.parse_args(base + [flag])) is True, (command, flag)
