"""The symplectic instantaneous optimal controller with exact input saturation.

At every sampling instant the IOC problem (37) is solved *inside* the Newton
iteration of the symplectic step (section IV): per iteration j the C core

1. evaluates F and its Jacobian (eqs 30, 34) at x^(j) and factorizes it,
2. forms xi1 = x^(j) - F'^-1 F and (implicitly) xi2 = F'^-1 B(q_k) (eq 36),
3. linearizes the output at the iterate, zeta1 = y(q^j) + C (xi1 - x^j),
   zeta2 = C xi2 with C = [dy/dq, 0] (for an output linear in q this is the
   paper's constant C, eqs 38-40); zeta2 = (F'^-T C')' B comes from r transposed
   solves of the factorized Jacobian and xi2 u = F'^-1 (B u) from one solve, so
   xi2 (n+s x m) is never formed,
4. solves the QP of eq (37) through the LCP of eqs (48)-(50) with Lemke's
   algorithm, K1 = (zeta2' Q zeta2 + R)^-1 / 2 (eq 45 has a misprint: zeta1); the
   LCP has rows only for the finite bounds (+-inf bounds never activate), and the
   answer is checked against the QP's KKT conditions, with a verified active-set
   fallback (``sioc/csrc/iocqp.c``, shared with :func:`sioc.lcp.solve_ioc_qp`),
5. takes u from eq (46) (free inputs re-solved on Lemke's active set, active
   ones exactly at their bound) and x^(j+1) = xi1 - xi2 u (eq 35),

(optionally, beyond the paper: joint position / velocity limits on the next state as
rows of the same LCP, see :mod:`sioc.controllers.limits` and ``IOCOptions.joint_limits``)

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
the bounds.  ``relaxations`` counts these events per step (0 on normal steps).  With joint
limits the frozen phase keeps the QP's objective (H, g) of its first iteration but
re-linearizes the limit rows every iteration, so the limits still hold at the converged state;
from 3/4 of the cap on u itself is frozen (relaxed rows can keep moving u); this second freeze
is counted in ``relaxations`` too
(an active limit with an unreachable target - the joint pinned, the output error large - is
where psi contracts slowly: 0.44 per iteration measured on the arm at 0.3 m error).

The defaults switch on robust extensions beyond the paper, and a known input delay can be
compensated: see :mod:`sioc.controllers.ioc_options`.
"""
from __future__ import annotations

import math

import numpy as np

from ..compiled.binder import IOCStepInfo
from ..compiled.functions import CompiledModel
from ..compiled.initial_state import InitialState, _min_norm, project_measurement, project_velocities
from ..compiled.state_maps import state_maps
from ..errors import ConstraintRankError, ConvergenceError, LCPError, MeasurementError, OptionsError, ShapeError
from ..integrators.symplectic import STATUS_MESSAGES, StepStatus
from ..interfaces import JointState, StepStats, disturbance_value
from .base import PlantState
from .ioc_analysis import IOCAnalysis, IOCQPDebug
from .ioc_entry import IOCEntry
from .ioc_options import PAPER_METHOD, QD_RATIO, ROBUST_METHOD, IOCOptions
from .ioc_problem import (IOCProblem, _DenseCall, _PaddedReference, _PostureReference, output_sensitivity,
                          output_sensitivity_rank, posture_joints, with_joint_outputs, with_posture_outputs)
from .limits import StateLimits
from .references import Reference, make_reference

_F8 = np.dtype(np.float64)

__all__ = ["IOCOptions", "SymplecticIOC", "IOCQPDebug", "output_sensitivity_rank", "output_sensitivity",
           "with_posture_outputs", "with_joint_outputs", "posture_joints", "StateLimits", "QD_RATIO",
           "PAPER_METHOD", "ROBUST_METHOD"]


class SymplecticIOC(IOCEntry, IOCAnalysis):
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
    #: step() and reset() take a :class:`~sioc.interfaces.JointState` (joint encoders)
    accepts_joint_state = True

    def __init__(self, model: CompiledModel, reference, options: IOCOptions | None = None,
                 disturbance=None):
        pb = IOCProblem.build(model, reference, options if options is not None else IOCOptions())
        self.problem = pb
        # the problem's fields the controller reads (the frozen IOCProblem is their one source)
        self.options, self.user_model, self.model, self.sizes = pb.options, pb.user_model, pb.model, pb.sizes
        self.reference, self.output_rank, self.limits = pb.reference, pb.output_rank, pb.limits
        self.Q, self.R, self.Qv, self.S, self.Qd, self.Qa = pb.Q, pb.R, pb.Qv, pb.S, pb.Qd, pb.Qa
        self.u_min, self.u_max = pb.u_min, pb.u_max
        self.posture_joints: list[str] = list(pb.posture_joints)
        self._posture_fun, self._r_task, self._delay = pb.posture_fun, pb.r_task, pb.delay
        self._Qvf, self._Av, self._Ad, self._Aa = pb.W, pb.Av, pb.Ad, pb.Aa
        self._endpoint_term, self._lookahead_term = pb.endpoint_term, pb.lookahead_term
        self._velocity_term, self._rate_term, self._lim_vel = pb.velocity_term, pb.rate_term, pb.lim_vel
        self._disturbance = disturbance
        self._init_references(reference)
        self._init_workspace()
        self.k = 0
        self.projections = 0

    def _init_references(self, reference) -> None:
        """The internal reference y~ over the internal model's rows (the user's, the posture
        nominal, zeros for the limit rows) and the generated forms of y~ and sigma."""
        pb, sz = self.problem, self.problem.sizes
        self._ref_internal = self.reference
        k = len(self.posture_joints)
        if k:
            self._posture_value = (pb.posture_nominal0.copy() if pb.posture_nominal0 is not None else np.zeros(k))
            self._ref_internal = _PostureReference(self.reference, self._posture_fun, self, k)
        if self.limits is not None:
            self._ref_internal = _PaddedReference(make_reference(self._ref_internal, pb.r_task), len(self.limits.joints))
        self._compile_time_functions()
        if np.any(self.Qa != 0) and not callable(getattr(self._ref_internal, "derivative", None)):
            raise OptionsError(f"Qa_hat (the look-ahead output term) needs the reference's rate, and the "
                               f"reference {getattr(self.reference, 'name', type(reference).__name__)!r} has none "
                               "(a Reference with a derivative or a symbolic form, e.g. Circle, CirclePath3D, a "
                               "TimeFunction): give one or set Qa_hat=0")
        ref = self._ref_internal
        self._ref_eval = (ref._eval if isinstance(ref, Reference) and type(ref).__call__ is Reference.__call__
                          else None)
        self._nshape, self._dshape = (sz.n,), (sz.d,)

    def _init_workspace(self) -> None:
        """The controller's own C workspace (controllers may run in threads), its buffers and
        the C calls bound to them: the IOC core for the full path (_hot_plain), the one C
        entry of step() (_endpoint_call, on first use) and its terms (_step_terms)."""
        pb, o, sz = self.problem, self.options, self.problem.sizes
        model = self.model
        self.lib = model.library(o.variant)
        self._ws = self.lib.workspace()
        self._soft = None          # (t0, e0, edot0) of the soft start, set on the first step
        self._soft_opt = o.soft_start > 0
        self._ydot_k, self._yref_k, self._yref = np.zeros(sz.r), np.zeros(sz.r), np.zeros(sz.r)
        self._yref_time = None     # time of the reference held in self._yref
        self._Qf, self._Rf, self._RSf = pb.Qf, np.asfortranarray(self.R), pb.RS
        self._gS, self._u_prev = np.zeros(sz.m), None     # input-rate term: R + S and S u_prev (core.c)
        self._set_rate = self.lib.input_rate_call(self._ws, self._gS) if self._rate_term else None
        self._lo, self._hi = self.u_min.copy(), self.u_max.copy()
        self._qk, self._pk, self._lk = np.zeros(sz.n), np.zeros(sz.n), np.zeros(sz.s)
        self._q1, self._l1, self._p1 = np.zeros(sz.n), np.zeros(sz.s), np.zeros(sz.n)
        self._u = np.zeros(sz.m)
        self._sig, self._fext = np.zeros(max(1, sz.d)), np.zeros(max(1, 3 * sz.nf))
        self._sig_d = self._sig[:sz.d]          # view of the d entries of the C buffer
        self._info = np.zeros(10)                       # the C step's record (sioc_ioc_info)
        self._rec = IOCStepInfo.from_buffer(self._info)  # ... by name
        self._M, self._M_dense = model.mass_matrix, _DenseCall(model.mass_matrix)
        self._state_maps = None          # (state_maps(model),) once a measurement needs it
        self._post_velocity = None       # PostVelocity of _velocities, built on first use
        # ydot = dy/dq(q) qdot by the C entry's own computation (sioc_output_rate)
        self._or_q, self._or_qd = np.zeros(sz.n), np.zeros(sz.n)
        self._output_rate = self.lib.output_rate_call(self._ws, self._or_q, self._or_qd, self._ydot_k)
        # sioc_ioc_step with its buffer addresses resolved once (see sioc.compiled.binder)
        self._hot_plain = self.lib.ioc_step_call(
            self._ws, self._qk, self._pk, self._lk, self._yref, self._sig, self._fext, self._Qf,
            self._Rf, self._lo, self._hi, self._q1, self._l1, self._p1, self._u, self._info,
            self._Qvf, self._yref_k, eta=o.eta, eps=o.eps, max_iter=o.max_iter)
        # the step arguments of the C entry (and of the checked step, kept for the benchmarks)
        self._hot = self.lib.ioc_checked_step_call(self._hot_plain, float(o.project_tol), dist_fn=self._dist_c)
        self._ep = None
        self.lib.set_ioc_guess(self._ws, o.initial_guess)
        if self.posture_joints and o.posture_refresh > 0:
            # the posture rows' Hessian lagged (sioc_set_posture_rows): Q (Q_hat + velocity
            # terms) does not couple them with the other rows, by construction (IOCProblem)
            self.lib.set_posture_rows(self._ws, self.user_model.sizes.r, len(self.posture_joints),
                                      int(o.posture_refresh))
        self._phi_max = self.lib.phi_max_call(self._ws)   # f(q, t), q checked by the caller
        self._init_limits_and_delay()

    def _init_limits_and_delay(self) -> None:
        """The joint-limit bounds in the workspace, the known delay's pending inputs and
        predictor, and the C entry's terms (_step_terms) over the same buffers."""
        pb, o, sz = self.problem, self.options, self.problem.sizes
        if self.limits is not None:
            lim = self.limits
            self._lim_lo, self._lim_hi = lim.lo.copy(), lim.hi.copy()   # bounds on theta(q_{k+1})
            self._set_limits = self.lib.state_limits_call(self._ws, self._lim_lo, self._lim_hi, lim.relax)
            if self._set_limits() != 0:                          # pragma: no cover - checked in resolve_limits
                raise OptionsError(f"joint limits rejected by the C core: {lim}")
            if self._lim_vel:
                self._half_vmax = pb.half_vmax                   # rad or m (inf: no limit)
                self._lb_q, self._lb_qd = np.zeros(sz.n), np.zeros(sz.n)
        # known input delay: the inputs issued and not yet applied (a ring, oldest at _head) and
        # the symplectic step of the controller's own model that predicts the state at t_{k+d}
        self._pend = np.zeros((self._delay, sz.m))
        self._head = 0
        self._predictor = None
        if self._delay:
            from ..integrators.symplectic import StepOptions, SymplecticStepper
            self._predictor = SymplecticStepper(self.model, StepOptions(eta=o.eta, eps=o.eps, max_iter=o.max_iter,
                                                                        variant=o.variant))
        # the one C entry of step() for every option (sioc_ioc_endpoint_step, _endpoint_call):
        # the end-point terms, the limit bounds that follow the state, the delay's prediction
        # and joint-coordinate measurements are data of its arguments (_step_terms)
        self._ep_qdm = np.zeros(sz.n)        # the measured velocity of the C entry
        self._ep_terms, self._ep_terms_keep = self._step_terms()
        self._joint = None                   # the joint-coordinate measurement, on first use
        if self._lim_vel:       # the C entry's bound computation, for the full path
            self._limit_bounds = self.lib.limit_bounds_call(self._ws, self._ep_terms, self._lb_q,
                                                            self._lb_qd, o.eta)

    @property
    def disturbance(self):
        """sigma(t) (d,) of the internal model (N or N m; used when ``options.disturbance_known``).
        Assigning a new one takes effect at the next step (its compiled form too)."""
        return self._disturbance

    @disturbance.setter
    def disturbance(self, fun) -> None:
        self._disturbance = fun
        self._compile_disturbance()
        self._hot.args.dist.set(None if self._dist_c is None else self._dist_c.c_entry())
        self._hot._keep = (self._hot._keep[0], self._hot._keep[1], self._dist_c)
        if self._ep:
            self._ep.args.dist.set(None if self._dist_c is None else self._dist_c.c_entry())
            self._ep._keep = self._ep._keep + (self._dist_c,)
            self._ep_sigma_c = self._dist_c is not None
            if self._delay:
                sz = self.sizes
                known = bool(sz.d and self.options.disturbance_known and fun is not None)
                self._ep_terms.known = int(known)
                self._ep_psig_py = known and self._dist_c is None

    # ------------------------------------------------------------------ interface
    @property
    def iterations(self) -> int:
        """Newton iterations of the last step (its C status record, info[0])."""
        return int(self._rec.iterations)

    @property
    def pivots(self) -> int:
        """Lemke pivots of the last step (info[3])."""
        return int(self._rec.pivots)

    @property
    def relaxations(self) -> int:
        """Relaxations of the last step (info[5])."""
        return int(self._rec.relaxations)

    @property
    def eta(self) -> float:
        """Sampling period (s) = the internal model's step length."""
        return self.options.eta

    @property
    def stats(self) -> StepStats:
        """Counters of the last step (Newton iterations, Lemke pivots, relaxations) and the
        number of measured states projected since ``reset``."""
        return StepStats(iterations=self.iterations, pivots=self.pivots, relaxations=self.relaxations,
                         projections=self.projections, fallbacks=int(self._rec.lu_fallbacks))

    def reset(self, state: PlantState | InitialState | JointState) -> None:
        """Start a run at ``state`` (lambda guess from an InitialState if given)."""
        if type(state) is JointState:
            th, thd, *_ = self._joint_terms()
            th[...], thd[...] = self._joint_arrays(state)
            state = self._embedded(state.t, th, thd)
        self.k = 0
        lam = getattr(state, "lam", None)
        self._lk[:] = 0.0 if lam is None else lam
        self.lib.set_ioc_guess(self._ws, self.options.initial_guess)    # forget the last step
        self.projections = 0
        self._yref_time = None
        self._u_prev = None
        self._soft = None
        self._pend[:] = 0.0
        self._head = 0
        if self._ep_terms is not None:
            self._ep_terms.head = 0
        if self._rate_term:
            self._gS[:] = 0.0
            np.copyto(self._Rf, self.R)
            self._set_rate()
        if self.posture_joints and self.options.posture_nominal is None:
            q = np.asarray(state.q, dtype=float)
            r_user = self.user_model.sizes.r
            self._posture_value[:] = np.array(self.model.output(q)).ravel()[r_user:r_user + len(self.posture_joints)]

    def posture_nominal(self, t: float = 0.0) -> np.ndarray | None:
        """Nominal coordinates (k,) of :attr:`posture_joints` at t (s) (None without the posture task)."""
        if not self.posture_joints:
            return None
        return (self._posture_value.copy() if self._posture_fun is None
                else np.asarray(self._posture_fun(t), dtype=float).ravel())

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
        phi = self._phi_max(q, t)
        projected = phi > self.options.project_tol
        maps = None
        if projected or p is None:       # Phi, Phi_q, Phi_t, M at one state as generated C
            if self._state_maps is None:
                self._state_maps = (state_maps(self.model),)
            maps = self._state_maps[0]
        if projected:
            o = self.options
            q, _, _ = project_measurement(self.model, q, t, max_correction=o.max_projection,
                                          allow_large_projection=o.allow_large_projection, maps=maps)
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
            qd = project_velocities(self.model, q, qd, t, maps=maps)
            M = np.array(self._M(q)) if maps is None else maps(q, t)[3]
            np.copyto(self._pk, M @ qd)
        np.copyto(self._qk, q)
        if self._lim_vel and not self._delay:
            # (with a delay the bounds follow the predicted state, _predict)
            # thetadot_k from the measured qdot (the plant's velocity; projected above when p
            # was not used), recovered from p only if the state carries no qdot
            qd_l = qd
            if qd_l is not None and p is not None and not projected:
                qd_l = np.asarray(qd_l, dtype=float)
                if qd_l.shape != (sz.n,) or not np.all(np.isfinite(qd_l)):
                    raise MeasurementError(f"measured qdot must be finite with shape ({sz.n},), got {qd_l.shape}")
            if qd_l is None:
                qd_l = self._velocities(q, self._pk, t)
            self._velocity_limits(q, qd_l)
        if self._endpoint_term or (self.options.soft_start > 0 and self.k == 0):
            if p is not None and not projected:      # the momentum was used (a given qdot is not)
                qd = self._velocities(q, self._pk, t)
            self._set_output_rate(q, qd)

    def _velocities(self, q: np.ndarray, p: np.ndarray, t: float) -> np.ndarray:
        """qdot (n,) from (q, p): [M Phi_q^T; Phi_q 0] [qdot; mu] = [p; -Phi_t], by the
        post-processing unit's sparse KKT solve (in the model's library) (:class:`sioc.compiled.binder.PostVelocity`,
        the solve the C hot path uses; built on first use); M qdot = p without constraints.

        Raises
        ------
        ConstraintRankError
            The KKT matrix is singular at q (Phi_q lost rank, or M is singular); the joints
            are named when the rank check finds them.
        """
        sz = self.sizes
        if not sz.s:
            return np.linalg.solve(self._M_dense(q)[0], p)
        if self._post_velocity is None:
            from ..compiled.binder import PostVelocity
            from ..compiled.postprocess import post_library
            self._post_velocity = PostVelocity(post_library(self.user_model))
        f = self._post_velocity
        qd = f(q, p, t)
        if f.singular:
            self.model.check_constraint_rank(q, t, step=self.k, time=t)
            raise ConstraintRankError(
                f"IOC: the KKT matrix [M Phi_q'; Phi_q 0] of model {self.user_model.model.name!r} is "
                f"singular at the measured state (t = {t:.6g} s, step {self.k}): the constraint "
                "Jacobian lost rank or M is singular", step=self.k, time=t)
        return qd.copy()

    def _set_output_rate(self, q: np.ndarray, qd: np.ndarray) -> None:
        """ydot_k = dy/dq(q) qd (r,) into the controller's buffer (the C entry's arithmetic)."""
        np.copyto(self._or_q, q)
        np.copyto(self._or_qd, qd)
        self._output_rate()

    def _velocity_limits(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Bounds on theta(q_{k+1}) (rad or m) from the measured theta_k = theta(q_k) and
        thetadot_k = Theta_q(q_k) qdot_k (module :mod:`sioc.controllers.limits`; qdot_k is the
        measured velocity, recovered from p_k only when the state has none), copied to the
        C workspace: with the end-point velocity thetadot_{k+1} = 2 (theta_{k+1} - theta_k)/eta
        - thetadot_k and mid = theta_k + (eta/2) thetadot_k,

        * position: lo <= theta_{k+1} <= hi,
        * look-ahead (``lookahead``): lo <= theta_{k+1} + (eta/2) thetadot_{k+1} <= hi, i.e.
          (lo + mid)/2 <= theta_{k+1} <= (hi + mid)/2,
        * velocity: |thetadot_{k+1}| <= vmax, i.e. mid - (eta/2) vmax <= theta_{k+1} <= mid + (eta/2) vmax.
        """
        np.copyto(self._lb_q, q)
        np.copyto(self._lb_qd, qd)
        if self._limit_bounds() != 0:        # sioc_state_limit_bounds (csrc/loop.c)
            raise MeasurementError(f"joint-limit bounds from the measured state are not numbers: "
                                   f"[{self._lim_lo}, {self._lim_hi}]")

    def _target(self, t: float) -> np.ndarray:
        """The output target at t (r,), m: y~(t), or its soft start (option ``soft_start``)."""
        y = self._ref_internal(t)
        if self._soft is None:
            return y
        t0, e0, ed0 = self._soft
        tau = (t - t0) / self.options.soft_start
        if tau >= 1.0:
            return y
        tau = max(tau, 0.0)
        sm = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)
        return y + (1.0 - sm) * (e0 + ed0 * (t - t0))

    def _start_soft(self, t: float) -> None:
        if self.options.soft_start > 0 and self.k == 0 and self._soft is None:
            y0 = np.array(self.model.output(self._qk)).ravel()
            e0 = y0 - self._ref_internal(t)
            h = 1e-5
            ed0 = self._ydot_k - (self._ref_internal(t + h) - self._ref_internal(t - h)) / (2 * h)
            self._soft = (float(t), e0, ed0.copy())
            self._yref_time = None

    def _reference_rate(self, t: float) -> np.ndarray:
        """ydot~(t) (r,) in m/s: the reference's ``derivative`` if it has one (and the soft
        start's blend is over at t - h: the target is the reference there), else a central
        difference with h = 1e-5 s."""
        d = getattr(self._ref_internal, "derivative", None)
        if callable(d) and self._rate_exact(t):
            return np.asarray(d(t), float).reshape(self.sizes.r)
        h = 1e-5
        return (self._target(t + h) - self._target(t - h)) / (2 * h)

    def _rate_exact(self, t: float) -> bool:
        """The soft start does not touch the target on [t - h, t + h] (h = 1e-5 s)."""
        return self._soft is None or t - 1e-5 >= self._soft[0] + self.options.soft_start

    def _velocity_target(self, t: float, yref1: np.ndarray, yref0: np.ndarray) -> np.ndarray:
        """The effective y~_k passed to the core: y~_1 - W^+ (Qv' (y~_1 - y~_k) + Qd' (eta/2)
        (ydot_k + ydot~_1) + 3 Qa (y~_2 - y_k + eta ydot_k)), Qv' = Qv/eta^2, Qd' = 4 Qd/eta^2,
        W = Qv' + Qd' + 9 Qa, so that the core's single term |y1 - y_k - (y~_1 - y~_k^eff)|^2_W
        equals the Qv, Qd and Qa terms up to a constant."""
        if not self._endpoint_term:
            return yref0
        eta = self.options.eta
        out = yref1 - self._Av @ (yref1 - yref0) - self._Ad @ (self._ydot_k + self._reference_rate(t + eta))
        if self._lookahead_term:
            yk = np.array(self.model.output(self._qk)).ravel()
            out = out - self._Aa @ (self._target(t + 2 * eta) - yk + eta * self._ydot_k)
        return out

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
            Input within [u_min, u_max], for [t, t + eta]; with ``input_delay_steps = d`` > 0
            for [t + d eta, t + (d + 1) eta], solved from the state predicted there.

        Raises
        ------
        MeasurementError, ConvergenceError, LCPError
        """
        if type(state) is JointState:
            return self._joint_step(t, state)
        if self._soft is not None or not self._soft_opt:
            q, p = state.q, getattr(state, "p", None)
            if p is None:
                p = self._momentum_of(t, q, getattr(state, "qdot", None))
            elif self._lim_vel and not self._delay:
                # the limit bounds take the measured qdot where the state has both (_measured)
                qd = getattr(state, "qdot", None)
                meas = int(type(qd) is np.ndarray and qd.dtype == _F8 and qd.shape == self._nshape)
                if meas:
                    self._ep_qdm[...] = qd
                if meas != self._ep_meas:
                    self._ep_terms.meas = self._ep_meas = meas
            # the hot path: float64 arrays of shape (n,) are copied as they are and checked in C
            # (finite, max |Phi| <= project_tol); anything else, and a measurement the C entry
            # hands back, goes through _measured (typed errors, projection)
            if (type(q) is np.ndarray and type(p) is np.ndarray and q.dtype == _F8 and p.dtype == _F8
                    and q.shape == self._nshape and p.shape == self._nshape):
                self._qk[...] = q
                self._pk[...] = p
                u = self._entry_step(t)
                if u is not None:
                    return u
        return self._slow_step(t, state)

    def _momentum_of(self, t: float, q, qd):
        """p_k = M(q) qdot_k of a measurement that carries qdot only (encoders), as _measured
        computes it (qdot projected onto Phi_q qdot + Phi_t = 0, least change; one evaluation
        of the state maps), so that such a state takes the hot path too; None (the full path)
        for anything else: not float64 arrays of shape (n,), non-finite, q off the manifold
        (the full path projects it), no constraints."""
        if not (type(q) is np.ndarray and type(qd) is np.ndarray and q.dtype == _F8 and qd.dtype == _F8
                and q.shape == self._nshape and qd.shape == self._nshape):
            return None
        if not (math.isfinite(q.sum()) and math.isfinite(qd.sum())):
            return None
        if self._post_velocity is None:
            from ..compiled.binder import PostVelocity
            from ..compiled.postprocess import post_library
            self._post_velocity = PostVelocity(post_library(self.user_model))
        p, r = self._post_velocity.momentum(q, qd, t)
        if r <= 1e-14 * (1.0 + float(np.abs(qd).max())):
            # consistent to rounding (a joint-space or simulated qdot): the projection's
            # correction would be at rounding level too
            return p.copy()
        if self._state_maps is None:
            self._state_maps = (state_maps(self.model),)
        maps = self._state_maps[0]
        if maps is None:
            return None
        phi, J, Pt, M = maps(q, t)
        if not np.abs(phi).max() <= self.options.project_tol:
            return None
        qd = qd - _min_norm(J, J @ qd + Pt)
        return M @ qd

    def _slow_step(self, t: float, state) -> np.ndarray:
        """:meth:`step` through the full measurement processing (:meth:`_measured`)."""
        self._measured(t, state)
        if self._delay:
            t = self._predict(t)
        self._start_soft(t)
        u = self._solve(t)
        if self._delay:
            self._pend[self._head] = u
            self._head = (self._head + 1) % self._delay
            if self._ep_terms is not None:
                self._ep_terms.head = self._head
        return u

    def _predict(self, t: float) -> float:
        """Replace the measured (q_k, p_k, lambda_k) at t by the internal model's prediction at
        t + d eta: d symplectic steps with the pending inputs (oldest first) and the known
        disturbance; returns t + d eta (s)."""
        sz, o = self.sizes, self.options
        eta, d = o.eta, self._delay
        known = sz.d and o.disturbance_known and self.disturbance is not None
        q, p, lam = self._qk, self._pk, self._lk
        for j in range(d):
            tj = t + j * eta
            sig = (disturbance_value(self._dist_fun, tj + eta / 2, sz.d, owner="IOC delay prediction",
                                     step=self.k) if known else None)
            r = self._predictor.step(q, p, lam, tj, self._pend[(self._head + j) % d], sig, k=self.k)
            q, p, lam = r.q, r.p, r.lam
        t1 = t + d * eta
        np.copyto(self._qk, q); np.copyto(self._pk, p); np.copyto(self._lk, lam)
        if self._endpoint_term or (o.soft_start > 0 and self.k == 0) or self._lim_vel:
            qd = self._velocities(q, p, t1)
            if self._endpoint_term or (o.soft_start > 0 and self.k == 0):
                self._set_output_rate(q, qd)
            if self._lim_vel:
                # the bounds of the step the problem solves, t_{k+d} -> t_{k+d+1}: from the
                # predicted theta_{k+d}, thetadot_{k+d} (not the measured ones d steps earlier)
                self._velocity_limits(q, qd)
        return t1

    def _solve(self, t: float) -> np.ndarray:
        self._prepare(t)
        return self._finish(self._hot_plain(t), t)

    def _prepare(self, t: float) -> None:
        """The full path's Python side of the step from t_k = ``t``: the reference rows
        y~(t_k + eta) (and the effective y~_k of the velocity terms), sigma and the point forces
        of the internal model at the midpoint, the input-rate term; into the buffers of the C core."""
        eta = self.options.eta
        if self._velocity_term:
            # y~(t_k) is the previous step's y~(t_{k-1} + eta) when the steps follow each other
            yk = self._yref.copy() if self._yref_time == t else self._target(t)
            np.copyto(self._yref, self._target(t + eta))
            np.copyto(self._yref_k, self._velocity_target(t, self._yref, yk))
        else:
            np.copyto(self._yref, self._target(t + eta))
        self._yref_time = t + eta
        self._prepare_model(t, False)

    def _prepare_model(self, t: float, checked_in_c: bool, sigma_in_c: bool = False) -> None:
        """sigma and the point forces of the internal model at t + eta/2, the input-rate term
        (the part of :meth:`_prepare` after the reference).  ``sigma_in_c``: the C entry
        evaluates sigma itself (the compiled disturbance of sioc_ioc_endpoint_step)."""
        sz, o = self.sizes, self.options
        eta = o.eta
        if sz.d and not sigma_in_c:
            if o.disturbance_known and self.disturbance is not None:
                if checked_in_c:
                    sig = self._dist_fun(t + eta / 2)
                    if type(sig) is not np.ndarray or sig.dtype != _F8:
                        sig = np.asarray(sig, dtype=float)
                    if sig.shape != self._dshape:
                        raise ShapeError("disturbance shape")      # the full path names it
                    self._sig_d[:] = sig
                else:
                    self._sig[:sz.d] = disturbance_value(self._dist_fun, t + eta / 2, sz.d,
                                                         owner="IOC internal model", step=self.k)
            else:
                self._sig[:sz.d] = 0.0
        if sz.nf:
            self._fext[:3 * sz.nf] = self.model.point_force_values(t + eta / 2)
        if self._rate_term:
            if self._u_prev is None:            # first step: no previous input, S = 0
                self._gS[:] = 0.0
                np.copyto(self._Rf, self.R)
            else:
                np.dot(self.S, self._u_prev, out=self._gS)
                np.copyto(self._Rf, self._RSf)
            self._set_rate()

    def _finish(self, st: int, t: float) -> np.ndarray:
        """Counters, the typed error of a failing C status ``st``, the warm start; returns u."""
        if st != 0:
            eta, k = self.options.eta, self.k
            status = StepStatus(st)
            if status == StepStatus.SINGULAR:     # a rank change of Phi_q names the joints
                self.model.check_constraint_rank(self._qk, t, step=k, time=t + eta)
            msg = (f"IOC step {k} (t = {t:.6g} s -> {t + eta:.6g} s) failed: {STATUS_MESSAGES[status]}; "
                   f"residual |F|_inf = {self._rec.residual:.3e}, last relative change {self._rec.rel_change:.3e} "
                   f"after {self.iterations} iterations")
            if status in (StepStatus.LCP_RAY, StepStatus.LCP_PIVOT_LIMIT, StepStatus.LCP_INVALID,
                          StepStatus.LCP_NUMERICAL, StepStatus.BOUND_VIOLATION):
                raise LCPError(msg, step=k, time=t + eta, status=status.name, residual=float(self._rec.residual),
                               iterations=self.iterations)
            raise ConvergenceError(msg, step=k, time=t + eta, residual=float(self._rec.residual),
                                   iterations=self.iterations)
        self._lk[...] = self._l1        # warm start of lambda for the next step
        if self._rate_term:             # u_prev is read by the input-rate term only
            self._u_prev = self._u.copy()
        self.k += 1
        return self._u.copy()

    # ------------------------------------------------------------------ predictions / analysis
    @property
    def prediction(self):
        """The internal model's prediction of the last ``step()``: a tuple of copies
        ``(q_{k+1} (n,), lambda_{k+1} (s,), p_{k+1} (n,))`` - the converged positions
        (m and Euler parameters), constraint multipliers and discrete momenta of eq (35)'s
        final iterate.  There is no ``last`` attribute; this property is the prediction.  With
        ``input_delay_steps = d`` it is the prediction at t_{k+d+1}."""
        return self._q1.copy(), self._l1.copy(), self._p1.copy()

    @property
    def phi_max(self) -> float:
        return float(self._rec.phi_max)

    @property
    def limit_relaxations(self) -> int:
        """QPs of the last step whose joint-limit rows had to be relaxed (incompatible with the
        input bounds, see :mod:`sioc.controllers.limits`; 0 on normal steps and without limits)."""
        return int(self._rec.limit_relaxed)

    @property
    def limit_bounds(self):
        """(lo, hi) (nl,) the bounds on theta(q_{k+1}) (rad or m) the last step used (position
        limits intersected with the look-ahead and velocity bounds, see
        :meth:`_velocity_limits`), or None without limits."""
        if self.limits is None:
            return None
        return self._lim_lo.copy(), self._lim_hi.copy()

    @property
    def qp_fallbacks(self) -> int:
        """QPs of the last step solved by the verified active-set fallback instead of Lemke
        (see ``sioc/csrc/iocqp.c``; 0 on normal steps)."""
        return int(self._rec.qp_fallbacks)
