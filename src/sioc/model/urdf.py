"""Load a URDF file as a sioc :class:`~sioc.model.Model`.

The file is parsed by ``yourdfpy`` (without meshes: only the kinematics and the
inertial data are used) and turned into bodies, joints and actuators through the
public model API.

Mapping
-------
* Links joined by ``fixed`` joints (and joints listed in ``locked_joints``) form one
  rigid *group*.  With ``merge_fixed=True`` (default) each group is one sioc body
  whose mass, centroid and inertia are the composite of its links (parallel-axis
  theorem); with ``merge_fixed=False`` every link with mass is its own body, welded
  to its parent by a :class:`~sioc.model.Fixed` joint (massless links - pure frames
  such as ``tool0`` - are always merged).
* A body is named after the first link of its group.  Its frame has the orientation
  of that link's frame and its origin at the (composite) centroid: the URDF
  ``<inertial>`` origin and the inertia tensor rotated by the inertial ``rpy``
  become sioc's centroid frame.
* The root link's group is the ground unless ``floating_base=True``, in which case it
  is a free body (no joint to the ground; contacts are out of scope).  This matches
  ``pinocchio.buildModelFromUrdf`` without / with a free-flyer root joint.
* ``floating`` -> no joint (the child is a free body, not actuated); ``planar`` is not
  loaded.
* ``revolute`` and ``continuous`` -> :class:`~sioc.model.Revolute`, ``prismatic`` ->
  :class:`~sioc.model.Prismatic`, at the joint origin along the joint axis; the
  positive sense is the URDF's.  Every movable joint that is not a ``mimic``
  follower gets a :class:`~sioc.model.JointTorque` actuator named ``<joint>_motor``,
  in the file's joint order.
* ``<mimic joint=J multiplier=k offset=c>`` -> a
  :class:`~sioc.model.CustomConstraint` ``<joint>_mimic``: theta = k theta_J + c
  (a linear coupling of the joint coordinates; the follower is not actuated).
* ``<limit effort>`` -> ``model.input_bounds`` (+-effort; 0 or missing: unbounded);
  lower/upper (ignored when lower == upper, as in many exported files) and velocity
  -> ``model.joint_limits``.  ``<dynamics damping>`` -> a
  :class:`~sioc.model.JointDamping` only with ``damping=True`` (rigid-body
  references such as Pinocchio's ABA ignore it).
* Every link gets a :class:`~sioc.model.imported.Frame` in ``model.frames``:
  ``model.frames["tool0"].point_output()`` tracks the tool point.

The zero configuration of the file (all joint coordinates zero) is the model's q0.

Parser
------
``yourdfpy`` (maintained, on PyPI): it reads a URDF without touching its meshes
(``load_meshes=False``) and hands back origins as 4x4 matrices and inertias as 3x3
tensors, with mimic, limit and dynamics data.  ``urdf-parser-py`` (last release 2021)
would serve as well but is ROS-oriented and unmaintained.  yourdfpy is lenient (an
unknown joint type or a zero axis parses), so every such check is made here; a
well-formedness pass with ``xml.etree`` comes first so that malformed XML is reported
with its line instead of the parser's internal error.
"""
from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET

import numpy as np

from ..errors import ModelError
from . import quaternion as quat
from .assembly import Model
from .bodies import RigidBody
from .forces import JointDamping, JointTorque
from .imported import Frame, JointLimits, ModelFileError, composite_inertia, joint_coordinate
from .joints import CustomConstraint

__all__ = ["load_urdf", "example_robot_file"]

_KINDS = ("revolute", "continuous", "prismatic", "fixed", "floating")


def example_robot_file(relative: str = "") -> "os.PathLike":
    """Path of a file (or, with ``relative`` empty, the robots folder) of the PyPI package
    ``example-robot-data``, e.g. ``example_robot_file("ur_description/urdf/ur5_robot.urdf")``.

    Raises
    ------
    ModelFileError
        If the package is not installed (``pip install example-robot-data``) or the file is
        not in it.
    """
    import importlib.metadata
    from pathlib import Path
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise ModelFileError("the package example-robot-data is not installed "
                             "(pip install example-robot-data)") from None
    path = Path(dist.locate_file(f"cmeel.prefix/share/example-robot-data/robots/{relative}"))
    if not path.exists():
        raise ModelFileError(f"example-robot-data has no file {relative!r} ({path})")
    return path


def _parse(path):
    """yourdfpy Robot of the file; ModelFileError for a missing or malformed file."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ModelFileError(f"URDF file {path!r} does not exist")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ModelFileError(f"URDF file {path!r} is not well-formed XML: {exc}") from None
    if root.tag != "robot":
        raise ModelFileError(f"URDF file {path!r}: the root element is <{root.tag}>, not <robot>")
    for j in root.findall("joint"):
        kind = j.get("type")
        if j.get("name") is not None and kind not in _KINDS:
            if kind == "planar":
                raise ModelFileError(f"URDF file {path!r}: joint {j.get('name')!r} has type {kind!r}, "
                                     f"which sioc does not load (supported: {', '.join(_KINDS)})")
            raise ModelFileError(f"URDF file {path!r}: joint {j.get('name')!r} has unknown type {kind!r} "
                                 f"(supported: {', '.join(_KINDS)})")
    try:
        import yourdfpy
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise ModelFileError("load_urdf needs the package 'yourdfpy' (pip install yourdfpy)") from exc
    try:
        urdf = yourdfpy.URDF.load(path, build_scene_graph=False, load_meshes=False,
                                  build_collision_scene_graph=False, load_collision_meshes=False)
    except Exception as exc:  # the parser raises assorted types; report them as one
        raise ModelFileError(f"URDF file {path!r} could not be parsed: {type(exc).__name__}: {exc}") from None
    return urdf.robot


def _float(value, default=0.0):
    try:
        return default if value is None else float(value)
    except (TypeError, ValueError):
        return default


def load_urdf(path, *, merge_fixed: bool = True, floating_base: bool = False, locked_joints=None,
              damping: bool = False, gravity=(0.0, 0.0, -9.81), name: str | None = None) -> Model:
    """Read a URDF file into a :class:`~sioc.model.Model` (see the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        The URDF file.  Meshes are not read.
    merge_fixed : bool
        Merge links joined by fixed joints into one body (default), or keep each
        massive link as a body with a :class:`~sioc.model.Fixed` joint.
    floating_base : bool
        Make the root link a free body instead of the ground.
    locked_joints : dict[str, float] or sequence of str, optional
        Movable joints to treat as fixed, at the given coordinate (rad or m; a
        sequence locks at 0), e.g. a gripper's finger joints.  A mimic follower of a
        locked joint is locked at the coupled value.
    damping : bool
        Add the file's joint damping as :class:`~sioc.model.JointDamping` (revolute only).
    gravity : array_like (3,)
        Gravity (m/s^2), global axes (URDF has none; default -9.81 along Z).
    name : str, optional
        Model name (default: the robot's name).

    Returns
    -------
    Model
        With the extra attributes ``frames``, ``joint_limits``, ``input_bounds``,
        ``joint_names``, ``source`` (see :mod:`sioc.model.imported`).

    Raises
    ------
    ModelFileError
        Missing or malformed file, unknown or unsupported joint type, a joint whose
        parent or child link does not exist, a zero axis, links that do not form a
        tree, a moving link without mass, a bad inertia or mimic.
    """
    src = os.fspath(path)
    robot = _parse(src)
    where = f"URDF {os.path.basename(src)!r}"
    links = {}
    for link in robot.links:
        if link.name in links:
            raise ModelFileError(f"{where}: link {link.name!r} is defined twice")
        links[link.name] = link
    joints = list(robot.joints)
    if not links:
        raise ModelFileError(f"{where}: no links")
    by_name = {}
    parent_of = {}
    children: dict[str, list] = {}
    for j in joints:
        if j.name in by_name:
            raise ModelFileError(f"{where}: joint {j.name!r} is defined twice")
        by_name[j.name] = j
        for role, ln in (("parent", j.parent), ("child", j.child)):
            if ln not in links:
                raise ModelFileError(f"{where}: joint {j.name!r}: {role} link {ln!r} does not exist")
        if j.child in parent_of:
            raise ModelFileError(f"{where}: the links do not form a tree: link {j.child!r} is the child "
                                 f"of joints {parent_of[j.child].name!r} and {j.name!r}")
        parent_of[j.child] = j
        children.setdefault(j.parent, []).append(j)
    roots = [ln for ln in links if ln not in parent_of]
    if len(roots) != 1:
        raise ModelFileError(f"{where}: the links do not form a tree: "
                             + (f"{len(roots)} root links {roots}" if roots else "every link has a parent (a cycle)"))
    root = roots[0]

    # ---- locked joints and mimic
    if locked_joints is None:
        locked = {}
    elif isinstance(locked_joints, dict):
        locked = {k: float(v) for k, v in locked_joints.items()}
    else:
        locked = {k: 0.0 for k in locked_joints}
    for k in locked:
        if k not in by_name:
            raise ModelFileError(f"{where}: locked joint {k!r} does not exist; joints are {list(by_name)}")
        if by_name[k].type in ("fixed", "floating"):
            raise ModelFileError(f"{where}: joint {k!r} is {by_name[k].type}; only revolute, continuous "
                                 "and prismatic joints can be locked")
    for j in joints:
        if j.mimic is not None:
            lead = j.mimic.joint
            if lead not in by_name or by_name[lead].type in ("fixed", "floating") \
                    or j.type not in ("revolute", "continuous", "prismatic"):
                raise ModelFileError(f"{where}: joint {j.name!r} mimics {lead!r}, which is not a movable joint")
            if by_name[lead].mimic is not None:
                raise ModelFileError(f"{where}: joint {j.name!r} mimics {lead!r}, itself a mimic follower")
            if lead in locked and j.name not in locked:
                locked[j.name] = _float(j.mimic.multiplier, 1.0) * locked[lead] + _float(j.mimic.offset)

    def movable(j):
        return j.type != "fixed" and j.name not in locked

    # ---- axes and joint motion at q0
    axes = {}
    for j in joints:
        if j.type in ("fixed", "floating"):
            continue
        a = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), float)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-12:
            raise ModelFileError(f"{where}: joint {j.name!r} has a zero or invalid axis {a.tolist()}")
        axes[j.name] = a / np.linalg.norm(a)

    def motion(j):
        T = np.eye(4)
        if j.name in locked:
            a, v = axes[j.name], locked[j.name]
            if j.type == "prismatic":
                T[:3, 3] = v * a
            else:
                T[:3, :3] = quat.rotation_matrix(quat.from_axis_angle(a, v))
        return T

    # ---- forward kinematics at q0 (breadth first from the root)
    pose = {root: np.eye(4)}
    order = [root]
    for ln in order:
        for j in children.get(ln, []):
            origin = np.asarray(j.origin if j.origin is not None else np.eye(4), float)
            pose[j.child] = pose[ln] @ origin @ motion(j)
            order.append(j.child)
    if len(order) != len(links):
        missing = sorted(set(links) - set(order))
        raise ModelFileError(f"{where}: the links do not form a tree: {missing} are not connected to root {root!r}")

    def mass_of(ln):
        ine = links[ln].inertial
        return 0.0 if ine is None else _float(ine.mass)

    # ---- rigid groups
    group = {root: root}
    for ln in order[1:]:
        j = parent_of[ln]
        merge = not movable(j) and (merge_fixed or mass_of(ln) <= 0 or
                                    (group[j.parent] == root and not floating_base))
        group[ln] = group[j.parent] if merge else ln
    members: dict[str, list] = {}
    for ln in order:
        members.setdefault(group[ln], []).append(ln)
    ground = None if floating_base else root

    model = Model(name or robot.name or os.path.splitext(os.path.basename(src))[0], gravity=gravity)
    body_pose = {}
    for g, lns in members.items():
        if g == ground:
            continue
        parts = []
        for ln in lns:
            ine = links[ln].inertial
            if ine is None or _float(ine.mass) <= 0:
                continue
            m = _float(ine.mass)
            if not np.isfinite(m):
                raise ModelFileError(f"{where}: link {ln!r}: mass {ine.mass!r} is not finite")
            To = pose[ln] @ np.asarray(ine.origin if ine.origin is not None else np.eye(4), float)
            I = np.asarray(ine.inertia, float)
            if I.shape != (3, 3) or not np.all(np.isfinite(I)):
                raise ModelFileError(f"{where}: link {ln!r}: invalid inertia")
            parts.append((m, To[:3, 3], To[:3, :3] @ I @ To[:3, :3].T))
        if not parts:
            by = parent_of.get(g)
            raise ModelFileError(f"{where}: link {g!r} has no inertia (no <inertial> with positive mass"
                                 + (f" in it or in the links fixed to it) but is moved by joint {by.name!r}"
                                    if by is not None else ") but is a floating base"))
        m, c, Jw = composite_inertia(parts, f"{where}: link {g!r}")
        R = pose[g][:3, :3]
        J = R.T @ Jw @ R
        try:
            model.add_body(RigidBody(g, m, 0.5 * (J + J.T), c, quat.from_rotation_matrix(R)))
        except ModelError as exc:
            raise ModelFileError(f"{where}: link {g!r}"
                                 + (f" (with the fixed links {lns[1:]})" if len(lns) > 1 else "")
                                 + f": {exc}") from None
        body_pose[g] = (R, c)

    def body(ln):
        g = group[ln]
        return None if g == ground else g

    frames = {}
    for ln in order:
        b = body(ln)
        if b is None:
            frames[ln] = Frame(ln, None, pose[ln][:3, 3].copy(), pose[ln][:3, :3].copy())
        else:
            R, c = body_pose[b]
            frames[ln] = Frame(ln, b, R.T @ (pose[ln][:3, 3] - c), R.T @ pose[ln][:3, :3])

    # ---- joints, actuators, limits
    used = {b.name for b in model.bodies}
    names = {}
    for j in joints:
        nm = j.name if j.name not in used else f"{j.name}_joint"
        names[j.name] = nm
        used.add(nm)
    limits = {}
    lo, hi = [], []
    for ln in order[1:]:
        j = parent_of[ln]
        bi, bj = body(j.parent), body(ln)
        if bi == bj:
            continue                                   # merged
        point = pose[ln][:3, 3]
        nm = names[j.name]
        try:
            if j.type == "fixed" or j.name in locked:
                model.fixed(nm, bi, bj, point=point)
                continue
            if j.type == "floating":
                continue                               # a free body: no joint rows
            axis = pose[ln][:3, :3] @ axes[j.name]
            if j.type in ("revolute", "continuous"):
                model.revolute(nm, bi, bj, point=point, axis=axis)
            else:
                model.prismatic(nm, bi, bj, point=point, axis=axis)
        except ModelError as exc:
            raise ModelFileError(f"{where}: joint {j.name!r}: {exc}") from None
    for j in joints:                                   # file order for the inputs
        if not movable(j) or j.type == "floating":
            continue
        nm = names[j.name]
        lim = j.limit
        lower = _float(getattr(lim, "lower", None), -math.inf)
        upper = _float(getattr(lim, "upper", None), math.inf)
        if j.type == "continuous" or not lower < upper:
            lower, upper = -math.inf, math.inf
        vel = _float(getattr(lim, "velocity", None), math.inf)
        eff = _float(getattr(lim, "effort", None), math.inf)
        vel = vel if vel > 0 else math.inf
        eff = eff if eff > 0 else math.inf
        dyn = j.dynamics
        damp = _float(getattr(dyn, "damping", None))
        fric = _float(getattr(dyn, "friction", None))
        limits[nm] = JointLimits(nm, "prismatic" if j.type == "prismatic" else "revolute",
                                 lower, upper, vel, eff, damp, fric)
        if j.mimic is not None:
            continue
        model.add_actuator(JointTorque(f"{nm}_motor", joint=nm))
        lo.append(-eff)
        hi.append(eff)
        if damping and damp > 0 and j.type != "prismatic":
            model.add_force(JointDamping(f"{nm}_damping", nm, damp))
    for j in joints:
        if j.mimic is None or not movable(j):
            continue
        k, c0 = _float(j.mimic.multiplier, 1.0), _float(j.mimic.offset)
        follower, leader = names[j.name], names[j.mimic.joint]

        def coupling(kin, t, follower=follower, leader=leader, k=k, c0=c0):
            return [joint_coordinate(model, follower, kin) - k * joint_coordinate(model, leader, kin) - c0]
        model.add_constraint(CustomConstraint(f"{follower}_mimic", coupling, 1))
    model.frames = frames
    model.joint_limits = limits
    model.input_bounds = (np.array(lo, float), np.array(hi, float))
    model.joint_names = dict(names)
    model.source = src
    return model
