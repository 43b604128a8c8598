"""Robustness extensions of the IOC (issue 12): the input-rate weight S in the one-step QP
against BVLS, and closed-loop targets (chatter, start-up, model error)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from sioc.compiled import consistent_initial_state
from sioc.controllers.base import PlantState
from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.references import Circle
from sioc.errors import OptionsError
from sioc.experiments.closed_loop import run_closed_loop
from sioc.robots import paper_disturbance
from sioc.integrators import StepOptions
from sioc.integrators.symplectic import StepStatus
from sioc.plants import InternalPlant


def _psd_sqrt(A):
    w, V = np.linalg.eigh(0.5 * (A + A.T))
    return (V * np.sqrt(np.clip(w, 0.0, None))).T


def _bvls_with_rate(dbg, cm, S, u_prev):
    """u of eq (37) + velocity term + |u - u_prev|^2_S by BVLS on the stacked least squares."""
    Qhat = dbg.Q - dbg.Qv
    dk = np.array(cm.output(dbg.q_k)).ravel() - dbg.y_ref_k
    Rhat = dbg.R - S
    SQ, SV, SR, SS = _psd_sqrt(Qhat), _psd_sqrt(dbg.Qv), _psd_sqrt(Rhat), _psd_sqrt(S)
    A = np.vstack([SQ @ dbg.zeta2, SV @ dbg.zeta2, SR, SS])
    b = np.concatenate([SQ @ dbg.e, SV @ (dbg.e - dk), np.zeros(len(Rhat)), SS @ u_prev])
    sol = lsq_linear(A, b, bounds=(dbg.u_min, dbg.u_max), method="bvls", tol=1e-15, max_iter=2000)
    assert sol.success
    np.testing.assert_allclose(A.T @ A, dbg.H, rtol=1e-9, atol=1e-12 * np.abs(dbg.H).max())
    np.testing.assert_allclose(A.T @ b, dbg.g, rtol=1e-9, atol=1e-9 * np.abs(dbg.g).max())
    return sol.x


@pytest.fixture(scope="module")
def arm_run(arm):
    opts = IOCOptions.paper()
    ctrl = SymplecticIOC(arm, Circle(), opts, disturbance=paper_disturbance)
    plant = InternalPlant(arm, StepOptions(eta=0.002, eps=1e-10), disturbance=paper_disturbance)
    res = run_closed_loop(ctrl, plant, 3.6, disturbance=paper_disturbance)   # saturated until ~3 s
    assert res.status == "completed"
    return res


@pytest.mark.parametrize("S", [1e-3, 1e-1, [[2e-2, 5e-3], [5e-3, 1e-2]]])
@pytest.mark.parametrize("extra", [{"Qv_hat": 0.0, "Qd_hat": 0.0}, {"Qv_hat": 3e7, "Qd_hat": 0.0},
                                   {"Qv_hat": 0.0}, {"Qv_hat": 3e7, "Qd_hat": [[4e6, 1e5], [1e5, 1e6]]}])
def test_qp_with_input_rate_weight_equals_bvls(arm, arm_run, S, extra):
    """Also with the end-point velocity term (default Qd = 0.5 eta^2 Q_hat, and a full matrix),
    which reaches the core as one combined velocity weight and target."""
    res = arm_run
    opts = IOCOptions(S_hat=S, **extra)
    ctrl = SymplecticIOC(arm, Circle(), opts, disturbance=paper_disturbance)
    ctrl.reset(consistent_initial_state(arm))
    Sm = ctrl.S
    rng = np.random.default_rng(3)
    active = free = 0
    for k in list(range(0, 40, 4)) + list(range(200, len(res.t) - 1, 150)):
        st = PlantState(res.t[k], res.q[k], np.zeros(arm.sizes.n), res.p[k])
        u_prev = res.u[k] + rng.normal(scale=5.0, size=2)
        dbg = ctrl.debug_qp(res.t[k], st, u_prev=u_prev)
        assert dbg.status is StepStatus.OK
        np.testing.assert_allclose(dbg.gS, Sm @ u_prev, rtol=1e-15)
        u_ref = _bvls_with_rate(dbg, arm, Sm, u_prev)
        assert np.abs(dbg.u - u_ref).max() <= 1e-9 * 50.0, (dbg.method, dbg.u, u_ref)
        assert dbg.method == "unconstrained" or dbg.lcp_rows == 4    # the LCP keeps its size
        hit = np.any(dbg.u == dbg.u_min) or np.any(dbg.u == dbg.u_max)
        active += hit; free += not hit
    assert active > 0 and free > 0


def test_input_rate_weight_is_off_by_default_and_checked(arm):
    ctrl = SymplecticIOC(arm, Circle(), IOCOptions())
    assert not np.any(ctrl.S)
    with pytest.raises(OptionsError, match="S_hat"):
        SymplecticIOC(arm, Circle(), IOCOptions(S_hat=-1.0))
    with pytest.raises(OptionsError, match="S_hat"):
        IOCOptions(S_hat=float("nan"))


def test_endpoint_velocity_term_equals_its_definition_by_bvls(arm, arm_run):
    """The QP with Qv, Qd and S against BVLS on the cost written from its definition:
    Q|y1 - y~1|^2 + Qv|(y1 - y_k - (y~1 - y~_k))/eta|^2 + Qd|2 (y1 - y_k)/eta - ydot_k - ydot~1|^2
    + R|u|^2 + S|u - u_prev|^2 with y1 = zeta1 - zeta2 u."""
    from sioc.integrators.simulate import velocities_from_momenta
    res = arm_run
    eta, Qh, Qv, Qd, S = 0.002, 1e12, 3e7, 2e6, 1e-2
    ctrl = SymplecticIOC(arm, Circle(), IOCOptions.robust(Q_hat=Qh, Qv_hat=Qv, Qd_hat=Qd, S_hat=S, soft_start=0.0),
                         disturbance=paper_disturbance)
    ctrl.reset(consistent_initial_state(arm))
    ref = Circle()
    checked = 0
    for k in list(range(0, 40, 6)) + list(range(300, len(res.t) - 1, 200)):
        t = res.t[k]
        st = PlantState(t, res.q[k], np.zeros(arm.sizes.n), res.p[k])
        u_prev = res.u[k] + 1.0
        dbg = ctrl.debug_qp(t, st, u_prev=u_prev)
        qd = velocities_from_momenta(arm, res.q[k][None], res.p[k][None], t)[0]
        yk = np.array(arm.output(res.q[k])).ravel()
        ydk = np.array(arm.output_jacobian(res.q[k])) @ qd
        yd1 = (ref(t + eta + 1e-5) - ref(t + eta - 1e-5)) / 2e-5
        y1_0 = dbg.e + dbg.y_ref                          # zeta1: y1 = zeta1 - zeta2 u
        Z = dbg.zeta2
        rows = [np.sqrt(Qh) * Z, np.sqrt(Qv) / eta * Z, np.sqrt(Qd) * 2 / eta * Z, np.eye(2), np.sqrt(S) * np.eye(2)]
        rhs = [np.sqrt(Qh) * (y1_0 - dbg.y_ref),
               np.sqrt(Qv) / eta * (y1_0 - yk - (dbg.y_ref - ref(t))),
               np.sqrt(Qd) * (2 * (y1_0 - yk) / eta - ydk - yd1),
               np.zeros(2), np.sqrt(S) * u_prev]
        A, b = np.vstack(rows), np.concatenate(rhs)
        sol = lsq_linear(A, b, bounds=(dbg.u_min, dbg.u_max), method="bvls", tol=1e-15, max_iter=2000)
        assert sol.success
        np.testing.assert_allclose(A.T @ A, dbg.H, rtol=1e-9)
        np.testing.assert_allclose(A.T @ b, dbg.g, rtol=1e-6, atol=1e-6 * np.abs(dbg.g).max())
        assert np.abs(dbg.u - sol.x).max() <= 1e-6 * 50.0
        checked += 1
    assert checked > 5


def test_lookahead_term_equals_its_definition_by_bvls(arm, arm_run):
    """The QP with the look-ahead output term (and Qd) against BVLS on the cost written from its
    definition: Q|y1 - y~1|^2 + Qd|2 (y1 - y_k)/eta - ydot_k - ydot~1|^2
    + Qa|3 y1 - 2 y_k - eta ydot_k - y~(t_k + 2 eta)|^2 + R|u|^2, y1 = zeta1 - zeta2 u."""
    from sioc.integrators.simulate import velocities_from_momenta
    res = arm_run
    eta, Qh, Qd, Qa = 0.002, 1e12, 2e6, 5e11
    ctrl = SymplecticIOC(arm, Circle(), IOCOptions(Q_hat=Qh, Qd_hat=Qd, Qa_hat=Qa, soft_start=0.0),
                         disturbance=paper_disturbance)
    ctrl.reset(consistent_initial_state(arm))
    ref = Circle()
    checked = active = 0
    for k in list(range(0, 40, 6)) + list(range(300, len(res.t) - 1, 200)):
        t = res.t[k]
        st = PlantState(t, res.q[k], np.zeros(arm.sizes.n), res.p[k])
        dbg = ctrl.debug_qp(t, st)
        qd = velocities_from_momenta(arm, res.q[k][None], res.p[k][None], t)[0]
        yk = np.array(arm.output(res.q[k])).ravel()
        ydk = np.array(arm.output_jacobian(res.q[k])) @ qd
        yd1 = (ref(t + eta + 1e-5) - ref(t + eta - 1e-5)) / 2e-5
        y1_0 = dbg.e + dbg.y_ref                          # zeta1: y1 = zeta1 - zeta2 u
        Z = dbg.zeta2
        rows = [np.sqrt(Qh) * Z, np.sqrt(Qd) * 2 / eta * Z, np.sqrt(Qa) * 3 * Z, np.eye(2)]
        rhs = [np.sqrt(Qh) * (y1_0 - dbg.y_ref),
               np.sqrt(Qd) * (2 * (y1_0 - yk) / eta - ydk - yd1),
               np.sqrt(Qa) * (3 * y1_0 - 2 * yk - eta * ydk - ref(t + 2 * eta)),
               np.zeros(2)]
        A, b = np.vstack(rows), np.concatenate(rhs)
        sol = lsq_linear(A, b, bounds=(dbg.u_min, dbg.u_max), method="bvls", tol=1e-15, max_iter=2000)
        assert sol.success
        np.testing.assert_allclose(A.T @ A, dbg.H, rtol=1e-9)
        np.testing.assert_allclose(A.T @ b, dbg.g, rtol=1e-6, atol=1e-6 * np.abs(dbg.g).max())
        assert np.abs(dbg.u - sol.x).max() <= 1e-6 * 50.0
        active += bool(np.any(np.abs(dbg.u) == 50.0))
        checked += 1
    assert checked > 5 and active > 0
    with pytest.raises(OptionsError, match="Qa_hat"):
        SymplecticIOC(arm, Circle(), IOCOptions(Qa_hat=-1.0))


# --------------------------------------------------------------------------- linearized loop
def test_scalar_loop_has_the_minus_one_mode_and_qd_damps_it():
    from sioc.analysis.closed_loop import scalar_loop, scalar_radius
    # high gain, exact model: poles of z^2 + z = 0 (deadbeat position, velocity flips sign)
    ev = np.sort(np.linalg.eigvals(scalar_loop(1e8, 1.0)).real)
    assert abs(ev[0] + 1.0) < 1e-6
    for c in (1 / 0.9, 1 / 0.8):          # lighter plant: z^2 - (2 - 3c) z + (1 - c) = 0
        roots = np.roots([1.0, -(2 - 3 * c), 1 - c])
        assert abs(scalar_radius(1e8, c) - np.abs(roots).max()) < 1e-6
        assert scalar_radius(1e8, c) > 1.0
    worst = max(scalar_radius(g, c, Qd_ratio=0.5) for g in np.logspace(0, 6, 13)
                for c in np.linspace(1 / 1.2, 1 / 0.8, 9))
    assert worst < 0.62


# 22-27 s of a cold default suite (CI, 2026-12-24; two arm models of its own): slow suite
@pytest.mark.slow
def test_arm_linearization_agrees_with_the_scalar_model(arm):
    from sioc.analysis.closed_loop import arm_loop_jacobian, scalar_radius
    from sioc.compiled import compile_model
    from sioc.robots import serial_arm
    cm = compile_model(serial_arm(disturbances=False))
    light = compile_model(serial_arm(disturbances=False, mass=1.8))
    paper = arm_loop_jacobian(cm, light, IOCOptions.paper(Q_hat=1e13), Circle(), 2.0)
    new = arm_loop_jacobian(cm, light, IOCOptions.robust(Q_hat=1e13), Circle(), 2.0)
    assert abs(paper.radius - scalar_radius(1e6, 1 / 0.9)) < 0.1 and paper.radius > 1.3
    assert new.radius < 0.5


# --------------------------------------------------------------------------- closed-loop targets
def _metrics(res, bound=50.0, t0=1.0):
    u, t = res.u[1:], res.t[1:]
    sel = t > t0
    d2 = np.diff(u[sel], 2, axis=0)
    err = np.linalg.norm(res.error, axis=1)
    return (float(np.sqrt((d2 ** 2).sum(1).mean())), int(np.sum(np.any(np.abs(u[sel]) >= bound, axis=1))),
            float(np.sqrt((err[res.t > res.t[-1] - 0.5] ** 2).mean())), float(err[res.t > t0].max()))


@pytest.mark.parametrize("Q", [1e10, 1e14])
def test_defaults_remove_start_up_chatter_on_the_serial_arm(arm, Q):
    def go(opts):
        ctrl = SymplecticIOC(arm, Circle(), opts, disturbance=paper_disturbance)
        plant = InternalPlant(arm, StepOptions(eta=0.002, eps=1e-10), disturbance=paper_disturbance)
        return _metrics(run_closed_loop(ctrl, plant, 2.5, disturbance=paper_disturbance))
    chat_p, sat_p, rms_p, _ = go(IOCOptions.paper(Q_hat=Q))
    chat, sat, rms, _ = go(IOCOptions(Q_hat=Q))               # the defaults
    assert chat_p > 0.5 and sat_p > 100          # the paper's law still relays after 1 s
    assert chat <= 1e-2 and sat == 0
    assert rms <= 2 * rms_p


def test_first_input_from_on_path_start_is_below_the_path_peak(arm):
    from sioc.analysis.closed_loop import path_state
    q, qd = path_state(arm, Circle(), 0.0)
    init = consistent_initial_state(arm, q, qd, 0.0)
    ctrl = SymplecticIOC(arm, Circle(), IOCOptions(Q_hat=1e13), disturbance=paper_disturbance)
    plant = InternalPlant(arm, StepOptions(eta=0.002, eps=1e-10), disturbance=paper_disturbance,
                          initial_state=init)
    res = run_closed_loop(ctrl, plant, 0.1, disturbance=paper_disturbance)
    from sioc.reproduce.serial import circle_inverse_dynamics
    peak = np.abs(circle_inverse_dynamics(np.linspace(0.0, 2 * np.pi, 2001))).max()   # one period
    assert np.abs(res.u[1]).max() <= 1.05 * peak
    # and close to the path's own torque (closed-form inverse dynamics; the rest is the O(eta)
    # difference between the continuous momentum M qdot of the start and the discrete one)
    assert np.abs(res.u[1] - circle_inverse_dynamics(0.001)).max() < 0.1 * peak


def test_mujoco_lighter_arm_tracks_without_saturation(arm):
    from sioc.plants.mujoco_plant import MujocoPlant
    plant = MujocoPlant(arm, disturbance=paper_disturbance, u_bound=50.0, mass_scale=0.8)
    for opts, ok in ((IOCOptions.paper(Q_hat=1e13), False), (IOCOptions(Q_hat=1e13), True)):
        ctrl = SymplecticIOC(arm, Circle(), opts, disturbance=paper_disturbance)
        chat, sat, rms, emax = _metrics(run_closed_loop(ctrl, plant, 2.0, disturbance=paper_disturbance))
        assert (sat == 0 and emax <= 1e-4) is ok, (sat, emax)
