"""Serial arms from URDF files (SPEC §12): `load_urdf` → `RigidBodyArm`.

Read with the standard library's ``xml.etree.ElementTree``; visual and collision
geometry, meshes, ``package://`` URIs, ``<transmission>`` and ``<gazebo>`` are ignored.

Conventions (those of the URDF specification, https://wiki.ros.org/urdf/XML):

- joint ``<origin xyz rpy>``: pose of the joint frame in the parent link frame,
  R = Rz(yaw) Ry(pitch) Rx(roll); the child link frame is the joint frame moved by q;
- ``<axis xyz>`` in the joint frame, default (1, 0, 0), normalised;
- link ``<inertial>``: ``<origin xyz rpy>`` is the centre of mass and the axes of
  ``<inertia ixx ixy ixz iyy iyz izz>`` (kg·m², about the centre of mass); the
  inertia is rotated into the link frame, Ī = R I_urdf Rᵀ;
- joint types revolute, continuous (a revolute joint without position limits),
  prismatic and fixed;
- ``<limit effort velocity lower upper>`` and ``<dynamics damping friction>`` go to
  `RigidBodyArm.limits` (`JointLimits`); absent values are ±inf and 0 (the URDF
  defaults lower = upper = 0 are not used; a continuous joint has no position limits).

Reduction to a chain: joints in ``locked`` ({name: position, rad or m}) become fixed
at that position; then every link attached by a fixed joint (tool flanges, sensor
frames, whole fixed subtrees, locked fingers) is merged into the nearest link moved
by a moving joint (or the base): masses add, centres of mass and inertias combine
by the parallel-axis theorem through the fixed transforms. The root link and
everything fixed to it do not move and are left out of the dynamics. The moving
joints must then form one chain from the root.

Checks (one-line ValueError naming the file and the link or joint): unknown joint
type, missing or unknown parent/child, duplicate names, several roots or a cycle,
a moving joint that branches, a moving body without any ``<inertial>`` (the link or
anything fixed to it) or with zero mass and zero inertia, a non-physical inertia
(negative mass, not positive semidefinite, or principal moments violating the
triangle inequality, to a relative tolerance of 1e-6 of the trace), ``<mimic>``
on a joint that is not locked, a ``locked`` joint that does not exist or is fixed.
A missing file raises OSError.
"""

import os
import xml.etree.ElementTree as ET

import numpy as np

from ._rigid_body import JointLimits, RigidBodyArm

SUPPORTED = ("revolute", "continuous", "prismatic", "fixed")
_MOVING = ("revolute", "continuous", "prismatic")
_INERTIA_RTOL = 1e-6


def rpy_matrix(rpy):
    """URDF roll-pitch-yaw to a rotation matrix: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _axis_angle(a, q):
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(q) * K + (1 - np.cos(q)) * (K @ K)


class _Err:
    """Builds the one-line messages '<file>: <what> '<name>': <problem>'."""

    def __init__(self, source):
        self.source = source

    def __call__(self, what, name, problem):
        return ValueError(f"{self.source}: {what} '{name}': {problem}")

    def file(self, problem):
        return ValueError(f"{self.source}: {problem}")


def _floats(elem, attr, count, default, err, what, name):
    text = elem.get(attr) if elem is not None else None
    if text is None:
        return np.array(default, dtype=float)
    try:
        vals = [float(x) for x in text.split()]
    except ValueError:
        vals = []
    if len(vals) != count:
        raise err(what, name, f"<{elem.tag} {attr}=\"{text}\"> needs {count} number(s)")
    return np.array(vals, dtype=float)


def _origin(elem, err, what, name):
    o = elem.find("origin")
    xyz = _floats(o, "xyz", 3, (0, 0, 0), err, what, name)
    rpy = _floats(o, "rpy", 3, (0, 0, 0), err, what, name)
    return rpy_matrix(rpy), xyz


def _inertial(link, err):
    """(mass, com, Ī in link axes) of a <link>, or None without <inertial>."""
    name = link.get("name")
    inertial = link.find("inertial")
    if inertial is None:
        return None
    R, c = _origin(inertial, err, "link", name)
    mass_el = inertial.find("mass")
    if mass_el is None or mass_el.get("value") is None:
        raise err("link", name, "<inertial> without <mass value>")
    m = float(_floats(mass_el, "value", 1, (0,), err, "link", name)[0])
    in_el = inertial.find("inertia")
    if in_el is None:
        raise err("link", name, "<inertial> without <inertia>")
    keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    missing = [k for k in keys if in_el.get(k) is None]
    if missing:
        raise err("link", name, f"<inertia> lacks {', '.join(missing)}")
    ixx, ixy, ixz, iyy, iyz, izz = (float(_floats(in_el, k, 1, (0,), err, "link", name)[0]) for k in keys)
    I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    if not (np.isfinite(m) and np.all(np.isfinite(I))):
        raise err("link", name, "non-finite mass or inertia")
    if m < 0:
        raise err("link", name, f"negative mass {m:g}")
    lam = np.linalg.eigvalsh(I)
    tol = _INERTIA_RTOL * max(float(np.trace(I)), 0.0)
    if lam[0] < -tol:
        raise err("link", name, f"inertia not positive semidefinite (principal moments {_fmt(lam)})")
    if lam[2] > lam[0] + lam[1] + tol:
        raise err("link", name, f"principal moments {_fmt(lam)} violate the triangle inequality")
    return m, c, R @ I @ R.T


def _fmt(v):
    return "(" + ", ".join(f"{x:.6g}" for x in v) + ")"


def load_urdf(path, locked=None, *, gravity=(0.0, 0.0, -9.81)) -> RigidBodyArm:
    """Serial `RigidBodyArm` from a URDF file (module docstring).

    ``locked``: {joint name: position (rad or m)} for moving joints to hold fixed (e.g.
    gripper fingers). ``gravity``: m/s² in the root link's frame. The arm's joints are the
    remaining moving joints in chain order (``arm.joint_names``); ``arm.link_names`` are
    the links they move, ``arm.limits`` their `JointLimits`.
    """
    with open(path, "rb") as f:
        text = f.read()
    return load_urdf_string(text, locked, gravity=gravity, source=os.path.basename(os.fspath(path)))


def load_urdf_string(text, locked=None, *, gravity=(0.0, 0.0, -9.81), source="<string>") -> RigidBodyArm:
    """`load_urdf` from the URDF text itself; ``source`` names it in error messages."""
    err = _Err(source)
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise err.file(f"not well-formed XML ({e})") from None
    if root.tag != "robot":
        raise err.file(f"root element is <{root.tag}>, not <robot>")

    # --- links and joints -------------------------------------------------------------
    links = {}
    for el in root.findall("link"):
        name = el.get("name")
        if not name:
            raise err.file("a <link> without a name")
        if name in links:
            raise err("link", name, "defined twice")
        links[name] = _inertial(el, err)

    joints = {}
    for el in root.findall("joint"):
        name = el.get("name")
        if not name:
            raise err.file("a <joint> without a name")
        if name in joints:
            raise err("joint", name, "defined twice")
        kind = el.get("type")
        if kind not in SUPPORTED:
            raise err("joint", name, f"unknown type '{kind}' (supported: {', '.join(SUPPORTED)})")
        ends = {}
        for end in ("parent", "child"):
            e = el.find(end)
            ln = e.get("link") if e is not None else None
            if not ln:
                raise err("joint", name, f"missing <{end} link=...>")
            if ln not in links:
                raise err("joint", name, f"{end} link '{ln}' is not defined")
            ends[end] = ln
        R, p = _origin(el, err, "joint", name)
        axis = _floats(el.find("axis"), "xyz", 3, (1, 0, 0), err, "joint", name)
        if kind in _MOVING:
            norm = np.linalg.norm(axis)
            if not np.isfinite(norm) or norm == 0:
                raise err("joint", name, f"axis {_fmt(axis)} has no direction")
            axis = axis / norm
        lim, dyn = el.find("limit"), el.find("dynamics")
        inf = float("inf")
        effort, velocity, lower, upper = (float(_floats(lim, k, 1, (d,), err, "joint", name)[0])
                                          for k, d in (("effort", inf), ("velocity", inf),
                                                       ("lower", -inf), ("upper", inf)))
        if kind == "continuous":
            lower, upper = -inf, inf
        damping, friction = (float(_floats(dyn, k, 1, (0,), err, "joint", name)[0])
                             for k in ("damping", "friction"))
        joints[name] = dict(name=name, type=kind, parent=ends["parent"], child=ends["child"], R=R, p=p,
                            axis=axis, limits=(effort, velocity, lower, upper, damping, friction),
                            mimic=el.find("mimic") is not None)

    # --- tree structure ---------------------------------------------------------------
    parent_joint = {}
    for j in joints.values():
        if j["child"] in parent_joint:
            raise err("link", j["child"], f"is the child of two joints ('{parent_joint[j['child']]}', "
                      f"'{j['name']}')")
        parent_joint[j["child"]] = j["name"]
    roots = [ln for ln in links if ln not in parent_joint]
    if not roots:
        raise err.file("no root link (the joints form a cycle)")
    if len(roots) > 1:
        raise err.file(f"several root links ({', '.join(roots)}): the links must form one tree")
    children = {ln: [] for ln in links}
    for j in joints.values():
        children[j["parent"]].append(j["name"])

    # --- locking ----------------------------------------------------------------------
    locked = dict(locked or {})
    for name, pos in locked.items():
        if name not in joints:
            raise err("joint", name, "named in locked does not exist")
        j = joints[name]
        if j["type"] == "fixed":
            raise err("joint", name, "named in locked is already fixed")
        try:
            pos = float(pos)
        except (TypeError, ValueError):
            raise err("joint", name, f"locked position {pos!r} is not a number") from None
        if not np.isfinite(pos):
            raise err("joint", name, f"locked position {pos!r} is not finite")
        if j["type"] == "prismatic":
            j["p"] = j["p"] + j["R"] @ (j["axis"] * pos)
        else:
            j["R"] = j["R"] @ _axis_angle(j["axis"], pos)
        j["type"] = "fixed"
    for j in joints.values():
        if j["mimic"] and j["type"] != "fixed":
            raise err("joint", j["name"], "<mimic> joints are not supported (lock it with locked={...})")

    # --- bodies: each moving joint starts one; fixed joints merge into the parent's -----
    base = roots[0]
    body_of = {base: 0}
    pose = {base: (np.eye(3), np.zeros(3))}  # pose of each link in its body's frame
    bodies = [dict(link=base, joint=None, parent=None, R=None, p=None, parts=[], children=[])]
    stack = [base]
    while stack:
        ln = stack.pop()
        b = body_of[ln]
        Rb, pb = pose[ln]
        if links[ln] is not None:
            m, c, Ic = links[ln]
            bodies[b]["parts"].append((m, Rb @ c + pb, Rb @ Ic @ Rb.T))
        for jn in reversed(children[ln]):  # document order after the pop
            j = joints[jn]
            R, p = Rb @ j["R"], Rb @ j["p"] + pb  # joint frame in the body frame
            ch = j["child"]
            if j["type"] == "fixed":
                body_of[ch], pose[ch] = b, (R, p)
            else:
                body_of[ch], pose[ch] = len(bodies), (np.eye(3), np.zeros(3))
                bodies[b]["children"].append(jn)
                bodies.append(dict(link=ch, joint=jn, parent=b, R=R, p=p, parts=[], children=[]))
            stack.append(ch)
    unreached = [ln for ln in links if ln not in body_of]
    if unreached:
        raise err("link", unreached[0], "is not reachable from the root (the joints form a cycle)")

    # --- one chain ----------------------------------------------------------------------
    chain, b = [], 0
    while True:
        kids = bodies[b]["children"]
        if len(kids) > 1:
            raise err("link", bodies[b]["link"], f"moving joints {', '.join(repr(k) for k in sorted(kids))} "
                      "branch from it (the moving joints must form one chain; lock a branch)")
        if not kids:
            break
        b = body_of[joints[kids[0]]["child"]]
        chain.append(b)
    if not chain:
        raise err.file("no moving joints")

    masses, coms, inertias = [], [], []
    for b in chain:
        body = bodies[b]
        where = f"(moved by joint '{body['joint']}')"
        if not body["parts"]:
            raise err("link", body["link"], f"{where} has no <inertial> (nor any link fixed to it)")
        m = sum(pt[0] for pt in body["parts"])
        com = sum(pt[0] * pt[1] for pt in body["parts"]) / m if m > 0 else np.zeros(3)
        I = np.zeros((3, 3))
        for mk, ck, Ik in body["parts"]:
            d = ck - com
            I = I + Ik + mk * (d @ d * np.eye(3) - np.outer(d, d))
        if m == 0 and not np.any(I):
            raise err("link", body["link"], f"{where} has zero mass and zero inertia")
        masses.append(m)
        coms.append(com)
        inertias.append(0.5 * (I + I.T))

    js = [joints[bodies[b]["joint"]] for b in chain]
    return RigidBodyArm(
        mass=np.array(masses), com=np.array(coms), inertia=np.array(inertias),
        joint_rotation=np.array([bodies[b]["R"] for b in chain]),
        joint_translation=np.array([bodies[b]["p"] for b in chain]),
        axis=np.array([j["axis"] for j in js]),
        joint_types=tuple("prismatic" if j["type"] == "prismatic" else "revolute" for j in js),
        g=np.asarray(gravity, dtype=float),
        joint_names=tuple(j["name"] for j in js),
        link_names=tuple(bodies[b]["link"] for b in chain),
        limits=JointLimits(*zip(*(j["limits"] for j in js))),
    )
