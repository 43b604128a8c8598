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

from ..compiled.functions import CompiledModel, compile_model
from ..compiled.initial_state import (MAX_PROJECTION, InitialState, project_measurement,
                                      project_velocities)
from ..errors import ConvergenceError, LCPError, MeasurementError, OptionsError
from ..integrators.simulate import velocities_from_momenta
from ..integrators.symplectic import STATUS_MESSAGES, StepStatus, validate_step_settings
from ..interfaces import StepStats, disturbance_value
from .base import PlantState, as_bounds, as_weight_matrix, check_bounds
from .references import Reference, make_reference

__all__ = ["IOCOptions", "SymplecticIOC", "IOCQPDebug", "output_sensitivity_rank", "with_posture_outputs",
           "QD_RATIO", "PAPER_METHOD", "ROBUST_METHOD"]


def output_sensitivity(cm: CompiledModel, q=None, t: float = 0.0) -> np.ndarray:
    """S (r, m) = y_q d(qdd)/du at rest at q (default: the model's reference configuration): the
    constrained accelerations per unit input (KKT [[M, Phi_q^T], [Phi_q, 0]]) seen by the output.
    zeta2 of eq (40) is S eta^2 / 2 to first order, so rank S is the rank of the one-step problem."""
    from ..compiled.joint_coordinates import reference_configuration
    q = reference_configuration(cm) if q is None else np.asarray(q, float)
    M = np.array(cm.mass_matrix(q)); G = np.array(cm.constraint_jacobian(q, t)).reshape(-1, q.size)
    B = np.array(cm.input_matrix(q)).reshape(q.size, -1)
    s = G.shape[0]
    K = np.block([[M, G.T], [G, np.zeros((s, s))]])
    acc = np.linalg.lstsq(K, np.vstack([B, np.zeros((s, B.shape[1]))]), rcond=None)[0][:q.size]
    return np.array(cm.output_jacobian(q)).reshape(-1, q.size) @ acc


def output_sensitivity_rank(cm: CompiledModel, q=None, t: float = 0.0, rtol: float = 1e-9,
                            samples: int = 3, seed: int = 0) -> int:
    """Numerical rank of :func:`output_sensitivity` (singular values above rtol * the largest).

    With ``q`` None the generic rank: the largest over the reference configuration and
    ``samples`` seeded random configurations (q_ref + N(0, 0.05^2) projected onto Phi = 0), so
    that a singular reference configuration (a stretched arm) does not lower it."""
    from ..compiled.initial_state import project_positions
    from ..compiled.joint_coordinates import reference_configuration

    def rank(qq):
        sv = np.linalg.svd(output_sensitivity(cm, qq, t), compute_uv=False)
        return int(np.sum(sv > rtol * sv[0])) if sv.size and sv[0] > 0 else 0
    if q is not None:
        return rank(np.asarray(q, float))
    q0 = reference_configuration(cm)
    best = rank(q0)
    rng = np.random.default_rng(seed)
    for _ in range(samples):
        if best >= min(cm.sizes.r, cm.sizes.m):
            break
        try:
            qq = project_positions(cm, q0 + 0.05 * rng.standard_normal(q0.size), t)
        except Exception:         # a projection that fails says nothing about the rank
            continue
        best = max(best, rank(qq))
    return best


def posture_joints(model) -> list[str]:
    """Joints of the model's JointTorque actuators on revolute / prismatic joints, in input order."""
    from ..model.forces import JointTorque
    out = []
    for a in model.actuators:
        if isinstance(a, JointTorque) and model.joint(a.joint).kind in ("revolute", "prismatic") \
                and a.joint not in out:
            out.append(a.joint)
    return out


def with_posture_outputs(model, joints=None):
    """A new (unfrozen) Model: ``model`` with one :class:`~sioc.model.JointOutput`
    ``posture_<joint>`` (rad or m, zero at q0) appended per joint (default :func:`posture_joints`)."""
    from ..model import JointOutput
    from ..model.assembly import _ITEM_LISTS
    joints = posture_joints(model) if joints is None else list(joints)
    if not joints:
        raise OptionsError(f"model {model.name!r}: the posture task needs JointTorque actuators on revolute "
                           "or prismatic joints (none found); pass posture=False")
    new = object.__new__(type(model))
    d = dict(model.__dict__)
    for key in _ITEM_LISTS:
        d[key] = list(d[key])
    d["_names"] = set(d["_names"])
    d["gravity"] = np.array(d["gravity"], dtype=float)
    d["_frozen"] = False
    d["name"] = f"{model.name}_posture"
    new.__dict__.update(d)
    for j in joints:
        new.add_output(JointOutput(f"posture_{j}", j))
    return new


#: end-point velocity weight of :data:`ROBUST_METHOD`: Qd_hat = QD_RATIO eta^2 Q_hat: from the linearized loop
#: (:func:`sioc.analysis.closed_loop.scalar_loop`) the worst spectral radius over mass errors
#: within +-20 % and every gain Q_hat b^2 >= 1 is 0.61 at this ratio (1.88 without the term)
QD_RATIO = 0.5

#: the options that select the paper's method exactly (no extension beyond it)
PAPER_METHOD = {"Qv_hat": 0.0, "Qd_hat": 0.0, "S_hat": 0.0, "soft_start": 0.0}

#: the extensions beyond the paper chosen from the closed-loop analysis (issue 12): the end-point
#: velocity weight Qd_hat = QD_RATIO eta^2 Q_hat (Qd_hat None) and a 1 s soft start; see
#: :meth:`IOCOptions.robust`.  Not the default yet: the paper's method is (see the class docstring).
ROBUST_METHOD = {"Qd_hat": None, "soft_start": 1.0}


@dataclass(frozen=True)
class IOCOptions:
    """Options of the symplectic IOC (frozen).

    Checked on construction: the step settings (eta, eps, max_iter, variant), that the
    weights and bounds are numbers (weights finite; bounds may be +-inf, never NaN),
    the bounds as given, and the projection settings.  The checks that need the model's
    sizes - shapes against (r, m), Q_hat / Qv_hat symmetric positive semidefinite,
    R_hat positive definite - run only when :class:`SymplecticIOC` is built, so
    ``IOCOptions(Q_hat=-1)`` constructs and the controller raises
    :class:`~sioc.errors.OptionsError` ("Q_hat must be positive semidefinite").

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
    posture : {"auto", True, False}
        Posture task for redundant actuation (module docstring): ``"auto"`` (default) adds it
        when the output sensitivity has rank < m, ``True`` always, ``False`` never (a
        RuntimeWarning names the rank and m when the rank is deficient).
    posture_weight : float
        Weight (per rad^2 or m^2 of joint error) of the posture rows in Q (>= 0).  Default 1e8,
        1e-4 of the default Q_hat (measured: on the Panda pose circle 1e6 lets the self-motion
        drift 1.3 rad, 1e7 0.06 rad, 1e8 0.005 rad, with the pose error unchanged at 2.7e-6 m;
        a constant nominal that the path contradicts moves the tracked outputs by about
        posture_weight / Q_hat times the posture error - 1.4e-5 m on the 3-link arm circle).
    posture_damping : float
        Weight of the posture rows in Qv (damping of the joint velocities toward the nominal's,
        >= 0; default 1e3: holding a point with the 3-link arm it lowers the peak null-space
        joint rate from 0.9 to 0.06 rad/s, the error unchanged).
    posture_nominal : array (k,) or callable, optional
        Nominal joint coordinates (rad or m, zero at the model's q0) of :func:`posture_joints`,
        constant or a function of time t (s) -> (k,) (e.g. a
        :class:`~sioc.controllers.references.JointTrajectory` of the path's inverse kinematics);
        default: the constant coordinates of the state given to ``reset``.
    max_projection : float
        Largest accepted correction |q_projected - q| (Euclidean, units of q) of a measured q
        that is off the manifold; a larger one (a corrupted or wrong measurement, which would
        otherwise flip the sign of u) raises MeasurementError.  Default
        :data:`sioc.compiled.initial_state.MAX_PROJECTION`.
    allow_large_projection : bool
        Accept any correction (the policy of :func:`sioc.compiled.project_measurement`).
    S_hat : float or array
        Input-rate weight (m x m, PSD; default 0 = the paper's method), an extension beyond
        the paper: the cost of eq (37) gains (u - u_prev)' S (u - u_prev) with u_prev the
        previous step's input, i.e. H += S and g += S u_prev in the QP (the LCP keeps its
        size).  Units (N m)^-2 like R_hat.  It damps the -1 mode of the one-step law
        (see :mod:`sioc.analysis.closed_loop`).  The first step after ``reset`` has no
        u_prev and uses S = 0.
    Qd_hat : float, array or None
        Weight (r x r, PSD, units (m/s)^-2) of the end-point output velocity, an extension
        beyond the paper; default 0 = the paper's method; None = ``QD_RATIO * eta^2 * Q_hat``, the value chosen from the closed-loop analysis (:meth:`robust`): the cost of eq (37)
        gains |ydot_{k+1} - ydot~_{k+1}|^2_Qd with the scheme's end-point velocity
        ydot_{k+1} = 2 (y_{k+1} - y_k)/eta - ydot_k (the midpoint rule's momentum update
        p_{k+1} = 2 M v_m - p_k in output space; ydot_k = C(q_k) qdot_k measured) and
        ydot~ the reference's time derivative (central difference, h = 1e-5 s).  Unlike
        Qv_hat (which weights y_{k+1} - y_k, fixed once y_{k+1} is) it weights the state
        the one-step law leaves free, and so damps its -1 mode
        (:mod:`sioc.analysis.closed_loop`: Qd = 0.5 eta^2 Q_hat keeps the loop's spectral
        radius <= 0.62 for mass errors within +-20 % at every gain).
    soft_start : float
        Length T_s (s) of a soft start of the reference (extension; default 0 = the paper's
        method): the first step after ``reset`` measures the output offset e_0 = y(q_0) -
        y~(t_0) and its rate edot_0, and the controller tracks y~(t) + (1 - s(tau)) (e_0 +
        edot_0 (t - t_0)), tau = (t - t_0)/T_s, s the quintic smoothstep (s, s', s'' = 0, 0, 0
        at tau = 0 and 1, 0, 0 at tau = 1): a target that starts at the measured state (no
        start-up kick) and joins y~ smoothly at t_0 + T_s.  Errors are still reported
        against y~.  The 1.0 s of :meth:`robust` brings the serial arm (also 20 % heavier) from rest onto the moving
        circle within the 50 N m bounds without a saturated step; from a consistent start
        (on the path with the path's velocity) the offset is zero and nothing changes.

    The defaults are the paper's method (``IOCOptions(**PAPER_METHOD, ...)``, or :meth:`paper`);
    :meth:`robust` switches on the extensions chosen from the closed-loop analysis
    (issue 12: they damp the one-step law's -1 mode and the start-up kick).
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
    posture: object = "auto"
    posture_weight: float = 1e8
    posture_damping: float = 1e3
    posture_nominal: object = None
    S_hat: object = 0.0
    Qd_hat: object = 0.0
    soft_start: float = 0.0

    def __post_init__(self):
        validate_step_settings(self.eta, self.eps, self.max_iter, self.variant)
        for name in ("Q_hat", "R_hat", "u_min", "u_max", "Qv_hat", "S_hat", "Qd_hat"):
            if name == "Qd_hat" and self.Qd_hat is None:
                continue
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
        if isinstance(self.soft_start, bool) or not isinstance(self.soft_start, (int, float)) \
                or not (self.soft_start >= 0 and math.isfinite(self.soft_start)):
            raise OptionsError(f"soft_start must be a finite number of seconds >= 0, got {self.soft_start!r}")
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
        if not (self.posture == "auto" or isinstance(self.posture, bool)):
            raise OptionsError(f"posture must be 'auto', True or False, got {self.posture!r}")
        for name in ("posture_weight", "posture_damping"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise OptionsError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.posture_nominal is not None and not callable(self.posture_nominal):
            try:
                a = np.asarray(self.posture_nominal, dtype=float)
            except (TypeError, ValueError):
                a = np.array([np.nan])
            if a.ndim != 1 or not np.all(np.isfinite(a)):
                raise OptionsError(f"posture_nominal must be a finite 1-D array (rad or m), got "
                                   f"{self.posture_nominal!r}")

    @classmethod
    def paper(cls, **kw) -> "IOCOptions":
        """Options of the paper's method (every extension off), other fields from ``kw``."""
        return cls(**{**PAPER_METHOD, **kw})

    @classmethod
    def robust(cls, **kw) -> "IOCOptions":
        """The extensions chosen from the closed-loop analysis (:data:`ROBUST_METHOD`: end-point
        velocity weight Qd_hat = QD_RATIO eta^2 Q_hat, 1 s soft start), other fields from ``kw``."""
        return cls(**{**ROBUST_METHOD, **kw})

    def endpoint_velocity_weight(self, r: int) -> np.ndarray:
        """Qd (r, r) of the end-point output-velocity term, checked symmetric PSD."""
        if self.Qd_hat is None:
            return QD_RATIO * self.eta ** 2 * as_weight_matrix(self.Q_hat, r, "Q_hat")
        Qd = as_weight_matrix(self.Qd_hat, r, "Qd_hat")
        if not np.allclose(Qd, Qd.T, rtol=1e-12, atol=0) or np.linalg.eigvalsh(Qd).min() < -1e-12 * max(1.0, np.abs(Qd).max()):
            raise OptionsError("Qd_hat must be symmetric positive semidefinite")
        return Qd

    def input_rate_weight(self, m: int) -> np.ndarray:
        """S (m, m) of the input-rate term, checked symmetric positive semidefinite."""
        S = as_weight_matrix(self.S_hat, m, "S_hat")
        if not np.allclose(S, S.T, rtol=1e-12, atol=0) or np.linalg.eigvalsh(S).min() < -1e-12 * max(1.0, np.abs(S).max()):
            raise OptionsError("S_hat must be symmetric positive semidefinite")
        return S

    def resolved(self, m: int, r: int):
        """(Q (r,r), R (m,m), u_min (m,), u_max (m,), Qv (r,r)) checked against the model sizes."""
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
        self.options = options if options is not None else IOCOptions()
        sz = model.sizes
        if sz.m == 0 or sz.r == 0:
            raise OptionsError(f"model {model.model.name!r} needs actuators and outputs for IOC "
                               f"(m={sz.m}, r={sz.r})")
        self.user_model = model
        self.Q, self.R, self.u_min, self.u_max, self.Qv = self.options.resolved(sz.m, sz.r)
        self.S = self.options.input_rate_weight(sz.m)
        self.Qd = self.options.endpoint_velocity_weight(sz.r)
        self.reference: Reference = make_reference(reference, sz.r)
        self.output_rank = output_sensitivity_rank(model)
        self.posture_joints: list[str] = []
        Qc, Qvc, self._ref_internal = self.Q, self.Qv, self.reference
        o = self.options
        if o.posture is True or (o.posture == "auto" and self.output_rank < sz.m):
            self.posture_joints = posture_joints(model.model)
            k = len(self.posture_joints)
            self._posture_fun = o.posture_nominal if callable(o.posture_nominal) else None
            if self._posture_fun is not None:
                k_fun = np.size(self._posture_fun(0.0))
                if k_fun != k:
                    raise OptionsError(f"posture_nominal(t) returns {k_fun} entries; the posture joints are "
                                       f"{self.posture_joints} ({k})")
            elif o.posture_nominal is not None and np.size(o.posture_nominal) != k:
                raise OptionsError(f"posture_nominal has {np.size(o.posture_nominal)} entries; the posture "
                                   f"joints are {self.posture_joints} ({k})")
            model = compile_model(with_posture_outputs(model.model, self.posture_joints), base=model)
            Qc = np.zeros((sz.r + k, sz.r + k)); Qc[:sz.r, :sz.r] = self.Q
            Qc[sz.r:, sz.r:] = o.posture_weight * np.eye(k)
            Qvc = np.zeros_like(Qc); Qvc[:sz.r, :sz.r] = self.Qv
            Qvc[sz.r:, sz.r:] = o.posture_damping * np.eye(k)
            self._posture_value = (np.asarray(o.posture_nominal, dtype=float).copy()
                                   if o.posture_nominal is not None and self._posture_fun is None else np.zeros(k))
            user_ref, r_user = self.reference, sz.r

            def internal(t, _ref=user_ref, _self=self):
                post = _self._posture_value if _self._posture_fun is None else _self._posture_fun(t)
                return np.concatenate([_ref(t), post])
            self._ref_internal = make_reference(internal, sz.r + k)
            sz = model.sizes
        elif self.output_rank < sz.m:
            import warnings
            warnings.warn(f"model {model.model.name!r}: the output sensitivity has rank {self.output_rank} < "
                          f"m = {sz.m} inputs and the posture task is off: {sz.m - self.output_rank} input "
                          "direction(s) are seen by no output and drift (IOCOptions(posture='auto') adds it)",
                          RuntimeWarning, stacklevel=2)
        self.model = model
        self.sizes = sz
        self.disturbance = disturbance
        self.lib = model.library(self.options.variant)
        self._ws = self.lib.workspace()      # own C workspace: controllers may run in threads
        eta = self.options.eta
        # the C core takes Q + Qv/eta^2 and Qv/eta^2 (see set_velocity_term in core.c)
        # The end-point velocity term |2 (y1 - y_k)/eta - ydot_k - ydot~_1|^2_Qd is, like the
        # difference term |(y1 - y_k - (y~_1 - y~_k))/eta|^2_Qv, a weighted distance of y1 from
        # a target; their sum is one such term with W = Qv/eta^2 + 4 Qd/eta^2 and the combined
        # target passed to the core as an effective y~_k (see _set_velocity_targets).
        Qdc = np.zeros_like(Qc)                 # posture rows carry no end-point term
        r_user = self.user_model.sizes.r
        Qdc[:r_user, :r_user] = self.Qd
        Qv1, Qd1 = Qvc / eta ** 2, 4.0 * Qdc / eta ** 2
        self._Qvf = np.asfortranarray(Qv1 + Qd1)
        Winv = np.linalg.pinv(self._Qvf)
        self._Av = Winv @ Qv1
        self._Ad = Winv @ Qd1 * (eta / 2)
        self._endpoint_term = bool(np.any(Qdc != 0))
        self._soft = None          # (t0, e0, edot0) of the soft start, set on the first step
        self._ydot_k = np.zeros(sz.r)
        self._Qf = np.asfortranarray(Qc + self._Qvf); self._Rf = np.asfortranarray(self.R)
        # input-rate term: the core takes R + S as R and S u_prev in its workspace (core.c)
        self._rate_term = bool(np.any(self.S != 0))
        self._RSf = np.asfortranarray(self.R + self.S)
        self._gS = np.zeros(sz.m)
        self._u_prev = None
        self._set_rate = None
        if self._rate_term:
            self._set_rate = self.lib.input_rate_call(self._ws, self._gS)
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
        self._velocity_term = bool(np.any(Qvc != 0)) or self._endpoint_term
        self._yref_time = None      # time of the reference held in self._yref
        self._phi_max = self.lib.phi_max_call(self._ws)   # f(q, t), q checked by the caller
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
        self._u_prev = None
        self._soft = None
        if self._rate_term:
            self._gS[:] = 0.0
            np.copyto(self._Rf, self.R)
            self._set_rate()
        if self.posture_joints and self.options.posture_nominal is None:
            q = np.asarray(state.q, dtype=float)
            self._posture_value[:] = np.array(self.model.output(q)).ravel()[self.user_model.sizes.r:]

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
        if self._endpoint_term or (self.options.soft_start > 0 and self.k == 0):
            if qd is None or (p is not None and not projected):   # the momentum was used
                qd = velocities_from_momenta(self.model, q[None], self._pk[None], t)[0]
            self._ydot_k[:] = np.array(self.model.output_jacobian(q)) @ qd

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
        """ydot~(t) (r,) in m/s: the reference's ``derivative`` if it has one, else a central
        difference with h = 1e-5 s."""
        d = getattr(self._ref_internal, "derivative", None)
        if callable(d) and self._soft is None:
            return np.asarray(d(t), float).reshape(self.sizes.r)
        h = 1e-5
        return (self._target(t + h) - self._target(t - h)) / (2 * h)

    def _velocity_target(self, t: float, yref1: np.ndarray, yref0: np.ndarray) -> np.ndarray:
        """The effective y~_k passed to the core: y~_1 - W^+ (Qv' (y~_1 - y~_k) + Qd' (eta/2)
        (ydot_k + ydot~_1)), so that the core's single term |y1 - y_k - (y~_1 - y~_k^eff)|^2_W
        equals the Qv and Qd terms up to a constant."""
        if not self._endpoint_term:
            return yref0
        eta = self.options.eta
        return yref1 - self._Av @ (yref1 - yref0) - self._Ad @ (self._ydot_k + self._reference_rate(t + eta))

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
        self._start_soft(t)
        return self._solve(t)

    def _solve(self, t: float) -> np.ndarray:
        sz, o = self.sizes, self.options
        eta = o.eta
        if self._velocity_term:
            # y~(t_k) is the previous step's y~(t_{k-1} + eta) when the steps follow each other
            yk = self._yref.copy() if self._yref_time == t else self._target(t)
            np.copyto(self._yref, self._target(t + eta))
            np.copyto(self._yref_k, self._velocity_target(t, self._yref, yk))
        else:
            np.copyto(self._yref, self._target(t + eta))
        self._yref_time = t + eta
        if sz.d:
            if o.disturbance_known and self.disturbance is not None:
                self._sig[:sz.d] = disturbance_value(self.disturbance, t + eta / 2, sz.d,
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
        self._u_prev = self._u.copy()
        self.k += 1
        return self._u.copy()

    # ------------------------------------------------------------------ predictions / analysis
    @property
    def prediction(self):
        """The internal model's prediction of the last ``step()``: a tuple of copies
        ``(q_{k+1} (n,), lambda_{k+1} (s,), p_{k+1} (n,))`` - the converged positions
        (m and Euler parameters), constraint multipliers and discrete momenta of eq (35)'s
        final iterate.  There is no ``last`` attribute; this property is the prediction."""
        return self._q1.copy(), self._l1.copy(), self._p1.copy()

    @property
    def phi_max(self) -> float:
        return float(self._info[4])

    def _psi_c(self, t: float, x) -> np.ndarray:
        """psi(x) (Remark 2) as the C core computes it, with the last step's data."""
        o = self.options
        st, xo, _ = self.lib.ioc_psi(self._ws, self._qk, self._pk, np.asarray(x, float), t, o.eta,
                                     self._yref, self._sig, self._fext, self._Qf, self._Rf, self._lo,
                                     self._hi, self._Qvf, self._yref_k)
        if st != 0:
            raise ConvergenceError(f"psi evaluation failed at t = {t}: {STATUS_MESSAGES[StepStatus(st)]}")
        return xo

    def psi_jacobian(self, t: float, x=None, *, exact: bool = True, rel_step: float = 1e-6) -> np.ndarray:
        """Jacobian d psi / dx (n+s, n+s) of the closed-loop map psi (Remark 2, eqs 52-53).

        Parameters
        ----------
        t : float
            Sampling time t_k (s) of the last :meth:`step` (its q_k, p_k, reference,
            disturbance and u_prev are used).
        x : array_like (n+s,), optional
            Iterate (q, lambda); default the last converged x* = (q_{k+1}, lambda_{k+1}).
        exact : bool
            True (default): implicit function theorem through the Newton system and the QP's
            active set at x, by CasADi AD (:mod:`sioc.analysis.psi`).  False: central finite
            differences of the C core's psi with step ``rel_step * max(1, |x_i|)``.
        """
        sz, o = self.sizes, self.options
        x0 = np.concatenate([self._q1, self._l1]) if x is None else np.asarray(x, float)
        if x0.shape != (sz.n + sz.s,):
            raise OptionsError(f"x must have shape ({sz.n + sz.s},), got {x0.shape}")
        if exact:
            from ..analysis.psi import psi_jacobian_at
            out = self.lib.ioc_debug(self._ws, self._qk, self._pk, x0, t, o.eta, self._yref, self._sig,
                                     self._fext, self._Qf, self._Rf, self._lo, self._hi, self._Qvf,
                                     self._yref_k)
            if out["status"] != 0:
                raise ConvergenceError(f"psi evaluation failed at t = {t}: "
                                       f"{STATUS_MESSAGES[StepStatus(out['status'])]}")
            _, Jp, _ = psi_jacobian_at(
                self.model, o.variant, qk=self._qk, pk=self._pk, x=x0, tk=t, eta=o.eta,
                sigma=self._sig[:sz.d], fext=self._fext[:3 * sz.nf], yref=self._yref, Q=self._Qf,
                R=self._Rf, vd=out["vd"], gS=self._gS.copy(), u_qp=out["u"], u_min=self._lo,
                u_max=self._hi)
            return Jp
        N = sz.n + sz.s
        Jpsi = np.zeros((N, N))
        for i in range(N):
            h = rel_step * max(1.0, abs(x0[i]))
            xp = x0.copy(); xp[i] += h
            xm = x0.copy(); xm[i] -= h
            Jpsi[:, i] = (self._psi_c(t, xp) - self._psi_c(t, xm)) / (2 * h)
        return Jpsi

    def psi_spectral_radius(self, t: float, rel_step: float = 1e-6, *, exact: bool = True) -> float:
        """Spectral radius of d psi / dx (Remark 2, eqs 52-53) at the last converged x*:
        exact by default, by central differences with ``exact=False`` (see :meth:`psi_jacobian`)."""
        return float(np.abs(np.linalg.eigvals(self.psi_jacobian(t, exact=exact, rel_step=rel_step))).max())

    @property
    def qp_fallbacks(self) -> int:
        """QPs of the last step solved by the verified active-set fallback instead of Lemke
        (see ``sioc/csrc/iocqp.c``; 0 on normal steps)."""
        return int(self._info[7])

    def debug_qp(self, t: float, state, x=None, u_prev=None) -> "IOCQPDebug":
        """The IOC QP of eq (37) exactly as the C core forms and solves it at one iterate.

        Parameters
        ----------
        t : float
            Sampling time t_k (s).
        state : PlantState
            Measured state at t_k (processed as by :meth:`step`: projection, momentum).
        x : array_like (n+s,), optional
            Newton iterate x^(j) = (q^(j), lambda^(j)); default x^(0) = (q_k, lambda_k).
        u_prev : array_like (m,), optional
            Previous input of the input-rate term (used only when ``S_hat`` != 0; default:
            the controller's own, none before the first step, i.e. S off).

        Returns
        -------
        IOCQPDebug
            H, g, u_unc, z, u and the data zeta2, e, vd of that iteration.  Overwrites the
            controller's measurement buffers (like :meth:`step`) but does not advance it.
        """
        sz, o = self.sizes, self.options
        self._measured(t, state)
        yref = np.array(self._target(t + o.eta), dtype=float).reshape(sz.r)
        yref_k = self._velocity_target(t, yref, np.array(self._target(t), dtype=float).reshape(sz.r))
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
        saved = (self._gS.copy(), self._Rf.copy())
        if self._rate_term:
            up = self._u_prev if u_prev is None else np.asarray(u_prev, float).reshape(sz.m)
            if up is None:
                self._gS[:] = 0.0; np.copyto(self._Rf, self.R)
            else:
                np.dot(self.S, up, out=self._gS); np.copyto(self._Rf, self._RSf)
            self._set_rate()
        try:
            out = self.lib.ioc_debug(self._ws, self._qk, self._pk, x, t, o.eta, yref, sig, fext,
                                     self._Qf, self._Rf, self._lo, self._hi, self._Qvf, yref_k)
            R_used, gS_used = np.array(self._Rf), self._gS.copy()
        finally:
            if self._rate_term:
                self._gS[:] = saved[0]; np.copyto(self._Rf, saved[1]); self._set_rate()
        info = out["qpinfo"]
        return IOCQPDebug(
            status=StepStatus(out["status"]), H=out["H"], g=out["g"], u_unc=out["u_unc"],
            z=out["z"], u=out["u"], zeta2=out["zeta2"], e=out["e"], vd=out["vd"],
            x_new=out["x_new"], Q=np.array(self._Qf), Qv=np.array(self._Qvf), R=R_used,
            u_min=self._lo.copy(), u_max=self._hi.copy(), q_k=self._qk.copy(), y_ref=yref,
            y_ref_k=yref_k, pivots=int(info[0]), lcp_rows=int(info[1]),
            method=("unconstrained", "lemke", "active-set")[int(info[2])], gS=gS_used)


@dataclass(frozen=True)
class IOCQPDebug:
    """One IOC iteration's QP as solved by the C core (from :meth:`SymplecticIOC.debug_qp`).

    The QP is  min_u u' H u - 2 g' u  s.t.  u_min <= u <= u_max, i.e. eq (37) with the
    velocity term:  |e - zeta2 u|^2_{Q - Qv} + |e - d_k - zeta2 u|^2_{Qv} + |u|^2_R_hat
    + |u - u_prev|^2_S  with ``Q`` here the core's Q_hat + Qv (Qv = Qv_hat / eta^2),
    Qv d_k = vd, ``R`` = R_hat + S and ``gS`` = S u_prev.

    Attributes
    ----------
    status : StepStatus
    H : ndarray (m, m)       zeta2' Q zeta2 + R   (R = R_hat + S)
    g : ndarray (m,)         zeta2' Q e - zeta2' vd + gS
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
    gS: np.ndarray | None = None   # (m,) S u_prev of the input-rate term (zero when S = 0)
