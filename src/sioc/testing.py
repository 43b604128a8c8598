"""Test utilities: finite-difference Jacobian checks and random consistent states.

These helpers are used by the test-suite to check every derivative the scheme
relies on (eqs 17, 26-29, 34) against finite differences, but they are public so
that users adding their own joints, constraints or forces can check them too.

>>> import numpy as np
>>> err = check_jacobian(np.sin, np.array([0.3, 1.2]), np.diag(np.cos([0.3, 1.2])))
>>> err < 1
True
"""
from __future__ import annotations

import itertools
from typing import Callable

import numpy as np

__all__ = ["check_jacobian", "finite_difference_jacobian", "random_model_state", "all_joints_model",
           "enumerate_lcp"]

_EPS = np.finfo(float).eps


def _as_flat(value) -> np.ndarray:
    return np.array(value, dtype=float).reshape(-1)


def _column_steps(x0: np.ndarray, h: float) -> np.ndarray:
    # relative step for large coordinates, absolute near zero
    return h * np.maximum(1.0, np.abs(x0))


def finite_difference_jacobian(fun: Callable, x0, *, h: float | None = None,
                               richardson: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Central finite-difference Jacobian of ``fun`` at ``x0``.

    Parameters
    ----------
    fun : callable
        ``fun(x) -> array_like``; the output is flattened (C order) to a vector of
        length m.  ``x`` is a float vector of shape (n,).
    x0 : array_like, shape (n,)
        Point of evaluation.
    h : float, optional
        Base step; the step of coordinate j is ``h * max(1, |x0_j|)``.  Default
        ``eps**(1/5) ~ 7e-4`` with Richardson extrapolation, ``eps**(1/3) ~ 6e-6``
        without (the steps balancing truncation and round-off errors).
    richardson : bool
        If true, combine the central differences with steps h and h/2 as
        ``(4 D(h/2) - D(h)) / 3``, which cancels the O(h^2) error term (error O(h^4)).

    Returns
    -------
    D : ndarray (m, n)
        The finite-difference Jacobian.
    noise : ndarray (m, n)
        Estimated round-off error of each entry: ``4 eps max|f_i| / h_j`` with the
        max over all evaluations (times 3 with Richardson), used as an absolute
        error floor by :func:`check_jacobian`.
    """
    x0 = _as_flat(x0)
    n = x0.size
    f0 = _as_flat(fun(x0.copy()))
    m = f0.size
    if h is None:
        h = _EPS ** (0.2 if richardson else 1.0 / 3.0)
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"finite-difference step h must be positive, got {h!r}")
    steps = _column_steps(x0, h)
    fmax = np.abs(f0).copy()

    def central(j: int, hj: float) -> np.ndarray:
        xp = x0.copy(); xp[j] += hj
        xm = x0.copy(); xm[j] -= hj
        # the step actually represented in floating point
        hp, hm = xp[j] - x0[j], x0[j] - xm[j]
        fp, fm = _as_flat(fun(xp)), _as_flat(fun(xm))
        if fp.size != m or fm.size != m:
            raise ValueError(f"fun returned {fp.size} values at a perturbed point, {m} at x0")
        np.maximum(fmax, np.abs(fp), out=fmax)
        np.maximum(fmax, np.abs(fm), out=fmax)
        return (fp - fm) / (hp + hm)

    D = np.zeros((m, n))
    for j in range(n):
        d1 = central(j, steps[j])
        if richardson:
            d2 = central(j, steps[j] / 2)
            D[:, j] = (4.0 * d2 - d1) / 3.0
        else:
            D[:, j] = d1
    factor = 4.0 * (3.0 if richardson else 1.0)
    noise = factor * _EPS * np.outer(fmax, 1.0 / steps)
    return D, noise


def _as_matrix(jac, m: int, n: int) -> np.ndarray:
    J = np.array(jac, dtype=float)
    if J.shape == (m, n):
        return J
    if J.ndim == 1 and ((m == 1 and J.size == n) or (n == 1 and J.size == m)):
        return J.reshape(m, n)
    if J.ndim == 2 and m == 1 and J.shape == (n, 1):  # gradient as a column
        return J.reshape(1, n)
    raise ValueError(f"Jacobian has shape {J.shape}, expected ({m}, {n}) for a function "
                     f"with {m} outputs of {n} variables")


def check_jacobian(fun: Callable, x0, jac, *, h: float | None = None, rtol: float = 1e-6,
                   atol: float = 1e-8, richardson: bool = True, name: str = "Jacobian") -> float:
    """Compare an analytic / AD Jacobian with central finite differences of ``fun``.

    Parameters
    ----------
    fun : callable
        ``fun(x) -> array_like`` of any shape (flattened in C order to m values).
    x0 : array_like, shape (n,)
        Point of evaluation.
    jac : array_like (m, n) or callable
        The Jacobian d fun / dx at ``x0`` to check, or ``jac(x) -> (m, n)``.  For a
        scalar function a gradient of shape (n,) is accepted.
    h : float, optional
        Base finite-difference step (see :func:`finite_difference_jacobian`).
    rtol, atol : float
        Relative and absolute tolerances.
    richardson : bool
        Richardson-extrapolate the central differences (default; error O(h^4)).
    name : str
        Name of the checked quantity, used in the error message.

    Returns
    -------
    float
        The largest scaled error ``max_ij e_ij`` with

            e_ij = |J_ij - D_ij| / (atol + rtol * max(|J_ij|, |D_ij|) + noise_ij),

        where D is the finite-difference Jacobian and ``noise_ij`` its estimated
        round-off error (``~ eps max|f_i| / h_j``), so that entries that are zero
        up to cancellation are not held to a tolerance finite differences cannot
        reach.  The check passes when the value is <= 1.

    Raises
    ------
    AssertionError
        If the scaled error exceeds 1 (or either Jacobian is not finite); the
        message names the worst entry (row i, column j), both values, the
        difference and the number of entries out of tolerance.
    """
    x0 = _as_flat(x0)
    D, noise = finite_difference_jacobian(fun, x0, h=h, richardson=richardson)
    m, n = D.shape
    J = _as_matrix(jac(x0.copy()) if callable(jac) else jac, m, n)
    if not np.all(np.isfinite(J)):
        i, j = np.argwhere(~np.isfinite(J))[0]
        raise AssertionError(f"{name}: analytic entry ({i}, {j}) is not finite ({J[i, j]!r})")
    if not np.all(np.isfinite(D)):
        i, j = np.argwhere(~np.isfinite(D))[0]
        raise AssertionError(f"{name}: finite-difference entry ({i}, {j}) is not finite "
                             f"({D[i, j]!r}); is fun defined around x0?")
    if J.size == 0:
        return 0.0
    diff = np.abs(J - D)
    scale = atol + rtol * np.maximum(np.abs(J), np.abs(D)) + noise
    err = diff / scale
    worst = float(err.max())
    if worst > 1.0:
        i, j = np.unravel_index(int(np.argmax(err)), err.shape)
        bad = int(np.sum(err > 1.0))
        raise AssertionError(
            f"{name} does not match finite differences: worst entry (row {i}, column {j}): "
            f"analytic {J[i, j]:.12e}, finite difference {D[i, j]:.12e}, "
            f"|difference| {diff[i, j]:.3e}, scaled error {worst:.3e} > 1 "
            f"(rtol={rtol:g}, atol={atol:g}, round-off floor {noise[i, j]:.1e}); "
            f"{bad} of {J.size} entries out of tolerance; max |analytic| {np.abs(J).max():.3e}")
    return worst


def random_model_state(cm, rng: np.random.Generator, *, t: float = 0.0, scale: float = 0.1,
                       qdot_scale: float = 1.0, max_tries: int = 20):
    """A random state (q, qdot) on the constraint manifold of a compiled model.

    q is the model's q0 perturbed by Gaussian noise of standard deviation
    ``scale`` and projected onto Phi(q, t) = 0 with
    :func:`sioc.compiled.project_positions`; qdot is Gaussian noise of standard
    deviation ``qdot_scale`` projected onto Phi_q qdot + Phi_t = 0 with
    :func:`sioc.compiled.project_velocities`.  If the projection of a sample fails
    (a perturbation too large for the mechanism), a smaller one is tried.

    Parameters
    ----------
    cm : CompiledModel
    rng : numpy.random.Generator
    t : float
        Time (s) at which the (possibly rheonomic) constraints are satisfied.
    scale, qdot_scale : float
        Size of the random perturbation of q0 and of the random velocity.

    Returns
    -------
    q, qdot : ndarray (n,)
    """
    from .compiled import project_positions, project_velocities
    from .errors import InitialStateError

    n = cm.sizes.n
    q0 = np.array(cm.model.q0(), dtype=float)
    last = None
    for _ in range(max_tries):
        try:
            q = project_positions(cm, q0 + scale * rng.standard_normal(n), t)
            break
        except InitialStateError as exc:  # try a smaller perturbation
            last = exc
            scale *= 0.5
    else:
        raise InitialStateError(f"random_model_state: no projectable sample after "
                                f"{max_tries} tries ({last})")
    qdot = project_velocities(cm, q, qdot_scale * rng.standard_normal(n), t)
    return q, qdot


def all_joints_model(name: str = "all_joints_test"):
    """A small open chain using every joint type, force type and a rheonomic constraint.

    ground -hinge(revolute)- b1 -slide(prismatic)- b2 -cardan(universal)- b3
    -ball(spherical)- b4 -weld(fixed)- b5, plus the rheonomic custom constraint
    ``drive``: the global x coordinate of point (0.1, 0, 0) of b5 equals its value at
    q0 plus 0.1 sin(t).  Bodies have general (non-diagonal) inertias and generic
    orientations, and gravity is (0, 0, -9.81).

    Inputs: ``tau_hinge`` (JointTorque on the revolute), ``f_slide`` (JointTorque,
    i.e. a force, on the prismatic joint), ``tau_b3`` (BodyTorque on b3 about an axis
    fixed in b2, reaction on b2).  Disturbance: ``dist_b4`` (absolute BodyTorque on
    b4).  Forces: PointForce ``push`` on b4 (a function of t), JointDamping
    ``damp_hinge`` (0.5 N m s/rad).  Output: ``tip``, the global position of point
    (0.1, 0, 0) of b5.

    Sizes: n = 7 * 5 = 35; s = 5 normalizations + 5 + 5 + 4 + 3 + 6 + 1 = 29;
    dof = relative freedoms 1 (revolute) + 1 (prismatic) + 2 (universal)
    + 3 (spherical) + 0 (fixed) - 1 (drive) = 6 = n - s.
    """
    import casadi as cs

    from .model import (BodyTorque, CustomConstraint, JointDamping, JointTorque, Model,
                        PointForce, PointOutput, RigidBody)
    from .model import quaternion as quat

    m = Model(name, gravity=(0.0, 0.0, -9.81))

    def inertia(diag, axis, angle):
        R = quat.rotation_matrix(quat.from_axis_angle(axis, angle))
        return R @ np.diag(diag) @ R.T

    bodies = [
        ("b1", 1.5, (0.02, 0.05, 0.06), (0.3, 0.0, 0.0), ((1, 2, 3), 0.4), ((0, 0, 1), 0.7)),
        ("b2", 0.8, (0.01, 0.012, 0.015), (0.6, 0.0, 0.1), ((-1, 1, 0), 0.9), ((1, 0, 0), 0.3)),
        ("b3", 1.1, (0.03, 0.03, 0.01), (0.8, 0.0, -0.2), ((0, 1, 1), -0.6), ((1, 1, 1), 1.1)),
        ("b4", 0.6, (0.004, 0.006, 0.008), (0.8, 0.2, -0.6), ((2, -1, 1), 1.3), ((0, 1, 0), -0.5)),
        ("b5", 0.4, (0.002, 0.003, 0.0045), (0.9, 0.5, -0.7), ((1, 0, -1), 2.0), ((1, -2, 0), 0.8)),
    ]
    for bname, mass, diag, pos, (ax, ang), (iax, iang) in bodies:
        m.add_body(RigidBody(bname, mass, inertia(diag, iax, iang), pos, quat.from_axis_angle(ax, ang)))
    m.revolute("hinge", None, "b1", point=(0, 0, 0), axis=(0.2, 0.1, 1.0))
    m.prismatic("slide", "b1", "b2", point=(0.6, 0.0, 0.1), axis=(1.0, 0.0, 0.0))
    m.universal("cardan", "b2", "b3", point=(0.8, 0.0, 0.1), axis_i=(0, 1, 0), axis_j=(0, 0, 1))
    m.spherical("ball", "b3", "b4", point=(0.8, 0.0, -0.5))
    m.fixed("weld", "b4", "b5", point=(0.8, 0.4, -0.7))
    s_tip = np.array([0.1, 0.0, 0.0])
    x0 = float((np.array(m.body("b5").position)
                + quat.rotation_matrix(m.body("b5").euler_parameters) @ s_tip)[0])

    def drive(kin, t):
        return [kin.point("b5", s_tip)[0] - (x0 + 0.1 * cs.sin(t))]

    m.add_constraint(CustomConstraint("drive", drive, 1))
    m.add_actuator(JointTorque("tau_hinge", joint="hinge"))
    m.add_actuator(JointTorque("f_slide", joint="slide"))
    m.add_actuator(BodyTorque("tau_b3", body="b3", axis=(0.0, 1.0, 0.0), reaction_body="b2"))
    m.add_disturbance(BodyTorque("dist_b4", body="b4", axis=(1.0, 0.0, 0.0)))
    m.add_force(PointForce("push", "b4", (0.1, 0.0, 0.0),
                           lambda t: (np.sin(t), 0.5, 1.0 + 0.2 * np.cos(t))))
    m.add_force(JointDamping("damp_hinge", "hinge", 0.5))
    m.add_output(PointOutput("tip", "b5", s_tip))
    return m


def enumerate_lcp(M, q, singular, tol=1e-9):
    """All solutions of the LCP w = M z + q >= 0, z >= 0, z'w = 0 at nonsingular complementary
    bases (brute force, the independent reference of Lemke's algorithm).

    For every index set ``a`` (z_a basic, w of the complement basic) solve
    ``M_aa z_a = -q_a`` and keep the point when ``z >= -tol`` and ``w >= -tol``.
    ``singular(Maa)`` decides whether a principal submatrix is singular.
    """
    n = len(q)
    sols = []
    for k in range(n + 1):
        for a in itertools.combinations(range(n), k):
            a = list(a)
            z = np.zeros(n)
            if a:
                Maa = M[np.ix_(a, a)]
                if singular(Maa):
                    continue
                z[a] = np.linalg.solve(Maa, -q[a])
            w = M @ z + q
            if z.min() >= -tol and w.min() >= -tol:
                sols.append(z)
    return sols
