"""The map between sioc states (q, qdot) (7 coordinates per body) and MuJoCo's (qpos, qvel)
for a model written by :func:`sioc.plants.mjcf_writer.to_mjcf` (:class:`StateMap`), with the
applied forces, body accelerations and hard-constraint accelerations used by the plant
and the tests.

Frames
------
Every MuJoCo body frame *is* the sioc body frame: its origin is the centroid
(``<inertial pos="0 0 0">``, full inertia in body axes) and its orientation the one
of the Euler parameters, so ``xpos[b] = r_b`` and ``xquat[b] = +-e_b`` (MuJoCo
quaternions are (w, x, y, z) like (e0, e1, e2, e3); the sign is kept continuous).
Velocities: ``r_dot`` = linear velocity of the body origin and
``e_dot = 0.5 L(e)^T omega`` with omega the global angular velocity.
"""
from __future__ import annotations

import numpy as np

from ..errors import ModelError
from ..model import quaternion as quat
from ..model.assembly import Model
from ..model.forces import BodyTorque, JointTorque
from .mjcf_layout import MjcfLayout, unit_quat

__all__ = ["StateMap"]


def _L_batch(E: np.ndarray) -> np.ndarray:
    """L(e) (B, 3, 4) for Euler parameters E (B, 4)."""
    e0, e1, e2, e3 = E.T
    return np.stack([np.stack([-e1, e0, -e3, e2], -1), np.stack([-e2, e3, e0, -e1], -1),
                     np.stack([-e3, -e2, e1, e0], -1)], 1)


class StateMap:
    """Map between sioc states (q, qdot) (n,) and MuJoCo (qpos, qvel) for one MJCF model.

    Parameters
    ----------
    model : Model
    mj_model : mujoco.MjModel
        Built from ``layout`` by :func:`sioc.plants.mjcf_writer.to_mjcf`.
    layout : MjcfLayout
    """

    def __init__(self, model: Model, mj_model, layout: MjcfLayout):
        import mujoco
        self._mj = mujoco
        self.model = model
        self.mj_model = mj_model
        self.layout = layout
        nb = len(model.bodies)
        name2id = lambda kind, nm: mujoco.mj_name2id(mj_model, kind, nm)
        self.body_ids = np.array([name2id(mujoco.mjtObj.mjOBJ_BODY, b.name) for b in model.bodies])
        self.root_ids = mj_model.body_rootid[self.body_ids]
        self._follow = {}
        for b in layout.bodies:
            jinfo = []
            for jt in b.joints:
                jid = name2id(mujoco.mjtObj.mjOBJ_JOINT, jt.name)
                jinfo.append((jt, int(mj_model.jnt_qposadr[jid]), int(mj_model.jnt_dofadr[jid])))
            self._follow[b.name] = (b, jinfo)
        self.dof_sign = {j: (int(mj_model.jnt_dofadr[name2id(mujoco.mjtObj.mjOBJ_JOINT, jn)]), s)
                         for j, (jn, s) in layout.dof_sign.items()}
        self.eq_ids = np.array([name2id(mujoco.mjtObj.mjOBJ_EQUALITY, f"eq_{e[1]}") for e in layout.equalities],
                               dtype=int)
        self._scratch = mujoco.MjData(mj_model)
        self._jp = np.zeros((3, mj_model.nv)); self._jr = np.zeros((3, mj_model.nv))
        self._sign = np.ones(nb)
        self.nb = nb

    # ------------------------------------------------------------------ sioc -> MuJoCo
    def _pose(self, q, name):
        if name is None:
            return np.zeros(3), np.array([1.0, 0, 0, 0])
        k = self.model.body_index(name)
        return q[7 * k:7 * k + 3], unit_quat(q[7 * k + 3:7 * k + 7])

    def qpos(self, q) -> np.ndarray:
        """MuJoCo qpos (nq,) of sioc coordinates q (n,) on the constraint manifold."""
        q = np.asarray(q, float)
        out = self.mj_model.qpos0.copy()
        for b, jinfo in self._follow.values():
            if not jinfo:
                continue
            rP, eP = self._pose(q, b.parent)
            rC, eC = self._pose(q, b.follows)
            AP = quat.rotation_matrix(eP)
            types = [jt.type for jt, _, _ in jinfo]
            if types == ["free"]:
                adr = jinfo[0][1]
                out[adr:adr + 3] = rC
                out[adr + 3:adr + 7] = eC
                continue
            qloc = quat.product(quat.conjugate(b.quat), quat.product(quat.conjugate(eP), eC))          # joint rotation, child frame
            dpos = quat.rotation_matrix(b.quat).T @ (AP.T @ (rC - rP) - b.pos)
            if types == ["ball"]:
                out[jinfo[0][1]:jinfo[0][1] + 4] = qloc / np.linalg.norm(qloc)
            elif types == ["hinge"]:
                a = jinfo[0][0].axis
                out[jinfo[0][1]] = 2 * np.arctan2(np.dot(qloc[1:], a), qloc[0])
            elif types == ["hinge", "hinge"]:
                a1, a2 = jinfo[0][0].axis, jinfo[1][0].axis
                a3 = np.cross(a1, a2)
                Rj = quat.rotation_matrix(qloc)
                t1 = np.arctan2(a3 @ Rj @ a2, a2 @ Rj @ a2)
                Mr = quat.rotation_matrix(quat.from_axis_angle(a1, t1)).T @ Rj
                t2 = np.arctan2(a1 @ Mr @ a3, a3 @ Mr @ a3)
                back = quat.product(quat.from_axis_angle(a1, t1), quat.from_axis_angle(a2, t2))
                if np.dot(back, qloc) < 0:
                    t1 += 2 * np.pi
                out[jinfo[0][1]] = t1
                out[jinfo[1][1]] = t2
            elif all(t == "slide" for t in types):
                for jt, adr, _ in jinfo:
                    out[adr] = np.dot(jt.axis, dpos)
            else:  # pragma: no cover
                raise ModelError(f"no qpos map for MuJoCo joints {types} of body {b.name!r}")
        return out

    def _twists(self, q, qdot):
        q = np.asarray(q, float); qdot = np.asarray(qdot, float)
        E = q.reshape(-1, 7)[:, 3:]
        Ed = qdot.reshape(-1, 7)[:, 3:]
        w = 2 * np.einsum("bij,bj->bi", _L_batch(E), Ed)
        v = qdot.reshape(-1, 7)[:, :3]
        return w, v

    def qvel(self, q, qdot, qpos=None) -> np.ndarray:
        """MuJoCo qvel (nv,) of a consistent sioc velocity qdot (n,) at q (least squares
        over the stacked body twists; exact for consistent states)."""
        mj = self._mj
        d = self._scratch
        d.qpos[:] = self.qpos(q) if qpos is None else qpos
        mj.mj_kinematics(self.mj_model, d)
        mj.mj_comPos(self.mj_model, d)
        w, v = self._twists(q, qdot)
        rows, rhs = [], []
        for b, _ in self._follow.values():
            k = self.model.body_index(b.follows)
            bid = mj.mj_name2id(self.mj_model, mj.mjtObj.mjOBJ_BODY, b.name)
            mj.mj_jacBody(self.mj_model, d, self._jp, self._jr, bid)
            rows += [self._jr.copy(), self._jp.copy()]
            rhs += [w[k], v[k]]
        sol, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
        return sol

    def set_state(self, data, q, qdot, t: float = 0.0):
        """Write sioc (q, qdot) into MuJoCo ``data`` and run mj_forward."""
        qp = self.qpos(q)
        data.qpos[:] = qp
        data.qvel[:] = self.qvel(q, qdot, qp)
        data.time = t
        self._mj.mj_forward(self.mj_model, data)

    # ------------------------------------------------------------------ MuJoCo -> sioc
    def refresh(self, data):
        """Recompute xpos, xquat, cvel of ``data`` from its qpos, qvel (after mj_step)."""
        mj = self._mj
        mj.mj_kinematics(self.mj_model, data)
        mj.mj_comPos(self.mj_model, data)
        mj.mj_comVel(self.mj_model, data)

    def sioc_state(self, data, q_prev=None):
        """sioc (q, qdot) (n,) of MuJoCo ``data`` (xpos, xquat, cvel must be current).

        ``q_prev``: coordinates whose Euler-parameter signs are kept (default: the
        reference configuration); MuJoCo quaternions and -e describe the same pose.
        """
        ids = self.body_ids
        X = np.empty((self.nb, 7)); V = np.empty((self.nb, 7))
        X[:, :3] = data.xpos[ids]
        E = X[:, 3:]
        E[:] = data.xquat[ids]
        ref = (self.layout.q_ref if q_prev is None else np.asarray(q_prev, float)).reshape(-1, 7)[:, 3:]
        flip = np.einsum("bi,bi->b", E, ref) < 0
        if flip.any():
            E[flip] *= -1
        cvel = data.cvel[ids]
        w0, w1, w2 = cvel[:, 0], cvel[:, 1], cvel[:, 2]
        c = X[:, :3] - data.subtree_com[self.root_ids]
        # v_origin = v_com + omega x (x_origin - com)   (np.cross is slow on small arrays)
        V[:, 0] = cvel[:, 3] + w1 * c[:, 2] - w2 * c[:, 1]
        V[:, 1] = cvel[:, 4] + w2 * c[:, 0] - w0 * c[:, 2]
        V[:, 2] = cvel[:, 5] + w0 * c[:, 1] - w1 * c[:, 0]
        e0, e1, e2, e3 = E[:, 0], E[:, 1], E[:, 2], E[:, 3]
        V[:, 3] = 0.5 * (-e1 * w0 - e2 * w1 - e3 * w2)
        V[:, 4] = 0.5 * (e0 * w0 + e3 * w1 - e2 * w2)
        V[:, 5] = 0.5 * (-e3 * w0 + e0 * w1 + e1 * w2)
        V[:, 6] = 0.5 * (e2 * w0 - e1 * w1 + e0 * w2)
        q = X.ravel()
        qd = V.ravel()
        return q, qd

    def body_accelerations(self, data):
        """Global angular (B, 3) and centroid linear (B, 3) accelerations of the sioc bodies
        from ``data.qacc`` (J qacc + Jdot qvel; mj_forward must have run)."""
        mj = self._mj
        alpha = np.zeros((self.nb, 3)); acc = np.zeros((self.nb, 3))
        jpd = np.zeros((3, self.mj_model.nv)); jrd = np.zeros((3, self.mj_model.nv))
        for k, bid in enumerate(self.body_ids):
            mj.mj_jacBody(self.mj_model, data, self._jp, self._jr, bid)
            mj.mj_jacDot(self.mj_model, data, jpd, jrd, data.xpos[bid], bid)
            alpha[k] = self._jr @ data.qacc + jrd @ data.qvel
            acc[k] = self._jp @ data.qacc + jpd @ data.qvel
        return alpha, acc

    @staticmethod
    def sioc_body_accelerations(q, qdd):
        """(alpha, r_ddot) (B, 3) of sioc accelerations: alpha = 2 L(e) e_ddot."""
        E = np.asarray(q, float).reshape(-1, 7)[:, 3:]
        Edd = np.asarray(qdd, float).reshape(-1, 7)[:, 3:]
        return 2 * np.einsum("bij,bj->bi", _L_batch(E), Edd), np.asarray(qdd, float).reshape(-1, 7)[:, :3]

    # ------------------------------------------------------------------ forces
    def applied_forces(self, data, items, values, qfrc=None, xfrc=None):
        """Add generalized forces of sioc ``JointTorque``/``BodyTorque`` items with
        ``values`` to ``qfrc`` (nv,) and ``xfrc`` (nbody, 6) (defaults: the data's
        qfrc_applied / xfrc_applied, which are overwritten).  A JointTorque on a tree
        hinge/slide goes to qfrc_applied of that dof; anything else becomes body
        forces and torques at the centroids (xfrc_applied, global axes)."""
        qfrc = data.qfrc_applied if qfrc is None else qfrc
        xfrc = data.xfrc_applied if xfrc is None else xfrc
        mdl = self.model
        for item, val in zip(items, values):
            if isinstance(item, JointTorque):
                if item.joint in self.dof_sign:
                    dof, s = self.dof_sign[item.joint]
                    qfrc[dof] += s * val
                    continue
                j = mdl.joint(item.joint)
                a = self._R(data, j.body_i) @ j.axis_i
                if j.kind == "revolute":
                    self._torque(data, xfrc, j.body_j, val * a)
                    self._torque(data, xfrc, j.body_i, -val * a)
                else:
                    self._force(data, xfrc, j.body_j, j.point_j, val * a)
                    self._force(data, xfrc, j.body_i, j.point_i, -val * a)
            elif isinstance(item, BodyTorque):
                a = self._R(data, item.reaction_body) @ item.axis
                self._torque(data, xfrc, item.body, val * a)
                self._torque(data, xfrc, item.reaction_body, -val * a)
            else:
                raise ModelError(f"cannot apply {type(item).__name__} {getattr(item, 'name', '')!r}")
        return qfrc, xfrc

    def point_forces(self, data, t: float, xfrc=None):
        """Add the model's PointForce values at time t to ``xfrc`` (default xfrc_applied)."""
        xfrc = data.xfrc_applied if xfrc is None else xfrc
        for f in self.model.point_forces:
            self._force(data, xfrc, f.body, f.point, f.value(t))
        return xfrc

    def _bid(self, body):
        return 0 if body is None else int(self.body_ids[self.model.body_index(body)])

    def _R(self, data, body):
        return np.eye(3) if body is None else data.xmat[self._bid(body)].reshape(3, 3)

    def _torque(self, data, xfrc, body, tau):
        if body is not None:
            xfrc[self._bid(body), 3:] += tau

    def _force(self, data, xfrc, body, point, F):
        if body is None:
            return
        b = self._bid(body)
        arm = data.xmat[b].reshape(3, 3) @ np.asarray(point, float)
        xfrc[b, :3] += F
        xfrc[b, 3:] += np.cross(arm, F)

    # ------------------------------------------------------------------ constraints
    def equality_violation(self, data) -> float:
        """Largest |residual| of the active equality rows (m or rad), from data.efc_pos."""
        if data.nefc == 0:
            return 0.0
        mask = data.efc_type == self._mj.mjtConstraint.mjCNSTR_EQUALITY
        return float(np.abs(data.efc_pos[mask]).max()) if mask.any() else 0.0

    def refined_forward(self, data, iterations: int = 3):
        """mj_forward with the soft-constraint regularization iterated away.

        MuJoCo's solver returns f = (A + R)^-1 (a_ref - a_u).  Feeding the constraint
        force found so far back as an applied force and solving again converges to
        the hard-constraint force A f = a_ref - a_u (each pass multiplies the error by
        about R (A + R)^-1 = 1e-4).  Used by the tests to show that the remaining
        difference to the DAE is the regularization only; ``qfrc_applied`` is
        restored on return.
        """
        mj = self._mj
        base = data.qfrc_applied.copy()
        extra = np.zeros_like(base)
        try:
            for _ in range(iterations):
                data.qfrc_applied[:] = base + extra
                mj.mj_forward(self.mj_model, data)
                extra += data.qfrc_constraint
        finally:
            data.qfrc_applied[:] = base
        return data.qacc.copy()

    def hard_accelerations(self, data, eps: float = 1e-6, include_jdot: bool = True):
        """qacc (nv,) of the MuJoCo model with *hard* equality constraints.

        Solves [M J^T; J 0] [qacc; -f] = [tau; -Jdot qvel] with MuJoCo's mass matrix
        (mj_fullM), tau = qfrc_passive + qfrc_actuator + qfrc_applied + J_body^T xfrc
        - qfrc_bias, the equality Jacobian efc_J and Jdot qvel by central differences
        of J along qvel (mj_integratePos).  Needs mj_forward on ``data``; redundant
        rows are handled by least squares.  ``include_jdot=False`` drops Jdot qvel,
        i.e. imposes MuJoCo's acceleration-level constraint J qacc = 0 exactly.
        """
        mj = self._mj
        m = self.mj_model
        nv = m.nv
        M = np.zeros((nv, nv))
        mj.mj_fullM(m, data, M)
        tau = data.qfrc_passive + data.qfrc_actuator + data.qfrc_applied - data.qfrc_bias
        xf = np.zeros(nv)
        for b in range(1, m.nbody):
            if np.any(data.xfrc_applied[b]):
                mj.mj_applyFT(m, data, data.xfrc_applied[b, :3], data.xfrc_applied[b, 3:], data.xipos[b], b, xf)
        tau = tau + xf

        def eqJ(qpos):
            d = self._scratch
            d.qpos[:] = qpos; d.qvel[:] = data.qvel; d.eq_active[:] = data.eq_active
            mj.mj_fwdPosition(m, d)
            mask = d.efc_type == mj.mjtConstraint.mjCNSTR_EQUALITY
            return d.efc_J.reshape(d.nefc, nv)[mask].copy() if d.nefc else np.zeros((0, nv))

        J = eqJ(data.qpos)
        if J.shape[0] == 0:
            return np.linalg.solve(M, tau)
        Jdv = np.zeros(J.shape[0])
        if include_jdot:
            qp, qm = data.qpos.copy(), data.qpos.copy()
            mj.mj_integratePos(m, qp, data.qvel, eps)
            mj.mj_integratePos(m, qm, data.qvel, -eps)
            Jdv = (eqJ(qp) - eqJ(qm)) @ data.qvel / (2 * eps)
        K = np.block([[M, J.T], [J, np.zeros((J.shape[0], J.shape[0]))]])
        sol, *_ = np.linalg.lstsq(K, np.concatenate([tau, -Jdv]), rcond=None)
        return sol[:nv]
