"""Joint space of open revolute chains: the Kane joint-space ODE and :class:`JointSpaceModel`.

For a model whose bodies form a tree of revolute joints rooted at the ground (the serial
arm), :class:`JointSpaceModel` gives the explicit embedding q(theta) (every body's pose
composed from its parent's and a rotation about the joint axis, with the Euler parameters
as quaternion products (:func:`sioc.model.quaternion.product`), smooth in theta; q(0) = q_ref), T = dq/dtheta, and the joint-space
ODE of the Lagrangian L(theta, theta_dot) = 1/2 theta_dot^T M_theta theta_dot - U(q(theta)),
M_theta = T^T M(q(theta)) T (the DAE projected on the joint coordinates), written in Kane's
form (projected Newton-Euler with rotation matrices, first derivatives only; see
:func:`joint_space_expressions`): about 470 expression nodes for the arm instead of ~4300
for the literal T^T M T Lagrangian, which matters for NMPC1, the acados peer and the plant.
It agrees with Pinocchio's ABA to 1e-14 (tests).

:func:`joint_space_expressions` builds these expressions with whatever ``casadi`` module is
importable (the regular one, or the slim CasADi of the acados peer venv).
"""
from __future__ import annotations

import numpy as np

from ..errors import ModelError
from ..model import quaternion as quat
from .cfunction import CFunction
from .functions import CompiledModel
from .joint_coordinates import model_cache, reference_configuration, revolute_functions, revolute_joints

__all__ = ["JointSpaceModel", "joint_space_model", "joint_space_expressions"]


def _tree_order(model):
    """Parent joint of every body for a tree of revolute joints rooted at the ground."""
    if model.constraints:
        raise ModelError(f"model {model.name!r} has custom constraints: not an open revolute chain")
    parent = {}
    for j in model.joints:
        if j.kind != "revolute":
            raise ModelError(f"model {model.name!r}: joint {j.name!r} is {j.kind}; the joint-space "
                             "model needs a tree of revolute joints (use the DAE-based controllers)")
        if j.body_j in parent:
            raise ModelError(f"model {model.name!r}: body {j.body_j!r} has two parent joints "
                             "(closed kinematic loop); the joint-space model needs an open chain")
        parent[j.body_j] = j
    names = [b.name for b in model.bodies]
    missing = [b for b in names if b not in parent]
    if missing:
        raise ModelError(f"model {model.name!r}: bodies {missing} have no revolute parent joint")
    order, placed = [], {None}
    while len(order) < len(names):
        progress = False
        for b in names:
            if b not in placed and parent[b].body_i in placed:
                order.append(b); placed.add(b); progress = True
        if not progress:
            raise ModelError(f"model {model.name!r}: the revolute joints do not form a tree rooted at the ground")
    return order, parent


def _embedding(model, q_ref, theta, cs):
    """q(theta) as a CasADi column for a revolute tree (see module docstring)."""
    order, parent = _tree_order(model)
    index = {j.name: i for i, j in enumerate(x for x in model.joints if x.kind == "revolute")}
    pose = {None: (cs.DM.zeros(3, 1), cs.DM([1.0, 0.0, 0.0, 0.0]), None)}
    ref = {}
    for b in range(len(model.bodies)):
        e = np.asarray(q_ref[7 * b + 3:7 * b + 7], float)
        ref[model.bodies[b].name] = (np.asarray(q_ref[7 * b:7 * b + 3], float), e / np.linalg.norm(e))
    blocks = {}
    for body in order:
        j = parent[body]
        th = theta[index[j.name]]
        r_i, e_i, _ = pose[j.body_i]
        e_i0 = np.array([1.0, 0, 0, 0]) if j.body_i is None else ref[j.body_i][1]
        e_j0 = ref[body][1]
        conj = np.array([e_i0[0], -e_i0[1], -e_i0[2], -e_i0[3]])
        e_c = np.asarray(quat.product(cs.DM(conj), cs.DM(e_j0))).ravel()          # e_i0^* (x) e_j0
        ax = np.asarray(j.axis_i, float)
        e_rot = cs.vertcat(cs.cos(th / 2), cs.sin(th / 2) * ax[0], cs.sin(th / 2) * ax[1], cs.sin(th / 2) * ax[2])
        e_j = quat.product(quat.product(e_i, e_rot), cs.DM(e_c))
        A_i = quat.rotation_matrix(e_i) if j.body_i is not None else cs.DM.eye(3)
        A_j = quat.rotation_matrix(e_j)
        r_j = r_i + cs.mtimes(A_i, cs.DM(np.asarray(j.point_i, float))) - cs.mtimes(A_j, cs.DM(np.asarray(j.point_j, float)))
        pose[body] = (r_j, e_j, None)
        blocks[body] = cs.vertcat(r_j, e_j)
    return cs.vertcat(*[blocks[b.name] for b in model.bodies])


def _rodrigues(cs, axis, angle):
    a = np.asarray(axis, float)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return cs.DM.eye(3) + cs.sin(angle) * cs.DM(K) + (1 - cs.cos(angle)) * cs.DM(K @ K)


def joint_space_expressions(model, q_ref, theta, theta_dot, u, sigma, fext=None):
    """Symbolic joint-space dynamics of a revolute tree (Kane's projected Newton-Euler form).

    For every body b: rotation R_b(theta) = R_parent Rot(axis, theta_j) C_b, centroid
    r_b(theta), linear and angular Jacobians Jv_b = dr_b/dtheta, Jw_b (sums of the world joint
    axes up the chain), omega_b = Jw_b theta_dot, world inertia I_b = R_b J_b R_b^T; then

        M_theta = sum_b m_b Jv_b^T Jv_b + Jw_b^T I_b Jw_b
        h = sum_b m_b Jv_b^T (dJv_b/dt theta_dot - g) + Jw_b^T (I_b dJw_b/dt theta_dot + omega_b x I_b omega_b)
        M_theta theta_ddot = tau(u, sigma, fext) - h,

    with the generalized forces tau by virtual power from the model's actuators, disturbances,
    dampings and point forces.  This is the Lagrangian of the module docstring written with
    first derivatives only, which keeps the expression (and its Jacobian) small.

    Parameters
    ----------
    model : sioc.model.Model
    q_ref : array_like (n,)
        Reference configuration (theta = 0), e.g. :func:`reference_configuration`.
    theta, theta_dot : casadi SX (k, 1)
        Joint angles and rates (joints as in :func:`revolute_joints`).
    u : casadi SX (m, 1)
    sigma : casadi SX (d, 1)
        Disturbances (a zero-length column for none).
    fext : casadi SX (3 * point forces, 1), optional

    Returns
    -------
    dict
        ``q``, ``qdot`` (DAE coordinates and velocities), ``y`` (outputs), ``theta_ddot``,
        ``M_theta`` (k x k), ``T`` (n x k), all CasADi expressions of the arguments.
    """
    import casadi as cs
    from ..model.forces import BodyTorque, JointTorque
    order, parent = _tree_order(model)
    k = theta.numel()
    rev = [j.name for j in model.joints if j.kind == "revolute"]
    q_ref = np.asarray(q_ref, float)
    R_ref = {}
    for b, body in enumerate(model.bodies):
        e = q_ref[7 * b + 3:7 * b + 7]
        R_ref[body.name] = quat.rotation_matrix(e / np.linalg.norm(e))
    R = {None: cs.DM.eye(3)}
    r = {None: cs.DM.zeros(3, 1)}
    Jw = {None: cs.SX.zeros(3, k)}
    Jv, omega = {}, {}
    M = cs.SX.zeros(k, k)
    h = cs.SX.zeros(k, 1)
    g = cs.DM(np.asarray(model.gravity, float))
    for body in order:
        j = parent[body]
        i = j.body_i
        ji = rev.index(j.name)
        Ai = R[i]
        C = (np.eye(3) if i is None else R_ref[i]).T @ R_ref[body]
        Rj = cs.mtimes([Ai, _rodrigues(cs, j.axis_i, theta[ji]), cs.DM(C)])
        rj = r[i] + cs.mtimes(Ai, cs.DM(np.asarray(j.point_i, float))) - cs.mtimes(Rj, cs.DM(np.asarray(j.point_j, float)))
        Jwj = cs.SX(Jw[i])
        Jwj[:, ji] = Jwj[:, ji] + cs.mtimes(Ai, cs.DM(np.asarray(j.axis_i, float)))
        R[body], r[body], Jw[body] = Rj, rj, Jwj
        Jvj = cs.jacobian(rj, theta)
        Jv[body] = Jvj
        bd = model.body(body)
        v = cs.mtimes(Jvj, theta_dot)
        w = cs.mtimes(Jwj, theta_dot)
        omega[body] = w
        Iw = cs.mtimes([Rj, cs.DM(bd.inertia), Rj.T])
        a0 = cs.jtimes(v, theta, theta_dot)
        al0 = cs.jtimes(w, theta, theta_dot)
        M = M + bd.mass * cs.mtimes(Jvj.T, Jvj) + cs.mtimes([Jwj.T, Iw, Jwj])
        h = (h + bd.mass * cs.mtimes(Jvj.T, a0 - g)
             + cs.mtimes(Jwj.T, cs.mtimes(Iw, al0) + cs.cross(w, cs.mtimes(Iw, w))))
    # embedding q(theta) (DAE coordinates) for the state map and generic force columns
    q = _embedding(model, q_ref, theta, cs)
    T = cs.jacobian(q, theta)

    def Jw_of(body):
        return Jw[body]

    def axis_of(body, axis):
        return cs.mtimes(R[body], cs.DM(np.asarray(axis, float)))

    def generalized(items, values):
        tau = cs.SX.zeros(k, 1)
        for c, item in enumerate(items):
            if isinstance(item, JointTorque) and model.joint(item.joint).kind == "revolute":
                jj = model.joint(item.joint)
                a = axis_of(jj.body_i, jj.axis_i)
                col = cs.mtimes((Jw_of(jj.body_j) - Jw_of(jj.body_i)).T, a)
            elif isinstance(item, BodyTorque):
                a = axis_of(item.reaction_body, item.axis)
                col = cs.mtimes((Jw_of(item.body) - Jw_of(item.reaction_body)).T, a)
            else:                      # any other generalized force: T^T column
                col = cs.mtimes(T.T, item.column(model.kinematics(q), model))
            tau = tau + col * values[c]
        return tau

    tau = generalized(model.actuators, u) + generalized(model.disturbances, sigma)
    for dmp in model.dampings:
        jj = model.joint(dmp.joint)
        col = cs.mtimes((Jw_of(jj.body_j) - Jw_of(jj.body_i)).T, axis_of(jj.body_i, jj.axis_i))
        tau = tau - dmp.coefficient * cs.dot(col, theta_dot) * col
    for c, pf in enumerate(model.point_forces):
        p = r[pf.body] + cs.mtimes(R[pf.body], cs.DM(np.asarray(pf.point, float)))
        tau = tau + cs.mtimes(cs.jacobian(p, theta).T, fext[3 * c:3 * c + 3])
    thdd = cs.solve(M, tau - h)
    from ..model.outputs import PointOutput
    rows = []
    for o in model.outputs:
        if isinstance(o, PointOutput):
            pnt = r[o.body] + cs.mtimes(R[o.body], cs.DM(np.asarray(o.point, float)))
            rows += [pnt[c] for c in o.components]
        else:                                              # pragma: no cover - other output kinds
            rows += list(o.rows(model.kinematics(q)))
    y = cs.vertcat(*rows) if rows else cs.SX.zeros(0, 1)
    return {"q": q, "qdot": cs.mtimes(T, theta_dot), "y": y, "theta_ddot": thdd, "M_theta": M, "T": T}


class JointSpaceModel:
    """Joint-space ODE x = (theta, theta_dot) of an open revolute chain, as CasADi functions.

    Attributes
    ----------
    cm : CompiledModel
    joints : tuple of str
        Revolute joints = coordinates theta (rad), zero at :func:`reference_configuration`.
    k : int
        Number of joints.
    acceleration : casadi.Function
        (theta, theta_dot, u, sigma) -> theta_ddot.
    rhs : casadi.Function
        (x, u, sigma) -> xdot with x = (theta, theta_dot).
    embedding : casadi.Function
        (theta, theta_dot) -> (q, qdot, y).
    mass : casadi.Function
        theta -> M_theta.
    """

    def __init__(self, cm: CompiledModel):
        import casadi as cs
        model = cm.model
        _tree_order(model)
        self.cm = cm
        self.joints = revolute_joints(cm)
        self.k = k = len(self.joints)
        m, d = model.m, model.d
        if model.point_forces:
            raise ModelError(f"model {model.name!r}: time-varying point forces are not supported by the "
                             "joint-space model (its ODE has no time input)")
        self.q_ref = reference_configuration(cm)
        th = cs.SX.sym("theta", k); thd = cs.SX.sym("theta_dot", k)
        u = cs.SX.sym("u", m); sig = cs.SX.sym("sigma", d)
        ex = joint_space_expressions(model, self.q_ref, th, thd, u, sig)
        self.expressions = ex
        self.symbols = {"theta": th, "theta_dot": thd, "u": u, "sigma": sig}
        self.acceleration = cs.Function("theta_ddot", [th, thd, u, sig], [ex["theta_ddot"]])
        x = cs.vertcat(th, thd)
        self.rhs = cs.Function("joint_ode", [x, u, sig], [cs.vertcat(thd, ex["theta_ddot"])])
        self.rhs_jacobian = cs.Function("joint_ode_jac", [x, u, sig],
                                        [cs.jacobian(cs.vertcat(thd, ex["theta_ddot"]), x)])
        self.embedding = cs.Function("embedding", [th, thd], [ex["q"], ex["qdot"], ex["y"]])
        self.mass = cs.Function("M_theta", [th], [ex["M_theta"]])
        self._c = {}

    def compiled(self, which: str) -> CFunction:
        """Compiled version of ``"rhs"``, ``"rhs_jacobian"`` or ``"embedding"`` (cached)."""
        if which not in ("rhs", "rhs_jacobian", "embedding"):
            raise ModelError(f"unknown joint-space function {which!r}")
        if which not in self._c:
            self._c[which] = CFunction(getattr(self, which), f"sioc_js_{which}")
        return self._c[which]

    def state_from_dae(self, q, qdot) -> np.ndarray:
        """x = (theta, theta_dot) (2k,) from DAE coordinates (angles wrapped to (-pi, pi])."""
        th, thd = revolute_functions(self.cm)["rates"](q, qdot)
        return np.concatenate([np.array(th).ravel(), np.array(thd).ravel()])

    def dae_from_state(self, x):
        """(q, qdot) (n,), (n,) of a joint state x = (theta, theta_dot)."""
        q, qd, _ = self.embedding(x[:self.k], x[self.k:])
        return np.array(q).ravel(), np.array(qd).ravel()


def joint_space_model(cm: CompiledModel) -> JointSpaceModel:
    """The (cached) :class:`JointSpaceModel` of ``cm``; ModelError if it is not an open revolute chain."""
    c = model_cache(cm)
    if "joint_space" not in c:
        c["joint_space"] = JointSpaceModel(cm)
    return c["joint_space"]
