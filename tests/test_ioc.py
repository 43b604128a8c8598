"""The symplectic IOC controller: bounds, options, measured states, failure paths, stability."""
import numpy as np
import pytest

from sioc.controllers.base import PlantState
from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.references import Circle, Helix, RandomPath, make_reference
from sioc.errors import ConvergenceError, MeasurementError, OptionsError, ShapeError
from sioc.experiments.closed_loop import run_closed_loop
from sioc.experiments.metrics import tracking_stats
from sioc.reproduce.serial import circle_inverse_dynamics, run_ioc
from sioc.robots import paper_disturbance
from sioc.integrators import StepOptions
from sioc.plants import InternalPlant


@pytest.fixture(scope="module")
def circle_run(arm):
    return run_ioc(arm, Circle(), t_final=5.0, spectral_radius_every=50)


def test_circle_tracking_bounds_and_spectral_radius(circle_run):
    res = circle_run
    assert res.status == "completed"
    ts = tracking_stats(res, 4.0, 5.0)
    # Q/R = 1e12: the error is set by the weight ratio (1.4e-5 m / 2.7e-5 m over 4-20 s)
    assert ts["X"]["rms_m"] < 3e-5 and ts["Y"]["rms_m"] < 5e-5
    assert np.all(np.abs(res.u) <= 50.0)        # bounds hold exactly, start-up included
    assert res.bound_violations.sum() == 0
    assert np.max(np.abs(res.u[1:100])) == 50.0  # the start-up saturates (greedy one-step law)
    rho = res.spectral_radius[np.isfinite(res.spectral_radius) & (res.t > 3)]
    assert rho.size > 10 and np.all(rho < 1.0)   # Remark 2: fixed points locally stable
    assert np.nanmax(res.phi_max) < 1e-9


def test_steady_torques_match_closed_form_inverse_dynamics(circle_run):
    res = circle_run
    w = res.t >= 4.0
    inv = circle_inverse_dynamics(res.t[w] - 0.001)
    # the tracking error of ~3e-5 m moves the torques by ~1e-3 N m
    assert np.abs(res.u[w] - inv).max() < 5e-3


def test_error_scales_with_weight_ratio(arm):
    r12 = run_ioc(arm, Circle(), t_final=4.5, Q_hat=1e12)
    r13 = run_ioc(arm, Circle(), t_final=4.5, Q_hat=1e13)
    e12 = tracking_stats(r12, 4.0, 4.5)["norm"]["rms_m"]
    e13 = tracking_stats(r13, 4.0, 4.5)["norm"]["rms_m"]
    assert 8 < e12 / e13 < 12


def test_tight_bound_is_held_while_saturated(arm):
    res = run_ioc(arm, Circle(), t_final=3.0, bound=15.0)
    assert res.status == "completed"
    assert np.all(np.abs(res.u) <= 15.0)
    sat = (np.abs(res.u[1:]) == 15.0).any(axis=1)
    assert sat.mean() > 0.5                      # long saturated stretches, held exactly


def test_asymmetric_bounds_exact(arm):
    opts = IOCOptions(u_min=[-5.0, -40.0], u_max=[35.0, 2.0])
    ctrl = SymplecticIOC(arm, Circle(), opts, disturbance=paper_disturbance)
    plant = InternalPlant(arm, StepOptions(eps=1e-10), disturbance=paper_disturbance)
    res = run_closed_loop(ctrl, plant, 2.0)
    assert res.status == "completed"
    assert np.all(res.u[1:, 0] >= -5.0) and np.all(res.u[1:, 0] <= 35.0)
    assert np.all(res.u[1:, 1] >= -40.0) and np.all(res.u[1:, 1] <= 2.0)
    assert np.any(res.u[1:, 1] == 2.0) and np.any(res.u[1:, 0] == -5.0)


def test_step_api_projects_slightly_off_measurements(arm):
    from sioc.compiled import consistent_initial_state
    st = consistent_initial_state(arm)
    c1 = SymplecticIOC(arm, Circle(), IOCOptions(), disturbance=paper_disturbance)
    c2 = SymplecticIOC(arm, Circle(), IOCOptions(), disturbance=paper_disturbance)
    c1.reset(st); c2.reset(st)
    u_exact = c1.step(0.0, PlantState(0.0, st.q, st.qdot))
    rng = np.random.default_rng(1)
    noisy = st.q + 1e-6 * rng.standard_normal(st.q.size)
    u_noisy = c2.step(0.0, PlantState(0.0, noisy, st.qdot))
    assert c2.projections == 1
    assert np.all(np.abs(u_noisy) <= 50.0)
    assert np.allclose(u_noisy, u_exact, atol=1.0)


@pytest.mark.parametrize("bad", [
    dict(u_min=10.0, u_max=-10.0),
    dict(u_min=[0.0, 1.0], u_max=[1.0, 0.0]),
    dict(eps=0.0), dict(eta=-0.002), dict(max_iter=0), dict(variant="euler"),
    dict(Q_hat=float("nan")), dict(u_min=float("nan")),
])
def test_invalid_options_rejected(bad):
    with pytest.raises(OptionsError):
        IOCOptions(**bad)


@pytest.mark.parametrize("bad, match", [
    (dict(Q_hat=[[1.0, 2.0], [0.0, 1.0]]), "symmetric"),
    (dict(Q_hat=-1.0), "semidefinite"),
    (dict(R_hat=0.0), "positive definite"),
    (dict(R_hat=np.eye(3)), "R_hat"),
    (dict(u_min=[-1.0, -1.0, -1.0]), "u_min"),
])
def test_options_checked_against_model(arm, bad, match):
    with pytest.raises(OptionsError, match=match):
        SymplecticIOC(arm, Circle(), IOCOptions(**bad))


def test_reference_shape_and_nan_rejected(arm):
    with pytest.raises(ShapeError, match="size 3"):
        SymplecticIOC(arm, Helix(), IOCOptions())
    ref = make_reference(lambda t: np.array([np.nan, 1.0]), 2)
    with pytest.raises(ShapeError, match="non-finite"):
        ref(0.0)
    with pytest.raises(OptionsError, match="valid"):
        make_reference("square")


def test_measured_state_errors(arm):
    from sioc.compiled import consistent_initial_state
    st = consistent_initial_state(arm)
    ctrl = SymplecticIOC(arm, Circle(), IOCOptions())
    ctrl.reset(st)
    q = st.q.copy(); q[3] = np.nan
    with pytest.raises(MeasurementError, match="non-finite"):
        ctrl.step(0.0, PlantState(0.0, q, st.qdot))
    with pytest.raises(MeasurementError, match="shape"):
        ctrl.step(0.0, PlantState(0.0, st.q[:5], st.qdot))
    qd = st.qdot.copy(); qd[0] = np.inf
    with pytest.raises(MeasurementError, match="qdot"):
        ctrl.step(0.0, PlantState(0.0, st.q, qd))
    far = st.q.copy(); far[:3] += 50.0; far[3:7] = [0.0, 0.0, 0.0, 0.0]
    with pytest.raises(MeasurementError, match="projected"):
        ctrl.step(0.0, PlantState(0.0, far, st.qdot))


def test_newton_failure_stops_loop_with_partial_result(arm):
    # an iteration cap of 1 cannot meet eps = 1e-7: the controller raises, the loop keeps the prefix
    ctrl = SymplecticIOC(arm, Circle(), IOCOptions(max_iter=1), disturbance=paper_disturbance)
    plant = InternalPlant(arm, StepOptions(eps=1e-10), disturbance=paper_disturbance)
    res = run_closed_loop(ctrl, plant, 1.0)
    assert res.status == "failed"
    assert "ConvergenceError" in res.message and "IOC step 0" in res.message
    assert len(res.t) == 1
    with pytest.raises(ConvergenceError) as info:
        ctrl.reset(plant.initial)
        ctrl.step(0.0, plant.reset())
    assert info.value.step == 0 and info.value.time == pytest.approx(0.002)
    assert np.isfinite(info.value.residual)


def test_random_path_reference_is_seeded_and_reachable():
    a, b, c = RandomPath(seed=3), RandomPath(seed=3), RandomPath(seed=4)
    t = np.linspace(0, 20, 101)
    ya, yb, yc = a.sample(t), b.sample(t), c.sample(t)
    assert np.array_equal(ya, yb) and not np.allclose(ya, yc)
    assert np.allclose(ya[0], [1.0, 1.0])
    r = np.linalg.norm(a.waypoints, axis=1)
    assert np.all(r <= 1.8 + 1e-12) and np.all(r[1:] >= 0.5 - 1e-12)


def test_random_path_tracked(arm):
    res = run_ioc(arm, RandomPath(seed=0, duration=5.0), t_final=5.0)
    assert res.status == "completed"
    assert tracking_stats(res, 3.0, 5.0)["norm"]["max_abs_m"] < 1e-3
    assert np.all(np.abs(res.u) <= 50.0)


def test_velocity_term_ends_startup_saturation_and_keeps_accuracy(arm):
    """Extension beyond the paper: Qv damps the greedy law; Table I accuracy without
    start-up saturation after 1 s (the paper's weights saturate until ~2.2 s)."""
    from sioc.experiments.metrics import chatter_index
    from sioc.reproduce.serial import TUNED_WEIGHTS, _last_saturated
    res = run_ioc(arm, Circle(), t_final=5.0, **TUNED_WEIGHTS)
    ts = tracking_stats(res, 4.0, 5.0)
    assert ts["X"]["rms_m"] <= 5e-6 and ts["Y"]["rms_m"] <= 1e-5
    assert _last_saturated(res, 50.0) < 1.0
    assert chatter_index(res, 1.0) < 0.05
    paper = run_ioc(arm, Circle(), t_final=3.0)
    assert _last_saturated(paper, 50.0) > 2.0


def test_velocity_weight_validated(arm):
    with pytest.raises(OptionsError, match="Qv_hat"):
        SymplecticIOC(arm, Circle(), IOCOptions(Qv_hat=[[1.0, 2.0], [0.0, 1.0]]))
