"""The options of the symplectic IOC (:class:`IOCOptions`) and the method presets.

``IOCOptions`` is frozen and checked on construction; the checks that need the model's sizes
(shapes, the weights' symmetry and definiteness) run when :class:`~sioc.controllers.ioc.SymplecticIOC`
is built (:meth:`IOCOptions.resolved` and the weight methods, one validator:
:func:`weight_matrix`).  :data:`PAPER_METHOD` selects the paper's method exactly,
:data:`ROBUST_METHOD` names the defaults (extensions chosen from the closed-loop analysis).

Defaults: the robust extensions, not the paper's bare method (issue 12)
-----------------------------------------------------------------------
``IOCOptions()`` switches on two extensions beyond the paper, chosen from the linearized
closed loop (:mod:`sioc.analysis.closed_loop`): the end-point output-velocity weight
Qd_hat = QD_RATIO eta^2 Q_hat (``Qd_hat=None``) and a 1 s soft start of the reference
(``soft_start=1.0``).  Why: the paper's one-step law is deadbeat in position, which leaves the
end-point velocity free; the midpoint rule flips a velocity error every step (a pole at
z = -1), marginal for an exact model and unstable for any lighter plant (scalar model
rho = 1.41 at -10 % mass, 1.88 at -20 %; the serial arm's linearized loop at Q/R = 1e13 with a
10 % lighter plant: 1.37).  Qd_hat = 0.5 eta^2 Q_hat moves that pole inside: rho <= 0.61 over
mass errors within +-20 % at every gain (the arm's loop: 0.41), and the soft start removes the
start-up kick and the 2-3 s of bang-bang saturation from rest.  :meth:`IOCOptions.paper` (or
``IOCOptions(**PAPER_METHOD, ...)``) gives the paper's method exactly; everything in sioc that
reproduces a number of the paper (``sioc reproduce``, the tables, Figs 2-7, the baselines, the
co-simulation's paper tables) passes it explicitly.

Known input delay (``input_delay_steps = d``)
--------------------------------------------
An actuator that applies the input computed at t_k over (t_{k+d}, t_{k+d+1}] destabilizes the
uncompensated law for every weight (:func:`sioc.analysis.closed_loop.scalar_loop` with
``delay=1``).  With ``input_delay_steps=d`` the controller keeps the d inputs it has issued and
the plant has not yet applied (zero before the first ones, as
:class:`sioc.studies.case.PerturbedPlant` applies), predicts (q, p, lambda) at t_{k+d} with the
symplectic step of its own compiled model (:class:`~sioc.integrators.SymplecticStepper`, same
variant, the known disturbance), and solves the one-step problem (37) from that predicted state
for the interval [t_{k+d}, t_{k+d+1}] - a Smith-predictor form of the paper's law.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Literal

import numpy as np

from ..compiled.initial_state import MAX_PROJECTION
from ..errors import OptionsError
from ..integrators.symplectic import validate_step_settings
from .base import as_bounds, as_weight_matrix, check_bounds
from .limits import as_state_limits

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from .limits import StateLimits

__all__ = ["IOCOptions", "IOCWeights", "PostureTask", "MeasurementPolicy", "SolverSettings", "QD_RATIO",
           "PAPER_METHOD", "ROBUST_METHOD", "weight_matrix"]


def weight_matrix(value, size: int, name: str, *, definite: bool = False) -> np.ndarray:
    """The (size, size) weight ``value`` (a scalar means value * I) checked symmetric and
    positive semidefinite (``definite``: positive definite); OptionsError naming ``name``."""
    W = as_weight_matrix(value, size, name)
    if not np.allclose(W, W.T, rtol=1e-12, atol=0):
        raise OptionsError(f"{name} must be symmetric")
    lam = np.linalg.eigvalsh(W).min() if W.size else 1.0
    if definite and not lam > 0:
        raise OptionsError(f"{name} must be positive definite")
    if not definite and lam < -1e-12 * max(1.0, np.abs(W).max()):
        raise OptionsError(f"{name} must be symmetric positive semidefinite" if name != "Q_hat"
                           else "Q_hat must be positive semidefinite")
    return W


#: end-point velocity weight of the defaults (:data:`ROBUST_METHOD`): Qd_hat = QD_RATIO eta^2 Q_hat:
#: from the linearized loop (:func:`sioc.analysis.closed_loop.scalar_loop`) the worst spectral
#: radius over mass errors within +-20 % and every gain Q_hat b^2 >= 1 is 0.61 at this ratio
#: (1.88 without the term)
QD_RATIO = 0.5

#: the options that select the paper's method exactly (no extension beyond it); see :meth:`IOCOptions.paper`
PAPER_METHOD = {"Qv_hat": 0.0, "Qd_hat": 0.0, "Qa_hat": 0.0, "S_hat": 0.0, "soft_start": 0.0,
                "joint_limits": None, "initial_guess": "paper"}

#: the extensions beyond the paper chosen from the closed-loop analysis (issue 12), which are the
#: defaults of :class:`IOCOptions`: the end-point velocity weight Qd_hat = QD_RATIO eta^2 Q_hat
#: (Qd_hat None), a 1 s soft start and the extrapolated initial guess of the iteration;
#: :meth:`IOCOptions.robust` names them explicitly
ROBUST_METHOD = {"Qd_hat": None, "soft_start": 1.0, "initial_guess": "extrapolate"}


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
    posture_refresh : int
        How often the posture rows' part of the QP Hessian, zeta2_p' Q_p zeta2_p, is
        recomputed (>= 0; 0: at every iteration, the exact method).  K > 0: at the first
        iteration of every K-th step and at the third and later iterations of any step, and
        reused at the others, whose gradient stays exact (one solve and one transposed solve),
        so a converged step meets the same QP optimality conditions and only the
        iteration's path changes (results agree to the Newton tolerance: |du| <= 1e-12 N m
        on the 64-link chain's loop).  That part costs k transposed solves and O(m^2 k) per
        iteration - O(N^2) for an N-joint arm, against O(N) for the rest.  Default 10
        (measured, ``benchmarks/bench_posture_refresh.py``: IOC step of the 64-link chain
        0.70x, of the 32-link chain 0.77x, 8 and 16 links within noise; 100 gains no more).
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
        beyond the paper.  Default None = ``QD_RATIO * eta^2 * Q_hat`` (0.5 eta^2 Q_hat), the
        value chosen from the closed-loop analysis; 0 = the paper's method (:meth:`paper`).  The cost of eq (37)
        gains |ydot_{k+1} - ydot~_{k+1}|^2_Qd with the scheme's end-point velocity
        ydot_{k+1} = 2 (y_{k+1} - y_k)/eta - ydot_k (the midpoint rule's momentum update
        p_{k+1} = 2 M v_m - p_k in output space; ydot_k = C(q_k) qdot_k measured) and
        ydot~ the reference's time derivative (central difference, h = 1e-5 s).  Unlike
        Qv_hat (which weights y_{k+1} - y_k, fixed once y_{k+1} is) it weights the state
        the one-step law leaves free, and so damps its -1 mode
        (:mod:`sioc.analysis.closed_loop`: Qd = 0.5 eta^2 Q_hat keeps the loop's spectral
        radius <= 0.62 for mass errors within +-20 % at every gain).
    soft_start : float
        Length T_s (s) of a soft start of the reference (extension; default 1.0 s; 0 = the
        paper's method): the first step after ``reset`` measures the output offset e_0 = y(q_0) -
        y~(t_0) and its rate edot_0, and the controller tracks y~(t) + (1 - s(tau)) (e_0 +
        edot_0 (t - t_0)), tau = (t - t_0)/T_s, s the quintic smoothstep (s, s', s'' = 0, 0, 0
        at tau = 0 and 1, 0, 0 at tau = 1): a target that starts at the measured state (no
        start-up kick) and joins y~ smoothly at t_0 + T_s.  Errors are still reported
        against y~.  The default 1.0 s brings the serial arm (also 20 % heavier) from rest onto the moving
        circle within the 50 N m bounds without a saturated step; from a consistent start
        (on the path with the path's velocity) the offset is zero and nothing changes.
    joint_limits : None, StateLimits, "model" or mapping
        Joint position and velocity limits on the next state q_{k+1} (extension, default None =
        off = the paper's method): a :class:`~sioc.controllers.limits.StateLimits`, a mapping
        ``{"position": {joint: (lo, hi)}, "velocity": {joint: vmax}}`` (rad or m; rad/s or m/s;
        joint coordinates zero at the model's q0), or ``"model"`` for the limits of a model
        loaded from URDF / MJCF (``model.joint_limits``, see
        :meth:`StateLimits.from_model`).  Each limited joint adds at most two rows to the LCP
        of eqs (48)-(50), linear in u through xi2 (eq 35); the velocity limit is on the
        end-point velocity 2 (theta_{k+1} - theta_k)/eta - thetadot_k.  When the limits and the
        input bounds are incompatible the limit rows are relaxed (input bounds exact); see
        :mod:`sioc.controllers.limits`.  Bad values raise OptionsError here; unknown joints
        when the controller is built.

    Qa_hat : float or array
        Weight (r x r, PSD, units m^-2 like Q_hat; default 0 = off) of a look-ahead output, an
        extension beyond the paper: the cost of eq (37) gains |y^_{k+2} - y~(t_{k+2})|^2_Qa with
        y^_{k+2} = y_{k+1} + eta ydot_{k+1} = 3 y_{k+1} - 2 y_k - eta ydot_k, the output one
        period after the step extrapolated at the scheme's end-point velocity (ydot_{k+1} as for
        Qd_hat).  Like Qd_hat it weights the end-point velocity the one-step law leaves free
        (:func:`sioc.analysis.closed_loop.scalar_loop`, ``Qa_ratio``); it is off by default
        (see :mod:`sioc.analysis.closed_loop` for why Qd_hat was chosen).
    input_delay_steps : int
        Known actuation delay d >= 0 (sampling periods) to compensate (extension; default 0 =
        none, the paper's setting): the input returned by ``step(t_k, ...)`` is the one the
        plant applies over (t_{k+d}, t_{k+d+1}].  The controller predicts the state at t_{k+d}
        with its own symplectic model and the d inputs it issued that the plant has not yet
        applied (zero before the first ones), and solves the one-step problem from there
        (module docstring, "Known input delay").

    initial_guess : {"extrapolate", "paper"}
        Initial iterate x^(0) of the IOC iteration (eq 33) at t_{k+1}.  ``"paper"``: x^(0) =
        x_k = (q_k, lambda_k), as in the paper.  ``"extrapolate"`` (default): q_k plus the
        increment q_{k+1} - q_k of the controller's previous step (when the measured q_k
        continues it: |q_k - q_{k+1}^prev| <= |q_{k+1}^prev - q_k^prev| / 2, inf-norms; else q_k),
        lambda_k as before.  The converged step is the same to the tolerance eps (robust
        defaults: u within 1.1e-9 N m on the serial arm over 4 s, 4.0e-10 on the delta over
        2 s, ``benchmarks/check_initial_guess.py``); it saves an iteration (median after 1 s:
        arm 4 -> 3, delta 3 -> 2).
        With the paper's undamped law the closed loop amplifies those differences (its input
        chatters, see Qd_hat), so the paper's method keeps x^(0) = x_k.

    Defaults
    --------
    The defaults are NOT the paper's bare method: they switch on the extensions chosen from
    the linearized closed loop (:mod:`sioc.analysis.closed_loop`, issue 12),
    :data:`ROBUST_METHOD` = end-point velocity weight Qd_hat = 0.5 eta^2 Q_hat and a 1 s soft
    start.  The paper's law has a pole at z = -1 (position deadbeat, end-point velocity free),
    unstable for any plant lighter than the model (scalar loop: rho = 1.41 at -10 % mass,
    1.88 at -20 %); with Qd the worst rho over +-20 % mass error and every gain is 0.61, and
    the soft start removes the start-up kick.  ``IOCOptions.paper(...)`` (= ``IOCOptions(
    **PAPER_METHOD, ...)``) is the paper's method exactly; ``IOCOptions.robust(...)`` names the
    defaults explicitly.
    """

    Q_hat: ArrayLike = 1e12
    R_hat: ArrayLike = 1.0
    u_min: ArrayLike = -50.0
    u_max: ArrayLike = 50.0
    eta: float = 0.002
    eps: float = 1e-7
    max_iter: int = 50
    disturbance_known: bool = True
    variant: Literal["midpoint", "start"] = "midpoint"
    project_tol: float = 1e-7
    Qv_hat: ArrayLike = 0.0
    max_projection: float = MAX_PROJECTION
    allow_large_projection: bool = False
    posture: Literal["auto"] | bool = "auto"
    posture_weight: float = 1e8
    posture_damping: float = 1e3
    posture_nominal: ArrayLike | Callable[[float], ArrayLike] | None = None
    posture_refresh: int = 10
    S_hat: ArrayLike = 0.0
    Qd_hat: ArrayLike | None = None
    Qa_hat: ArrayLike = 0.0
    soft_start: float = 1.0
    input_delay_steps: int = 0
    joint_limits: StateLimits | Literal["model"] | Mapping | None = None
    initial_guess: Literal["extrapolate", "paper"] = "extrapolate"

    def __post_init__(self):
        validate_step_settings(self.eta, self.eps, self.max_iter, self.variant)
        object.__setattr__(self, "joint_limits", as_state_limits(self.joint_limits))
        for name in ("Q_hat", "R_hat", "u_min", "u_max", "Qv_hat", "S_hat", "Qd_hat", "Qa_hat"):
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
        if self.initial_guess not in ("extrapolate", "paper"):
            raise OptionsError(f"initial_guess must be 'extrapolate' or 'paper', got {self.initial_guess!r}")
        d = self.input_delay_steps
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 0:
            raise OptionsError(f"input_delay_steps must be a whole number of sampling periods >= 0, got {d!r}")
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
        if isinstance(self.posture_refresh, bool) or not isinstance(self.posture_refresh, (int, np.integer)) \
                or self.posture_refresh < 0:
            raise OptionsError(f"posture_refresh must be an int >= 0 (steps), got {self.posture_refresh!r}")
        if self.posture_nominal is not None and not callable(self.posture_nominal):
            try:
                a = np.asarray(self.posture_nominal, dtype=float)
            except (TypeError, ValueError):
                a = np.array([np.nan])
            if a.ndim != 1 or not np.all(np.isfinite(a)):
                raise OptionsError(f"posture_nominal must be a finite 1-D array (rad or m), got "
                                   f"{self.posture_nominal!r}")

    # ------------------------------------------------------------------ the settings by group
    @property
    def weights(self) -> "IOCWeights":
        """The cost terms: Q_hat, R_hat and the extensions' weights (Qv_hat, S_hat, Qd_hat, Qa_hat)."""
        return IOCWeights(self.Q_hat, self.R_hat, self.Qv_hat, self.S_hat, self.Qd_hat, self.Qa_hat)

    @property
    def posture_task(self) -> "PostureTask":
        """The posture task's settings (redundant actuation)."""
        return PostureTask(self.posture, self.posture_weight, self.posture_damping, self.posture_nominal,
                           self.posture_refresh)

    @property
    def measurement(self) -> "MeasurementPolicy":
        """What the controller does with a measured state off the constraint manifold."""
        return MeasurementPolicy(self.project_tol, self.max_projection, self.allow_large_projection)

    @property
    def solver(self) -> "SolverSettings":
        """The step's Newton settings (eq 51's eps, the cap), scheme variant and initial guess."""
        return SolverSettings(self.eta, self.eps, self.max_iter, self.variant, self.initial_guess)

    @classmethod
    def of(cls, *, weights: "IOCWeights | None" = None, bounds=None, posture: "PostureTask | None" = None,
           joint_limits=None, input_delay_steps: int = 0, soft_start: float | None = None,
           measurement: "MeasurementPolicy | None" = None, solver: "SolverSettings | None" = None,
           disturbance_known: bool = True) -> "IOCOptions":
        """Options from their groups (each None: the defaults); ``bounds`` = (u_min, u_max).
        ``IOCOptions(...)`` with the flat keywords is the same object (the documented shorthand)."""
        kw: dict = {"joint_limits": joint_limits, "input_delay_steps": input_delay_steps,
                    "disturbance_known": disturbance_known}
        if soft_start is not None:
            kw["soft_start"] = soft_start
        if bounds is not None:
            kw["u_min"], kw["u_max"] = bounds
        for group in (weights, posture, measurement, solver):
            if group is not None:
                kw.update(group.as_options())
        return cls(**kw)

    @classmethod
    def paper(cls, **kw) -> "IOCOptions":
        """Options of the paper's method (every extension off), other fields from ``kw``."""
        return cls(**{**PAPER_METHOD, **kw})

    @classmethod
    def robust(cls, **kw) -> "IOCOptions":
        """The extensions chosen from the closed-loop analysis (:data:`ROBUST_METHOD`: end-point
        velocity weight Qd_hat = QD_RATIO eta^2 Q_hat, 1 s soft start), other fields from ``kw``.
        These are the defaults; ``robust`` names them explicitly (``IOCOptions.robust() ==
        IOCOptions()``)."""
        return cls(**{**ROBUST_METHOD, **kw})

    def endpoint_velocity_weight(self, r: int) -> np.ndarray:
        """Qd (r, r) of the end-point output-velocity term, checked symmetric PSD."""
        if self.Qd_hat is None:
            return QD_RATIO * self.eta ** 2 * as_weight_matrix(self.Q_hat, r, "Q_hat")
        return weight_matrix(self.Qd_hat, r, "Qd_hat")

    def lookahead_weight(self, r: int) -> np.ndarray:
        """Qa (r, r) of the look-ahead output term, checked symmetric positive semidefinite."""
        return weight_matrix(self.Qa_hat, r, "Qa_hat")

    def input_rate_weight(self, m: int) -> np.ndarray:
        """S (m, m) of the input-rate term, checked symmetric positive semidefinite."""
        return weight_matrix(self.S_hat, m, "S_hat")

    def resolved(self, m: int, r: int):
        """(Q (r,r), R (m,m), u_min (m,), u_max (m,), Qv (r,r)) checked against the model sizes."""
        Qv = weight_matrix(self.Qv_hat, r, "Qv_hat")
        Q = weight_matrix(self.Q_hat, r, "Q_hat")
        R = weight_matrix(self.R_hat, m, "R_hat", definite=True)
        lo = as_bounds(self.u_min, m, "u_min")
        hi = as_bounds(self.u_max, m, "u_max")
        if np.any(lo > hi):
            raise OptionsError(f"infeasible bounds: u_min > u_max at inputs {np.flatnonzero(lo > hi).tolist()}")
        if np.any(lo == hi):
            raise OptionsError(f"inputs {np.flatnonzero(lo == hi).tolist()} have u_min == u_max (a fixed input "
                               "makes the LCP degenerate): model it as a known disturbance instead")
        return Q, R, lo, hi, Qv


@dataclass(frozen=True)
class IOCWeights:
    """The cost terms of :class:`IOCOptions` (see there for each weight and its units)."""

    Q_hat: ArrayLike = 1e12
    R_hat: ArrayLike = 1.0
    Qv_hat: ArrayLike = 0.0
    S_hat: ArrayLike = 0.0
    Qd_hat: ArrayLike | None = None
    Qa_hat: ArrayLike = 0.0

    def as_options(self) -> dict:
        return {"Q_hat": self.Q_hat, "R_hat": self.R_hat, "Qv_hat": self.Qv_hat, "S_hat": self.S_hat,
                "Qd_hat": self.Qd_hat, "Qa_hat": self.Qa_hat}


@dataclass(frozen=True)
class PostureTask:
    """The posture task of :class:`IOCOptions` (``mode`` is its ``posture`` field)."""

    mode: Literal["auto"] | bool = "auto"
    weight: float = 1e8
    damping: float = 1e3
    nominal: ArrayLike | Callable[[float], ArrayLike] | None = None
    refresh: int = 10

    def as_options(self) -> dict:
        return {"posture": self.mode, "posture_weight": self.weight, "posture_damping": self.damping,
                "posture_nominal": self.nominal, "posture_refresh": self.refresh}


@dataclass(frozen=True)
class MeasurementPolicy:
    """How :class:`IOCOptions` treats measurements off the constraint manifold."""

    project_tol: float = 1e-7
    max_projection: float = MAX_PROJECTION
    allow_large_projection: bool = False

    def as_options(self) -> dict:
        return {"project_tol": self.project_tol, "max_projection": self.max_projection,
                "allow_large_projection": self.allow_large_projection}


@dataclass(frozen=True)
class SolverSettings:
    """The step settings of :class:`IOCOptions`: eta (s), eq (51)'s eps, the Newton cap, the
    scheme variant and the initial guess of the iteration."""

    eta: float = 0.002
    eps: float = 1e-7
    max_iter: int = 50
    variant: Literal["midpoint", "start"] = "midpoint"
    initial_guess: Literal["extrapolate", "paper"] = "extrapolate"

    def as_options(self) -> dict:
        return {"eta": self.eta, "eps": self.eps, "max_iter": self.max_iter, "variant": self.variant,
                "initial_guess": self.initial_guess}
