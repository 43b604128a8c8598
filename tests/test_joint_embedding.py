"""sioc.compiled.joint_space.JointEmbedding: joint coordinates (revolute rad, prismatic m) of an
open tree -> consistent DAE coordinates and velocities, checked against MuJoCo's forward
kinematics on an MJCF cart with a two-link arm (a tilted slide and two hinges), against the
revolute-only JointSpaceModel on the serial arm, and against the posture rows' own joint
coordinates; and ``sioc track`` on that cart (a robot with a prismatic joint)."""
from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from sioc import compile_model, load_mjcf  # noqa: E402
from sioc.compiled.joint_space import joint_embedding, joint_space_model  # noqa: E402
from sioc.model import quaternion as quat  # noqa: E402

CART = """<mujoco model="t_cart_arm">
  <option gravity="0 0 -9.81"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <body name="cart" pos="0 0 0.1">
      <joint name="slide" type="slide" axis="1 0 0.3"/>
      <geom type="box" size="0.1 0.05 0.05" mass="2"/>
      <body name="arm1" pos="0.02 0 0.05">
        <joint name="j1" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.4" size="0.02" mass="1"/>
        <body name="arm2" pos="0 0 0.4" euler="0 0 20">
          <joint name="j2" type="hinge" axis="0 1 0"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.02" mass="0.5"/>
          <site name="tip" pos="0 0 0.3"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="slide" ctrlrange="-100 100" ctrllimited="true"/>
    <motor joint="j1" ctrlrange="-50 50" ctrllimited="true"/>
    <motor joint="j2" ctrlrange="-50 50" ctrllimited="true"/>
  </actuator>
</mujoco>
"""


@pytest.fixture(scope="module")
def cart(tmp_path_factory):
    path = tmp_path_factory.mktemp("cart") / "cart.xml"
    path.write_text(CART)
    return path, compile_model(load_mjcf(path))


def test_embedding_matches_mujoco_kinematics_with_a_prismatic_joint(cart):
    """At random joint coordinates: Phi(q) = 0 and Phi_q qdot = 0 to 1e-12, every body's centre
    of mass at MuJoCo's xipos (qpos = theta) and its rotation from the reference configuration
    MuJoCo's, to 1e-12; qdot = dq/dtheta theta_dot (central differences, 1e-7)."""
    path, cm = cart
    je = joint_embedding(cm)
    assert je.joints == ("slide", "j1", "j2") and je.kinds == ("prismatic", "revolute", "revolute")
    mjm = mujoco.MjModel.from_xml_path(str(path)); d = mujoco.MjData(mjm)
    names = [b.name for b in cm.model.bodies]

    def mj_pose(theta):
        d.qpos[:] = theta
        mujoco.mj_kinematics(mjm, d)
        ids = [mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_BODY, nm) for nm in names]
        return [(d.xipos[i].copy(), d.ximat[i].reshape(3, 3).copy()) for i in ids]
    ref = mj_pose(np.zeros(3))
    q_ref, _ = je.dae_from_state(np.zeros(6))
    rng = np.random.default_rng(3)
    for _ in range(5):
        theta, thd = rng.uniform(-0.8, 0.8, 3), rng.uniform(-1.0, 1.0, 3)
        q, qd = je.dae_from_state(np.concatenate([theta, thd]))
        assert np.abs(np.array(cm.constraints(q, 0.0))).max() < 1e-12
        assert np.abs(np.array(cm.constraint_jacobian(q, 0.0)) @ qd).max() < 1e-12
        for b, ((x, R), (_, R0)) in enumerate(zip(mj_pose(theta), ref)):
            assert np.abs(q[7 * b:7 * b + 3] - x).max() < 1e-12, names[b]
            Rs = np.asarray(quat.rotation_matrix(q[7 * b + 3:7 * b + 7]), float)
            Rs0 = np.asarray(quat.rotation_matrix(q_ref[7 * b + 3:7 * b + 7]), float)
            assert np.abs(Rs @ Rs0.T - R @ R0.T).max() < 1e-12, names[b]
        h = 1e-6
        qp, _ = je.dae_from_state(np.concatenate([theta + h * thd, thd]))
        qm, _ = je.dae_from_state(np.concatenate([theta - h * thd, thd]))
        assert np.abs((qp - qm) / (2 * h) - qd).max() < 1e-7


def test_embedding_coordinates_are_the_posture_rows_and_the_joint_space_model_on_revolute_trees(cart):
    """The posture task's joint coordinates (JointOutput: rad, m) at q(theta) are theta; on the
    serial arm (revolute only) the embedding is the JointSpaceModel's."""
    from sioc.controllers.ioc import with_posture_outputs
    from sioc.robots import serial_arm
    _, cm = cart
    cp = compile_model(with_posture_outputs(cm.model, ["slide", "j1", "j2"]))
    je = joint_embedding(cp)
    for theta in ([0.1, -0.4, 0.7], [-0.3, 1.2, -2.5]):
        q, _ = je.dae_from_state(np.concatenate([theta, np.zeros(3)]))
        assert np.abs(np.array(cp.output(q)).ravel() - theta).max() < 1e-12
    arm = compile_model(serial_arm())
    x = np.array([0.4, -1.1, 0.3, 0.9])
    for a, b in zip(joint_embedding(arm).dae_from_state(x), joint_space_model(arm).dae_from_state(x)):
        assert np.abs(a - b).max() < 1e-15


@pytest.mark.slow      # compiles the posture controller and runs 0.6 s on both plants
def test_track_a_robot_with_a_prismatic_joint(cart, tmp_path):
    """sioc.experiments.track on the cart + arm (3 motors, the tip's planar motion: a circle in
    the x-z plane, y never movable): after 1 s within 1e-5 m (the pose-tracking target of the UR5
    and the Panda, test_track) on the internal plant and MuJoCo."""
    from sioc.experiments.track import track
    path, _ = cart
    runs = track(path, "tip", parts="position", normal=(0.0, 1.0, 0.0), radius=0.05, q0=[0.0, 0.4, 0.6],
                 t_final=1.2, out=tmp_path)
    for plant, (res, s) in runs.items():
        assert res.status.value == "completed", (plant, res.message)
        assert s["position_error_m"] <= 1e-5, (plant, s)
