"""The acados peers (sioc.controllers.acados_peer); they run only inside ``.venv-peers``.

Run them with ``bash scripts/setup_peers.sh`` then
``PYTHONPATH=src .venv-peers/bin/python -m pytest -q -m '' tests/test_acados_peer.py``
(``-m ''``: with the slow delta test); in any other environment the module is skipped with
that reason.  The generated solvers go to
``build/acados/<hash>`` (ignored by git) and are reused by later runs.
"""
from pathlib import Path

import numpy as np
import pytest

from sioc.controllers.acados_peer import acados_available

pytestmark = pytest.mark.skipif(
    not acados_available(),
    reason="acados is not importable here: the acados peer lives in .venv-peers (bash scripts/setup_peers.sh, "
           "then PYTHONPATH=src .venv-peers/bin/python -m pytest tests/test_acados_peer.py)")

BUILD = Path(__file__).resolve().parents[1] / "build" / "acados"


def _plant(cm, dist=None):
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    return InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10), disturbance=dist)


@pytest.fixture(scope="module")
def delta_acados(delta_tr):
    from sioc.controllers.acados_peer import AcadosNMPC2
    from sioc.controllers.references import Helix
    return AcadosNMPC2(delta_tr, Helix(), Q_hat=1e13, R_hat=1.0, u_min=-200.0, u_max=200.0, build_dir=BUILD)


def test_index1_model_backward_euler_step_solves_the_index1_system(arm):
    """acados' one-stage Radau IIA step of the DAE model (alpha = 0) is backward Euler on the
    index-1 system: checked against CompiledModel.accelerations (a NumPy KKT solve) at the
    new state, from a moving consistent state with a nonzero input and disturbance."""
    from acados.acados_template import AcadosSim, AcadosSimSolver
    from sioc.compiled import consistent_initial_state
    from sioc.compiled.initial_state import project_velocities
    from sioc.controllers.acados_peer import index1_acados_model
    cm = arm
    sz = cm.sizes
    n, d = sz.n, sz.d
    h = 0.002
    st = consistent_initial_state(cm)
    q0 = st.q
    rng = np.random.default_rng(3)
    v0 = project_velocities(cm, q0, rng.normal(size=n), 0.0)
    t0 = 0.3
    u = np.array([4.0, -2.5])
    sigma = np.array([0.7, -0.2])
    sim = AcadosSim()
    sim.model = index1_acados_model(cm, 0.0)
    sim.model.name = "sioc_test_index1_arm"
    sim.parameter_values = np.zeros(d + 1)
    so = sim.solver_options
    so.T = h
    so.integrator_type = "IRK"
    so.collocation_type = "GAUSS_RADAU_IIA"
    so.num_stages = 1
    so.num_steps = 1
    so.newton_iter = 20
    build = BUILD / "test_index1_sim"
    build.mkdir(parents=True, exist_ok=True)
    sim.code_export_directory = str(build / "c_generated_code")
    import os
    cwd = os.getcwd()
    try:
        os.chdir(build)
        solver = AcadosSimSolver(sim, json_file=str(build / "acados_sim.json"), verbose=False)
    finally:
        os.chdir(cwd)
    solver.set("x", np.concatenate([q0, v0]))
    solver.set("u", u)
    solver.set("p", np.concatenate([sigma, [t0 + h]]))
    _, lam_guess = cm.accelerations(q0, v0, t0, u, sigma)
    solver.set("z", lam_guess)
    assert solver.solve() == 0
    x1 = solver.get("x")
    z1 = solver.get("z")
    q1, v1 = x1[:n], x1[n:]
    assert np.abs(q1 - q0).max() > 1e-5          # it moved
    np.testing.assert_allclose((q1 - q0) / h, v1, rtol=0, atol=1e-9)
    qdd, lam = cm.accelerations(q1, v1, t0 + h, u, sigma)
    np.testing.assert_allclose((v1 - v0) / h, qdd, rtol=0, atol=1e-7 * max(1.0, np.abs(qdd).max()))
    np.testing.assert_allclose(z1, lam, rtol=0, atol=1e-7 * max(1.0, np.abs(lam).max()))


@pytest.mark.slow
def test_acados_dae_tracks_the_delta_helix(delta_tr, delta_acados):
    """AcadosNMPC2 (index-1 DAE of NMPC2) tracks the helix of eq (58) on the internal plant
    within the bounds, with no failed solve; a malformed measurement is a MeasurementError.
    Slow: the first build of the delta's solver takes about 2 min (reused afterwards)."""
    from sioc.controllers.base import PlantState
    from sioc.errors import MeasurementError
    from sioc.experiments.closed_loop import run_closed_loop
    ctrl = delta_acados
    res = run_closed_loop(ctrl, _plant(delta_tr), 1.0)
    assert res.status == "completed", res.message
    assert ctrl.failures == 0
    assert np.all(np.abs(res.u) <= 200.0) and res.bound_violations.sum() == 0
    late = res.t >= 0.5
    assert np.linalg.norm(res.error[late], axis=1).max() < 1e-4       # the delta experiment's target
    n = delta_tr.sizes.n
    with pytest.raises(MeasurementError, match="shape"):
        ctrl.step(1.0, PlantState(1.0, np.zeros(n - 1), np.zeros(n)))
    with pytest.raises(MeasurementError, match="non-finite"):
        ctrl.step(1.0, PlantState(1.0, np.full(n, np.nan), np.zeros(n)))


def test_acados_dae_rejects_bad_options(delta_tr):
    """Invalid options are OptionsErrors raised before any code is generated."""
    from sioc.controllers.acados_peer import AcadosNMPC2
    from sioc.controllers.references import Helix
    from sioc.errors import OptionsError
    with pytest.raises(OptionsError, match="baumgarte"):
        AcadosNMPC2(delta_tr, Helix(), baumgarte=-1.0)
    with pytest.raises(OptionsError, match="newton_iterations"):
        AcadosNMPC2(delta_tr, Helix(), newton_iterations=0)
    with pytest.raises(OptionsError, match="u_min"):
        AcadosNMPC2(delta_tr, Helix(), u_min=1.0, u_max=-1.0)
    with pytest.raises(OptionsError, match="horizon_steps"):
        AcadosNMPC2(delta_tr, Helix(), horizon_steps=0)
    with pytest.raises(OptionsError, match="R_hat"):
        AcadosNMPC2(delta_tr, Helix(), R_hat=0.0)
