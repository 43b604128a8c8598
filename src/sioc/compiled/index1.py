"""The index-1 DAE of a sioc model as symbolic residuals (acceleration-level constraints).

One definition shared by every controller that predicts with the index-1 DAE: NMPC2
(:class:`sioc.controllers.nmpc.NMPC2`, discretized by backward Euler in the coordinates) and
the acados peer of NMPC2 (:class:`sioc.controllers.acados_peer.AcadosNMPC2`, the same
residuals as an implicit DAE with algebraic variables lambda, integrated by the one-stage
Radau IIA collocation = backward Euler).  Works with whatever ``casadi`` module is importable
(the regular one or the slim CasADi of the acados peer venv), since it only calls the
compiled model's CasADi functions on symbols.
"""
from __future__ import annotations

__all__ = ["index1_residuals"]


def index1_residuals(cm, q, v, a, lam, u, sigma, t, fext, alpha: float):
    """Residuals of the index-1 DAE with Baumgarte stabilization (eqs 1, 6 at acceleration level).

    ::

        r_dyn = M(q) a + Phi_q(q, t)^T lambda - Q(q, v, t) - A(q) u - W(q) sigma          (n,)
        r_con = Phi_q(q, t) a - gamma(q, v, t) + 2 alpha Phi_q(q, t) v + alpha^2 Phi(q, t)  (s,)

    with Q = -U_q + Q_a(q, v, fext) + c(q, v) and gamma = -d(Phi_q v)/dq v - 2 Phi_qt v - Phi_tt
    (:attr:`sioc.compiled.CompiledModel.velocity_terms`).  Both vanish on a solution of the
    DAE whose drift Phi obeys Phi'' + 2 alpha Phi' + alpha^2 Phi = 0.

    Parameters
    ----------
    cm : CompiledModel
        Its sizes n, s (kept constraint rows), m, d, nf.
    q, v, a : casadi SX (n, 1)
        Coordinates (m, Euler parameters), velocities qdot and accelerations qddot.
    lam : casadi SX (s, 1)
        Lagrange multipliers lambda of the kept rows (N, N m).
    u : casadi SX (m, 1)
        Inputs (N m or N).
    sigma : casadi SX (d, 1)
        Disturbances (a zero-length column for none).
    t : casadi SX or float
        Time (s).
    fext : casadi SX (3 nf, 1)
        Point-force values (N).
    alpha : float
        Baumgarte parameter (1/s); 0 gives the plain index-1 constraint Phi_q a = gamma.

    Returns
    -------
    (r_dyn, r_con) : casadi SX (n, 1), (s, 1)
    """
    import casadi as cs
    Qi, gam = cm.velocity_terms(q, v, t, fext)
    Jc = cm.constraint_jacobian(q, t)
    rhs = Qi + cs.mtimes(cm.input_matrix(q), u)
    if cm.sizes.d:
        rhs = rhs + cs.mtimes(cm.disturbance_matrix(q), sigma)
    r_dyn = cs.mtimes(cm.mass_matrix(q), a) + cs.mtimes(Jc.T, lam) - rhs
    r_con = cs.mtimes(Jc, a) - gam + 2 * alpha * cs.mtimes(Jc, v) + alpha ** 2 * cm.constraints(q, t)
    return r_dyn, r_con
