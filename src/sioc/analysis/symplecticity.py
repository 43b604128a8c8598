"""Symplecticity of the discrete one-step map on the constraint manifold (paper section III.B).

The step (q_k, p_k) -> (q_{k+1}, p_{k+1}) of a constrained system maps onto the
constraint manifold, so the criterion (21) S^T J S = J cannot hold for the
Jacobian (20) taken on the full space R^{2n}.  It is tested here on the
manifold's cotangent bundle instead: in coordinates y of the configuration
manifold (a chart q = q(y), T = dq/dy) with conjugate momenta p_y = T^T p, the
reduced map

    (y_k, p_y,k) -> q_k = q(y_k),  p_k = M(q_k) T (T^T M T)^{-1} p_y,k   (Legendre)
                 -> Newton solution x = (q_{k+1}, lambda_{k+1}) of F = 0,  p_{k+1}
                 -> y_{k+1} = y(q_{k+1}),  p_y,k+1 = T(y_{k+1})^T p_{k+1}

is symplectic iff its 2 dof x 2 dof Jacobian S satisfies S^T J S = J,
J = [[0, I], [-I, 0]].  Only T^T p_k enters the scheme (the rest of p_k is
absorbed by lambda), so the choice of the full momentum p_k does not matter.

S is computed exactly, not by finite differences: the implicit function
theorem dx/dz = -J^{-1} dF/dz with J = dF/dx from
:meth:`sioc.compiled.CompiledModel.step_residual` and all other derivatives
(chart, Legendre transform, momentum update p_{k+1}, chart inverse) by CasADi
automatic differentiation, evaluated at the converged Newton solution.

Two charts:

* :class:`JointAngleChart` - the absolute joint angles of a planar serial chain
  of revolute joints about the global Z axis (the paper's serial arm,
  :func:`sioc.robots.serial_arm`): an exact global embedding q(theta) (body
  centroids and Euler parameters of rotations about Z composed with the
  reference orientation) with the angles recovered by atan2.  Used by
  :func:`symplecticity_defect` and :func:`joint_chart_step`.
* :class:`LocalChart` - generic, any model: coordinates y = N^T (q - q*) with
  N an orthonormal basis of the null space of Phi_q(q*), the manifold reached
  along the row space R of Phi_q(q*) (q = q* + N y + R w(y), Phi(q) = 0).  Only
  the value and the first two derivatives of the chart at y = 0 enter S; they
  are obtained by implicit differentiation of Phi(q(y)) = 0 (second-order
  Taylor polynomial of the chart, exact to that order).  The input chart is
  centred at q_k, the output chart at q_{k+1}.  Used by
  :func:`manifold_symplecticity_defect` and :func:`manifold_step`.

Both give S^T J S = J to round-off for an exactly symplectic map; the size of
a non-zero defect depends on the chart (the matrix S does), its order in eta
does not.

Expected results (see ``tests/test_symplecticity.py``): ``variant="start"``
(SHAKE-like: impulse eta Phi_q(q_k)^T lambda, p_{k+1} = D2 L_d) is exactly
symplectic on the manifold; ``variant="midpoint"`` (the paper's scheme,
impulse (eta/2) Phi_q(q~)^T lambda) is symplectic only up to a defect
O(eta^3); with a velocity-dependent force (joint damping) both lose
symplecticity at first order in eta (det S = 1 - O(eta c)).
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np

from ..compiled.functions import VARIANTS, CompiledModel
from ..compiled.initial_state import check_vector, project_positions
from ..errors import ConvergenceError, ModelError, OptionsError
from ..model import quaternion as quat

__all__ = ["symplecticity_defect", "manifold_symplecticity_defect", "defect_table", "DefectTable",
           "ReducedStep", "joint_chart_step", "manifold_step", "joint_state", "JointAngleChart",
           "LocalChart", "symplectic_form"]


def symplectic_form(dof: int) -> np.ndarray:
    """J = [[0, I], [-I, 0]] of size 2 dof."""
    I = np.eye(dof)
    Z = np.zeros((dof, dof))
    return np.block([[Z, I], [-I, Z]])


# ---------------------------------------------------------------------------- charts
def _rz(th):
    import casadi as cs
    c, s = cs.cos(th), cs.sin(th)
    return cs.vertcat(cs.horzcat(c, -s, 0), cs.horzcat(s, c, 0), cs.horzcat(0, 0, 1))


class JointAngleChart:
    """Absolute joint-angle chart of a planar serial chain (the paper's serial arm).

    The model must be a chain ground -J0- body 0 -J1- body 1 ... of revolute
    joints whose axes are the global Z axis at the reference pose (the model's q0
    projected onto the constraints), with no other constraints.  theta_b is the
    rotation of body b about +Z relative to the reference pose (absolute angle).

    Parameters
    ----------
    cm : CompiledModel
    t : float
        Time at which the reference pose is projected (scleronomic joints only).

    Raises
    ------
    ModelError
        If the model is not such a chain (checked also numerically: the embedding
        must satisfy Phi(q(theta)) = 0 at random angles).
    """

    def __init__(self, cm: CompiledModel, t: float = 0.0):
        import casadi as cs
        model = cm.model
        nb = len(model.bodies)
        if model.constraints or len(model.joints) != nb:
            raise ModelError(f"JointAngleChart needs a serial chain of {nb} revolute joints and no "
                             f"custom constraints; model {model.name!r} has {len(model.joints)} joints "
                             f"and {len(model.constraints)} custom constraints")
        q = project_positions(cm, model.q0(), t, tol=1e-14)
        r0, e0, A0 = [], [], []
        for b in range(nb):
            e = q[7 * b + 3:7 * b + 7] / np.linalg.norm(q[7 * b + 3:7 * b + 7])
            r0.append(q[7 * b:7 * b + 3].copy()); e0.append(e); A0.append(quat.rotation_matrix(e))
        c0 = []
        for k, j in enumerate(model.joints):
            want_i = None if k == 0 else model.bodies[k - 1].name
            if j.kind != "revolute" or j.body_i != want_i or j.body_j != model.bodies[k].name:
                raise ModelError(f"JointAngleChart: joint {k} ({j.name!r}, {j.kind}) must be a revolute "
                                 f"joint from {want_i!r} to {model.bodies[k].name!r}")
            axis = j.axis_i if j.body_i is None else A0[k - 1] @ j.axis_i
            if np.linalg.norm(np.cross(axis, [0.0, 0.0, 1.0])) > 1e-9:
                raise ModelError(f"JointAngleChart: joint {j.name!r} axis {axis.tolist()} is not the "
                                 "global Z axis (the chain must be planar in XY)")
            c0.append(r0[k] + A0[k] @ j.point_j)
        self.dof, self.t = nb, float(t)
        self._n, self._joints = model.n, list(model.joints)   # no reference to cm (weak cache)
        self._r0, self._e0, self._A0, self._c0 = r0, e0, A0, c0
        th = cs.SX.sym("theta", nb)
        qs = cs.SX.sym("q", model.n)
        self._embed_fun = cs.Function("embed", [th], [self.embed(th)])
        self._coords_fun = cs.Function("coords", [qs], [self.coords(qs)])
        T_embed = cs.Function("T_embed", [th], [cs.jacobian(self.embed(th), th)])
        self._T_fun = T_embed
        T_q = cs.Function("T_q", [qs], [self.tangent(qs)])
        rng = np.random.default_rng(12345)
        for _ in range(3):
            tt = rng.uniform(-2 * np.pi, 2 * np.pi, nb)
            qt = np.array(self._embed_fun(tt)).ravel()
            res = np.abs(np.array(cm.constraints(qt, t))).max()
            if res > 1e-10:
                raise ModelError(f"JointAngleChart: the joint-angle embedding violates the constraints "
                                 f"of model {model.name!r} by {res:.2e}; not a planar serial chain")
            back = np.abs(np.angle(np.exp(1j * (self.theta(qt) - tt)))).max()
            dT = np.abs(np.array(T_embed(tt)) - np.array(T_q(qt))).max()
            if back > 1e-10 or dT > 1e-10:   # pragma: no cover - internal consistency
                raise ModelError(f"JointAngleChart: inconsistent chart (angle error {back:.1e}, "
                                 f"tangent error {dT:.1e})")

    def embed(self, theta):
        """q(theta) as a CasADi expression (n x 1)."""
        import casadi as cs
        parts, r_prev, R_prev = [], None, None
        for k in range(self.dof):
            R = _rz(theta[k])
            c = cs.DM(self._c0[0]) if k == 0 else r_prev + cs.mtimes(R_prev, cs.DM(self._c0[k] - self._r0[k - 1]))
            r = c + cs.mtimes(R, cs.DM(self._r0[k] - self._c0[k]))
            ez = cs.vertcat(cs.cos(theta[k] / 2), 0, 0, cs.sin(theta[k] / 2))
            parts += [r, quat.product(ez, cs.DM(self._e0[k]))]
            r_prev, R_prev = r, R
        return cs.vertcat(*parts)

    def coords(self, q):
        """theta(q) (atan2 of the rotation relative to the reference), CasADi expression."""
        import casadi as cs
        out = []
        for k in range(self.dof):
            Rrel = cs.mtimes(quat.rotation_matrix(q[7 * k + 3:7 * k + 7]), cs.DM(self._A0[k].T))
            out.append(cs.atan2(Rrel[1, 0], Rrel[0, 0]))
        return cs.vertcat(*out)

    def tangent(self, q):
        """T = dq/dtheta as a CasADi expression of q itself (n x dof).

        Equal to the Jacobian of :meth:`embed` at theta(q), but free of the sign
        ambiguity of the Euler parameters (embed has period 4 pi in each angle,
        theta(q) returns angles in (-pi, pi]): de_b/dtheta_b = (1/2) k * e_b with
        k = (0, 0, 0, 1); d r_b/dtheta_b = Z x (r_b - c_b) about the joint point
        c_b; bodies further out translate with the next joint point.
        """
        import casadi as cs
        nb, n = self.dof, self._n
        joints = self._joints
        zx = lambda v: cs.vertcat(-v[1], v[0], 0)
        r = [q[7 * k:7 * k + 3] for k in range(nb)]
        e = [q[7 * k + 3:7 * k + 7] for k in range(nb)]
        c = [cs.DM(self._c0[0])] + [r[k] + cs.mtimes(quat.rotation_matrix(e[k]), cs.DM(joints[k].point_j))
                                    for k in range(1, nb)]
        kz = cs.DM([0.0, 0.0, 0.0, 1.0])
        T = cs.SX.zeros(n, nb)
        for j in range(nb):
            T[7 * j:7 * j + 3, j] = zx(r[j] - c[j])
            T[7 * j + 3:7 * j + 7, j] = 0.5 * quat.product(kz, e[j])
            for k in range(j + 1, nb):
                T[7 * k:7 * k + 3, j] = zx(c[j + 1] - c[j])
        return T

    def q(self, theta) -> np.ndarray:
        """Numeric q(theta)."""
        return np.array(self._embed_fun(np.asarray(theta, float))).ravel()

    def T(self, theta) -> np.ndarray:
        """Numeric T = dq/dtheta at theta (n x dof)."""
        return np.array(self._T_fun(np.asarray(theta, float)))

    def theta(self, q) -> np.ndarray:
        """Numeric theta(q) in (-pi, pi]."""
        return np.array(self._coords_fun(np.asarray(q, float))).ravel()


class LocalChart:
    """Local chart of the constraint manifold at q*: y = N^T (q - q*).

    N (n x dof) is an orthonormal basis of the null space of Phi_q(q*, t) and R an
    orthonormal basis of its row space; the chart is q(y) = q* + N y + R w(y) with
    Phi(q(y), t) = 0, w(0) = 0.  :meth:`embed` returns its second-order Taylor
    polynomial (w_y and w_yy by implicit differentiation of Phi(q(y)) = 0), which
    has the exact value, first and second derivatives at y = 0 - all that the
    Jacobian of the step map needs when evaluated at y = 0.  :meth:`coords` is
    the exact inverse on the manifold.
    """

    def __init__(self, cm: CompiledModel, q_star, t: float = 0.0, rank_tol: float = 1e-9):
        n, s = cm.sizes.n, cm.sizes.s
        q_star = check_vector(q_star, n, "q_star")
        Jq = np.array(cm.constraint_jacobian(q_star, t)).reshape(s, n)
        _, sv, Vt = np.linalg.svd(Jq)
        rank = int(np.sum(sv > rank_tol * max(1.0, sv.max() if sv.size else 1.0)))
        self.R = Vt[:rank].T.copy()
        self.N = Vt[rank:].T.copy()
        self.dof = n - rank
        self.q_star = q_star.copy()
        self.t = float(t)
        Apinv = np.linalg.pinv(Jq @ self.R)
        self.T0 = self.N - self.R @ (Apinv @ (Jq @ self.N))
        self._Apinv = Apinv
        eye = np.eye(s)
        self._H = [np.array(cm.constraint_hessian(q_star, eye[i], t)) for i in range(s)]
        self.phi_residual = float(np.abs(np.array(cm.constraints(q_star, t))).max()) if s else 0.0

    def embed(self, y):
        import casadi as cs
        d = cs.mtimes(cs.DM(self.T0), y)
        quad = cs.vertcat(*[cs.dot(d, cs.mtimes(cs.DM(H), d)) for H in self._H])
        w2 = -cs.mtimes(cs.DM(self._Apinv), quad)
        return cs.DM(self.q_star) + d + 0.5 * cs.mtimes(cs.DM(self.R), w2)

    def coords(self, q):
        import casadi as cs
        return cs.mtimes(cs.DM(self.N.T), q - cs.DM(self.q_star))

    def tangent(self, q):
        """dq/dy of the chart at y = coords(q) (CasADi expression of q, n x dof)."""
        import casadi as cs
        ys = cs.SX.sym("ys", self.dof)
        Tf = cs.Function("T_local", [ys], [cs.jacobian(self.embed(ys), ys)])
        return Tf(self.coords(q))


# ---------------------------------------------------------------------------- the reduced map
@dataclass(frozen=True)
class ReducedStep:
    """One step of the reduced map (y, p_y) -> (y', p_y') and its exact Jacobian.

    Attributes
    ----------
    z, z1 : ndarray (2 dof,)
        (y, p_y) before and after the step.
    S : ndarray (2 dof, 2 dof)
        Exact Jacobian dz1/dz.
    q, p : ndarray (n,)
        Full coordinates and momentum at t_k.
    q1, lam1, p1 : ndarray
        Newton solution q_{k+1}, lambda_{k+1} and momentum p_{k+1}.
    iterations : int
        Newton iterations.
    residual : float
        max |F| at the solution.
    """

    z: np.ndarray
    z1: np.ndarray
    S: np.ndarray
    q: np.ndarray
    p: np.ndarray
    q1: np.ndarray
    lam1: np.ndarray
    p1: np.ndarray
    iterations: int
    residual: float

    @property
    def dof(self) -> int:
        return self.S.shape[0] // 2

    @property
    def defect(self) -> float:
        """max |S^T J S - J|."""
        Jf = symplectic_form(self.dof)
        return float(np.abs(self.S.T @ Jf @ self.S - Jf).max())

    @property
    def det(self) -> float:
        return float(np.linalg.det(self.S))


def _check_variant(variant):
    if variant not in VARIANTS:
        raise OptionsError(f"variant must be one of {VARIANTS}, got {variant!r}")


def _check_eta(eta):
    try:
        eta = float(eta)
    except (TypeError, ValueError):
        raise OptionsError(f"eta must be a positive step length in seconds, got {eta!r}") from None
    if not (np.isfinite(eta) and eta > 0):
        raise OptionsError(f"eta must be a positive step length in seconds, got {eta!r}")
    return eta


def _build_map(cm: CompiledModel, variant: str, chart_in, chart_out, dof: int):
    """CasADi function (z, x, tk, eta, fext) -> (q, p, F, J, dF/dz, out, dout/dz, dout/dx, qdot)."""
    import casadi as cs
    n, s, d, nf = cm.sizes.n, cm.sizes.s, cm.sizes.d, cm.sizes.nf
    res = cm.step_residual(variant)
    z = cs.SX.sym("z", 2 * dof)
    x = cs.SX.sym("x", n + s)
    tk, eta = cs.SX.sym("tk"), cs.SX.sym("eta")
    fext = cs.SX.sym("fext", 3 * nf)
    y, py = z[:dof], z[dof:]
    q = chart_in.embed(y)
    T = cs.jacobian(q, y)
    M = cm.mass_matrix(q)
    MT = cs.mtimes(M, T)
    ydot = cs.solve(cs.mtimes(T.T, MT), py)          # continuous Legendre transform
    p = cs.mtimes(MT, ydot)
    F, J, p1 = res(q, p, x, tk, eta, cs.SX.zeros(d, 1), fext)
    y1 = chart_out.coords(x[:n])
    out = cs.vertcat(y1, cs.mtimes(chart_out.tangent(x[:n]).T, p1))
    return cs.Function("reduced_map", [z, x, tk, eta, fext],
                       [q, p, F, J, cs.jacobian(F, z), out, cs.jacobian(out, z), cs.jacobian(out, x),
                        cs.mtimes(T, ydot)])


def _newton(cm, variant, q, p, t, eta, fext, x0, tol=1e-10, max_iter=60):
    """Newton on F(x) = 0 to round-off: two more iterations once |dx| <= tol (1 + |x|)
    (quadratic convergence then puts the iterate at round-off)."""
    res = cm.step_residual(variant)
    sigma = np.zeros(cm.sizes.d)
    x = np.array(x0, float)
    extra = None
    for it in range(1, max_iter + 1):
        F, J, _ = res(q, p, x, t, eta, sigma, fext)
        F = np.array(F).ravel()
        dx = np.linalg.solve(np.array(J), F)
        x = x - dx
        if not np.all(np.isfinite(x)):
            break
        if extra is None and np.abs(dx).max() <= tol * (1.0 + np.abs(x).max()):
            extra = 2
        if extra is not None:
            extra -= 1
            if extra < 0:
                F = np.array(res(q, p, x, t, eta, sigma, fext)[0]).ravel()
                return x, it, float(np.abs(F).max())
    F = np.array(res(q, p, x, t, eta, sigma, fext)[0]).ravel()
    raise ConvergenceError(f"reduced-map Newton iteration did not converge (eta = {eta:g}, "
                           f"variant {variant!r}): |F|_inf = {np.abs(F).max():.3e}",
                           time=t + eta, residual=float(np.abs(F).max()), iterations=max_iter)


def _ift_jacobian(fun, z, x, t, eta, fext):
    _, _, _, J, Fz, out, Oz, Ox, _ = fun(z, x, t, eta, fext)
    J, Fz, Oz, Ox = (np.array(a) for a in (J, Fz, Oz, Ox))
    dxdz = -np.linalg.solve(J, Fz)
    return np.array(out).ravel(), Oz + Ox @ dxdz


# per compiled model: its joint-angle chart and the reduced-map functions per variant
_ARM_CACHE: "weakref.WeakKeyDictionary[CompiledModel, dict]" = weakref.WeakKeyDictionary()


def _joint_entry(cm: CompiledModel) -> dict:
    if not isinstance(cm, CompiledModel):
        raise OptionsError("expected a CompiledModel (see sioc.compiled.compile_model), "
                           f"got {type(cm).__name__}")
    entry = _ARM_CACHE.get(cm)
    if entry is None:
        entry = {"chart": JointAngleChart(cm)}
        _ARM_CACHE[cm] = entry
    return entry


def _joint_chart(cm: CompiledModel) -> JointAngleChart:
    return _joint_entry(cm)["chart"]


def _joint_map(cm: CompiledModel, variant: str):
    entry = _joint_entry(cm)
    if variant not in entry:
        chart = entry["chart"]
        entry[variant] = _build_map(cm, variant, chart, chart, chart.dof)
    return entry[variant]


def joint_state(cm: CompiledModel, theta, theta_dot):
    """(q, qdot, p_theta) of the joint-angle state (theta, theta_dot) of a planar chain."""
    chart = _joint_chart(cm)
    theta = check_vector(theta, chart.dof, "theta")
    theta_dot = check_vector(theta_dot, chart.dof, "theta_dot")
    q = chart.q(theta)
    T = chart.T(theta)
    qdot = T @ theta_dot
    p_theta = T.T @ (np.array(cm.mass_matrix(q)) @ qdot)
    return q, qdot, p_theta


def joint_chart_step(cm: CompiledModel, theta, p_theta, eta: float, variant: str = "midpoint", *,
                     t: float = 0.0, jacobian: bool = True) -> ReducedStep:
    """One step of the reduced map in the joint-angle chart of a planar serial chain.

    Parameters
    ----------
    cm : CompiledModel
        A planar serial chain of revolute joints about Z (e.g. ``serial_arm()``).
    theta, p_theta : array_like (dof,)
        Absolute joint angles (rad, relative to the reference pose) and their
        conjugate momenta p_theta = T^T p.
    eta : float
        Step length (s).
    variant : {"midpoint", "start"}
    t : float
        Time t_k (s).
    jacobian : bool
        Compute S (otherwise S is filled with NaN; for finite differences).

    The returned angles theta' are unwrapped to lie within pi of theta.
    """
    _check_variant(variant)
    eta = _check_eta(eta)
    chart = _joint_chart(cm)
    dof = chart.dof
    z = np.concatenate([check_vector(theta, dof, "theta"), check_vector(p_theta, dof, "p_theta")])
    fun = _joint_map(cm, variant)
    n, s = cm.sizes.n, cm.sizes.s
    fext = cm.point_force_values(t + eta / 2)
    pre = fun(z, np.zeros(n + s), t, eta, fext)
    q, p, qdot = (np.array(pre[k]).ravel() for k in (0, 1, 8))
    x0 = np.concatenate([q + eta * qdot, np.zeros(s)])
    x, it, resid = _newton(cm, variant, q, p, t, eta, fext, x0)
    if jacobian:
        z1, S = _ift_jacobian(fun, z, x, t, eta, fext)
    else:
        z1 = np.array(fun(z, x, t, eta, fext)[5]).ravel()
        S = np.full((2 * dof, 2 * dof), np.nan)
    z1 = z1.copy()
    z1[:dof] += 2 * np.pi * np.round((z[:dof] - z1[:dof]) / (2 * np.pi))
    p1 = np.array(cm.step_residual(variant)(q, p, x, t, eta, np.zeros(cm.sizes.d), fext)[2]).ravel()
    return ReducedStep(z, z1, S, q, p, x[:n].copy(), x[n:].copy(), p1, it, resid)


def manifold_step(cm: CompiledModel, q, qdot, eta: float, variant: str = "midpoint", *,
                  t: float = 0.0) -> ReducedStep:
    """One step of the reduced map in local charts (any model).

    ``q`` must lie on the constraint manifold (|Phi| ~ round-off, e.g. from
    :func:`sioc.compiled.consistent_initial_state`) and ``qdot`` be tangent to
    it.  The input chart is the :class:`LocalChart` at q (y = 0, p_y = T^T M qdot),
    the output chart the one at the Newton solution q_{k+1}.
    """
    _check_variant(variant)
    eta = _check_eta(eta)
    n, s = cm.sizes.n, cm.sizes.s
    q = check_vector(q, n, "q")
    qdot = check_vector(qdot, n, "qdot")
    chart0 = LocalChart(cm, q, t)
    if chart0.phi_residual > 1e-9:
        raise OptionsError(f"q is not on the constraint manifold (|Phi| = {chart0.phi_residual:.2e}); "
                           "project it first (sioc.compiled.project_positions)")
    dof = chart0.dof
    M = np.array(cm.mass_matrix(q))
    p = M @ qdot
    fext = cm.point_force_values(t + eta / 2)
    # only T^T p enters the scheme: use the Legendre-consistent full momentum
    T0 = chart0.T0
    p_y = T0.T @ p
    p = M @ T0 @ np.linalg.solve(T0.T @ M @ T0, p_y)
    x0 = np.concatenate([q + eta * qdot, np.zeros(s)])
    x, it, resid = _newton(cm, variant, q, p, t, eta, fext, x0)
    chart1 = LocalChart(cm, x[:n], t + eta)
    fun = _build_map(cm, variant, chart0, chart1, dof)
    z = np.concatenate([np.zeros(dof), p_y])
    z1, S = _ift_jacobian(fun, z, x, t, eta, fext)
    p1 = np.array(cm.step_residual(variant)(q, p, x, t, eta, np.zeros(cm.sizes.d), fext)[2]).ravel()
    return ReducedStep(z, z1, S, q, p, x[:n].copy(), x[n:].copy(), p1, it, resid)


def symplecticity_defect(cm: CompiledModel, theta, theta_dot_or_p_theta, eta: float,
                         variant: str = "midpoint", *, momentum: bool = False,
                         chart: str = "joint", t: float = 0.0) -> float:
    """max |S^T J S - J| of the one-step map of a planar serial arm on its constraint manifold.

    Specific to planar serial chains of revolute joints about Z (the paper's
    serial arm, :func:`sioc.robots.serial_arm`): the state is given in the
    absolute joint angles theta (relative to the model's reference pose).

    Parameters
    ----------
    cm : CompiledModel
    theta : array_like (dof,)
        Joint angles (rad).
    theta_dot_or_p_theta : array_like (dof,)
        Joint rates theta_dot (rad/s), or the conjugate momenta p_theta when
        ``momentum=True``.
    eta : float
        Step length (s).
    variant : {"midpoint", "start"}
        Scheme variant (see :meth:`sioc.compiled.CompiledModel.step_residual`).
    chart : {"joint", "local"}
        ``"joint"``: S in the global joint-angle chart (theta, p_theta);
        ``"local"``: S in the generic local charts of :func:`manifold_step` at
        the same state (same zero/non-zero verdict, different magnitude).
    t : float
        Time t_k (s).
    """
    if chart not in ("joint", "local"):
        raise OptionsError(f"chart must be 'joint' or 'local', got {chart!r}")
    ch = _joint_chart(cm)
    theta = check_vector(theta, ch.dof, "theta")
    second = check_vector(theta_dot_or_p_theta, ch.dof, "theta_dot_or_p_theta")
    if chart == "joint":
        if not momentum:
            _, _, second = joint_state(cm, theta, second)
        return joint_chart_step(cm, theta, second, eta, variant, t=t).defect
    if momentum:
        q, T = ch.q(theta), ch.T(theta)
        M = np.array(cm.mass_matrix(q))
        second = np.linalg.solve(T.T @ M @ T, second)
    q, qdot, _ = joint_state(cm, theta, second)
    return manifold_step(cm, q, qdot, eta, variant, t=t).defect


def manifold_symplecticity_defect(cm: CompiledModel, q, qdot, eta: float,
                                  variant: str = "midpoint", *, t: float = 0.0) -> float:
    """max |S^T J S - J| of the one-step map at (q, qdot) in local charts (any model)."""
    return manifold_step(cm, q, qdot, eta, variant, t=t).defect


# ---------------------------------------------------------------------------- table
def fitted_slope(etas, defects) -> float:
    """Least-squares slope of log(defect) against log(eta)."""
    le, ld = np.log(np.asarray(etas, float)), np.log(np.asarray(defects, float))
    return float(np.polyfit(le, ld, 1)[0])


@dataclass(frozen=True)
class DefectTable:
    """Rows (variant, damping, eta, defect) and the fitted slopes per (variant, damping)."""

    rows: list = field(default_factory=list)
    slopes: dict = field(default_factory=dict)

    def format(self) -> str:
        lines = [f"{'variant':<10}{'damping':>9}{'eta':>10}{'defect':>12}"]
        for v, c, e, d in self.rows:
            lines.append(f"{v:<10}{c:>9.3g}{e:>10.4g}{d:>12.3e}")
        lines.append("")
        for (v, c), sl in self.slopes.items():
            lines.append(f"slope d log(defect)/d log(eta): {v:<9} damping {c:g}: {sl:.3f}")
        return "\n".join(lines)

    def __str__(self):
        return self.format()


def defect_table(etas=(0.016, 0.008, 0.004, 0.002), *, arm=None, dampings=(0.0, 0.5), variants=VARIANTS,
                 theta=(0.4, 1.1), theta_dot=(1.5, -2.0), chart: str = "joint",
                 models: dict | None = None) -> DefectTable:
    """Symplecticity defects of a planar serial arm for several step lengths, variants and dampings.

    Parameters
    ----------
    etas : sequence of float
        Step lengths (s).
    arm : callable, optional
        ``arm(c)`` builds the arm with joint damping ``c`` (a planar chain of revolute
        joints about Z, as :func:`joint_chart_step` needs); the paper's serial arm:
        ``lambda c: sioc.robots.serial_arm(joint_damping=c)`` (what ``sioc symplecticity``
        uses).  Needed for every damping that ``models`` lacks.
    dampings : sequence of float
        Joint damping coefficients (N m s/rad) passed to ``arm``.
    variants : sequence of str
    theta, theta_dot : array_like (2,)
        The state (joint angles, rates).
    chart : {"joint", "local"}
    models : dict, optional
        Compiled models keyed by damping (built when missing).

    Returns
    -------
    DefectTable
        ``rows`` = [(variant, damping, eta, defect), ...], ``slopes`` =
        {(variant, damping): slope of log(defect) vs log(eta)} (NaN if some defect
        is zero).
    """
    from ..compiled import compile_model
    models = dict(models or {})
    rows, slopes = [], {}
    for c in dampings:
        if c not in models:
            if arm is None:
                raise OptionsError(f"defect_table: no model for damping {c!r}; pass arm (a builder c -> Model, "
                                   "e.g. lambda c: serial_arm(joint_damping=c)) or models={damping: CompiledModel}")
            models[c] = compile_model(arm(c))
        cm = models[c]
        for v in variants:
            ds = [symplecticity_defect(cm, theta, theta_dot, e, v, chart=chart) for e in etas]
            rows += [(v, float(c), float(e), d) for e, d in zip(etas, ds)]
            slopes[(v, float(c))] = (fitted_slope(etas, ds) if len(etas) > 1 and min(ds) > 0
                                     else float("nan"))
    return DefectTable(rows, slopes)
