"""Every derivative the symplectic scheme uses, checked against finite differences.

Models: the paper's serial arm (relative actuation, with disturbances), the arm
with absolute torques and joint damping, and ``sioc.testing.all_joints_model``
(revolute, prismatic, universal, spherical and fixed joints, JointTorque on a
revolute and on a prismatic joint, a BodyTorque with a moving reaction body, an
absolute BodyTorque disturbance, a PointForce, a JointDamping and a rheonomic
CustomConstraint).  All checks run at random states on the constraint manifold
(``sioc.testing.random_model_state``) and, for the rheonomic model, at t != 0.
"""
from __future__ import annotations

import casadi as cs
import numpy as np
import pytest

from sioc.compiled import compile_model
from sioc.integrators import StepOptions, SymplecticStepper
from sioc.model import quaternion as quat
from sioc.robots import serial_arm
from sioc.testing import (all_joints_model, check_jacobian, finite_difference_jacobian,
                          random_model_state)

MODELS = ("arm", "arm_abs_damped", "all_joints")
VARIANTS = ("midpoint", "start")
ETA = 0.01


@pytest.fixture(scope="module")
def compiled_models(request):
    return {"arm": request.getfixturevalue("arm"),
            "arm_abs_damped": compile_model(serial_arm(actuation="absolute", joint_damping=0.3)),
            "all_joints": compile_model(all_joints_model())}


@pytest.fixture(params=MODELS)
def case(request, compiled_models):
    """(name, compiled model, rng, t, q, qdot) at a random consistent state."""
    name = request.param
    cm = compiled_models[name]
    rng = np.random.default_rng(1234 + MODELS.index(name))
    t = 0.0 if name != "all_joints" else 0.37
    q, qdot = random_model_state(cm, rng, t=t, scale=0.2)
    return name, cm, rng, t, q, qdot


def arr(x) -> np.ndarray:
    return np.array(x, dtype=float)


def flat(x) -> np.ndarray:
    return np.array(x, dtype=float).ravel()


# ---------------------------------------------------------------- the utility itself
def test_check_jacobian_accepts_exact_and_rejects_wrong_jacobian():
    f = lambda x: np.array([x[0] ** 2 * x[1], np.sin(x[1]) * x[2], np.exp(x[0] - x[2])])
    x0 = np.array([0.3, -1.2, 2.0])

    def J(x):
        return np.array([[2 * x[0] * x[1], x[0] ** 2, 0.0],
                         [0.0, np.cos(x[1]) * x[2], np.sin(x[1])],
                         [np.exp(x[0] - x[2]), 0.0, -np.exp(x[0] - x[2])]])

    assert check_jacobian(f, x0, J, rtol=1e-9, atol=1e-12) <= 1.0
    # without Richardson the plain central difference is much less accurate
    D1, _ = finite_difference_jacobian(f, x0, h=1e-3, richardson=False)
    D2, _ = finite_difference_jacobian(f, x0, h=1e-3, richardson=True)
    assert np.abs(D2 - J(x0)).max() < 1e-3 * np.abs(D1 - J(x0)).max()
    bad = J(x0)
    bad[1, 2] += 1e-4
    with pytest.raises(AssertionError, match=r"row 1, column 2") as info:
        check_jacobian(f, x0, bad, rtol=1e-7, atol=1e-10, name="toy")
    assert "toy" in str(info.value) and "1 of 9 entries" in str(info.value)
    # gradients of scalar functions are accepted as (n,) vectors
    assert check_jacobian(lambda x: x @ x, x0, 2 * x0) <= 1.0
    with pytest.raises(ValueError, match="shape"):
        check_jacobian(f, x0, np.zeros((2, 3)))


def test_random_model_state_is_consistent(case):
    name, cm, rng, t, q, qdot = case
    assert np.abs(flat(cm.constraints(q, t))).max() < 1e-12
    Phi_t = flat(cm.constraint_time_derivatives(q, t)[0])
    assert np.abs(arr(cm.constraint_jacobian(q, t)) @ qdot + Phi_t).max() < 1e-11
    assert np.linalg.norm(q - cm.model.q0()) > 1e-3       # genuinely random
    assert np.linalg.norm(qdot) > 0.1


# ---------------------------------------------------------------- model functions
def test_momentum_jacobian_eq17(case):
    name, cm, rng, t, q, qdot = case
    v = rng.standard_normal(cm.sizes.n)
    err = check_jacobian(lambda x: arr(cm.mass_matrix(x)) @ v, q, arr(cm.momentum_jacobian(q, v)),
                         rtol=1e-7, atol=1e-10, name=f"{name}: G = d(M v)/dq")
    assert err <= 1.0
    # M v is linear in v: G(q, v) is linear in v too
    G1, G2 = arr(cm.momentum_jacobian(q, v)), arr(cm.momentum_jacobian(q, qdot))
    assert np.allclose(arr(cm.momentum_jacobian(q, v + 2 * qdot)), G1 + 2 * G2, atol=1e-12)


def test_potential_gradient(case):
    name, cm, rng, t, q, qdot = case
    g = flat(cm.potential_gradient(q))
    assert np.abs(g).max() > 1.0       # gravity acts
    assert check_jacobian(lambda x: float(cm.potential(x)), q, g, rtol=1e-8, atol=1e-10,
                          name=f"{name}: U_q") <= 1.0


def test_constraint_jacobian(case):
    name, cm, rng, t, q, qdot = case
    assert check_jacobian(lambda x: cm.constraints(x, t), q, arr(cm.constraint_jacobian(q, t)),
                          rtol=1e-8, atol=1e-10, name=f"{name}: Phi_q") <= 1.0


def test_constraint_hessian(case):
    name, cm, rng, t, q, qdot = case
    lam = 10 * rng.standard_normal(cm.sizes.s)
    H = arr(cm.constraint_hessian(q, lam, t))
    assert np.allclose(H, H.T, atol=1e-12 * np.abs(H).max())   # second derivative of lam . Phi
    assert check_jacobian(lambda x: arr(cm.constraint_jacobian(x, t)).T @ lam, q, H,
                          rtol=1e-7, atol=1e-9, name=f"{name}: d(Phi_q^T lam)/dq") <= 1.0


def test_constraint_time_derivatives(case):
    name, cm, rng, t, q, qdot = case
    Phi_t, Phi_tt = (flat(a) for a in cm.constraint_time_derivatives(q, t))
    assert check_jacobian(lambda tt: cm.constraints(q, tt[0]), [t], Phi_t, rtol=1e-8, atol=1e-10,
                          name=f"{name}: Phi_t") <= 1.0
    assert check_jacobian(lambda tt: flat(cm.constraint_time_derivatives(q, tt[0])[0]), [t],
                          Phi_tt, rtol=1e-8, atol=1e-10, name=f"{name}: Phi_tt") <= 1.0
    if name == "all_joints":   # the drive row: x(t) = x0 + 0.1 sin t
        assert Phi_t[-1] == pytest.approx(-0.1 * np.cos(t), rel=1e-12)
        assert Phi_tt[-1] == pytest.approx(0.1 * np.sin(t), rel=1e-12)
        assert np.all(Phi_t[:-1] == 0)
    else:
        assert np.all(Phi_t == 0) and np.all(Phi_tt == 0)


def test_output_jacobian(case):
    name, cm, rng, t, q, qdot = case
    assert check_jacobian(lambda x: cm.output(x), q, arr(cm.output_jacobian(q)),
                          rtol=1e-8, atol=1e-10, name=f"{name}: dy/dq") <= 1.0


def test_input_and_disturbance_matrix_derivatives(case):
    """d(A(q) u)/dq and d(W(q) sigma)/dq from CasADi AD against finite differences."""
    name, cm, rng, t, q, qdot = case
    n = cm.sizes.n
    qs = cs.SX.sym("q", n)
    for fun, k, label in ((cm.input_matrix, cm.sizes.m, "A"), (cm.disturbance_matrix, cm.sizes.d, "W")):
        if k == 0:
            continue
        w = rng.standard_normal(k)
        dAu = cs.Function("dAu", [qs], [cs.jacobian(cs.mtimes(fun(qs), cs.DM(w)), qs)])
        J = arr(dAu(q))
        assert np.abs(J).max() > 0.01     # the columns do depend on the orientation
        assert check_jacobian(lambda x: arr(fun(x)) @ w, q, J, rtol=1e-8, atol=1e-10,
                              name=f"{name}: d({label} u)/dq") <= 1.0


def test_applied_forces_derivatives(case):
    """Q_a(q, v, fext) (point forces, damping) w.r.t. q and v, used inside eq (34)."""
    name, cm, rng, t, q, qdot = case
    n = cm.sizes.n
    fext = rng.standard_normal(3 * cm.sizes.nf)
    qs, vs = cs.SX.sym("q", n), cs.SX.sym("v", n)
    Q = cm.applied_forces(qs, vs, fext)
    jac = cs.Function("jQ", [qs, vs], [cs.jacobian(Q, qs), cs.jacobian(Q, vs)])
    Jq, Jv = (arr(a) for a in jac(q, qdot))
    assert check_jacobian(lambda x: cm.applied_forces(x, qdot, fext), q, Jq, rtol=1e-8, atol=1e-10,
                          name=f"{name}: dQ_a/dq") <= 1.0
    assert check_jacobian(lambda x: cm.applied_forces(q, x, fext), qdot, Jv, rtol=1e-8, atol=1e-10,
                          name=f"{name}: dQ_a/dv") <= 1.0
    if name == "arm":
        assert np.abs(Jq).max() == 0 and np.abs(Jv).max() == 0
    else:
        assert np.abs(Jv).max() > 0.1         # damping


# ---------------------------------------------------------------- virtual work of A, W, Q_a
def _rotation(q, b):
    return quat.rotation_matrix(q[7 * b + 3:7 * b + 7])


def _omega(cm, q, qdot, body, h=1e-3):
    """Global angular velocity from Rdot R^T, Rdot by central differences of R(e).

    R(e) = L(e) G(e)^T is quadratic in e, so the central difference along e_dot is
    exact up to round-off; this is independent of the omega = 2 L(e) e_dot formula.
    """
    if body is None:
        return np.zeros(3)
    b = cm.model.body_index(body)
    Rdot = (_rotation(q + h * qdot, b) - _rotation(q - h * qdot, b)) / (2 * h)
    W = Rdot @ _rotation(q, b).T
    assert np.allclose(W, -W.T, atol=1e-9 * max(1.0, np.abs(W).max()))
    return np.array([W[2, 1], W[0, 2], W[1, 0]])


def _point(cm, q, body, s):
    if body is None:
        return np.asarray(s, float)
    b = cm.model.body_index(body)
    return q[7 * b:7 * b + 3] + _rotation(q, b) @ np.asarray(s, float)


def _point_velocity(cm, q, qdot, body, s, h=1e-3):
    return (_point(cm, q + h * qdot, body, s) - _point(cm, q - h * qdot, body, s)) / (2 * h)


def _direction(cm, q, body, a):
    return np.asarray(a, float) if body is None else _rotation(q, cm.model.body_index(body)) @ a


def _unit_power(cm, item, q, qdot):
    """Power of a unit input of a JointTorque / BodyTorque, computed from body velocities."""
    from sioc.model import BodyTorque, JointTorque
    mdl = cm.model
    if isinstance(item, JointTorque):
        j = mdl.joint(item.joint)
        a = _direction(cm, q, j.body_i, j.axis_i)
        if j.kind == "revolute":
            return a @ (_omega(cm, q, qdot, j.body_j) - _omega(cm, q, qdot, j.body_i))
        assert j.kind == "prismatic"
        h = 1e-5   # rate of the slide coordinate (P_j - P_i) . a

        def slide(x):
            return (_point(cm, x, j.body_j, j.point_j) - _point(cm, x, j.body_i, j.point_i)) @ \
                _direction(cm, x, j.body_i, j.axis_i)
        rate = (slide(q + h * qdot) - slide(q - h * qdot)) / (2 * h)
        vrel = _point_velocity(cm, q, qdot, j.body_j, j.point_j) - \
            _point_velocity(cm, q, qdot, j.body_i, j.point_i)
        assert a @ vrel == pytest.approx(rate, rel=1e-7, abs=1e-9)
        return rate
    assert isinstance(item, BodyTorque)
    a = _direction(cm, q, item.reaction_body, item.axis)
    return a @ (_omega(cm, q, qdot, item.body) - _omega(cm, q, qdot, item.reaction_body))


def test_angular_velocity_formula(case):
    """omega = 2 L(e) e_dot agrees with Rdot R^T (the basis of the torque columns)."""
    name, cm, rng, t, q, qdot = case
    for b, body in enumerate(cm.model.bodies):
        e, edot = q[7 * b + 3:7 * b + 7], qdot[7 * b + 3:7 * b + 7]
        assert np.allclose(2 * quat.L_matrix(e) @ edot, _omega(cm, q, qdot, body.name),
                           rtol=1e-9, atol=1e-10)


def test_input_columns_do_the_virtual_work_of_their_torques(case):
    name, cm, rng, t, q, qdot = case
    A, W = arr(cm.input_matrix(q)), arr(cm.disturbance_matrix(q))
    for mat, items in ((A, cm.model.actuators), (W, cm.model.disturbances)):
        assert mat.shape == (cm.sizes.n, len(items))
        for k, item in enumerate(items):
            u = 1.7 * (k + 1)
            expected = u * _unit_power(cm, item, q, qdot)
            assert abs(expected) > 1e-3, f"{item.name}: degenerate random state"
            assert u * mat[:, k] @ qdot == pytest.approx(expected, rel=1e-8, abs=1e-10), item.name


def test_input_columns_of_the_arm_match_the_paper_layout(compiled_models):
    """Relative motors: M1 drives bar 1 against the ground, M2 acts between bar 1 and bar 2
    (power u * (omega2 - omega1)); absolute torques act on one bar each from the ground."""
    for name in ("arm", "arm_abs_damped"):
        cm = compiled_models[name]
        rng = np.random.default_rng(5)
        q, qdot = random_model_state(cm, rng)
        A = arr(cm.input_matrix(q))
        om1 = _omega(cm, q, qdot, "bar1")[2]
        om2 = _omega(cm, q, qdot, "bar2")[2]
        if name == "arm":
            assert A[:, 0] @ qdot == pytest.approx(om1, rel=1e-9)
            assert A[:, 1] @ qdot == pytest.approx(om2 - om1, rel=1e-9)
        else:
            assert A[:, 0] @ qdot == pytest.approx(om1, rel=1e-9)
            assert A[:, 1] @ qdot == pytest.approx(om2, rel=1e-9)


def test_applied_forces_do_the_virtual_work_of_point_forces_and_damping(case):
    name, cm, rng, t, q, qdot = case
    mdl = cm.model
    fext = rng.standard_normal(3 * cm.sizes.nf)
    Qa = flat(cm.applied_forces(q, qdot, fext))
    power = 0.0
    for k, f in enumerate(mdl.point_forces):
        power += fext[3 * k:3 * k + 3] @ _point_velocity(cm, q, qdot, f.body, f.point)
    for dmp in mdl.dampings:
        j = mdl.joint(dmp.joint)
        a = _direction(cm, q, j.body_i, j.axis_i)
        rate = a @ (_omega(cm, q, qdot, j.body_j) - _omega(cm, q, qdot, j.body_i))
        power -= dmp.coefficient * rate ** 2
    if name == "arm":
        assert np.all(Qa == 0)
    else:
        assert abs(power) > 1e-3
    assert Qa @ qdot == pytest.approx(power, rel=1e-8, abs=1e-12)
    if mdl.dampings and not mdl.point_forces:       # damping dissipates
        assert Qa @ qdot < 0


# ---------------------------------------------------------------- the Newton matrix (eq 34)
def _newton_inputs(cm, rng, t, q, qdot):
    n, s, d, nf = cm.sizes.n, cm.sizes.s, cm.sizes.d, cm.sizes.nf
    pk = arr(cm.mass_matrix(q)) @ qdot + 0.05 * rng.standard_normal(n)
    x = np.concatenate([q + ETA * qdot + 1e-3 * rng.standard_normal(n), 5 * rng.standard_normal(s)])
    sigma = rng.standard_normal(d)
    fext = rng.standard_normal(3 * nf)
    return q.copy(), pk, x, float(t), ETA, sigma, fext


@pytest.mark.parametrize("variant", VARIANTS)
def test_newton_jacobian_eq34(case, variant):
    name, cm, rng, t, q, qdot = case
    res = cm.step_residual(variant)
    qk, pk, x, tk, eta, sigma, fext = _newton_inputs(cm, rng, t, q, qdot)
    F, J, _ = (arr(a) for a in res(qk, pk, x, tk, eta, sigma, fext))
    n, s = cm.sizes.n, cm.sizes.s
    assert J.shape == (n + s, n + s)
    err = check_jacobian(lambda xx: res(qk, pk, xx, tk, eta, sigma, fext)[0], x, J,
                         rtol=1e-7, atol=1e-9, name=f"{name}/{variant}: F'_x (eq 34)")
    assert err <= 1.0
    # structure of (34): lower-right block zero, lower-left -(eta/2) Phi_q(q_{k+1}),
    # upper-right -(eta/2) Phi_q(q~)^T (midpoint) or -eta Phi_q(q_k)^T (start)
    assert np.all(J[n:, n:] == 0)
    assert np.allclose(J[n:, :n], -(eta / 2) * arr(cm.constraint_jacobian(x[:n], tk + eta)), atol=1e-14)
    if variant == "midpoint":
        expect = -(eta / 2) * arr(cm.constraint_jacobian((qk + x[:n]) / 2, tk + eta / 2)).T
    else:
        expect = -eta * arr(cm.constraint_jacobian(qk, tk)).T
    assert np.allclose(J[:n, n:], expect, atol=1e-14)


@pytest.mark.parametrize("variant", VARIANTS)
def test_c_library_matches_casadi(case, variant):
    name, cm, rng, t, q, qdot = case
    lib = cm.library(variant)
    ws = lib.workspace()
    n, s = cm.sizes.n, cm.sizes.s
    qk, pk, x, tk, eta, sigma, fext = _newton_inputs(cm, rng, t, q, qdot)
    F_ref, J_ref, _ = (arr(a) for a in cm.step_residual(variant)(qk, pk, x, tk, eta, sigma, fext))
    F_c, J_c = lib.eval_newton(ws, qk, pk, x, tk, eta, np.ravel(sigma), np.ravel(fext))
    np.testing.assert_allclose(F_c, F_ref.ravel(), rtol=1e-12, atol=1e-12 * np.abs(F_ref).max())
    np.testing.assert_allclose(J_c, J_ref, rtol=1e-12, atol=1e-12 * np.abs(J_ref).max())
    # the C inputs / outputs functions agree as well
    A_c, W_c = lib.eval_inputs(ws, qk)
    np.testing.assert_allclose(A_c, arr(cm.input_matrix(qk)), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(W_c, arr(cm.disturbance_matrix(qk)), rtol=1e-12, atol=1e-14)
    y_c, Y_c = lib.eval_output(ws, qk)
    np.testing.assert_allclose(y_c, flat(cm.output(qk)), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Y_c, arr(cm.output_jacobian(qk)), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("variant", VARIANTS)
def test_step_solves_the_discrete_equations(case, variant):
    """A converged SymplecticStepper.step satisfies F^ = F + B(q_k) u = 0 (eqs 30-32),
    F from the CasADi step_residual, and returns its momentum update p_{k+1}."""
    name, cm, rng, t, q, qdot = case
    n, m, d = cm.sizes.n, cm.sizes.m, cm.sizes.d
    eta = 0.005
    stepper = SymplecticStepper(cm, StepOptions(eta=eta, eps=1e-11, max_iter=30, variant=variant))
    pk = arr(cm.mass_matrix(q)) @ qdot
    _, lam0 = cm.accelerations(q, qdot, t)
    u = 2.0 * rng.standard_normal(m)
    sigma = 0.5 * rng.standard_normal(d)
    fext = cm.point_force_values(t + eta / 2)
    out = stepper.step(q, pk, lam0, t, u=u, sigma=sigma, k=3)
    assert 1 <= out.iterations <= 10
    assert out.phi_max < 1e-10
    F, _, p1 = cm.step_residual(variant)(q, pk, np.concatenate([out.q, out.lam]), t, eta, sigma, fext)
    F = flat(F)
    F[:n] += (eta / 2) * arr(cm.input_matrix(q)) @ u
    assert np.abs(F).max() < 1e-10 * (1 + np.abs(pk).max())
    np.testing.assert_allclose(out.p, flat(p1), rtol=1e-10, atol=1e-10)
    # second-order consistency: q_{k+1} = q_k + eta qdot + (eta^2 / 2) qdd + O(eta^3)
    qdd, _ = cm.accelerations(q, qdot, t, u=u, sigma=sigma, fext=fext)
    taylor = q + eta * qdot + 0.5 * eta ** 2 * qdd
    assert np.linalg.norm(out.q - taylor) < 0.05 * 0.5 * eta ** 2 * np.linalg.norm(qdd)
    # without the input term the same x is not a solution (the input matters)
    if m:
        F0 = flat(cm.step_residual(variant)(q, pk, np.concatenate([out.q, out.lam]), t, eta,
                                            sigma, fext)[0])
        assert np.abs(F0).max() > 1e3 * np.abs(F).max()
