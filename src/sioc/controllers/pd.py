"""PD control with feedforward on the actuated revolute joints (the paper's "PID", ref [34]).

    u = clip(u_ff + Kp wrap(theta_ref - theta) + Kd (theta_dot_ref - theta_dot), u_min, u_max)

theta, theta_dot are the measured angles and rates of the joints driven by the inputs
(:func:`sioc.compiled.joint_coordinates.actuated_joint_indices`), theta_ref(t) etc. the joint
reference obtained by inverse kinematics of y~(t) on the DAE model
(:func:`sioc.compiled.joint_reference.joint_space_reference`).  The paper's gains: serial arm
Kp = Kd = 30 I2; delta robot Kd = 30 I3, Kp = 1.3e4 diag(5, 1, 1) (:func:`paper_pd_options`).

Feedforward (all computed on the DAE model by :mod:`sioc.dynamics`, not from robot-specific formulas):

``"gravity"``
    Static torques that hold a configuration at rest: solve
    A(q) u - Phi_q(q)^T lambda = U_q(q) - Q_a(q, 0) - W(q) sigma  (qdd = 0, qdot = 0)
    for (u, lambda) - exactly when [A, -Phi_q^T] is square and regular, else least squares,
    which is least squares over the tangent (actuated and unactuated) directions.  At the
    reference configuration (``gravity_at="reference"``, precomputed) or at the measured one
    (``"measured"``, one small solve per step).
``"inverse_dynamics"``
    The torque of the reference motion: the same system with the reference's
    (q, qdot, qddot), i.e. M qdd_ref + Phi_q^T lambda = Q(q_ref, qdot_ref) + A u + W sigma -
    the index-1 DAE solved for the unknown input that produces the prescribed output
    acceleration.
``"none"``
    Pure PD.

The known disturbance sigma(t) enters the feedforward only with ``disturbance_known``.
The reference table (IK, rates, feedforward) is computed at ``reset`` on a grid of eta/2
for ``precompute_s`` seconds and extended in chunks when a run goes beyond it (a path that
leaves the workspace ends the table there; a step beyond it raises WorkspaceError), so the
per-step work is one CasADi evaluation of (theta, theta_dot) and a few vector operations.
Feedback uses the reference at t_k, the feedforward its value at t_k + eta/2 (the midpoint
of the zero-order-hold interval).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..compiled.functions import CompiledModel
from ..compiled.joint_coordinates import actuated_joint_indices, revolute_rates_function, wrap_angle
from ..compiled.joint_reference import joint_space_reference
from ..errors import MeasurementError, OptionsError, WorkspaceError
from ..interfaces import StepStats, disturbance_value
from .base import PlantState, as_bounds, as_weight_matrix, check_bounds
from .references import Reference, make_reference

__all__ = ["PDOptions", "PDController", "paper_pd_options", "feedforward_function", "PAPER_PD_GAINS"]

#: the paper's gains (Kp, Kd) and input bounds per robot family (N m/rad, N m s/rad, N m)
PAPER_PD_GAINS = {"serial_arm": {"Kp": 30.0, "Kd": 30.0, "bound": 50.0},
                  "delta": {"Kp": (6.5e4, 1.3e4, 1.3e4), "Kd": 30.0, "bound": 200.0}}


@dataclass(frozen=True)
class PDOptions:
    """Options of :class:`PDController` (validated on construction, frozen).

    Parameters
    ----------
    Kp, Kd : float or array
        Proportional (N m/rad) and derivative (N m s/rad) gains: scalar, diagonal (m,) or
        (m, m) matrix over the inputs' joints.
    feedforward : {"gravity", "inverse_dynamics", "none"}
        Feedforward term (module docstring).
    gravity_at : {"reference", "measured"}
        Configuration the gravity feedforward holds.
    u_min, u_max : float or array (m,)
        Input bounds (N m); the output is clipped to them.
    eta : float
        Sampling period (s).
    disturbance_known : bool
        Include the known disturbance sigma(t) in the feedforward.
    precompute_s : float
        Length (s) of the reference table computed at reset.
    chunk_s : float
        Length (s) by which the table is extended when a run goes beyond it.
    """

    Kp: object = 30.0
    Kd: object = 30.0
    feedforward: Literal["gravity", "inverse_dynamics", "none"] = "gravity"
    gravity_at: Literal["reference", "measured"] = "reference"
    u_min: object = -50.0
    u_max: object = 50.0
    eta: float = 0.002
    disturbance_known: bool = True
    precompute_s: float = 20.0
    chunk_s: float = 1.0

    def __post_init__(self):
        if self.feedforward not in ("gravity", "inverse_dynamics", "none"):
            raise OptionsError(f"feedforward must be 'gravity', 'inverse_dynamics' or 'none', "
                               f"got {self.feedforward!r}")
        if self.gravity_at not in ("reference", "measured"):
            raise OptionsError(f"gravity_at must be 'reference' or 'measured', got {self.gravity_at!r}")
        if not (np.isfinite(self.eta) and self.eta > 0):
            raise OptionsError(f"eta must be a positive sampling period in seconds, got {self.eta!r}")
        if not (self.precompute_s >= 0 and self.chunk_s > 0):
            raise OptionsError("precompute_s must be >= 0 and chunk_s > 0")
        for name in ("Kp", "Kd"):
            try:
                a = np.asarray(getattr(self, name), dtype=float)
            except (TypeError, ValueError):
                raise OptionsError(f"{name} must be a number or an array of numbers (N m/rad, "
                                   f"N m s/rad), got {getattr(self, name)!r:.60}") from None
            if not np.all(np.isfinite(a)):
                raise OptionsError(f"{name} must be finite")
        check_bounds(self.u_min, self.u_max)

    def resolved(self, m: int):
        """(Kp (m,m), Kd (m,m), u_min (m,), u_max (m,))."""
        return (as_weight_matrix(self.Kp, m, "Kp"), as_weight_matrix(self.Kd, m, "Kd"),
                as_bounds(self.u_min, m, "u_min"), as_bounds(self.u_max, m, "u_max"))


def paper_pd_options(cm: CompiledModel, **overrides) -> PDOptions:
    """The paper's PD gains and bounds for ``cm`` (serial arm or delta robot), with overrides."""
    family = "delta" if cm.model.name.startswith("delta") else "serial_arm"
    g = PAPER_PD_GAINS[family]
    kw = {"Kp": g["Kp"], "Kd": g["Kd"], "u_min": -g["bound"], "u_max": g["bound"]}
    kw.update(overrides)
    return PDOptions(**kw)


def feedforward_function(cm: CompiledModel):
    """CasADi function (q, qdot, qddot, t, sigma, fext) -> u (m,): the input for which the
    index-1 DAE has the accelerations qddot at (q, qdot) (exact when [A, -Phi_q^T] is square
    and regular, least squares otherwise).  With qdot = qddot = 0 it is the static
    gravity-holding torque.  This is :func:`sioc.dynamics.inverse_dynamics_function` (cached
    per model), equal to :func:`sioc.dynamics.inverse_dynamics` where u is unique."""
    from ..dynamics import inverse_dynamics_function
    return inverse_dynamics_function(cm)


class _ReferenceTable:
    """Joint reference and feedforward on a grid t0 + j h, extended in chunks."""

    def __init__(self, cm, reference, t0, h, q_start, joints_idx, ff_kind, sigma_fun):
        self.cm, self.reference, self.t0, self.h = cm, reference, float(t0), float(h)
        self.idx = joints_idx
        self.ff_kind = ff_kind
        self.sigma_fun = sigma_fun
        self.ff = feedforward_function(cm) if ff_kind != "none" else None
        self.theta = np.zeros((0, len(joints_idx))); self.theta_dot = self.theta.copy()
        self.u_ff = np.zeros((0, cm.sizes.m))
        self.q_ref = np.zeros((0, cm.sizes.n))
        self._q_last = np.asarray(q_start, float)
        self._theta_last = None
        self.boundary = ""          # set when the reference left the workspace

    @property
    def t_end(self) -> float:
        return self.t0 + (len(self.theta) - 1) * self.h

    def extend(self, duration: float):
        cm = self.cm
        j0 = len(self.theta)
        nnew = max(2, int(np.ceil(duration / self.h)) + 1)
        tg = self.t0 + self.h * np.arange(j0, j0 + nnew)
        if self.boundary:
            return
        jr = joint_space_reference(cm, self.reference, tg, q_guess=self._q_last, theta_start=self._theta_last,
                                   partial=True)
        if not jr.complete:
            self.boundary = jr.message
            tg = jr.t
        self._q_last = jr.q[-1]
        self._theta_last = jr.theta[-1]
        th = jr.theta[:, self.idx]; thd = jr.theta_dot[:, self.idx]
        sz = cm.sizes
        if self.ff is not None:
            N = tg.size
            sig = (np.array([disturbance_value(self.sigma_fun, float(tt), sz.d, owner="PD feedforward table")
                             for tt in tg]).T if self.sigma_fun is not None and sz.d
                   else np.zeros((sz.d, N)))
            fext = (np.array([cm.point_force_values(tt) for tt in tg]).T if sz.nf else np.zeros((0, N)))
            if self.ff_kind == "inverse_dynamics":
                qd, qdd = jr.qdot.T, jr.qddot.T
            else:
                qd = qdd = np.zeros((sz.n, N))
            uff = np.array(self.ff.map(N)(jr.q.T, qd, qdd, tg[None, :], sig, fext)).T.reshape(N, sz.m)
        else:
            uff = np.zeros((tg.size, sz.m))
        self.theta = np.vstack([self.theta, th]); self.theta_dot = np.vstack([self.theta_dot, thd])
        self.u_ff = np.vstack([self.u_ff, uff]); self.q_ref = np.vstack([self.q_ref, jr.q])

    def lookup(self, t: float):
        """(theta, theta_dot, u_ff) at t: grid value, or Hermite / linear interpolation."""
        x = (t - self.t0) / self.h
        j = int(round(x))
        if abs(x - j) < 1e-6:
            return self.theta[j], self.theta_dot[j], self.u_ff[j]
        j = int(np.floor(x)); s = x - j; h = self.h
        p0, p1, m0, m1 = self.theta[j], self.theta[j + 1], self.theta_dot[j] * h, self.theta_dot[j + 1] * h
        s2, s3 = s * s, s * s * s
        th = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1
        thd = ((6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * m1) / h
        uff = (1 - s) * self.u_ff[j] + s * self.u_ff[j + 1]
        return th, thd, uff


class PDController:
    """PD + feedforward on the actuated revolute joints (module docstring).

    Parameters
    ----------
    model : CompiledModel
        The controller's model (inputs must be revolute joint motors).
    reference : Reference, str or callable
        y~(t) (r,), metres.
    options : PDOptions
        Gains, feedforward, bounds (default: :func:`paper_pd_options`).
    disturbance : callable, optional
        sigma(t) (d,), used by the feedforward when ``options.disturbance_known``.

    Attributes
    ----------
    name, eta, u_min, u_max, reference, stats
        The :class:`sioc.interfaces.Controller` attributes (eta in s, bounds (m,) in N m).
    iterations : int
        Always 0 (no iterative solver).
    failures : int
        Always 0.
    """

    def __init__(self, model: CompiledModel, reference, options: PDOptions | None = None, disturbance=None):
        if not isinstance(model, CompiledModel):
            raise OptionsError("PDController needs a CompiledModel")
        self.model = model
        self.options = options if options is not None else paper_pd_options(model)
        sz = model.sizes
        self.idx = actuated_joint_indices(model)
        self.Kp, self.Kd, self.u_min, self.u_max = self.options.resolved(sz.m)
        self.reference: Reference = make_reference(reference, sz.r)
        self.disturbance = disturbance
        self._rates = revolute_rates_function(model)
        self.name = {"gravity": "PD+gravity", "inverse_dynamics": "PD+ID", "none": "PD"}[self.options.feedforward]
        if self.options.feedforward == "gravity" and self.options.gravity_at == "measured":
            self.name = "PD+gravity(measured)"
        self.iterations = 0
        self.failures = 0
        self.table = None
        self.k = 0

    @property
    def eta(self) -> float:
        """Sampling period (s)."""
        return self.options.eta

    @property
    def stats(self) -> StepStats:
        """Counters of the last step (all zero: PD has no iterative solver)."""
        return StepStats()

    def _sigma_fun(self):
        o = self.options
        return self.disturbance if (o.disturbance_known and self.disturbance is not None) else None

    def reset(self, state: PlantState) -> None:
        """Precompute the joint reference and feedforward table from the state's time and q."""
        o = self.options
        self.table = _ReferenceTable(self.model, self.reference, state.t, o.eta / 2, state.q, self.idx,
                                     o.feedforward if not (o.feedforward == "gravity" and o.gravity_at == "measured")
                                     else "none", self._sigma_fun())
        self.table.extend(max(o.precompute_s, 2 * o.eta))
        self.k = 0

    def _measured_gravity(self, t, q):
        sz = self.model.sizes
        sf = self._sigma_fun()
        sig = (disturbance_value(sf, t + self.options.eta / 2, sz.d, owner=self.name, step=self.k)
               if (sf is not None and sz.d) else np.zeros(sz.d))
        zero = np.zeros(sz.n)
        return np.array(feedforward_function(self.model)(q, zero, zero, t, sig,
                                                         self.model.point_force_values(t))).ravel()

    def step(self, t: float, state: PlantState) -> np.ndarray:
        """u_{k+1} (m,) for [t, t + eta] from the measured state at t (within the bounds)."""
        if self.table is None:
            self.reset(state)
        n = self.model.sizes.n
        try:
            q = np.asarray(state.q, dtype=float)
            qd = np.asarray(state.qdot, dtype=float)
        except (TypeError, ValueError):
            raise MeasurementError(f"measured q and qdot at t = {t} must be arrays of numbers") from None
        for name, a in (("q", q), ("qdot", qd)):
            if a.shape != (n,):
                raise MeasurementError(f"measured {name} must have shape ({n},), got {a.shape}")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            raise MeasurementError(f"measured state at t = {t} has non-finite entries")
        tab, o = self.table, self.options
        while t + o.eta > tab.t_end:
            if tab.boundary:
                raise WorkspaceError(f"{self.name} at t = {t:.6g} s: {tab.boundary}", step=self.k, time=t)
            tab.extend(o.chunk_s)
        th_all, thd_all = self._rates(q, qd)
        th = th_all[self.idx]
        thd = thd_all[self.idx]
        th_ref, thd_ref, _ = tab.lookup(t)
        if o.feedforward == "gravity" and o.gravity_at == "measured":
            u_ff = self._measured_gravity(t, q)
        else:
            u_ff = tab.lookup(t + o.eta / 2)[2]
        u = u_ff + self.Kp @ wrap_angle(th_ref - th) + self.Kd @ (thd_ref - thd)
        self.k += 1
        return np.minimum(np.maximum(u, self.u_min), self.u_max)
