"""Exact Jacobian of the IOC fixed-point map psi (paper Remark 2, eqs 52-53).

One IOC iteration maps the Newton iterate x = (q, lambda) (n+s,) to

    psi(x) = xi1(x) - xi2(x) u(x),     xi1 = x - J(x)^-1 F(x),  xi2 = J(x)^-1 B(q_k)   (eqs 35-36)

with u(x) the solution of the QP of eq (37) formed at x:

    H = zeta2' Q zeta2 + R + S,   g = zeta2' Q e - zeta2' vd + S u_prev,
    zeta1 = y(q) + C (xi1 - x)_q,  zeta2 = C xi2_q,  C = dy/dq (q),  e = zeta1 - y~_{k+1}

(Q is the core's Q_hat + Qv_hat/eta^2, vd the velocity term, S the input-rate weight; see
:mod:`sioc.controllers.ioc`).  On a fixed active set A of the box constraints (the one the
QP has at x) the solution is smooth: u_A = bounds, H_FF u_F = g_F - H_FA u_A.  Hence psi is
differentiable wherever the active set is locally constant (strict complementarity), and
its Jacobian follows by the implicit function theorem through the linear solves of the
Newton system and of the QP's free block.  Here the whole map is written in CasADi MX
(``casadi.solve`` is differentiated exactly) from the same symbolic residual as the C core
(:meth:`sioc.compiled.CompiledModel.step_residual`), and ``casadi.jacobian`` gives dpsi/dx
to round-off, free of the finite-difference noise of the earlier estimate.
"""
from __future__ import annotations

import weakref

import numpy as np

from ..compiled.functions import CompiledModel

__all__ = ["psi_function", "psi_jacobian_at"]

_CACHE: "weakref.WeakKeyDictionary[CompiledModel, dict]" = weakref.WeakKeyDictionary()


def psi_function(cm: CompiledModel, variant: str = "midpoint"):
    """CasADi function (qk, pk, x, tk, eta, sigma, fext, yref, Q, R, vd, gS, free, ua) -> (psi, dpsi/dx, u).

    Shapes: qk, pk (n,); x (n+s,); sigma (d,); fext (3 nf,); yref, vd (r,); Q (r, r);
    R (m, m) (R_hat + S); gS (m,) (= S u_prev); free (m,) 1 for a free input, 0 for an
    active bound; ua (m,) the active bound values (0 at free inputs).
    """
    entry = _CACHE.setdefault(cm, {})
    if variant in entry:
        return entry[variant]
    import casadi as cs
    sz = cm.sizes
    n, s, m, r, d, nf = sz.n, sz.s, sz.m, sz.r, sz.d, sz.nf
    res = cm.step_residual(variant)
    MX = cs.MX.sym
    qk, pk, x = MX("qk", n), MX("pk", n), MX("x", n + s)
    tk, eta = MX("tk"), MX("eta")
    sigma, fext = MX("sigma", d), MX("fext", 3 * nf)
    yref, vd, gS = MX("yref", r), MX("vd", r), MX("gS", m)
    Q, R = MX("Q", r, r), MX("R", m, m)
    free, ua = MX("free", m), MX("ua", m)
    F, J, _ = res(qk, pk, x, tk, eta, sigma, fext)
    A = cm.input_matrix(qk)                                  # n x m
    B = cs.vertcat(0.5 * eta * A, cs.MX.zeros(s, m))         # B(q_k) of eq (36)
    dx = -cs.solve(J, F)
    xi1 = x + dx
    xi2 = cs.solve(J, B)
    q = x[:n]
    y = cm.output(q)
    C = cm.output_jacobian(q)
    zeta1 = y + cs.mtimes(C, dx[:n])
    zeta2 = cs.mtimes(C, xi2[:n, :])
    e = zeta1 - yref
    H = cs.mtimes([zeta2.T, Q, zeta2]) + R
    g = cs.mtimes(zeta2.T, cs.mtimes(Q, e) - vd) + gS
    D = cs.diag(free)
    Kfix = cs.mtimes([D, H, D]) + cs.diag(1 - free)
    rhs = cs.mtimes(D, g - cs.mtimes(H, ua)) + ua
    u = cs.solve(Kfix, rhs)
    psi = xi1 - cs.mtimes(xi2, u)
    fun = cs.Function("ioc_psi_exact", [qk, pk, x, tk, eta, sigma, fext, yref, Q, R, vd, gS, free, ua],
                      [psi, cs.jacobian(psi, x), u])
    entry[variant] = fun
    return fun


def psi_jacobian_at(cm: CompiledModel, variant: str, *, qk, pk, x, tk, eta, sigma, fext, yref, Q, R,
                    vd, gS, u_qp, u_min, u_max):
    """(psi(x) (n+s,), dpsi/dx (n+s, n+s), u (m,)) on the active set of the QP solution ``u_qp``.

    An input is taken as active when ``u_qp`` equals one of its bounds (the C core puts an
    active input exactly at its bound, eq 46 / iocqp.c)."""
    u_qp = np.asarray(u_qp, float)
    at_hi = u_qp == u_max
    at_lo = u_qp == u_min
    free = (~(at_hi | at_lo)).astype(float)
    ua = np.where(at_hi, u_max, np.where(at_lo, u_min, 0.0))
    fun = psi_function(cm, variant)
    psi, Jp, u = fun(qk, pk, x, tk, eta, sigma, fext, yref, Q, R, vd, gS, free, ua)
    return np.array(psi).ravel(), np.array(Jp), np.array(u).ravel()
