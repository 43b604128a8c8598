"""Pinocchio as the independent reference for models loaded from files.

:class:`PinReference` reads the same URDF with ``pinocchio.buildModelFromUrdf`` and maps a
Pinocchio state (q, v) to the sioc DAE state (7 coordinates per body: centroid r, Euler
parameters e) with Pinocchio's own forward kinematics:

* body b is the group of links named after its first link L (``model.frames[L]``); its
  centroid sits at ``c = -R_Lb^T p_Lb`` in L's frame and its axes are ``R_L R_Lb^T``,
  with (p_Lb, R_Lb) the link frame in the body frame;
* r = p_L + R_L c, e from the rotation; r_dot = v_L + w x rho (rho = R_L c),
  e_dot = L(e)^T w / 2 (w: global angular velocity, LOCAL_WORLD_ALIGNED);
* r_ddot = a_L + alpha x rho + w x (w x rho) (classical accelerations),
  e_ddot = L(e)^T alpha / 2 - |e_dot|^2 e  (from w = 2 L(e) e_dot and e.e = 1).

So q_dot = T v and q_ddot = T v_dot + a0(q, v), with T = dq/dv and a0 the acceleration at
v_dot = 0.  Joint-space accelerations of sioc are read back as the least-squares solution
of T v_dot = q_ddot - a0 (T has full column rank), and the sioc joint torques of a motion
(RNEA) as the least-squares solution (u, lambda) of  M q_ddot - Q = A u - Phi_q^T lambda.
Nothing here uses the sioc kinematics.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from sioc.model import quaternion as quat

__all__ = ["PinReference", "rel_err"]


def rel_err(x, ref) -> float:
    """max |x - ref| / max |ref|."""
    x, ref = np.asarray(x, float), np.asarray(ref, float)
    return float(np.abs(x - ref).max() / np.abs(ref).max())


class PinReference:
    """Pinocchio model of a URDF and the map of its states to a sioc model's DAE states."""

    def __init__(self, sioc_model, cm, path, *, floating=False, locked=(), mimic=False):
        path = str(path)
        if floating:
            model = pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer(), mimic=mimic)
        else:
            model = pin.buildModelFromUrdf(path, mimic=mimic)
        if locked:                                  # names (locked at 0) or {name: value}
            values = locked if isinstance(locked, dict) else dict.fromkeys(locked, 0.0)
            q_ref = pin.neutral(model)
            for nme, val in values.items():
                q_ref[model.joints[model.getJointId(nme)].idx_q] = val
            model = pin.buildReducedModel(model, [model.getJointId(n) for n in values], q_ref)
        self.model, self.data = model, model.createData()
        self.sm, self.cm = sioc_model, cm
        self.links = []
        for b in sioc_model.bodies:
            fr = sioc_model.frames[b.name]
            assert model.existFrame(b.name, pin.FrameType.BODY), b.name
            self.links.append((model.getFrameId(b.name, pin.FrameType.BODY), -fr.rotation.T @ fr.position, fr.rotation))
        # sioc actuators are '<joint>_motor': their index in Pinocchio's v
        self.act_v = []
        file_name = {v: k for k, v in sioc_model.joint_names.items()}
        for a in sioc_model.actuators:
            jid = model.getJointId(file_name[a.joint])
            assert jid < model.njoints, a.joint
            self.act_v.append(model.joints[jid].idx_v)
        self.act_v = np.array(self.act_v, int)

    # ------------------------------------------------------------ states
    def random_state(self, rng, speed=2.0):
        """(q, v) Pinocchio: every joint displaced by up to +-pi (rad) or +-0.5 (m)."""
        dv = rng.uniform(-np.pi, np.pi, self.model.nv)
        q = pin.integrate(self.model, pin.neutral(self.model), dv)
        return q, rng.normal(0.0, speed, self.model.nv)

    def _kin(self, q, v, a):
        pin.forwardKinematics(self.model, self.data, q, v, a)
        pin.updateFramePlacements(self.model, self.data)
        n = 7 * len(self.links)
        Q, QD, QDD = np.zeros(n), np.zeros(n), np.zeros(n)
        W = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        for k, (fid, c, R_Lb) in enumerate(self.links):
            M = self.data.oMf[fid]
            RL = M.rotation
            rho = RL @ c
            e = quat.from_rotation_matrix(RL @ R_Lb.T)
            vel = pin.getFrameVelocity(self.model, self.data, fid, W)
            acc = pin.getFrameClassicalAcceleration(self.model, self.data, fid, W)
            w, al = vel.angular, acc.angular
            ed = 0.5 * quat.L_matrix(e).T @ w
            Q[7 * k:7 * k + 7] = np.concatenate([M.translation + rho, e])
            QD[7 * k:7 * k + 7] = np.concatenate([vel.linear + np.cross(w, rho), ed])
            QDD[7 * k:7 * k + 7] = np.concatenate([acc.linear + np.cross(al, rho) + np.cross(w, np.cross(w, rho)),
                                                   0.5 * quat.L_matrix(e).T @ al - (ed @ ed) * e])
        return Q, QD, QDD

    def dae_state(self, q, v):
        """(q_dae, qdot_dae, T, a0) for the Pinocchio state (q, v)."""
        nv = self.model.nv
        Q, QD, a0 = self._kin(q, v, np.zeros(nv))
        T = np.column_stack([self._kin(q, np.eye(nv)[k], np.zeros(nv))[1] for k in range(nv)])
        return Q, QD, T, a0

    # ------------------------------------------------------------ sioc side
    def sioc_joint_accelerations(self, q, v, tau_act):
        """sioc's v_dot (nv,) at the Pinocchio state with actuator inputs ``tau_act`` (m,)."""
        Q, QD, T, a0 = self.dae_state(q, v)
        qdd, _ = self.cm.accelerations(Q, QD, 0.0, tau_act)
        return np.linalg.lstsq(T, qdd - a0, rcond=None)[0], (Q, QD)

    def sioc_inverse_dynamics(self, q, v, vdot):
        """Actuator inputs u (m,) for which the sioc DAE has the motion (q, v, vdot)."""
        Q, QD, T, a0 = self.dae_state(q, v)
        qdd = T @ vdot + a0
        F, _ = self.cm.velocity_terms(Q, QD, 0.0, self.cm.point_force_values(0.0))
        A = np.array(self.cm.input_matrix(Q))
        Jq = np.array(self.cm.constraint_jacobian(Q, 0.0))
        rhs = np.array(self.cm.mass_matrix(Q)) @ qdd - np.array(F).ravel()
        sol = np.linalg.lstsq(np.hstack([A, -Jq.T]), rhs, rcond=None)[0]
        return sol[:A.shape[1]]

    def torques(self, tau_act):
        """Pinocchio joint torques (nv,) of the actuator inputs."""
        tau = np.zeros(self.model.nv)
        tau[self.act_v] = tau_act
        return tau
