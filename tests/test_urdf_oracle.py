"""`load_urdf` + `RigidBodyArm` against Pinocchio (PyPI `pin`), an independent rigid-body library.

24 random serial chains (4 joint-kind patterns × 6; random unit axes, origins xyz/rpy,
masses, centres of mass and physical inertias in rotated inertial frames; revolute,
continuous and prismatic joints; fixed intermediate links, fixed side branches and
massless frames sprinkled in; half with a random gravity vector), written as URDF files and
loaded by both, at 10 random states each: M (Pinocchio's crba fills the upper triangle),
C q̇ + G (rnea at zero acceleration, = nonLinearEffects), G (computeGeneralizedGravity) and
q̈ (aba). Tolerance: rtol 1e-10 with an atol floor of 1e-10·max|·| over the compared batch.
Locked gripper fingers are compared with `pin.buildReducedModel`.
"""

import os

import equinox as eqx
import jax
import numpy as np
import pytest
from conftest import assert_allclose

pin = pytest.importorskip("pinocchio")

from test_urdf import (
    ARM6_URDF,
    FINGERS,
    PATTERNS,
    random_chain_urdf,
    random_states,
    structural,
)

from afxntsm_jax._urdf import load_urdf

RTOL = 1e-10
CHAINS_PER_PATTERN = 6
STATES = 10


@pytest.fixture(scope="module")
def ours():
    """M, C q̇ + G, G and q̈ of an arm at a batch of states, jitted once per arm structure."""

    @eqx.filter_jit
    def f(arm, q, dq, tau):
        G = arm.G(q)
        return dict(M=arm.M(q), nle=arm.Cqdot(q, dq) + G, G=G, ddq=arm.forward_dynamics(q, dq, tau))

    return f


def pinocchio(model, arm, q, dq, tau):
    """The same quantities from Pinocchio, our joint order (continuous joints: nq = 2, (cos, sin))."""
    data = model.createData()
    idx_v = []
    out = dict(M=[], nle=[], G=[], ddq=[])
    for qs, dqs, taus in zip(q, dq, tau):
        qp, vp, tp = pin.neutral(model), np.zeros(model.nv), np.zeros(model.nv)
        idx_v = []
        for k, name in enumerate(arm.joint_names):
            jm = model.joints[model.getJointId(name)]
            if jm.nq == 2:
                qp[jm.idx_q:jm.idx_q + 2] = np.cos(qs[k]), np.sin(qs[k])
            else:
                qp[jm.idx_q] = qs[k]
            vp[jm.idx_v], tp[jm.idx_v] = dqs[k], taus[k]
            idx_v.append(jm.idx_v)
        assert model.nv == arm.n and sorted(idx_v) == list(range(arm.n))
        ix = np.ix_(idx_v, idx_v)
        M = pin.crba(model, data, qp)
        out["M"].append(np.triu(M)[ix] + np.triu(M, 1).T[ix])
        out["nle"].append(pin.rnea(model, data, qp, vp, np.zeros(model.nv))[idx_v])
        out["G"].append(pin.computeGeneralizedGravity(model, data, qp)[idx_v])
        out["ddq"].append(pin.aba(model, data, qp, vp, tp)[idx_v])
    return {k: np.stack(v) for k, v in out.items()}


def compare(got, want, what):
    for key in want:
        g, w = np.asarray(got[key]), want[key]
        assert_allclose(g, w, rtol=RTOL, atol=RTOL * np.max(np.abs(w)), err_msg=f"{what}: {key}")


@pytest.mark.parametrize("pattern", range(len(PATTERNS)))
def test_random_chains_match_pinocchio(pattern, ours, tmp_path):
    kinds = PATTERNS[pattern]
    for c in range(CHAINS_PER_PATTERN):
        rng = np.random.default_rng(1000 * pattern + c)
        path = tmp_path / f"chain{c}.urdf"
        path.write_text(random_chain_urdf(rng, kinds))
        gravity = (0.0, 0.0, -9.81) if c % 2 == 0 else tuple(rng.uniform(-10, 10, 3))
        arm = load_urdf(path, gravity=gravity)
        model = pin.buildModelFromUrdf(str(path))
        model.gravity.linear = np.asarray(gravity)
        assert arm.n == len(kinds) and model.nv == len(kinds)
        assert arm.joint_names == tuple(f"j{k}" for k in range(len(kinds)))
        q, dq, tau = random_states(rng, arm.n, STATES)
        want = pinocchio(model, arm, q, dq, tau)
        got = ours(structural(arm), q, dq, tau)
        compare(got, want, f"pattern {pattern}, chain {c}")


@pytest.mark.parametrize("which", ["arm6_gripper", "random"])
def test_locked_fingers_match_reduced_model(which, ours, tmp_path):
    """Fingers locked at 0.01 m: our merged chain equals Pinocchio's full model reduced by
    `buildReducedModel` with those joints held at 0.01 m."""
    if which == "random":
        path = tmp_path / "gripper.urdf"
        path.write_text(random_chain_urdf(np.random.default_rng(99), PATTERNS[2], gripper=True))
    else:
        path = ARM6_URDF
    arm = load_urdf(path, locked=FINGERS)
    full = pin.buildModelFromUrdf(str(path))
    assert full.nv == arm.n + 2
    q_ref = pin.neutral(full)
    ids = []
    for name, pos in FINGERS.items():
        jid = full.getJointId(name)
        q_ref[full.joints[jid].idx_q] = pos
        ids.append(jid)
    reduced = pin.buildReducedModel(full, ids, q_ref)
    rng = np.random.default_rng(4)
    q, dq, tau = random_states(rng, arm.n, STATES)
    compare(jax.device_get(ours(arm, q, dq, tau)), pinocchio(reduced, arm, q, dq, tau), which)


ROBOTS = os.path.join(os.path.dirname(__file__), "..", "examples", "robots")
PANDA_FINGERS = {"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02}


@pytest.mark.parametrize("name, locked", [("ur5", {}), ("panda", PANDA_FINGERS)])
def test_shipped_arms_match_pinocchio(name, locked, ours):
    """The shipped UR5 and Panda (example-robot-data's kinematics and inertials): M, C q̇ + G, G and q̈
    against Pinocchio at 10 random states inside the joint limits (the Panda's fingers locked at 2 cm
    in both) to the 1e-10 relative of the random chains."""
    path = os.path.join(ROBOTS, f"{name}.urdf")
    arm = load_urdf(path, locked=locked)
    model = pin.buildModelFromUrdf(path)
    if locked:
        q_ref = pin.neutral(model)
        ids = [model.getJointId(j) for j in locked]
        for j, pos in zip(ids, locked.values()):
            q_ref[model.joints[j].idx_q] = pos
        model = pin.buildReducedModel(model, ids, q_ref)
    assert arm.n == model.nv == {"ur5": 6, "panda": 7}[name]
    rng = np.random.default_rng(7)
    lo, hi = np.maximum(arm.limits.lower, -np.pi), np.minimum(arm.limits.upper, np.pi)
    q = rng.uniform(lo, hi, (STATES, arm.n))
    dq, tau = rng.uniform(-2, 2, (STATES, arm.n)), rng.uniform(-20, 20, (STATES, arm.n))
    compare(jax.device_get(ours(arm, q, dq, tau)), pinocchio(model, arm, q, dq, tau), name)
