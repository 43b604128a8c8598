"""Any sioc model as MJCF (MuJoCo) text (:func:`to_mjcf`), loaded by :func:`build_mujoco`.

The mapping (tree, joints, closures, actuators) is chosen by :func:`sioc.plants.mjcf_layout.mjcf_layout`;
(q, qdot) <-> (qpos, qvel) is :class:`sioc.plants.mjcf_state.StateMap`.  Every attribute value
is escaped (:func:`xml.sax.saxutils.quoteattr`), so names may contain any character.

Constraint solver
-----------------
MuJoCo's equality constraints are soft: MuJoCo solves for the constraint force
f = (A + R)^-1 (a_ref - a_u) with the regularizer R_ii = (1 - d)/d A_ii
(impedance d), a_ref = -b J v - k r - Jdot v (MuJoCo >= 3.7 includes the
centripetal term Jdot v for connect and weld), a_u the unconstrained
constraint-space acceleration.  We use the stiffest admissible values:
``solimp = (0.9999, 0.9999, 0.001, 0.5, 2)`` (0.9999 is MuJoCo's cap
``mjMAXIMP``), ``solref = (2 timestep, 1)`` (the smallest time constant
``refsafe`` admits), the Newton solver with tolerance 1e-12 and the
``diagexact`` flag.  Measured in ``tests/test_mujoco.py``: at consistent states of
the delta robot, mj_forward's body accelerations differ from the DAE's by
5e-5 to 2e-3 relative - the regularization R, the price of MuJoCo's soft
constraints; :meth:`StateMap.refined_forward` (the constraint force fed back as an
applied force, 3 passes) removes it and agrees to ~1e-8, and
:meth:`StateMap.hard_accelerations` (MuJoCo's M, bias, actuator forces and
constraint Jacobian in a hard KKT solve) to ~1e-11.  Open chains have no
constraint rows: mj_forward agrees to round-off.
"""
from __future__ import annotations

from typing import Literal
from xml.sax.saxutils import quoteattr

import numpy as np

from ..errors import ModelError
from ..model import quaternion as quat
from ..model.assembly import Model
from .mjcf_layout import BodyLayout, MjcfLayout, format_floats, mjcf_layout
from .mjcf_state import StateMap

__all__ = ["to_mjcf", "build_mujoco", "DEFAULT_SOLIMP", "INTEGRATORS"]

INTEGRATORS = ("RK4", "implicitfast", "implicit", "Euler")
DEFAULT_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)


def _tag(indent: str, tag: str, attrs, end: str = "/>") -> str:
    """One MJCF element ``<tag k="v" ...`` followed by ``end``; every value is escaped with
    :func:`xml.sax.saxutils.quoteattr` (quotes, ``<``, ``&``, newlines), so a name cannot
    close its attribute or inject another one.  ``attrs``: (key, value) pairs in order."""
    return f"{indent}<{tag}" + "".join(f" {k}={quoteattr(str(v))}" for k, v in attrs) + end


def _frame_z(z):
    """A rotation matrix whose third column is the unit vector z."""
    z = np.asarray(z, float) / np.linalg.norm(z)
    t = np.eye(3)[int(np.argmin(np.abs(z)))]
    x = np.cross(t, z); x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _visual_segments(model: Model):
    pts = {b.name: [] for b in model.bodies}
    for j in model.joints:
        for body, p in ((j.body_i, getattr(j, "point_i", None)), (j.body_j, getattr(j, "point_j", None))):
            if body is not None and p is not None:
                pts[body].append(np.asarray(p, float))
    for o in model.outputs:
        pts[o.body].append(np.asarray(o.point, float))
    return pts


def to_mjcf(model, *, q=None, timestep: float = 2e-4,
            integrator: Literal["RK4", "implicitfast", "implicit", "Euler"] = "RK4",
            mass_scale=1.0, ctrl_range=None, friction: float = 0.0, damping: float = 0.0,
            solref_timeconst: float | None = None, solimp=DEFAULT_SOLIMP,
            closure_length: float = 0.1, aux_mass_ratio: float = 1e-3, prefer_closing=(),
            visual: bool = True, layout: MjcfLayout | None = None) -> str:
    """MJCF text of a sioc model (mapping: :mod:`sioc.plants.mjcf_layout`).

    Parameters
    ----------
    model : Model or CompiledModel
    q : array_like (n,), optional
        Consistent coordinates used as MuJoCo's reference configuration (qpos0);
        default: the model's q0 projected onto Phi = 0.
    timestep : float
        MuJoCo time step (s).
    integrator : {"RK4", "implicitfast", "implicit", "Euler"}
    mass_scale : float or dict
        Factor on every body's mass and inertia (or per body name): a plant that
        differs from the controller's model.
    ctrl_range : (lo, hi), optional
        Actuator bounds, scalars or (m,) arrays (N m or N); None: unlimited.
    friction : float
        Dry friction (MuJoCo ``frictionloss``, N m or N) on every joint dof that
        represents a sioc joint (not on free joints or on the slides of an
        orientation lock, which model a parallelogram, not a joint).
    damping : float
        Extra viscous damping (N m s/rad) on the same dofs, added to the model's
        JointDamping.
    solref_timeconst : float, optional
        Time constant of the equality constraints; default 2 * timestep.
    solimp : 5 numbers
        Impedance of the equality constraints (default: the stiffest admissible).
    closure_length : float
        Distance (m) along the axis of the second connect of a loop-closing revolute.
    aux_mass_ratio : float
        Mass of an auxiliary body relative to the lightest body.
    prefer_closing : sequence of str
        Joints to use as loop closures where possible (default: chosen automatically).
    visual : bool
        Add visual-only capsules (no mass, no contact), a floor grid and a light.
    """
    if integrator not in INTEGRATORS:
        raise ModelError(f"unknown MuJoCo integrator {integrator!r}; valid: {INTEGRATORS}")
    if not (np.isfinite(timestep) and timestep > 0):
        raise ModelError(f"timestep must be positive, got {timestep!r}")
    lay = layout if layout is not None else mjcf_layout(model, q=q, mass_scale=mass_scale,
                                                        closure_length=closure_length,
                                                        aux_mass_ratio=aux_mass_ratio,
                                                        prefer_closing=prefer_closing)
    mdl = model.model if hasattr(model, "sizes") else model
    tau = 2 * timestep if solref_timeconst is None else float(solref_timeconst)
    solref = f"{tau:.17g} 1"
    solimp_s = format_floats(solimp)
    damp = {d.joint: d.coefficient for d in mdl.dampings}
    segs = _visual_segments(mdl)
    ext = np.ptp(lay.q_ref.reshape(-1, 7)[:, :3], axis=0).max() if len(mdl.bodies) > 1 else 1.0
    ext = max(ext, 0.1)
    rad = 0.012 * ext
    children: dict = {}
    for b in lay.bodies:
        children.setdefault(b.parent, []).append(b)
    out = [_tag("", "mujoco", [("model", mdl.name)], ">"),
           '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
           _tag("  ", "option", [("timestep", f"{timestep:.17g}"), ("integrator", integrator),
                                 ("gravity", format_floats(mdl.gravity)), ("solver", "Newton"),
                                 ("iterations", "100"), ("tolerance", "1e-12"), ("ls_iterations", "50")], ">"),
           '    <flag contact="disable" autoreset="disable" diagexact="enable"/>',
           '  </option>',
           '  <visual><global offwidth="1280" offheight="960"/><map znear="0.01"/>'
           '<quality shadowsize="0" offsamples="2" numslices="16" numstacks="8"/></visual>',
           '  <default><geom contype="0" conaffinity="0" group="1"/>'
           '<site group="4" size="0.002"/></default>',
           '  <worldbody>']
    if visual:
        c = lay.q_ref.reshape(-1, 7)[:, :3].mean(axis=0)
        up = np.array([0.0, 0.0, 1.0])          # the floor (visual only) lies below, normal +Z
        low = min(float(np.dot(up, p)) for p in lay.q_ref.reshape(-1, 7)[:, :3]) - 0.6 * ext
        fq = quat.from_rotation_matrix(_frame_z(up))
        out.insert(6, '  <asset><texture type="skybox" builtin="gradient" rgb1="0.97 0.97 1" rgb2="0.65 0.72 0.82" '
                   'width="64" height="64"/><texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" '
                   'rgb2="0.74 0.76 0.78" width="256" height="256"/><material name="grid" texture="grid" '
                   'texrepeat="8 8" reflectance="0"/></asset>')
        reach = ext + 2 * max([np.linalg.norm(p) for v in segs.values() for p in v] + [0.0])
        out.append(_tag("    ", "geom", [("name", "floor"), ("type", "plane"), ("size", f"{reach:.6g} {reach:.6g} 0.01"),
                                            ("material", "grid"), ("pos", format_floats(c + (low - np.dot(up, c)) * up)),
                                            ("quat", format_floats(fq))]))
        out.append(_tag("    ", "light", [("pos", format_floats(c + np.array([0, -ext, 3 * ext]))), ("dir", "0 0.3 -1"),
                                             ("diffuse", "0.8 0.8 0.8"), ("castshadow", "false")]))
        out.append(_tag("    ", "light", [("pos", format_floats(c + np.array([ext, ext, 3 * ext]))), ("dir", "-0.3 -0.3 -1"),
                                             ("diffuse", "0.4 0.4 0.4"), ("castshadow", "false")]))
    for name, p, qs in lay.world_sites:
        out.append(_tag("    ", "site", [("name", name), ("pos", format_floats(p)), ("quat", format_floats(qs))]))
    colors = ["0.20 0.45 0.80 1", "0.85 0.40 0.15 1", "0.20 0.65 0.30 1", "0.70 0.20 0.60 1",
              "0.55 0.55 0.55 1", "0.85 0.70 0.10 1", "0.15 0.65 0.70 1"]

    def emit(b: BodyLayout, depth: int, idx: list):
        ind = "  " * depth
        out.append(_tag(ind, "body", [("name", b.name), ("pos", format_floats(b.pos)), ("quat", format_floats(b.quat))],
                        ">"))
        J = b.inertia
        out.append(_tag(ind + "  ", "inertial", [("pos", "0 0 0"), ("mass", f"{b.mass:.17g}"),
                                                 ("fullinertia", format_floats([J[0, 0], J[1, 1], J[2, 2], J[0, 1],
                                                                                J[0, 2], J[1, 2]]))]))
        for jt in b.joints:
            if jt.type == "free":
                out.append(_tag(ind + "  ", "freejoint", [("name", jt.name)]))
                continue
            attrs = [("name", jt.name), ("type", jt.type), ("pos", format_floats(jt.anchor))]
            if jt.type != "ball":
                attrs.append(("axis", format_floats(jt.axis)))
            d = fl = 0.0
            if jt.frictional:
                d = damping + (damp.get(jt.sioc_joint, 0.0) if jt.type == "hinge" else 0.0)
                fl = friction
            if d:
                attrs.append(("damping", f"{d:.17g}"))
            if fl:
                attrs.append(("frictionloss", f"{fl:.17g}"))
            out.append(_tag(ind + "  ", "joint", attrs))
        for name, p, qs in b.sites:
            out.append(_tag(ind + "  ", "site", [("name", name), ("pos", format_floats(p)), ("quat", format_floats(qs))]))
        if visual and not b.aux:
            col = colors[idx[0] % len(colors)]
            idx[0] += 1
            pts = segs.get(b.name) or []
            if not pts:
                out.append(_tag(ind + "  ", "geom", [("type", "sphere"), ("size", f"{2 * rad:.6g}"), ("rgba", col)]))
            for p in pts:
                if np.linalg.norm(p) < 1e-9:
                    out.append(_tag(ind + "  ", "geom", [("type", "sphere"), ("size", f"{1.5 * rad:.6g}"), ("rgba", col)]))
                else:
                    out.append(_tag(ind + "  ", "geom", [("type", "capsule"), ("fromto", f"0 0 0 {format_floats(p)}"),
                                                         ("size", f"{rad:.6g}"), ("rgba", col)]))
        for c_ in children.get(b.name, []):
            emit(c_, depth + 1, idx)
        out.append(f'{ind}</body>')

    counter = [0]
    for b in children.get(None, []):
        emit(b, 2, counter)
    out.append('  </worldbody>')
    if lay.equalities:
        out.append('  <equality>')
        for typ, name, s1, s2 in lay.equalities:
            out.append(_tag("    ", typ, [("name", f"eq_{name}"), ("site1", s1), ("site2", s2), ("solref", solref),
                                         ("solimp", solimp_s)]))
        out.append('  </equality>')
    if lay.actuators:
        m = len(lay.actuators)
        lo = hi = None
        if ctrl_range is not None:
            lo = np.broadcast_to(np.asarray(ctrl_range[0], float), (m,))
            hi = np.broadcast_to(np.asarray(ctrl_range[1], float), (m,))
            if np.any(lo > hi):
                raise ModelError(f"ctrl_range: lower bound above upper bound ({lo.tolist()}, {hi.tolist()})")
        out.append('  <actuator>')
        for k, (name, attrs) in enumerate(lay.actuators):
            a = [("name", name)] + list(attrs.items())
            if lo is not None and np.isfinite(lo[k]) and np.isfinite(hi[k]):
                a += [("ctrllimited", "true"), ("ctrlrange", f"{lo[k]:.17g} {hi[k]:.17g}")]
            elif lo is not None and (np.isfinite(lo[k]) or np.isfinite(hi[k])):
                raise ModelError(f"actuator {name!r}: MuJoCo needs both bounds finite or both infinite")
            out.append(_tag("    ", "motor", a))
        out.append('  </actuator>')
    out.append('</mujoco>')
    return "\n".join(out) + "\n"


def build_mujoco(model, *, q=None, **options):
    """Load :func:`to_mjcf` of ``model`` into MuJoCo.

    Returns
    -------
    mj_model : mujoco.MjModel
    state_map : StateMap
    xml : str
    """
    import mujoco
    keys = ("mass_scale", "closure_length", "aux_mass_ratio", "prefer_closing")
    lay = mjcf_layout(model, q=q, **{k: options[k] for k in keys if k in options})
    xml = to_mjcf(model, q=q, layout=lay, **{k: v for k, v in options.items() if k not in keys})
    try:
        mjm = mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:
        mdl = model.model if hasattr(model, "sizes") else model
        raise ModelError(f"MuJoCo rejected the MJCF of model {mdl.name!r}: {exc}") from exc
    mdl = model.model if hasattr(model, "sizes") else model
    return mjm, StateMap(mdl, mjm, lay), xml
