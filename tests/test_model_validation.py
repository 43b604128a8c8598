"""Model validation, typed errors, problem sizes, redundancy detection and the
initial-state projection.

Every rejection must raise the typed error of ``sioc.errors`` (user-input errors
are ValueErrors, run-time numerical failures RuntimeErrors) with a message that
names the offending body, joint, field or step.
"""
from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from sioc.compiled import compile_model, consistent_initial_state, project_velocities
from sioc.errors import (ConvergenceError, InitialStateError, ModelError, OptionsError, ShapeError,
                         SiocError)
from sioc.integrators import StepOptions, SymplecticStepper
from sioc.model import (BodyTorque, JointDamping, JointTorque, Model, PointForce, PointOutput,
                        Revolute, RigidBody, Spherical)
from sioc.model import quaternion as quat
from sioc.robots import SERIAL_ARM_Q0, serial_arm
from sioc.testing import all_joints_model

E_X = quat.from_axis_angle((0, 1, 0), np.pi / 2)    # body z axis along global +X
E_Y = quat.from_axis_angle((1, 0, 0), -np.pi / 2)   # body z axis along global +Y


def bar(name, centre, e, length=1.0):
    return RigidBody.cylinder(name, 1.0, length, 0.01, centre, e)


@pytest.fixture
def one_link():
    """A bar along +X hinged at the origin about Z, plus a ball joint model part."""
    m = Model("one_link", gravity=(0, -9.8, 0))
    m.add_body(bar("link", (0.5, 0, 0), E_X))
    return m


def _raises(exc_type, *names):
    """pytest.raises whose message must contain every name (quoted or not)."""
    return pytest.raises(exc_type, match="".join(f"(?=.*{re.escape(n)})" for n in names))


# ---------------------------------------------------------------- bodies
@pytest.mark.parametrize("mass", [0.0, -2.0, np.nan, np.inf])
def test_body_mass_must_be_positive_and_finite(mass):
    with _raises(ModelError, "'forearm'", "mass"):
        RigidBody("forearm", mass, np.eye(3))


def test_body_mass_that_is_not_a_number_is_a_model_error():
    with _raises(ModelError, "'forearm'", "mass"):
        RigidBody("forearm", "heavy", np.eye(3))


@pytest.mark.parametrize("inertia, what", [
    (np.diag([1.0, -1.0, 1.0]), "positive definite"),
    (np.diag([1.0, 0.0, 1.0]), "positive definite"),
    ([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "symmetric"),
    (np.ones((2, 2)), "shape"),
    ([1.0, np.nan, 1.0], "finite"),
])
def test_body_inertia_must_be_symmetric_positive_definite(inertia, what):
    with _raises(ModelError, "'forearm'", "inertia", what):
        RigidBody("forearm", 1.0, inertia)


@pytest.mark.parametrize("field, kwargs", [
    ("position", dict(position=(0.0, 0.0))),
    ("position", dict(position=(0.0, np.inf, 0.0))),
    ("position", dict(position=np.zeros((3, 1)))),
    ("euler_parameters", dict(euler_parameters=(1.0, 0.0, 0.0))),
    ("euler_parameters", dict(euler_parameters=(1.0, np.nan, 0.0, 0.0))),
    ("euler_parameters", dict(euler_parameters=(0.0, 0.0, 0.0, 0.0))),
])
def test_body_pose_must_have_the_right_shape_and_be_finite(field, kwargs):
    with _raises(ModelError, "'forearm'", field):
        RigidBody("forearm", 1.0, np.eye(3), **kwargs)


@pytest.mark.parametrize("kwargs, field", [
    (dict(inertia="heavy"), "inertia"),
    (dict(inertia=np.eye(3), position=("a", "b", "c")), "position"),
    (dict(inertia=np.eye(3), euler_parameters=[1, 0, 0, None]), "euler_parameters"),
])
def test_non_numeric_body_data_is_a_model_error(kwargs, field):
    with _raises(ModelError, "'forearm'", field):
        RigidBody("forearm", 1.0, **kwargs)


def test_diagonal_inertia_and_valid_body_are_accepted():
    b = RigidBody("forearm", 2.0, [0.1, 0.2, 0.25], (1, 2, 3), (0.7071, 0.7071, 0, 0))
    assert b.inertia.shape == (3, 3) and b.inertia[1, 1] == 0.2
    assert not b.inertia.flags.writeable


@pytest.mark.parametrize("moments", [(1.0, 1.0, 3.0), (0.1, 0.2, 0.31), (5.0, 0.5, 0.5)])
def test_inertia_breaking_the_triangle_inequality_is_rejected(moments):
    with _raises(ModelError, "'forearm'", "triangle inequality", "I1 + I2 >= I3"):
        RigidBody("forearm", 1.0, moments)
    # the same principal moments in rotated body axes
    R = quat.rotation_matrix(quat.from_axis_angle((1, 2, 3) / np.sqrt(14), 0.7))
    with _raises(ModelError, "'forearm'", "triangle inequality"):
        RigidBody("forearm", 1.0, R @ np.diag(moments) @ R.T)


def test_flat_plate_on_the_triangle_boundary_is_accepted():
    # a thin plate: I3 = I1 + I2 exactly, and rounded to single precision
    RigidBody("plate", 1.0, (1.0, 2.0, 3.0))
    RigidBody("plate32", 1.0, np.array([1 / 3, 2 / 3, 1.0], dtype=np.float32).astype(float))
    with _raises(ModelError, "'plate_bad'", "triangle"):
        RigidBody("plate_bad", 1.0, (1.0, 2.0, 3.0 * (1 + 1e-5)))


@pytest.mark.parametrize("kwargs, field", [
    (dict(length=0.0), "length"), (dict(length=-1.0), "length"), (dict(length=np.nan), "length"),
    (dict(radius=0.0), "radius"), (dict(radius=-0.01), "radius"), (dict(mass=0.0), "mass"),
    (dict(length="long"), "length"),
])
def test_cylinder_dimensions_must_be_positive(kwargs, field):
    args = dict(mass=1.0, length=1.0, radius=0.01) | kwargs
    with _raises(ModelError, "'forearm'", field):
        RigidBody.cylinder("forearm", args["mass"], args["length"], args["radius"], (0, 0, 0), (1, 0, 0, 0))


def test_serial_arm_with_zero_length_is_a_model_error():
    # the robot checks its own parameters before building bodies (the cylinder check above
    # would name 'bar1'); either way a ModelError naming the length
    with _raises(ModelError, "serial_arm", "length"):
        serial_arm(length=0)


# ---------------------------------------------------------------- joints / forces
@pytest.mark.parametrize("cls, kwargs, field", [
    (Revolute, dict(point_i=(0, 0, 0), point_j=(0, 0, 0), axis_i=(0, 0, 1), axis_j=(0, 0, 0)), "axis_j"),
    (Revolute, dict(point_i=(0, np.nan, 0), point_j=(0, 0, 0), axis_i=(0, 0, 1), axis_j=(0, 0, 1)),
     "point_i"),
    (Revolute, dict(point_i=(0, 0, 0), point_j=(0, 0, 0), axis_i=(0, 0, np.inf), axis_j=(0, 0, 1)),
     "axis_i"),
    (Spherical, dict(point_i=(0, 0, 0), point_j=None), "point_j"),
])
def test_joint_geometry_must_be_finite_and_axes_non_zero(cls, kwargs, field):
    with _raises(ModelError, "'elbow'", field):
        cls("elbow", None, "link", **kwargs)


@pytest.mark.parametrize("frame", [np.diag([1.0, 1.0, -1.0]), np.full((3, 3), np.nan), np.eye(2), "I"])
def test_fixed_joint_frame_must_be_a_rotation(frame):
    from sioc.model import Fixed
    with _raises(ModelError, "'weld'", "frame_j"):
        Fixed("weld", None, "link", point_i=(0, 0, 0), point_j=(0, 0, 0), frame_j=frame)


@pytest.mark.parametrize("body_i, body_j", [(3, "link"), ("link", ""), (None, ["link"])])
def test_joint_body_names_must_be_strings(body_i, body_j):
    with _raises(ModelError, "'elbow'", "body_"):
        Spherical("elbow", body_i, body_j, point_i=(0, 0, 0), point_j=(0, 0, 0))


@pytest.mark.parametrize("n_rows", [0, -1, 2.5, "3", True, None])
def test_custom_constraint_rows_must_be_a_positive_integer(n_rows):
    from sioc.model import CustomConstraint
    with _raises(ModelError, "'drive'", "n_rows"):
        CustomConstraint("drive", lambda kin, t: [0], n_rows)
    with _raises(ModelError, "constraint name"):
        CustomConstraint(None, lambda kin, t: [0], 1)


def test_non_numeric_force_and_output_data_are_model_errors():
    with _raises(ModelError, "'damper'", "coefficient"):
        JointDamping("damper", "hinge", "a lot")
    with _raises(ModelError, "'damper'", "coefficient"):
        JointDamping("damper", "hinge", np.nan)
    with _raises(ModelError, "'tip'", "components"):
        PointOutput("tip", "link", (0, 0, 0), components=("x",))



def test_joint_with_unknown_body_names_the_body_and_the_joint(one_link):
    with _raises(ModelError, "'ghost'", "'elbow'"):
        one_link.revolute("elbow", None, "ghost", point=(0, 0, 0), axis=(0, 0, 1))
    with _raises(ModelError, "'ghost'", "'elbow2'"):
        one_link.add_joint(Revolute("elbow2", "ghost", "link", point_i=(0, 0, 0),
                                    point_j=(0, 0, -0.5), axis_i=(0, 0, 1), axis_j=(1, 0, 0)))
    assert one_link.joints == []


def test_joint_connecting_a_body_to_itself(one_link):
    with _raises(ModelError, "'loop'", "'link'", "itself"):
        one_link.revolute("loop", "link", "link", point=(0, 0, 0), axis=(0, 0, 1))
    with _raises(ModelError, "'loop'", "'link'", "itself"):
        Spherical("loop", "link", "link", point_i=(0, 0, 0), point_j=(0, 0, 1))


def test_duplicate_names_are_rejected(one_link):
    with _raises(ModelError, "'link'", "already used"):
        one_link.add_body(bar("link", (0, 0, 0), E_X))
    one_link.revolute("hinge", None, "link", point=(0, 0, 0), axis=(0, 0, 1))
    with _raises(ModelError, "'hinge'", "already used"):
        one_link.spherical("hinge", None, "link", point=(0, 0, 0))
    with _raises(ModelError, "'link'", "already used"):        # names are shared by all items
        one_link.add_actuator(JointTorque("link", joint="hinge"))
    assert [j.name for j in one_link.joints] == ["hinge"] and one_link.m == 0


@pytest.mark.parametrize("maker", ["revolute", "prismatic"])
def test_zero_axis_is_rejected(one_link, maker):
    with _raises(ModelError, "'slider'", "axis", "non-zero"):
        getattr(one_link, maker)("slider", None, "link", point=(0, 0, 0), axis=(0, 0, 0))


def test_zero_universal_axis_and_zero_torque_axis(one_link):
    with _raises(ModelError, "'cardan'", "axis"):
        one_link.universal("cardan", None, "link", point=(0, 0, 0), axis_i=(0, 0, 0), axis_j=(0, 0, 1))
    with _raises(ModelError, "'cardan'", "perpendicular"):
        one_link.universal("cardan", None, "link", point=(0, 0, 0), axis_i=(0, 1, 1), axis_j=(0, 0, 1))
    with _raises(ModelError, "'twist'", "axis"):
        BodyTorque("twist", body="link", axis=(0, 0, 0))


def test_joint_torque_needs_a_revolute_or_prismatic_joint(one_link):
    one_link.spherical("ball", None, "link", point=(0, 0, 0))
    with _raises(ModelError, "'shoulder_motor'", "'ball'", "spherical"):
        one_link.add_actuator(JointTorque("shoulder_motor", joint="ball"))
    with _raises(ModelError, "'ball_damper'", "'ball'"):
        one_link.add_force(JointDamping("ball_damper", "ball", 0.1))
    with _raises(ModelError, "'nowhere'"):
        one_link.add_actuator(JointTorque("motor", joint="nowhere"))
    assert one_link.actuators == [] and one_link.dampings == []


def test_forces_and_outputs_on_unknown_bodies(one_link):
    with _raises(ModelError, "'ghost'"):
        one_link.add_force(PointForce("push", "ghost", (0, 0, 0), (1, 0, 0)))
    with _raises(ModelError, "'ghost'"):
        one_link.add_output(PointOutput("tip", "ghost", (0, 0, 0)))
    with _raises(ModelError, "'ghost'"):
        one_link.add_actuator(BodyTorque("twist", body="ghost", axis=(0, 0, 1)))
    with _raises(ModelError, "'push'", "force"):
        PointForce("push", "link", (0, 0, 0), (1.0, np.nan, 0.0))
    with _raises(ModelError, "'damper'", "coefficient"):
        JointDamping("damper", "hinge", -1.0)


def test_errors_are_value_errors_and_sioc_errors():
    for exc in (ModelError, InitialStateError, ShapeError, OptionsError):
        assert issubclass(exc, ValueError) and issubclass(exc, SiocError)
    assert issubclass(InitialStateError, ModelError)
    assert issubclass(ConvergenceError, RuntimeError) and not issubclass(ConvergenceError, ValueError)


# ---------------------------------------------------------------- sizes
def test_sizes_of_the_serial_arm(arm):
    sz = arm.sizes
    assert (sz.n, sz.s, sz.m, sz.r, sz.d, sz.nf, sz.dof) == (14, 12, 2, 2, 2, 0, 2)
    assert arm.redundant_constraints() == []
    assert "2 degrees of freedom" in str(sz)


def test_sizes_of_the_all_joints_model():
    # 5 bodies: n = 35.  Rows: 5 normalizations + revolute 5 + prismatic 5 + universal 4
    # + spherical 3 + fixed 6 + rheonomic drive 1 = 29.  Degrees of freedom: revolute 1
    # + prismatic 1 + universal 2 + spherical 3 + fixed 0 - drive 1 = 6 = 35 - 29.
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # no redundancy warning either
        cm = compile_model(all_joints_model("all_joints_sizes"))
    sz = cm.sizes
    assert (sz.n, sz.s, sz.m, sz.r, sz.d, sz.nf, sz.dof) == (35, 29, 3, 3, 1, 1, 6)
    assert cm.constraint_rank == 29
    assert cm.redundant_constraints() == []


# ---------------------------------------------------------------- redundant constraints
def _double_hinge():
    m = Model("double_hinge", gravity=(0, -9.8, 0))
    m.add_body(bar("link", (0.5, 0, 0), E_X))
    m.revolute("hingeA", None, "link", point=(0, 0, 0), axis=(0, 0, 1))
    m.revolute("hingeB", None, "link", point=(0, 0, 0), axis=(0, 0, 1))
    return m


def _planar_four_bar():
    """Ground pivots (0,0) and (2,0), crank and rocker 1 m, coupler 2 m, four revolutes
    about Z: a planar loop, 3 of whose 3-D rows (out-of-plane) are redundant."""
    m = Model("four_bar", gravity=(0, -9.8, 0))
    m.add_body(bar("crank", (0, 0.5, 0), E_Y))
    m.add_body(bar("coupler", (1, 1, 0), E_X, length=2.0))
    m.add_body(bar("rocker", (2, 0.5, 0), E_Y))
    m.revolute("jA", None, "crank", point=(0, 0, 0), axis=(0, 0, 1))
    m.revolute("jB", "crank", "coupler", point=(0, 1, 0), axis=(0, 0, 1))
    m.revolute("jC", "coupler", "rocker", point=(2, 1, 0), axis=(0, 0, 1))
    m.revolute("jD", None, "rocker", point=(2, 0, 0), axis=(0, 0, 1))
    return m


def _compile_recording(model):
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        cm = compile_model(model)
    return cm, [str(w.message) for w in rec if issubclass(w.category, UserWarning)]


def test_duplicate_hinge_is_redundant_and_both_joints_are_named():
    cm, messages = _compile_recording(_double_hinge())
    # s counts the independent rows kept; the 5 rows of the second hinge are dropped
    assert cm.sizes.dof == 1 and cm.constraint_rank == 6 and cm.sizes.s == 6
    assert cm.full_constraint_count == 11 and len(cm.dropped_rows) == 5
    assert len(messages) == 1
    assert "hingeA" in messages[0] and "hingeB" in messages[0]
    assert cm.redundant_constraints() == ["hingeA", "hingeB"]


def test_planar_four_bar_is_redundant_in_3d_and_all_loop_joints_are_named():
    cm, messages = _compile_recording(_planar_four_bar())
    assert len(messages) == 1
    for name in ("jA", "jB", "jC", "jD"):
        assert re.search(rf"\b{name}\b", messages[0]), (name, messages[0])
    assert cm.sizes.n == 21 and cm.full_constraint_count == 23 and cm.sizes.s == 20
    assert cm.constraint_rank == 20 and cm.sizes.dof == 1     # 3 redundant rows, mobility 1
    assert len(cm.dropped_rows) == 3 and {r.owner for r in cm.dropped_constraint_rows} <= {
        "jA", "jB", "jC", "jD"}
    assert cm.redundant_constraints() == ["jA", "jB", "jC", "jD"]


def test_redundancy_warning_is_emitted_by_compile_model():
    with pytest.warns(UserWarning, match=r"redundant"):
        compile_model(_double_hinge())


# ---------------------------------------------------------------- initial state
def test_paper_q0_of_the_arm_is_projected_with_a_small_correction(arm):
    st = consistent_initial_state(arm)
    # the paper prints 0.7071 for 1/sqrt(2): the correction is ~1e-5 (|dq| = 9.59e-6)
    assert 1e-6 < st.q_correction < 1e-4
    assert st.q_correction == pytest.approx(np.sqrt(2) * (1 / np.sqrt(2) - 0.7071), rel=1e-6)
    assert np.abs(np.array(arm.constraints(st.q, 0.0))).max() < 1e-12
    assert np.abs(np.array(arm.constraints(SERIAL_ARM_Q0, 0.0))).max() > 1e-6
    np.testing.assert_allclose(st.q[3:7], [-1 / np.sqrt(2), 0, 1 / np.sqrt(2), 0], atol=1e-12)
    np.testing.assert_allclose(np.array(arm.output(st.q)).ravel(), [1.0, 1.0], atol=1e-12)
    assert st.qdot_correction == 0 and np.all(st.p == 0)
    # the projection moved only the Euler parameters of bar 1 (bar 2's 0.5 are exact)
    assert np.abs(np.delete(st.q - SERIAL_ARM_Q0, [3, 5])).max() < 1e-15


def test_velocities_are_projected_onto_the_constraint_tangent(arm):
    rng = np.random.default_rng(7)
    qd0 = rng.standard_normal(arm.sizes.n)
    st = consistent_initial_state(arm, qdot0=qd0)
    Jq = np.array(arm.constraint_jacobian(st.q, 0.0))
    assert np.abs(Jq @ st.qdot).max() < 1e-12
    assert st.qdot_correction == pytest.approx(np.linalg.norm(qd0 - st.qdot))
    # least change: the correction is orthogonal to the tangent space (contains qdot)
    assert abs((qd0 - st.qdot) @ st.qdot) < 1e-12 * np.linalg.norm(qd0) ** 2
    np.testing.assert_allclose(project_velocities(arm, st.q, st.qdot), st.qdot, atol=1e-14)
    np.testing.assert_allclose(st.p, np.array(arm.mass_matrix(st.q)) @ st.qdot, atol=1e-14)


def test_rheonomic_initial_state_satisfies_the_time_dependent_constraint():
    cm = compile_model(all_joints_model("all_joints_init"))
    t0 = 0.8
    # q0 is assembled for t = 0: starting at t0 = 0.8 s moves the drive by 7.2 cm
    with _raises(InitialStateError, "|dq| = 0.107", "allow_large_projection"):
        consistent_initial_state(cm, qdot0=np.ones(cm.sizes.n), t0=t0)
    st = consistent_initial_state(cm, qdot0=np.ones(cm.sizes.n), t0=t0, allow_large_projection=True)
    assert np.abs(np.array(cm.constraints(st.q, t0))).max() < 1e-12
    Phi_t = np.array(cm.constraint_time_derivatives(st.q, t0)[0]).ravel()
    assert Phi_t[-1] != 0
    assert np.abs(np.array(cm.constraint_jacobian(st.q, t0)) @ st.qdot + Phi_t).max() < 1e-12
    # the driven coordinate follows x0 + 0.1 sin t
    x_tip = np.array(cm.output(st.q)).ravel()[0]
    x_tip0 = np.array(cm.output(cm.model.q0())).ravel()[0]
    assert x_tip - x_tip0 == pytest.approx(0.1 * np.sin(t0), abs=1e-12)


@pytest.mark.parametrize("q0", [np.zeros(13), np.zeros((14, 1)), np.full(14, np.nan)])
def test_bad_q0_is_an_initial_state_error(arm, q0):
    with _raises(InitialStateError, "q0"):
        consistent_initial_state(arm, q0)
    assert issubclass(InitialStateError, ModelError) and issubclass(InitialStateError, ValueError)


def test_bad_qdot0_is_an_initial_state_error(arm):
    with _raises(InitialStateError, "qdot0"):
        consistent_initial_state(arm, qdot0=np.zeros(3))


def test_impossible_closed_loop_cannot_be_projected_and_the_joints_are_named():
    """A 1 m bar hinged at the origin whose other end is ball-jointed 5 m away."""
    m = Model("impossible_loop", gravity=(0, -9.8, 0))
    m.add_body(bar("link", (0.5, 0, 0), E_X))
    m.revolute("pin", None, "link", point=(0, 0, 0), axis=(0, 0, 1))
    m.add_joint(Spherical("far_ball", None, "link", point_i=(5, 0, 0), point_j=(0, 0, -0.5)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cm = compile_model(m)
    with _raises(InitialStateError, "pin", "far_ball", "impossible_loop") as info:
        consistent_initial_state(cm)
    assert isinstance(info.value, ModelError)


def test_q0_far_from_a_pinning_joint_is_refused_naming_the_correction(arm):
    """Bars 10 m away from the joint J1 that pins bar 1 at the origin: the projection
    would move q by 14.2 (Euclidean, bar centroids 10 m back; 19.9 summed over the
    coordinates); it is refused unless asked for."""
    q0 = SERIAL_ARM_Q0.copy()
    q0[0] += 10.0
    q0[7] += 10.0
    assert np.abs(np.array(arm.constraints(q0, 0.0))).max() > 9.0
    with _raises(InitialStateError, "|dq| = 14.2", "max_correction = 0.01", "bar1", "serial_arm"):
        consistent_initial_state(arm, q0)
    st = consistent_initial_state(arm, q0, allow_large_projection=True)
    assert np.abs(np.array(arm.constraints(st.q, 0.0))).max() < 1e-12
    assert st.q_correction == pytest.approx(np.linalg.norm(st.q - q0))
    assert st.q_correction > 10.0
    assert "|dq| = 1." in st.report()


def test_projection_tolerance_covers_the_bundled_robots(arm, delta_tr, delta_paper):
    """The default max_correction (1e-2) accepts every bundled q0 (the delta's Table III
    q0 needs |dq| = 1.43e-3), and a tighter one refuses the delta's rounding."""
    from sioc.compiled import MAX_PROJECTION
    assert MAX_PROJECTION == 1e-2
    for cm, lo, hi in ((arm, 9e-6, 1e-5), (delta_tr, 1.4e-3, 1.45e-3), (delta_paper, 1.4e-3, 1.45e-3)):
        assert lo < consistent_initial_state(cm).q_correction < hi
    with _raises(InitialStateError, "|dq| = 0.00143", "max_correction = 0.001"):
        consistent_initial_state(delta_tr, max_correction=1e-3)


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, "big"])
def test_projection_tolerance_is_validated(arm, bad):
    with _raises(InitialStateError, "max_correction"):
        consistent_initial_state(arm, max_correction=bad)


def test_measurement_projection_policy(arm):
    from sioc.compiled import project_measurement
    from sioc.errors import MeasurementError
    st = consistent_initial_state(arm)
    rng = np.random.default_rng(2)
    noisy = st.q + 1e-6 * rng.standard_normal(st.q.size)
    q, qd, corr = project_measurement(arm, noisy, 0.3, st.qdot + 1e-6)
    assert corr < 1e-5 and np.abs(np.array(arm.constraints(q, 0.3))).max() < 1e-12
    assert np.abs(np.array(arm.constraint_jacobian(q, 0.3)) @ qd).max() < 1e-12
    far = st.q.copy(); far[0] += 10.0; far[7] += 10.0
    with _raises(MeasurementError, "measured q at t = 0.3", "|dq| = 14.2"):
        project_measurement(arm, far, 0.3)
    q, qd, corr = project_measurement(arm, far, 0.3, allow_large_projection=True)
    assert corr > 10 and qd is None
    with _raises(MeasurementError, "non-finite"):
        project_measurement(arm, np.full(14, np.nan), 0.3)
    bad = st.q.copy(); bad[3:7] = 0.0; bad[:3] += 50.0
    with pytest.raises(MeasurementError):
        project_measurement(arm, bad, 0.3)


# ---------------------------------------------------------------- options and stepping
@pytest.mark.parametrize("kwargs, field", [
    (dict(eta=0.0), "eta"), (dict(eta=-0.01), "eta"), (dict(eta=np.nan), "eta"),
    (dict(eta=np.inf), "eta"),
    (dict(eps=0.0), "eps"), (dict(eps=1.0), "eps"), (dict(eps=-1e-8), "eps"), (dict(eps=np.nan), "eps"),
    (dict(max_iter=0), "max_iter"), (dict(max_iter=2.5), "max_iter"),
    (dict(variant="euler"), "variant"),
])
def test_step_options_are_validated(kwargs, field):
    with _raises(OptionsError, field):
        StepOptions(**kwargs)


def test_stepper_needs_a_compiled_model():
    with pytest.raises(OptionsError, match="CompiledModel"):
        SymplecticStepper(serial_arm())


@pytest.fixture(scope="module")
def arm_state(arm):
    return consistent_initial_state(arm)


@pytest.mark.parametrize("which", ["q", "p", "lam", "u"])
@pytest.mark.parametrize("bad", ["short", "nan"])
def test_step_rejects_wrong_size_or_nan_inputs(arm, arm_state, which, bad):
    stepper = SymplecticStepper(arm, StepOptions(eta=0.01))
    args = dict(q=arm_state.q, p=arm_state.p, lam=arm_state.lam, u=np.zeros(2))
    v = np.array(args[which], dtype=float)
    args[which] = v[:-1] if bad == "short" else np.where(np.arange(v.size) == 1, np.nan, v)
    with _raises(ShapeError, which):
        stepper.step(args["q"], args["p"], args["lam"], 0.0, u=args["u"])
    # a valid call afterwards still works
    out = stepper.step(arm_state.q, arm_state.p, arm_state.lam, 0.0)
    assert out.phi_max < 1e-10


def test_newton_iteration_cap_raises_convergence_error(arm, arm_state):
    stepper = SymplecticStepper(arm, StepOptions(eta=0.01, eps=1e-15, max_iter=1))
    with pytest.raises(ConvergenceError) as info:
        stepper.step(arm_state.q, arm_state.p, arm_state.lam, 0.5, u=[5.0, -5.0], k=7)
    exc = info.value
    assert isinstance(exc, RuntimeError)
    assert exc.step == 7 and exc.time == pytest.approx(0.51) and exc.iterations == 1
    assert np.isfinite(exc.residual) and exc.residual > 0
    assert "step 7" in str(exc) and "0.51" in str(exc)
    assert "rounding floor" not in str(exc)      # one iteration: far from converged
    # a direct call without k names no step index (it said "symplectic step -1")
    with pytest.raises(ConvergenceError, match=r"^symplectic step \(t = 0\.5 s") as info:
        stepper.step(arm_state.q, arm_state.p, arm_state.lam, 0.5, u=[5.0, -5.0])


def test_tolerance_below_the_rounding_floor_is_named(arm, arm_state):
    """An eps the iteration cannot reach from rounding (the iterate stalls at relative changes
    of ~1e-12 here, ~1e-10 on chains of hundreds of unknowns) ends in ConvergenceError, whose
    message says the tolerance is probably too tight rather than leaving a diverging iteration
    to be suspected."""
    stepper = SymplecticStepper(arm, StepOptions(eta=0.01, eps=1e-17, max_iter=30))
    with pytest.raises(ConvergenceError) as info:
        stepper.step(arm_state.q, arm_state.p, arm_state.lam, 0.5, u=[5.0, -5.0], k=3)
    msg = str(info.value)
    assert "rounding floor" in msg and "eps = 1e-17" in msg and info.value.iterations == 30
    assert info.value.residual < 1e-10


def test_diverging_newton_raises_convergence_error(arm, arm_state):
    """A 10 s step under 1e4 N m torques: Newton from x_k cannot converge."""
    stepper = SymplecticStepper(arm, StepOptions(eta=10.0))
    with pytest.raises(ConvergenceError) as info:
        stepper.step(arm_state.q, arm_state.p, arm_state.lam, 0.0, u=[1e4, -1e4], k=0)
    exc = info.value
    assert exc.step == 0 and exc.time == pytest.approx(10.0)
    assert not (exc.residual < 1e-6)          # large or non-finite
    assert f"{exc.residual:.3e}" in str(exc) or "non-finite" in str(exc)
