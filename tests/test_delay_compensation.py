"""Known input delay (IOCOptions.input_delay_steps, issue 12): the scalar loop model against a
direct simulation of its law, the controller's prediction against the plant it predicts, the
linearized arm loop, and closed loops with a delayed plant (sioc.studies.case.PerturbedPlant)."""
from __future__ import annotations

import numpy as np
import pytest

from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.references import Circle, Helix
from sioc.errors import OptionsError
from sioc.experiments.closed_loop import run_closed_loop
from sioc.robots import paper_disturbance
from sioc.integrators import StepOptions
from sioc.plants import InternalPlant
from sioc.studies.case import PerturbedPlant


# --------------------------------------------------------------------------- options
@pytest.mark.parametrize("bad", [-1, 1.5, True, "1", None])
def test_input_delay_steps_is_validated(bad):
    with pytest.raises(OptionsError, match="input_delay_steps"):
        IOCOptions(input_delay_steps=bad)


def test_defaults_are_the_robust_extensions_and_paper_switches_them_off():
    from sioc.controllers.ioc import PAPER_METHOD, ROBUST_METHOD
    d = IOCOptions()
    assert d == IOCOptions.robust()
    assert all(getattr(d, k) == v for k, v in ROBUST_METHOD.items())
    p = IOCOptions.paper(Q_hat=3e12)
    assert all(getattr(p, k) == v for k, v in PAPER_METHOD.items()) and p.Q_hat == 3e12
    assert d.input_delay_steps == 0 and p.input_delay_steps == 0


# --------------------------------------------------------------------------- scalar model
def _scalar_step(z, *, gain, c, Qv, Qd, S, delay, comp, Qa=0.0):
    """One step of the scalar loop written from the cost (module docstring of
    sioc.analysis.closed_loop), independently of the matrix: z = (y, w, u_1, ..., u_D)."""
    b = 1.0
    y, w, hist = z[0], z[1], list(z[2:])
    yh, wh = y, w
    if comp:
        for j in range(delay, 0, -1):        # the model (c = 1) with the pending inputs, oldest first
            uj = hist[j - 1]
            yh, wh = yh + wh + b * uj, wh + 2 * b * uj
    Q = gain
    # d/du [Q (yh + wh + b u)^2 + Qv' (wh + b u)^2 + Qd' (wh + 2 b u)^2 + Qa' (yh + 2 wh + 3 b u)^2
    #       + u^2 + S' (u - u_1)^2] = 0
    Qv_, Qd_, S_, Qa_ = Qv * Q, Qd * Q, S * gain, Qa * Q
    u = -(Q * b * (yh + wh) + Qv_ * b * wh + 2 * Qd_ * b * wh + 3 * Qa_ * b * (yh + 2 * wh) - S_ * hist[0]) / \
        (Q * b * b + Qv_ * b * b + 4 * Qd_ * b * b + 9 * Qa_ * b * b + 1.0 + S_)
    ua = u if delay == 0 else hist[delay - 1]
    return np.array([y + w + c * b * ua, w + 2 * c * b * ua, u] + hist[:-1])


@pytest.mark.parametrize("delay, comp", [(0, False), (1, False), (1, True), (2, False), (3, True)])
@pytest.mark.parametrize("Qd, S, Qa", [(0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (0.3, 0.2, 0.0), (0.0, 0.0, 1.0),
                                       (0.5, 0.1, 0.2)])
def test_scalar_loop_matrix_is_the_simulated_law(delay, comp, Qd, S, Qa):
    from sioc.analysis.closed_loop import scalar_loop
    rng = np.random.default_rng(delay + 10 * comp)
    for gain, c in ((0.7, 1.0), (1e3, 1 / 0.8), (40.0, 1 / 1.2)):
        A = scalar_loop(gain, c, Qv_ratio=0.1, Qd_ratio=Qd, S_ratio=S, Qa_ratio=Qa, delay=delay, compensated=comp)
        assert A.shape == (2 + max(1, delay),) * 2
        for _ in range(3):
            z = rng.standard_normal(A.shape[0])
            np.testing.assert_allclose(A @ z, _scalar_step(z, gain=gain, c=c, Qv=0.1, Qd=Qd, S=S, delay=delay,
                                                           comp=comp, Qa=Qa), rtol=1e-12, atol=1e-12)


def test_scalar_delay_destabilizes_and_compensation_restores_the_undelayed_poles():
    from sioc.analysis.closed_loop import scalar_loop, scalar_radius
    gains = np.logspace(np.log10(0.5), 6, 25)
    # uncompensated: unstable for every end-point weight and input-rate weight at useful gains
    assert min(scalar_radius(g, 1.0, Qd_ratio=qd, S_ratio=s, delay=1) for g in gains
               for qd in np.linspace(0.0, 8.0, 17) for s in (0.0, 0.1, 1.0)) > 1.0
    assert scalar_radius(1e6, 1.0, delay=1) == pytest.approx(1.874, abs=2e-3)        # paper
    assert scalar_radius(1e6, 1.0, Qd_ratio=0.5, delay=1) == pytest.approx(1.374, abs=2e-3)
    # compensated, exact model: the undelayed poles plus poles at zero (characteristic
    # polynomials, as the repeated zero poles are ill-conditioned eigenvalues)
    for d in (1, 2, 3):
        for g in (0.7, 10.0, 1e4):
            p0 = np.poly(scalar_loop(g, 1.0, Qd_ratio=0.5))                    # degree 3
            pd = np.poly(scalar_loop(g, 1.0, Qd_ratio=0.5, delay=d, compensated=True))
            np.testing.assert_allclose(pd, np.concatenate([p0, np.zeros(d - 1)]), atol=1e-12)
    # with mass errors within +-20 %: stable for one step of delay with Qd (the paper's weights are not)
    worst = max(scalar_radius(g, c, Qd_ratio=0.5, delay=1, compensated=True) for g in np.logspace(0, 6, 13)
                for c in np.linspace(1 / 1.2, 1 / 0.8, 9))
    assert worst < 0.86
    assert scalar_radius(1e6, 1 / 1.2, delay=1, compensated=True) > 1.6       # paper's weights, +20 % mass


# --------------------------------------------------------------------------- the controller
def test_prediction_is_the_state_the_delayed_plant_reaches(arm):
    """Same model in the plant: the state the controller solves from at t_k (predicted d steps
    ahead with the pending inputs and the known disturbance) is the plant's state at t_{k+d}."""
    d = 2
    ctrl = SymplecticIOC(arm, Circle(), IOCOptions(input_delay_steps=d), disturbance=paper_disturbance)
    plant = PerturbedPlant(InternalPlant(arm, StepOptions(eta=0.002, eps=1e-10), disturbance=paper_disturbance),
                           delay_steps=d)
    st = plant.reset()
    ctrl.reset(st)
    predicted, measured = [], []
    t = 0.0
    for k in range(60):
        u = ctrl.step(t, st)
        predicted.append(ctrl._qk.copy())
        measured.append(np.array(st.q))
        st = plant.advance(u)
        t += 0.002
        assert np.all(np.abs(u) <= 50.0)
    err = max(np.abs(predicted[k] - measured[k + d]).max() for k in range(len(predicted) - d))
    assert err < 1e-9
    # the inputs are applied d steps after they are computed (zeros before)
    np.testing.assert_array_equal(np.array(plant.applied[:d]), 0.0)


def _delayed_run(cm, ref, opts, T, *, delay, dist=None):
    inner = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10), disturbance=dist)
    plant = PerturbedPlant(inner, delay_steps=delay)
    ctrl = SymplecticIOC(cm, ref, opts, disturbance=dist)
    res = run_closed_loop(ctrl, plant, T, disturbance=dist, raise_on_failure=False)
    from sioc.integrators.simulate import outputs
    qt = np.asarray(plant.true_q[:len(res.t)])
    err = np.linalg.norm(outputs(plant.model, qt) - res.y_ref[:len(qt)], axis=1)
    return res, err


def _rms_last(res, err, window):
    w = res.t[:len(err)] > res.t[-1] - window
    return float(np.sqrt(np.mean(err[w] ** 2)))


def _check_delay_runs(cm, ref, opts, T, dist=None):
    """No delay, a one-step delay the controller ignores, and the same delay compensated: the
    uncompensated loop fails or tracks far worse (measured: 75x on the arm, 8000x on the delta);
    with an exact model the compensated loop is the undelayed one shifted by a step, so its
    error equals the undelayed error (to the Newton tolerances)."""
    base, e0 = _delayed_run(cm, ref, IOCOptions(**opts), T, delay=0, dist=dist)
    off, e1 = _delayed_run(cm, ref, IOCOptions(**opts), T, delay=1, dist=dist)
    on, e2 = _delayed_run(cm, ref, IOCOptions(**opts, input_delay_steps=1), T, delay=1, dist=dist)
    rms0, rms2 = _rms_last(base, e0, 0.4), _rms_last(on, e2, 0.4)
    assert base.status == "completed" and on.status == "completed"
    assert off.status != "completed" or _rms_last(off, e1, 0.4) > 30 * rms0, (_rms_last(off, e1, 0.4), rms0)
    assert rms2 == pytest.approx(rms0, rel=1e-6)


def test_serial_arm_one_step_delay_fails_without_and_tracks_with_compensation(arm):
    _check_delay_runs(arm, Circle(), {}, 2.0, paper_disturbance)


def test_delta_one_step_delay_fails_without_and_tracks_with_compensation(delta_tr):
    _check_delay_runs(delta_tr, Helix(), dict(Q_hat=1e13, u_min=-200.0, u_max=200.0), 1.5)


@pytest.mark.slow      # ~25 s on the slow VM; CI runs it in make test-slow
def test_arm_linearization_with_delay_compensation(arm):
    from sioc.analysis.closed_loop import arm_loop_jacobian
    from sioc.compiled import compile_model
    from sioc.robots import serial_arm
    cm = compile_model(serial_arm(disturbances=False))
    light = compile_model(serial_arm(disturbances=False, mass=1.6))        # -20 %
    for plant in (cm, light):
        off = arm_loop_jacobian(cm, plant, IOCOptions.robust(Q_hat=1e13), Circle(), 2.0, delay=1)
        on = arm_loop_jacobian(cm, plant, IOCOptions.robust(Q_hat=1e13), Circle(), 2.0, delay=1, compensated=True)
        assert off.radius > 1.0 and on.radius < 1.0, (off.radius, on.radius)


def test_study_case_options_for_method_and_delay_compensation():
    from sioc.studies import CaseParams, StudySpecError
    from sioc.studies.case import _controller, compiled_model
    cm = compiled_model("serial_arm")
    c = _controller(CaseParams(ioc_method="paper", compensate_delay=True, delay_steps=1, Qv_hat=3e7), cm,
                    Circle(), paper_disturbance)
    assert c.options.Qd_hat == 0.0 and c.options.soft_start == 0.0 and c.options.Qv_hat == 3e7
    assert c.options.input_delay_steps == 1
    c = _controller(CaseParams(delay_steps=1), cm, Circle(), paper_disturbance)
    assert c.options == IOCOptions(Q_hat=1e12, R_hat=1.0, u_min=-50.0, u_max=50.0, eta=0.002)
    with pytest.raises(StudySpecError, match="ioc_method"):
        CaseParams(controller="pd", ioc_method="paper")
    with pytest.raises(StudySpecError, match="compensate_delay"):
        CaseParams(controller="nmpc1", compensate_delay=True)
    with pytest.raises(StudySpecError, match="ioc_method"):
        CaseParams(ioc_method="fancy")     # "default", "robust" and "paper" only


def test_controller_velocities_from_momenta_match_the_simulator(arm, delta_tr):
    """The controller's one-state KKT solve (used by the end-point term and the delay
    prediction) equals sioc.integrators.simulate.velocities_from_momenta."""
    from sioc.compiled import consistent_initial_state
    from sioc.integrators.simulate import velocities_from_momenta
    rng = np.random.default_rng(0)
    for cm, ref in ((arm, Circle()), (delta_tr, Helix())):
        ctrl = SymplecticIOC(cm, ref, IOCOptions(u_min=-200.0, u_max=200.0))
        st = consistent_initial_state(cm)
        p = np.array(cm.mass_matrix(st.q)) @ st.qdot + rng.standard_normal(cm.sizes.n)
        ref_qd = velocities_from_momenta(cm, st.q[None], p[None], 0.3)[0]
        np.testing.assert_allclose(ctrl._velocities(st.q, p, 0.3), ref_qd, rtol=1e-12, atol=1e-12)
