"""Consistent initial states: least-change projection of q0 onto Phi = 0 and of qdot0
onto Phi_q qdot + Phi_t = 0 (the paper's tables print q0 with rounded digits).

Projection policy
-----------------
A projection is meant to repair rounding, not to pick another configuration: the
serial arm's q0 with both bars 10 m away from the pinning joint is otherwise
"projected" onto a different configuration (|dq| = 14.2).  :func:`consistent_initial_state` therefore refuses (typed
:class:`~sioc.errors.InitialStateError` naming the size of the correction) when
the Euclidean norm of the position correction |q - q0| exceeds
``max_correction`` (default :data:`MAX_PROJECTION` = 1e-2, in the mixed units of
q: metres for centroids, dimensionless for Euler parameters, where 0.01 is about
1.1 degrees), unless ``allow_large_projection=True``.  The default comes from the
bundled robots: the serial arm's printed q0 needs |dq| = 9.6e-6, the delta
robot's Table III q0 (4 printed digits) needs 1.43e-3 (translational variant;
1.41e-3 for the paper variant), so 1e-2 leaves a margin of 7 over the largest
bundled rounding correction.  :func:`project_measurement` applies the same policy
to a measured state handed to a controller, raising
:class:`~sioc.errors.MeasurementError`.

Only the independent constraint rows kept at compile time are used (see
:class:`~sioc.compiled.functions.CompiledModel`), so redundant joints do not make
the least-squares problems rank deficient.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InitialStateError, MeasurementError, OptionsError
from .functions import CompiledModel, check_time, check_vector

__all__ = ["InitialState", "consistent_initial_state", "project_positions", "project_velocities",
           "project_measurement", "check_vector", "MAX_PROJECTION"]

#: Default largest accepted position correction |q - q0| (Euclidean, mixed units of q;
#: see the module docstring for how it was chosen).
MAX_PROJECTION = 1e-2


@dataclass(frozen=True)
class InitialState:
    """A state on the constraint manifold.

    Attributes
    ----------
    t : float
        Time (s).
    q, qdot : ndarray (n,)
        Coordinates and velocities satisfying Phi(q, t) = 0, Phi_q qdot + Phi_t = 0.
    p : ndarray (n,)
        Momentum M(q) qdot.
    lam : ndarray (s,)
        Lagrange multipliers of the index-1 system at (q, qdot), zero input, one per
        independent constraint row.
    q_correction, qdot_correction : float
        Euclidean norm of the change made by the projections.
    """

    t: float
    q: np.ndarray
    qdot: np.ndarray
    p: np.ndarray
    lam: np.ndarray
    q_correction: float
    qdot_correction: float

    def report(self) -> str:
        return (f"initial state projected onto the constraints: |dq| = {self.q_correction:.3e}, "
                f"|dqdot| = {self.qdot_correction:.3e}")


def _row_owners(cm: CompiledModel, res: np.ndarray, k: int = 3) -> str:
    rows = cm.constraint_rows()
    order = np.argsort(-np.abs(res))[:k]
    return ", ".join(f"{rows[i].owner} ({rows[i].kind} row {rows[i].index}: {res[i]:.2e})" for i in order)


def _check_tolerance(value, what: str, error) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise error(f"{what} must be a positive number, got {value!r}") from None
    if not v > 0:           # rejects NaN too
        raise error(f"{what} must be a positive number, got {value!r}")
    return v


def _largest_moves(q_new: np.ndarray, q_old: np.ndarray, cm: CompiledModel, k: int = 3) -> str:
    names = [b.name for b in cm.model.bodies]
    dq = q_new - q_old
    per = np.array([np.linalg.norm(dq[7 * b:7 * b + 7]) for b in range(len(names))])
    order = np.argsort(-per)[:k]
    return ", ".join(f"{names[b]} ({per[b]:.3g})" for b in order if per[b] > 0)


def _dropped_rows_hold(cm: CompiledModel, q: np.ndarray, t: float, res: np.ndarray,
                       value_tol: float = 1e-8) -> np.ndarray:
    """Return q if the rows dropped as redundant also vanish there, else InitialStateError.

    A row whose gradient depends on the kept ones but whose value does not vanish
    (a joint placed inconsistently with another on the same body points) makes the
    constraints contradictory, not redundant."""
    if not cm.dropped_rows:
        return q
    drop = list(cm.dropped_rows)
    phi = np.array(cm.full_constraints(q, t)).ravel()[drop]
    kres = float(np.abs(res).max()) if res.size else 0.0
    bad = np.flatnonzero(~(np.abs(phi) <= value_tol + 100.0 * kres))
    if bad.size:
        rows = [cm.model.constraint_rows()[drop[i]] for i in bad]
        worst = ", ".join(f"{r.owner} ({r.kind} row {r.index}: {phi[i]:.2e})" for r, i in zip(rows, bad))
        raise InitialStateError(
            f"the constraints of model {cm.model.name!r} are contradictory: rows dropped at compile time "
            f"as redundant do not vanish on the manifold of the others: {worst} (involving "
            f"{cm.redundant_constraints()})")
    return q


def _min_norm(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The minimum-norm solution x of J x = r (J (s, n) of full row rank): x = J^T (J J^T)^-1 r,
    about 8x faster than ``lstsq``'s SVD for the delta's 46 x 49 Phi_q; kept only when it
    solves the system to 1e-10 relative (checked), otherwise (a rank-deficient or
    ill-conditioned J) the SVD least-squares solution as without ``maps``."""
    from scipy.linalg import lapack
    # Cholesky of the SPD J J^T by LAPACK directly (numpy.linalg.solve's overhead was ~3x the
    # work at these sizes: 62 -> ~20 us per projection on the TriFinger's 18 x 21 Phi_q)
    c, y, info = lapack.dposv(J @ J.T, r, lower=True)
    x = J.T @ y if info == 0 else None
    if x is not None and math.isfinite(float(x.sum())):
        e = J @ x
        e -= r
        if float(np.linalg.norm(e, np.inf)) <= 1e-10 * max(float(np.linalg.norm(r, np.inf)), 1e-300):
            return x
    return np.linalg.lstsq(J, r, rcond=None)[0]


def project_positions(cm: CompiledModel, q0, t: float = 0.0, tol: float = 1e-13,
                      max_iter: int = 50, *, maps=None) -> np.ndarray:
    """Least-change Newton projection: q <- q - Phi_q^+ Phi until |Phi| < tol.

    No limit on the size of the correction: callers apply the projection policy
    (:func:`consistent_initial_state`, :func:`project_measurement`).

    Parameters
    ----------
    cm : CompiledModel
    q0 : array_like (n,)
        Coordinates to project.
    t : float
        Time (s) of the constraints.
    tol : float
        Target max |Phi| (m or dimensionless).
    max_iter : int
        Newton iterations.
    maps : callable, optional
        :func:`sioc.compiled.state_maps.state_maps` of ``cm`` (generated C) for Phi and
        Phi_q, instead of the CasADi functions (same values; for per-step callers), and
        the Newton step by the normal equations (:func:`_min_norm`, the same minimum-norm
        step to rounding) instead of the SVD.

    Returns
    -------
    q : ndarray (n,)

    Raises
    ------
    InitialStateError
        If q0 is malformed or Newton does not reach the manifold (the message names
        the constraint rows with the largest residuals).
    """
    n = cm.sizes.n
    q = check_vector(q0, n, "q0", InitialStateError).copy()
    if maps is None:
        def phi(x): return np.array(cm.constraints(x, t)).ravel()
        def jac(x): return np.array(cm.constraint_jacobian(x, t)).reshape(cm.sizes.s, n)

        def step(J, r): return np.linalg.lstsq(J, r, rcond=None)[0]
    else:
        def phi(x): return maps(x, t)[0].copy()
        def jac(x): return maps(x, t)[1].copy()
        step = _min_norm
    res = phi(q)
    start = np.abs(res).max() if res.size else 0.0
    for _ in range(max_iter):
        if res.size == 0 or np.abs(res).max() < tol:
            return _dropped_rows_hold(cm, q, t, res)
        Jq = jac(q)
        dq = step(Jq, res)
        q = q - dq
        res = phi(q)
        if not np.all(np.isfinite(res)) or np.abs(res).max() > 1e3 * max(1.0, start):
            break
    if res.size and np.all(np.isfinite(res)) and np.abs(res).max() < 1e3 * tol:
        return _dropped_rows_hold(cm, q, t, res)
    raise InitialStateError(
        f"q0 cannot be projected onto the constraints of model {cm.model.name!r}: "
        f"largest residuals after {max_iter} Newton iterations: {_row_owners(cm, res)}")


def project_velocities(cm: CompiledModel, q, qdot0, t: float = 0.0, *, maps=None) -> np.ndarray:
    """Least-change projection of qdot0 (n,) onto Phi_q(q, t) qdot + Phi_t = 0 (kept rows);
    ``maps`` as in :func:`project_positions`."""
    n = cm.sizes.n
    qdot0 = check_vector(qdot0, n, "qdot0", InitialStateError)
    if maps is None:
        Jq = np.array(cm.constraint_jacobian(q, t)).reshape(cm.sizes.s, n)
        Phi_t = np.array(cm.constraint_time_derivatives(q, t)[0]).ravel()
    else:
        _, Jq, Phi_t, _ = maps(q, t)
    res = Jq @ qdot0 + Phi_t
    corr = np.linalg.lstsq(Jq, res, rcond=None)[0] if maps is None else _min_norm(Jq, res)
    return qdot0 - corr


def _projected_within(cm, q_raw, t, max_correction, allow, error, what, maps=None):
    """project_positions plus the projection policy; returns (q, |q - q_raw|)."""
    max_correction = _check_tolerance(max_correction, "max_correction", error)
    try:
        q = project_positions(cm, q_raw, t, maps=maps)
    except InitialStateError as exc:
        if error is InitialStateError:
            raise
        raise error(f"{what} is off the constraint manifold and cannot be projected: {exc}") from exc
    corr = float(np.linalg.norm(q - q_raw))
    if corr > max_correction and not allow:
        raise error(
            f"{what} of model {cm.model.name!r} is far from the constraint manifold: projecting it "
            f"moves q by |dq| = {corr:.3g} > max_correction = {max_correction:g} (largest moves: "
            f"{_largest_moves(q, q_raw, cm)}); the projection would choose a different "
            "configuration. Give a consistent q, or pass allow_large_projection=True to accept it")
    return q, corr


def consistent_initial_state(cm: CompiledModel, q0=None, qdot0=None, t0: float = 0.0,
                             u0=None, sigma0=None, *, max_correction: float = MAX_PROJECTION,
                             allow_large_projection: bool = False) -> InitialState:
    """Project (q0, qdot0) onto the constraint manifold and compute p0 and lambda0.

    Parameters
    ----------
    cm : CompiledModel
    q0 : array_like (n,), optional
        Coordinates; default: the bodies' initial poses.
    qdot0 : array_like (n,), optional
        Velocities; default zero.
    t0 : float
        Initial time (s).
    u0, sigma0 : array_like, optional
        Input and disturbance used for the initial multipliers (default zero).
    max_correction : float
        Largest accepted |q - q0| (Euclidean, mixed units of q), default
        :data:`MAX_PROJECTION` (see the module docstring).
    allow_large_projection : bool
        Accept a larger correction (a deliberately rough q0).

    Raises
    ------
    InitialStateError
        For malformed inputs, a q0 that cannot be projected, or a correction larger
        than ``max_correction`` (the message gives its size).
    OptionsError
        If ``cm`` is not a :class:`CompiledModel` or ``t0`` is not a finite number.
    """
    if not isinstance(cm, CompiledModel):
        raise OptionsError(f"consistent_initial_state needs a CompiledModel (see sioc.compile_model), "
                           f"got {type(cm).__name__}")
    t0 = check_time(t0, "t0")
    n = cm.sizes.n
    q_raw = cm.model.q0() if q0 is None else check_vector(q0, n, "q0", InitialStateError)
    q, corr = _projected_within(cm, q_raw, t0, max_correction, allow_large_projection,
                                InitialStateError, "q0")
    qd_raw = np.zeros(n) if qdot0 is None else check_vector(qdot0, n, "qdot0", InitialStateError)
    qd = project_velocities(cm, q, qd_raw, t0)
    p = np.array(cm.mass_matrix(q)) @ qd
    _, lam = cm.accelerations(q, qd, t0, u0, sigma0)
    return InitialState(float(t0), q, qd, p, lam, corr, float(np.linalg.norm(qd - qd_raw)))


def project_measurement(cm: CompiledModel, q, t: float, qdot=None, *,
                        max_correction: float = MAX_PROJECTION,
                        allow_large_projection: bool = False, maps=None):
    """Project a measured state onto the constraint manifold, with the projection policy.

    For controllers: a measurement slightly off the manifold (noise, a plant with
    compliant joints) is repaired; one whose projection would move q by more than
    ``max_correction`` (a wrong or corrupted measurement, which would otherwise
    flip the sign of the control) is refused.

    Parameters
    ----------
    cm : CompiledModel
    q : array_like (n,)
        Measured coordinates.
    t : float
        Measurement time (s).
    qdot : array_like (n,), optional
        Measured velocities, projected onto the tangent space at the projected q.
    max_correction, allow_large_projection
        As in :func:`consistent_initial_state`.
    maps : callable, optional
        As in :func:`project_positions` (generated C for the per-step projection).

    Returns
    -------
    q : ndarray (n,)
        Projected coordinates.
    qdot : ndarray (n,) or None
        Projected velocities (None if not given).
    correction : float
        |q_projected - q|.

    Raises
    ------
    MeasurementError
        Malformed, non-finite, unprojectable, or too far from the manifold (the
        message gives the size of the correction).
    """
    n = cm.sizes.n
    q_raw = check_vector(q, n, f"measured q at t = {t}", MeasurementError)
    qp, corr = _projected_within(cm, q_raw, t, max_correction, allow_large_projection,
                                 MeasurementError, f"measured q at t = {t}", maps)
    qd = None
    if qdot is not None:
        qd_raw = check_vector(qdot, n, f"measured qdot at t = {t}", MeasurementError)
        qd = project_velocities(cm, qp, qd_raw, t, maps=maps)
    return qp, qd, corr
