"""`afxntsm paper`: one full run (Case 1 + Case 2, 10 s each) shared by every check."""

import contextlib
import io
import json
import math
import os

import matplotlib.image as mpimg
import pytest

from afxntsm_jax import cli

FIGURES = [f"fig{k:02d}.png" for k in range(3, 18)]


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        rc = cli.main(["paper", "--out", str(out), "--json"])
    return rc, out, stdout.getvalue(), stderr.getvalue()


def test_writes_all_outputs(paper_run):
    rc, out, _, _ = paper_run
    assert rc == 0
    for name in FIGURES:
        img = mpimg.imread(os.path.join(out, name))
        assert img.shape[0] >= 600 and img.shape[1] >= 800, (name, img.shape)
        assert img[..., :3].std() > 0.05, f"{name} looks blank"
    assert sorted(p for p in os.listdir(out) if p.endswith(".png")) == FIGURES
    table = (out / "rms_table.md").read_text()
    assert "| 2 (fault) | AFxNTSM |" in table and "| 2 (fault) | AFONTSM |" in table
    assert "0.0294" in table and "0.0237" in table  # the paper's columns


def test_json_on_stdout_is_the_summary(paper_run):
    _, out, stdout, stderr = paper_run
    summary = json.loads(stdout)  # exactly one JSON object, nothing else
    assert summary == json.loads((out / "summary.json").read_text())
    assert set(summary) >= {"case1", "case2", "paper", "bounds"}
    assert len(summary["case1"]["fxntsm"]["rms"]) == 2
    assert set(summary["case2"]) == {"afxntsm", "afontsm"}
    assert summary["paper"] == {"afxntsm": {"rms": [0.0294, 0.0208]}, "afontsm": {"rms": [0.0320, 0.0237]}}
    assert "simulating" in stderr  # progress goes to stderr


def test_case2_afxntsm_matches_the_paper(paper_run):
    """SPEC §7 target: AFxNTSM RMS within ±2% of 0.0294 / 0.0208."""
    summary = json.loads(paper_run[2])
    for ours, paper in zip(summary["case2"]["afxntsm"]["rms"], (0.0294, 0.0208)):
        assert abs(ours / paper - 1) <= 0.02, (ours, paper)
    for run in (summary["case1"]["fxntsm"], *summary["case2"].values()):
        assert run["status"] == "ok" and all(math.isfinite(v) for v in run["rms"])


def test_bounds_are_eqs_16_28_29(paper_run):
    """T1, T2, T10 for the paper's gains, evaluated by hand from eqs. 16, 28, 29."""
    b = json.loads(paper_run[2])["bounds"]
    term = lambda g, p, lo: math.sqrt(2) / (2 ** (p / 2) * g * ((1 - p) if lo else (p - 1)))  # noqa: E731
    T1 = term(6.0, 0.8, True) + term(1.0, 1.5, False)
    T2 = term(50.0, 0.65, True) + term(50.0, 1.5, False)
    assert b["T1"] == pytest.approx(T1, rel=1e-12, abs=0)
    assert b["T2"] == pytest.approx(T2, rel=1e-12, abs=0)
    assert b["T10"] == pytest.approx(T1 + T2, rel=1e-12, abs=0)


def test_out_must_be_a_folder(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert cli.main(["paper", "--out", str(f)]) == 2
    assert "--out" in capsys.readouterr().err
