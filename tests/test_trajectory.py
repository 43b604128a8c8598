"""Open-loop trajectories of the serial arm: symplectic scheme vs a joint-space ODE.

The reference is ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-10, atol 1e-12) on
the Pinocchio-ABA joint-space ODE of the same arm (``_arm_reference``); its dense
output is compared with the tip P_r of every step of ``sioc.integrators.simulate``.

Newton tolerance.  The convergence test (51) on the relative change of
x = (q, lambda) has a round-off floor that grows like 1/eta^2: q_{k+1} is only
known to ~1 ulp, which perturbs v~ = (q_{k+1} - q_k)/eta by ulp/eta and, through
the constraint block scaled by eta/2, lambda by ~ M ulp / eta^2 (measured: the
last relative change stalls at ~3e-12 for eta = 4e-3, ~1e-10 for 1e-3, ~8e-9
for 1e-4).  eps = 1e-12 is therefore unreachable for eta <= 4e-3 (Newton cycles
at the floor until max_iter; see ``test_tight_eps_reachable``).  The accuracy
tests use the tightest tolerance that is safely above that floor,
``newton_eps(eta) = min(1e-7, 3e-14 / eta^2)``; Newton converges quadratically,
so the tip changes by < 4e-12 m against eps = 1e-7 - far below the targets.
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from _arm_reference import (THETA0, arm_state_from_joints, joint_ode, joint_torques,
                            pinocchio_arm, tip_from_joints)
from sioc.compiled import consistent_initial_state
from sioc.errors import ConvergenceError
from sioc.integrators import StepOptions, simulate

VARIANTS = ["midpoint", "start"]
ORDER_ETAS = (4e-3, 2e-3, 1e-3, 5e-4)
U_CONST = np.array([3.0, -1.0])


def newton_eps(eta: float) -> float:
    """Tightest safe tolerance of test (51) at step eta (see module docstring)."""
    return min(1e-7, 3e-14 / eta ** 2)


def sigma_paper(t):
    """Disturbance of eq (55)."""
    return np.array([np.sin(t), 1.0 - np.cos(t)])


@pytest.fixture(scope="module")
def start_state(arm):
    q, qd = arm_state_from_joints(arm, THETA0, [0.0, 0.0])
    assert np.abs(np.array(arm.constraints(q, 0.0))).max() < 1e-12
    return consistent_initial_state(arm, q, qd)


def _reference(torque=None, t_final=1.0):
    model, data = pinocchio_arm()
    sol = solve_ivp(joint_ode(model, data, torque), (0.0, t_final), np.r_[THETA0, 0.0, 0.0],
                    method="DOP853", rtol=1e-10, atol=1e-12, dense_output=True)
    assert sol.success, sol.message
    return sol


@pytest.fixture(scope="module")
def free_reference():
    return _reference()


@pytest.fixture(scope="module")
def forced_reference():
    """Constant inputs (exact under the zero-order hold) plus the paper's disturbance."""
    return _reference(lambda t: joint_torques(U_CONST, sigma_paper(t)))


def _run(arm, st, eta, variant, t_final=1.0, forced=False, eps=None):
    opts = StepOptions(eta=eta, eps=newton_eps(eta) if eps is None else eps, variant=variant)
    kw = dict(inputs=lambda t: U_CONST, disturbance=sigma_paper) if forced else {}
    return simulate(arm, t_final, options=opts, initial_state=st, raise_on_failure=True, **kw)


def _tip_errors(res, sol):
    return np.linalg.norm(res.y - tip_from_joints(sol.sol(res.t)[:2].T), axis=1)


# ------------------------------------------------------------------ accuracy
@pytest.mark.parametrize("variant", VARIANTS)
def test_free_swing_matches_ode(arm, start_state, free_reference, variant):
    res = _run(arm, start_state, 1e-4, variant)
    assert res.status == "completed" and len(res) == 10001
    err = _tip_errors(res, free_reference)
    assert err.max() <= 1e-4, (f"{variant}: max tip error {err.max():.3e} m at "
                               f"t = {res.t[np.argmax(err)]:.4f} s")
    assert res.phi_max.max() <= 1e-9, f"{variant}: max |Phi| = {res.phi_max.max():.2e}"


@pytest.mark.parametrize("variant", VARIANTS)
def test_forced_swing_matches_ode(arm, start_state, forced_reference, variant):
    """Relative inputs and joint disturbances (eq 56) enter with the right sign and map."""
    res = _run(arm, start_state, 1e-4, variant, forced=True)
    err = _tip_errors(res, forced_reference)
    assert err.max() <= 1e-4, f"{variant}: forced max tip error {err.max():.3e} m"


# ------------------------------------------------------------------ convergence order
@pytest.mark.parametrize("forced", [False, True], ids=["free", "forced"])
@pytest.mark.parametrize("variant", VARIANTS)
def test_second_order_convergence(arm, start_state, free_reference, forced_reference,
                                  variant, forced):
    sol = forced_reference if forced else free_reference
    errs = []
    for eta in ORDER_ETAS:
        res = _run(arm, start_state, eta, variant, forced=forced)
        assert abs(res.t[-1] - 1.0) < 1e-12
        errs.append(_tip_errors(res, sol)[-1])
    slope = np.polyfit(np.log(ORDER_ETAS), np.log(errs), 1)[0]
    table = ", ".join(f"eta={e:g}: {x:.3e}" for e, x in zip(ORDER_ETAS, errs))
    assert abs(slope - 2.0) <= 0.3, f"{variant}: log-log slope {slope:.3f} (errors at t=1 s: {table})"


# ------------------------------------------------------------------ structure (long run)
@pytest.mark.parametrize("variant", VARIANTS)
def test_long_run_constraints_and_energy(arm, start_state, variant):
    """100 s of the chaotic double pendulum at the paper's eta = 0.002 s."""
    eta = 0.002
    wall = time.perf_counter()
    res = _run(arm, start_state, eta, variant, t_final=100.0)
    wall = time.perf_counter() - wall
    assert len(res) == 50001
    phi = res.phi_max
    assert phi.max() <= 1e-9, (f"{variant}: max |Phi| = {phi.max():.2e} at step "
                                f"{int(np.argmax(phi))}")
    E = res.energy
    dE = np.abs(E - E[0])
    first = dE[res.t <= 10.0 + 1e-9].max()
    last = dE[res.t >= 90.0 - 1e-9].max()
    scale = res.kinetic.max()            # ~49 J: the energy exchanged in the swing
    assert scale > 10.0, f"the arm should swing (max kinetic energy {scale:.3g} J)"
    msg = (f"{variant}: max|E-E0| first 10 s {first:.3e} J, last 10 s {last:.3e} J, "
           f"ratio {last / first:.2f}, overall {dE.max():.3e} J, scale {scale:.1f} J, "
           f"wall {wall:.1f} s")
    assert last < 3.0 * first, msg
    assert max(first, last) < 1e-3 * scale, msg


# ------------------------------------------------------------------ known limitation
@pytest.mark.xfail(strict=True, raises=ConvergenceError,
                   reason="test (51) on x = (q, lambda) has a ~1/eta^2 round-off floor above 1e-12")
@pytest.mark.parametrize("variant", VARIANTS)
def test_tight_eps_reachable(arm, start_state, variant):
    """eps = 1e-12 (the tolerance asked for accuracy tests) at eta = 1e-4 s.

    Fails at step 2 (t = 2e-4 s) in both variants: the residual is at round-off
    (|F|_inf ~ 6e-13) but the relative change of x stalls at ~4e-9..8e-9
    (all in lambda) for all 50 iterations.
    """
    _run(arm, start_state, 1e-4, variant, t_final=0.01, eps=1e-12)
