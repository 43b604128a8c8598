"""How a sioc model maps onto MJCF: the spanning tree, the MuJoCo joints, loop closures
and actuator transmissions (:func:`mjcf_layout`, :class:`MjcfLayout`).

The layout is written as text by :mod:`sioc.plants.mjcf_writer` and read back by the state
map of :mod:`sioc.plants.mjcf_state`.

Kinematic tree
--------------
MuJoCo needs a tree; sioc joints form a graph.  A spanning forest is chosen by
Kruskal's algorithm over the joints (ground included as a node), taking first the
joints that are the hardest to close as an equality constraint (universal,
prismatic, orientation lock; then revolute, actuated ones first; then fixed; last
spherical, which closes exactly with one ``connect``).  Tree joints become

=============  ==========================================================
revolute       ``hinge`` about axis_i, anchored at the joint point
prismatic      ``slide`` along axis_i (spin locked, as in sioc)
spherical      ``ball``
universal      two ``hinge`` in the child body: the first about the axis
               fixed in the parent, the second about the axis fixed in the
               child (a Cardan joint, exactly sioc's 4 rows)
fixed          the child nested without a joint
orientation    three ``slide`` along the child's axes (translation free,
               rotation locked)
=============  ==========================================================

A component not connected to the ground gets a ``freejoint`` on its first body.
Joints that close loops become equality constraints:

* spherical -> ``connect`` between two sites at point_i / point_j (exact);
* revolute -> two ``connect`` at the joint point and one ``closure_length`` along
  the axis (exact geometry; 6 rows for 5 constraints, the redundant axial row is
  handled by MuJoCo's regularized solver);
* fixed -> ``weld`` between site frames (exact);
* universal, prismatic, orientation -> an *auxiliary body* that is a tree child of
  body_i carrying the joint's MuJoCo joints, welded to body_j.  Approximation: the
  auxiliary body needs a positive mass, ``aux_mass_ratio`` (default 1e-3) times the
  lightest body (inertia likewise); it adds that much inertia to the loop (relative
  acceleration error ~3e-5 in the tests).  A lighter auxiliary body is more exact
  with hard constraints (3e-8 at 1e-6) but makes MuJoCo's soft weld far softer
  (its regularization scales with the auxiliary body's inverse inertia: 8e-2 at
  1e-6 against 3e-3 at 1e-3).  The paper's robots need no auxiliary body.

Forces
------
* ``JointTorque`` on a tree hinge / slide -> ``motor`` on that joint (gear +-1 so
  that +u is sioc's sense); on a loop-closing revolute -> ``motor`` with a site
  transmission (site on body_j, refsite on body_i, rotation gear = the axis in
  body_i's frame); on a loop-closing prismatic -> ``motor`` on the auxiliary slide.
* ``BodyTorque`` -> ``motor`` with a site transmission: site at the body origin,
  refsite on the reaction body (or the world), gear = (0, 0, 0, axis): a torque
  about the axis fixed in the reaction body, with the reaction on that body.
* Actuator bounds -> ``ctrlrange`` (MuJoCo clamps ctrl).
* ``JointDamping`` on a tree revolute -> the hinge's ``damping``.
* Disturbances (W sigma) and ``PointForce`` are not part of the MJCF: the plant
  applies them every step (``qfrc_applied`` on tree joints, else ``xfrc_applied``),
  see :meth:`sioc.plants.mjcf_state.StateMap.applied_forces`.
* Gravity as in the model; contacts disabled; geoms are visual only.

Not expressible (raise :class:`sioc.errors.ModelError` naming the item):
``CustomConstraint`` (any user-defined residual, rheonomic or not) and
``JointDamping`` on a joint that closes a loop.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..errors import ModelError
from ..model import quaternion as quat
from ..model.assembly import Model
from ..model.forces import BodyTorque, JointTorque

__all__ = ["mjcf_layout", "MjcfLayout", "BodyLayout", "MjJoint", "format_floats", "unit_quat"]

#: cost of closing a loop at a joint of this kind (high: keep it in the tree)
_CLOSURE_COST = {"universal": 4, "prismatic": 4, "orientation": 4, "revolute": 2, "fixed": 1,
                 "spherical": 0}


def format_floats(x) -> str:
    """Space-separated numbers with 17 significant digits (exact round trip), as MJCF wants."""
    return " ".join(f"{float(v):.17g}" for v in np.atleast_1d(np.asarray(x, float)))


def unit_quat(e) -> np.ndarray:
    """e / |e| (4,)."""
    e = np.asarray(e, float)
    return e / np.linalg.norm(e)


@dataclass(frozen=True)
class MjJoint:
    """One MuJoCo joint of a body: type, name, anchor and axis in the child frame."""

    name: str
    type: Literal["hinge", "slide", "ball", "free"]
    anchor: np.ndarray
    axis: np.ndarray
    sioc_joint: str | None
    frictional: bool = True


@dataclass(frozen=True)
class BodyLayout:
    """A MuJoCo body: the sioc body whose pose it has (``follows``), its parent, its pose
    in the parent frame at the reference configuration and its joints."""

    name: str
    follows: str
    parent: str | None
    pos: np.ndarray
    quat: np.ndarray
    joints: tuple[MjJoint, ...]
    mass: float
    inertia: np.ndarray
    aux: bool = False
    sites: tuple = ()


@dataclass(frozen=True)
class MjcfLayout:
    """How a sioc model was mapped onto MJCF (input of :class:`sioc.plants.mjcf_state.StateMap`)."""

    bodies: tuple[BodyLayout, ...]
    tree_joints: tuple[str, ...]
    closures: dict = field(default_factory=dict)        # sioc joint -> equality names
    actuators: tuple = ()                               # (sioc name, xml attrs)
    dof_sign: dict = field(default_factory=dict)        # sioc joint -> (mj joint, sign)
    q_ref: np.ndarray = None
    equalities: tuple = ()                              # (type, name, site1, site2)
    world_sites: tuple = ()                             # (name, pos, quat) on the ground


def _spanning_tree(model: Model, prefer_closing=()):
    """Kruskal over joints (ground = None): tree joints and loop-closing joints.
    Joints named in ``prefer_closing`` are considered last (they close a loop if any)."""
    parent = {None: None}
    for b in model.bodies:
        parent[b.name] = b.name

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    actuated = {a.joint for a in model.actuators if isinstance(a, JointTorque)}
    order = sorted(range(len(model.joints)),
                   key=lambda k: (model.joints[k].name in prefer_closing,
                                  -(_CLOSURE_COST[model.joints[k].kind] + 0.5 * (model.joints[k].name in actuated))))
    tree, closures = [], []
    for k in order:
        j = model.joints[k]
        a, b = find(j.body_i), find(j.body_j)
        if a == b:
            closures.append(j)
        else:
            parent[b] = a if b is not None else b
            if b is None:
                parent[a] = None
            tree.append(j)
    tree.sort(key=lambda j: model.joints.index(j))
    closures.sort(key=lambda j: model.joints.index(j))
    return tree, closures


def _reference_q(model, q):
    from ..compiled.functions import CompiledModel
    from ..compiled.initial_state import check_vector, project_positions
    cm = model if isinstance(model, CompiledModel) else None
    mdl = cm.model if cm is not None else model
    if not isinstance(mdl, Model):
        raise ModelError(f"to_mjcf expects a sioc Model or CompiledModel, got {type(model).__name__}")
    if q is not None:
        return mdl, check_vector(q, mdl.n, "q", ModelError).copy()
    if cm is None:
        cm = CompiledModel(mdl)
    return mdl, project_positions(cm, mdl.q0())


def _check_supported(model: Model, closures):
    for c in model.constraints:
        raise ModelError(f"constraint {c.name!r} (CustomConstraint) cannot be expressed in MJCF: "
                         "MuJoCo has no user-defined holonomic (or rheonomic) constraint")
    closing = {j.name for j in closures}
    for d in model.dampings:
        if d.joint in closing:
            raise ModelError(f"damping {d.name!r}: joint {d.joint!r} closes a kinematic loop in the MJCF "
                             "model; MuJoCo supports joint damping only on tree joints")


class _Builder:
    def __init__(self, model: Model, q: np.ndarray, *, mass_scale, closure_length, aux_mass_ratio):
        self.model = model
        self.q = q
        self.pose = {None: (np.zeros(3), np.array([1.0, 0, 0, 0]))}
        for k, b in enumerate(model.bodies):
            self.pose[b.name] = (q[7 * k:7 * k + 3].copy(), unit_quat(q[7 * k + 3:7 * k + 7]))
        self.mass_scale = mass_scale
        self.closure_length = closure_length
        m_min = min(b.mass for b in model.bodies)
        i_min = min(np.linalg.eigvalsh(b.inertia).min() for b in model.bodies)
        self.aux_mass = aux_mass_ratio * m_min
        self.aux_inertia = aux_mass_ratio * i_min
        self.sites: dict[str | None, list] = {}     # MuJoCo body -> [(name, pos, quat)]

    def R(self, body):
        return quat.rotation_matrix(self.pose[body][1])

    def rel_pose(self, parent, child):
        rP, eP = self.pose[parent]
        rC, eC = self.pose[child]
        pos = self.R(parent).T @ (rC - rP)
        qrel = quat.product(quat.conjugate(eP), eC)
        return pos, qrel / np.linalg.norm(qrel)

    def to_child(self, parent, child, v_parent):
        """A vector fixed in ``parent`` expressed in ``child``'s frame at the reference pose."""
        return self.R(child).T @ (self.R(parent) @ np.asarray(v_parent, float))

    def site(self, body, name, pos, q=(1.0, 0, 0, 0)):
        self.sites.setdefault(body, []).append((name, np.asarray(pos, float), np.asarray(q, float)))
        return name

    def joint_dofs(self, j, parent, child, reversed_: bool, prefix: str):
        """MuJoCo joints (in ``child``'s frame) reproducing sioc joint ``j``; gear sign."""
        kind = j.kind
        name = j.name
        if kind == "orientation":
            E = np.eye(3)
            return [MjJoint(f"{prefix}{name}_t{k}", "slide", np.zeros(3), E[k], name, frictional=False)
                    for k in range(3)], 1.0
        anchor = j.point_i if reversed_ else j.point_j
        if kind == "fixed":
            return [], 1.0
        if kind == "spherical":
            return [MjJoint(f"{prefix}{name}", "ball", anchor, np.array([0, 0, 1.0]), name)], 1.0
        ax_parent = j.axis_j if reversed_ else j.axis_i
        hinge_axis = self.to_child(parent, child, ax_parent)
        hinge_axis /= np.linalg.norm(hinge_axis)
        sign = 1.0
        if reversed_:
            # sioc's +u acts on body_j (now the parent) about a = A_i axis_i
            a = self.R(j.body_i) @ j.axis_i
            sign = -float(np.sign(np.dot(self.R(j.body_j) @ j.axis_j, a)) or 1.0)
        if kind == "revolute":
            return [MjJoint(f"{prefix}{name}", "hinge", anchor, hinge_axis, name)], sign
        if kind == "prismatic":
            return [MjJoint(f"{prefix}{name}", "slide", anchor, hinge_axis, name)], sign
        if kind == "universal":
            second = j.axis_i if reversed_ else j.axis_j
            return [MjJoint(f"{prefix}{name}_1", "hinge", anchor, hinge_axis, name),
                    MjJoint(f"{prefix}{name}_2", "hinge", anchor, np.asarray(second, float), name)], sign
        raise ModelError(f"joint {name!r} of kind {kind!r} has no MJCF equivalent")


def mjcf_layout(model, *, q=None, mass_scale=1.0, closure_length: float = 0.1,
                aux_mass_ratio: float = 1e-3, prefer_closing=()) -> MjcfLayout:
    """Choose the MuJoCo tree, joints, equalities and actuators for ``model`` (see module doc).

    ``prefer_closing``: names of joints to use as loop closures where possible."""
    model, q = _reference_q(model, q)
    for name in prefer_closing:
        model.joint(name)
    tree, closures = _spanning_tree(model, tuple(prefer_closing))
    _check_supported(model, closures)
    B = _Builder(model, q, mass_scale=mass_scale, closure_length=closure_length,
                 aux_mass_ratio=aux_mass_ratio)
    scale = {b.name: float(mass_scale.get(b.name, 1.0)) if isinstance(mass_scale, dict) else float(mass_scale)
             for b in model.bodies}
    for s_ in scale.values():
        if not (np.isfinite(s_) and s_ > 0):
            raise ModelError(f"mass_scale must be positive, got {mass_scale!r}")
    # orient the tree from the ground, then from the first body of each free component
    adj: dict = {}
    for j in tree:
        adj.setdefault(j.body_i, []).append((j, j.body_j, False))
        adj.setdefault(j.body_j, []).append((j, j.body_i, True))
    placed = {None}
    bodies: list[BodyLayout] = []
    dof_sign = {}
    body_info = {}

    def grow(root):
        queue = [root]
        while queue:
            P = queue.pop(0)
            for j, C, rev in adj.get(P, []):
                if C in placed:
                    continue
                placed.add(C)
                joints, sign = B.joint_dofs(j, P, C, rev, "")
                pos, qr = B.rel_pose(P, C)
                body_info[C] = (P, pos, qr, tuple(joints))
                if joints and len(joints) == 1 and joints[0].type in ("hinge", "slide"):
                    dof_sign[j.name] = (joints[0].name, sign)
                queue.append(C)

    grow(None)
    for b in model.bodies:
        if b.name not in placed:
            placed.add(b.name)
            pos, qr = B.pose[b.name]
            body_info[b.name] = (None, pos, qr, (MjJoint(f"{b.name}_free", "free", np.zeros(3),
                                                         np.zeros(3), None),))
            grow(b.name)
    for b in model.bodies:
        P, pos, qr, joints = body_info[b.name]
        bodies.append(BodyLayout(b.name, b.name, P, pos, qr, joints, b.mass * scale[b.name],
                                 b.inertia * scale[b.name]))
    # loop closures
    equalities, closure_eq, actuator_sites = [], {}, {}
    for j in closures:
        names = []
        if j.kind == "spherical":
            s1 = B.site(j.body_i, f"eq_{j.name}_i", j.point_i)
            s2 = B.site(j.body_j, f"eq_{j.name}_j", j.point_j)
            equalities.append(("connect", f"{j.name}", s1, s2)); names.append(j.name)
        elif j.kind == "revolute":
            a_i = np.asarray(j.axis_i, float)
            sgn = float(np.sign(np.dot(B.R(j.body_j) @ j.axis_j, B.R(j.body_i) @ a_i)) or 1.0)
            a_j = sgn * np.asarray(j.axis_j, float)
            L = closure_length
            for k, (pi, pj) in enumerate(((j.point_i, j.point_j), (j.point_i + L * a_i, j.point_j + L * a_j))):
                s1 = B.site(j.body_i, f"eq_{j.name}_i{k}", pi)
                s2 = B.site(j.body_j, f"eq_{j.name}_j{k}", pj)
                equalities.append(("connect", f"{j.name}_{k}", s1, s2)); names.append(f"{j.name}_{k}")
            actuator_sites[j.name] = (B.site(j.body_j, f"act_{j.name}_j", j.point_j),
                                      B.site(j.body_i, f"act_{j.name}_i", j.point_i), a_i)
        elif j.kind == "fixed":
            s1 = B.site(j.body_i, f"eq_{j.name}_i", j.point_i)
            s2 = B.site(j.body_j, f"eq_{j.name}_j", j.point_j, quat.from_rotation_matrix(j.frame_j))
            equalities.append(("weld", j.name, s1, s2)); names.append(j.name)
        else:   # universal, prismatic, orientation: auxiliary body + weld
            aux = f"aux_{j.name}"
            B.pose[aux] = B.pose[j.body_j]
            joints, sign = B.joint_dofs(j, j.body_i, j.body_j, False, "aux_")
            pos, qr = B.rel_pose(j.body_i, j.body_j)
            bodies.append(BodyLayout(aux, j.body_j, j.body_i, pos, qr, tuple(joints), B.aux_mass,
                                     B.aux_inertia * np.eye(3), aux=True))
            if len(joints) == 1 and joints[0].type in ("hinge", "slide"):
                dof_sign[j.name] = (joints[0].name, sign)
            s1 = B.site(aux, f"eq_{j.name}_aux", np.zeros(3))
            s2 = B.site(j.body_j, f"eq_{j.name}_j", np.zeros(3))
            equalities.append(("weld", j.name, s1, s2)); names.append(j.name)
        closure_eq[j.name] = tuple(names)
    # actuators
    acts = []
    for a in model.actuators:
        if isinstance(a, JointTorque):
            if a.joint in dof_sign:
                jn, sign = dof_sign[a.joint]
                acts.append((a.name, {"joint": jn, "gear": format_floats(sign)}))
            elif a.joint in actuator_sites:
                s_j, s_i, ax = actuator_sites[a.joint]
                acts.append((a.name, {"site": s_j, "refsite": s_i, "gear": format_floats(np.r_[0, 0, 0, ax])}))
            else:  # pragma: no cover - every scalar joint is a tree dof or handled above
                raise ModelError(f"actuator {a.name!r}: joint {a.joint!r} has no MuJoCo transmission")
        elif isinstance(a, BodyTorque):
            s = B.site(a.body, f"act_{a.name}", np.zeros(3))
            r = B.site(a.reaction_body, f"act_{a.name}_ref", np.zeros(3))
            acts.append((a.name, {"site": s, "refsite": r, "gear": format_floats(np.r_[0, 0, 0, a.axis])}))
        else:
            raise ModelError(f"actuator {a.name!r} of type {type(a).__name__} has no MJCF equivalent")
    bodies = [BodyLayout(b.name, b.follows, b.parent, b.pos, b.quat, b.joints, b.mass, b.inertia, b.aux,
                         tuple(B.sites.get(b.name, []))) for b in bodies]
    world_sites = tuple(B.sites.get(None, []))
    return MjcfLayout(tuple(bodies), tuple(j.name for j in tree), closure_eq, tuple(acts), dof_sign, q,
                      tuple(equalities), world_sites)
