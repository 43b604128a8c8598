"""The per-step state maps as generated C (sioc.compiled.state_maps): the same Phi, Phi_q,
Phi_t and M as the CasADi functions, qdot from (q, p) solving the KKT system, and the
projections of a noisy measurement through them equal to the CasADi path."""
from __future__ import annotations

import numpy as np
import pytest

from sioc.compiled import compile_model, consistent_initial_state, project_measurement, project_velocities
from sioc.compiled.initial_state import _min_norm
from sioc.compiled.state_maps import state_maps, velocity_from_momentum
from sioc.integrators.simulate import velocities_from_momenta
from sioc.robots import delta_robot, serial_arm


@pytest.fixture(scope="module", params=["serial_arm", "delta"])
def cm(request):
    model = serial_arm() if request.param == "serial_arm" else delta_robot(variant="translational")
    return compile_model(model)


def test_maps_equal_the_casadi_functions(cm):
    rng = np.random.default_rng(1)
    st = consistent_initial_state(cm)
    maps = state_maps(cm)
    assert state_maps(cm) is maps                                # built once per model
    n, s = cm.sizes.n, cm.sizes.s
    for _ in range(3):
        q, t = st.q + 0.01 * rng.standard_normal(n), float(rng.uniform(0, 2))
        Phi, J, Pt, M = maps(q, t)
        np.testing.assert_allclose(Phi, np.array(cm.constraints(q, t)).ravel(), rtol=0, atol=1e-15)
        np.testing.assert_allclose(J, np.array(cm.constraint_jacobian(q, t)).reshape(s, n), rtol=0, atol=1e-14)
        np.testing.assert_allclose(Pt, np.array(cm.constraint_time_derivatives(q, t)[0]).ravel(), rtol=0,
                                   atol=1e-15)
        np.testing.assert_allclose(M, np.array(cm.mass_matrix(q)), rtol=0, atol=1e-13)


def test_velocity_from_momentum_solves_the_kkt_system(cm):
    rng = np.random.default_rng(2)
    st = consistent_initial_state(cm)
    n = cm.sizes.n
    q, p, t = st.q, st.p + rng.standard_normal(n), 0.3
    qd = velocity_from_momentum(cm, q, p, t)
    np.testing.assert_allclose(qd, velocities_from_momenta(cm, q[None], p[None], t)[0], rtol=0,
                               atol=1e-12 * np.abs(qd).max())
    J = np.array(cm.constraint_jacobian(q, t)).reshape(-1, n)
    Pt = np.array(cm.constraint_time_derivatives(q, t)[0]).ravel()
    assert np.abs(J @ qd + Pt).max() < 1e-12 * max(1.0, np.abs(qd).max())     # on the tangent space
    # M qdot - p lies in the row space of Phi_q (it is -Phi_q^T mu)
    r = np.array(cm.mass_matrix(q)) @ qd - p
    mu = np.linalg.lstsq(J.T, r, rcond=None)[0]
    assert np.abs(J.T @ mu - r).max() < 1e-10 * np.abs(p).max()


def test_projection_through_the_maps_equals_the_casadi_path(cm):
    rng = np.random.default_rng(3)
    st = consistent_initial_state(cm)
    maps = state_maps(cm)
    n = cm.sizes.n
    for _ in range(5):
        q = st.q + 1e-3 * rng.standard_normal(n)
        qd = st.qdot + 1e-2 * rng.standard_normal(n)
        a = project_measurement(cm, q, 0.1, qd)
        b = project_measurement(cm, q, 0.1, qd, maps=maps)
        np.testing.assert_allclose(b[0], a[0], rtol=0, atol=1e-14)
        np.testing.assert_allclose(b[1], a[1], rtol=0, atol=1e-13 * max(1.0, np.abs(a[1]).max()))
        assert b[2] == pytest.approx(a[2], rel=1e-9)
        v = project_velocities(cm, b[0], qd, 0.1, maps=maps)
        np.testing.assert_allclose(v, b[1], rtol=0, atol=1e-15 * max(1.0, np.abs(v).max()))


def test_min_norm_step_matches_lstsq_and_falls_back_when_rank_deficient():
    rng = np.random.default_rng(4)
    J, r = rng.standard_normal((5, 8)), rng.standard_normal(5)
    np.testing.assert_allclose(_min_norm(J, r), np.linalg.lstsq(J, r, rcond=None)[0], rtol=1e-12, atol=1e-14)
    Jd = np.vstack([J[:4], J[0] + J[1]])                   # rank 4: J J^T singular
    rd = Jd @ rng.standard_normal(8)                       # a consistent right-hand side
    np.testing.assert_allclose(_min_norm(Jd, rd), np.linalg.lstsq(Jd, rd, rcond=None)[0], rtol=1e-9, atol=1e-12)


def test_plant_velocity_by_the_sparse_kkt_solve_equals_the_dense_one(cm):
    """InternalPlant's measured qdot comes from the post-processing library's sparse KKT
    solve (one workspace per plant): equal to the dense solve of velocity_from_momentum to
    1e-12, and two plants of one model do not share a workspace."""
    from sioc.compiled.binder import PostVelocity
    from sioc.compiled.postprocess import post_library
    from sioc.errors import ShapeError
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    rng = np.random.default_rng(6)
    n = cm.sizes.n
    a, b = InternalPlant(cm, StepOptions(eta=0.002)), InternalPlant(cm, StepOptions(eta=0.002))
    assert a._velocity._ws is not b._velocity._ws
    a.reset()
    for _ in range(3):
        st = a.advance(rng.standard_normal(cm.sizes.m))
        ref = velocity_from_momentum(cm, st.q, st.p, st.t)
        assert np.abs(st.qdot - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max())
    with pytest.raises(ShapeError, match="shape"):
        PostVelocity(post_library(cm))(np.zeros(n + 1), np.zeros(n), 0.0)


def test_plant_velocity_at_a_singular_state_is_a_typed_error(cm):
    """All-zero coordinates (zero Euler parameters: M and Phi_q degenerate) make the KKT
    matrix singular: ConstraintRankError naming the model and the time, not NaN velocities."""
    from sioc.errors import ConstraintRankError
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    plant = InternalPlant(cm, StepOptions(eta=0.002))
    plant.reset()
    plant.q = np.zeros(cm.sizes.n)
    with pytest.raises(ConstraintRankError, match=f"{cm.model.name}.*singular at t = 0"):
        plant.measured_state()


def test_controller_velocity_by_the_sparse_kkt_solve(cm):
    """The IOC's measured qdot (full path, SymplecticIOC._velocities) comes from the same sparse
    KKT solve as its C hot path: equal to the dense solve to 1e-12 on states of a run, and a
    ConstraintRankError naming the model at a singular KKT matrix (zero coordinates)."""
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.errors import ConstraintRankError
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    rng = np.random.default_rng(8)
    ctrl = SymplecticIOC(cm, lambda t: np.zeros(cm.sizes.r), IOCOptions())
    plant = InternalPlant(cm, StepOptions(eta=0.002))
    plant.reset()
    for _ in range(3):
        st = plant.advance(rng.standard_normal(cm.sizes.m))
        ref = velocity_from_momentum(cm, st.q, st.p, st.t)
        qd = ctrl._velocities(st.q, st.p, st.t)
        assert np.abs(qd - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max())
    with pytest.raises(ConstraintRankError, match=f"{cm.model.name}.*singular"):
        ctrl._velocities(np.zeros(cm.sizes.n), np.zeros(cm.sizes.n), 0.0)
