"""FrameOutput (pose from relative Euler parameters) and JointOutput on a loaded UR5 / Panda:
values against Pinocchio's frame placements and joint positions, Jacobians against
central finite differences."""
from __future__ import annotations

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from _pin_reference import PinReference  # noqa: E402
from sioc import load_urdf  # noqa: E402
from sioc.compiled import compile_model  # noqa: E402
from sioc.errors import ModelError  # noqa: E402
from sioc.model import FrameOutput, JointOutput, PointOutput  # noqa: E402
from test_import_urdf import path_of  # noqa: E402

N_STATES = 30


@pytest.fixture(scope="module")
def ur5():
    path = path_of("ur5")
    m = load_urdf(path)
    tool = m.frames["tool0"]
    m.add_output(FrameOutput("tool_pose", tool.body, tool.position, tool.rotation))
    joints = [j.name for j in m.joints]
    for j in joints:
        m.add_output(JointOutput(f"q_{j}", j))
    cm = compile_model(m)
    return m, cm, PinReference(m, cm, path), joints


def _rotvec_sin(R):
    """sin(theta) a of a rotation matrix (theta a = log3(R))."""
    w = pin.log3(R)
    th = np.linalg.norm(w)
    return w if th == 0 else np.sin(th) * w / th


def test_outputs_match_pinocchio(ur5):
    m, cm, ref, joints = ur5
    assert m.r == 6 + len(joints)
    fid = ref.model.getFrameId("tool0")
    pin.framesForwardKinematics(ref.model, ref.data, pin.neutral(ref.model))
    R_ref = ref.data.oMf[fid].rotation.copy()
    rng = np.random.default_rng(0)
    worst = {"position": 0.0, "orientation": 0.0, "joints": 0.0}
    for _ in range(N_STATES):
        q, v = ref.random_state(rng)
        Q, _, _, _ = ref.dae_state(q, v)
        y = np.array(cm.output(Q)).ravel()
        pin.framesForwardKinematics(ref.model, ref.data, q)
        M = ref.data.oMf[fid]
        worst["position"] = max(worst["position"], np.abs(y[:3] - M.translation).max())
        worst["orientation"] = max(worst["orientation"], np.abs(y[3:6] - _rotvec_sin(R_ref.T @ M.rotation)).max())
        want = np.array([q[ref.model.joints[ref.model.getJointId(j)].idx_q] for j in joints])
        worst["joints"] = max(worst["joints"], np.abs(y[6:] - want).max())
    for k, w in worst.items():
        assert w < 1e-12, f"{k} outputs vs Pinocchio: {w:.2e} (all: {worst})"


def test_output_jacobians_match_finite_differences(ur5):
    m, cm, ref, _ = ur5
    rng = np.random.default_rng(1)
    h = 1e-6
    worst = 0.0
    for _ in range(5):
        q, v = ref.random_state(rng)
        Q, _, _, _ = ref.dae_state(q, v)
        Q = Q + rng.normal(0.0, 1e-3, Q.size)            # off the manifold too: y(q) is defined for any q
        J = np.array(cm.output_jacobian(Q))
        Jfd = np.column_stack([(np.array(cm.output(Q + h * e)).ravel() - np.array(cm.output(Q - h * e)).ravel())
                               / (2 * h) for e in np.eye(Q.size)])
        worst = max(worst, np.abs(J - Jfd).max() / np.abs(J).max())
    assert worst < 1e-8, f"output Jacobian vs central differences: {worst:.2e}"


def test_frame_output_is_even_in_the_euler_parameters(ur5):
    m, cm, ref, _ = ur5
    q, v = ref.random_state(np.random.default_rng(2))
    Q, _, _, _ = ref.dae_state(q, v)
    Q2 = Q.copy()
    for b in range(len(m.bodies)):
        Q2[7 * b + 3:7 * b + 7] *= -1
    assert np.array_equal(np.array(cm.output(Q)), np.array(cm.output(Q2)))


def test_partial_frame_outputs_and_explicit_reference():
    m = load_urdf(path_of("double_pendulum"))
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    m.add_output(FrameOutput("o", "link2", parts="orientation", reference=R))
    m.add_output(FrameOutput("p", "link2", point=(0, 0, 0.1), parts="position"))
    cm = compile_model(m)
    assert m.r == 6
    y = np.array(cm.output(cm._normalized_q0())).ravel()
    # at q0 link2 has the global axes: the rotation from R to I is -90 deg about z
    assert np.allclose(y[:3], [0.0, 0.0, -1.0], atol=1e-15)
    assert np.allclose(y[3:], m.body("link2").position + [0.0, 0.0, 0.1], atol=1e-15)


def test_joint_output_of_a_prismatic_finger():
    path = path_of("panda")
    m = load_urdf(path)
    m.add_output(JointOutput("finger", "panda_finger_joint1", offset=0.01))
    m.add_output(JointOutput("finger2", "panda_finger_joint2"))
    cm = compile_model(m)
    ref = PinReference(m, cm, path, mimic=True)
    rng = np.random.default_rng(3)
    idx = ref.model.joints[ref.model.getJointId("panda_finger_joint1")].idx_q
    worst = 0.0
    for _ in range(10):
        q, v = ref.random_state(rng)
        Q, _, _, _ = ref.dae_state(q, v)
        y = np.array(cm.output(Q)).ravel()
        worst = max(worst, abs(y[0] - (q[idx] + 0.01)), abs(y[1] - q[idx]))   # mimic: same opening
    assert worst < 1e-12, f"finger joint outputs vs Pinocchio: {worst:.2e} m"


def test_bad_outputs():
    m = load_urdf(path_of("double_pendulum"))
    with pytest.raises(ModelError, match="unknown joint 'nope'"):
        m.add_output(JointOutput("x", "nope"))
    with pytest.raises(ModelError, match="rotation matrix"):
        FrameOutput("x", "link1", rotation=np.ones((3, 3)))
    with pytest.raises(ModelError, match="parts must be"):
        FrameOutput("x", "link1", parts="velocity")
    with pytest.raises(ModelError, match="unknown body"):
        m.add_output(FrameOutput("x", "nobody"))
    with pytest.raises(ModelError, match="add_output expects"):
        m.add_output("tool0")
    m.add_output(PointOutput("tip", "link2", (0, 0, 0)))
    assert m.r == 3
