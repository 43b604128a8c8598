"""The initial iterate of the IOC iteration (IOCOptions.initial_guess, csrc/core.c).

"paper": x^(0) = x_k (the paper's eq 33); "extrapolate" (the default): q_k plus the previous
converged step's increment when the measured q_k continues it.  The converged steps agree
to the Newton tolerance, with fewer iterations; reset() forgets the previous step; a q_k
that does not continue the previous step falls back to x_k.
"""
import numpy as np
import pytest

from sioc.compiled import compile_model, consistent_initial_state
from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.references import Helix
from sioc.errors import OptionsError
from sioc.experiments.closed_loop import run_closed_loop
from sioc.integrators import StepOptions
from sioc.interfaces import PlantState
from sioc.plants import InternalPlant
from sioc.robots import delta_robot


@pytest.fixture(scope="module")
def delta():
    return compile_model(delta_robot())


def _loop(cm, guess, T=0.6):
    opts = IOCOptions(Q_hat=1e13, R_hat=1.0, u_min=-200, u_max=200, initial_guess=guess)
    ctrl = SymplecticIOC(cm, Helix(), opts)
    res = run_closed_loop(ctrl, InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10)), T)
    return res


def test_options():
    assert IOCOptions().initial_guess == "extrapolate"
    assert IOCOptions.paper().initial_guess == "paper"
    with pytest.raises(OptionsError, match="initial_guess"):
        IOCOptions(initial_guess="previous")


def test_extrapolated_guess_same_loop_fewer_iterations(delta):
    a, b = _loop(delta, "paper"), _loop(delta, "extrapolate")
    assert a.status == b.status == "completed"
    # the same closed loop to the Newton tolerance (eps = 1e-7 relative change of x)
    assert np.abs(a.q - b.q).max() <= 1e-12
    assert np.abs(a.u - b.u).max() <= 1e-8 * np.abs(a.u).max()
    k = len(a.t) // 2
    assert np.median(b.iterations[k:]) < np.median(a.iterations[k:])


def test_reset_forgets_and_a_jump_falls_back(delta):
    """After reset() the first step starts from x_k, as a fresh controller's; a measured q_k
    far from the previous step's q_{k+1} (a jump) starts from x_k too: the same iterates as
    the paper's guess for that step."""
    s0 = consistent_initial_state(delta)
    opts = dict(Q_hat=1e13, R_hat=1.0, u_min=-200, u_max=200)
    ex = SymplecticIOC(delta, Helix(), IOCOptions(initial_guess="extrapolate", **opts))
    pa = SymplecticIOC(delta, Helix(), IOCOptions(initial_guess="paper", **opts))
    st = PlantState(0.0, s0.q, s0.qdot, s0.p)
    for c in (ex, pa):
        c.reset(s0)
    u1, u2 = ex.step(0.0, st), pa.step(0.0, st)     # first step: both from x_k
    assert np.array_equal(u1, u2) and ex.iterations == pa.iterations
    ex.step(0.002, st)                               # the same q_k again: not a continuation
    pa.step(0.002, st)
    assert np.array_equal(ex.prediction[0], pa.prediction[0]) and ex.iterations == pa.iterations
    ex.reset(s0); pa.reset(s0)
    assert np.array_equal(ex.step(0.0, st), pa.step(0.0, st))
