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

import ctypes
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..compiled.binder import LOOP_PYTHON
from ..compiled.functions import CompiledModel, compile_model
from ..compiled.initial_state import (MAX_PROJECTION, InitialState, _min_norm, project_measurement,
                                      project_velocities)
from ..compiled.state_maps import state_maps
from ..errors import ConstraintRankError, ConvergenceError, LCPError, MeasurementError, OptionsError, ShapeError
from ..integrators.symplectic import STATUS_MESSAGES, StepStatus, validate_step_settings
from ..interfaces import ControllerEntry, JointState, StepStats, disturbance_value
from .base import PlantState, as_bounds, as_weight_matrix, check_bounds
from .limits import ResolvedLimits, StateLimits, as_state_limits, resolve_limits
from .references import Reference, make_reference

_F8 = np.dtype(np.float64)

__all__ = ["IOCOptions", "SymplecticIOC", "IOCQPDebug", "output_sensitivity_rank", "with_posture_outputs",
           "with_joint_outputs", "StateLimits", "QD_RATIO", "PAPER_METHOD", "ROBUST_METHOD"]


class _DenseCall:
    """A CasADi Function evaluated into preallocated arrays (``Function.buffer``): the inputs
    are copied into fixed vectors, each output's nonzeros scattered into a dense array (no
    DM conversion, ~5 us instead of ~300 us for the delta's 49 x 49 mass matrix).  The
    returned arrays are overwritten by the next call."""

    def __init__(self, f):
        self._buf, self._eval = f.buffer()
        self._args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))
        self._nz, self._idx, self.out = [], [], []
        for j in range(f.n_out()):
            sp = f.sparsity_out(j)
            nz = np.zeros(sp.nnz())
            self._buf.set_res(j, memoryview(nz))
            r, c = sp.get_triplet()
            self._nz.append(nz)
            self._idx.append((np.asarray(r, dtype=np.intp), np.asarray(c, dtype=np.intp)))
            self.out.append(np.zeros((sp.size1(), sp.size2())))

    def __call__(self, *args) -> list:
        for a, v in zip(self._args, args):
            a[:] = v
        self._eval()
        for nz, (r, c), o in zip(self._nz, self._idx, self.out):
            o[r, c] = nz
        return self.out


def output_sensitivity(cm: CompiledModel, q=None, t: float = 0.0, *, factors: bool = False):
    """S (r, m) = y_q d(qdd)/du at rest at q (default: the model's reference configuration): the
    constrained accelerations per unit input (KKT [[M, Phi_q^T], [Phi_q, 0]]) seen by the output.
    zeta2 of eq (40) is S eta^2 / 2 to first order, so rank S is the rank of the one-step problem.
    ``factors``: return (y_q (r, n), d(qdd)/du (n, m)) instead of their product."""
    from ..compiled.joint_coordinates import reference_configuration
    q = reference_configuration(cm) if q is None else np.asarray(q, float)
    M = np.array(cm.mass_matrix(q)); G = np.array(cm.constraint_jacobian(q, t)).reshape(-1, q.size)
    B = np.array(cm.input_matrix(q)).reshape(q.size, -1)
    s = G.shape[0]
    K = np.block([[M, G.T], [G, np.zeros((s, s))]])
    acc = np.linalg.lstsq(K, np.vstack([B, np.zeros((s, B.shape[1]))]), rcond=None)[0][:q.size]
    Yq = np.array(cm.output_jacobian(q)).reshape(-1, q.size)
    if factors:
        return Yq, acc
    return Yq @ acc


def output_sensitivity_rank(cm: CompiledModel, q=None, t: float = 0.0, rtol: float = 1e-9,
                            samples: int = 3, seed: int = 0) -> int:
    """Numerical rank of :func:`output_sensitivity` (singular values above rtol * the largest
    and above 1e-12 of the product of its factors' norms, the rounding level).

    With ``q`` None the generic rank: the largest over the reference configuration and
    ``samples`` seeded random configurations (q_ref + N(0, 0.05^2) projected onto Phi = 0), so
    that a singular reference configuration (a stretched arm) does not lower it
    (:func:`sioc.compiled.inverse_kinematics.generic_rank`)."""
    from ..compiled.inverse_kinematics import generic_rank

    def rank(qq):
        Yq, acc = output_sensitivity(cm, qq, t, factors=True)
        sv = np.linalg.svd(Yq @ acc, compute_uv=False)
        # a singular value below 1e-12 of |y_q| |d(qdd)/du| (its bound) is rounding: an output
        # no input moves (a point on its joint's axis) has rank 0, not the rank of the noise
        floor = 1e-12 * np.linalg.norm(Yq, 2) * np.linalg.norm(acc, 2) if Yq.size and acc.size else 0.0
        return int(np.sum((sv > rtol * sv[0]) & (sv > floor))) if sv.size and sv[0] > 0 else 0
    if q is not None:
        return rank(np.asarray(q, float))
    return generic_rank(cm, rank, min(cm.sizes.r, cm.sizes.m), ("output_sensitivity", float(rtol)), t,
                        samples=samples, seed=seed)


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
    joints = posture_joints(model) if joints is None else list(joints)
    if not joints:
        raise OptionsError(f"model {model.name!r}: the posture task needs JointTorque actuators on revolute "
                           "or prismatic joints (none found); pass posture=False")
    return with_joint_outputs(model, joints, "posture")


def with_joint_outputs(model, joints, prefix: str):
    """A new (unfrozen) Model named ``<model>_<prefix>``: ``model`` with one
    :class:`~sioc.model.JointOutput` ``<prefix>_<joint>`` (rad or m, zero at q0) appended per
    joint, in order (the posture task's rows, or the joint-limit rows of
    :mod:`sioc.controllers.limits`)."""
    from ..model import JointOutput
    from ..model.assembly import _ITEM_LISTS
    new = object.__new__(type(model))
    d = dict(model.__dict__)
    for key in _ITEM_LISTS:
        d[key] = list(d[key])
    d["_names"] = set(d["_names"])
    d["gravity"] = np.array(d["gravity"], dtype=float)
    d["_frozen"] = False
    d["name"] = f"{model.name}_{prefix}"
    new.__dict__.update(d)
    for j in joints:
        new.add_output(JointOutput(f"{prefix}_{j}", j))
    return new


class _PaddedReference(Reference):
    """``inner`` (r,) followed by ``k`` zeros: the targets of zero-weight rows (the joint-limit
    coordinates carry no cost); ``derivative`` is forwarded when the inner reference has one."""

    name = "padded"

    def __init__(self, inner: Reference, k: int):
        self.inner, self.k = inner, int(k)
        self.size = inner.size + self.k
        self._zeros = np.zeros(self.k)
        if callable(getattr(inner, "derivative", None)):
            self.derivative = lambda t, order=1, _i=inner, _z=self._zeros: np.concatenate(
                [np.asarray(_i.derivative(t, order), float).ravel(), _z])

    def _eval(self, t):
        return np.concatenate([self.inner(t), self._zeros])


class _PostureReference(Reference):
    """The internal reference of the posture task: the user's y~ (r,) followed by the posture
    joints' nominal (k,) - ``nominal(t)`` for a moving one (e.g. the path's least-change inverse
    kinematics), else the controller's held array ``holder._posture_value`` (read at each call:
    reset rewrites it).  ``derivative`` (order 1) is the parts' exact rates when the user's
    reference and a moving nominal both have one (a held nominal's rate is zero), so that the
    hot path evaluates y~ twice per step (value and rate) instead of three times for a central
    difference.  ``user`` may be replaced by its generated C form (_compile_time_functions)."""

    name = "posture"

    def __init__(self, user: Reference, nominal, holder, k: int):
        self.user, self.nominal, self._holder, self.k = user, nominal, holder, int(k)
        self.size = user.size + self.k
        self.name = f"{user.name} + posture"
        self._zeros = np.zeros(self.k)
        self._nominal_eval = (nominal._eval if isinstance(nominal, Reference)
                              and type(nominal).__call__ is Reference.__call__ else nominal)
        self.set_user(user)

    def set_user(self, user: Reference) -> None:
        """Use ``user`` (same values, e.g. its compiled form) for the first rows."""
        self.user = user
        self._user_eval = (user._eval if isinstance(user, Reference)
                           and type(user).__call__ is Reference.__call__ else user)
        du = getattr(user, "derivative", None)
        dn = getattr(self.nominal, "derivative", None) if self.nominal is not None else None
        if callable(du) and (self.nominal is None or callable(dn)):
            self.derivative = self._derivative
        else:
            self.__dict__.pop("derivative", None)

    def _derivative(self, t: float, order: int = 1) -> np.ndarray:
        if order != 1:
            raise OptionsError(f"the posture task's reference has the first derivative only, not order {order!r}")
        du = np.asarray(self.user.derivative(t), float).ravel()
        dn = self._zeros if self.nominal is None else np.asarray(self.nominal.derivative(t), float).ravel()
        return np.concatenate([du, dn])

    def _eval(self, t):
        post = self._holder._posture_value if self.nominal is None else self._nominal_eval(t)
        return np.concatenate([np.asarray(self._user_eval(t), float).ravel(), np.asarray(post, float).ravel()])


class _CompiledReference(Reference):
    """The controller's internal reference as generated C (a
    :class:`sioc.compiled.time_function.CompiledTimeFunction`): values and the exact rate."""

    def __init__(self, fn, name: str):
        self._fn, self.size, self.name = fn, fn.size, name
        self._eval = fn.value

    def derivative(self, t: float, order: int = 1) -> np.ndarray:
        if order != 1:
            raise OptionsError(f"the compiled reference has the first derivative only, not order {order!r}")
        return self._fn.derivative(t)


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
    posture_refresh: int = 10
    S_hat: object = 0.0
    Qd_hat: object = None
    Qa_hat: object = 0.0
    soft_start: float = 1.0
    input_delay_steps: int = 0
    joint_limits: object = None
    initial_guess: str = "extrapolate"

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
        Qd = as_weight_matrix(self.Qd_hat, r, "Qd_hat")
        if not np.allclose(Qd, Qd.T, rtol=1e-12, atol=0) or np.linalg.eigvalsh(Qd).min() < -1e-12 * max(1.0, np.abs(Qd).max()):
            raise OptionsError("Qd_hat must be symmetric positive semidefinite")
        return Qd

    def lookahead_weight(self, r: int) -> np.ndarray:
        """Qa (r, r) of the look-ahead output term, checked symmetric positive semidefinite."""
        Qa = as_weight_matrix(self.Qa_hat, r, "Qa_hat")
        if not np.allclose(Qa, Qa.T, rtol=1e-12, atol=0) or np.linalg.eigvalsh(Qa).min() < -1e-12 * max(1.0, np.abs(Qa).max()):
            raise OptionsError("Qa_hat must be symmetric positive semidefinite")
        return Qa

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
        self.Qa = self.options.lookahead_weight(sz.r)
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
            self._ref_internal = _PostureReference(self.reference, self._posture_fun, self, k)
            sz = model.sizes
        else:
            self._check_posture_settings_unused(model, sz)
        if not self.posture_joints and self.output_rank < sz.m:
            import warnings
            warnings.warn(f"model {model.model.name!r}: the output sensitivity has rank {self.output_rank} < "
                          f"m = {sz.m} inputs and the posture task is off: {sz.m - self.output_rank} input "
                          "direction(s) are seen by no output and drift (IOCOptions(posture='auto') adds it)",
                          RuntimeWarning, stacklevel=2)
        # joint limits on the next state (extension): the limited coordinates become extra
        # output rows with zero weight, the last nl rows of the internal model's outputs
        self.limits: ResolvedLimits | None = resolve_limits(o.joint_limits, self.user_model.model)
        self._r_task = sz.r              # output rows with a cost (user outputs, posture)
        if self.limits is not None:
            nl = len(self.limits.joints)
            model = compile_model(with_joint_outputs(model.model, self.limits.joints, "limit"), base=model)
            Qc = np.pad(Qc, ((0, nl), (0, nl)))
            Qvc = np.pad(Qvc, ((0, nl), (0, nl)))
            self._ref_internal = _PaddedReference(make_reference(self._ref_internal, sz.r), nl)
            sz = model.sizes
        self.model = model
        self.sizes = sz
        self._disturbance = disturbance
        self._compile_time_functions()
        if np.any(self.Qa != 0) and not callable(getattr(self._ref_internal, "derivative", None)):
            raise OptionsError(f"Qa_hat (the look-ahead output term) needs the reference's rate, and the "
                               f"reference {getattr(self.reference, 'name', type(reference).__name__)!r} has none "
                               "(a Reference with a derivative or a symbolic form, e.g. Circle, CirclePath3D, a "
                               "TimeFunction): give one or set Qa_hat=0")
        self.lib = model.library(self.options.variant)
        self._ws = self.lib.workspace()      # own C workspace: controllers may run in threads
        eta = self.options.eta
        # the C core takes Q + Qv/eta^2 and Qv/eta^2 (see set_velocity_term in core.c)
        # The end-point velocity term |2 (y1 - y_k)/eta - ydot_k - ydot~_1|^2_Qd is, like the
        # difference term |(y1 - y_k - (y~_1 - y~_k))/eta|^2_Qv, a weighted distance of y1 from
        # a target; their sum is one such term with W = Qv/eta^2 + 4 Qd/eta^2 and the combined
        # target passed to the core as an effective y~_k (see _velocity_target).  The look-ahead
        # term |3 y1 - 2 y_k - eta ydot_k - y~_2|^2_Qa = |y1 - y_k - (y~_2 - y_k + eta ydot_k)/3|^2_{9 Qa}
        # is one more such term.
        Qdc = np.zeros_like(Qc)                 # posture rows carry no end-point term
        Qac = np.zeros_like(Qc)                 # nor a look-ahead term
        r_user = self.user_model.sizes.r
        Qdc[:r_user, :r_user] = self.Qd
        Qac[:r_user, :r_user] = self.Qa
        Qv1, Qd1, Qa1 = Qvc / eta ** 2, 4.0 * Qdc / eta ** 2, 9.0 * Qac
        self._Qvf = np.asfortranarray(Qv1 + Qd1 + Qa1)
        Winv = np.linalg.pinv(self._Qvf)
        self._Av = Winv @ Qv1
        self._Ad = Winv @ Qd1 * (eta / 2)
        self._Aa = Winv @ Qa1 / 3.0
        self._lookahead_term = bool(np.any(Qac != 0))
        self._endpoint_term = bool(np.any(Qdc != 0)) or self._lookahead_term      # both need ydot_k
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
        self._state_maps = None          # (state_maps(model),) once a measurement needs it
        self._post_velocity = None       # PostVelocity of _velocities, built on first use
        self._M_dense = _DenseCall(model.mass_matrix)
        # ydot = dy/dq(q) qdot by the C entry's own computation (sioc_output_rate)
        self._or_q, self._or_qd = np.zeros(sz.n), np.zeros(sz.n)
        self._output_rate = self.lib.output_rate_call(self._ws, self._or_q, self._or_qd, self._ydot_k)
        o = self.options
        # sioc_ioc_step with its buffer addresses resolved once (see sioc.compiled.binder)
        self._hot_plain = self.lib.ioc_step_call(
            self._ws, self._qk, self._pk, self._lk, self._yref, self._sig, self._fext, self._Qf,
            self._Rf, self._lo, self._hi, self._q1, self._l1, self._p1, self._u, self._info,
            self._Qvf, self._yref_k, eta=o.eta, eps=o.eps, max_iter=o.max_iter)
        self._velocity_term = bool(np.any(Qvc != 0)) or self._endpoint_term
        self._yref_time = None      # time of the reference held in self._yref
        # the hot path of step(): sioc_ioc_step behind the measurement checks of _measured
        # (sioc_ioc_checked_step, csrc/loop.c); with the end-point velocity (or look-ahead) term
        # the C entry sioc_ioc_endpoint_step, which also computes qdot_k (the post-processing
        # library's sparse KKT solve), ydot_k, the soft start's blend and the effective y~_k from
        # the measured state and the raw reference rows (built on first use, _endpoint_call).
        # It serves every option but the joint-limit rows (per-step bounds of _velocity_limits)
        # and the delay prediction (_predict); the soft start's first step after reset (which
        # measures e0, edot0) takes the full path.  _hot_plain (sioc_ioc_step alone) serves the
        # full path.
        # the generated reference / disturbance evaluated in C by the checked step: y~ only
        # without velocity terms and soft start (there y~(t_k + eta) is the target itself)
        self._chk_rows_c = self._ref_c is not None and not self._velocity_term and not o.soft_start > 0
        self._chk_sigma_c = self._dist_c is not None
        self._hot = self.lib.ioc_checked_step_call(self._hot_plain, float(o.project_tol),
                                                   ref_fn=self._ref_c if self._chk_rows_c else None,
                                                   dist_fn=self._dist_c)
        self._soft_opt = o.soft_start > 0
        self._ep = None
        self.lib.set_ioc_guess(self._ws, o.initial_guess)
        if self.posture_joints and o.posture_refresh > 0:
            # the posture rows' Hessian lagged (sioc_set_posture_rows): Q (Q_hat + velocity
            # terms) must not couple them with the other rows, which holds by construction
            p0, kp = r_user, len(self.posture_joints)
            rows = np.zeros(sz.r, dtype=bool); rows[p0:p0 + kp] = True
            if np.any(self._Qf[np.ix_(rows, ~rows)]) or np.any(self._Qf[np.ix_(~rows, rows)]):  # pragma: no cover
                raise OptionsError("the weights couple the posture rows with the others; use posture_refresh=0")
            self.lib.set_posture_rows(self._ws, p0, kp, int(o.posture_refresh))
        self._nshape, self._dshape = (sz.n,), (sz.d,)
        self._sig_d = self._sig[:sz.d]          # view of the d entries of the C buffer
        ref = self._ref_internal
        self._ref_eval = (ref._eval if isinstance(ref, Reference) and type(ref).__call__ is Reference.__call__
                          else None)
        self._phi_max = self.lib.phi_max_call(self._ws)   # f(q, t), q checked by the caller
        self._lim_vel = False
        if self.limits is not None:
            lim = self.limits
            self._lim_lo, self._lim_hi = lim.lo.copy(), lim.hi.copy()   # bounds on theta(q_{k+1})
            self._set_limits = self.lib.state_limits_call(self._ws, self._lim_lo, self._lim_hi, lim.relax)
            if self._set_limits() != 0:                          # pragma: no cover - checked above
                raise OptionsError(f"joint limits rejected by the C core: {lim}")
            self._lim_vel = lim.has_velocity or lim.lookahead     # bounds that follow the state
            if self._lim_vel:
                self._half_vmax = 0.5 * eta * lim.vmax           # rad or m (inf: no limit)
                self._lb_q, self._lb_qd = np.zeros(sz.n), np.zeros(sz.n)
        # known input delay: the inputs issued and not yet applied (a ring, oldest at _head) and
        # the symplectic step of the controller's own model that predicts the state at t_{k+d}
        self._delay = int(o.input_delay_steps)
        self._pend = np.zeros((self._delay, sz.m))
        self._head = 0
        self._predictor = None
        if self._delay:
            from ..integrators.symplectic import StepOptions, SymplecticStepper
            self._predictor = SymplecticStepper(model, StepOptions(eta=o.eta, eps=o.eps, max_iter=o.max_iter,
                                                                   variant=o.variant))
        # the one C entry of step() for every option (sioc_ioc_endpoint_step, _endpoint_call):
        # the end-point terms, the limit bounds that follow the state, the delay's prediction
        # and joint-coordinate measurements are data of its arguments (_step_terms)
        self._ep_qdm = np.zeros(sz.n)        # the measured velocity of the C entry
        self._ep_terms, self._ep_terms_keep = self._step_terms()
        self._joint = None                   # the joint-coordinate measurement, on first use
        if self._lim_vel:       # the C entry's bound computation, for the full path
            self._limit_bounds = self.lib.limit_bounds_call(self._ws, self._ep_terms, self._lb_q,
                                                            self._lb_qd, eta)
        self.k = 0
        self.projections = 0

    def _check_posture_settings_unused(self, model, sz) -> None:
        """OptionsError naming both settings when posture weights or a nominal are given but the
        posture task is off (``posture=False``, or ``"auto"`` on a model with no redundancy)."""
        import dataclasses
        o = self.options
        defaults = {f.name: f.default for f in dataclasses.fields(IOCOptions)}
        given = [nm for nm in ("posture_weight", "posture_damping", "posture_refresh")
                 if getattr(o, nm) != defaults[nm]] + (["posture_nominal"] if o.posture_nominal is not None else [])
        if given:
            why = ("posture=False" if o.posture is False else
                   f"posture='auto' and model {model.model.name!r} has no redundancy (output rank "
                   f"{self.output_rank} = m = {sz.m})")
            raise OptionsError(f"{', '.join(given)} given but the posture task is off ({why}): drop "
                               f"{'it' if len(given) == 1 else 'them'} or set posture=True")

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

    @property
    def disturbance(self):
        """sigma(t) (d,) of the internal model (N or N m; used when ``options.disturbance_known``).
        Assigning a new one takes effect at the next step (its compiled form too)."""
        return self._disturbance

    @disturbance.setter
    def disturbance(self, fun) -> None:
        self._disturbance = fun
        self._compile_disturbance()
        self._chk_sigma_c = self._dist_c is not None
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
        return int(self._info[0])

    @property
    def pivots(self) -> int:
        """Lemke pivots of the last step (info[3])."""
        return int(self._info[3])

    @property
    def relaxations(self) -> int:
        """Relaxations of the last step (info[5])."""
        return int(self._info[5])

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
        post-processing library's sparse KKT solve (:class:`sioc.compiled.binder.PostVelocity`,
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

    def _endpoint_call(self):
        """The C entry of the end-point velocity term (``sioc_ioc_endpoint_step``) bound to this
        controller's buffers, with a post-processing library of the model for the KKT solve of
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

    # ------------------------------------------------------------------ rollout contract
    def rollout_reason(self) -> str | None:
        """None when a chunked closed loop (:mod:`sioc.experiments.closed_loop`) can run this
        controller's steps in C through :meth:`rollout_entry` - the same C entry ``step()``
        calls, so the same bits - else the reason: Python is needed in every step for a
        reference or known disturbance without a symbolic form, point forces of the internal
        model, or the input-rate term (S_hat)."""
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

    # ------------------------------------------------------------------ joint-coordinate states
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
            except ModelError as exc:
                raise MeasurementError(f"joint-coordinate measurements: {exc}") from None
            emb = CFunction(f, "sioc_tree_embedding")
            names = tuple(coordinate_joints(self.user_model))
            keep = self.lib.bind_joint_terms(self._ep_terms, emb._bind, post_library(self.user_model),
                                             self._ep_qdm)
            th, thd = emb._bind.inputs
            self._joint = (th, thd, names, emb, keep)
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
        q, qd = emb(th, thd)
        return PlantState(t, np.array(q, dtype=float).ravel(), np.array(qd, dtype=float).ravel())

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

    def _prepare(self, t: float, checked_in_c: bool = False) -> None:
        """The Python side of the step from t_k = ``t``: the reference rows y~(t_k + eta) (and
        the effective y~_k of the velocity terms), sigma and the point forces of the internal
        model at the midpoint, the input-rate term; into the buffers of the C call.
        ``checked_in_c``: the finiteness of sigma is left to ``sioc_ioc_checked_step`` (a
        non-finite one sends the step to the full path, which raises the typed error)."""
        sz, o = self.sizes, self.options
        eta = o.eta
        if self._velocity_term:
            # y~(t_k) is the previous step's y~(t_{k-1} + eta) when the steps follow each other
            yk = self._yref.copy() if self._yref_time == t else self._target(t)
            np.copyto(self._yref, self._target(t + eta))
            np.copyto(self._yref_k, self._velocity_target(t, self._yref, yk))
        elif checked_in_c and self._chk_rows_c:
            pass                                # sioc_ioc_checked_step evaluates y~(t_k + eta)
        elif checked_in_c and self._ref_eval is not None and self._soft is None:
            # Reference.__call__ without its checks: the length here, a non-number raises, and the
            # finiteness is checked in C (sioc_ioc_checked_step); the full path raises the typed error
            y = self._ref_eval(float(t + eta))
            if len(y) != sz.r:
                raise ShapeError("reference shape")
            self._yref[:] = y
        else:
            np.copyto(self._yref, self._target(t + eta))
        self._yref_time = t + eta
        self._prepare_model(t, checked_in_c, checked_in_c and self._chk_sigma_c)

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
                   f"residual |F|_inf = {self._info[1]:.3e}, last relative change {self._info[2]:.3e} "
                   f"after {self.iterations} iterations")
            if status in (StepStatus.LCP_RAY, StepStatus.LCP_PIVOT_LIMIT, StepStatus.LCP_INVALID,
                          StepStatus.LCP_NUMERICAL, StepStatus.BOUND_VIOLATION):
                raise LCPError(msg, step=k, time=t + eta, status=status.name, residual=float(self._info[1]),
                               iterations=self.iterations)
            raise ConvergenceError(msg, step=k, time=t + eta, residual=float(self._info[1]),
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

        With ``input_delay_steps = d`` the last step's problem was solved at t + d eta (from the
        predicted state); psi is evaluated there.
        """
        sz, o = self.sizes, self.options
        t = t + self._delay * o.eta
        x0 = np.concatenate([self._q1, self._l1]) if x is None else np.asarray(x, float)
        if x0.shape != (sz.n + sz.s,):
            raise OptionsError(f"x must have shape ({sz.n + sz.s},), got {x0.shape}")
        if exact and self.limits is not None:
            raise OptionsError("the exact psi Jacobian (sioc.analysis.psi) knows the input bounds only, not the "
                               "joint-limit rows of joint_limits; use exact=False (finite differences)")
        if exact:
            from .psi import psi_jacobian_at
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
    def limit_relaxations(self) -> int:
        """QPs of the last step whose joint-limit rows had to be relaxed (incompatible with the
        input bounds, see :mod:`sioc.controllers.limits`; 0 on normal steps and without limits)."""
        return int(self._info[9])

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
            The QP is formed at ``state`` itself (no delay prediction, whatever
            ``input_delay_steps``).
        """
        sz, o = self.sizes, self.options
        self._measured(t, state)
        yref = np.array(self._target(t + o.eta), dtype=float).reshape(sz.r)
        yref_k = self._velocity_target(t, yref, np.array(self._target(t), dtype=float).reshape(sz.r))
        sig = np.zeros(max(1, sz.d))
        if sz.d and o.disturbance_known and self.disturbance is not None:
            sig[:sz.d] = self._dist_fun(t + o.eta / 2)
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
        nl = 0 if self.limits is None else len(self.limits.joints)
        return IOCQPDebug(
            status=StepStatus(out["status"]), H=out["H"], g=out["g"], u_unc=out["u_unc"],
            z=out["z"], u=out["u"], zeta2=out["zeta2"], e=out["e"], vd=out["vd"],
            x_new=out["x_new"], Q=np.array(self._Qf), Qv=np.array(self._Qvf), R=R_used,
            u_min=self._lo.copy(), u_max=self._hi.copy(), q_k=self._qk.copy(), y_ref=yref,
            y_ref_k=yref_k, pivots=int(info[0]), lcp_rows=int(info[1]),
            method=("unconstrained", "lemke", "dual-active-set" if nl else "active-set")[int(info[2])],
            gS=gS_used, zeta1=out["zeta1"],
            limit_joints=() if not nl else self.limits.joints,
            limit_lo=None if not nl else self._lim_lo.copy(),
            limit_hi=None if not nl else self._lim_hi.copy(),
            z_limits=None if not nl else np.concatenate([out["z_rows"][:nl], out["z_rows"][nl:2 * nl]]),
            limits_relaxed=bool(info[5]), limit_violation=float(info[6]))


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
    lcp_rows : int           rows of the LCP (finite bounds only, plus the finite limit rows)
    method : str             "unconstrained", "lemke" or "active-set" (verified fallback; with
                             joint limits "dual-active-set", Goldfarb-Idnani, see iocqp.c)
    zeta1 : ndarray (r,)     zeta1 of every output row (eq 40), the limit rows included

    With ``joint_limits`` (:mod:`sioc.controllers.limits`) the last nl rows of zeta1, zeta2 and
    e are the limited joint coordinates theta (zero weight in Q), and the QP has the rows
    limit_lo <= zeta1_theta - zeta2_theta u <= limit_hi (:attr:`limit_rows`):

    limit_joints : tuple of str           the limited joints (nl)
    limit_lo, limit_hi : ndarray (nl,)    bounds on theta(q_{k+1}) (rad or m) of this QP
    z_limits : ndarray (2 nl,)            multipliers [gamma_upper; gamma_lower] of the rows
                                          zeta2_theta u <= zeta1_theta - limit_lo (upper) and
                                          -zeta2_theta u <= limit_hi - zeta1_theta (lower)
    limits_relaxed : bool                 the rows were incompatible with the input bounds and
                                          were relaxed (the input bounds still hold exactly)
    limit_violation : float               largest violation of a limit row (rad or m; 0 if none)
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
    zeta1: np.ndarray | None = None
    limit_joints: tuple = ()
    limit_lo: np.ndarray | None = None
    limit_hi: np.ndarray | None = None
    z_limits: np.ndarray | None = None
    limits_relaxed: bool = False
    limit_violation: float = 0.0

    @property
    def limit_rows(self):
        """(G (nl, m), glo (nl,), ghi (nl,)) with the limit rows glo <= G u <= ghi of this QP:
        G = zeta2_theta (the theta rows of zeta2), glo = zeta1_theta - limit_hi, ghi =
        zeta1_theta - limit_lo (rad or m); None without limits."""
        nl = len(self.limit_joints)
        if not nl:
            return None
        th1 = self.zeta1[-nl:]
        return self.zeta2[-nl:].copy(), th1 - self.limit_hi, th1 - self.limit_lo
