"""The symplectic instantaneous optimal controller with exact input saturation.

At every sampling instant the IOC problem (37) is solved *inside* the Newton
iteration of the symplectic step (section IV): per iteration j the C core

1. evaluates F and its Jacobian (eqs 30, 34) at x^(j) and factorizes it,
2. forms xi1 = x^(j) - F'^-1 F and xi2 = F'^-1 B(q_k) (eq 36),
3. linearizes the output at the iterate, zeta1 = y(q^j) + C (xi1 - x^j),
   zeta2 = C xi2 with C = [dy/dq, 0] (for an output linear in q this is the
   paper's constant C, eqs 38-40),
4. solves the QP of eq (37) through the LCP of eqs (48)-(50) with Lemke's
   algorithm, K1 = (zeta2' Q zeta2 + R)^-1 / 2 (eq 45 has a misprint: zeta1); the
   LCP has rows only for the finite bounds (+-inf bounds never activate), and the
   answer is checked against the QP's KKT conditions, with a verified active-set
   fallback (``sioc/csrc/iocqp.c``, shared with :func:`sioc.lcp.solve_ioc_qp`),
5. takes u from eq (46) (free inputs re-solved on Lemke's active set, active
   ones exactly at their bound) and x^(j+1) = xi1 - xi2 u (eq 35),

until the test (51) holds; then p_{k+1} follows.  The bounds hold exactly: where
the LCP marks a bound active, u equals the bound.

Safeguard beyond the paper: when the fixed-point iteration psi stops contracting
(the relative change falls by less than half from iteration 3 on, e.g. when a
bound too tight for the task leaves a large tracking error and psi oscillates),
the input update is relaxed, u = u_prev + alpha (u_QP - u_prev) with alpha halved
each time (down to 1/64); after half the iteration cap u is frozen and plain
Newton finishes the step (quadratic convergence, dynamically consistent state,
admissible u; the IOC optimality of that one step is then approximate).  The
fixed point is unchanged; a convex combination of admissible inputs stays within
the bounds.  ``relaxations`` counts these events per step (0 on normal steps).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..compiled.functions import CompiledModel
from ..compiled.initial_state import (MAX_PROJECTION, InitialState, project_measurement,
                                      project_velocities)
from ..errors import ConvergenceError, LCPError, MeasurementError, OptionsError
from ..integrators.symplectic import STATUS_MESSAGES, StepStatus, validate_step_settings
from ..interfaces import StepStats, disturbance_value
from .base import PlantState, as_bounds, as_weight_matrix, check_bounds
from .references import Reference, make_reference

__all__ = ["IOCOptions", "SymplecticIOC", "IOCQPDebug"]


@dataclass(frozen=True)
class IOCOptions:
    """Options of the symplectic IOC (validated on construction, frozen).

    Parameters
    ----------
    Q_hat : float or array
        Output weight (r x r), symmetric positive semidefinite; a scalar means Q_hat * I.
    R_hat : float or array
        Input weight (m x m), symmetric positive definite.
    u_min, u_max : float or array (m,)
        Input bounds (N m or N); u_min <= u_max; +-inf allowed.
    eta : float
        Sampling period = step length (s).
    eps : float
        Tolerance of the convergence test (51).
    max_iter : int
        Newton iteration cap per step.
    disturbance_known : bool
        Whether the controller's internal model includes the disturbance sigma(t).
    variant : {"midpoint", "start"}
        Scheme of the internal model (see :class:`sioc.integrators.StepOptions`).
    project_tol : float
        Measured q with max |Phi| above this (m, or 1 for the Euler normalizations) are
        projected onto the manifold first; below it the step's Newton iteration restores
        Phi(q_{k+1}) = 0 by itself (an external engine such as MuJoCo leaves ~1e-9).
    Qv_hat : float or array
        Weight (r x r, PSD; default 0 = the paper's method) of an extension beyond the
        paper: the cost of eq (37) gains the term |v_{k+1} - v~_{k+1}|^2_Qv on the
        output's finite-difference velocity v_{k+1} = (y_{k+1} - y_k)/eta against
        v~_{k+1} = (y~_{k+1} - y~_k)/eta (the paper notes outputs may include
        velocities).  It damps the one-step greedy law (the start-up relay under
        saturation) while leaving the steady tracking error nearly unchanged.
    max_projection : float
        Largest accepted correction |q_projected - q| (Euclidean, units of q) of a measured q
        that is off the manifold; a larger one (a corrupted or wrong measurement, which would
        otherwise flip the sign of u) raises MeasurementError.  Default
        :data:`sioc.compiled.initial_state.MAX_PROJECTION`.
    allow_large_projection : bool
        Accept any correction (the policy of :func:`sioc.compiled.project_measurement`).
    """

    Q_hat: object = 1e12
    R_hat: object = 1.0
    u_min: object = -50.0
    u_max: object = 50.0
    eta: float = 0.002
    eps: float = 1e-7
    max_iter: int = 50
    disturbance_known: bool = True
    variant: Literal["midpoint", "start"] = "midpoint"
    project_tol: float = 1e-7
    Qv_hat: object = 0.0
    max_projection: float = MAX_PROJECTION
    allow_large_projection: bool = False

    def __post_init__(self):
        validate_step_settings(self.eta, self.eps, self.max_iter, self.variant)
        for name in ("Q_hat", "R_hat", "u_min", "u_max", "Qv_hat"):
            try:
                a = np.asarray(getattr(self, name), dtype=float)
            except (TypeError, ValueError):
                raise OptionsError(f"{name} must be a number or an array of numbers, "
                                   f"got {getattr(self, name)!r}") from None
            if name in ("u_min", "u_max"):
                if np.any(np.isnan(a)):
                    raise OptionsError(f"{name} must not contain NaN")
            elif not np.all(np.isfinite(a)):
                raise OptionsError(f"{name} must be finite")
        check_bounds(self.u_min, self.u_max)
        try:
            tol = float(self.project_tol)
        except (TypeError, ValueError):
            raise OptionsError(f"project_tol must be a number >= 0 (m), got {self.project_tol!r}") from None
        if not tol >= 0:        # also catches NaN
            raise OptionsError(f"project_tol must be >= 0 (m; 0 projects every measurement), got {self.project_tol!r}")
        if isinstance(self.max_projection, bool) or not isinstance(self.max_projection, (int, float)) \
                or not self.max_projection > 0:
            raise OptionsError(f"max_projection must be a number > 0 (units of q), got {self.max_projection!r}")
        if not isinstance(self.allow_large_projection, bool):
            raise OptionsError(f"allow_large_projection must be a bool, got {self.allow_large_projection!r}")

    def resolved(self, m: int, r: int):
        """(Q (r,r), R (m,m), u_min (m,), u_max (m,)) checked against the model sizes."""
        Q = as_weight_matrix(self.Q_hat, r, "Q_hat")
        R = as_weight_matrix(self.R_hat, m, "R_hat")
        Qv = as_weight_matrix(self.Qv_hat, r, "Qv_hat")
        if not np.allclose(Qv, Qv.T, rtol=1e-12, atol=0) or np.linalg.eigvalsh(Qv).min() < -1e-12 * max(1.0, np.abs(Qv).max()):
            raise OptionsError("Qv_hat must be symmetric positive semidefinite")
        if not np.allclose(Q, Q.T, rtol=1e-12, atol=0):
            raise OptionsError("Q_hat must be symmetric")
        if not np.allclose(R, R.T, rtol=1e-12, atol=0):
            raise OptionsError("R_hat must be symmetric")
        if np.linalg.eigvalsh(Q).min() < -1e-12 * max(1.0, np.abs(Q).max()):
            raise OptionsError("Q_hat must be positive semidefinite")
        if np.linalg.eigvalsh(R).min() <= 0:
            raise OptionsError("R_hat must be positive definite")
        lo = as_bounds(self.u_min, m, "u_min")
        hi = as_bounds(self.u_max, m, "u_max")
        if np.any(lo > hi):
            raise OptionsError(f"infeasible bounds: u_min > u_max at inputs {np.flatnonzero(lo > hi).tolist()}")
        if np.any(lo == hi):
            raise OptionsError(f"inputs {np.flatnonzero(lo == hi).tolist()} have u_min == u_max (a fixed input "
                               "makes the LCP degenerate): model it as a known disturbance instead")
        return Q, R, lo, hi, Qv


class SymplecticIOC:
    """The paper's symplectic IOC controller for one compiled model.

    Parameters
    ----------
    model : CompiledModel
        The controller's internal model (its outputs are the tracked outputs).
    reference : Reference, str or callable
        y~(t) (r,) in metres.
    options : IOCOptions
    disturbance : callable, optional
        sigma(t) (d,), used by the internal model when ``options.disturbance_known``.

    Use
    ---
    * closed loop with a plant: ``reset(state)`` then ``u = step(t_k, state)`` each step;
      ``state`` is a :class:`PlantState` (q, qdot and optionally the momentum p);
    * ``prediction`` holds the internal prediction (q_{k+1}, lambda_{k+1}, p_{k+1});
    * ``debug_qp(t, state)`` exposes the QP the C core solves (tests against BVLS).

    Each controller owns its C workspace: controllers on one CompiledModel may run in
    different threads (one controller must not be shared across threads).
    """

    name = "IOC"

    def __init__(self, model: CompiledModel, reference, options: IOCOptions | None = None,
                 disturbance=None):
        if not isinstance(model, CompiledModel):
            raise OptionsError("SymplecticIOC needs a CompiledModel")
        self.model = model
        self.options = options if options is not None else IOCOptions()
        sz = model.sizes
        if sz.m == 0 or sz.r == 0:
            raise OptionsError(f"model {model.model.name!r} needs actuators and outputs for IOC "
                               f"(m={sz.m}, r={sz.r})")
        self.sizes = sz
        self.Q, self.R, self.u_min, self.u_max, self.Qv = self.options.resolved(sz.m, sz.r)
        self.reference: Reference = make_reference(reference, sz.r)
        self.disturbance = disturbance
        self.lib = model.library(self.options.variant)
        self._ws = self.lib.workspace()      # own C workspace: controllers may run in threads
        eta = self.options.eta
        # the C core takes Q + Qv/eta^2 and Qv/eta^2 (see set_velocity_term in core.c)
        self._Qvf = np.asfortranarray(self.Qv / eta ** 2)
        self._Qf = np.asfortranarray(self.Q + self._Qvf); self._Rf = np.asfortranarray(self.R)
        self._yref_k = np.zeros(sz.r)
        self._lo = self.u_min.copy(); self._hi = self.u_max.copy()
        self._qk = np.zeros(sz.n); self._pk = np.zeros(sz.n); self._lk = np.zeros(sz.s)
        self._q1 = np.zeros(sz.n); self._l1 = np.zeros(sz.s); self._p1 = np.zeros(sz.n)
        self._u = np.zeros(sz.m); self._yref = np.zeros(sz.r)
        self._sig = np.zeros(max(1, sz.d)); self._fext = np.zeros(max(1, 3 * sz.nf))
        self._info = np.zeros(10)   # info[8]: LU fallbacks (sioc_ioc_step)
        self._M = model.mass_matrix
        o = self.options
        # sioc_ioc_step with its buffer addresses resolved once (see sioc.compiled.binder)
        self._hot = self.lib.ioc_step_call(
            self._ws, self._qk, self._pk, self._lk, self._yref, self._sig, self._fext, self._Qf,
            self._Rf, self._lo, self._hi, self._q1, self._l1, self._p1, self._u, self._info,
            self._Qvf, self._yref_k, eta=o.eta, eps=o.eps, max_iter=o.max_iter)
        self._velocity_term = bool(np.any(self.Qv != 0))
        self._yref_time = None      # time of the reference held in self._yref
        self._phi_max = self.lib.phi_max_call(self._ws)   # f(q address, t), q checked by caller
        self.k = 0
        self.iterations = 0
        self.pivots = 0
        self.relaxations = 0
        self.projections = 0

    # ------------------------------------------------------------------ interface
    @property
    def eta(self) -> float:
        """Sampling period (s) = the internal model's step length."""
        return self.options.eta

    @property
    def stats(self) -> StepStats:
        """Counters of the last step (Newton iterations, Lemke pivots, relaxations) and the
        number of measured states projected since ``reset``."""
        return StepStats(iterations=self.iterations, pivots=self.pivots, relaxations=self.relaxations,
                         projections=self.projections, fallbacks=int(self._info[8]))

    def reset(self, state: PlantState | InitialState) -> None:
        """Start a run at ``state`` (lambda guess from an InitialState if given)."""
        self.k = 0
        lam = getattr(state, "lam", None)
        self._lk[:] = 0.0 if lam is None else lam
        self.projections = 0
        self._yref_time = None

    def _measured(self, t: float, state) -> None:
        sz = self.sizes
        q = np.asarray(state.q, dtype=float)
        if q.shape != (sz.n,):
            raise MeasurementError(f"measured q must have shape ({sz.n},), got {q.shape}")
        if not math.isfinite(q.sum()) and not np.all(np.isfinite(q)):
            raise MeasurementError(f"measured q at t = {t} has non-finite entries "
                                   f"{np.flatnonzero(~np.isfinite(q)).tolist()}")
        p = getattr(state, "p", None)
        qd = getattr(state, "qdot", None)
        phi = self._phi_max(q.ctypes.data, t) if q.flags.c_contiguous else np.inf
        projected = phi > self.options.project_tol
        if projected:
            o = self.options
            q, _, _ = project_measurement(self.model, q, t, max_correction=o.max_projection,
                                          allow_large_projection=o.allow_large_projection)
            self.projections += 1
        if p is not None and not projected:
            p = np.asarray(p, dtype=float)
            if p.shape != (sz.n,) or (not math.isfinite(p.sum()) and not np.all(np.isfinite(p))):
                raise MeasurementError(f"measured p must be finite with shape ({sz.n},), got {p.shape}")
            np.copyto(self._pk, p)
        else:
            if qd is None:
                raise MeasurementError("the measured state needs qdot (or p)")
            qd = np.asarray(qd, dtype=float)
            if qd.shape != (sz.n,):
                raise MeasurementError(f"measured qdot must have shape ({sz.n},), got {qd.shape}")
            if not math.isfinite(qd.sum()) and not np.all(np.isfinite(qd)):
                raise MeasurementError(f"measured qdot at t = {t} has non-finite entries")
            qd = project_velocities(self.model, q, qd, t)
            np.copyto(self._pk, np.array(self._M(q)) @ qd)
        np.copyto(self._qk, q)

    def step(self, t: float, state) -> np.ndarray:
        """Compute u_{k+1} for the interval [t, t + eta] from the measured state at t.

        Parameters
        ----------
        t : float
            Sampling time t_k (s).
        state : PlantState
            Measured q_k (n,) and qdot_k (n,) (or momentum p_k); slightly
            inconsistent measurements are projected onto the constraint manifold.

        Returns
        -------
        u : ndarray (m,)
            Input within [u_min, u_max].

        Raises
        ------
        MeasurementError, ConvergenceError, LCPError
        """
        self._measured(t, state)
        return self._solve(t)

    def _solve(self, t: float) -> np.ndarray:
        sz, o = self.sizes, self.options
        eta = o.eta
        if self._velocity_term:
            # y~(t_k) is the previous step's y~(t_{k-1} + eta) when the steps follow each other
            if self._yref_time == t:
                np.copyto(self._yref_k, self._yref)
            else:
                np.copyto(self._yref_k, self.reference(t))
        np.copyto(self._yref, self.reference(t + eta))
        self._yref_time = t + eta
        if sz.d:
            if o.disturbance_known and self.disturbance is not None:
                self._sig[:sz.d] = disturbance_value(self.disturbance, t + eta / 2, sz.d,
                                                     owner="IOC internal model", step=self.k)
            else:
                self._sig[:sz.d] = 0.0
        if sz.nf:
            self._fext[:3 * sz.nf] = self.model.point_force_values(t + eta / 2)
        st = self._hot(t)
        self.iterations = int(self._info[0])
        self.pivots = int(self._info[3])
        self.relaxations = int(self._info[5])
        k = self.k
        if st != 0:
            status = StepStatus(st)
            if status == StepStatus.SINGULAR:     # a rank change of Phi_q names the joints
                self.model.check_constraint_rank(self._qk, t, step=k, time=t + eta)
            msg = (f"IOC step {k} (t = {t:.6g} s -> {t + eta:.6g} s) failed: {STATUS_MESSAGES[status]}; "
                   f"residual |F|_inf = {self._info[1]:.3e}, last relative change {self._info[2]:.3e} "
                   f"after {self.iterations} iterations")
            if status in (StepStatus.LCP_RAY, StepStatus.LCP_PIVOT_LIMIT, StepStatus.LCP_INVALID,
                          StepStatus.LCP_NUMERICAL, StepStatus.BOUND_VIOLATION):
                raise LCPError(msg, step=k, time=t + eta, status=status.name, residual=float(self._info[1]),
                               iterations=self.iterations)
            raise ConvergenceError(msg, step=k, time=t + eta, residual=float(self._info[1]),
                                   iterations=self.iterations)
        np.copyto(self._lk, self._l1)   # warm start of lambda for the next step
        self.k += 1
        return self._u.copy()

    # ------------------------------------------------------------------ predictions / analysis
    @property
    def prediction(self):
        """Internal prediction (q_{k+1}, lambda_{k+1}, p_{k+1}) of the last step."""
        return self._q1.copy(), self._l1.copy(), self._p1.copy()

    @property
    def phi_max(self) -> float:
        return float(self._info[4])

    def psi_spectral_radius(self, t: float, rel_step: float = 1e-6) -> float:
        """Spectral radius of the Jacobian of the closed-loop map psi (Remark 2, eqs 52-53)
        at the last converged x*, by central differences of psi (computed by the C core)."""
        sz, o = self.sizes, self.options
        N = sz.n + sz.s
        x0 = np.concatenate([self._q1, self._l1])
        Jpsi = np.zeros((N, N))
        # psi uses the same q_k, p_k, reference and disturbance as the last step
        def psi(x):
            st, xo, _ = self.lib.ioc_psi(self._ws, self._qk, self._pk, x, t, o.eta, self._yref,
                                         self._sig, self._fext, self._Qf, self._Rf, self._lo,
                                         self._hi, self._Qvf, self._yref_k)
            if st != 0:
                raise ConvergenceError(f"psi evaluation failed at t = {t}: {STATUS_MESSAGES[StepStatus(st)]}")
            return xo
        for i in range(N):
            h = rel_step * max(1.0, abs(x0[i]))
            xp = x0.copy(); xp[i] += h
            xm = x0.copy(); xm[i] -= h
            Jpsi[:, i] = (psi(xp) - psi(xm)) / (2 * h)
        return float(np.abs(np.linalg.eigvals(Jpsi)).max())

    @property
    def qp_fallbacks(self) -> int:
        """QPs of the last step solved by the verified active-set fallback instead of Lemke
        (see ``sioc/csrc/iocqp.c``; 0 on normal steps)."""
        return int(self._info[7])

    def debug_qp(self, t: float, state, x=None) -> "IOCQPDebug":
        """The IOC QP of eq (37) exactly as the C core forms and solves it at one iterate.

        Parameters
        ----------
        t : float
            Sampling time t_k (s).
        state : PlantState
            Measured state at t_k (processed as by :meth:`step`: projection, momentum).
        x : array_like (n+s,), optional
            Newton iterate x^(j) = (q^(j), lambda^(j)); default x^(0) = (q_k, lambda_k).

        Returns
        -------
        IOCQPDebug
            H, g, u_unc, z, u and the data zeta2, e, vd of that iteration.  Overwrites the
            controller's measurement buffers (like :meth:`step`) but does not advance it.
        """
        sz, o = self.sizes, self.options
        self._measured(t, state)
        yref = np.array(self.reference(t + o.eta), dtype=float).reshape(sz.r)
        yref_k = np.array(self.reference(t), dtype=float).reshape(sz.r)
        sig = np.zeros(max(1, sz.d))
        if sz.d and o.disturbance_known and self.disturbance is not None:
            sig[:sz.d] = self.disturbance(t + o.eta / 2)
        fext = np.zeros(max(1, 3 * sz.nf))
        if sz.nf:
            fext[:3 * sz.nf] = self.model.point_force_values(t + o.eta / 2)
        if x is None:
            x = np.concatenate([self._qk, self._lk])
        x = np.asarray(x, dtype=float)
        if x.shape != (sz.n + sz.s,):
            raise OptionsError(f"x must have shape ({sz.n + sz.s},), got {x.shape}")
        out = self.lib.ioc_debug(self._ws, self._qk, self._pk, x, t, o.eta, yref, sig, fext,
                                 self._Qf, self._Rf, self._lo, self._hi, self._Qvf, yref_k)
        info = out["qpinfo"]
        return IOCQPDebug(
            status=StepStatus(out["status"]), H=out["H"], g=out["g"], u_unc=out["u_unc"],
            z=out["z"], u=out["u"], zeta2=out["zeta2"], e=out["e"], vd=out["vd"],
            x_new=out["x_new"], Q=np.array(self._Qf), Qv=np.array(self._Qvf), R=np.array(self._Rf),
            u_min=self._lo.copy(), u_max=self._hi.copy(), q_k=self._qk.copy(), y_ref=yref,
            y_ref_k=yref_k, pivots=int(info[0]), lcp_rows=int(info[1]),
            method=("unconstrained", "lemke", "active-set")[int(info[2])])


@dataclass(frozen=True)
class IOCQPDebug:
    """One IOC iteration's QP as solved by the C core (from :meth:`SymplecticIOC.debug_qp`).

    The QP is  min_u u' H u - 2 g' u  s.t.  u_min <= u <= u_max, i.e. eq (37) with the
    velocity term:  |e - zeta2 u|^2_{Q - Qv} + |e - d_k - zeta2 u|^2_{Qv} + |u|^2_R  with
    ``Q`` here the core's Q_hat + Qv (Qv = Qv_hat / eta^2) and Qv d_k = vd.

    Attributes
    ----------
    status : StepStatus
    H : ndarray (m, m)       zeta2' Q zeta2 + R
    g : ndarray (m,)         zeta2' Q e - zeta2' vd
    u_unc : ndarray (m,)     H^-1 g, the unconstrained optimum
    z : ndarray (2m,)        [beta_upper; beta_lower] (zero for infinite bounds)
    u : ndarray (m,)         the QP solution (before any relaxation of the input update)
    zeta2 : ndarray (r, m)   output sensitivity (eq 40) at the iterate
    e : ndarray (r,)         zeta1 - y~_{k+1} (eq 39), m
    vd : ndarray (r,)        Qv (y(q_k) - y~_k) of the velocity term (zero when Qv = 0)
    x_new : ndarray (n+s,)   x^(j+1) = xi1 - xi2 u (eq 35)
    Q, Qv, R, u_min, u_max   the weights and bounds the core used
    q_k, y_ref, y_ref_k      measured q_k, y~(t_k + eta), y~(t_k)
    pivots : int             Lemke pivots
    lcp_rows : int           rows of the LCP (finite bounds only)
    method : str             "unconstrained", "lemke" or "active-set" (verified fallback)
    """

    status: StepStatus
    H: np.ndarray
    g: np.ndarray
    u_unc: np.ndarray
    z: np.ndarray
    u: np.ndarray
    zeta2: np.ndarray
    e: np.ndarray
    vd: np.ndarray
    x_new: np.ndarray
    Q: np.ndarray
    Qv: np.ndarray
    R: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    q_k: np.ndarray
    y_ref: np.ndarray
    y_ref_k: np.ndarray
    pivots: int
    lcp_rows: int
    method: str
