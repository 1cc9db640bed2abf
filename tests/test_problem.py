"""Problem files (SPEC §10): the shipped paper files, the resolved echo, overrides, bad files."""

import json
import os

import jax
import numpy as np
import pytest

import afxntsm_jax as afx
from conftest import assert_allclose, run_cli

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "examples")
SHORT = afx.SimOptions(t1=2.5)


@pytest.mark.parametrize("case", [1, 2])
def test_shipped_paper_files_are_the_paper_loops(case):
    """examples/paperK.toml builds the loop of `afx.paper_system(K)`: equal trees, and the same
    trajectory over 2.5 s (through the fault at 2 s) to 1e-12 (in fact bitwise)."""
    prob = afx.load_problem(os.path.join(EXAMPLES, f"paper{case}.toml"))
    system, (q0, dq0) = prob.system(), prob.initial_state()
    legacy = afx.paper_system(case)
    assert jax.tree_util.tree_structure(system) == jax.tree_util.tree_structure(legacy)
    for a, b in zip(jax.tree_util.tree_leaves(system), jax.tree_util.tree_leaves(legacy)):
        assert_allclose(a, b, rtol=0, atol=0)
    assert prob.options() == afx.SimOptions()
    new = afx.simulate(system, q0, dq0, SHORT).trajectory
    old = afx.simulate(legacy, np.array(afx.PAPER_Q0), np.array(afx.PAPER_DQ0), SHORT).trajectory
    for a, b in zip(jax.tree_util.tree_leaves(new), jax.tree_util.tree_leaves(old)):
        assert_allclose(a, b, rtol=1e-12, atol=0)


def test_resolved_echo_round_trips(tmp_path):
    """to_dict fills every default (of the robot model in use); the JSON echo loads back to the same
    problem."""
    prob = afx.load_problem(os.path.join(EXAMPLES, "realistic_2dof.toml"))
    d = prob.to_dict()
    assert set(d) == set(afx.PROBLEM_SCHEMA) | {"scenario"}
    urdf_only = {"urdf", "locked", "gravity"}
    for section, keys in afx.PROBLEM_SCHEMA.items():
        if section != "fault":
            assert set(keys) - (urdf_only if section == "robot" else set()) <= set(d[section]), section
    assert not urdf_only & set(d["robot"])
    assert d["actuation"]["torque_limit"] == [300.0, 100.0] and d["fault"][0]["zeta"] == "inf"
    path = tmp_path / "echo.json"
    path.write_text(json.dumps({"problem": d}))
    again = afx.load_problem(path)
    assert again.to_dict() == d


def test_replace_follows_the_number_of_joints():
    prob = afx.paper_problem("paper2").replace({"actuation.torque_limit": 200.0})
    three = prob.replace({"robot.model": "planar", "robot.links": 3})
    assert three.n == 3 and three.initial["q0"] == list(afx.nlink_q0(3))
    assert three.actuation["torque_limit"] == [200.0] * 3  # a common value follows n
    assert three.system().n == 3
    with pytest.raises(ValueError, match="unknown key run.bogus"):
        prob.replace({"run.bogus": 1})


def test_scenarios_default_to_the_problems_values():
    prob = afx.load_problem(os.path.join(EXAMPLES, "realistic_2dof.toml"))
    inputs = afx.sample_inputs(prob.scenarios(), 5, 0)
    assert np.all(inputs["torque_limit"] == [300.0, 100.0]) and np.all(inputs["sample_period"] == 1e-3)
    assert np.all(inputs["fault_joint"] == 2) and np.all(inputs["fault_gain"] == 0.7)
    assert np.all((inputs["fault_time"] >= 1) & (inputs["fault_time"] <= 3))  # [scenario.fault_time]
    system, q0, dq0 = afx.scenario_systems(inputs, "afxntsm", prob.system())
    assert system.actuation.key.shape == (5, 2) and len({tuple(k) for k in np.asarray(system.actuation.key)}) == 5


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


BAD = [
    ("unknown-key", "[actuation]\ntorque_limits = 3\n", ["unknown key actuation.torque_limits"]),
    ("unknown-section", "[robots]\nmodel = 'planar'\n", ["unknown section [robots]"]),
    ("wrong-type", "[run]\nt_final = 'ten'\n", ["run.t_final", "'ten'"]),
    ("wrong-length", "[initial]\nq0 = [1, 2, 3]\n", ["initial.q0", "[1, 2, 3]"]),
    ("ts-not-multiple", "[actuation]\nsample_period = 1.5e-3\n", ["actuation.sample_period = 0.0015", "run.dt"]),
    ("limit-zero", "[actuation]\ntorque_limit = 0\n", ["actuation.torque_limit", "got 0"]),
    ("limit-negative", "[actuation]\ntorque_limit = [10, -1]\n", ["actuation.torque_limit", "[10, -1]"]),
    ("delay-continuous", "[actuation]\ndelay_samples = 2\n", ["delay_samples = 2"]),
    ("waypoints-order", "[reference]\nkind = 'quintic'\ntimes = [0, 2, 1]\nwaypoints = [[1, 1], [2, 2], [3, 3]]\n",
     ["reference.times", "increasing", "[0.0, 2.0, 1.0]"]),
    ("waypoints-missing", "[reference]\nkind = 'quintic'\ntimes = [0, 2]\n", ["reference.waypoints is missing"]),
    ("fault-joint", "[[fault]]\njoint = 3\ntime = 1.0\n", ["fault[0].joint", "got 3"]),
    ("gain-unknown", "[controller]\nname = 'afxntsm'\n[controller.gains]\nbogus = 1\n",
     ["controller.gains.bogus"]),
    ("gain-range", "[controller.gains]\neta1 = 1.5\n", ["eta1", "1.5"]),
    ("controller", "[controller]\nname = 'pid'\n", ["controller.name", "'pid'"]),
    ("not-toml", "[run\n", ["not valid TOML"]),
]


@pytest.mark.parametrize("name, text, needles", BAD, ids=[b[0] for b in BAD])
def test_bad_problem_file_is_one_line_exit_2(capsys, tmp_path, name, text, needles):
    path = _write(tmp_path, f"{name}.toml", text)
    code, out, err = run_cli(capsys, "simulate", "--problem", path)
    lines = err.strip().splitlines()
    assert code == 2 and out == "" and len(lines) == 1, err
    assert path in lines[0] or name == "gain-range"
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


@pytest.mark.parametrize("rows, needle", [
    ("t,q1,q2\n0,1,1\n1,nan,1\n2,1,1\n", "finite"),
    ("0,1,1\n2,1,1\n1,1,1\n", "strictly increasing"),
])
def test_bad_csv_reference_is_one_line_exit_2(capsys, tmp_path, rows, needle):
    csv = _write(tmp_path, "ref.csv", rows)
    path = _write(tmp_path, "p.toml", "[reference]\nkind = 'csv'\npath = 'ref.csv'\n")
    code, out, err = run_cli(capsys, "simulate", "--problem", path)
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1, err
    assert csv in err and needle in err


@pytest.mark.parametrize("argv", [["--problem", "missing.toml"],
                                  ["--param", "reference.kind='csv'", "reference.path='missing.csv'"]])
def test_missing_files_are_one_line_exit_2(capsys, tmp_path, argv):
    os.chdir(tmp_path)
    code, out, err = run_cli(capsys, "simulate", *argv)
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1 and "missing." in err, err


def test_problem_and_case_together_are_refused(capsys):
    code, _, err = run_cli(capsys, "simulate", "--case", "paper1", "--problem", "x.toml")
    assert code == 2 and "not both" in err


def test_csv_and_quintic_references_run_through_a_problem(capsys, tmp_path):
    """A CSV reference sampled from a sinusoid and the equivalent quintic waypoints: both run end to end
    (status ok, 0.5 s), and the CSV's q_d passes through its samples."""
    t = np.linspace(0, 1, 11)
    q = np.stack([1.4 + 0.1 * np.sin(2 * np.pi * t), 1.2 + 0.1 * np.cos(2 * np.pi * t)], 1)
    np.savetxt(tmp_path / "ref.csv", np.column_stack([t, q]), delimiter=",", header="t,q1,q2", comments="")
    _write(tmp_path, "csv.toml", "[reference]\nkind = 'csv'\npath = 'ref.csv'\n[run]\nt_final = 0.5\n")
    _write(tmp_path, "quintic.toml", "[reference]\nkind = 'quintic'\ntimes = [0.0, 0.25, 0.5]\n"
           "waypoints = [[1.4, 1.3], [1.5, 1.2], [1.4, 1.1]]\n[run]\nt_final = 0.5\n")
    for name in ("csv", "quintic"):
        code, out, err = run_cli(capsys, "simulate", "--problem", str(tmp_path / f"{name}.toml"), "--json")
        assert code == 0, err
        obj = json.loads(out)
        assert obj["status"] == "ok" and obj["problem"]["reference"]["kind"] == name
    ref = afx.load_problem(tmp_path / "csv.toml").reference_object()
    got = np.array([ref.q_d(np.float64(ti)) for ti in t[:6]])
    assert_allclose(got, q[:6], rtol=0, atol=1e-12)


def test_per_joint_gains():
    """[controller.gains] takes one value per joint for the surface and reaching-law gains: equal values
    give the scalar-gain run (to 1e-12, another XLA program), unequal ones another run; λ stays shared."""
    base = afx.paper_problem("paper2").replace({"run.t_final": 0.5})
    runs = {}
    for name, g in (("scalar", {}), ("equal", {"theta1": [6.0, 6.0], "gamma1": [50.0, 50.0]}),
                    ("unequal", {"theta1": [6.0, 4.0], "gamma1": [50.0, 30.0]})):
        p = base.replace({"controller.gains": g})
        runs[name] = afx.simulate(p.system(), *p.initial_state(), p.options()).trajectory
    assert afx.gains(afx.paper_problem("paper2").replace(
        {"controller.gains": {"theta1": [6.0, 4.0]}}).system().controller)["theta1"] == [6.0, 4.0]
    assert_allclose(runs["equal"].q, runs["scalar"].q, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(runs["unequal"].q - runs["scalar"].q)) > 1e-3
    with pytest.raises(ValueError, match=r"controller.gains.lambda1 must be a finite number \(shared by the joints\)"):
        base.replace({"controller.gains": {"lambda1": [1.0, 2.0]}})


def test_a_list_of_faults_acts_per_joint():
    """Two [[fault]] tables: each joint's fault switches on at its own time; post-fault metrics start
    at the first; one fault per joint."""
    p = afx.paper_problem("paper2").replace({"run.t_final": 1.0, "fault": [
        {"joint": 1, "time": 0.25, "bias": 2.0}, {"joint": 2, "time": 0.5, "gain": -0.3, "zeta": 20.0}]})
    f = p.fault_object()
    assert_allclose(f.profile(np.float64(0.3)), [1.0, 0.0], rtol=0, atol=0)
    assert_allclose(f.profile(np.float64(0.6)), [1.0, 1 - np.exp(-20 * 0.1)], rtol=1e-12, atol=0)
    sol = afx.simulate(p.system(), *p.initial_state(), p.options())
    assert sol.status == "ok" and np.all(np.isfinite(sol.metrics.post_fault_peak))
    with pytest.raises(ValueError, match="one fault per joint"):
        p.replace({"fault": [{"joint": 2, "time": 1.0}, {"joint": 2, "time": 2.0}]})


@pytest.mark.parametrize("model", ["paper2dof", "planar"])
def test_payload_is_a_point_mass_at_the_link_tip(model):
    """robot.payload = (0, 0.8) kg: the true arm's kinetic and potential energy equal the payload-free
    arm's plus those of a 0.8 kg point at the tip of link 2 (computed here by hand), to 1e-12; the
    nominal model knows neither payload nor true inertia (J / inertia_ratio)."""
    base = afx.paper_problem("paper2").replace({"robot.model": model})
    p = base.replace({"robot.payload": [0.0, 0.8], "robot.inertia_ratio": [1.0, 2.0]})
    arm, loaded = base.plant(), p.plant()
    rng = np.random.default_rng(0)
    for q, dq in zip(rng.uniform(-3, 3, (5, 2)), rng.uniform(-2, 2, (5, 2))):
        c1, c12, s1, s12 = np.cos(q[0]), np.cos(q.sum()), np.sin(q[0]), np.sin(q.sum())
        v = np.array([-s1 * dq[0] - s12 * dq.sum(), c1 * dq[0] + c12 * dq.sum()])  # l1 = l2 = 1 m
        t_arm, t_loaded = (0.5 * dq @ np.asarray(a.M(q)) @ dq for a in (arm, loaded))
        assert_allclose(t_loaded, t_arm + 0.5 * 0.8 * v @ v, rtol=1e-12, atol=0)
        assert_allclose(loaded.potential_energy(q), arm.potential_energy(q) + 0.8 * 9.8 * (s1 + s12),
                        rtol=1e-12, atol=1e-12)
    nominal = p.plant(nominal=True)
    m_nom = nominal.m if model == "planar" else np.array([nominal.m1, nominal.m2])
    assert_allclose(m_nom, np.array([0.5, 1.5]) / 1.25, rtol=1e-15, atol=0)
    J_nom = nominal.J if model == "planar" else np.array([nominal.J1, nominal.J2])
    assert_allclose(J_nom, [5.0, 2.5], rtol=0, atol=0)


def test_actuation_numbers_are_scenario_parameters():
    """[scenario.torque_limit] and [scenario.noise_q] sampled on a problem without actuation: the batch
    gets an actuation with per-member limits and noise stds (and keys); all-zero draws keep none;
    mixing continuous and sampled members is refused."""
    p = afx.paper_problem("paper2").replace({"scenario": {
        "torque_limit": {"dist": "uniform", "low": 100.0, "high": 300.0},
        "noise_q": {"dist": "uniform", "low": 0.0, "high": 1e-4}}})
    inputs = afx.sample_inputs(p.scenarios(), 6, 0)
    system, _, _ = afx.scenario_systems(inputs, "afxntsm", p.system())
    act = system.actuation
    assert_allclose(act.torque_limit, inputs["torque_limit"], rtol=0, atol=0)
    assert_allclose(act.noise_q, inputs["noise_q"], rtol=0, atol=0)
    assert act.sample_period is None and np.all((inputs["torque_limit"] >= 100) & (inputs["torque_limit"] <= 300))
    plain, _, _ = afx.scenario_systems(afx.sample_inputs(afx.paper_problem("paper2").scenarios(), 3, 0), "afxntsm",
                                       p.system())
    assert plain.actuation is None
    mixed = p.replace({"scenario": {"sample_period": {"dist": "choice", "values": [0.0, 1e-3]}}})
    with pytest.raises(ValueError, match="sample_period must be > 0 in every scenario or 0"):
        afx.sample_inputs(mixed.scenarios(), 16, 0)


ROBOTS = os.path.join(EXAMPLES, "robots")


def test_urdf_robot_in_a_problem(capsys):
    """[robot] model = "urdf": the paper's arm as a URDF gives the closed-form run (1 s, to 1e-12); the
    6-joint example with its fingers locked runs through simulate; its nominal model scales the file's
    masses by 1 / mass_ratio and its actuation defaults to the file's effort, damping and friction (the
    problem's own values win); bad robot sections are one line, exit 2."""
    paper = afx.paper_problem("paper2").replace({"run.t_final": 1.0})
    urdf = paper.replace({"robot.model": "urdf", "robot.urdf": os.path.join(ROBOTS, "paper2dof.urdf"),
                          "robot.gravity": [0.0, -9.8, 0.0]})
    assert isinstance(urdf.plant(), afx.RigidBodyArm) and urdf.n == 2
    a = afx.simulate(paper.system(), *paper.initial_state(), paper.options()).trajectory
    b = afx.simulate(urdf.system(), *urdf.initial_state(), urdf.options()).trajectory
    assert_allclose(b.q, a.q, rtol=1e-12, atol=1e-12)
    assert_allclose(b.outputs.u, a.outputs.u, rtol=1e-9, atol=1e-9)
    arm6 = os.path.join(ROBOTS, "arm6_gripper.urdf")
    code, out, err = run_cli(capsys, "simulate", "--robot", arm6, "--param",
                             "robot.locked={finger_left_joint = 0.01, finger_right_joint = 0.01}",
                             "--t-final", "0.2", "--json")
    assert code == 0, err
    obj = json.loads(out)
    assert obj["status"] == "ok" and len(obj["rms"]) == 6 and obj["problem"]["robot"]["links"] == 6
    p6 = afx.Problem.from_dict(obj["problem"])
    assert_allclose(p6.plant(nominal=True).mass, p6.plant().mass / 1.25, rtol=1e-15, atol=0)
    lim = p6.plant().limits  # SPEC §12: the file's effort, damping and friction are the default actuation
    act = obj["problem"]["actuation"]
    assert (act["torque_limit"], act["viscous"], act["coulomb"]) == (list(lim.effort), list(lim.damping),
                                                                     list(lim.friction))
    assert lim.effort[0] == 150.0 and lim.damping[0] == 0.5 and lim.friction[0] == 0.2
    assert np.all(np.asarray(obj["max_abs_u"]) <= np.asarray(lim.effort))
    mine = afx.Problem.from_dict({**obj["problem"], "actuation": {"torque_limit": 10.0}})  # the problem's own value wins
    assert mine.actuation["torque_limit"] == [10.0] * 6 and mine.actuation["viscous"] == list(lim.damping)
    assert urdf.actuation_object() is None  # a URDF without <limit>/<dynamics>: the ideal loop, as before
    for argv, needle in ((["--robot", arm6], "branch"), (["--param", "robot.model='urdf'"], "robot.urdf is missing"),
                         (["--robot", os.path.join(ROBOTS, "paper2dof.urdf"), "--param", "robot.m=[1, 2]"],
                          "robot.m does not apply")):
        code, out, err = run_cli(capsys, "simulate", "--t-final", "0.1", *argv)
        assert code == 2 and out == "" and len(err.strip().splitlines()) == 1 and needle in err, err


@pytest.mark.parametrize("robot, n", [("ur5", 6), ("panda", 7)])
def test_shipped_robot_problems_run(capsys, robot, n):
    """examples/robots/{ur5,panda}.toml (URDF arms, effort torque limits, a joint-2 fault) run through
    simulate (0.3 s): ok, n joints, torques within the URDF's effort."""
    path = os.path.join(ROBOTS, f"{robot}.toml")
    code, out, err = run_cli(capsys, "simulate", "--problem", path, "--t-final", "0.3", "--json")
    assert code == 0, err
    obj = json.loads(out)
    effort = afx.load_problem(path).plant().limits.effort
    assert obj["status"] == "ok" and len(obj["rms"]) == n
    assert np.all(np.asarray(obj["max_abs_u"]) <= np.asarray(effort))


@pytest.mark.slow
def test_gradient_through_the_ur5_loop_matches_finite_differences():
    """AFxNTSM (φ = 0.05) on the UR5 problem over 0.2 s: d RMS / d(gains, q0) finite and within rtol 1e-4
    of central differences (h = 1e-5·|gain|, 1e-6 rad) for every gain with a resolvable gradient (slow:
    the 6-joint gradient compiles in ~40 s)."""
    import equinox as eqx
    import jax.numpy as jnp

    p = afx.load_problem(os.path.join(ROBOTS, "ur5.toml"))
    system = p.system()
    ctrl = afx.set_gains(system.controller, phi=0.05)
    q0, dq0 = p.initial_state()
    opts = afx.SimOptions(t1=0.2)

    def loss(ctrl, q0):
        m, status, _ = afx.rollout(eqx.tree_at(lambda s: s.controller, system, ctrl), q0, dq0, opts)
        return jnp.mean(m.rms)

    f, (gc, gq) = jax.jit(loss), jax.jit(jax.grad(loss, argnums=(0, 1)))(ctrl, q0)
    for name in ("theta1", "theta2", "gamma1", "gamma2"):
        v = float(getattr(ctrl, name))
        h = 1e-5 * abs(v)
        fd = (f(afx.set_gains(ctrl, **{name: v + h}), q0) - f(afx.set_gains(ctrl, **{name: v - h}), q0)) / (2 * h)
        assert_allclose(float(getattr(gc, name)), fd, rtol=1e-4, atol=0, err_msg=name)
    for j in range(6):
        e = jnp.zeros(6).at[j].set(1e-6)
        assert_allclose(float(gq[j]), (f(ctrl, q0 + e) - f(ctrl, q0 - e)) / 2e-6, rtol=1e-4, atol=0)
