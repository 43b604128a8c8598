"""The controller's one C step entry (``sioc_ioc_endpoint_step``, csrc/loop.c): its binding,
the Python side of a step (the values that have no generated form), joint-coordinate
measurements, the delay's prediction rows and the rollout contract of the chunked loops.
A part of :class:`~sioc.controllers.ioc.SymplecticIOC` (a base class of it, on its buffers).
"""
from __future__ import annotations

import ctypes
import math

import numpy as np

from ..compiled.binder import LOOP_PYTHON
from ..errors import MeasurementError, ShapeError
from ..interfaces import ControllerEntry, PlantState, disturbance_value
from .ioc_problem import _CompiledReference, _PaddedReference, _PostureReference
from .references import Reference

_F8 = np.dtype(np.float64)

__all__ = ["IOCEntry"]


class IOCEntry:
    """The C entry of :class:`~sioc.controllers.ioc.SymplecticIOC` (see the module docstring)."""

    def _endpoint_call(self):
        """The C entry of the end-point velocity term (``sioc_ioc_endpoint_step``) bound to this
        controller's buffers, with the post-processing unit of the model's library for the KKT solve of
        qdot_k (:mod:`sioc.compiled.postprocess`, built and cached on first use; its own
        workspace here); None when it cannot be built (every step then takes the full path)."""
        if self._ep is None:
            from ..compiled.postprocess import post_library
            sz = self.sizes
            try:
                post = post_library(self.user_model)      # same M, Phi as self.model (outputs differ)
                self._ep_RW = np.zeros((5, sz.r))
                self._ep_e0 = np.zeros(sz.r); self._ep_ed0 = np.zeros(sz.r)
                self._ep_qdot = np.zeros(sz.n); self._ep_rows = np.zeros((5, sz.r))
                self._ep_A = [np.ascontiguousarray(a, dtype=float) for a in (self._Av, self._Ad, self._Aa)]
                ep = self.lib.ioc_endpoint_step_call(
                    self._hot, post, rows_in=self._ep_RW, Av=self._ep_A[0], Ad=self._ep_A[1],
                    Aa=self._ep_A[2], e0=self._ep_e0, ed0=self._ep_ed0, qdot=self._ep_qdot,
                    ydot=self._ydot_k, rows=self._ep_rows, ref_fn=self._ref_c, dist_fn=self._dist_c,
                    terms=self._ep_terms)
            except Exception as exc:        # noqa: BLE001 - no C entry: the full path computes the same
                import warnings
                warnings.warn(f"IOC on model {self.model.model.name!r}: its C step entry could not be built "
                              f"({type(exc).__name__}: {exc}); every step runs the Python path",
                              RuntimeWarning, stacklevel=4)
                self._ep = False
                return None
            self._warn_python_callables()
            a = ep.args
            a.Ts, a.h, a.lookahead = float(self.options.soft_start), 1e-5, int(self._lookahead_term)
            a.endpoint = int(self._endpoint_term)
            self._ep_soft = ()               # the soft start copied into the C arguments (none yet)
            self._ep_y0_raw = 0
            d = getattr(self._ref_internal, "derivative", None)
            self._ep_derivative = d if callable(d) else None
            # the reference without the checks of Reference.__call__ when possible (the values'
            # finiteness is checked in C, their number here; the full path raises the typed error)
            self._ep_eval = self._ref_eval if self._ref_eval is not None else self._ref_internal
            self._ep_r, self._ep_rate_d = sz.r, 0
            self._ep_func, self._ep_ref = ep.func, ep.ref
            self._ep_rows_c = self._ref_c is not None       # C evaluates the reference rows
            self._ep_sigma_c = self._dist_c is not None     # and sigma
            self._ep_RW3 = self._ep_RW.reshape(-1)[:3 * sz.r]      # view of rows 0-2
            self._ep = ep
        return self._ep or None

    def _warn_python_callables(self) -> None:
        """One RuntimeWarning when a user callable without a symbolic form makes Python run in
        every step (the reference rows, the known disturbance, the posture nominal)."""
        sz, o = self.sizes, self.options
        slow = []
        if self._ref_c is None:
            slow.append(f"reference {getattr(self.reference, 'name', type(self.reference).__name__)!r}"
                        + (" / posture nominal" if self.posture_joints and self._posture_fun is not None else ""))
        if sz.d and o.disturbance_known and self.disturbance is not None and self._dist_c is None:
            slow.append(f"disturbance {getattr(self.disturbance, 'name', type(self.disturbance).__name__)!r}")
        if slow:
            import warnings
            warnings.warn(f"IOC: {' and '.join(slow)} ha{'ve' if len(slow) > 1 else 's'} no symbolic form, so "
                          "Python evaluates it in every step (the rest runs in C); a Reference / TimeFunction "
                          "with `symbolic` keeps the whole step in C", RuntimeWarning, stacklevel=5)

    def _step_terms(self):
        """The delay's prediction and the limit bounds that follow the state as data of the C
        entry (:meth:`sioc.compiled.binder.ModelLibrary.step_terms`); (args, buffers kept)."""
        sz, o = self.sizes, self.options
        kw = {}
        self._ep_psig_py = False
        if self._delay:
            d = self._delay
            known = bool(sz.d and o.disturbance_known and self.disturbance is not None)
            self._ep_psig = np.zeros((d, max(1, sz.d)))
            self._ep_pfx = np.zeros((d, 3 * sz.nf)) if sz.nf else None
            self._ep_psig_py = known and self._dist_c is None
            kw.update(delay=d, pend=self._pend, psig=self._ep_psig, pfx=self._ep_pfx,
                      pred_ws=self.lib.workspace(), pred_eps=o.eps, pred_maxit=o.max_iter, known=known)
        self._ep_meas = 0
        kw["qdm"] = self._ep_qdm
        if self._lim_vel:
            lim = self.limits
            kw["limits"] = (self._r_task, np.ascontiguousarray(lim.lo, dtype=float),
                            np.ascontiguousarray(lim.hi, dtype=float), self._half_vmax, lim.lookahead,
                            lim.relax, self._lim_lo, self._lim_hi)
        args, keep = self.lib.step_terms(**kw)
        args.head = self._head
        return args, keep

    def _sync_soft(self) -> None:
        """The soft start's (t0, e0, edot0) into the C entry's arguments (when it changed)."""
        if self._soft is self._ep_soft:
            return
        a = self._ep.args
        if self._soft is None:
            a.soft = 0
        else:
            a.t0 = self._soft[0]; self._ep_e0[:] = self._soft[1]; self._ep_ed0[:] = self._soft[2]
            a.soft = 1
        self._ep_soft = self._soft
        self._ep_rate_d = -1

    def rollout_reason(self) -> str | None:
        """None when a chunked closed loop (:mod:`sioc.experiments.closed_loop`) can run this
        controller's steps in C through :meth:`rollout_entry` - the same C entry ``step()``
        calls, so the same bits - else the reason: Python is needed in every step for a
        reference or known disturbance without a symbolic form, point forces of the internal
        model, or the input-rate term (S_hat)."""
        from .ioc import SymplecticIOC
        sz, o = self.sizes, self.options
        if type(self).step is not SymplecticIOC.step:
            return f"{type(self).__name__} overrides step(), which a loop in C would bypass"
        if self._rate_term:
            return "the IOC uses the input-rate term S_hat (u_prev in Python)"
        if self._ref_c is None:
            return "the reference has no symbolic form (evaluated in Python)"
        if sz.d and o.disturbance_known and self.disturbance is not None and self._dist_c is None:
            return "the known disturbance has no symbolic form (evaluated in Python)"
        if sz.nf:
            return "the internal model has point forces (evaluated in Python)"
        if (self._ep if self._ep else self._endpoint_call()) is None:
            return "the controller's C entry could not be built"
        return None

    def rollout_entry(self) -> ControllerEntry:
        """The declared C entry of this controller for a chunked loop (see
        :class:`~sioc.interfaces.ControllerEntry`); only when :meth:`rollout_reason` is None."""
        ep = self._ep if self._ep else self._endpoint_call()
        return ControllerEntry(library=self.lib, args=ctypes.addressof(ep.args), keep=ep,
                               q=self._qk, p=self._pk, u=self._u)

    def rollout_ready(self) -> bool:
        """Whether the next step can run in the C entry (false before the soft start's first
        step, which measures the start offset in Python)."""
        return self._soft is not None or not self._soft_opt

    def rollout_begin(self) -> float:
        """Before a chunk: the Python side's state into the entry's arguments; returns the time
        (s) of the last target y~ (NaN: none), which the chunk continues."""
        self._sync_soft()
        return math.nan if self._yref_time is None else float(self._yref_time)

    def rollout_end(self, completed: int, yref_time: float) -> None:
        """After a chunk of ``completed`` steps whose last target was at ``yref_time`` (s)."""
        self.k += int(completed)
        if completed:
            self._yref_time = float(yref_time)
        if self._delay:
            self._head = self._ep_terms.head

    def rollout_fail(self, status: int, t: float) -> None:
        """Raise the typed error of the C entry's failing ``status`` for the step from ``t`` (s)."""
        t1 = t + self._delay * self.options.eta if self._delay else t
        self._yref_time = t1 + self.options.eta
        self._finish(int(status), t1)

    def _endpoint_rows(self, t: float) -> None:
        """The raw reference rows of ``sioc_ioc_endpoint_step`` for the step from t_k = ``t`` (s):
        the values _prepare / _velocity_target / _reference_rate evaluate, before the soft
        start's blend (applied in C): y~(t_k + eta), y~(t_k + eta +- h) (or the reference's
        ``derivative`` at t_k + eta), y~(t_k) unless the previous step left it, y~(t_k + 2 eta)."""
        RW = self._ep_RW
        if self._soft is not self._ep_soft:
            self._sync_soft()
        if self._ep_rows_c:                 # the C entry evaluates the rows (same code as _target)
            y0_raw = int(self._yref_time != t)
            if y0_raw != self._ep_y0_raw:
                self._ep.args.y0_raw = self._ep_y0_raw = y0_raw
            return
        eta, ev, r = self.options.eta, self._ep_eval, self._ep_r
        t1 = t + eta
        rate_d = int(self._ep_derivative is not None and self._rate_exact(t1))   # as _reference_rate
        if rate_d != self._ep_rate_d:
            self._ep.args.rate_derivative = self._ep_rate_d = rate_d
        if not self._endpoint_term:         # the target (and y~_k) only
            y1 = ev(float(t1))
            if len(y1) != r:
                raise ShapeError("reference shape")
            RW[0] = y1
        elif self._ep_rate_d:               # as _reference_rate
            y1 = ev(float(t1))
            if len(y1) != r:
                raise ShapeError("reference shape")   # the full path names it
            RW[0] = y1
            RW[1] = np.asarray(self._ep_derivative(t1), float).reshape(r)
        else:
            h = 1e-5
            y1, yp, ym = ev(float(t1)), ev(float(t1 + h)), ev(float(t1 - h))
            if len(y1) != r or len(yp) != r or len(ym) != r:
                raise ShapeError("reference shape")
            self._ep_RW3[:] = (*y1, *yp, *ym)         # rows 0-2 (one conversion)
        if self._yref_time == t:           # y~_k: the previous step's y~(t_{k-1} + eta), in C
            if self._ep_y0_raw:
                self._ep.args.y0_raw = self._ep_y0_raw = 0
        else:
            y0 = ev(float(t))
            if len(y0) != r:
                raise ShapeError("reference shape")
            RW[3] = y0
            if not self._ep_y0_raw:
                self._ep.args.y0_raw = self._ep_y0_raw = 1
        if self._lookahead_term:
            y2 = ev(float(t + 2 * eta))
            if len(y2) != r:
                raise ShapeError("reference shape")
            RW[4] = y2

    def _entry_step(self, t: float):
        """The step from t_k = ``t`` by the controller's one C entry (``sioc_ioc_endpoint_step``,
        csrc/loop.c) on the measurement in its buffers (q_k, p_k, or the joint coordinates);
        the Python side evaluates only what has no generated form (reference rows, sigma, point
        forces, the input-rate term).  Returns u, or None when the entry hands the step back
        (the full path then processes the measurement: projection, typed errors); with a delay
        the step is solved from t1 = t + d eta (the predicted state)."""
        ep = self._ep if self._ep else self._endpoint_call()
        if ep is None:
            return None
        t1 = t + self._delay * self.options.eta if self._delay else t
        try:
            if self._delay:
                self._delay_rows(t)
            self._endpoint_rows(t1)
            self._prepare_model(t1, True, self._ep_sigma_c)
            st = self._ep_func(self._ep_ref, t)
        except Exception:    # noqa: BLE001 - the full path raises it in order
            return None
        if st == LOOP_PYTHON:
            return None
        self._yref_time = t1 + self.options.eta
        if self._delay:
            self._head = self._ep_terms.head
        return self._finish(st, t1)

    def _joint_terms(self):
        """The tree embedding (q_joint, qd_joint) -> (q, qdot) of the model as generated C
        (:func:`sioc.dynamics.joint_embedding`, built on first use) bound into the C entry's
        terms; (its input buffers theta, theta_dot, joint names)."""
        if self._joint is None:
            from ..compiled.cfunction import CFunction
            from ..compiled.postprocess import post_library
            from ..dynamics import coordinate_joints, joint_embedding
            from ..errors import ModelError
            try:
                f = joint_embedding(self.user_model)
            except ModelError as tree_exc:
                return self._loop_joint_terms(tree_exc)
            emb = CFunction(f, "sioc_tree_embedding")
            names = tuple(coordinate_joints(self.user_model))
            keep = self.lib.bind_joint_terms(self._ep_terms, emb._bind, post_library(self.user_model),
                                             self._ep_qdm)
            th, thd = emb._bind.inputs
            self._joint = (th, thd, names, emb, keep)
        return self._joint

    def _loop_joint_terms(self, tree_exc):
        """Joint-coordinate measurements of a closed chain: the forward kinematics of
        :class:`sioc.dynamics.ClosedChainJointMap` (generated C functions, Newton in Python; one
        RuntimeWarning), then the (q, qdot) path of step(); MeasurementError naming why when the
        joint coordinates do not determine the state."""
        import warnings
        from ..dynamics import ClosedChainJointMap
        from ..errors import ModelError
        try:
            jmap = ClosedChainJointMap(self.user_model)
        except ModelError as exc:
            raise MeasurementError(f"joint-coordinate measurements: {tree_exc}; and as a closed chain: {exc}") from None
        warnings.warn(f"model {self.user_model.model.name!r} is a closed chain: its joint-coordinate measurements "
                      "are mapped to the state by a Newton solve in Python before the C step (trees run it in C)",
                      RuntimeWarning, stacklevel=4)
        k = len(jmap.joints)
        self._joint = (np.zeros(k), np.zeros(k), tuple(jmap.joints), jmap, None)
        return self._joint

    def _joint_arrays(self, state):
        """(q_joint, qd_joint) of a JointState as float64 (k,) arrays; MeasurementError naming
        the joints for a wrong length or non-finite entries."""
        names = self._joint_terms()[2]
        k = len(names)
        out = []
        for nm, v in (("q_joint", state.q_joint), ("qd_joint", state.qd_joint)):
            try:
                a = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                raise MeasurementError(f"measured {nm} must be numbers, got {type(v).__name__}") from None
            if a.shape != (k,):
                raise MeasurementError(f"measured {nm} must have shape ({k},) (joints {list(names)}), got {a.shape}")
            bad = ~np.isfinite(a)
            if bad.any():
                raise MeasurementError(f"measured {nm} at t = {state.t} is not finite at joint(s) "
                                       f"{[names[i] for i in np.flatnonzero(bad)]}")
            out.append(a)
        return out[0], out[1]

    def _joint_step(self, t: float, state) -> np.ndarray:
        """:meth:`step` for a :class:`~sioc.interfaces.JointState`: the embedding, p = M qdot and
        the IOC step in the one C entry (sioc_ioc_endpoint_step); the full path (the soft start's
        first step, a step the entry hands back) takes the same generated embedding's (q, qdot)."""
        th, thd, names, _, _ = self._joint or self._joint_terms()
        jq, jqd = state.q_joint, state.qd_joint
        if not (type(jq) is np.ndarray and type(jqd) is np.ndarray and jq.dtype == _F8 and jqd.dtype == _F8
                and jq.shape == th.shape and jqd.shape == th.shape
                and math.isfinite(jq.sum()) and math.isfinite(jqd.sum())):
            jq, jqd = self._joint_arrays(state)
        th[...] = jq
        thd[...] = jqd
        if self._joint[4] is None:           # a closed chain: the state by its forward kinematics
            return self.step(t, self._embedded(t, th, thd))
        if self._soft is not None or not self._soft_opt:
            terms = self._ep_terms
            terms.joint = 1
            try:
                u = self._entry_step(t)
            finally:
                terms.joint = 0
            if u is not None:
                return u
        return self._slow_step(t, self._embedded(t, th, thd))

    def _embedded(self, t: float, th, thd) -> PlantState:
        """The (q, qdot) state of the joint coordinates in the embedding's input buffers."""
        emb = self._joint[3]
        q, qd = emb(th, thd, t) if self._joint[4] is None else emb(th, thd)
        return PlantState(t, np.array(q, dtype=float).ravel(), np.array(qd, dtype=float).ravel())

    def _delay_rows(self, t: float) -> None:
        """The rows of the C prediction (sioc_ioc_endpoint_step with a delay) that Python
        provides: sigma(t_j + eta/2) of the known disturbance when it has no generated form, the
        point forces of the internal model, t_j = t + j eta (as :meth:`_predict`)."""
        sz, eta = self.sizes, self.options.eta
        if self._ep_psig_py:
            for j in range(self._delay):
                tj = t + j * eta
                self._ep_psig[j, :sz.d] = disturbance_value(self._dist_fun, tj + eta / 2, sz.d,
                                                            owner="IOC delay prediction", step=self.k)
        if sz.nf:
            for j in range(self._delay):
                self._ep_pfx[j] = self.model.point_force_values(t + j * eta + eta / 2)

    def _compile_time_functions(self) -> None:
        """The internal reference y~(t) (with its exact rate) and the known disturbance sigma(t)
        as generated C (:mod:`sioc.compiled.time_function`) when they have a symbolic form
        (``symbolic``): then every evaluation - the full path's in Python and the hot path's
        in C (``sioc_ioc_endpoint_step``) - runs the same code.  Without a form (a plain
        callable, a spline), the Python objects are evaluated as they are."""
        from ..compiled.time_function import compile_time_function
        from .references import stack_symbolic, symbolic_of
        sz = self.sizes
        self._ref_c = self._dist_c = None
        self._dist_fun = self.disturbance
        r_user, k = self.user_model.sizes.r, len(self.posture_joints)
        nl = sz.r - r_user - k                      # joint-limit rows (zero targets)
        if not (self.posture_joints and self._posture_fun is not None):
            user = self.reference

            def form(t, _u=user, _k=k + nl):
                import casadi as cs
                f = symbolic_of(_u, t)
                return f if f is None or not _k else stack_symbolic([f, (cs.SX.zeros(_k), cs.SX.zeros(0), ())])
            c = compile_time_function(form, sz.r, what=f"reference {user.name!r}")
            if c is not None:
                self._ref_c = c
                if k:          # the posture rows' targets: the offset input (set at reset)
                    c.offset[r_user:r_user + k] = self._posture_value
                    self._posture_value = c.offset[r_user:r_user + k]
                self._ref_internal = _CompiledReference(c, self._ref_internal.name)
        else:
            # a moving posture nominal: with a form of its own (the not-a-knot JointTrajectory of
            # track's nominal_posture) every row is generated C; else the nominal is evaluated in
            # Python and the user's rows still run as generated C where they have a form
            user, nominal = self.reference, self._posture_fun

            def whole(t, _u=user, _n=nominal, _k=nl):
                import casadi as cs
                fu = symbolic_of(_u, t)
                fn = symbolic_of(_n, t) if isinstance(_n, Reference) else None
                if fu is None or fn is None:
                    return None
                return stack_symbolic([fu, fn] + ([(cs.SX.zeros(_k), cs.SX.zeros(0), ())] if _k else []))
            c = compile_time_function(whole, sz.r, what=f"reference {user.name!r} + posture nominal")
            if c is not None:
                self._ref_c = c
                self._ref_internal = _CompiledReference(c, self._ref_internal.name)
            else:
                c = compile_time_function(lambda t, _u=user: symbolic_of(_u, t), r_user,
                                          what=f"reference {user.name!r}")
                post = self._ref_internal.inner if nl else self._ref_internal
                if c is not None and isinstance(post, _PostureReference):
                    post.set_user(_CompiledReference(c, user.name))
                    if nl:         # the padding forwards the rate it has now
                        self._ref_internal = _PaddedReference(post, nl)
        self._compile_disturbance()

    def _compile_disturbance(self) -> None:
        """sigma(t) as generated C when it has a symbolic form (see _compile_time_functions)."""
        from ..compiled.time_function import compile_time_function
        from .references import symbolic_of
        sz, dist = self.sizes, self._disturbance
        self._dist_c, self._dist_fun = None, dist
        if sz.d and self.options.disturbance_known and dist is not None and callable(getattr(dist, "symbolic", None)):
            c = compile_time_function(lambda t, _d=dist: symbolic_of(_d, t), sz.d, rate=False,
                                      what=f"disturbance {getattr(dist, 'name', type(dist).__name__)!r}")
            if c is not None:
                self._dist_c = c
                self._dist_fun = c.value
