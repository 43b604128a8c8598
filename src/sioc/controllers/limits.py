"""Joint position and velocity limits on the next state, inside the IOC's LCP (extension).

The paper's one-step problem (37) bounds only the inputs.  :class:`StateLimits` adds bounds
on the state the step produces, as linear inequalities in u_{k+1} solved by the same Lemke
LCP (``sioc_ioc_qp_rows`` in ``sioc/csrc/iocqp.c``):

Position.  For a limited joint coordinate theta(q) (rad or m; the
:func:`~sioc.model.outputs.joint_coordinate` of a revolute or prismatic joint, zero at the
model's q0), eq (35) x^(j+1) = xi1 - xi2 u linearized at the Newton iterate q^(j) gives

    theta(q_{k+1}) ~ theta(q^j) + Theta_q (xi1 - q^j) - Theta_q xi2 u  =  zeta1_theta - zeta2_theta u,

exactly as the outputs' zeta1, zeta2 of eqs (38)-(40) (the coordinate is compiled as an
extra output row with zero weight).  The rows lo <= zeta1_theta - zeta2_theta u <= hi join
the box u_min <= u <= u_max in the LCP (eqs 44-50 generalized: beta for every finite row,
M = A K1 A').  At the converged iterate q^(j) = q_{k+1} the linearization is exact, so the
prediction q_{k+1} of the internal model meets the limit to the Newton tolerance; the plant
meets it up to the model error (measured in ``tests/test_state_limits.py``).

Stopping at a limit (look-ahead).  With the position row alone a joint that reaches its
limit is held there by mean velocities (theta_{k+2} - theta_{k+1})/eta = 0, and the midpoint
scheme's momentum update then gives p_{k+2} = -p_{k+1}: the joint sits at the limit with an
alternating momentum and inputs ~ -+2 p/eta every step (the -1 mode of the one-step law).
The option ``lookahead`` (default on) also bounds the half-step extrapolation
theta_{k+1} + (eta/2) thetadot_{k+1} by [lo, hi]; with thetadot_{k+1} affine in theta_{k+1} this
is again a bound on theta_{k+1}, (lo + mid)/2 <= theta_{k+1} <= (hi + mid)/2 with
mid = theta_k + (eta/2) thetadot_k, binding only within about 1.5 steps of travel of the limit,
and with both rows active the distance and velocity to the limit go to zero in two steps
(the map (d, v) -> (d/2 - eta v/4, d/eta - v/2) is nilpotent).

Velocity.  The limit |thetadot_{k+1}| <= vmax is on the scheme's *end-point* velocity

    thetadot_{k+1} = 2 (theta_{k+1} - theta_k) / eta - thetadot_k

(the midpoint rule's momentum update p_{k+1} = 2 M v_m - p_k seen in the joint coordinate;
theta_k, thetadot_k = Theta_q(q_k) qdot_k measured), which is affine in theta_{k+1} and so
becomes a bound on theta_{k+1}:

    theta_k + (eta/2)(thetadot_k - vmax) <= theta_{k+1} <= theta_k + (eta/2)(thetadot_k + vmax),

intersected with the position limits (and the look-ahead bounds): still at most two rows
per joint, so the LCP grows by the number of finite bounds only.  Why the end-point
and not the midpoint velocity (theta_{k+1} - theta_k)/eta: the limit is on the state at
t_{k+1} (the velocity the plant reports and the next step starts from); bounding the mean
velocity over the interval lets the end-point velocity exceed vmax by about eta |thetaddot| / 2
whenever the joint accelerates into the limit, whereas the end-point form is consistent with
the scheme (theta_{k+1} - theta_k = eta (thetadot_k + thetadot_{k+1}) / 2 to second order).
Its error against the plant's velocity comes from M(q) varying along the step and the
curvature of theta(q); it is measured in the tests.

A one-step law is myopic: it starts braking only when a limit is about to be crossed, and a
joint moving at thetadot must then stop within a step or two, which takes inputs of the order of
M thetadot / eta.  Within tight input bounds the rows become infeasible and the policy below
gives the least overshoot the bounds allow (full braking); a braking-distance (viability)
bound that starts earlier is not implemented.

Infeasible steps.  When the rows and the input bounds have no common point (a joint measured
outside its limit by more than one step can recover, a joint moving toward its limit faster
than the input bounds can stop it, or lo > hi after intersecting with the velocity bound),
the input bounds stay exact and the limit rows are relaxed: each row gets a slack s_j with the
cost rho_j s_j^2, rho_j = 1 / (relax a_j' H^-1 a_j) (``relax`` times smaller than the cost of
removing the violation with the inputs alone), which in the LCP only adds relax * M_jj to the
row's diagonal (same size).  For small ``relax`` the answer is the least weighted violation the
bounds admit, then the least cost; the controller counts such QPs
(:attr:`SymplecticIOC.limit_relaxations`).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..errors import OptionsError

__all__ = ["StateLimits", "ResolvedLimits", "DEFAULT_RELAX", "resolve_limits"]

#: default relative weight of relaxed limit rows (see the module docstring): the relaxed
#: answer's violation exceeds the least one the input bounds admit by a relative O(relax)
DEFAULT_RELAX = 1e-6


def _number(value, what: str) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise OptionsError(f"{what} must be a number, got {type(value).__name__} {value!r}")
    x = float(value)
    if math.isnan(x):
        raise OptionsError(f"{what} must not be NaN")
    return x


@dataclass(frozen=True)
class StateLimits:
    """Joint limits on the next state q_{k+1} of the IOC step (frozen, validated).

    Parameters
    ----------
    position : mapping {joint: (lo, hi)} or sequence of (joint, lo, hi)
        Bounds on the joint coordinate (rad for revolute, m for prismatic joints; zero at the
        model's q0, the convention of :func:`sioc.model.outputs.joint_coordinate` and of the
        URDF / MJCF importers' ``model.joint_limits``).  lo < hi; -inf / +inf for a one-sided
        limit.  Revolute limits must lie within [-pi, pi] (the coordinate's branch cut).
    velocity : mapping {joint: vmax} or sequence of (joint, vmax)
        Bound |thetadot_{k+1}| <= vmax (rad/s or m/s, > 0, inf: none) on the end-point
        velocity (module docstring).
    relax : float
        Relative weight of relaxed rows when limits and input bounds are incompatible
        (module docstring), in (0, 1].  Default :data:`DEFAULT_RELAX`.
    lookahead : bool
        Also bound the half-step extrapolation theta_{k+1} + (eta/2) thetadot_{k+1} by the
        position limits (default True; module docstring: it makes the stop at a limit deadbeat
        instead of leaving the midpoint scheme's alternating momentum).

    Joint names are checked against the model when the controller is built.  Stored as
    tuples: ``position`` ((joint, lo, hi), ...), ``velocity`` ((joint, vmax), ...).
    """

    position: object = ()
    velocity: object = ()
    relax: float = DEFAULT_RELAX
    lookahead: bool = True

    def __post_init__(self):
        if isinstance(self.position, Mapping):
            pos = []
            for name, bounds in self.position.items():
                try:
                    pos.append((name, *tuple(bounds)))
                except TypeError:
                    raise OptionsError(f"position limits of joint {name!r} must be (lo, hi), got {bounds!r}") from None
        else:
            try:
                pos = [tuple(item) for item in self.position]
            except TypeError:
                raise OptionsError(f"joint_limits position must map joint names to (lo, hi), got "
                                   f"{self.position!r}") from None
        out_p, out_v = [], []
        for item in pos:
            if len(item) != 3 or not isinstance(item[0], str):
                raise OptionsError(f"joint_limits position: each entry must be joint name -> (lo, hi), got {item!r}")
            name = item[0]
            lo = _number(item[1], f"position limit lo of joint {name!r}")
            hi = _number(item[2], f"position limit hi of joint {name!r}")
            if not lo < hi:
                raise OptionsError(f"position limits of joint {name!r} need lo < hi, got ({lo!r}, {hi!r})")
            out_p.append((name, lo, hi))
        try:
            vel = [tuple(item) for item in
                   (self.velocity.items() if isinstance(self.velocity, Mapping) else self.velocity)]
        except TypeError:
            raise OptionsError(f"joint_limits velocity must map joint names to vmax, got {self.velocity!r}") from None
        for item in vel:
            if len(item) != 2 or not isinstance(item[0], str):
                raise OptionsError(f"joint_limits velocity: each entry must be joint name -> vmax, got {item!r}")
            name = item[0]
            v = _number(item[1], f"velocity limit of joint {name!r}")
            if not v > 0:
                raise OptionsError(f"velocity limit of joint {name!r} must be > 0 (rad/s or m/s), got {v!r}")
            out_v.append((name, v))
        for what, items in (("position", out_p), ("velocity", out_v)):
            names = [it[0] for it in items]
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                raise OptionsError(f"joint_limits {what}: joints {dup} given more than once")
        r = _number(self.relax, "joint_limits relax")
        if not 0 < r <= 1:
            raise OptionsError(f"joint_limits relax must be in (0, 1], got {self.relax!r}")
        if not isinstance(self.lookahead, (bool, np.bool_)):
            raise OptionsError(f"joint_limits lookahead must be a bool, got {self.lookahead!r}")
        object.__setattr__(self, "lookahead", bool(self.lookahead))
        object.__setattr__(self, "position", tuple(out_p))
        object.__setattr__(self, "velocity", tuple(out_v))
        object.__setattr__(self, "relax", r)

    @property
    def joints(self) -> tuple[str, ...]:
        """Limited joints in row order: the position-limited ones, then the velocity-only ones."""
        names = [p[0] for p in self.position]
        return tuple(names + [v[0] for v in self.velocity if v[0] not in names])

    @classmethod
    def from_model(cls, model, joints=None, *, position: bool = True, velocity: bool = True,
                   relax: float = DEFAULT_RELAX, lookahead: bool = True) -> "StateLimits":
        """The limits a model file gave (``model.joint_limits`` of :func:`sioc.model.load_urdf`
        or :func:`sioc.model.load_mjcf`; a :class:`~sioc.compiled.CompiledModel` is accepted).

        Infinite entries give no row; revolute position limits beyond +-pi (e.g. +-2 pi of a
        continuous-range joint) cannot be expressed by the coordinate and are dropped.

        Parameters
        ----------
        model : Model or CompiledModel
        joints : sequence of str, optional
            Joints to take (default: every joint with a finite limit).
        position, velocity : bool
            Which kinds of limits to take.
        """
        mdl = getattr(model, "model", model)
        table = getattr(mdl, "joint_limits", None)
        if not isinstance(table, Mapping):
            raise OptionsError(f"model {getattr(mdl, 'name', '?')!r} has no joint_limits (only models loaded "
                               "from URDF / MJCF carry them); pass StateLimits(position=..., velocity=...)")
        names = list(table) if joints is None else list(joints)
        unknown = [j for j in names if j not in table]
        if unknown:
            raise OptionsError(f"joints {unknown} have no limits in model {mdl.name!r}; limited joints: "
                               f"{sorted(table)}")
        pos, vel = [], []
        for j in names:
            lim = table[j]
            lo, hi = float(lim.lower), float(lim.upper)
            if lim.kind == "revolute":
                lo = lo if lo >= -math.pi else -math.inf
                hi = hi if hi <= math.pi else math.inf
            if position and (math.isfinite(lo) or math.isfinite(hi)) and lo < hi:
                pos.append((j, lo, hi))
            if velocity and math.isfinite(lim.velocity) and lim.velocity > 0:
                vel.append((j, float(lim.velocity)))
        return cls(tuple(pos), tuple(vel), relax, lookahead)


def as_state_limits(value):
    """Normalize the ``joint_limits`` option: None, ``"model"``, a StateLimits or a mapping
    {"position": ..., "velocity": ..., "relax": ...}."""
    if value is None or isinstance(value, StateLimits) or (isinstance(value, str) and value == "model"):
        return value
    if isinstance(value, Mapping):
        bad = sorted(set(value) - {"position", "velocity", "relax", "lookahead"})
        if bad:
            raise OptionsError(f"joint_limits: unknown keys {bad}; valid: 'position', 'velocity', 'relax', "
                               "'lookahead'")
        return StateLimits(**value)
    raise OptionsError(f"joint_limits must be None, 'model', a StateLimits or a mapping with 'position' / "
                       f"'velocity', got {type(value).__name__} {value!r}")


@dataclass(frozen=True)
class ResolvedLimits:
    """Limits checked against a model: per limited joint (row order of :attr:`joints`) the
    position bounds lo, hi (rad or m, +-inf: none) and vmax (rad/s or m/s, inf: none)."""

    joints: tuple[str, ...]
    lo: np.ndarray
    hi: np.ndarray
    vmax: np.ndarray
    relax: float
    lookahead: bool = True

    @property
    def has_velocity(self) -> bool:
        return bool(np.any(np.isfinite(self.vmax)))


def _check_within_model_range(model, joints, lo, hi) -> None:
    """OptionsError naming both when a given position limit reaches outside the joint range a
    model file gave (``model.joint_limits``; models without one are not checked)."""
    table = getattr(model, "joint_limits", None)
    if not isinstance(table, Mapping):
        return
    for i, j in enumerate(joints):
        m = table.get(j)
        if m is None:
            continue
        mlo, mhi = float(m.lower), float(m.upper)
        if getattr(m, "kind", None) == "revolute":          # a continuous range (+-2 pi): no bound
            mlo = mlo if mlo >= -math.pi else -math.inf
            mhi = mhi if mhi <= math.pi else math.inf
        if (math.isfinite(mlo) and math.isfinite(lo[i]) and lo[i] < mlo) or \
                (math.isfinite(mhi) and math.isfinite(hi[i]) and hi[i] > mhi):
            src = getattr(model, "source", None) or "the model file"
            raise OptionsError(f"joint_limits: joint {j!r} position limits ({lo[i]:g}, {hi[i]:g}) reach outside "
                               f"the joint's range ({mlo:g}, {mhi:g}) in {src} (model.joint_limits): the file's "
                               "range bounds the joint already; give limits within it (or joint_limits='model')")


def resolve_limits(value, model) -> ResolvedLimits | None:
    """Check ``joint_limits`` (normalized by :func:`as_state_limits`) against ``model`` (a Model):
    every joint exists and is revolute or prismatic, revolute bounds within [-pi, pi].
    None when there are no limits."""
    if value is None:
        return None
    lim = StateLimits.from_model(model) if isinstance(value, str) else value
    joints = lim.joints
    if not joints:
        return None
    valid = [j.name for j in model.joints if j.kind in ("revolute", "prismatic")]
    for j in joints:
        try:
            kind = model.joint(j).kind
        except ValueError:
            raise OptionsError(f"joint_limits: unknown joint {j!r} in model {model.name!r}; revolute / "
                               f"prismatic joints: {valid}") from None
        if kind not in ("revolute", "prismatic"):
            raise OptionsError(f"joint_limits: joint {j!r} is {kind}; limits need a revolute or prismatic "
                               f"joint ({valid})")
    k = len(joints)
    lo, hi, vmax = np.full(k, -np.inf), np.full(k, np.inf), np.full(k, np.inf)
    for name, a, b in lim.position:
        i = joints.index(name)
        if model.joint(name).kind == "revolute" and ((math.isfinite(a) and a < -math.pi)
                                                     or (math.isfinite(b) and b > math.pi)):
            raise OptionsError(f"joint_limits: revolute joint {name!r} has limits ({a}, {b}) outside [-pi, pi]; "
                               "the joint coordinate has its branch cut at +-pi")
        lo[i], hi[i] = a, b
    for name, v in lim.velocity:
        vmax[joints.index(name)] = v
    if not isinstance(value, str):
        _check_within_model_range(model, joints, lo, hi)
    return ResolvedLimits(tuple(joints), lo, hi, vmax, lim.relax,
                          lim.lookahead and bool(np.any(np.isfinite(lo) | np.isfinite(hi))))
