"""Joint references: a reference y~(t) mapped by inverse kinematics to the DAE coordinates and
the revolute joints of a sioc model, with rates from the DAE kinematics.

:func:`joint_space_reference` runs the IK along y~(t) with continuation (each solution is
the guess of the next) and gets the rates from the velocity- and acceleration-level
kinematics on the DAE model (no spline)::

    [Phi_q; y_q] qdot = [-Phi_t; dy~/dt],
    [Phi_q; y_q] qdd  = [gamma(q, qdot); d2y~/dt2 - d(y_q qdot)/dq qdot],

(least squares, minimum norm when underdetermined), then theta, theta_dot = J_theta qdot and
theta_ddot = J_theta qdd + d(J_theta qdot)/dq qdot.  dy~/dt and d2y~/dt2 are 5-point
central differences of the reference with h = 1e-3 s (truncation ~h^4 |y^(5)|/30, i.e.
< 1e-12 m/s for the paper's paths; round-off ~1e-10 m/s^2 on the second derivative).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import WorkspaceError
from .functions import CompiledModel
from .initial_state import check_vector
from .inverse_kinematics import ik_functions, inverse_kinematics, output_functions
from .joint_coordinates import reference_configuration, revolute_functions, wrap_angle

__all__ = ["JointReference", "joint_space_reference", "reference_derivatives"]


def reference_derivatives(reference, t: float, h: float = 1e-3):
    """(y~, dy~/dt, d2y~/dt2) at t by 5-point central differences of step h (s)."""
    ts = t + h * np.arange(-2, 3)
    Y = np.array([reference(tt) for tt in ts])
    d1 = (Y[0] - 8 * Y[1] + 8 * Y[3] - Y[4]) / (12 * h)
    d2 = (-Y[0] + 16 * Y[1] - 30 * Y[2] + 16 * Y[3] - Y[4]) / (12 * h * h)
    return Y[2], d1, d2


@dataclass(frozen=True)
class JointReference:
    """A reference y~(t) mapped to the DAE model and its revolute joints on a time grid.

    Attributes
    ----------
    t : ndarray (N,)
        Grid (s); shorter than requested when ``complete`` is False.
    y : ndarray (N, r)
        y~(t) (m).
    q, qdot, qddot : ndarray (N, n)
        IK coordinates and their rates on the constraint manifold.
    theta, theta_dot, theta_ddot : ndarray (N, k)
        Revolute joint angles (unwrapped, rad), rates (rad/s), accelerations (rad/s^2), joints
        as in :func:`sioc.compiled.joint_coordinates.revolute_joints`.
    complete : bool
        False when the path left the workspace (``partial=True``); ``message`` says where.
    """

    t: np.ndarray
    y: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    qddot: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    theta_ddot: np.ndarray
    joints: tuple = field(default=())
    complete: bool = True
    message: str = ""

    def __post_init__(self):
        for name in ("t", "y", "q", "qdot", "qddot", "theta", "theta_dot", "theta_ddot"):
            getattr(self, name).setflags(write=False)


def _rates_lstsq(cm, rf, y2, q, t, yd, ydd, fext):
    """Rates and accelerations by numpy least squares (models with redundant constraints)."""
    Jst = np.vstack([np.array(cm.constraint_jacobian(q, t)), np.array(cm.output_jacobian(q))])
    Phi_t = np.array(cm.constraint_time_derivatives(q, t)[0]).ravel()
    qd = np.linalg.lstsq(Jst, np.concatenate([-Phi_t, yd]), rcond=None)[0]
    gamma = np.array(cm.velocity_terms(q, qd, t, fext)[1]).ravel()
    qdd = np.linalg.lstsq(Jst, np.concatenate([gamma, ydd - np.array(y2(q, qd)).ravel()]), rcond=None)[0]
    th = np.array(rf["theta"](q)).ravel()
    Jt = np.array(rf["J"](q))
    return qd, qdd, th, Jt @ qd, Jt @ qdd + np.array(rf["acc_term"](q, qd)).ravel()


def joint_space_reference(cm: CompiledModel, reference, t_grid, *, q_guess=None,
                          fd_step: float = 1e-3, tol: float = 1e-13,
                          theta_start=None, check_every: int = 50, partial: bool = False) -> JointReference:
    """IK of ``reference`` on ``t_grid`` with continuation, rates by the DAE kinematics.

    Parameters
    ----------
    cm : CompiledModel
    reference : callable
        y~(t) (r,), metres.
    t_grid : array_like (N,)
        Increasing times (s).
    q_guess : array_like (n,), optional
        Guess of the first IK solve (default :func:`reference_configuration`).
    fd_step : float
        Step (s) of the finite differences of the reference.
    tol : float
        IK tolerance.
    theta_start : array_like (k,), optional
        Unwrapped angles near the first sample (default: the wrapped angles of the first
        solution); used to continue an earlier table.
    check_every : int
        Check the conditioning of the kinematics (one SVD) every this many samples.
    partial : bool
        On leaving the workspace return the samples before it (``complete`` False) instead
        of raising.

    Raises
    ------
    WorkspaceError
        The path leaves the workspace (message names the time and target).
    """
    t_grid = np.asarray(t_grid, float)
    sz = cm.sizes
    rf = revolute_functions(cm)
    y2 = output_functions(cm)
    q = reference_configuration(cm).copy() if q_guess is None else check_vector(q_guess, sz.n, "q_guess").copy()
    N = t_grid.size
    k = len(rf["joints"])
    Y = np.zeros((N, sz.r)); Q = np.zeros((N, sz.n)); QD = np.zeros((N, sz.n)); QDD = np.zeros((N, sz.n))
    TH = np.zeros((N, k)); THD = np.zeros((N, k)); THDD = np.zeros((N, k))
    prev = None if theta_start is None else np.asarray(theta_start, float)
    funcs = ik_functions(cm)
    for i, t in enumerate(t_grid):
        y, yd, ydd = reference_derivatives(reference, t, fd_step)
        try:
            q = inverse_kinematics(cm, y, q, t, tol=tol, check_singular=(i % check_every == 0))
        except WorkspaceError as exc:
            msg = f"reference at t = {t:.6g} s: {exc}"
            if partial and i > 0:
                sl = slice(0, i)
                return JointReference(t_grid[sl].copy(), Y[sl], Q[sl], QD[sl], QDD[sl], TH[sl], THD[sl],
                                      THDD[sl], rf["joints"], complete=False, message=msg)
            raise WorkspaceError(msg, step=i, time=float(t)) from exc
        fext = cm.point_force_values(t)
        if "rates" in funcs:
            qd, qdd, th, thd, thdd = (np.array(a).ravel() for a in funcs["rates"](q, t, yd, ydd, fext))
        else:
            qd, qdd, th, thd, thdd = _rates_lstsq(cm, rf, y2, q, t, yd, ydd, fext)
        if prev is not None:
            th = prev + wrap_angle(th - prev)
        prev = th
        Y[i], Q[i], QD[i], QDD[i] = y, q, qd, qdd
        TH[i], THD[i], THDD[i] = th, thd, thdd
    return JointReference(t_grid.copy(), Y, Q, QD, QDD, TH, THD, THDD, rf["joints"])
