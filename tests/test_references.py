"""References for imported robots: the 3-D circle, the pose path (constant and slerped
orientation, in FrameOutput's row layout) and the joint-trajectory splines."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sioc.controllers.references import (CirclePath3D, ConstantReference, JointTrajectory, PosePath,
                                         StackedReference)
from sioc.errors import OptionsError, ShapeError


def test_circle3d_lies_in_its_tilted_plane_and_starts_at_the_point():
    p0 = np.array([0.4, 0.1, 0.5])
    normal = np.array([0.0, 0.5, 1.0])
    c = CirclePath3D.through(p0, 0.1, 4.0, normal)
    t = np.linspace(0.0, 4.0, 81)
    P = c.sample(t)
    n = normal / np.linalg.norm(normal)
    assert np.abs(P[0] - p0).max() < 1e-15
    assert np.abs(np.linalg.norm(P - c.center, axis=1) - 0.1).max() < 1e-15
    assert np.abs((P - c.center) @ n).max() < 1e-15          # in the plane through the centre
    assert np.abs(P[-1] - P[0]).max() < 1e-14                  # one period
    h = 1e-6
    for tt in (0.0, 0.7, 2.9):                                 # velocity vs central differences
        fd = (c(tt + h) - c(tt - h)) / (2 * h)
        assert np.abs(c.velocity(tt) - fd).max() < 1e-8


def _sin_rotvec(R):
    w = Rotation.from_matrix(R).as_rotvec()
    th = np.linalg.norm(w)
    return w if th == 0 else np.sin(th) * w / th


def test_pose_path_rows_follow_the_frame_output_layout():
    R_out = Rotation.from_euler("xyz", [0.3, -0.2, 0.5]).as_matrix()
    R_des = Rotation.from_euler("xyz", [0.35, -0.1, 0.4]).as_matrix()
    pos = CirclePath3D((0, 0, 0.5), 0.1, 4.0)
    assert np.abs(PosePath(pos, R_out)(0.3)[3:]).max() == 0.0    # default: the output's reference
    y = PosePath(pos, R_out, orientation=R_des)(1.1)
    assert np.abs(y[:3] - pos(1.1)).max() == 0.0
    # sin(theta) a of the rotation R_out^T R_des (what FrameOutput shows at that orientation)
    assert np.abs(y[3:] - _sin_rotvec(R_out.T @ R_des)).max() < 1e-15


def test_pose_path_slerp_is_the_geodesic_between_key_frames():
    R_out = np.eye(3)
    R1 = Rotation.from_rotvec([0.0, 0.0, 0.6]).as_matrix()
    path = PosePath(lambda t: np.zeros(3), R_out, key_times=[0.0, 2.0], key_orientations=[np.eye(3), R1])
    # half way: a rotation of 0.3 rad about z, i.e. rows (0, 0, sin 0.3); held after the end
    assert np.abs(path(1.0)[3:] - [0.0, 0.0, np.sin(0.3)]).max() < 1e-15
    assert np.abs(path(5.0)[3:] - [0.0, 0.0, np.sin(0.6)]).max() < 1e-15
    assert np.abs(path(-1.0)[3:]).max() < 1e-15
    with pytest.raises(OptionsError, match="either orientation or key_times"):
        PosePath(lambda t: np.zeros(3), R_out, orientation=R1, key_times=[0, 1], key_orientations=[R1, R1])
    with pytest.raises(OptionsError, match="rotation matrix"):
        PosePath(lambda t: np.zeros(3), 2 * np.eye(3))


def test_joint_trajectory_interpolates_with_the_requested_end_conditions():
    t = [0.0, 1.0, 2.5, 4.0]
    W = np.array([[0.0, 1.0], [0.4, 0.5], [-0.2, 0.8], [0.0, 1.0]])
    for kind in ("cubic", "quintic"):
        jt = JointTrajectory(t, W, kind=kind)
        assert jt.size == 2
        for tk, w in zip(t, W):
            assert np.abs(jt(tk) - w).max() < 1e-14
        assert np.abs(jt.derivative(0.0)).max() < 1e-12 and np.abs(jt.derivative(4.0)).max() < 1e-12
        assert np.abs(jt(9.0) - W[-1]).max() < 1e-14 and np.abs(jt(-1.0) - W[0]).max() < 1e-14
        h = 1e-5                        # the derivative is the spline's (central differences)
        assert np.abs(jt.derivative(1.7) - (jt(1.7 + h) - jt(1.7 - h)) / (2 * h)).max() < 1e-8
    q = JointTrajectory(t, W, kind="quintic")
    assert np.abs(q.derivative(0.0, 2)).max() < 1e-10 and np.abs(q.derivative(4.0, 2)).max() < 1e-10
    with pytest.raises(OptionsError, match="increasing"):
        JointTrajectory([0.0, 0.0], W[:2])
    with pytest.raises(ShapeError, match="waypoints"):
        JointTrajectory(t, W[:3])
    with pytest.raises(OptionsError, match="kind"):
        JointTrajectory(t, W, kind="linear")


def test_stacked_reference_concatenates():
    s = StackedReference(CirclePath3D((0, 0, 0), 1.0, 2.0), ConstantReference([0.1, 0.2]))
    assert s.size == 5
    assert np.abs(s(0.5)[3:] - [0.1, 0.2]).max() == 0.0


@pytest.mark.parametrize("ref", ["circle", "helix", "circle3d"])
def test_trigonometric_references_have_exact_derivatives(ref):
    """Circle (eq 54), Helix (eq 58), CirclePath3D: ``derivative(t, n)`` for n = 1, 2, 3 against
    central differences of the order below (h = 1e-4 s, so errors ~h^2 ~ 1e-8), and order 1
    against the values' difference directly; a bad order is an OptionsError."""
    from sioc.controllers.references import Circle, Helix
    r = {"circle": Circle(radius=0.7, omega=1.3, phase=0.2, center=(0.1, -0.2)),
         "helix": Helix(),
         "circle3d": CirclePath3D([0.3, 0.1, 0.4], 0.12, -2.5, (0.2, 0.5, 1.0), phase=0.4)}[ref]
    h = 1e-4
    for t in (0.0, 0.83, 3.1):
        assert np.abs(r.derivative(t) - (r(t + h) - r(t - h)) / (2 * h)).max() < 1e-8
        for n in (2, 3):
            fd = (r.derivative(t + h, n - 1) - r.derivative(t - h, n - 1)) / (2 * h)
            assert np.abs(r.derivative(t, n) - fd).max() < 1e-7 * max(1.0, np.abs(fd).max())
    assert r.derivative(0.5, 1).shape == (r.size,)
    for bad in (0, -1, 1.5, True, "1"):
        with pytest.raises(OptionsError, match="derivative order"):
            r.derivative(0.5, bad)
