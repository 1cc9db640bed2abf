"""Issue 15: bad input as an adversarial but realistic user gives it — flags, config files, output
paths, corrupt and forged chunk and checkpoint files, API misuse.

Every CLI case runs in-process (`cli.main`) with the working directory in a sandbox that holds a
sentinel tree, and asserts: the exit code (2 bad input, 1 a failed simulation), no traceback, one
error line naming the key, value or file, and no file outside the case's output folder changed
(SHA-256 of every file of the sandbox before and after, and the same set of paths).
"""

import hashlib
import json
import os
import re
import shutil

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import afxntsm_jax as afx
import tuning
from afxntsm_jax import cli

from conftest import assert_allclose

MC = ["montecarlo", "--n", "8", "--t-final", "0.2", "--dt", "0.002", "--chunk-size", "4", "--no-figures",
      "--no-progress"]
TUNE = ["tune", "--steps", "2", "--batch", "2", "--train-t-final", "0.05", "--train-dt", "0.005",
        "--checkpoint-every", "1", "--no-eval", "--quiet"]


def _tree(root):
    """{relative path: sha256 (or 'link -> target')} of everything under root."""
    out = {}
    for d, dirs, files in os.walk(root):
        for name in dirs + files:
            p = os.path.join(d, name)
            rel = os.path.relpath(p, root)
            if os.path.islink(p):
                out[rel] = "link -> " + os.readlink(p)
            elif os.path.isfile(p):
                out[rel] = hashlib.sha256(open(p, "rb").read()).hexdigest()
            else:
                out[rel] = "dir"
    return out


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory):
    """A folder with a sentinel tree, a finished Monte Carlo run and a finished tuning run."""
    root = tmp_path_factory.mktemp("sandbox")
    (root / "sentinel" / "deep").mkdir(parents=True)
    (root / "sentinel" / "a.txt").write_text("do not touch\n")
    (root / "sentinel" / "deep" / "b.bin").write_bytes(bytes(range(256)))
    (root / "victim.txt").write_text("victim\n")
    (root / "a_file").write_text("not a folder\n")
    (root / "not_utf8.toml").write_bytes(b"\xff\xfe[run]\nn = 2\n")
    (root / "not_toml.toml").write_text("[run\nn = 2\n")
    cwd = os.getcwd()
    os.chdir(root)
    try:
        assert cli.main([*MC, "--out", "mc_done"]) == 0
        assert cli.main([*TUNE, "--out", "tune_done"]) == 0
        assert afx.claim_folder("paper_like", "paper", dict(figures=True)) is False
        (root / "paper_like" / "summary.json").write_text("{}\n")
    finally:
        os.chdir(cwd)
    return root


def _copy(sandbox, name, new):
    shutil.copytree(sandbox / name, sandbox / new)
    return sandbox / new


def _config(sandbox, name, text):
    (sandbox / name).write_text(text)
    return name


def _forge_checkpoint(sandbox, new, edit):
    """A copy of the finished run whose checkpoint is rewritten by the library's own writer (valid
    checksum) after ``edit(params, state)``."""
    import tuning

    out = _copy(sandbox, "tune_done", new)
    _, meta = afx.load_arrays(out / "checkpoint.npz")
    cfg = tuning.TuneConfig.from_json(meta["config"])
    params, state, history = tuning.read_checkpoint(out / "checkpoint.npz", cfg)
    params, state = edit(params, state)
    tuning.save_checkpoint(out, cfg, params, state, history)
    return str(out)


def _damage(sandbox, new, how):
    out = _copy(sandbox, "tune_done", new)
    p = out / "checkpoint.npz"
    data = p.read_bytes()
    p.write_bytes({"truncated": data[: len(data) // 2], "empty": b"",
                   "pickle": b"\x80\x04\x95" + b"cos\nsystem\n" * 20}[how])
    return str(out)


def _manifest_corrupt(sandbox, new):
    out = _copy(sandbox, "mc_done", new)
    (out / "manifest.json").write_text("{not json")
    return str(out)


def _foreign(sandbox, new):
    (sandbox / new).mkdir()
    (sandbox / new / "thesis.tex").write_text("\\begin{document}")
    return new


# (id, argv (callable of the sandbox for set-up), exit code, needles the error line must contain, output folder)
CASES = [
    # simulate: values
    ("sim-bias-nan", ["simulate", "--fault-bias", "nan"], 2, ["--fault-bias", "nan"], None),
    ("sim-gain-inf", ["simulate", "--fault-gain", "inf"], 2, ["--fault-gain", "inf"], None),
    ("sim-q0-nan", ["simulate", "--q0", "nan", "1"], 2, ["--q0", "nan"], None),
    ("sim-q0-count", ["simulate", "--q0", "1"], 2, ["--q0", "2"], None),
    ("sim-dq0-count", ["simulate", "--dq0", "1", "2", "3"], 2, ["--dq0", "2"], None),
    ("sim-tfinal-huge", ["simulate", "--t-final", "1e308"], 2, ["t_final", "1e+308"], None),
    ("sim-dt-denormal", ["simulate", "--dt", "1e-320"], 2, ["dt", "steps"], None),
    ("sim-tfinal-neg", ["simulate", "--t-final", "-1"], 2, ["--t-final", "-1"], None),
    ("sim-dt-zero", ["simulate", "--dt", "0"], 2, ["--dt", "0"], None),
    ("sim-dt-not-dividing", ["simulate", "--t-final", "1", "--dt", "0.3"], 2, ["t_final = 1", "dt = 0.3"], None),
    ("sim-adaptive-euler", ["simulate", "--adaptive", "--solver", "euler"], 2, ["euler", "error estimate"], None),
    ("sim-solver-unknown", ["simulate", "--solver", "nope"], 2, ["nope"], None),
    ("sim-controller", ["simulate", "--controller", "pid"], 2, ["pid"], None),
    ("sim-links", ["simulate", "--links", "1"], 2, ["--links", "1"], None),
    ("sim-fault-joint-3", ["simulate", "--fault-joint", "3"], 2, ["--fault-joint", "3"], None),
    ("sim-fault-joint-0", ["simulate", "--fault-joint", "0"], 2, ["--fault-joint", "0"], None),
    ("sim-zeta-neg", ["simulate", "--fault-zeta", "-1"], 2, ["--fault-zeta", "-1"], None),
    ("sim-zeta-nan", ["simulate", "--fault-zeta", "nan"], 2, ["--fault-zeta", "nan"], None),
    ("sim-fault-time-neg", ["simulate", "--fault-time", "-1"], 2, ["--fault-time", "-1"], None),
    ("sim-fault-gain-total", ["simulate", "--fault-gain", "-1"], 2, ["--fault-gain", "-1"], None),
    ("sim-eta1", ["simulate", "--set", "eta1=1.2"], 2, ["eta1", "1.2"], None),
    ("sim-set-nan", ["simulate", "--set", "theta1=nan"], 2, ["theta1", "nan"], None),
    ("sim-set-twice", ["simulate", "--set", "theta1=1", "theta1=2"], 2, ["theta1", "twice"], None),
    ("sim-set-unknown", ["simulate", "--set", "bogus=1"], 2, ["bogus"], None),
    ("sim-set-no-value", ["simulate", "--set", "theta1"], 2, ["theta1", "NAME=VALUE"], None),
    ("sim-plot-dir", ["simulate", "--plot", "sentinel"], 2, ["--plot", "sentinel", "folder"], None),
    ("sim-plot-no-suffix", ["simulate", "--plot", "figure"], 2, ["--plot", "figure", ".png"], None),
    ("sim-plot-missing-dir", ["simulate", "--plot", "nowhere/x.png"], 2, ["--plot", "nowhere"], None),
    ("sim-epsilon", ["simulate", "--epsilon", "0"], 2, ["--epsilon", "0"], None),
    ("sim-diverges", ["simulate", "--t-final", "0.05", "--q0", "1e4", "1"], 1, ["diverged"], None),
    # bounds
    ("bounds-theta1", ["bounds", "--set", "theta1=-1"], 2, ["theta1", "-1"], None),
    ("bounds-ratio", ["bounds", "--ratio", "1.5"], 2, ["ratio", "1.5"], None),
    ("bounds-ratio-nan", ["bounds", "--ratio", "nan"], 2, ["--ratio", "nan"], None),
    ("bounds-gamma20", ["bounds", "--set", "gamma20=0.5"], 2, ["gamma20", "0.5"], None),
    # montecarlo: output paths
    ("mc-out-file", [*MC, "--out", "a_file"], 2, ["a_file", "not a folder"], None),
    ("mc-out-empty", [*MC, "--out", ""], 2, ["--out", "''"], None),
    ("mc-out-under-file", [*MC, "--out", "a_file/sub"], 2, ["a_file"], None),
    ("mc-out-paper", lambda s: [*MC, "--out", str(_copy(s, "paper_like", "paper_copy"))], 2,
     ["paper_copy", "afxntsm paper"], "paper_copy"),
    ("mc-out-other-seed", lambda s: [*MC, "--seed", "1", "--out", str(_copy(s, "mc_done", "mc_seed1"))], 2,
     ["mc_seed1", "seed"], "mc_seed1"),
    ("mc-out-foreign", lambda s: [*MC, "--out", _foreign(s, "thesis")], 2, ["thesis", "thesis.tex", "--force"],
     "thesis"),
    ("mc-out-corrupt-manifest", lambda s: [*MC, "--out", _manifest_corrupt(s, "mc_badman")], 2,
     ["mc_badman", "manifest.json", "corrupt"], "mc_badman"),
    # montecarlo: config files
    ("mc-config-dir", [*MC, "--config", "sentinel", "--out", "o"], 2, ["sentinel"], "o"),
    ("mc-config-missing", [*MC, "--config", "missing.toml", "--out", "o"], 2, ["missing.toml"], "o"),
    ("mc-config-not-utf8", [*MC, "--config", "not_utf8.toml", "--out", "o"], 2, ["not_utf8.toml", "UTF-8"], "o"),
    ("mc-config-not-toml", [*MC, "--config", "not_toml.toml", "--out", "o"], 2, ["not_toml.toml", "TOML"], "o"),
    ("mc-run-tfinal-list", lambda s: [*MC[:3], "--config", _config(s, "c1.toml", "[run]\nt_final = [1]\n"),
                                      "--out", "o"], 2, ["c1.toml", "t_final", "[1]"], "o"),
    ("mc-run-controller-int", lambda s: [*MC[:3], "--config", _config(s, "c2.toml", "[run]\ncontroller = 5\n"),
                                         "--out", "o"], 2, ["c2.toml", "controller", "5"], "o"),
    ("mc-run-gains-int", lambda s: [*MC[:3], "--config", _config(s, "c3.toml", "[run]\ngains = 5\n"),
                                    "--out", "o"], 2, ["c3.toml", "gains", "5"], "o"),
    ("mc-run-tfinal-str", lambda s: [*MC[:3], "--config", _config(s, "c4.toml", '[run]\nt_final = "1"\n'),
                                     "--out", "o"], 2, ["c4.toml", "t_final", "'1'"], "o"),
    ("mc-scenario-bool", lambda s: [*MC, "--config", _config(s, "c5.toml", "[scenario]\nfault_time = true\n"),
                                    "--out", "o"], 2, ["c5.toml", "fault_time", "True"], "o"),
    ("mc-run-n-zero", lambda s: ["montecarlo", "--config", _config(s, "c6.toml", "[run]\nn = 0\n"), "--out", "o"],
     2, ["c6.toml", "n", "0"], "o"),
    ("mc-run-unknown", lambda s: [*MC, "--config", _config(s, "c7.toml", "[run]\nbogus = 1\n"), "--out", "o"],
     2, ["c7.toml", "bogus"], "o"),
    ("mc-uniform-low-high", lambda s: [*MC, "--config", _config(
        s, "c8.toml", '[scenario.fault_time]\ndist = "uniform"\nlow = 3\nhigh = 1\n'), "--out", "o"], 2,
     ["c8.toml", "fault_time", "low"], "o"),
    ("mc-gain-draws", lambda s: [*MC, "--config", _config(s, "c9.toml", "[scenario]\nfault_gain = -2\n"),
                                 "--out", "o"], 2, ["fault_gain", "-2"], "o"),
    ("mc-gain-nan", lambda s: [*MC, "--config", _config(s, "c10.toml", "[run.gains]\ntheta1 = nan\n"),
                               "--out", "o"], 2, ["c10.toml", "theta1", "nan"], "o"),
    ("mc-n-zero", [*MC, "--n", "0", "--out", "o"], 2, ["--n", "0"], "o"),
    ("mc-seed-neg", [*MC, "--seed", "-1", "--out", "o"], 2, ["--seed", "-1"], "o"),
    ("mc-chunk-zero", [*MC, "--chunk-size", "0", "--out", "o"], 2, ["--chunk-size", "0"], "o"),
    ("mc-controller-twice", [*MC, "--controller", "afxntsm,afxntsm", "--out", "o"], 2, ["afxntsm", "twice"], "o"),
    ("mc-gamma10", [*MC, "--set", "gamma10=2", "--out", "o"], 2, ["gamma10", "2"], "o"),
    ("mc-sample-bad", [*MC, "--sample", "fault_time=nope", "--out", "o"], 2, ["fault_time", "nope"], "o"),
    ("mc-sample-unknown", [*MC, "--sample", "bogus=1", "--out", "o"], 2, ["bogus"], "o"),
    # tune: values, folders, checkpoints
    ("tune-lr-nan", [*TUNE, "--lr", "nan", "--out", "o"], 2, ["--lr", "nan"], "o"),
    ("tune-budget-neg", [*TUNE, "--energy-budget", "-1", "--out", "o"], 2, ["--energy-budget", "-1"], "o"),
    ("tune-steps-zero", [*TUNE, "--steps", "0", "--out", "o"], 2, ["--steps", "0"], "o"),
    ("tune-warmup-neg", [*TUNE, "--warmup-steps", "-1", "--out", "o"], 2, ["--warmup-steps", "-1"], "o"),
    ("tune-sat-budget-zero", [*TUNE, "--saturation-budget", "0", "--out", "o"], 2, ["--saturation-budget", "0"], "o"),
    ("tune-sat-z-neg", [*TUNE, "--saturation-z", "-1", "--out", "o"], 2, ["--saturation-z", "-1"], "o"),
    ("tune-pool-small", [*TUNE, "--batch", "4", "--pool", "2", "--out", "o"], 2, ["pool", "2"], "o"),
    ("tune-gains-unknown", [*TUNE, "--gains", "eta3", "--out", "o"], 2, ["eta3"], "o"),
    ("tune-baseline-unknown", [*TUNE, "--baselines", "cmaes,pso", "--out", "o"], 2, ["--baselines", "pso"], "o"),
    ("tune-per-joint-lambda", [*TUNE, "--per-joint", "lambda1", "--out", "o"], 2, ["--per-joint", "lambda1"], "o"),
    ("tune-cvar-alpha", [*TUNE, "--objective", "cvar", "--cvar-alpha", "1", "--out", "o"], 2, ["--cvar-alpha", "1"],
     "o"),
    ("tune-dt-not-dividing", [*TUNE, "--train-dt", "0.03", "--out", "o"], 2, ["t_final = 0.05", "dt = 0.03"], "o"),
    ("tune-out-file", [*TUNE, "--out", "a_file"], 2, ["a_file", "not a folder"], None),
    ("tune-out-mc", lambda s: [*TUNE, "--out", str(_copy(s, "mc_done", "mc_for_tune"))], 2,
     ["mc_for_tune", "afxntsm montecarlo"], "mc_for_tune"),
    ("tune-resume-other-config", lambda s: [*TUNE, "--lr", "0.1", "--resume", "--out",
                                            str(_copy(s, "tune_done", "tune_lr"))], 2,
     ["tune_lr", "learning_rate"], "tune_lr"),
    ("tune-existing-checkpoint", lambda s: [*TUNE, "--out", str(_copy(s, "tune_done", "tune_again"))], 2,
     ["checkpoint.npz", "--resume"], "tune_again"),
    ("tune-ckpt-truncated", lambda s: [*TUNE, "--resume", "--out", _damage(s, "tune_trunc", "truncated")], 2,
     ["tune_trunc", "checkpoint.npz", "unreadable"], "tune_trunc"),
    ("tune-ckpt-empty", lambda s: [*TUNE, "--resume", "--out", _damage(s, "tune_empty", "empty")], 2,
     ["tune_empty", "checkpoint.npz"], "tune_empty"),
    ("tune-ckpt-pickle", lambda s: [*TUNE, "--resume", "--out", _damage(s, "tune_pickle", "pickle")], 2,
     ["tune_pickle", "checkpoint.npz"], "tune_pickle"),
    ("tune-ckpt-nan", lambda s: [*TUNE, "--resume", "--out", _forge_checkpoint(
        s, "tune_nan", lambda x, state: ({**x, "theta1": np.nan * x["theta1"]}, state))], 2,
     ["tune_nan", "non-finite", "x_theta1"], "tune_nan"),
    ("tune-ckpt-altered", lambda s: [*TUNE, "--resume", "--out", _copy(s, "tune_done", "tune_alt").as_posix()],
     2, ["tune_alt", "checksum"], "tune_alt"),
    # settling, paper
    ("settling-fault-times", ["settling", "--out", "o", "--fault-times", "x"], 2, ["--fault-times", "x"], "o"),
    ("settling-dt-bands", ["settling", "--out", "o", "--dt-bands", "1:0"], 2, ["--dt-bands", "1:0"], "o"),
    ("settling-out-file", ["settling", "--out", "a_file"], 2, ["a_file", "not a folder"], None),
    ("paper-out-mc", lambda s: ["paper", "--out", str(_copy(s, "mc_done", "mc_for_paper"))], 2,
     ["mc_for_paper", "afxntsm montecarlo"], "mc_for_paper"),
    ("paper-out-file", ["paper", "--out", "a_file"], 2, ["a_file", "not a folder"], None),
]


def _alter_checkpoint_values(out):
    """Changes one stored value of a checkpoint and keeps its header (so the checksum no longer matches)."""
    p = os.path.join(out, "checkpoint.npz")
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["tree"] = arrays["tree"].copy()
    arrays["tree"][-1] ^= 1  # one bit of the serialised state
    with open(p, "wb") as f:
        np.savez(f, **arrays)


def test_at_least_60_cases():
    assert len(CASES) >= 60, len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input(case, sandbox, capsys, monkeypatch):
    name, argv, code, needles, out = case
    monkeypatch.chdir(sandbox)
    argv = argv(sandbox) if callable(argv) else argv
    if name == "tune-ckpt-altered":
        _alter_checkpoint_values(argv[-1])
    before = _tree(sandbox)
    capsys.readouterr()
    try:
        got = cli.main(list(argv))
    except SystemExit as exc:
        got = exc.code
    stdout, stderr = capsys.readouterr()
    assert got == code, (got, stderr)
    assert "Traceback" not in stderr + stdout
    if code == 2:
        errors = [ln for ln in stderr.splitlines() if ": error: " in ln]
        assert len(errors) == 1, stderr
        line = errors[0]
        assert "internal error" not in line
    else:
        line = stdout + stderr
    for needle in needles:
        assert needle in line, (needle, line)
    assert "allow_pickle" not in stderr
    after = _tree(sandbox)
    outside = lambda tree: {k: v for k, v in tree.items()  # noqa: E731
                            if out is None or not (k == out or k.startswith(out + os.sep))}
    assert outside(after) == outside(before)


# --- Monte Carlo: chunks of another run, corrupt or forged chunks are recomputed, never used -------


@pytest.fixture(scope="module")
def mc_reference(sandbox):
    """Seed 0 and seed 1 results of the same design, each run into a fresh folder."""
    ref = {}
    for seed in (0, 1):
        out = sandbox / f"mc_ref{seed}"
        assert cli.main([*MC, "--seed", str(seed), "--out", str(out)]) == 0
        ref[seed] = afx.load_arrays(out / "results.npz")[0]
    return ref


def _results(out):
    return afx.load_arrays(os.path.join(out, "results.npz"))[0]


def _same(a, b):
    assert sorted(a) == sorted(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_issue_example_no_silent_mixing(sandbox, mc_reference, capsys):
    """rm manifest.json, rerun with another seed: refused; with --force every chunk is recomputed."""
    out = _copy(sandbox, "mc_ref0", "mix")
    os.remove(out / "manifest.json")
    capsys.readouterr()
    assert cli.main([*MC, "--seed", "1", "--out", str(out)]) == 2
    assert "no afxntsm run claims" in capsys.readouterr().err
    assert cli.main([*MC, "--seed", "1", "--out", str(out), "--force"]) == 0
    err = capsys.readouterr().err
    assert err.count("belongs to another run") == 2 and "recomputing" in err, err
    _same(_results(out), mc_reference[1])


def _truncate(p):
    data = open(p, "rb").read()
    open(p, "wb").write(data[: len(data) // 3])


def _bitflip(p):
    data = bytearray(open(p, "rb").read())
    data[len(data) // 2] ^= 0x10
    open(p, "wb").write(bytes(data))


def _alter(p):
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["rms"] = arrays["rms"] * 0.5  # the header (and its checksum) kept
    with open(p, "wb") as f:
        np.savez(f, **arrays)


def _other_slice(p):
    shutil.copy(os.path.join(os.path.dirname(p), "afxntsm-000000.npz"), p)


@pytest.mark.parametrize("damage, reason", [
    (lambda p: open(p, "wb").close(), "unreadable"), (_truncate, "unreadable"), (_bitflip, ""),
    (_alter, "checksum mismatch"), (_other_slice, "belongs to another run"),
    (lambda p: open(p, "wb").write(b"\x80\x04garbage"), "unreadable"),
])
def test_corrupt_chunk_is_recomputed(damage, reason, sandbox, mc_reference, capsys, tmp_path):
    out = tmp_path / "mc"
    shutil.copytree(sandbox / "mc_ref0", out)
    chunk = out / "chunks" / "afxntsm-000001.npz"
    damage(str(chunk))
    capsys.readouterr()
    assert cli.main([*MC, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "afxntsm-000001.npz" in err and reason in err and "recomputing" in err, err
    assert "afxntsm-000000.npz" not in err
    _same(_results(out), mc_reference[0])
    afx.load_arrays(chunk)  # rewritten whole


def test_planted_links_are_never_followed(sandbox, mc_reference, tmp_path):
    """Links planted at the old temporary names and at the outputs themselves: the victim is untouched."""
    victim = tmp_path / "victim.txt"
    victim.write_text("victim\n")
    out = tmp_path / "mc"
    shutil.copytree(sandbox / "mc_ref0", out)
    os.remove(out / "results.npz")
    for name in ("results.npz", "summary.json", f"results.npz.{os.getpid()}.tmp", f"summary.json.{os.getpid()}.tmp"):
        if os.path.lexists(out / name):
            os.remove(out / name)
        os.symlink(victim, out / name)
    assert cli.main([*MC, "--out", str(out)]) == 0
    assert victim.read_text() == "victim\n"
    assert not (out / "results.npz").is_symlink()
    _same(_results(out), mc_reference[0])


def test_stale_temporaries_removed_on_resume(sandbox, tmp_path):
    out = tmp_path / "mc"
    shutil.copytree(sandbox / "mc_ref0", out)
    stale = [out / ".results.npz.abcd1234.tmp", out / "chunks" / ".afxntsm-000001.npz.x_y_z_01.tmp"]
    for p in stale:
        p.write_bytes(b"half a file")
    assert cli.main([*MC, "--out", str(out)]) == 0
    assert not any(p.exists() for p in stale)


def test_atomic_write_failure_leaves_old_file_and_no_temporary(tmp_path):
    p = tmp_path / "f.bin"
    afx.atomic_write(p, lambda f: f.write(b"old"))

    def fail(f):
        f.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        afx.atomic_write(p, fail)
    assert p.read_bytes() == b"old" and os.listdir(tmp_path) == ["f.bin"]


def test_resume_without_checkpoint_says_so(sandbox, capsys, tmp_path):
    assert cli.main([*TUNE, "--resume", "--out", str(tmp_path / "t")]) == 0
    assert "no checkpoint.npz" in capsys.readouterr().err


def test_set_accepts_several_pairs_after_one_flag(capsys):
    assert cli.main(["bounds", "--json", "--set", "theta1=8", "theta2=2"]) == 0
    g = json.loads(capsys.readouterr().out)["gains"]
    assert g["theta1"] == 8 and g["theta2"] == 2
    assert cli.main(["bounds", "--json", "--set", "theta1=8", "--set", "theta2=2"]) == 0
    assert json.loads(capsys.readouterr().out)["gains"] == g


def test_huge_gain_bound_is_finite_and_names_nothing_internal(capsys):
    assert cli.main(["bounds", "--json", "--set", "theta1=1e308"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert 0 < out["T1"] < 3 and out["T10"] is not None


def test_no_pickle_no_eval_in_the_source():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    bad = re.compile(r"allow_pickle\s*=\s*True|\bimport pickle\b|\bpickle\.load|\beval\(|\bexec\(")
    hits = []
    for folder in ("afxntsm_jax", "tuning", "experiments", "benchmarks"):
        for d, _, files in os.walk(os.path.join(root, folder)):
            for f in files:
                if f.endswith(".py"):
                    text = open(os.path.join(d, f), encoding="utf-8").read()
                    hits += [f"{f}: {m.group(0)}" for m in bad.finditer(text)]
    assert hits == []


# --- the Python API checks what it is given --------------------------------------------------------


@pytest.fixture(scope="module")
def system():
    return afx.paper_system(2)


@pytest.mark.parametrize("edit, needle", [
    (lambda s: eqx.tree_at(lambda s: s.controller.eta1, s, jnp.asarray(1.2)), "eta1"),
    (lambda s: eqx.tree_at(lambda s: s.controller.gamma20, s, jnp.asarray(0.5)), "gamma20"),
    (lambda s: eqx.tree_at(lambda s: s.controller.lambda1, s, jnp.asarray(-1.0)), "lambda1"),
    (lambda s: eqx.tree_at(lambda s: s.fault.gain, s, jnp.asarray([0.0, -2.0])), "fault_gain"),
    (lambda s: eqx.tree_at(lambda s: s.fault.t_f, s, jnp.asarray(-1.0)), "fault_time"),
    (lambda s: eqx.tree_at(lambda s: s.fault.bias, s, jnp.asarray([0.0, jnp.nan])), "fault_bias"),
    (lambda s: eqx.tree_at(lambda s: s.plant.m2, s, jnp.asarray(0.0)), "m2"),
    (lambda s: eqx.tree_at(lambda s: s.disturbance.amplitude, s, jnp.asarray([1.0, jnp.inf])), "disturbance"),
    (lambda s: eqx.tree_at(lambda s: s.fault.gain, s, jnp.zeros(3)), "fault_gain"),
])
def test_api_rejects_an_edited_system(system, edit, needle):
    bad = edit(system)
    q0 = jnp.asarray(afx.PAPER_Q0)
    opts = afx.SimOptions(t1=0.01)
    for run in (lambda: afx.simulate(bad, q0, jnp.zeros(2), opts),
                lambda: afx.rollout(bad, q0, jnp.zeros(2), opts),
                lambda: afx.simulate_batch(afx.broadcast_system(bad, 2), jnp.tile(q0, (2, 1)), jnp.zeros((2, 2)),
                                           opts, system_axis=0)):
        with pytest.raises(ValueError, match=needle):
            run()


@pytest.mark.parametrize("q0, needle", [
    (np.ones((2, 2)), r"q0 must have shape \(2,\)"), (np.array([True, False]), "q0 must hold real numbers"),
    (np.array([1 + 1j, 1]), "q0 must hold real numbers"), ("ab", "q0"), (np.ones(3), r"shape \(2,\)"),
])
def test_api_rejects_bad_initial_states(system, q0, needle):
    with pytest.raises(ValueError, match=needle):
        afx.simulate(system, q0, np.zeros(2), afx.SimOptions(t1=0.01))


def test_api_casts_integer_and_keeps_float32_initial_states(system):
    opts = afx.SimOptions(t1=0.01)
    ref = afx.simulate(system, np.array([1.0, 1.5]), np.zeros(2), opts)
    ints = afx.simulate(system, np.array([1, 1]), np.zeros(2, int), opts)
    assert ints.status == "ok" and ints.trajectory.q.dtype == np.float64
    f32 = afx.simulate(system, np.array([1.0, 1.5], np.float32), np.zeros(2, np.float32), opts)
    assert f32.status == "ok" and f32.trajectory.q.dtype == np.float32
    assert_allclose(f32.metrics.rms, ref.metrics.rms, rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match=r"\(B, 2\)"):
        afx.simulate_batch(system, np.ones(2), np.zeros(2), opts)


def test_api_refuses_a_dense_run_too_large_for_memory(system):
    with pytest.raises(ValueError, match="GiB"):
        afx.simulate(system, jnp.asarray(afx.PAPER_Q0), jnp.zeros(2), afx.SimOptions(t1=1e6, dt=1e-3))


def test_tune_config_validates_every_value():
    for kw, needle in [(dict(learning_rate=float("nan")), "learning_rate"), (dict(batch=0), "batch"),
                       (dict(weights=tuning.Weights(energy_budget=-1.0)), "energy_budget"),
                       (dict(seed=-1), "seed"), (dict(phi0=-1.0), "phi0"), (dict(train_dt=0.3), "dt")]:
        with pytest.raises(ValueError, match=needle):
            tuning.TuneConfig(**kw)
