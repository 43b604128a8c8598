"""Public dynamics of a compiled model: forward and inverse dynamics, holding torques,
joint coordinates and the DAE state of a tree robot from its joint coordinates.

Everything is computed from the functions of :class:`sioc.compiled.CompiledModel`
(M(q), Q(q, qdot, t) of eq (6), A(q), W(q), Phi_q over the ``s`` independent rows kept
at compile time), i.e. from the DAE of eqs (1)-(2) of the paper,

    M(q) qdd + Phi_q(q, t)^T lambda = Q(q, qdot, t) + A(q) u + W(q) sigma          (1), (6)
    Phi(q, t) = 0                                                                   (2)

with Q = Q_a - U_q + (1/2) d(qdot^T M)/dq qdot - d(M qdot)/dq qdot (eq 6).  No
robot-specific formula is used.  Units: SI throughout (m, rad, s, kg; inputs in N m for
joint torques, N for forces); lambda is in the units of the constraint rows (N for
position rows, N m for orientation rows).

Inverse dynamics on closed chains
---------------------------------
Given a motion (q, qdot, qdd), the unknowns are u (m) and lambda (s):

    A u - Phi_q^T lambda = b,    b = M qdd - Q - W sigma.

Let Phi_q^T = [Y Z] [R; 0] (QR, Y: n x s, Z: n x (n - s) an orthonormal basis of the
tangent space null(Phi_q)).  Multiplying by Z^T eliminates lambda:
Z^T A u = Z^T b, whose least-squares solution of least norm (SVD) is the returned u;
then lambda = R^{-1} Y^T (A u - b) exactly.  u is unique iff rank(Z^T A) = m, i.e. iff
rank [A, Phi_q^T] = m + s (no combination of inputs is absorbed by the constraints);
with two motors on one joint the rank is m - 1 and the least-norm u shares the torque.
The residual |Z^T (A u - b)| is the generalized force the inputs cannot produce (zero
when the motion is feasible; the paper's delta variant cannot hold itself statically).
This is the same minimizer as the least squares of [A, -Phi_q^T] (u, lambda) = b when u
is unique, which is what ``reproduce/delta.py`` and ``controllers/pd.py`` computed.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .compiled.functions import RANK_CHECK_RTOL, RANK_RTOL, CompiledModel, check_vector
from .compiled.joint_coordinates import model_cache, reference_configuration
from .errors import ConstraintRankError, MeasurementError, ModelError, ShapeError
from .model import quaternion as quat

__all__ = ["ForwardDynamics", "InverseDynamics", "JointCoordinates", "forward_dynamics", "joint_embedding", "ClosedChainJointMap",
           "inverse_dynamics", "holding_torques", "inverse_dynamics_function", "joint_coordinates",
           "coordinate_joints", "state_from_joint_coordinates"]


# ----------------------------------------------------------------------------- results
class ForwardDynamics(NamedTuple):
    """Result of :func:`forward_dynamics` (unpacks as ``qddot, lam, constraint_force``).

    Attributes
    ----------
    qddot : ndarray (n,)
        Generalized accelerations (m/s^2 for centroids, 1/s^2 for Euler parameters).
    lam : ndarray (s,)
        Lagrange multipliers of the ``s`` independent constraint rows kept at compile time
        (:attr:`CompiledModel.kept_rows`); the multipliers of dropped redundant rows are zero.
    constraint_force : ndarray (n,)
        The generalized constraint force -Phi_q^T lambda of eq (1) (independent of which
        redundant rows were dropped).
    """

    qddot: np.ndarray
    lam: np.ndarray
    constraint_force: np.ndarray


@dataclass(frozen=True)
class InverseDynamics:
    """Result of :func:`inverse_dynamics` / :func:`holding_torques`.

    For one state the arrays are (m,), (s,) and the per-sample figures scalars; along a
    trajectory of N states they are (N, m), (N, s) and (N,).

    Attributes
    ----------
    u : ndarray (m,) or (N, m)
        Least-norm inputs (N m / N) reproducing the motion in the least-squares sense.
    lam : ndarray (s,) or (N, s)
        Multipliers of the kept constraint rows for that u (as :func:`forward_dynamics`).
    unique : bool
        True iff u is unique at every sample (rank(Z^T A) = m).
    rank : int or ndarray of int
        rank(Z^T A): the number of independent input directions on the tangent space
        (rank [A, Phi_q^T] = rank + s).
    residual : float or ndarray
        |Z^T (A u - b)|, the part of the required generalized force the inputs cannot give.
    relative_residual : float or ndarray
        residual / |Z^T b| (0 when Z^T b = 0).
    """

    u: np.ndarray
    lam: np.ndarray
    unique: bool
    rank: object
    residual: object
    relative_residual: object

    def consistent(self, rtol: float = 1e-9) -> bool:
        """True iff the motion is reproduced at every sample (relative residual <= rtol)."""
        return bool(np.all(np.asarray(self.relative_residual) <= rtol))


class JointCoordinates(NamedTuple):
    """Result of :func:`joint_coordinates`.

    Attributes
    ----------
    joints : tuple of str
        The revolute and prismatic joints, in model order (:func:`coordinate_joints`).
    kinds : tuple of str
        ``"revolute"`` (rad) or ``"prismatic"`` (m) per joint.
    position : ndarray (k,) or (N, k)
        Angle (rad, in (-pi, pi]; unwrapped along a trajectory) or displacement (m),
        zero at the reference configuration.
    velocity, acceleration : ndarray or None
        Their rates (rad/s, m/s) and second derivatives (rad/s^2, m/s^2) if qdot (and
        qddot) were given.
    """

    joints: tuple
    kinds: tuple
    position: np.ndarray
    velocity: np.ndarray | None
    acceleration: np.ndarray | None


# ----------------------------------------------------------------------------- helpers
def _check_cm(cm):
    if not isinstance(cm, CompiledModel):
        raise ModelError(f"expected a CompiledModel (sioc.compile_model(model)), got {type(cm).__name__}")


def _rows(value, N, size, what, single):
    """(N, size) array from a (size,) or (N, size) value (None -> zeros)."""
    if value is None:
        return np.zeros((N, size))
    if single:
        return check_vector(value, size, what)[None, :]
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ShapeError(f"{what} must be numbers, got {type(value).__name__}") from None
    if arr.shape == (size,):
        arr = np.broadcast_to(arr, (N, size))
    if arr.shape != (N, size):
        raise ShapeError(f"{what} must have shape ({N}, {size}) (or ({size},)), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{what} has non-finite entries at rows {np.flatnonzero(~np.isfinite(arr).all(axis=1)).tolist()}")
    return arr


def _states(cm, q, what="q"):
    """(Q (N, n), single) from q (n,) or (N, n)."""
    n = cm.sizes.n
    arr = np.asarray(q, dtype=float) if not isinstance(q, (str, bytes)) else None
    if arr is None or arr.ndim not in (1, 2) or arr.shape[-1] != n:
        shape = None if arr is None else arr.shape
        raise ShapeError(f"{what} must have shape ({n},) or (N, {n}), got {shape}")
    single = arr.ndim == 1
    if not single and arr.shape[0] == 0:
        raise ShapeError(f"{what} has no samples (shape {arr.shape})")
    return _rows(arr, 1 if single else arr.shape[0], n, what, single), single


def _times(t, N, single):
    tt = np.asarray(t, dtype=float)
    if tt.ndim == 0:
        tt = np.full(N, float(tt))
    if tt.shape != (N,) or not np.all(np.isfinite(tt)):
        raise ShapeError(f"t must be a finite number or an array of shape ({N},), got shape {np.shape(t)}")
    return tt


def _id_terms(cm):
    """CasADi (q, qdot, qddot, t, sigma, fext) -> (b = M qdd - Q - W sigma, A, Phi_q) (cached)."""
    c = model_cache(cm)
    if "id_terms" not in c:
        import casadi as cs
        sz = cm.sizes
        q = cs.SX.sym("q", sz.n); qd = cs.SX.sym("qd", sz.n); qdd = cs.SX.sym("qdd", sz.n)
        t = cs.SX.sym("t"); sig = cs.SX.sym("sigma", sz.d); fext = cs.SX.sym("fext", 3 * sz.nf)
        Q = cm.velocity_terms(q, qd, t, fext)[0]
        b = cs.mtimes(cm.mass_matrix(q), qdd) - Q
        if sz.d:
            b = b - cs.mtimes(cm.disturbance_matrix(q), sig)
        c["id_terms"] = cs.Function("sioc_id_terms", [q, qd, qdd, t, sig, fext],
                                    [b, cs.densify(cm.input_matrix(q)), cs.densify(cm.constraint_jacobian(q, t))])
    return c["id_terms"]


_CHUNK = 64


def _evaluate_terms(cm, N, Q, QD, QDD, tt, SIG, FX):
    """b (N, n), A (N, n, m), Phi_q (N, s, n) at N samples: one call for N = 1, else a
    cached ``map`` over chunks of _CHUNK samples (the last one padded)."""
    sz = cm.sizes
    n, s, m = sz.n, sz.s, sz.m
    f = _id_terms(cm)
    if N == 1:
        out = f(Q[0], QD[0], QDD[0], tt[0], SIG[0], FX[0])
        return (np.array(out[0]).reshape(1, n), np.array(out[1]).reshape(1, n, m),
                np.array(out[2]).reshape(1, s, n))
    c = model_cache(cm)
    if "id_terms_map" not in c:
        c["id_terms_map"] = f.map(_CHUNK)
    F = c["id_terms_map"]
    b, A, J = np.empty((N, n)), np.empty((N, n, m)), np.empty((N, s, n))
    cols = [Q, QD, QDD, tt[:, None], SIG, FX]
    for k0 in range(0, N, _CHUNK):
        k1 = min(N, k0 + _CHUNK)
        idx = np.minimum(np.arange(k0, k0 + _CHUNK), N - 1)
        out = F(*[x[idx].T for x in cols])
        w = k1 - k0
        # dense CasADi outputs, column-major nonzeros: sample-major blocks
        b[k0:k1] = np.array(out[0].nonzeros()).reshape(_CHUNK, n)[:w]
        A[k0:k1] = np.array(out[1].nonzeros()).reshape(_CHUNK, m, n)[:w].transpose(0, 2, 1)
        J[k0:k1] = np.array(out[2].nonzeros()).reshape(_CHUNK, n, s)[:w].transpose(0, 2, 1)
    return b, A, J


def _fext_rows(cm, fext, tt, single):
    nf3 = 3 * cm.sizes.nf
    if fext is None:
        return np.array([cm.point_force_values(float(x)) for x in tt]).reshape(tt.size, nf3)
    return _rows(fext, tt.size, nf3, "fext", single)


# ----------------------------------------------------------------------------- forward
def forward_dynamics(cm: CompiledModel, q, qdot, u=None, t: float = 0.0, sigma=None, fext=None) -> ForwardDynamics:
    """Accelerations and constraint forces of the DAE (eqs 1, 2 and 6) at one state.

    Solves the index-1 system [M Phi_q^T; Phi_q 0] [qdd; lambda] = [Q + A u + W sigma; gamma]
    with gamma = -d(Phi_q qdot)/dq qdot - 2 Phi_qt qdot - Phi_tt (the second derivative of
    eq 2), over the ``s`` independent constraint rows kept at compile time, so models with
    redundant rows (planar loops of 3-D joints, duplicated hinges) are handled.

    Parameters
    ----------
    cm : CompiledModel
    q, qdot : array_like (n,)
        Coordinates and velocities (consistent with eq 2 for a physical answer).
    u : array_like (m,), optional
        Inputs (N m / N); default zero.
    t : float
        Time (s).
    sigma : array_like (d,), optional
        Disturbances; default zero.
    fext : array_like (3 nf,), optional
        Point-force values (N); default the model's forces at t.

    Returns
    -------
    ForwardDynamics
        ``(qddot (n,), lam (s,), constraint_force (n,))``.

    Raises
    ------
    ShapeError
        Wrong sizes or non-finite entries.
    ConstraintRankError
        At a singular configuration (the kept rows became dependent), naming the joints.
    """
    _check_cm(cm)
    qdd, lam = cm.accelerations(q, qdot, t, u, sigma, fext)
    Jq = np.array(cm.constraint_jacobian(np.asarray(q, float), t)).reshape(cm.sizes.s, cm.sizes.n)
    return ForwardDynamics(qdd, lam, -Jq.T @ lam)


# ----------------------------------------------------------------------------- inverse
def inverse_dynamics(cm: CompiledModel, q, qdot, qddot, t=0.0, sigma=None, fext=None, *,
                     rank_rtol: float = RANK_RTOL) -> InverseDynamics:
    """Least-norm inputs u for a motion, at one state or along a trajectory (eqs 1, 6).

    Solves A u - Phi_q^T lambda = M qdd - Q - W sigma for (u, lambda): u is the
    least-norm least-squares solution of the tangent-space equations Z^T A u = Z^T b
    and lambda follows exactly (module docstring), so it serves open and closed chains,
    redundant actuation (``unique`` False) and motions the inputs cannot produce
    (``residual`` > 0).

    Parameters
    ----------
    cm : CompiledModel
    q, qdot, qddot : array_like (n,) or (N, n)
        Coordinates, velocities and accelerations (one state or N samples of a
        trajectory; qdot and qddot may be (n,) to broadcast).
    t : float or array_like (N,)
        Time(s) (s).
    sigma : array_like (d,) or (N, d), optional
        Known disturbances (default zero).
    fext : array_like (3 nf,) or (N, 3 nf), optional
        Point-force values (N); default the model's forces at t.
    rank_rtol : float
        A singular value of Z^T A at most rank_rtol times the largest counts as zero.

    Returns
    -------
    InverseDynamics
        u (m,) / (N, m) in N m or N, lam, unique, rank, residual, relative_residual.

    Raises
    ------
    ShapeError
        Wrong sizes or non-finite entries.
    ConstraintRankError
        If the kept constraint rows are dependent at a sample (singular configuration).
    """
    _check_cm(cm)
    sz = cm.sizes
    n, s, m, d = sz.n, sz.s, sz.m, sz.d
    Q, single = _states(cm, q)
    N = Q.shape[0]
    QD = _rows(qdot, N, n, "qdot", single)
    QDD = _rows(qddot, N, n, "qddot", single)
    tt = _times(t, N, single)
    SIG = _rows(sigma, N, d, "sigma", single)
    FX = _fext_rows(cm, fext, tt, single)
    b, A, J = _evaluate_terms(cm, N, Q, QD, QDD, tt, SIG, FX)               # (N,n), (N,n,m), (N,s,n)
    Y, R1 = np.linalg.qr(J.transpose(0, 2, 1))                               # Phi_q^T = Y R1
    if s:
        dR = np.abs(np.diagonal(R1, axis1=1, axis2=2))
        ratio = dR.min(axis=1) / np.maximum(dR.max(axis=1), 1e-300)
        bad = np.flatnonzero(~(ratio > RANK_CHECK_RTOL))
        if bad.size:
            k = int(bad[0])
            cm.check_constraint_rank(Q[k], float(tt[k]), time=float(tt[k]))
            raise ConstraintRankError(f"model {cm.model.name!r}: Phi_q is singular at sample {k} "
                                      f"(t = {tt[k]:.6g} s)", time=float(tt[k]), residual=float(ratio[k]))
    # tangent-space parts P A, P b with P = Z Z^T = I - Y Y^T: same least-squares problem,
    # singular values and residual as Z^T A u = Z^T b (Z has orthonormal columns)
    Yt = Y.transpose(0, 2, 1)
    ZA = A - Y @ (Yt @ A)                                                    # (N, n, m)
    Zb = b - (Y @ (Yt @ b[..., None]))[..., 0]                               # (N, n)
    if m:
        U_, S, Vt = np.linalg.svd(ZA, full_matrices=False)
        Smax = S[:, :1] if S.shape[1] else np.zeros((N, 1))
        keep = S > rank_rtol * Smax
        rank = keep.sum(axis=1)
        inv = np.where(keep, 1.0 / np.where(keep, S, 1.0), 0.0)
        u = np.einsum("kji,kj->ki", Vt, inv * np.einsum("kij,ki->kj", U_, Zb))
    else:
        u = np.zeros((N, 0)); rank = np.zeros(N, int)
    Au_b = (A @ u[..., None])[..., 0] - b                                    # = Phi_q^T lambda
    lam = np.linalg.solve(R1, Yt @ Au_b[..., None])[..., 0] if s else np.zeros((N, 0))
    resid = np.linalg.norm((ZA @ u[..., None])[..., 0] - Zb, axis=1)
    scale = np.linalg.norm(Zb, axis=1)
    rel = np.where(scale > 0, resid / np.where(scale > 0, scale, 1.0), 0.0)
    unique = bool(np.all(rank == m))
    if single:
        return InverseDynamics(u[0], lam[0], unique, int(rank[0]), float(resid[0]), float(rel[0]))
    return InverseDynamics(u, lam, unique, rank.astype(int), resid, rel)


def holding_torques(cm: CompiledModel, q, t=0.0, sigma=None, fext=None) -> InverseDynamics:
    """Static inputs holding the configuration(s) q at rest on the constraint manifold.

    :func:`inverse_dynamics` with qdot = qddot = 0: A u - Phi_q^T lambda = U_q - Q_a(q, 0)
    - W sigma (eqs 1, 6; gravity and elastic potential, point forces at t).  ``residual``
    > 0 means the inputs cannot balance the static forces (unactuated directions loaded).

    Parameters
    ----------
    q : array_like (n,) or (N, n)
    t, sigma, fext
        As in :func:`inverse_dynamics`.

    Returns
    -------
    InverseDynamics
        ``u`` in N m / N.
    """
    _check_cm(cm)
    zero = np.zeros(cm.sizes.n)
    return inverse_dynamics(cm, q, zero, zero, t, sigma, fext)


def inverse_dynamics_function(cm: CompiledModel):
    """CasADi function (q, qdot, qddot, t, sigma, fext) -> u (m,) for batch evaluation (``map``).

    The fast path of the PD feed-forward (:mod:`sioc.controllers.pd`): solves
    [A, -Phi_q^T] (u, lambda) = M qdd - Q - W sigma exactly when the matrix is square and
    regular, else by the normal equations with a 1e-12 Tikhonov term.  Where u is unique
    it equals :func:`inverse_dynamics` (tests); for redundant actuation use
    :func:`inverse_dynamics`, which gives the least-norm u and reports the rank.
    """
    _check_cm(cm)
    c = model_cache(cm)
    if "id_function" in c:
        return c["id_function"]
    import casadi as cs
    sz = cm.sizes
    n, s, m, d = sz.n, sz.s, sz.m, sz.d
    if m == 0:
        raise ModelError(f"model {cm.model.name!r} has no inputs")
    q = cs.MX.sym("q", n); qd = cs.MX.sym("qd", n); qdd = cs.MX.sym("qdd", n); t = cs.MX.sym("t")
    sig = cs.MX.sym("sigma", d); fext = cs.MX.sym("fext", 3 * sz.nf)
    Q = cm.velocity_terms(q, qd, t, fext)[0]
    b = cs.mtimes(cm.mass_matrix(q), qdd) - Q
    if d:
        b = b - cs.mtimes(cm.disturbance_matrix(q), sig)
    B = cs.horzcat(cm.input_matrix(q), -cm.constraint_jacobian(q, t).T)
    if m + s == n and getattr(cm, "constraint_rank", s) == s:
        z = cs.solve(B, b, "qr")
    else:
        z = cs.solve(cs.mtimes(B.T, B) + 1e-12 * cs.MX.eye(m + s), cs.mtimes(B.T, b), "qr")
    f = cs.Function("feedforward", [q, qd, qdd, t, sig, fext], [z[:m]])
    c["id_function"] = f
    return f


# ----------------------------------------------------------------------------- joints
def coordinate_joints(cm: CompiledModel) -> tuple[str, ...]:
    """Names of the revolute and prismatic joints (the joint coordinates), in model order."""
    _check_cm(cm)
    return tuple(j.name for j in cm.model.joints if j.kind in ("revolute", "prismatic"))


def _reference_q(cm, reference):
    if reference is None:
        return reference_configuration(cm), "default"
    r = check_vector(reference, cm.sizes.n, "reference configuration")
    r = r.copy()
    for b in range(len(cm.model.bodies)):
        e = r[7 * b + 3:7 * b + 7]
        ne = np.linalg.norm(e)
        if ne < 1e-12:
            raise ModelError(f"reference configuration: body {cm.model.bodies[b].name!r} has zero Euler parameters")
        r[7 * b + 3:7 * b + 7] = e / ne
    phi = np.abs(np.array(cm.full_constraints(r, 0.0))).ravel()
    if phi.size and phi.max() > 1e-8:
        rows = cm.model.constraint_rows()
        worst = int(np.argmax(phi))
        raise ModelError(f"reference configuration violates the constraints of model {cm.model.name!r} by "
                         f"{phi.max():.3g} (row {worst} of {rows[worst].owner!r}); project it first "
                         "(sioc.compiled.project_positions)")
    return r, r.tobytes()


def _rot(q_ref, model, body):
    if body is None:
        return np.eye(3)
    b = model.body_index(body)
    return np.asarray(quat.rotation_matrix(q_ref[7 * b + 3:7 * b + 7]), float)


def _point(q_ref, model, body, p):
    if body is None:
        return np.asarray(p, float)
    b = model.body_index(body)
    return q_ref[7 * b:7 * b + 3] + _rot(q_ref, model, body) @ np.asarray(p, float)


def _prismatic_ref(q_ref, model, j):
    """Slide value (P_j - P_i) . a at the reference configuration (m)."""
    d = _point(q_ref, model, j.body_j, j.point_j) - _point(q_ref, model, j.body_i, j.point_i)
    return float(d @ (_rot(q_ref, model, j.body_i) @ np.asarray(j.axis_i, float)))


def _joint_functions(cm, reference):
    """CasADi theta(q), (theta, J v, J qdd + dJ/dt v) for the coordinate joints (cached)."""
    q_ref, key = _reference_q(cm, reference)
    c = model_cache(cm).setdefault("joint_coordinates", {})
    if key in c:
        return c[key]
    import casadi as cs
    from .model.joints import perpendicular_pair
    model = cm.model
    n = model.n
    q = cs.SX.sym("q", n); v = cs.SX.sym("v", n); a = cs.SX.sym("a", n)
    kin = model.kinematics(q)
    rows = []
    for j in model.joints:
        if j.kind == "revolute":
            f, _ = perpendicular_pair(j.axis_i)
            f_j = _rot(q_ref, model, j.body_j).T @ _rot(q_ref, model, j.body_i) @ f
            ax = kin.vector(j.body_i, j.axis_i)
            fi, fj = kin.vector(j.body_i, f), kin.vector(j.body_j, f_j)
            rows.append(cs.atan2(cs.dot(ax, cs.cross(fi, fj)), cs.dot(fi, fj)))
        elif j.kind == "prismatic":
            dvec = kin.point(j.body_j, j.point_j) - kin.point(j.body_i, j.point_i)
            rows.append(cs.dot(dvec, kin.vector(j.body_i, j.axis_i)) - _prismatic_ref(q_ref, model, j))
    th = cs.vertcat(*rows) if rows else cs.SX.zeros(0, 1)
    Jt = cs.jacobian(th, q)
    thd = cs.mtimes(Jt, v)
    thdd = cs.mtimes(Jt, a) + cs.mtimes(cs.jacobian(thd, q), v)
    out = cs.Function("sioc_joint_coordinates", [q, v, a], [th, thd, thdd])
    c[key] = out
    return out


def joint_coordinates(cm: CompiledModel, q, qdot=None, qddot=None, *, reference=None) -> JointCoordinates:
    """Angle / displacement of every revolute / prismatic joint, with rates, at q (or along Q).

    Revolute joint between body i (None = ground) and body j, axis a = A_i axis_i (the
    positive sense of its JointTorque): theta = atan2(a . (f_i x f_j), f_i . f_j) with
    f_i = A_i f, f a unit vector perpendicular to axis_i in body i, and f_j = A_j A_j,ref^T
    A_i,ref f the same direction carried by body j from the reference configuration; so
    theta is the rotation of j relative to i about the axis since the reference, in
    (-pi, pi].  Prismatic joint: (P_j - P_i) . a minus its value at the reference (m).
    Rates theta_dot = (d theta/dq) qdot and theta_ddot = (d theta/dq) qddot +
    d(d theta/dq qdot)/dq qdot (on the constraint manifold, the relative angular velocity
    about the axis and its derivative).

    Parameters
    ----------
    cm : CompiledModel
    q : array_like (n,) or (N, n)
        Coordinates; along a trajectory the angles are unwrapped (continuous).
    qdot, qddot : array_like, optional
        Velocities and accelerations of the same shape.
    reference : array_like (n,), optional
        Reference configuration where every joint coordinate is zero; it sets the
        reference direction f_j of each revolute joint.  Default: the model's q0 projected
        on Phi = 0 (:func:`sioc.compiled.joint_coordinates.reference_configuration`), which
        for an imported URDF / MJCF model is the file's zero configuration.

    Returns
    -------
    JointCoordinates
        joints, kinds, position (rad / m), velocity, acceleration (None if not given).
    """
    _check_cm(cm)
    f = _joint_functions(cm, reference)
    joints = coordinate_joints(cm)
    kinds = tuple(cm.model.joint(j).kind for j in joints)
    Q, single = _states(cm, q)
    N, n = Q.shape
    V = _rows(qdot, N, n, "qdot", single) if qdot is not None else np.zeros((N, n))
    Acc = _rows(qddot, N, n, "qddot", single) if qddot is not None else np.zeros((N, n))
    k = len(joints)
    if qddot is not None and qdot is None:
        raise ShapeError("joint_coordinates: qddot needs qdot")
    out = f.map(N)(Q.T, V.T, Acc.T) if N > 1 else f(Q[0], V[0], Acc[0])
    th, thd, thdd = (np.array(o).reshape(k, N).T for o in out)
    if not single:
        rev = np.array([kk == "revolute" for kk in kinds], bool)
        th[:, rev] = np.unwrap(th[:, rev], axis=0)
    pick = (lambda x: x[0]) if single else (lambda x: x)
    return JointCoordinates(joints, kinds, pick(th), pick(thd) if qdot is not None else None,
                            pick(thdd) if qddot is not None else None)


def _tree_parents(model):
    """Parent joint of every body for a tree of revolute / prismatic / fixed joints."""
    if model.constraints:
        raise ModelError(f"model {model.name!r} has constraints {[c.name for c in model.constraints]} "
                         "(mimic couplings, loop closures): its joint coordinates are not independent; "
                         "state_from_joint_coordinates needs a tree robot")
    parent = {}
    for j in model.joints:
        if j.body_j in parent:
            raise ModelError(f"model {model.name!r}: body {j.body_j!r} has two parent joints "
                             f"({parent[j.body_j].name!r}, {j.name!r}): a closed chain, not a tree")
        parent[j.body_j] = j
    for j in model.joints:
        if j.kind not in ("revolute", "prismatic", "fixed"):
            raise ModelError(f"model {model.name!r}: joint {j.name!r} is {j.kind}; "
                             "state_from_joint_coordinates needs revolute, prismatic or fixed joints")
    names = [b.name for b in model.bodies]
    missing = [b for b in names if b not in parent]
    if missing:
        raise ModelError(f"model {model.name!r}: bodies {missing} have no parent joint (floating base?); "
                         "state_from_joint_coordinates needs a tree rooted at the ground")
    order, placed = [], {None}
    while len(order) < len(names):
        new = [b for b in names if b not in placed and parent[b].body_i in placed]
        if not new:
            raise ModelError(f"model {model.name!r}: the joints do not form a tree rooted at the ground")
        for b in new:
            order.append(b); placed.add(b)
    return order, parent


def _embedding_function(cm, reference):
    """CasADi (theta, theta_dot) -> (q, qdot) for a tree robot (cached per reference)."""
    q_ref, key = _reference_q(cm, reference)
    c = model_cache(cm).setdefault("tree_embedding", {})
    if key in c:
        return c[key]
    import casadi as cs
    model = cm.model
    order, parent = _tree_parents(model)
    joints = coordinate_joints(cm)
    k = len(joints)
    th = cs.SX.sym("theta", k); thd = cs.SX.sym("theta_dot", k)
    e_ref = {}
    for b, body in enumerate(model.bodies):
        e_ref[body.name] = q_ref[7 * b + 3:7 * b + 7]
    pose = {None: (cs.DM.zeros(3, 1), cs.DM([1.0, 0.0, 0.0, 0.0]))}
    for body in order:
        j = parent[body]
        r_i, e_i = pose[j.body_i]
        e_i0 = np.array([1.0, 0, 0, 0]) if j.body_i is None else e_ref[j.body_i]
        e_c = np.asarray(quat.product(cs.DM(quat.conjugate(e_i0)), cs.DM(e_ref[body]))).ravel()
        A_i = quat.rotation_matrix(e_i)
        p_i = cs.mtimes(A_i, cs.DM(np.asarray(j.point_i, float)))
        if j.kind == "revolute":
            x = th[joints.index(j.name)]
            ax = np.asarray(j.axis_i, float)
            e_rot = cs.vertcat(cs.cos(x / 2), cs.sin(x / 2) * ax[0], cs.sin(x / 2) * ax[1], cs.sin(x / 2) * ax[2])
            e_j = quat.product(quat.product(e_i, e_rot), cs.DM(e_c))
        else:
            e_j = quat.product(e_i, cs.DM(e_c))
        if j.kind == "prismatic":
            x = th[joints.index(j.name)] + _prismatic_ref(q_ref, model, j)
            p_i = p_i + x * cs.mtimes(A_i, cs.DM(np.asarray(j.axis_i, float)))
        r_j = r_i + p_i - cs.mtimes(quat.rotation_matrix(e_j), cs.DM(np.asarray(j.point_j, float)))
        pose[body] = (r_j, e_j)
    qx = cs.vertcat(*[cs.vertcat(*pose[b.name]) for b in model.bodies])
    out = cs.Function("sioc_tree_embedding", [th, thd], [qx, cs.mtimes(cs.jacobian(qx, th), thd)])
    c[key] = out
    return out


def joint_embedding(cm: CompiledModel, *, reference=None):
    """The map (q_joint (k,), qd_joint (k,)) -> (q (n,), qdot (n,)) of
    :func:`state_from_joint_coordinates` as a CasADi Function (memoized per model and
    reference), e.g. to generate C for a controller fed joint encoders.  ModelError for a
    model that is not a tree of revolute / prismatic / fixed joints."""
    _check_cm(cm)
    return _embedding_function(cm, reference)


class ClosedChainJointMap:
    """(q_joint (k,), qd_joint (k,)) -> (q (n,), qdot (n,)) of a closed chain whose joint
    coordinates determine its state (k = the degrees of freedom, e.g. a parallel robot's
    actuated joints): Newton on Phi(q, t) = 0, theta(q) = q_joint (the forward kinematics),
    from the last solution (first: the reference configuration), then
    [Phi_q; Theta_q] qdot = [-Phi_t; qd_joint].  Phi, Phi_q, Phi_t, theta and Theta_q are one
    generated C function (:class:`sioc.compiled.cfunction.CFunction`); the Newton steps are
    dense solves.

    Raises
    ------
    ModelError
        For a model whose coordinate joints do not match its degrees of freedom.
    MeasurementError
        (on a call) when Newton does not converge or the map is singular there (a singular
        configuration of the chain, or joint values it cannot reach).
    """

    def __init__(self, cm: CompiledModel, *, tol: float = 1e-12, max_iter: int = 30, reference=None):
        _check_cm(cm)
        import casadi as cs
        from .compiled.cfunction import CFunction
        self.joints = coordinate_joints(cm)
        if len(self.joints) != cm.sizes.dof:
            raise ModelError(f"model {cm.model.name!r}: its {len(self.joints)} joint coordinates {list(self.joints)} "
                             f"do not determine its {cm.sizes.dof} degrees of freedom, so joint values cannot "
                             "be mapped to a state (measure the state, or lock the other joints)")
        n = cm.sizes.n
        q, t = cs.SX.sym("q", n), cs.SX.sym("t")
        th = _joint_functions(cm, reference)(q, cs.SX.zeros(n), cs.SX.zeros(n))[0]
        phi = cm.constraints(q, t)
        G = cs.vertcat(phi, th)
        A = cs.jacobian(G, q)
        pt = cm.constraint_time_derivatives(q, t)[0]
        self._f = CFunction(cs.Function("sioc_loop_map", [q, t], [G, cs.densify(A), cs.densify(pt)]),
                            "sioc_loop_map")
        self._s = cm.sizes.s
        self._q = _reference_q(cm, reference)[0].copy()
        self.tol, self.max_iter = float(tol), int(max_iter)

    def __call__(self, q_joint, qd_joint, t: float = 0.0):
        s = self._s
        target = np.concatenate([np.zeros(s), np.asarray(q_joint, float)])
        q = self._q.copy()
        for _ in range(self.max_iter):
            G, A, _ = self._f(q, float(t))
            res = np.asarray(G, float).ravel() - target
            if np.abs(res).max() <= self.tol:
                break
            try:
                q = q - np.linalg.solve(np.asarray(A, float), res)
            except np.linalg.LinAlgError:
                raise MeasurementError(f"joint values {np.asarray(q_joint).tolist()} (joints {list(self.joints)}): "
                                       "the closed chain's map is singular there") from None
        else:
            raise MeasurementError(f"joint values {np.asarray(q_joint).tolist()} (joints {list(self.joints)}): the "
                                   f"forward kinematics did not converge (residual {np.abs(res).max():.2e})")
        G, A, pt = self._f(q, float(t))
        rhs = np.concatenate([-np.asarray(pt, float).ravel(), np.asarray(qd_joint, float)])
        qd = np.linalg.solve(np.asarray(A, float), rhs)
        self._q = q.copy()
        return q, qd


def state_from_joint_coordinates(cm: CompiledModel, q_joint, qd_joint=None, *, reference=None):
    """DAE state (q, qdot) of a tree robot from its joint coordinates (inverse of
    :func:`joint_coordinates`).

    Every body's pose is composed from its parent's through its parent joint: a revolute
    joint rotates by theta about axis_i (Euler parameters as quaternion products, smooth
    in theta), a prismatic joint slides by its displacement along axis_i, a fixed joint
    keeps the reference relative pose; qdot = (dq/dtheta) theta_dot.  The result satisfies
    eq (2) and its velocity form exactly, and q(0) = the reference configuration.

    Parameters
    ----------
    cm : CompiledModel
        A tree of revolute / prismatic / fixed joints rooted at the ground, with no custom
        constraints (else ModelError).
    q_joint : array_like (k,) or (N, k)
        Joint coordinates (rad / m) in the order of :func:`coordinate_joints`.
    qd_joint : array_like, optional
        Their rates (rad/s, m/s); default zero.
    reference : array_like (n,), optional
        As in :func:`joint_coordinates`.

    Returns
    -------
    q, qdot : ndarray (n,) or (N, n)
    """
    _check_cm(cm)
    f = _embedding_function(cm, reference)
    k = len(coordinate_joints(cm))
    arr = np.asarray(q_joint, dtype=float)
    if arr.ndim not in (1, 2) or arr.shape[-1] != k:
        raise ShapeError(f"q_joint must have shape ({k},) or (N, {k}) (joints {coordinate_joints(cm)}), "
                         f"got {arr.shape}")
    single = arr.ndim == 1
    N = 1 if single else arr.shape[0]
    TH = _rows(arr, N, k, "q_joint", single)
    THD = _rows(qd_joint, N, k, "qd_joint", single)
    n = cm.sizes.n
    out = f.map(N)(TH.T, THD.T) if N > 1 else f(TH[0], THD[0])
    q, qd = (np.array(o).reshape(n, N).T for o in out)
    return (q[0], qd[0]) if single else (q, qd)
