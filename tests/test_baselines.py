"""Baselines (issue 5): kinematics, PD + feedforward, NMPC1, NMPC2, joint-space plant, registry.

Independent references: the planar forward kinematics and Pinocchio model of
``tests/_arm_reference.py``, the closed-form circle torques of
:func:`sioc.reproduce.serial.circle_inverse_dynamics`, and the symplectic DAE plant.
"""
from __future__ import annotations

import numpy as np
import pytest

from _arm_reference import (THETA0, arm_state_from_joints, joint_ode, joint_torques, pinocchio_arm,
                            tip_from_joints)
from sioc.compiled import compile_model, consistent_initial_state
from sioc.compiled.inverse_kinematics import inverse_kinematics
from sioc.compiled.joint_coordinates import (reference_configuration, revolute_angle_history, revolute_angles,
                                             revolute_rates, wrap_angle)
from sioc.compiled.joint_reference import joint_space_reference
from sioc.compiled.joint_space import joint_space_model
from sioc.controllers.base import PlantState
from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.nmpc import NMPC1, NMPC2, NMPC1Options, NMPC2Options
from sioc.controllers.pd import PDController, PDOptions, paper_pd_options
from sioc.controllers.references import CallableReference, Circle, Helix
from sioc.controllers.registry import PeerUnavailableError, controller_names, make_controller
from sioc.errors import ModelError, OptionsError, WorkspaceError
from sioc.experiments.closed_loop import run_closed_loop
from sioc.reproduce.serial import circle_inverse_dynamics
from sioc.robots import paper_disturbance
from sioc.integrators import StepOptions
from sioc.plants import InternalPlant
from sioc.plants.joint_space import JointSpacePlant


def _plant(cm, disturbance=paper_disturbance, **kw):
    return InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10), disturbance=disturbance, **kw)


# ------------------------------------------------------------------ kinematics
def test_revolute_angles_and_rates_match_the_planar_reference(arm):
    rng = np.random.default_rng(3)
    for _ in range(5):
        th = rng.uniform(-3, 3, 2)
        thd = rng.uniform(-2, 2, 2)
        q, qd = arm_state_from_joints(arm, th, thd)
        np.testing.assert_allclose(wrap_angle(revolute_angles(arm, q) - (th - THETA0)), 0.0, atol=1e-12)
        np.testing.assert_allclose(revolute_rates(arm, q, qd), thd, atol=1e-12)
    np.testing.assert_allclose(revolute_angles(arm, reference_configuration(arm)), 0.0, atol=1e-14)


def test_angle_history_is_unwrapped(arm):
    ts = np.linspace(0, 8, 81)
    Q = np.array([arm_state_from_joints(arm, [t, np.pi / 2], [1, 0])[0] for t in ts])
    th = revolute_angle_history(arm, Q)
    np.testing.assert_allclose(th[:, 0], ts, atol=1e-12)


def test_ik_round_trip_arm(arm):
    rng = np.random.default_rng(0)
    q_guess = reference_configuration(arm)
    for _ in range(8):
        th = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(0.3, 2.8)])
        y = tip_from_joints(th)
        q = inverse_kinematics(arm, y, q_guess)
        np.testing.assert_allclose(np.array(arm.output(q)).ravel(), y, atol=1e-10)
        assert np.abs(np.array(arm.constraints(q, 0.0))).max() < 1e-10


@pytest.mark.parametrize("which", ["delta_tr", "delta_paper"])
def test_ik_round_trip_delta(which, request):
    cm = request.getfixturevalue(which)
    q = reference_configuration(cm)
    for y in ([0.01, -0.02, 0.50], [-0.03, 0.02, 0.56], [0.0, 0.0, 0.52]):
        q = inverse_kinematics(cm, y, q)
        np.testing.assert_allclose(np.array(cm.output(q)).ravel(), y, atol=1e-10)
        assert np.abs(np.array(cm.constraints(q, 0.0))).max() < 1e-10


def test_ik_unreachable_and_singular_targets_raise(arm):
    q0 = reference_configuration(arm)
    with pytest.raises(WorkspaceError, match=r"2\.5"):
        inverse_kinematics(arm, [2.5, 0.0], q0)
    with pytest.raises(WorkspaceError, match="singular"):
        inverse_kinematics(arm, [0.0, 0.0], q0)      # folded elbow at the base: singular


def test_joint_reference_of_the_circle(arm):
    """On the circle theta1 = t, theta2 = pi/2 (0 from q0), rates (1, 0), no acceleration."""
    jr = joint_space_reference(arm, Circle(), np.linspace(0, 3, 31))
    np.testing.assert_allclose(jr.theta[:, 0], jr.t, atol=1e-9)
    np.testing.assert_allclose(jr.theta[:, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(jr.theta_dot, np.tile([1.0, 0.0], (31, 1)), atol=1e-9)
    np.testing.assert_allclose(jr.theta_ddot, 0.0, atol=1e-6)


def test_joint_space_ode_matches_pinocchio():
    from sioc.robots import serial_arm
    model, data = pinocchio_arm()
    rng = np.random.default_rng(1)
    for act in ("relative", "absolute"):
        cm = compile_model(serial_arm(actuation=act))
        js = joint_space_model(cm)
        for _ in range(4):
            x = rng.normal(size=4); u = rng.normal(size=2); s = rng.normal(size=2)
            ref = joint_ode(model, data, lambda t: joint_torques(u, s, act))(0.0, np.r_[x[:2] + THETA0, x[2:]])
            np.testing.assert_allclose(np.array(js.rhs(x, u, s)).ravel(), ref, atol=1e-11)


def test_joint_space_model_rejects_closed_chains(delta_tr):
    with pytest.raises(ModelError, match="revolute"):
        joint_space_model(delta_tr)


def test_joint_space_plant_agrees_with_internal_plant(arm):
    """Open loop, same inputs: the midpoint scheme is second order, so the tip difference is
    O(eta^2) and drops ~4x when the internal plant's step is halved."""
    def run(substeps):
        pj = JointSpacePlant(arm, disturbance=paper_disturbance)
        pi = InternalPlant(arm, StepOptions(eta=0.002, eps=1e-10), disturbance=paper_disturbance, substeps=substeps)
        sj, si = pj.reset(), pi.reset()
        for k in range(250):
            u = np.array([20 * np.cos(0.002 * k), 3 + np.sin(0.006 * k)])
            sj, si = pj.advance(u), pi.advance(u)
        assert pj.phi_max < 1e-12
        return np.abs(np.array(arm.output(sj.q)).ravel() - np.array(arm.output(si.q)).ravel()).max()
    d1, d2 = run(1), run(2)
    assert d1 < 2e-5
    assert 3.0 < d1 / d2 < 5.0


# ------------------------------------------------------------------ PD
def test_pd_gravity_feedforward_holds_the_arm_still(arm):
    rng = np.random.default_rng(7)
    th = np.array([rng.uniform(-2, 2), rng.uniform(0.5, 2.5)])
    q, _ = arm_state_from_joints(arm, th, [0.0, 0.0])
    init = consistent_initial_state(arm, q0=q)
    y0 = np.array(arm.output(init.q)).ravel()
    ref = CallableReference(lambda t: y0, 2, "hold")
    ctrl = PDController(arm, ref, paper_pd_options(arm, feedforward="gravity", precompute_s=1.0))
    plant = InternalPlant(arm, StepOptions(eta=0.002, eps=1e-10), initial_state=init)
    res = run_closed_loop(ctrl, plant, 1.0)
    assert res.status == "completed"
    assert np.abs(res.error).max() < 1e-9
    assert np.abs(res.u[1:] - res.u[1]).max() < 1e-6        # the static torque, constant


def test_pd_inverse_dynamics_feedforward_matches_closed_form(arm):
    for known in (True, False):
        ctrl = PDController(arm, Circle(), paper_pd_options(arm, feedforward="inverse_dynamics", precompute_s=3.0,
                                                            disturbance_known=known), disturbance=paper_disturbance)
        ctrl.reset(PlantState(0.0, reference_configuration(arm), np.zeros(14)))
        tab = ctrl.table
        tg = tab.t0 + tab.h * np.arange(len(tab.u_ff))
        np.testing.assert_allclose(tab.u_ff, circle_inverse_dynamics(tg, disturbance=known), atol=1e-6)


def test_pd_options_are_validated():
    with pytest.raises(OptionsError, match="feedforward"):
        PDOptions(feedforward="lqr")
    with pytest.raises(OptionsError, match="infeasible"):
        PDOptions(u_min=1.0, u_max=-1.0)


# ------------------------------------------------------------------ tracking, bounds
@pytest.mark.parametrize("name, tol", [("IOC", 1e-2), ("PD+gravity", 0.25), ("PD+ID", 0.25),
                                       ("NMPC1", 1e-4),
                                       # 20-50 s; NMPC2's fast instance: test_nmpc2_tracks_the_delta_helix
                                       pytest.param("NMPC2", 1e-4, marks=pytest.mark.slow)])
def test_controllers_track_the_circle_within_bounds(arm, name, tol):
    dist = paper_disturbance
    if name == "IOC":
        ctrl = SymplecticIOC(arm, Circle(), IOCOptions(), disturbance=dist)
    elif name.startswith("PD"):
        ff = "gravity" if name == "PD+gravity" else "inverse_dynamics"
        ctrl = PDController(arm, Circle(), paper_pd_options(arm, feedforward=ff, precompute_s=2.1), disturbance=dist)
    elif name == "NMPC1":
        ctrl = NMPC1(arm, Circle(), NMPC1Options(), disturbance=dist)
    else:
        ctrl = NMPC2(arm, Circle(), NMPC2Options(), disturbance=dist)
    res = run_closed_loop(ctrl, _plant(arm), 2.0)
    assert res.status == "completed", res.message
    assert res.bound_violations.sum() == 0
    assert np.all(np.abs(res.u) <= 50.0 + 1e-12)
    late = res.t >= 1.9          # after the start-up transient (the arm starts at rest, y~ moves)
    assert np.linalg.norm(res.error[late], axis=1).max() < tol
    assert getattr(ctrl, "failures", 0) == 0


@pytest.mark.slow      # 40-80 s on the 2-core VM (durations of a cold-cache run); in CI's make test-slow
def test_nmpc2_tracks_the_delta_helix(delta_tr):
    ctrl = NMPC2(delta_tr, Helix(), NMPC2Options(Q_hat=1e13, u_min=-200, u_max=200))
    res = run_closed_loop(ctrl, _plant(delta_tr, None), 0.1)
    assert res.status == "completed" and ctrl.failures == 0
    assert np.all(np.abs(res.u) <= 200.0)
    assert np.linalg.norm(res.error[-10:], axis=1).max() < 1e-5


# ------------------------------------------------------------------ failure paths
def test_nmpc2_failure_holds_the_previous_input(arm):
    ctrl = NMPC2(arm, Circle(), NMPC2Options(max_iter=0), disturbance=paper_disturbance)
    plant = _plant(arm)
    st = plant.reset()
    ctrl.reset(st)
    us = [ctrl.step(st.t, st)]
    for _ in range(3):
        st = plant.advance(us[-1])
        us.append(ctrl.step(st.t, st))
    assert ctrl.failures == 4
    assert all(np.array_equal(u, us[0]) for u in us)
    assert ctrl.failure_log and "Maximum" in ctrl.failure_log[0][1]


def test_nmpc1_failure_holds_the_previous_input(arm):
    ctrl = NMPC1(arm, Circle(), NMPC1Options(), disturbance=paper_disturbance)
    plant = _plant(arm)
    st = plant.reset()
    ctrl.reset(st)
    for _ in range(5):
        u = ctrl.step(st.t, st)
        st = plant.advance(u)
    ctrl._rprop_c.run = lambda *a, **k: (1, 3, float("nan"))     # inject a failing solve
    u_held = ctrl.step(st.t, st)
    np.testing.assert_array_equal(u_held, u)
    assert ctrl.failures == 1


# ------------------------------------------------------------------ registry
def test_registry_lists_valid_names_and_builds(arm):
    with pytest.raises(ValueError, match="nmpc2"):
        make_controller("lqr", arm, Circle())
    assert {"ioc", "pd", "nmpc1", "nmpc2", "acados"} <= set(controller_names())
    pd = make_controller("pd", arm, Circle(), feedforward="none")
    assert isinstance(pd, PDController) and np.allclose(pd.Kp, 30 * np.eye(2))
    assert isinstance(make_controller(NMPC1, arm, Circle(), rprop_iterations=5), NMPC1)
    with pytest.raises(OptionsError):
        make_controller("nmpc2", arm, Circle(), no_such_option=1)


def test_registry_acados_outside_peer_env_names_make_target(arm):
    try:
        import acados  # noqa: F401
        pytest.skip("running inside the acados peer environment")
    except ImportError:
        pass
    with pytest.raises(PeerUnavailableError, match="make bench-peers"):
        make_controller("acados", arm, Circle())


# ------------------------------------------------------------------ experiment (slow)
@pytest.mark.slow
def test_compare_serial_quick_writes_tables_and_figures(tmp_path):
    from sioc.reproduce.comparison import compare_serial
    s = compare_serial(tmp_path, quick=True, plants=("internal",), disturbance_known=(True,), progress=False)
    cfg = s["configs"]["internal_known"]["controllers"]
    assert set(cfg) == {"IOC", "PD+gravity", "PD+ID", "NMPC1", "NMPC2"}
    assert all(c["bound_violations"] == 0 and c["status"] == "completed" for c in cfg.values())
    assert cfg["IOC"]["tracking"]["norm"]["rms_m"] < cfg["PD+gravity"]["tracking"]["norm"]["rms_m"] / 100
    assert (tmp_path / "tables.md").exists() and (tmp_path / "fig3b_inputs_internal_known.png").exists()


@pytest.mark.slow
def test_compare_delta_quick(tmp_path):
    from sioc.reproduce.comparison import compare_delta
    s = compare_delta(tmp_path, quick=True, controllers=("IOC", "NMPC2", "PD+gravity"), progress=False)
    cfg = s["variants"]["translational"]["controllers"]
    assert all(c["bound_violations"] == 0 for c in cfg.values())
    assert cfg["IOC"]["tracking"]["norm"]["rms_m"] < 1e-4
