"""Exact Jacobian of the IOC fixed-point map psi (Remark 2, eqs 52-53) against central
finite differences of the C core's psi, at points where those are accurate."""
import numpy as np
import pytest

from sioc.compiled import compile_model
from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.references import Circle
from sioc.integrators import StepOptions
from sioc.plants.internal import InternalPlant
from sioc.robots import paper_disturbance, serial_arm


@pytest.fixture(scope="module")
def arm():
    return compile_model(serial_arm())


def _run(cm, steps, **opts):
    ctrl = SymplecticIOC(cm, Circle(), IOCOptions.paper(**opts), disturbance=paper_disturbance)
    plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10), disturbance=paper_disturbance)
    st = plant.reset()
    ctrl.reset(plant.initial)
    t = 0.0
    for _ in range(steps):
        u = ctrl.step(t, st)
        st = plant.advance(u)
        t += 0.002
    return ctrl, t - 0.002, u


def _richardson(ctrl, t, h):
    J1 = ctrl.psi_jacobian(t, exact=False, rel_step=2 * h)
    J2 = ctrl.psi_jacobian(t, exact=False, rel_step=h)
    return (4 * J2 - J1) / 3


@pytest.mark.parametrize("steps, opts", [
    (600, {}),                                   # one input saturated: rho ~ 1e-2
    (400, {"Q_hat": 1e10}),                      # unsaturated, low gain
    (600, {"S_hat": 1e-3, "Qv_hat": 1e5}),      # with the extensions
    (150, {"Q_hat": 1e10, "Qd_hat": None, "soft_start": 1.0}),  # the IOCOptions defaults, low gain
    (300, {"Q_hat": 1e10, "Qd_hat": None, "Qa_hat": 1e10}),  # look-ahead term, one input saturated
])
def test_exact_psi_matches_finite_differences(arm, steps, opts):
    ctrl, t, u = _run(arm, steps, **opts)
    Je = ctrl.psi_jacobian(t)
    Jf = _richardson(ctrl, t, 2e-4)
    scale = np.abs(Je).max()
    assert np.abs(Jf - Je).max() <= 1e-6 * scale
    rho_e = ctrl.psi_spectral_radius(t)
    rho_f = float(np.abs(np.linalg.eigvals(Jf)).max())
    assert rho_e > 1e-4                          # a well-conditioned radius, FD are accurate here
    assert abs(rho_e - rho_f) <= 1e-3 * rho_f


def test_exact_psi_on_saturated_step_sees_frozen_inputs(arm):
    """Both inputs at their bounds: u does not depend on x, psi is the plain Newton map,
    whose Jacobian vanishes at the converged solution (quadratic convergence)."""
    ctrl, t, u = _run(arm, 11)   # the paper's method saturates both inputs at the start
    assert np.all(np.abs(u) == 50.0)
    assert ctrl.psi_spectral_radius(t) < 1e-8
    # the finite-difference estimate at the old default step is off by orders of magnitude
    assert ctrl.psi_spectral_radius(t, exact=False, rel_step=1e-8) > 100 * ctrl.psi_spectral_radius(t)
