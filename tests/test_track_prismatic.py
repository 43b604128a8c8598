"""``sioc track`` on a robot with a prismatic joint: an MJCF cart with a two-link arm (a tilted
slide and two hinges).  The start posture comes from :func:`sioc.dynamics.state_from_joint_coordinates`
(checked against MuJoCo's kinematics in test_dynamics_api.py); here: the posture rows measure
those same coordinates (rad, m), and the cart tracks a circle on both plants."""
from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from sioc import compile_model, load_mjcf  # noqa: E402
from sioc.dynamics import state_from_joint_coordinates  # noqa: E402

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


def test_posture_rows_measure_the_start_posture_coordinates(cart):
    """The posture task's joint coordinates (JointOutput: rad, m; what track's nominal_posture
    samples) at q(theta) of state_from_joint_coordinates are theta, slide included, to 1e-12."""
    from sioc.controllers.ioc import with_posture_outputs
    from sioc.experiments.track import joint_state
    _, cm = cart
    cp = compile_model(with_posture_outputs(cm.model, ["slide", "j1", "j2"]))
    for theta in ([0.1, -0.4, 0.7], [-0.3, 1.2, -2.5]):
        q, _ = state_from_joint_coordinates(cp, np.array(theta))
        assert np.abs(np.array(cp.output(q)).ravel() - theta).max() < 1e-12
        assert np.abs(joint_state(cp, np.array(theta)).q - q).max() < 1e-12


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
