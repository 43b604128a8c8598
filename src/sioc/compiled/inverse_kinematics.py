"""Inverse kinematics on the DAE model of any sioc model.

:func:`inverse_kinematics` solves G(q) = [Phi(q, t); y(q) - y_target] = 0 by least-change
Newton steps dq = -G_q^+ G (minimum-norm least squares, SVD), the Euler-parameter
normalizations being rows of Phi.  When the number of rows is smaller than n (the delta
robot's ``paper`` variant: 40 + 3 rows for 49 coordinates, 9 degrees of freedom but 3
outputs) the minimum-norm step leaves the unconstrained directions - the unactuated platform
rotations and bar spins - where the guess had them, to first order (least-change rule); with
continuation along a path this keeps them from drifting.
"""
from __future__ import annotations

import numpy as np

from ..errors import WorkspaceError
from .functions import CompiledModel
from .initial_state import check_vector
from .joint_coordinates import model_cache, revolute_functions

__all__ = ["inverse_kinematics", "kinematic_conditioning", "output_kinematic_rank", "generic_rank", "output_rates_to_velocities", "ik_functions", "output_functions"]


def output_functions(cm: CompiledModel):
    """CasADi function (q, v) -> d(y_q v)/dq v (the output's velocity-product term)."""
    c = model_cache(cm)
    if "output2" not in c:
        import casadi as cs
        q = cs.SX.sym("q", cm.sizes.n)
        v = cs.SX.sym("v", cm.sizes.n)
        yq = cs.jacobian(cm.model.symbolic_outputs(q), q)
        c["output2"] = cs.Function("y_qq_vv", [q, v], [cs.mtimes(cs.jacobian(cs.mtimes(yq, v), q), v)])
    return c["output2"]


def _min_norm_solve(cs, J, b, square: bool):
    """J^+ b for a full-row-rank J: solve(J, b) if square, J^T (J J^T)^-1 b otherwise."""
    if square:
        return cs.solve(J, b, "qr")
    return cs.mtimes(J.T, cs.solve(cs.mtimes(J, J.T), b, "qr"))


def ik_functions(cm: CompiledModel) -> dict:
    """MX functions of the IK Newton step and of the rate / acceleration kinematics.

    One call each (generated dense QR inside CasADi): ``newton(q, t, y) -> (G, dq)`` with
    dq = [Phi_q; y_q]^+ G, and ``rates(q, t, y_dot, y_ddot, fext) -> (qdot, qddot, theta,
    theta_dot, theta_ddot)``.
    """
    c = model_cache(cm)
    if "ik" in c:
        return c["ik"]
    import casadi as cs
    sz = cm.sizes
    n, r = sz.n, sz.r
    rows = sz.s + r
    square = rows == n and getattr(cm, "constraint_rank", sz.s) == sz.s
    # least squares (SVD) also where some output row is never movable (a planar arm's 3-D
    # point): [Phi_q; y_q] is then singular everywhere and has no QR solve
    redundant = getattr(cm, "constraint_rank", sz.s) < sz.s or rows > n or output_kinematic_rank(cm) < r
    q = cs.MX.sym("q", n); t = cs.MX.sym("t"); y = cs.MX.sym("y", r)
    yd = cs.MX.sym("yd", r); ydd = cs.MX.sym("ydd", r); fext = cs.MX.sym("fext", 3 * sz.nf)
    G = cs.vertcat(cm.constraints(q, t), cm.output(q) - y)
    J = cs.vertcat(cm.constraint_jacobian(q, t), cm.output_jacobian(q))
    funcs = {"redundant": redundant}
    if not redundant:
        funcs["newton"] = cs.Function("ik_newton", [q, t, y], [G, _min_norm_solve(cs, J, G, square)])
        qd = _min_norm_solve(cs, J, cs.vertcat(-cm.constraint_time_derivatives(q, t)[0], yd), square)
        gamma = cm.velocity_terms(q, qd, t, fext)[1]
        qdd = _min_norm_solve(cs, J, cs.vertcat(gamma, ydd - output_functions(cm)(q, qd)), square)
        rf = revolute_functions(cm)
        th, thd = rf["rates"](q, qd)
        thdd = cs.mtimes(rf["J"](q), qdd) + rf["acc_term"](q, qd)
        funcs["rates"] = cs.Function("ik_rates", [q, t, yd, ydd, fext], [qd, qdd, th, thd, thdd])
    funcs["G"] = cs.Function("ik_G", [q, t, y], [G, J])
    c["ik"] = funcs
    return funcs


def _newton_step(cm, funcs, q, t, y):
    """(G, dq) at q; least squares (numpy) when the constraints are redundant."""
    if "newton" in funcs:
        try:
            G, dq = funcs["newton"](q, t, y)
            return np.array(G).ravel(), np.array(dq).ravel()
        except RuntimeError:      # singular QR: fall back to the SVD least-squares step
            pass
    G, J = funcs["G"](q, t, y)
    G = np.array(G).ravel()
    return G, np.linalg.lstsq(np.array(J), G, rcond=None)[0]


def _check_conditioning(cm, q, t, cond_max, target):
    ratio = kinematic_conditioning(cm, q, t)
    if ratio < 1.0 / cond_max:
        raise WorkspaceError(f"target y = {target} of model {cm.model.name!r}: the kinematics "
                             f"[Phi_q; y_q] is singular there (sigma_min/sigma_max = {ratio:.2e}); "
                             "the target is at the workspace boundary", time=float(t))


def inverse_kinematics(cm: CompiledModel, y_target, q_guess, t: float = 0.0, *, tol: float = 1e-13,
                       max_iter: int = 50, cond_max: float = 1e8,
                       check_singular: bool = True) -> np.ndarray:
    """Coordinates q (n,) with Phi(q, t) = 0 and y(q) = y_target, by least-change Newton.

    Parameters
    ----------
    cm : CompiledModel
    y_target : array_like (r,)
        Output to reach (m).
    q_guess : array_like (n,)
        Starting point (e.g. the previous solution along a path).
    t : float
        Time (s) for rheonomic constraints.
    tol : float
        Convergence threshold on max |[Phi; y - y_target]|.
    max_iter : int
        Newton iteration cap.
    cond_max : float
        Largest accepted condition number of [Phi_q; y_q] (over its expected rank) at the
        solution.
    check_singular : bool
        Check the conditioning at the solution (one SVD).

    Raises
    ------
    WorkspaceError
        When Newton does not converge (target out of reach) or the stacked Jacobian is
        singular (a kinematic singularity); the message names the target.
    """
    sz = cm.sizes
    y_target = check_vector(y_target, sz.r, "y_target")
    q = check_vector(q_guess, sz.n, "q_guess").copy()
    funcs = ik_functions(cm)
    target = np.array2string(y_target, precision=6)
    G, dq = _newton_step(cm, funcs, q, t, y_target)
    res = np.abs(G).max()
    for it in range(max_iter):
        if res < tol:
            break
        if not np.all(np.isfinite(dq)):
            raise WorkspaceError(f"target y = {target} of model {cm.model.name!r}: singular Newton "
                                 f"matrix [Phi_q; y_q] at iteration {it}", time=float(t))
        alpha = 1.0
        for _ in range(30):          # backtracking on max |G|
            q_new = q - alpha * dq
            G_new, dq_new = _newton_step(cm, funcs, q_new, t, y_target)
            res_new = np.abs(G_new).max()
            if np.isfinite(res_new) and (res_new < res or res_new < tol):
                break
            alpha *= 0.5
        else:
            break
        q, G, dq, res = q_new, G_new, dq_new, res_new
    if not res < 1e3 * tol:
        raise WorkspaceError(f"target y = {target} of model {cm.model.name!r} is unreachable: Newton on "
                             f"[Phi; y - y_target] stopped at max residual {res:.3e} after {max_iter} "
                             "iterations", time=float(t))
    if check_singular:
        _check_conditioning(cm, q, t, cond_max, target)
    return q


def _output_rank_at(cm: CompiledModel, q, t: float) -> int:
    """Rank of y_q on the motions Z = null(Phi_q) at q (rtol 1e-9, floor 1e-12 |y_q|)."""
    G = np.array(cm.constraint_jacobian(q, t)).reshape(-1, cm.sizes.n)
    Yq = np.array(cm.output_jacobian(q)).reshape(-1, cm.sizes.n)
    if G.size:
        _, sv, Vt = np.linalg.svd(G)
        Z = Vt[int(np.sum(sv > 1e-9 * max(1.0, sv.max()))):].T
    else:
        Z = np.eye(cm.sizes.n)
    if not Yq.size or not Z.size:
        return 0
    sv = np.linalg.svd(Yq @ Z, compute_uv=False)
    floor = 1e-12 * np.linalg.norm(Yq, 2)
    return int(np.sum((sv > 1e-9 * sv[0]) & (sv > floor))) if sv[0] > 0 else 0


def generic_rank(cm: CompiledModel, rank_at, full: int, memo_key: tuple, t: float = 0.0, *,
                 samples: int = 3, seed: int = 0) -> int:
    """The largest ``rank_at(q)`` over the reference configuration and ``samples`` seeded random
    postures (q_ref + N(0, 0.05^2) projected onto Phi = 0), stopping at ``full``, so that a
    singular reference configuration (a stretched arm) does not lower it; memoized per model
    under ``memo_key`` (deterministic: a study builds many controllers of one model)."""
    from .initial_state import project_positions
    from .joint_coordinates import reference_configuration
    memo = model_cache(cm).setdefault("generic_rank", {})
    key = (*memo_key, float(t), int(samples), int(seed))
    if key not in memo:
        q0 = reference_configuration(cm)
        best = rank_at(q0)
        rng = np.random.default_rng(seed)
        for _ in range(samples):
            if best >= full:
                break
            try:
                qq = project_positions(cm, q0 + 0.05 * rng.standard_normal(q0.size), t)
            except Exception:         # noqa: BLE001 - a failed projection says nothing about the rank
                continue
            best = max(best, rank_at(qq))
        memo[key] = best
    return memo[key]


def output_kinematic_rank(cm: CompiledModel, t: float = 0.0, *, samples: int = 3, seed: int = 0) -> int:
    """The outputs' rank at a generic posture (:func:`generic_rank` of the rank of y_q on the
    motions null(Phi_q)): r when every row can be moved, less when some can never be (a planar
    arm's out-of-plane row, a point on its joint's axis)."""
    return generic_rank(cm, lambda q: _output_rank_at(cm, q, t), cm.sizes.r, ("output_kinematic",), t,
                        samples=samples, seed=seed)


def kinematic_conditioning(cm: CompiledModel, q, t: float = 0.0, *, rank: int | None = None) -> float:
    """sigma_min / sigma_max of the stacked kinematics [Phi_q; y_q] (s + r, n) at q, sigma_min
    being its singular value at the expected rank min(n, rank Phi_q + rank), ``rank`` the
    outputs' rank at a generic posture (default :func:`output_kinematic_rank`: r when every
    row can be moved; a planar arm's 3-D point has 2); 0 where that rank is missing.  A kinematic singularity of the outputs (an
    arm stretched straight, a wrist with two axes aligned) has it at rounding level
    (~1e-17): there an output direction that other postures move cannot be moved, and
    tracking a path through it asks for unbounded velocities and torques."""
    q = check_vector(q, cm.sizes.n, "q")
    J = np.vstack([np.array(cm.constraint_jacobian(q, t)), np.array(cm.output_jacobian(q))])
    sv = np.linalg.svd(J, compute_uv=False)
    g = output_kinematic_rank(cm, t) if rank is None else int(rank)
    k = min(cm.sizes.n, getattr(cm, "constraint_rank", cm.sizes.s) + g)
    if sv.size < k or not sv[0] > 0.0:
        return 0.0
    return float(sv[k - 1] / sv[0])


def output_rates_to_velocities(cm: CompiledModel, q, y_dot, t: float = 0.0, *,
                               cond_max: float = 1e8) -> np.ndarray:
    """qdot (n,) with Phi_q qdot + Phi_t = 0 and y_q qdot = y_dot (minimum norm if underdetermined).

    Parameters
    ----------
    cm : CompiledModel
    q : array_like (n,)
        Coordinates (m, Euler parameters).
    y_dot : array_like (r,)
        Output rates (m/s, rad/s).
    t : float
        Time (s) for rheonomic constraints.
    cond_max : float
        Singular values of [Phi_q; y_q] below sigma_max / cond_max are treated as zero
        (truncated least squares), so that a near-singular configuration gives no huge qdot.

    Raises
    ------
    WorkspaceError
        When q is a kinematic singularity of the outputs (see :func:`kinematic_conditioning`)
        and the rates cannot be met there: the truncated solution misses the equations by more
        than 1e-9 of their size plus 1e-12 (m/s, rad/s: so that a rounding-level rate, e.g. the
        finite-difference rate of a constant path, is no error).
    """
    q = check_vector(q, cm.sizes.n, "q")
    y_dot = check_vector(y_dot, cm.sizes.r, "y_dot")
    J = np.vstack([np.array(cm.constraint_jacobian(q, t)), np.array(cm.output_jacobian(q))])
    Phi_t = np.array(cm.constraint_time_derivatives(q, t)[0]).ravel()
    b = np.concatenate([-Phi_t, y_dot])
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    keep = sv > (sv[0] / cond_max if sv.size else 0.0)
    qd = Vt[keep].T @ ((U[:, keep].T @ b) / sv[keep])
    k = min(cm.sizes.n, getattr(cm, "constraint_rank", cm.sizes.s) + cm.sizes.r)
    if int(keep.sum()) < k:
        resid = float(np.abs(J @ qd - b).max())
        if resid > 1e-9 * float(np.abs(b).max()) + 1e-12:      # 1e-12 m/s (rad/s): rounding-level rates
            g = output_kinematic_rank(cm, t)
            if int(keep.sum()) >= min(cm.sizes.n, getattr(cm, "constraint_rank", cm.sizes.s) + g):
                why = (f"the joints move the {cm.sizes.r} output rows in only {g} independent direction(s) at "
                       "any posture, and these rates need another; track rates in the directions they can move")
            else:
                why = (f"the kinematics [Phi_q; y_q] is singular there (sigma_min/sigma_max = "
                       f"{kinematic_conditioning(cm, q, t, rank=g):.2e}, a "
                       "kinematic singularity of the outputs); start from another configuration")
            raise WorkspaceError(
                f"output rates y_dot = {np.array2string(y_dot, precision=6)} of model {cm.model.name!r} "
                f"cannot be met at this configuration (the rate equations are missed by {resid:.2e}): {why}",
                time=float(t))
    return qd
