"""The one quaternion product of sioc (:func:`sioc.model.quaternion.product`).

Independent references: MuJoCo's ``mju_mulQuat``, rotation-matrix composition
A(a * b) = A(a) A(b), and central finite differences of a body-fixed rotation against the
module's G(e) (body angular velocity omega' = 2 G(e) e_dot).  The NumPy (batched) and CasADi
(SX, MX, DM) paths must agree.
"""
import casadi as cs
import numpy as np
import pytest

from sioc.errors import ShapeError
from sioc.model import quaternion as quat


def _unit(rng, *shape):
    e = rng.normal(size=shape + (4,))
    return e / np.linalg.norm(e, axis=-1, keepdims=True)


def test_product_equals_mujoco_mulquat():
    mujoco = pytest.importorskip("mujoco")
    rng = np.random.default_rng(0)
    for _ in range(50):
        a, b = rng.normal(size=4), rng.normal(size=4)       # not normalized: the product is bilinear
        ref = np.zeros(4)
        mujoco.mju_mulQuat(ref, a, b)
        assert np.abs(quat.product(a, b) - ref).max() <= 1e-15 * np.linalg.norm(a) * np.linalg.norm(b) * 4


def test_product_composes_rotations_and_conjugate_inverts():
    rng = np.random.default_rng(1)
    for a, b in zip(_unit(rng, 20), _unit(rng, 20)):
        A = quat.rotation_matrix(quat.product(a, b))
        assert np.abs(A - quat.rotation_matrix(a) @ quat.rotation_matrix(b)).max() < 1e-14
        assert np.abs(quat.product(a, quat.conjugate(a)) - [1, 0, 0, 0]).max() < 1e-15
        assert np.abs(quat.rotation_matrix(quat.conjugate(a)) - quat.rotation_matrix(a).T).max() < 1e-15
    # associativity and the identity
    a, b, c = _unit(rng, 3)
    assert np.abs(quat.product(quat.product(a, b), c) - quat.product(a, quat.product(b, c))).max() < 1e-15
    assert np.array_equal(quat.product([1.0, 0, 0, 0], a), a)


def test_batched_along_leading_axes():
    rng = np.random.default_rng(2)
    A, B = _unit(rng, 3, 5), _unit(rng, 3, 5)
    P = quat.product(A, B)
    assert P.shape == (3, 5, 4)
    for i in range(3):
        for j in range(5):
            assert np.array_equal(P[i, j], quat.product(A[i, j], B[i, j]))
    e = B[0, 0]
    Pb = quat.product(A, e)                               # (3, 5, 4) with (4,) broadcasts
    assert Pb.shape == (3, 5, 4) and np.array_equal(Pb[2, 1], quat.product(A[2, 1], e))
    assert np.array_equal(quat.conjugate(A)[1, 2], quat.conjugate(A[1, 2]))


@pytest.mark.parametrize("kind", ["SX", "MX"])
def test_symbolic_equals_numeric(kind):
    sym = getattr(cs, kind)
    a, b = sym.sym("a", 4), sym.sym("b", 4)
    f = cs.Function("qp", [a, b], [quat.product(a, b), quat.conjugate(a)])
    rng = np.random.default_rng(3)
    for x, y in zip(rng.normal(size=(5, 4)), rng.normal(size=(5, 4))):
        p, c = f(x, y)
        assert np.abs(np.array(p).ravel() - quat.product(x, y)).max() < 1e-15
        assert np.array_equal(np.array(c).ravel(), quat.conjugate(x))
    # mixed operands: a NumPy constant times a symbol, DM times DM
    x, y = rng.normal(size=4), rng.normal(size=4)
    g = cs.Function("qp_mixed", [b], [quat.product(x, b)])
    assert np.abs(np.array(g(y)).ravel() - quat.product(x, y)).max() < 1e-15
    dm = quat.product(cs.DM(x), cs.DM(y))
    assert isinstance(dm, cs.DM) and np.abs(np.array(dm).ravel() - quat.product(x, y)).max() < 1e-15


def test_jacobian_matches_finite_differences():
    """CasADi's Jacobian of the symbolic product against central differences of the NumPy one."""
    a, b = cs.SX.sym("a", 4), cs.SX.sym("b", 4)
    J = cs.Function("J", [a, b], [cs.jacobian(quat.product(a, b), cs.vertcat(a, b))])
    rng = np.random.default_rng(4)
    x, y = rng.normal(size=4), rng.normal(size=4)
    h = 1e-6
    fd = np.zeros((4, 8))
    for k in range(8):
        d = np.zeros(8); d[k] = h
        fd[:, k] = (quat.product(x + d[:4], y + d[4:]) - quat.product(x - d[:4], y - d[4:])) / (2 * h)
    assert np.abs(np.array(J(x, y)) - fd).max() < 1e-9


def test_body_fixed_rotation_rate_by_finite_differences():
    """e(t) = e0 * r(w t) (rotation about a body-fixed axis): 2 G(e) e_dot = w axis."""
    rng = np.random.default_rng(5)
    e0 = _unit(rng, 1)[0]
    axis = rng.normal(size=3); axis /= np.linalg.norm(axis)
    w, t, h = 1.7, 0.3, 1e-5
    e = lambda s: quat.product(e0, quat.from_axis_angle(axis, w * s))
    e_dot = (e(t + h) - e(t - h)) / (2 * h)
    omega_body = 2 * quat.G_matrix(e(t)) @ e_dot
    assert np.abs(omega_body - w * axis).max() < 1e-9
    omega_global = 2 * quat.L_matrix(e(t)) @ e_dot
    assert np.abs(omega_global - quat.rotation_matrix(e(t)) @ (w * axis)).max() < 1e-9


def test_bad_shapes_raise_shape_error():
    with pytest.raises(ShapeError, match="shape"):
        quat.product(np.zeros(3), np.zeros(4))
    with pytest.raises(ShapeError, match="shape"):
        quat.conjugate(np.zeros((2, 5)))
    with pytest.raises(ShapeError, match="4-element"):
        quat.product(cs.SX.sym("a", 3), np.zeros(4))
    with pytest.raises(ShapeError, match="4-element"):
        quat.conjugate(cs.SX.sym("a", 5))
