"""URDF loader and rigid-body arm (SPEC §12) without an oracle library.

The paper's arm as a URDF equals `TwoLinkArm`; rigid-body invariants on random chains
(M SPD, Ṁ − 2C skew, G = ∇P, energy conservation, vmap, grad); loader semantics
(rpy, axis, inertial frames, fixed merging, locking, limits) and one error per bad-URDF
class. The comparison with Pinocchio is in test_urdf_oracle.py (it imports the random
chain generator below).
"""

import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_allclose

import afxntsm_jax as afx
from afxntsm_jax._rigid_body import JointLimits, RigidBodyArm
from afxntsm_jax._urdf import load_urdf, load_urdf_string, rpy_matrix

ROBOTS = os.path.join(os.path.dirname(__file__), os.pardir, "examples", "robots")
PAPER_URDF = os.path.join(ROBOTS, "paper2dof.urdf")
ARM6_URDF = os.path.join(ROBOTS, "arm6_gripper.urdf")
FINGERS = {"finger_left_joint": 0.01, "finger_right_joint": 0.01}


# --- random serial chains as URDF text (shared with test_urdf_oracle.py) -----------------

def _f(x):
    return " ".join(repr(float(v)) for v in np.atleast_1d(x))


def _origin(xyz, rpy):
    return f'<origin xyz="{_f(xyz)}" rpy="{_f(rpy)}"/>'


def _inertia(I):
    return (f'<inertia ixx="{_f(I[0, 0])}" ixy="{_f(I[0, 1])}" ixz="{_f(I[0, 2])}" iyy="{_f(I[1, 1])}" '
            f'iyz="{_f(I[1, 2])}" izz="{_f(I[2, 2])}"/>')


def random_inertial(rng):
    """A physical <inertial>: principal moments m(σy+σz), m(σx+σz), m(σx+σy) (triangle
    inequality by construction), rotated by a random rotation, written in a frame with
    random rpy about a random centre of mass."""
    m = rng.uniform(0.2, 3.0)
    s = rng.uniform(0.002, 0.05, 3)
    A = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    I = A @ (m * np.diag([s[1] + s[2], s[0] + s[2], s[0] + s[1]])) @ A.T
    return (f'<inertial>{_origin(rng.uniform(-0.2, 0.2, 3), rng.uniform(-np.pi, np.pi, 3))}'
            f'<mass value="{_f(m)}"/>{_inertia(I)}</inertial>')


def _joint(name, kind, parent, child, rng, axis=None):
    xyz, rpy = rng.uniform(-0.4, 0.4, 3), rng.uniform(-np.pi, np.pi, 3)
    body = f'<parent link="{parent}"/><child link="{child}"/>{_origin(xyz, rpy)}'
    if kind != "fixed":
        a = rng.normal(size=3) if axis is None else np.asarray(axis, float)
        body += f'<axis xyz="{_f(a / np.linalg.norm(a))}"/>'
        lo, hi = (-2.5, 2.5) if kind == "revolute" else (-0.3, 0.3)
        body += (f'<limit effort="{_f(rng.uniform(5, 50))}" velocity="{_f(rng.uniform(1, 3))}"'
                 + (f' lower="{lo}" upper="{hi}"' if kind != "continuous" else "") + "/>")
        body += f'<dynamics damping="{_f(rng.uniform(0, 1))}" friction="{_f(rng.uniform(0, 1))}"/>'
    return f'<joint name="{name}" type="{kind}">{body}</joint>'


def random_chain_urdf(rng, kinds, gripper=False):
    """URDF text of a serial chain with moving joints of the given kinds ('revolute',
    'continuous', 'prismatic'), with fixed joints sprinkled in: a fixed mount on the base,
    fixed intermediate links (some with, some without <inertial>), fixed side branches of
    one or two links. ``gripper``: a palm with two prismatic fingers at the end (a branch,
    to be locked)."""
    parts = [f'<link name="base">{random_inertial(rng)}</link>', f'<link name="mount">{random_inertial(rng)}</link>',
             _joint("mount_joint", "fixed", "base", "mount", rng)]
    parent = "mount"
    for k, kind in enumerate(kinds):
        if rng.uniform() < 0.4:  # a fixed intermediate link before the moving joint
            mid = f"pre{k}"
            parts += [f'<link name="{mid}">{random_inertial(rng) if rng.uniform() < 0.5 else ""}</link>',
                      _joint(f"pre{k}_joint", "fixed", parent, mid, rng)]
            parent = mid
        link = f"link{k}"
        parts += [f'<link name="{link}">{random_inertial(rng)}</link>', _joint(f"j{k}", kind, parent, link, rng)]
        parent = link
        if rng.uniform() < 0.5:  # a fixed side branch, one or two links deep
            parts += [f'<link name="side{k}a">{random_inertial(rng)}</link>',
                      _joint(f"side{k}a_joint", "fixed", link, f"side{k}a", rng)]
            if rng.uniform() < 0.5:
                parts += [f'<link name="side{k}b">{random_inertial(rng) if rng.uniform() < 0.7 else ""}</link>',
                          _joint(f"side{k}b_joint", "fixed", f"side{k}a", f"side{k}b", rng)]
    parts += ['<link name="tool"/>', _joint("tool_joint", "fixed", parent, "tool", rng)]
    if gripper:
        parts += [f'<link name="palm">{random_inertial(rng)}</link>', _joint("palm_joint", "fixed", parent, "palm", rng)]
        for side in ("left", "right"):
            parts += [f'<link name="finger_{side}">{random_inertial(rng)}</link>',
                      _joint(f"finger_{side}_joint", "prismatic", "palm", f"finger_{side}", rng)]
    return '<?xml version="1.0"?>\n<robot name="random">\n' + "\n".join(parts) + "\n</robot>\n"


#: Joint-kind patterns of the random chains (the loaded arm's structure is the pattern with
#: continuous as revolute, so chains of one pattern share one compiled function).
PATTERNS = (
    ("revolute",),
    ("prismatic", "continuous", "revolute"),
    ("revolute", "revolute", "prismatic", "continuous", "revolute"),
    ("continuous", "prismatic", "revolute", "revolute", "prismatic", "revolute", "revolute"),
)


def structural(arm):
    """The arm without its names and limits (static fields), so that every random chain of
    one pattern hits the same jit cache entry."""
    return RigidBodyArm(arm.mass, arm.com, arm.inertia, arm.joint_rotation, arm.joint_translation,
                        arm.axis, arm.joint_types, g=arm.g)


def random_states(rng, n, count):
    q = rng.uniform(-np.pi, np.pi, (count, n))
    return q, rng.uniform(-2, 2, (count, n)), rng.uniform(-5, 5, (count, n))


# --- fixtures ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def paper_arm():
    return load_urdf(PAPER_URDF, gravity=(0.0, -9.8, 0.0))


@pytest.fixture(scope="module")
def arm6():
    return load_urdf(ARM6_URDF, locked=FINGERS)


@pytest.fixture(scope="module")
def chains(tmp_path_factory):
    """Four random chains (one per pattern), loaded from files."""
    rng = np.random.default_rng(12)
    d = tmp_path_factory.mktemp("urdf")
    out = []
    for i, kinds in enumerate(PATTERNS):
        path = d / f"chain{i}.urdf"
        path.write_text(random_chain_urdf(rng, kinds))
        out.append(load_urdf(path))
    return out


@pytest.fixture(scope="module")
def dyn():
    """Jitted per-state quantities of one arm, shared by the invariant tests."""

    def one(arm, q, dq, tau):
        M, Mdot = jax.jvp(arm.M, (q,), (dq,))
        return dict(M=M, Mdot=Mdot, C=arm.C(q, dq), Cqdot=arm.Cqdot(q, dq), G=arm.G(q),
                    gradP=jax.grad(arm.potential_energy)(q), T=arm.kinetic_energy(q, dq),
                    tau_id=arm.inverse_dynamics(q, dq, arm.forward_dynamics(q, dq, tau)))

    return eqx.filter_jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))


# --- the paper's arm -----------------------------------------------------------------------

def test_paper2dof_urdf_is_the_paper_arm(paper_arm):
    """paper2dof.urdf with gravity −9.8 ŷ equals `paper_plant()` (true masses, Lagrangian M11)."""
    plant = afx.paper_plant()
    assert paper_arm.n == 2 and paper_arm.joint_names == ("q1", "q2")
    q, dq, tau = random_states(np.random.default_rng(0), 2, 20)

    @eqx.filter_jit
    def quantities(arm):
        return dict(M=arm.M(q), G=arm.G(q), Cqdot=arm.Cqdot(q, dq), C=arm.C(q, dq),
                    forward_dynamics=arm.forward_dynamics(q, dq, tau), energy=arm.energy(q, dq))

    got, want = quantities(paper_arm), quantities(plant)
    for name in want:
        assert_allclose(got[name], want[name], rtol=1e-12, atol=1e-12, err_msg=name)


# --- rigid-body invariants on random chains and the 6-DOF example ----------------------------

@pytest.mark.parametrize("which", ["chain1", "chain3"])
def test_rigid_body_invariants(which, chains, dyn):
    """M symmetric positive definite, Ṁ − 2C skew (Ṁ by jax.jvp), C q̇ = Cqdot, G = ∇P,
    T = ½ q̇ᵀ M q̇, inverse ∘ forward dynamics = id, at 8 random states."""
    arm = structural(chains[int(which[-1])])
    rng = np.random.default_rng(3)
    q, dq, tau = random_states(rng, arm.n, 8)
    r = jax.tree.map(np.asarray, dyn(arm, q, dq, tau))
    M = r["M"]
    scale = np.max(np.abs(M))
    assert_allclose(M, np.swapaxes(M, -1, -2), rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    skew = r["Mdot"] - 2 * r["C"]
    floor = 1e-12 * scale * np.max(np.abs(dq))
    assert_allclose(skew, -np.swapaxes(skew, -1, -2), rtol=0, atol=floor)
    assert_allclose(np.einsum("bij,bj->bi", r["C"], dq), r["Cqdot"], rtol=1e-10, atol=floor * np.max(np.abs(dq)))
    assert_allclose(r["gradP"], r["G"], rtol=1e-10, atol=1e-10 * np.max(np.abs(r["G"])))
    assert_allclose(r["T"], 0.5 * np.einsum("bi,bij,bj->b", dq, M, dq), rtol=1e-12, atol=0)
    assert_allclose(r["tau_id"], tau, rtol=1e-9, atol=1e-9 * np.max(np.abs(tau)))


def test_energy_conserved_without_torque(arm6):
    """τ = 0, no friction: 200 RK4 steps of 1 ms (0.2 s) from a random state change T + P by
    less than 1e-9 of the energy scale |T| + |P| (RK4's local error is O(h⁵))."""
    arm = arm6
    rng = np.random.default_rng(5)
    x0 = (jnp.asarray(rng.uniform(-1, 1, arm.n)), jnp.asarray(rng.uniform(-1, 1, arm.n)))
    h = 1e-3

    def f(x):
        return x[1], arm.forward_dynamics(x[0], x[1], jnp.zeros(arm.n))

    def step(x, _):
        k1 = f(x)
        k2 = f(jax.tree.map(lambda a, k: a + 0.5 * h * k, x, k1))
        k3 = f(jax.tree.map(lambda a, k: a + 0.5 * h * k, x, k2))
        k4 = f(jax.tree.map(lambda a, k: a + h * k, x, k3))
        return jax.tree.map(lambda a, b, c, d, e: a + h / 6 * (b + 2 * c + 2 * d + e), x, k1, k2, k3, k4), None

    @jax.jit
    def run(x0):
        x1 = jax.lax.scan(step, x0, None, length=200)[0]
        scale = jnp.abs(arm.kinetic_energy(*x0)) + jnp.abs(arm.potential_energy(x0[0]))
        return x1, arm.energy(*x1) - arm.energy(*x0), scale

    x1, drift, scale = run(x0)
    assert float(jnp.max(jnp.abs(x1[0] - x0[0]))) > 1e-2  # it moved
    assert abs(float(drift)) < 1e-9 * float(scale)


def test_vmap_states_and_arms_and_grad(chains):
    """Batches of states (vmap, or leading axes) and of arm parameters (vmap over the arm)
    equal a loop; gradients through forward dynamics w.r.t. every leaf and the state are
    finite, also at q = q̇ = τ = 0."""
    arm = structural(chains[2])
    rng = np.random.default_rng(7)
    q, dq, tau = random_states(rng, arm.n, 4)
    scales = jnp.asarray([0.5, 1.0, 2.0])
    gs = jnp.asarray([[0, 0, -9.81], [0, 0, 0], [1.0, -2.0, -9.0]])

    def edit(s, g):  # masses scaled, gravity changed
        return eqx.tree_at(lambda a: (a.mass, a.g), arm, (arm.mass * s, g))

    def fd(a, q, dq, t):
        return a.forward_dynamics(q, dq, t)

    @eqx.filter_jit
    def batched(q, dq, tau):
        return (jax.vmap(fd, in_axes=(None, 0, 0, 0))(arm, q, dq, tau), fd(arm, q, dq, tau),
                jax.vmap(lambda s, g: fd(edit(s, g), q[0], dq[0], tau[0]))(scales, gs))

    one = eqx.filter_jit(fd)
    by_vmap, by_axes, per_arm = batched(q, dq, tau)
    loop = np.stack([one(arm, q[i], dq[i], tau[i]) for i in range(4)])
    floor = 1e-12 * np.max(np.abs(loop))
    assert_allclose(by_vmap, loop, rtol=1e-12, atol=floor)
    assert_allclose(by_axes, loop, rtol=1e-12, atol=floor)
    arm_loop = np.stack([one(edit(scales[i], gs[i]), q[0], dq[0], tau[0]) for i in range(3)])
    assert_allclose(per_arm, arm_loop, rtol=1e-12, atol=1e-12 * np.max(np.abs(arm_loop)))

    @eqx.filter_jit
    def grads(a, q, dq, tau):
        return jax.grad(lambda a, q: jnp.sum(a.forward_dynamics(q, dq, tau) ** 2), argnums=(0, 1))(a, q)

    ga, gq = grads(arm, q[0], dq[0], tau[0])
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves((ga, gq)))
    assert np.any(np.asarray(ga.mass) != 0) and np.any(np.asarray(gq) != 0)
    zero = jnp.zeros(arm.n)
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(grads(arm, zero, zero, zero)))


# --- loader semantics ------------------------------------------------------------------------

def _robot(*parts):
    return '<robot name="t">' + "".join(parts) + "</robot>"


_INERTIAL = ('<inertial><origin xyz="0.1 0.02 -0.03"/><mass value="1.2"/>'
             '<inertia ixx="0.03" ixy="0.001" ixz="0" iyy="0.02" iyz="0.002" izz="0.025"/></inertial>')


def _link(name, inertial=_INERTIAL):
    return f'<link name="{name}">{inertial}</link>'


def _rev(name, parent, child, extra='<axis xyz="0 0 1"/>', kind="revolute"):
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'{extra}<limit effort="10" velocity="2" lower="-1" upper="1"/></joint>')


def test_rpy_convention_and_axis_normalised():
    R = rpy_matrix((0.3, -0.4, 1.1))
    cr, sr, cp, sp, cy, sy = np.cos(0.3), np.sin(0.3), np.cos(-0.4), np.sin(-0.4), np.cos(1.1), np.sin(1.1)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    assert_allclose(R, Rz @ Ry @ Rx, rtol=0, atol=1e-15)
    arm = load_urdf_string(_robot(_link("b"), _link("l"),
                                  _rev("j", "b", "l", '<origin xyz="1 2 3" rpy="0.3 -0.4 1.1"/><axis xyz="0 0 2"/>')))
    assert_allclose(arm.joint_rotation[0], R, rtol=0, atol=1e-15)
    assert_allclose(arm.joint_translation[0], [1, 2, 3], rtol=0, atol=0)
    assert_allclose(arm.axis[0], [0, 0, 1], rtol=0, atol=0)
    default_axis = load_urdf_string(_robot(_link("b"), _link("l"), _rev("j", "b", "l", "")))
    assert_allclose(default_axis.axis[0], [1, 0, 0], rtol=0, atol=0)


def test_inertial_origin_rotates_inertia():
    """An <inertial> with rpy equals the same body written with the tensor already in link axes."""
    R = rpy_matrix((0.5, 0.2, -0.7))
    I = np.array([[0.03, 0.001, 0.0], [0.001, 0.02, 0.002], [0.0, 0.002, 0.025]])
    Il = R @ I @ R.T

    def inertial(rpy, I):
        return f'<inertial><origin xyz="0.1 0.02 -0.03" rpy="{rpy}"/><mass value="1.2"/>{_inertia(I)}</inertial>'

    a = load_urdf_string(_robot(_link("b"), _link("l", inertial("0.5 0.2 -0.7", I)), _rev("j", "b", "l")))
    b = load_urdf_string(_robot(_link("b"), _link("l", inertial("0 0 0", Il)), _rev("j", "b", "l")))
    assert_allclose(a.inertia, b.inertia, rtol=0, atol=1e-15)
    assert_allclose(a.com, [[0.1, 0.02, -0.03]], rtol=0, atol=0)


def test_fixed_links_merge_by_parallel_axis():
    """A link split into two pieces joined by a fixed joint (and a massless tool frame) equals one
    link with the combined mass, centre of mass and inertia; the base and what is fixed to it
    do not enter; a moving joint after a fixed link composes the placements."""
    m1, c1 = 1.0, np.array([0.1, 0.0, 0.0])
    m2, c2 = 3.0, np.array([0.0, 0.2, 0.1])  # piece 2's COM in the piece-2 frame
    R2, t2 = rpy_matrix((0.0, 0.0, np.pi / 2)), np.array([0.5, 0.0, 0.0])
    I1, I2 = np.diag([0.01, 0.02, 0.02]), np.diag([0.03, 0.03, 0.05])
    c2l = R2 @ c2 + t2
    com = (m1 * c1 + m2 * c2l) / (m1 + m2)

    def pa(m, d):
        return m * (d @ d * np.eye(3) - np.outer(d, d))

    I = I1 + pa(m1, c1 - com) + R2 @ I2 @ R2.T + pa(m2, c2l - com)

    def inertial(m, c, I):
        return f'<inertial><origin xyz="{_f(c)}"/><mass value="{_f(m)}"/>{_inertia(I)}</inertial>'

    split = load_urdf_string(_robot(
        _link("b"), _link("cam"), '<joint name="cam_j" type="fixed"><parent link="b"/><child link="cam"/></joint>',
        _link("l", inertial(m1, c1, I1)), _link("l2", inertial(m2, c2, I2)), _link("tool", ""),
        _rev("j", "b", "l"),
        f'<joint name="f" type="fixed"><parent link="l"/><child link="l2"/>{_origin(t2, (0, 0, np.pi / 2))}</joint>',
        '<joint name="t" type="fixed"><parent link="l2"/><child link="tool"/><origin xyz="1 0 0"/></joint>',
        _link("next"), _rev("j2", "tool", "next", '<origin xyz="0 0.1 0"/><axis xyz="1 0 0"/>', kind="prismatic")))
    assert split.n == 2 and split.joint_names == ("j", "j2") and split.link_names == ("l", "next")
    assert split.joint_types == ("revolute", "prismatic")
    assert_allclose(split.mass[0], m1 + m2, rtol=1e-15, atol=0)
    assert_allclose(split.com[0], com, rtol=0, atol=1e-15)
    assert_allclose(split.inertia[0], I, rtol=0, atol=1e-15)
    # j2 sits at tool = l2 ∘ (1, 0, 0), then (0, 0.1, 0): in l's frame t2 + R2 (1, 0.1, 0)
    assert_allclose(split.joint_translation[1], t2 + R2 @ np.array([1.0, 0.1, 0.0]), rtol=0, atol=1e-15)
    assert_allclose(split.joint_rotation[1], R2, rtol=0, atol=1e-15)


def test_limits_and_dynamics():
    arm = load_urdf(ARM6_URDF, locked=FINGERS)
    assert isinstance(arm.limits, JointLimits)
    assert arm.joint_names == tuple(f"joint{i}" for i in range(1, 7))
    assert arm.limits.effort[0] == 150.0 and arm.limits.velocity[0] == 3.15
    assert arm.limits.lower[1] == -2.0 and arm.limits.upper[1] == 2.0
    assert arm.limits.damping[0] == 0.5 and arm.limits.friction[0] == 0.2
    assert arm.limits.lower[5] == -np.inf and arm.limits.upper[5] == np.inf  # continuous wrist
    bare = load_urdf_string(_robot(_link("b"), _link("l"),
                                   '<joint name="j" type="prismatic"><parent link="b"/><child link="l"/></joint>'))
    assert bare.limits == JointLimits.unlimited(1) and bare.joint_types == ("prismatic",)


def test_locked_gripper_is_one_chain():
    """Two prismatic fingers branch from the palm: an error unless locked; locked at 0.01 m they
    merge into the last link, equal to the fingers written as fixed joints at that offset."""
    with pytest.raises(ValueError, match=r"arm6_gripper.urdf: link 'link6': moving joints .*finger_left_joint"):
        load_urdf(ARM6_URDF)
    locked = load_urdf(ARM6_URDF, locked=FINGERS)
    assert locked.n == 6 and locked.link_names[-1] == "link6"
    with open(ARM6_URDF) as f:
        text = f.read()
    # the same fingers as fixed joints, moved 0.01 m along their axes by hand
    fixed = (text.replace('type="prismatic"', 'type="fixed"')
             .replace('<origin xyz="0 0.02 0.08" rpy="0 0 0"/>', '<origin xyz="0 0.03 0.08" rpy="0 0 0"/>')
             .replace('<origin xyz="0 -0.02 0.08" rpy="0 0 0"/>', '<origin xyz="0 -0.03 0.08" rpy="0 0 0"/>'))
    assert fixed.count('type="fixed"') == text.count('type="fixed"') + 2
    by_hand = load_urdf_string(fixed)
    for leaf in ("mass", "com", "inertia", "joint_rotation", "joint_translation", "axis"):
        assert_allclose(getattr(locked, leaf), getattr(by_hand, leaf), rtol=1e-14, atol=1e-15, err_msg=leaf)


# --- errors ------------------------------------------------------------------------------------

def _bad(tmp_path, text, locked=None):
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    return lambda: load_urdf(path, locked)


BAD = {
    "unknown type": (
        _robot(_link("b"), _link("l"), '<joint name="elbow" type="floating"><parent link="b"/><child link="l"/></joint>'),
        None, r"^arm\.urdf: joint 'elbow': unknown type 'floating' \(supported: revolute, continuous, prismatic, fixed\)$"),
    "planar": (
        _robot(_link("b"), _link("l"), '<joint name="p" type="planar"><parent link="b"/><child link="l"/></joint>'),
        None, r"^arm\.urdf: joint 'p': unknown type 'planar'"),
    "missing child": (
        _robot(_link("b"), '<joint name="j" type="revolute"><parent link="b"/></joint>'),
        None, r"^arm\.urdf: joint 'j': missing <child link=\.\.\.>$"),
    "unknown parent": (
        _robot(_link("l"), _rev("j", "nowhere", "l")), None, r"^arm\.urdf: joint 'j': parent link 'nowhere' is not defined$"),
    "branch": (
        _robot(_link("b"), _link("l"), _link("x"), _link("y"), _rev("j", "b", "l"), _rev("jx", "l", "x"),
               _rev("jy", "l", "y")), None, r"^arm\.urdf: link 'l': moving joints 'jx', 'jy' branch from it"),
    "branch at the root": (
        _robot(_link("b"), _link("x"), _link("y"), _rev("jx", "b", "x"), _rev("jy", "b", "y")),
        None, r"^arm\.urdf: link 'b': moving joints 'jx', 'jy' branch"),
    "branch through a fixed link": (
        _robot(_link("b"), _link("l"), _link("f"), _link("x"), _link("y"), _rev("j", "b", "l"), _rev("jx", "l", "x"),
               '<joint name="fj" type="fixed"><parent link="l"/><child link="f"/></joint>', _rev("jy", "f", "y")),
        None, r"^arm\.urdf: link 'l': moving joints 'jx', 'jy' branch"),
    "missing inertial": (
        _robot(_link("b"), _link("l"), _link("m", ""), _rev("j", "b", "l"), _rev("elbow", "l", "m")),
        None, r"^arm\.urdf: link 'm': \(moved by joint 'elbow'\) has no <inertial>"),
    "zero mass and inertia": (
        _robot(_link("b"), _link("l", '<inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" '
                                       'izz="0"/></inertial>'), _rev("j", "b", "l")),
        None, r"^arm\.urdf: link 'l': \(moved by joint 'j'\) has zero mass and zero inertia$"),
    "negative mass": (
        _robot(_link("b"), _link("l", _INERTIAL.replace('"1.2"', '"-1"')), _rev("j", "b", "l")),
        None, r"^arm\.urdf: link 'l': negative mass -1$"),
    "not PSD": (
        _robot(_link("b"), _link("l", _INERTIAL.replace('ixy="0.001"', 'ixy="0.05"')), _rev("j", "b", "l")),
        None, r"^arm\.urdf: link 'l': inertia not positive semidefinite"),
    "triangle": (
        _robot(_link("b"), _link("l", _INERTIAL.replace('izz="0.025"', 'izz="0.07"')), _rev("j", "b", "l")),
        None, r"^arm\.urdf: link 'l': principal moments .* violate the triangle inequality$"),
    "locked unknown": (
        _robot(_link("b"), _link("l"), _rev("j", "b", "l")), {"gripper": 0.0},
        r"^arm\.urdf: joint 'gripper': named in locked does not exist$"),
    "two parents": (
        _robot(_link("b"), _link("c"), _link("l"), _rev("j", "b", "l"), _rev("k", "c", "l")),
        None, r"^arm\.urdf: link 'l': is the child of two joints"),
    "cycle": (
        _robot(_link("b"), _link("l"), _rev("j", "b", "l"), _link("x"), _link("y"), _rev("k", "x", "y"),
               _rev("m", "y", "x")),
        None, r"^arm\.urdf: link 'x': is not reachable from the root \(the joints form a cycle\)$"),
    "no moving joint": (
        _robot(_link("b"), _link("l"), '<joint name="f" type="fixed"><parent link="b"/><child link="l"/></joint>'),
        None, r"^arm\.urdf: no moving joints$"),
    "several roots": (
        _robot(_link("b"), _link("l"), _link("stray"), _rev("j", "b", "l")),
        None, r"^arm\.urdf: several root links \(b, stray\): the links must form one tree$"),
    "mimic": (
        _robot(_link("b"), _link("l"), _link("m"), _rev("j", "b", "l"),
               _rev("k", "l", "m", '<axis xyz="0 0 1"/><mimic joint="j"/>')),
        None, r"^arm\.urdf: joint 'k': <mimic> joints are not supported"),
    "locked fixed": (
        _robot(_link("b"), _link("l"), _link("f"), _rev("j", "b", "l"),
               '<joint name="fj" type="fixed"><parent link="l"/><child link="f"/></joint>'), {"fj": 0.0},
        r"^arm\.urdf: joint 'fj': named in locked is already fixed$"),
    "bad number": (
        _robot(_link("b"), _link("l"), _rev("j", "b", "l", '<origin xyz="1 2"/>')),
        None, r"^arm\.urdf: joint 'j': <origin xyz=\"1 2\"> needs 3 number\(s\)$"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_urdf_errors(case, tmp_path):
    text, locked, pattern = BAD[case]
    with pytest.raises(ValueError, match=pattern) as info:
        _bad(tmp_path, text, locked)()
    assert "\n" not in str(info.value)


def test_inertia_from_fixed_children_suffices():
    """A moving link without <inertial> is fine when links fixed to it carry mass (as in files
    that put each link's inertia on a fixed child); locking a mimic joint is allowed."""
    arm = load_urdf_string(_robot(
        _link("b"), _link("l", ""), _link("l_mass"), _link("m"), _link("tip"), _rev("j", "b", "l"),
        '<joint name="jm" type="fixed"><parent link="l"/><child link="l_mass"/></joint>',
        _rev("k", "l", "m"), _rev("t", "m", "tip", '<axis xyz="0 0 1"/><mimic joint="k"/>')), {"t": 0.3})
    assert arm.joint_names == ("j", "k") and arm.mass[0] == 1.2 and arm.mass[1] == 2.4


def test_missing_file_is_oserror(tmp_path):
    with pytest.raises(OSError):
        load_urdf(tmp_path / "nope.urdf")


def test_not_xml(tmp_path):
    with pytest.raises(ValueError, match=r"^arm\.urdf: not well-formed XML"):
        _bad(tmp_path, "<robot><link name='b'></robot>")()
