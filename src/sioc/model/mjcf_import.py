"""Load an MJCF (MuJoCo XML) file as a sioc :class:`~sioc.model.Model`.

The file is compiled by MuJoCo itself (``mujoco.MjModel.from_xml_path``), which resolves
defaults, ``childclass``, includes, inertias from geoms and the reference configuration
``qpos0``; sioc then reads the compiled arrays, with the bodies posed at ``qpos0`` (which
becomes the model's q0, every joint coordinate zero there).

Mapping
-------
* A body with no joint is welded to its parent: it is merged into the parent's
  composite inertia (bodies welded to the world belong to the ground).  A body with a
  joint is a sioc body named after it; its frame has the MuJoCo body frame's
  orientation and its origin at the centroid, the inertia (``diaginertia`` or
  ``fullinertia``, or from geoms) rotated from MuJoCo's principal frame ``iquat``.
* Joints: ``hinge`` -> :class:`~sioc.model.Revolute`, ``slide`` ->
  :class:`~sioc.model.Prismatic`, ``ball`` -> :class:`~sioc.model.Spherical`, ``free`` ->
  no joint (a free body); two perpendicular hinges at one anchor ->
  :class:`~sioc.model.Universal` (what :func:`sioc.plants.to_mjcf` writes for one).
  Hinge damping -> :class:`~sioc.model.JointDamping`.
* ``<equality>``: ``connect`` -> :class:`~sioc.model.Spherical`, ``weld`` ->
  :class:`~sioc.model.Fixed` (closed chains: the loop closures), between bodies or
  sites; ``joint`` -> a :class:`~sioc.model.CustomConstraint` with MuJoCo's polynomial.
  Equalities that are inactive at start are skipped with a warning.
* ``motor`` actuators on a hinge or slide -> :class:`~sioc.model.JointTorque`, in file
  order; a motor with a site transmission that is a pure torque (gear 0 0 0 a) with a
  ``refsite`` -> :class:`~sioc.model.BodyTorque` about a (fixed in the refsite's frame)
  on the site's body, with the reaction on the refsite's body (what
  :func:`sioc.plants.to_mjcf` writes for a BodyTorque or a loop-closing revolute motor).  The sioc input is the joint torque (force) ``u = |gear| * gain * ctrl``; a
  negative gear reverses the sioc joint's axis, so that +u acts like +ctrl.
  ``model.ctrl_scale`` holds |gear| * gain per input (ctrl = u / ctrl_scale) and
  ``model.input_bounds`` the ctrlrange (and forcerange) in units of u.
* Tendons, contacts (colliding geoms), joint stiffness, armature and friction loss are
  not modelled: they are ignored with a :class:`UserWarning` listing them.  An actuator
  driving a tendon (or a site, slider-crank, ...) is a :class:`ModelFileError`.

Each body (merged ones included) gets a :class:`~sioc.model.imported.Frame` in
``model.frames``; each site too, under its name.
"""
from __future__ import annotations

import math
import os
import warnings

import numpy as np

from ..errors import ModelError
from . import quaternion as quat
from .assembly import Model
from .bodies import RigidBody
from .forces import BodyTorque, JointDamping, JointTorque
from .imported import Frame, JointLimits, ModelFileError, composite_inertia, joint_coordinate
from .joints import CustomConstraint, Fixed, Spherical, Universal

__all__ = ["load_mjcf"]


def _compile(path):
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ModelFileError(f"MJCF file {path!r} does not exist")
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover
        raise ModelFileError("load_mjcf needs the package 'mujoco' (pip install mujoco)") from exc
    try:
        mj = mujoco.MjModel.from_xml_path(path)
    except Exception as exc:                  # MuJoCo's compiler reports every problem as one error
        raise ModelFileError(f"MuJoCo could not compile MJCF file {path!r}: {exc}") from None
    return mujoco, mj


def _listing(names, k=12):
    names = list(names)
    return ", ".join(names[:k]) + (f" and {len(names) - k} more" if len(names) > k else "")


def load_mjcf(path, *, name: str | None = None) -> Model:
    """Read an MJCF file into a :class:`~sioc.model.Model` (see the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        The MJCF file (meshes it references must exist: MuJoCo compiles them).
    name : str, optional
        Model name (default: the MJCF ``model`` attribute).

    Returns
    -------
    Model
        With the extra attributes ``frames``, ``joint_limits``, ``input_bounds``,
        ``ctrl_scale``, ``joint_names``, ``source`` (see :mod:`sioc.model.imported`).

    Raises
    ------
    ModelFileError
        Missing file or anything MuJoCo's compiler rejects (malformed XML, unknown
        element or joint type, zero axis, ...); a moving body without mass; a body with
        several joints other than a Cardan pair; an unsupported actuator or equality.

    Warns
    -----
    UserWarning
        Listing the tendons, colliding geoms and joint properties that are ignored.
    """
    src = os.fspath(path)
    mujoco, mj = _compile(src)
    where = f"MJCF {os.path.basename(src)!r}"
    d = mujoco.MjData(mj)
    d.qpos[:] = mj.qpos0
    mujoco.mj_kinematics(mj, d)
    mujoco.mj_comPos(mj, d)
    Obj = mujoco.mjtObj
    JT = mujoco.mjtJoint

    def nm(obj, i, fallback):
        s = mujoco.mj_id2name(mj, obj, i)
        return s if s else fallback

    bname = ["world"] + [nm(Obj.mjOBJ_BODY, b, f"body{b}") for b in range(1, mj.nbody)]
    jname = [nm(Obj.mjOBJ_JOINT, j, f"{bname[mj.jnt_bodyid[j]]}_joint{j}") for j in range(mj.njnt)]

    # ---- ignored features
    ignored = []
    if mj.ntendon:
        ignored.append("tendons " + _listing(nm(Obj.mjOBJ_TENDON, t, f"tendon{t}") for t in range(mj.ntendon)))
    if not (mj.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT):
        geoms = [nm(Obj.mjOBJ_GEOM, g, f"geom{g}") for g in range(mj.ngeom)
                 if mj.geom_contype[g] or mj.geom_conaffinity[g]]
        if geoms:
            ignored.append("contacts of geoms " + _listing(geoms))
        if mj.npair:
            ignored.append(f"{mj.npair} explicit contact pairs")
    for what, arr in (("stiffness", mj.jnt_stiffness), ("armature", None), ("frictionloss", None)):
        if what == "stiffness":
            bad = [jname[j] for j in range(mj.njnt) if arr[j] != 0]
        else:
            vals = mj.dof_armature if what == "armature" else mj.dof_frictionloss
            bad = sorted({jname[mj.dof_jntid[k]] for k in range(mj.nv) if vals[k] != 0})
        if bad:
            ignored.append(f"joint {what} of " + _listing(bad))
    if ignored:
        warnings.warn(f"{where}: not modelled by sioc, ignored: " + "; ".join(ignored), UserWarning,
                      stacklevel=2)

    # ---- groups of welded bodies
    group = {0: None}
    for b in range(1, mj.nbody):
        p = int(mj.body_parentid[b])
        group[b] = group[p] if mj.body_jntnum[b] == 0 else b
    members: dict = {}
    for b in range(1, mj.nbody):
        members.setdefault(group[b], []).append(b)

    model_name = bytes(mj.names).split(b"\0", 1)[0].decode(errors="replace")
    model = Model(name or model_name or os.path.splitext(os.path.basename(src))[0],
                  gravity=np.array(mj.opt.gravity, float))
    G = {None: (np.eye(3), np.zeros(3))}            # group frame: rotation, origin (centroid)
    for g, bs in members.items():
        if g is None:
            continue
        parts = []
        for b in bs:
            R = d.ximat[b].reshape(3, 3)
            parts.append((float(mj.body_mass[b]), d.xipos[b].copy(), R @ np.diag(mj.body_inertia[b]) @ R.T))
        if sum(p[0] for p in parts) <= 0:
            raise ModelFileError(f"{where}: body {bname[g]!r} has no mass but is moved by joint "
                                 f"{jname[mj.body_jntadr[g]]!r}")
        m, c, Jw = composite_inertia(parts, f"{where}: body {bname[g]!r}")
        R = d.xmat[g].reshape(3, 3).copy()
        J = R.T @ Jw @ R
        try:
            model.add_body(RigidBody(bname[g], m, 0.5 * (J + J.T), c, quat.from_rotation_matrix(R)))
        except ModelError as exc:
            raise ModelFileError(f"{where}: body {bname[g]!r}: {exc}") from None
        G[g] = (R, c)

    def sbody(b):
        g = group[int(b)]
        return None if g is None else bname[g]

    def local_point(b, p_body):
        """A point given in MuJoCo body b's frame, in the sioc frame of b's group."""
        R, c = G[group[int(b)]]
        x = d.xpos[b] + d.xmat[b].reshape(3, 3) @ np.asarray(p_body, float)
        return R.T @ (x - c)

    def local_rot(b, R_body):
        """Axes (columns, in body b's MuJoCo frame) in the sioc frame of b's group."""
        R, _ = G[group[int(b)]]
        return R.T @ d.xmat[b].reshape(3, 3) @ np.asarray(R_body, float)

    frames = {}
    for b in range(mj.nbody):
        frames[bname[b]] = Frame(bname[b], sbody(b), local_point(b, np.zeros(3)), local_rot(b, np.eye(3)))
    for s in range(mj.nsite):
        sn = nm(Obj.mjOBJ_SITE, s, f"site{s}")
        b = int(mj.site_bodyid[s])
        frames.setdefault(sn, Frame(sn, sbody(b), local_point(b, mj.site_pos[s]),
                                    local_rot(b, quat.rotation_matrix(mj.site_quat[s]))))

    # ---- actuators first: their gear signs orient the joints
    used = {bdy.name for bdy in model.bodies}
    sign = {}
    acts = []
    for k in range(mj.nu):
        an = nm(Obj.mjOBJ_ACTUATOR, k, f"actuator{k}")
        trn = int(mj.actuator_trntype[k])
        if trn == int(mujoco.mjtTrn.mjTRN_TENDON):
            raise ModelFileError(f"{where}: actuator {an!r} drives tendon "
                                 f"{nm(Obj.mjOBJ_TENDON, mj.actuator_trnid[k, 0], '?')!r}; sioc models no tendons")
        if (mj.actuator_dyntype[k] != int(mujoco.mjtDyn.mjDYN_NONE) or mj.actuator_gaintype[k] != int(mujoco.mjtGain.mjGAIN_FIXED)
                or mj.actuator_biastype[k] != int(mujoco.mjtBias.mjBIAS_NONE) or mj.actuator_gainprm[k, 0] <= 0):
            raise ModelFileError(f"{where}: actuator {an!r} is not a motor (only <motor> is loaded)")
        if trn == int(mujoco.mjtTrn.mjTRN_SITE):
            # a torque about gear[3:6], fixed in the refsite's frame, on the site's body with
            # the reaction on the refsite's body: a BodyTorque
            site, ref = int(mj.actuator_trnid[k, 0]), int(mj.actuator_trnid[k, 1])
            g6 = np.array(mj.actuator_gear[k, :6], float)
            if ref < 0 or np.abs(g6[:3]).max() > 0 or np.linalg.norm(g6[3:]) == 0:
                raise ModelFileError(f"{where}: actuator {an!r}: a site transmission is loaded only as a pure "
                                     "torque (gear = 0 0 0 ax ay az) with a refsite")
            acts.append((an, ("site", site, ref, g6[3:]), np.linalg.norm(g6[3:]) * float(mj.actuator_gainprm[k, 0]), k))
            continue
        if trn != int(mujoco.mjtTrn.mjTRN_JOINT):
            raise ModelFileError(f"{where}: actuator {an!r} has transmission {mujoco.mjtTrn(trn).name}; "
                                 "sioc loads joint and site transmissions only")
        j = int(mj.actuator_trnid[k, 0])
        if mj.jnt_type[j] not in (int(JT.mjJNT_HINGE), int(JT.mjJNT_SLIDE)):
            raise ModelFileError(f"{where}: actuator {an!r} drives {JT(mj.jnt_type[j]).name} joint "
                                 f"{jname[j]!r}; sioc needs a hinge or slide")
        gear = float(mj.actuator_gear[k, 0])
        if gear == 0:
            raise ModelFileError(f"{where}: actuator {an!r} has gear 0")
        s = 1.0 if gear > 0 else -1.0
        if sign.setdefault(j, s) != s:
            raise ModelFileError(f"{where}: actuators of joint {jname[j]!r} have gears of opposite signs")
        acts.append((an, j, abs(gear) * float(mj.actuator_gainprm[k, 0]), k))

    # ---- joints
    sjoint = {}
    limits = {}
    for b in range(1, mj.nbody):
        nj = int(mj.body_jntnum[b])
        if nj == 0:
            continue
        js = list(range(mj.body_jntadr[b], mj.body_jntadr[b] + nj))
        bi, bj = sbody(mj.body_parentid[b]), bname[b]
        types = [int(mj.jnt_type[j]) for j in js]
        try:
            if nj == 1 and types[0] == int(JT.mjJNT_FREE):
                continue
            if nj == 2 and types == [int(JT.mjJNT_HINGE), int(JT.mjJNT_HINGE)]:
                a1, a2 = d.xaxis[js[0]], d.xaxis[js[1]]
                if np.abs(d.xanchor[js[0]] - d.xanchor[js[1]]).max() > 1e-12 or abs(a1 @ a2) > 1e-9:
                    raise ModelFileError(f"{where}: body {bj!r} has two hinges {jname[js[0]]!r}, {jname[js[1]]!r} "
                                         "that do not form a Cardan joint (same anchor, perpendicular axes)")
                jn = jname[js[0]]
                x = d.xanchor[js[0]]
                Ri = np.eye(3) if bi is None else G[group[int(mj.body_parentid[b])]][0]
                Ri_c = G[b][0]
                model.add_joint(Universal(jn, bi, bj, point_i=x if bi is None else Ri.T @ (x - G[group[int(mj.body_parentid[b])]][1]),
                                          point_j=Ri_c.T @ (x - G[b][1]), axis_i=Ri.T @ a1, axis_j=Ri_c.T @ a2))
                for j in js:
                    sjoint[j] = None
                continue
            if nj == 3 and types == [int(JT.mjJNT_SLIDE)] * 3:
                # three mutually orthogonal slides: a pure relative translation, i.e. the
                # orientation lock sioc's own MJCF export writes for an Orientation joint
                ax = np.array([d.xaxis[j] for j in js])
                if np.abs(ax @ ax.T - np.eye(3)).max() > 1e-9:
                    raise ModelFileError(f"{where}: body {bj!r} has three slides "
                                         f"({_listing(jname[j] for j in js)}) whose axes are not orthonormal")
                driven = [jname[j] for j in js if j in sign]
                if driven:
                    raise ModelFileError(f"{where}: slides {driven} of body {bj!r} are driven by actuators; "
                                         "a triple of slides is loaded only as an unactuated orientation lock")
                jn = jname[js[0]]
                model.orientation_lock(jn, bi, bj)
                for j in js:
                    sjoint[j] = None
                continue
            if nj != 1:
                raise ModelFileError(f"{where}: body {bj!r} has {nj} joints "
                                     f"({_listing(jname[j] for j in js)}); sioc loads one joint per body "
                                     "(a Cardan pair of hinges, or three orthogonal slides as an "
                                     "orientation lock)")
            j = js[0]
            jn = jname[j]
            if jn in used:
                jn = f"{jn}_joint"
            x, a = d.xanchor[j].copy(), d.xaxis[j] * sign.get(j, 1.0)
            if types[0] == int(JT.mjJNT_HINGE):
                model.revolute(jn, bi, bj, point=x, axis=a)
                if mj.dof_damping[mj.jnt_dofadr[j]] > 0:
                    model.add_force(JointDamping(f"{jn}_damping", jn, float(mj.dof_damping[mj.jnt_dofadr[j]])))
            elif types[0] == int(JT.mjJNT_SLIDE):
                model.prismatic(jn, bi, bj, point=x, axis=a)
            elif types[0] == int(JT.mjJNT_BALL):
                model.spherical(jn, bi, bj, point=x)
            else:
                raise ModelFileError(f"{where}: body {bj!r}: a free joint must be the body's only joint")
        except ModelFileError:
            raise
        except ModelError as exc:
            raise ModelFileError(f"{where}: joint {jname[js[0]]!r} of body {bj!r}: {exc}") from None
        used.add(jn)
        sjoint[j] = jn
        if types[0] in (int(JT.mjJNT_HINGE), int(JT.mjJNT_SLIDE)):
            lo, hi = (mj.jnt_range[j] if mj.jnt_limited[j] else (-math.inf, math.inf))
            if sign.get(j, 1.0) < 0:
                lo, hi = -hi, -lo
            q0 = float(mj.qpos0[mj.jnt_qposadr[j]])
            limits[jn] = JointLimits(jn, "revolute" if types[0] == int(JT.mjJNT_HINGE) else "prismatic",
                                     float(lo) - q0 * sign.get(j, 1.0), float(hi) - q0 * sign.get(j, 1.0),
                                     damping=float(mj.dof_damping[mj.jnt_dofadr[j]]),
                                     friction=float(mj.dof_frictionloss[mj.jnt_dofadr[j]]))

    # ---- equalities: loop closures and couplings
    EQ = mujoco.mjtEq
    for e in range(mj.neq):
        en = nm(Obj.mjOBJ_EQUALITY, e, f"equality{e}")
        if en in used:
            en = f"{en}_equality"
        if not mj.eq_active0[e]:
            warnings.warn(f"{where}: equality {en!r} is inactive at start; skipped", UserWarning, stacklevel=2)
            continue
        typ, o1, o2 = int(mj.eq_type[e]), int(mj.eq_obj1id[e]), int(mj.eq_obj2id[e])
        data = np.array(mj.eq_data[e], float)
        try:
            if typ in (int(EQ.mjEQ_CONNECT), int(EQ.mjEQ_WELD)):
                if mj.eq_objtype[e] == int(Obj.mjOBJ_SITE):
                    b1, b2 = int(mj.site_bodyid[o1]), int(mj.site_bodyid[o2])
                    p1, p2 = local_point(b1, mj.site_pos[o1]), local_point(b2, mj.site_pos[o2])
                    S1 = local_rot(b1, quat.rotation_matrix(mj.site_quat[o1]))
                    S2 = local_rot(b2, quat.rotation_matrix(mj.site_quat[o2]))
                    F = S2 @ S1.T                          # body 1's axes in body 2's frame
                else:
                    b1, b2 = o1, o2
                    if typ == int(EQ.mjEQ_CONNECT):
                        p1, p2 = local_point(b1, data[0:3]), local_point(b2, data[3:6])
                    else:
                        p1, p2 = local_point(b1, data[3:6]), local_point(b2, data[0:3])
                        Rrel = quat.rotation_matrix(data[6:10] / np.linalg.norm(data[6:10]))
                        F = local_rot(b2, np.eye(3)) @ Rrel.T @ local_rot(b1, np.eye(3)).T
                s1, s2 = sbody(b1), sbody(b2)
                if s2 is None:
                    s1, s2, p1, p2 = s2, s1, p2, p1
                    if typ == int(EQ.mjEQ_WELD):
                        F = F.T
                if s1 == s2:
                    raise ModelFileError(f"{where}: equality {en!r} joins body {s1!r} to itself")
                if typ == int(EQ.mjEQ_CONNECT):
                    model.add_joint(Spherical(en, s1, s2, point_i=p1, point_j=p2))
                else:
                    model.add_joint(Fixed(en, s1, s2, point_i=p1, point_j=p2, frame_j=F))
            elif typ == int(EQ.mjEQ_JOINT):
                j1 = sjoint.get(o1)
                j2 = sjoint.get(o2) if o2 >= 0 else None
                if j1 is None or (o2 >= 0 and j2 is None):
                    raise ModelFileError(f"{where}: equality {en!r} couples a joint that is not a hinge or slide")
                c = data[:5]
                s1_, s2_ = sign.get(o1, 1.0), sign.get(o2, 1.0)

                def coupling(kin, t, j1=j1, j2=j2, c=c, s1_=s1_, s2_=s2_):
                    y = s1_ * joint_coordinate(model, j1, kin)
                    if j2 is None:
                        return [y - c[0]]
                    x = s2_ * joint_coordinate(model, j2, kin)
                    return [y - (c[0] + c[1] * x + c[2] * x ** 2 + c[3] * x ** 3 + c[4] * x ** 4)]
                model.add_constraint(CustomConstraint(en, coupling, 1))
            else:
                raise ModelFileError(f"{where}: equality {en!r} of type {EQ(typ).name} is not supported "
                                     "(connect, weld and joint are)")
        except ModelFileError:
            raise
        except ModelError as exc:
            raise ModelFileError(f"{where}: equality {en!r}: {exc}") from None
        used.add(en)

    # ---- actuators
    lo, hi, scale = [], [], []
    for an, j, sc, k in acts:
        if an in used:
            an = f"{an}_motor"
        if isinstance(j, tuple):                      # site transmission
            _, site, ref, ax = j
            sb, rb = int(mj.site_bodyid[site]), int(mj.site_bodyid[ref])
            if sbody(sb) is None or sbody(sb) == sbody(rb):
                raise ModelFileError(f"{where}: actuator {an!r}: its site and refsite are on the same rigid body "
                                     "or the site is on the ground")
            axis = local_rot(rb, quat.rotation_matrix(mj.site_quat[ref])) @ (ax / np.linalg.norm(ax))
            model.add_actuator(BodyTorque(an, body=sbody(sb), axis=axis, reaction_body=sbody(rb)))
            jn = None
        else:
            jn = sjoint[j]
            model.add_actuator(JointTorque(an, joint=jn))
        used.add(an)
        lim = (mj.actuator_ctrlrange[k] * sc) if mj.actuator_ctrllimited[k] else np.array([-math.inf, math.inf])
        if mj.actuator_forcelimited[k]:
            fr = mj.actuator_forcerange[k] * (sc / float(mj.actuator_gainprm[k, 0]))   # |gear| f
            lim = np.array([max(lim[0], fr[0]), min(lim[1], fr[1])])
        lo.append(float(lim[0])); hi.append(float(lim[1])); scale.append(sc)
        if jn in limits:
            old = limits[jn]
            limits[jn] = JointLimits(old.joint, old.kind, old.lower, old.upper, old.velocity,
                                     max(abs(lim[0]), abs(lim[1])), old.damping, old.friction)
    model.frames = frames
    model.joint_limits = limits
    model.input_bounds = (np.array(lo, float), np.array(hi, float))
    model.ctrl_scale = np.array(scale, float)
    model.joint_names = {jname[j]: v for j, v in sjoint.items() if v is not None}
    model.source = src
    return model
