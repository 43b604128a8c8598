"""The posture rows' lagged Hessian (IOCOptions.posture_refresh, sioc_set_posture_rows).

With K > 0 the IOC reuses the posture rows' part of H between refreshes and keeps the QP's
gradient exact, so a converged step meets the exact QP's optimality conditions: the closed
loop equals the exact method's (posture_refresh = 0) to the Newton tolerance, while taking
another path (other last bits).  Checked against the exact iteration of the same core
(sioc_ioc_debug, which never uses the cache) and on the QP's extensions that touch the
same rows (joint limits after the posture rows, the input-rate and velocity terms)."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from sioc.compiled import compile_model, consistent_initial_state
from sioc.controllers.base import PlantState
from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.errors import OptionsError, ShapeError
from sioc.integrators import StepOptions
from sioc.integrators.symplectic import SymplecticStepper
from sioc.robots import spatial_chain

ETA = 0.002


@pytest.fixture(scope="module")
def chain5():
    return compile_model(spatial_chain(5))


def _controller(cm, **kw):
    s0 = consistent_initial_state(cm)
    y0 = np.asarray(cm.output(s0.q), dtype=float).ravel()

    def ref(t):
        return y0 + 0.05 * np.array([np.sin(4 * t), 1 - np.cos(4 * t), 0.5 * np.sin(3 * t)])
    opts = dict(eta=ETA, Q_hat=1e8, R_hat=1.0, u_min=-20.0, u_max=20.0, soft_start=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ctrl = SymplecticIOC(cm, ref, IOCOptions(**{**opts, **kw}))
    ctrl.reset(s0)
    return ctrl, s0


def _loop(cm, steps=60, solver=None, **kw):
    """(u and q per step (steps, m + n), iterations, states, controller); solver: the
    controller's Newton solver (ModelLibrary.set_solver), default sparse"""
    ctrl, s0 = _controller(cm, **kw)
    if solver is not None:
        ctrl.lib.set_solver(ctrl._ws, solver)
    plant = SymplecticStepper(cm, StepOptions(eta=ETA, eps=1e-10))
    q, p, lam = s0.q.copy(), s0.p.copy(), s0.lam.copy()
    rows, its, states = [], [], []
    for k in range(steps):
        t = k * ETA
        st = PlantState(t, q, np.zeros(cm.sizes.n), p)
        u = ctrl.step(t, st).copy()
        its.append(ctrl.iterations)
        states.append((t, st, np.concatenate([ctrl._q1, ctrl._l1]), u))
        r = plant.step(q, p, lam, t, u=u)
        q, lam, p = r.q, r.lam, r.p
        rows.append(np.concatenate([u, q]))
    return np.array(rows), its, states, ctrl


def _compare(lag, exact, m, tol_u):
    du = np.abs(lag[:, :m] - exact[:, :m]).max()
    dq = np.abs(lag[:, m:] - exact[:, m:]).max()
    assert du <= tol_u * np.abs(exact[:, :m]).max(), du
    assert dq <= 1e-14 * max(1.0, np.abs(exact[:, m:]).max()), dq
    assert np.abs(exact[:, :m]).max() > 0.1                 # the inputs are not trivial
    return du, dq


@pytest.mark.parametrize("refresh", [1, 10, 10 ** 6])
def test_lagged_posture_hessian_equals_exact_closed_loop(chain5, refresh):
    """posture_refresh = 1, 10 (the default) and never (only the third and later iterations
    of a step refresh): the same closed loop as the exact method to the Newton tolerance
    (measured |du| <= 2.1e-13 of max |u|, |dq| <= 2.3e-16; checked to 2e-12 and 1e-14), the same iterations, and not the same bits (the
    lagged path is taken)."""
    exact, its0, _, ctrl0 = _loop(chain5, posture_refresh=0)
    lag, its1, _, ctrl1 = _loop(chain5, posture_refresh=refresh)
    m = chain5.sizes.m
    assert ctrl1.sizes.r == 3 + m and ctrl1.posture_joints        # posture rows present
    _compare(lag, exact, m, 2e-12)
    assert its1 == its0
    assert not np.array_equal(lag, exact)


def test_lagged_posture_hessian_with_the_dense_solver(chain5):
    """With the dense partial-pivoting LU in the controller (the path of a fallback), the
    lagged iterations solve the posture gradient's extra right-hand side by the dense
    transposed solve: the same closed loop as the exact method with the same solver to 1e-10
    of max |u| (measured 3.2e-11: this loop amplifies rounding differences from 1e-15 at the
    first steps to ~1e-11 by the tenth - the exact method with the sparse and with the dense
    solver differ by 3.5e-11 - and the lagged path rounds differently)."""
    exact, its0, _, _ = _loop(chain5, steps=30, solver="dense", posture_refresh=0)
    lag, its1, _, _ = _loop(chain5, steps=30, solver="dense", posture_refresh=10)
    _compare(lag, exact, chain5.sizes.m, 1e-10)
    assert its1 == its0 and not np.array_equal(lag, exact)


def test_lagged_step_meets_the_exact_qp(chain5):
    """The fixed-point claim itself: at each converged step's last iterate the exact IOC
    iteration (sioc_ioc_debug, no cache) returns the step's input again - the QP the lagged
    iterations solved has the exact QP's solution - to the Newton tolerance (measured 1.1e-10
    of max |u|, as the exact method's own loop: 1.1e-10)."""
    _, _, states, ctrl = _loop(chain5, steps=30, posture_refresh=10 ** 6)
    worst = 0.0
    for t, st, x, u in states[5:]:
        d = ctrl.debug_qp(t, st, x=x)
        worst = max(worst, np.abs(d.u - u).max() / np.abs(u).max())
    assert worst <= 1e-9, worst


def test_lagged_posture_with_limits_rate_and_velocity_terms(chain5):
    """Joint-limit rows (after the posture rows, exact), the input-rate term (R + S, S u_prev)
    and the velocity term (vd) with a lagged posture Hessian: the exact method's loop
    (measured |du| <= 4.1e-11 of max |u|, |dq| <= 5.9e-16; J1's limit active)."""
    kw = dict(S_hat=1e-3, Qv_hat=1e2,
              joint_limits={"position": {"J1": (-0.001, 0.001), "J3": (-0.002, 0.002)}})
    exact, its0, _, ctrl0 = _loop(chain5, posture_refresh=0, **kw)
    lag, its1, _, ctrl1 = _loop(chain5, posture_refresh=10, **kw)
    m = chain5.sizes.m
    assert ctrl1.sizes.r == 3 + m + 2                              # posture and limit rows
    _compare(lag, exact, m, 1e-10)
    assert its1 == its0 and not np.array_equal(lag, exact)
    theta = np.array([ctrl1.model.output(r[m:]) for r in lag])[:, -2:].reshape(len(lag), -1)
    assert np.abs(theta[:, 0]).max() <= 0.001 + 1e-9                # the limits hold


def test_reset_forgets_the_cached_hessian(chain5):
    """A reset controller repeats a fresh one's loop to the last bit (the cache of the run
    before the reset would otherwise serve its first step)."""
    first, _, _, ctrl = _loop(chain5, steps=20)
    fresh, _, _, _ = _loop(chain5, steps=20)
    assert np.array_equal(first, fresh)
    s0 = consistent_initial_state(chain5)
    ctrl.reset(s0)
    plant = SymplecticStepper(chain5, StepOptions(eta=ETA, eps=1e-10))
    q, p, lam = s0.q.copy(), s0.p.copy(), s0.lam.copy()
    again = []
    for k in range(20):
        t = k * ETA
        u = ctrl.step(t, PlantState(t, q, np.zeros(chain5.sizes.n), p)).copy()
        r = plant.step(q, p, lam, t, u=u)
        q, lam, p = r.q, r.lam, r.p
        again.append(np.concatenate([u, q]))
    assert np.array_equal(np.array(again), fresh)


@pytest.mark.parametrize("bad", [-1, 1.5, True, "10", None])
def test_posture_refresh_rejects_bad_values(bad):
    with pytest.raises(OptionsError, match="posture_refresh"):
        IOCOptions(posture_refresh=bad)


def test_set_posture_rows_rejects_rows_outside_the_outputs(chain5):
    ctrl, _ = _controller(chain5)
    r = ctrl.sizes.r
    for r0, k, refresh in ((-1, 2, 1), (0, r + 1, 1), (r - 1, 2, 1), (0, 2, -1)):
        with pytest.raises(ShapeError, match="posture rows"):
            ctrl.lib.set_posture_rows(ctrl._ws, r0, k, refresh)
