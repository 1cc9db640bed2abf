"""benchmarks.ab: this tree against a git revision, two fresh processes called alternately."""

import subprocess

import pytest

from benchmarks import ab


def _run(tps, compile_s, rms=0.1):
    return {"traj_steps_per_s": tps, "compile_s": compile_s, "mean_rms": rms}


def test_summary_medians_and_ratios():
    runs = {"afxntsm": {"this": [_run(4.0, 5.0), _run(6.0, 4.0), _run(5.0, 9.0)],
                        "rev": [_run(1.0, 8.0), _run(3.0, 10.0), _run(2.0, 6.0)]},
            "urdf6": {"this": [_run(1.0, 1.0)], "rev": [{"error": "AttributeError: load_problem"}]}}
    s = ab.summary(runs)
    assert s["afxntsm"]["this"] == {"traj_steps_per_s": 5.0, "compile_s": 5.0}
    assert s["afxntsm"]["rev"] == {"traj_steps_per_s": 2.0, "compile_s": 8.0}
    assert s["afxntsm"]["speedup"] == 2.5 and s["afxntsm"]["compile_ratio"] == 5.0 / 8.0
    assert s["urdf6"]["rev"] is None and s["urdf6"]["speedup"] is None and s["urdf6"]["compile_ratio"] is None


def test_summary_speedup_is_the_median_per_call_ratio():
    runs = {"planar6": {"this": [_run(4.0, 5.0)], "rev": [_run(5.0, 6.0)], "ratios": [0.9, 1.3, 1.1]}}
    s = ab.summary(runs)["planar6"]
    assert s["speedup"] == 1.1 and s["this"]["traj_steps_per_s"] == 4.0


def test_interleaved_calls_alternate_abba():
    order = []

    class Fake:
        def __init__(self, name, tps):
            self.name, self.tps = name, tps

        def call(self):
            order.append(self.name)
            return self.tps

    a, b = ab.interleaved(Fake("a", 2.0), Fake("b", 1.0), 3)
    assert order == ["a", "b", "b", "a", "a", "b"] and a == [2.0] * 3 and b == [1.0] * 3


def _exit_line(capsys, argv):
    """(exit code, last stderr line) of ``ab.main(argv)``."""
    with pytest.raises(SystemExit) as e:
        ab.main(argv)
    return e.value.code, capsys.readouterr().err.strip().splitlines()[-1]


def test_bad_arguments_exit_with_a_message(capsys):
    code, line = _exit_line(capsys, ["HEAD", "--pairs", "0"])
    assert code == 2 and "--pairs" in line and "got 0" in line
    code, line = _exit_line(capsys, ["HEAD", "--calls", "0"])
    assert code == 2 and "--calls" in line and "got 2, 0" in line
    code, line = _exit_line(capsys, ["HEAD", "--loops", "afxntsm,planar1,ur6"])
    assert code == 2 and "unknown loop(s) 'planar1', 'ur6'" in line


@pytest.mark.skipif(subprocess.run(["git", "-C", ab.ROOT, "rev-parse", "HEAD"], capture_output=True).returncode != 0,
                    reason="needs a git checkout")
def test_unknown_revision_exits_with_a_message(capsys):
    code, line = _exit_line(capsys, ["no-such-rev-x", "--loops", "afxntsm"])
    assert code == 2 and "cannot check out 'no-such-rev-x'" in line


@pytest.mark.skipif(subprocess.run(["git", "-C", ab.ROOT, "rev-parse", "HEAD"], capture_output=True).returncode != 0,
                    reason="needs a git checkout")
def test_against_head_end_to_end():
    """A tiny loop in both trees (HEAD's worktree and this one), 2 interleaved calls each: the same
    RMS, a finite speed-up from the per-call ratios, and the temporary worktree removed."""
    before = subprocess.run(["git", "-C", ab.ROOT, "worktree", "list"], capture_output=True, text=True).stdout
    runs = ab.compare("HEAD", ["afxntsm"], 1, 4, 0.005, calls=2, log=lambda *a: None)
    s = ab.summary(runs)["afxntsm"]
    assert runs["afxntsm"]["this"][0]["mean_rms"] == runs["afxntsm"]["rev"][0]["mean_rms"]
    assert len(runs["afxntsm"]["ratios"]) == 2
    assert s["speedup"] > 0 and s["this"]["compile_s"] > 0
    after = subprocess.run(["git", "-C", ab.ROOT, "worktree", "list"], capture_output=True, text=True).stdout
    assert after == before
