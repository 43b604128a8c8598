"""Redundant actuation (posture task, its warning), the degraded status of a closed loop, and
pose tracking of imported robots (``sioc.experiments.track``, ``sioc track``)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from sioc.compiled import compile_model
from sioc.controllers.ioc import IOCOptions, SymplecticIOC, output_sensitivity, output_sensitivity_rank
from sioc.controllers.references import Circle, ConstantReference
from sioc.errors import OptionsError
from sioc.experiments.closed_loop import run_closed_loop
from sioc.experiments.track import joint_state, nominal_posture, run_tracking
from sioc.interfaces import Status
from sioc.model import JointTorque, Model, PointOutput, RigidBody
from sioc.model import quaternion as quat
from sioc.plants import InternalPlant

THETA0 = np.radians([30.0, 40.0, 30.0])


def planar_arm(lengths=(0.5, 0.4, 0.3), masses=(2.0, 1.5, 1.0)):
    m = Model("t_planar_3link", gravity=(0.0, -9.81, 0.0))
    along_x = quat.from_axis_angle((0.0, 1.0, 0.0), np.pi / 2)
    x, prev = 0.0, None
    for i, (L, mass) in enumerate(zip(lengths, masses), start=1):
        m.add_body(RigidBody.cylinder(f"link{i}", mass, L, 0.02, (x + L / 2, 0.0, 0.0), along_x))
        m.revolute(f"J{i}", prev, f"link{i}", point=(x, 0.0, 0.0), axis=(0.0, 0.0, 1.0))
        m.add_actuator(JointTorque(f"M{i}", joint=f"J{i}"))
        prev, x = f"link{i}", x + L
    m.add_output(PointOutput("tip", prev, (0.0, 0.0, lengths[-1] / 2), components=(0, 1)))
    return m


@pytest.fixture(scope="module")
def arm():
    cm = compile_model(planar_arm())
    tip = np.array(cm.output(joint_state(cm, THETA0).q)).ravel()
    ref = Circle(radius=0.1, omega=2 * np.pi / 4.0, phase=0.0, center=(tip[0] - 0.1, tip[1]))
    return cm, ref, joint_state(cm, THETA0, reference=ref)


def test_rank_is_generic_and_matches_finite_differences(arm):
    cm, _, init = arm
    # at q0 the arm is stretched (rank 1); the generic rank is 2 < m = 3
    from sioc.compiled.joint_coordinates import reference_configuration
    assert output_sensitivity_rank(cm, reference_configuration(cm)) == 1 and output_sensitivity_rank(cm) == 2
    # S = y_q dqdd/du against central differences of the constrained accelerations
    S = output_sensitivity(cm, init.q)
    h = 1e-6
    Yq = np.array(cm.output_jacobian(init.q))
    for k in range(3):
        e = np.eye(3)[k] * h
        ap = np.array(cm.accelerations(init.q, np.zeros_like(init.q), 0.0, e)[0]).ravel()
        am = np.array(cm.accelerations(init.q, np.zeros_like(init.q), 0.0, -e)[0]).ravel()
        assert np.abs(S[:, k] - Yq @ (ap - am) / (2 * h)).max() < 1e-6 * np.abs(S).max()


@pytest.mark.slow      # ~27 s on the slow VM; CI runs it in make test-slow
def test_posture_is_on_by_default_and_its_absence_warns(arm):
    cm, ref, _ = arm
    ctrl = SymplecticIOC(cm, ref, IOCOptions(u_min=-60, u_max=60))
    assert ctrl.posture_joints == ["J1", "J2", "J3"] and ctrl.sizes.r == 5 and ctrl.reference.size == 2
    with pytest.warns(RuntimeWarning, match=r"rank 2 < m = 3"):
        off = SymplecticIOC(cm, ref, IOCOptions(u_min=-60, u_max=60, posture=False))
    assert off.posture_joints == [] and off.sizes.r == 2
    with pytest.raises(OptionsError, match="posture must be"):
        IOCOptions(posture="yes")
    with pytest.raises(OptionsError, match="posture_nominal has 2 entries"):
        SymplecticIOC(cm, ref, IOCOptions(posture_nominal=[0.0, 0.0]))


@pytest.mark.slow      # 40-80 s on the 2-core VM (durations of a cold-cache run); in CI's make test-slow
def test_planar_arm_target_with_the_default_posture_task(arm):
    """Target: 2-D point error <= 1e-5 m after 1 s (m = 3 > r = 2), default posture task."""
    cm, ref, init = arm
    nominal = nominal_posture(cm, ref, init, 1.2, ["J1", "J2", "J3"])
    opts = IOCOptions(Q_hat=1e13, u_min=-60.0, u_max=60.0, posture_nominal=nominal)
    res, s = run_tracking(cm, ref, init, opts, t_final=1.2, plants=("internal",))["internal"]
    assert res.status == Status.COMPLETED, res.message
    assert s["position_error_m"] <= 1e-5, s
    assert s["bound_violations"] == 0
    assert s["posture_deviation_rad"] < 0.05, s


@pytest.mark.slow      # builds the posture controller (compiled by the test above in a slow run)
def test_a_moving_posture_nominal_runs_as_generated_c_with_its_exact_rate(arm):
    """The posture task's internal reference with track's spline nominal (a not-a-knot
    JointTrajectory, which has a symbolic form): every row is generated C - the user's y~ then
    the nominal, to 1e-12 of the SciPy spline's values - with its exact rate (against a central
    difference, 1e-7); a nominal without a form (a plain callable) is evaluated in Python with
    the user's rows from their C form and no rate (the values are then differenced)."""
    cm, ref, init = arm
    nominal = nominal_posture(cm, ref, init, 1.2, ["J1", "J2", "J3"])
    ctrl = SymplecticIOC(cm, ref, IOCOptions(u_min=-60, u_max=60, posture_nominal=nominal))
    r = ctrl._ref_internal
    assert type(r).__name__ == "_CompiledReference" and ctrl._ref_c is not None
    h = 1e-5
    for t in (0.13, 0.71):
        assert np.abs(r(t) - np.concatenate([ref(t), nominal(t)])).max() <= 1e-12
        fd = (r(t + h) - r(t - h)) / (2 * h)
        assert np.abs(r.derivative(t) - fd).max() <= 1e-7 * max(1.0, np.abs(fd).max())
    plain = SymplecticIOC(cm, ref, IOCOptions(u_min=-60, u_max=60, posture_nominal=lambda t: nominal(t)))
    rp = plain._ref_internal
    assert type(rp.user).__name__ == "_CompiledReference"
    assert getattr(rp, "derivative", None) is None
    assert np.abs(rp(0.4) - r(0.4)).max() <= 1e-12


# 29-44 s of a cold default suite (CI, 2026-12-24): slow suite
@pytest.mark.slow
def test_a_growing_error_ends_degraded_never_completed(arm):
    cm, ref, init = arm
    # bounds far too tight to hold the arm against gravity: the error grows
    opts = IOCOptions(Q_hat=1e13, u_min=-1.0, u_max=1.0)
    ctrl = SymplecticIOC(cm, ConstantReference(np.array(cm.output(init.q)).ravel()), opts)
    plant = InternalPlant(cm, initial_state=joint_state(cm, THETA0))
    res = run_closed_loop(ctrl, plant, 0.3, error_threshold=1e-3)
    assert res.status == Status.DEGRADED
    assert "error_threshold = 0.001" in res.message and "'tip'" in res.message
    assert res.metadata["degraded"]["worst_error"] > 1e-3
    # the same run without a threshold completes (the criterion is what says so)
    plant2 = InternalPlant(cm, initial_state=joint_state(cm, THETA0))
    ctrl2 = SymplecticIOC(cm, ConstantReference(np.array(cm.output(init.q)).ravel()), opts)
    assert run_closed_loop(ctrl2, plant2, 0.3).status == Status.COMPLETED
    with pytest.raises(OptionsError, match="error_threshold"):
        run_closed_loop(ctrl2, plant2, 0.3, error_threshold=-1.0)


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["ur5", "panda"])
def test_pose_circle_targets_on_both_plants(robot, tmp_path):
    """Targets: pose circle r = 0.1 m, T = 4 s, URDF effort limits: after 1 s position error
    <= 1e-5 m, orientation error <= 1e-4 rad, no bound violation, internal plant and MuJoCo;
    Panda's posture within 0.1 rad of nominal."""
    from sioc import load_urdf
    from sioc.experiments.track import track
    from test_import_urdf import path_of
    if robot == "ur5":
        model, frame, q0 = load_urdf(path_of("ur5")), "tool0", [0.3, -1.3, 1.6, -1.9, -1.57, 0.2]
    else:
        model = load_urdf(path_of("panda"), locked_joints=["panda_finger_joint1", "panda_finger_joint2"])
        frame, q0 = "panda_hand", [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
    lo, hi = model.input_bounds
    runs = track(model, frame, q0=q0, t_final=4.0, options=IOCOptions(Q_hat=1e13, u_min=lo, u_max=hi),
                 out=tmp_path)
    for plant, (res, s) in runs.items():
        assert res.status == Status.COMPLETED, (plant, res.message)
        assert s["position_error_m"] <= 1e-5 and s["orientation_error_rad"] <= 1e-4, (plant, s)
        assert s["bound_violations"] == 0
        if robot == "panda":
            assert s["posture_deviation_rad"] <= 0.1, s
        assert (tmp_path / f"{plant}.png").stat().st_size > 0


@pytest.mark.slow      # 40-80 s on the 2-core VM (durations of a cold-cache run); in CI's make test-slow
def test_cli_track_writes_figures_and_results(tmp_path):
    pytest.importorskip("yourdfpy")
    from sioc.cli import main
    from test_import_urdf import path_of
    out = tmp_path / "ur5"
    code = main(["track", str(path_of("ur5")), "--frame", "tool0", "--q0", "0.3", "-1.3", "1.6", "-1.9",
                 "-1.57", "0.2", "--t-final", "1.1", "--plants", "internal", "--out", str(out), "--quiet"])
    assert code == 0
    s = json.loads((out / "summary.json").read_text())["internal"]
    assert s["status"] == "completed" and s["bound_violations"] == 0
    assert s["position_error_m"] < 1e-5
    assert (out / "internal.png").stat().st_size > 0
    from sioc.results import Result
    res = Result.load(out / "internal")
    assert res.y.shape[1] == 6


def test_rates_at_a_kinematic_singularity_are_refused_or_bounded(arm):
    """Stretched straight along x (theta = 0), the planar arm's tip cannot move along x:
    kinematic_conditioning is at rounding level there (O(1) at THETA0), a rate along x raises
    WorkspaceError naming the singularity, and a rate across the arm (which the stretched arm
    can make) gives a bounded qdot that meets it; before, the least-squares solve returned
    qdot ~ 1e9 from the ~1e-17 singular value (seen on the Kinova and the TriFinger's finger
    of example-robot-data at their zero postures)."""
    from sioc.compiled.inverse_kinematics import kinematic_conditioning, output_rates_to_velocities
    from sioc.errors import WorkspaceError
    cm, _, _ = arm
    q_straight = joint_state(cm, np.zeros(3)).q
    assert kinematic_conditioning(cm, q_straight) < 1e-12
    assert kinematic_conditioning(cm, joint_state(cm, THETA0).q) > 1e-3
    with pytest.raises(WorkspaceError, match="singular"):
        output_rates_to_velocities(cm, q_straight, np.array([0.1, 0.0]))
    qd = output_rates_to_velocities(cm, q_straight, np.array([0.0, 0.1]))
    yq = np.array(cm.output_jacobian(q_straight))
    assert np.abs(yq @ qd - [0.0, 0.1]).max() < 1e-12
    Gq = np.array(cm.constraint_jacobian(q_straight, 0.0))
    assert np.abs(Gq @ qd).max() < 1e-12
    # the truncated minimum-norm solution: numpy's SVD least squares with the same cutoff
    ref = np.linalg.lstsq(np.vstack([Gq, yq]), np.r_[np.zeros(Gq.shape[0]), 0.0, 0.1], rcond=1e-8)[0]
    assert np.abs(qd - ref).max() <= 1e-12


def test_track_refuses_a_start_at_a_kinematic_singularity():
    """A spatial 3-link arm standing straight up at its zero posture: tracking its tip on a
    circle from there is refused before any run (WorkspaceError naming the posture and
    --q0), holding the pose is not; another start posture builds; a frame that no posture can
    move in every direction is named as such (generic rank), not as a bad start."""
    from sioc.errors import WorkspaceError
    from sioc.experiments.track import track_problem

    def upright():
        m = Model("t_upright_3link", gravity=(0.0, 0.0, -9.81))
        z, prev = 0.0, None
        for i, (L, axis) in enumerate(zip((0.3, 0.4, 0.3), ((0, 0, 1), (0, 1, 0), (0, 1, 0))), start=1):
            m.add_body(RigidBody.cylinder(f"link{i}", 1.0, L, 0.02, (0.0, 0.0, z + L / 2), (1.0, 0.0, 0.0, 0.0)))
            m.revolute(f"J{i}", prev, f"link{i}", point=(0.0, 0.0, z), axis=axis)
            m.add_actuator(JointTorque(f"M{i}", joint=f"J{i}"))
            prev, z = f"link{i}", z + L
        return m
    with pytest.raises(WorkspaceError, match=r"kinematic singularity of frame 'link3'.*--q0"):
        track_problem(upright(), "link3", parts="position", path="circle")
    track_problem(upright(), "link3", parts="position", path="hold")
    # link1's centre is on its own joint's axis: no posture moves it, which is not the start's fault
    with pytest.raises(WorkspaceError, match=r"no posture of the joints moves frame 'link1'"):
        track_problem(upright(), "link1", parts="position", path="circle")
    pb = track_problem(upright(), "link3", parts="position", path="circle", q0=[0.0, 0.5, -1.0])
    from sioc.compiled.joint_reference import reference_derivatives
    _, yd, _ = reference_derivatives(pb.reference, 0.0)     # the start moves with the path
    assert np.abs(np.array(pb.cm.output_jacobian(pb.initial.q)) @ pb.initial.qdot - yd).max() <= 1e-9 * np.abs(yd).max()
    # coupled joint coordinates (a custom constraint, as a URDF mimic joint): no start posture by
    # joint coordinates; the ModelError names the constraint and --lock
    from sioc.errors import ModelError
    from sioc.model.joints import CustomConstraint
    coupled = upright()
    coupled.add_constraint(CustomConstraint("link3_in_plane", lambda kin, t: [kin.point("link3", (0.0, 0.0, 0.0))[0]], 1))
    with pytest.raises(ModelError, match=r"link3_in_plane.*--lock"):
        track_problem(coupled, "link3", parts="position", path="circle")
