"""MuJoCo as an independent reference for models loaded from files (the analogue of
``_pin_reference`` with MuJoCo's own kinematics).

For a MuJoCo state (qpos, qvel) the sioc DAE state follows from MuJoCo's forward
kinematics: the body named like each sioc body gives the frame pose (xpos, xmat); the
sioc centroid is at ``-R_Lb^T p_Lb`` in it (``model.frames``), so that

* q_dot = T qvel with T from ``mj_jac`` at the centroid (linear rows) and
  e_dot = L(e)^T w / 2 (rotational rows);
* q_ddot = T qacc + a0, with a0 the classical accelerations at qacc = 0 from
  ``mj_rnePostConstraint`` + ``mj_objectAcceleration`` (plus gravity, which MuJoCo's
  body accelerations carry as a -g offset; shifted to the centroid:
  a + alpha x rho + w x (w x rho)) and e_ddot = L(e)^T alpha / 2 - |e_dot|^2 e.

sioc's accelerations are read back in MuJoCo's dof space by least squares on T.
"""
from __future__ import annotations

import mujoco
import numpy as np

from sioc.model import quaternion as quat

__all__ = ["MjReference", "disable_extras"]


def disable_extras(mjm):
    """Rigid-body dynamics only: no contacts, joint limits, damping, armature, friction loss."""
    mjm.opt.disableflags |= (mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_LIMIT
                             | mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS)
    mjm.dof_damping[:] = 0.0
    mjm.dof_armature[:] = 0.0
    return mjm


class MjReference:
    """MuJoCo model + the map of its states to the DAE states of a sioc model."""

    def __init__(self, sioc_model, cm, mjm, *, centroid_frames=False):
        """``centroid_frames``: the MuJoCo body frames are the sioc body frames (as in
        :func:`sioc.plants.to_mjcf`) instead of the file's link frames."""
        self.m, self.d = mjm, mujoco.MjData(mjm)
        self.sm, self.cm = sioc_model, cm
        self.links = []
        for b in sioc_model.bodies:
            fr = None if centroid_frames else sioc_model.frames[b.name]
            bid = mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_BODY, b.name)
            assert bid > 0, b.name
            if centroid_frames:
                self.links.append((bid, np.zeros(3), np.eye(3)))
            else:
                self.links.append((bid, -fr.rotation.T @ fr.position, fr.rotation))

    def random_state(self, rng, speed=2.0):
        qpos = self.m.qpos0.copy()
        mujoco.mj_integratePos(self.m, qpos, rng.uniform(-np.pi, np.pi, self.m.nv) * 0.5, 1.0)
        return qpos, rng.normal(0.0, speed, self.m.nv)

    def dae_state(self, qpos, qvel):
        m, d = self.m, self.d
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        d.qfrc_applied[:] = 0
        d.ctrl[:] = 0
        mujoco.mj_forward(m, d)
        d.qacc[:] = 0.0
        mujoco.mj_rnePostConstraint(m, d)
        n = 7 * len(self.links)
        Q, QD, a0 = np.zeros(n), np.zeros(n), np.zeros(n)
        T = np.zeros((n, m.nv))
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        acc = np.zeros(6)
        for k, (bid, c, R_Lb) in enumerate(self.links):
            RL = d.xmat[bid].reshape(3, 3)
            rho = RL @ c
            x = d.xpos[bid] + rho
            e = quat.from_rotation_matrix(RL @ R_Lb.T)
            mujoco.mj_jac(m, d, jp, jr, x, bid)
            Le = quat.L_matrix(e)
            T[7 * k:7 * k + 3] = jp
            T[7 * k + 3:7 * k + 7] = 0.5 * Le.T @ jr
            w = jr @ qvel
            mujoco.mj_objectAcceleration(m, d, mujoco.mjtObj.mjOBJ_XBODY, bid, acc, 0)
            al, a_o = acc[:3], acc[3:] + m.opt.gravity     # MuJoCo's cacc holds -gravity
            ed = 0.5 * Le.T @ w
            Q[7 * k:7 * k + 7] = np.concatenate([x, e])
            a0[7 * k:7 * k + 7] = np.concatenate([a_o + np.cross(al, rho) + np.cross(w, np.cross(w, rho)),
                                                  0.5 * Le.T @ al - (ed @ ed) * e])
        QD = T @ qvel
        return Q, QD, T, a0

    def qacc(self, qpos, qvel, *, ctrl=None, qfrc=None):
        """MuJoCo's accelerations (nv,) from mj_forward."""
        d = self.d
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        d.ctrl[:] = 0 if ctrl is None else ctrl
        d.qfrc_applied[:] = 0 if qfrc is None else qfrc
        mujoco.mj_forward(self.m, d)
        return d.qacc.copy()

    def sioc_qacc(self, qpos, qvel, u):
        """sioc's accelerations in MuJoCo's dof space at (qpos, qvel) with inputs u (m,)."""
        Q, QD, T, a0 = self.dae_state(qpos, qvel)
        qdd, _ = self.cm.accelerations(Q, QD, 0.0, u)
        sol, *_ = np.linalg.lstsq(T, qdd - a0, rcond=None)
        return sol, (Q, QD, T, a0, qdd)
