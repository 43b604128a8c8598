"""Revolute joint coordinates of a sioc model: angles, rates and the actuated joints.

Derived from the sioc model (joints, bodies) by CasADi, with no robot-specific formula.
The derived functions are memoized per compiled model (:func:`model_cache`), shared with
:mod:`sioc.compiled.inverse_kinematics`, :mod:`sioc.compiled.joint_reference` and
:mod:`sioc.compiled.joint_space`.

Joint angles
------------
The angle of a revolute joint between body i (None = ground) and body j is the rotation of
body j relative to body i about the joint axis a = A_i axis_i (positive as the joint's
actuator, see :mod:`sioc.model.forces`), measured from the model's reference configuration
q_ref = the projected q0 (:func:`sioc.compiled.consistent_initial_state`)::

    theta = atan2(a . (f_i x f_j), f_i . f_j),  f_i = A_i f,  f_j = A_j (A_j,ref^T A_i,ref f)

with f a unit vector perpendicular to axis_i in body i.  theta is zero at q_ref and lies in
(-pi, pi]; :func:`revolute_angle_history` unwraps it along a trajectory.  Rates are
theta_dot = (d theta / dq) qdot (equal to the relative angular velocity about the axis on
the constraint manifold).
"""
from __future__ import annotations

import weakref

import numpy as np

from ..errors import ModelError
from ..model import quaternion as quat
from ..model.joints import perpendicular_pair
from .cfunction import CFunction
from .functions import CompiledModel
from .initial_state import check_vector, consistent_initial_state

__all__ = ["revolute_joints", "revolute_angles", "revolute_rates", "revolute_angle_history",
           "reference_configuration", "actuated_joint_indices", "wrap_angle", "revolute_rates_function",
           "revolute_functions", "model_cache"]

_CACHE: "weakref.WeakKeyDictionary[CompiledModel, dict]" = weakref.WeakKeyDictionary()


def model_cache(cm: CompiledModel) -> dict:
    """The memo of functions derived from ``cm`` (dropped with ``cm``); ModelError if ``cm`` is
    not a CompiledModel."""
    if not isinstance(cm, CompiledModel):
        raise ModelError(f"expected a CompiledModel, got {type(cm).__name__}")
    return _CACHE.setdefault(cm, {})


def wrap_angle(a):
    """Angle(s) wrapped into (-pi, pi] (rad)."""
    return -((-np.asarray(a, float) + np.pi) % (2 * np.pi) - np.pi)


def reference_configuration(cm: CompiledModel) -> np.ndarray:
    """q_ref (n,): the model's q0 projected onto Phi = 0 (zero of every joint angle)."""
    c = model_cache(cm)
    if "q_ref" not in c:
        q = consistent_initial_state(cm).q.copy()
        q.setflags(write=False)
        c["q_ref"] = q
    return c["q_ref"]


def revolute_joints(cm: CompiledModel) -> tuple[str, ...]:
    """Names of the model's revolute joints, in the order they were added."""
    return tuple(j.name for j in cm.model.joints if j.kind == "revolute")


def revolute_functions(cm: CompiledModel) -> dict:
    """CasADi functions of the revolute joints (cached): ``theta`` q -> theta (k,), ``J`` q ->
    J_theta (k, n), ``rates`` (q, v) -> (theta, J_theta v), ``acc_term`` (q, v) ->
    d(J_theta v)/dq v, and ``joints`` (their names)."""
    c = model_cache(cm)
    if "revolute" in c:
        return c["revolute"]
    import casadi as cs
    model = cm.model
    n = model.n
    q_ref = reference_configuration(cm)
    joints = [j for j in model.joints if j.kind == "revolute"]
    q = cs.SX.sym("q", n)
    v = cs.SX.sym("v", n)
    kin = model.kinematics(q)

    def rot_ref(body):
        if body is None:
            return np.eye(3)
        b = model.body_index(body)
        e = q_ref[7 * b + 3:7 * b + 7]
        return quat.rotation_matrix(e / np.linalg.norm(e))

    rows = []
    for j in joints:
        f, _ = perpendicular_pair(j.axis_i)
        f_j_local = rot_ref(j.body_j).T @ rot_ref(j.body_i) @ f
        a = kin.vector(j.body_i, j.axis_i)
        fi = kin.vector(j.body_i, f)
        fj = kin.vector(j.body_j, f_j_local)
        rows.append(cs.atan2(cs.dot(a, cs.cross(fi, fj)), cs.dot(fi, fj)))
    theta = cs.vertcat(*rows) if rows else cs.SX.zeros(0, 1)
    J = cs.jacobian(theta, q)
    Jv = cs.mtimes(J, v)
    acc_term = cs.mtimes(cs.jacobian(Jv, q), v)
    funcs = {"joints": tuple(j.name for j in joints),
             "theta": cs.Function("theta", [q], [theta]),
             "J": cs.Function("J_theta", [q], [J]),
             "rates": cs.Function("theta_rates", [q, v], [theta, Jv]),
             "acc_term": cs.Function("theta_acc_term", [q, v], [acc_term])}
    c["revolute"] = funcs
    return funcs


def revolute_rates_function(cm: CompiledModel) -> CFunction:
    """Compiled (q, qdot) -> (theta (k,), theta_dot (k,)) for the per-step hot paths (cached)."""
    c = model_cache(cm)
    if "rates_c" not in c:
        c["rates_c"] = CFunction(revolute_functions(cm)["rates"], "sioc_theta_rates")
    return c["rates_c"]


def revolute_angles(cm: CompiledModel, q) -> np.ndarray:
    """Relative angle (rad) of every revolute joint about its axis at q, shape (k,).

    Zero at :func:`reference_configuration`, in (-pi, pi]; joints in the order of
    :func:`revolute_joints`.
    """
    q = check_vector(q, cm.sizes.n, "q")
    return np.array(revolute_functions(cm)["theta"](q)).ravel()


def revolute_rates(cm: CompiledModel, q, qdot) -> np.ndarray:
    """Joint rates theta_dot (rad/s), shape (k,), from (q, qdot)."""
    n = cm.sizes.n
    q = check_vector(q, n, "q")
    qdot = check_vector(qdot, n, "qdot")
    return np.array(revolute_functions(cm)["rates"](q, qdot)[1]).ravel()


def revolute_angle_history(cm: CompiledModel, Q) -> np.ndarray:
    """Unwrapped (continuous) joint angles along a trajectory Q (N, n) -> (N, k)."""
    Q = np.atleast_2d(np.asarray(Q, float))
    if Q.shape[1] != cm.sizes.n:
        raise ModelError(f"Q must have shape (N, {cm.sizes.n}), got {Q.shape}")
    f = revolute_functions(cm)["theta"]
    th = np.array(f.map(Q.shape[0])(Q.T)).T.reshape(Q.shape[0], -1)
    return np.unwrap(th, axis=0)


def actuated_joint_indices(cm: CompiledModel) -> np.ndarray:
    """For each input (in model order), the index into :func:`revolute_joints` of the revolute
    joint its :class:`~sioc.model.JointTorque` drives.

    Raises
    ------
    ModelError
        If an input is not a joint torque on a revolute joint (e.g. the arm's absolute
        ``BodyTorque`` layout): joint-space controllers need joint motors.
    """
    from ..model.forces import JointTorque
    names = revolute_joints(cm)
    idx = []
    for a in cm.model.actuators:
        if not isinstance(a, JointTorque) or a.joint not in names:
            raise ModelError(f"input {a.name!r} of model {cm.model.name!r} is not a motor of a revolute "
                             "joint; joint-space controllers need JointTorque actuators on revolute joints")
        idx.append(names.index(a.joint))
    return np.array(idx, dtype=int)
