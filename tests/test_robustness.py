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
from sioc.experiments.serial import paper_disturbance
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
    opts = IOCOptions()
    ctrl = SymplecticIOC(arm, Circle(), opts, disturbance=paper_disturbance)
    plant = InternalPlant(arm, StepOptions(eta=0.002, eps=1e-10), disturbance=paper_disturbance)
    res = run_closed_loop(ctrl, plant, 3.6, disturbance=paper_disturbance)   # saturated until ~3 s
    assert res.status == "completed"
    return res


@pytest.mark.parametrize("S", [1e-3, 1e-1, [[2e-2, 5e-3], [5e-3, 1e-2]]])
@pytest.mark.parametrize("Qv", [0.0, 3e7])
def test_qp_with_input_rate_weight_equals_bvls(arm, arm_run, S, Qv):
    res = arm_run
    opts = IOCOptions(S_hat=S, Qv_hat=Qv)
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
