"""Reference paths y~(t) for the tracked output: circle (eq 54), random spline, helix (eq 58),
and for imported robots a pose path (:class:`PosePath`: a position path such as
:class:`CirclePath3D`, with a constant or slerped orientation, in the row layout of
:class:`sioc.model.FrameOutput`), joint trajectories (:class:`JointTrajectory`, SciPy splines)
and the concatenation of references (:class:`StackedReference`)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import OptionsError, ShapeError

__all__ = ["Reference", "Circle", "RandomPath", "Helix", "CallableReference", "make_reference", "TimeFunction",
           "CirclePath3D", "PosePath", "JointTrajectory", "StackedReference", "ConstantReference"]


def _finite(ref, *names) -> None:
    """OptionsError unless every named field of ``ref`` is a finite number (or tuple of them)."""
    for name in names:
        value = getattr(ref, name)
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise OptionsError(f"{type(ref).__name__}: {name} must be numeric, got {value!r}") from None
        if not np.all(np.isfinite(a)):
            raise OptionsError(f"{type(ref).__name__}: {name} must be finite, got {value!r}")


def _order(order) -> int:
    """The derivative order as a positive int (OptionsError otherwise)."""
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise OptionsError(f"derivative order must be a positive integer, got {order!r}")
    return int(order)


def _trig_derivative(a: float, omega: float, order: int):
    """(d^n/dt^n cos(a(t)), d^n/dt^n sin(a(t))) for a(t) = omega t + phase at angle a."""
    s = omega ** order
    shift = a + order * 0.5 * math.pi        # d^n cos(a) = omega^n cos(a + n pi/2), same for sin
    return s * math.cos(shift), s * math.sin(shift)


class Reference:
    """Base: ``ref(t) -> (r,)`` in metres; subclasses implement ``_eval``."""

    size: int = 0
    name: str = "reference"

    def __call__(self, t: float) -> np.ndarray:
        y = np.asarray(self._eval(float(t)), dtype=float)
        if y.shape != (self.size,):
            raise ShapeError(f"reference {self.name!r} must return shape ({self.size},), got {y.shape}")
        if not math.isfinite(y.sum()) and not np.all(np.isfinite(y)):
            raise ShapeError(f"reference {self.name!r} returned non-finite values {y.tolist()} at t = {t}")
        return y

    def _eval(self, t):  # pragma: no cover - abstract
        raise NotImplementedError

    def sample(self, t: np.ndarray) -> np.ndarray:
        return np.array([self(tt) for tt in np.asarray(t, float)])

    def symbolic(self, t):
        """The path as a CasADi expression, for code generation (or None: not available).

        Parameters
        ----------
        t : casadi.SX
            Scalar time symbol (s).

        Returns
        -------
        (expr, params, values) or None
            ``expr`` an SX column (size,) of ``t`` and of the SX column ``params``, whose
            numeric values are ``values`` (1-D array): the generated code depends only on
            the path's form, so references that differ only in their numbers share it.
            The controller evaluates the generated y~(t) and its exact derivative (by
            CasADi's AD) in C, in the full and the hot path alike.
        """
        return None


@dataclass(frozen=True)
class Circle(Reference):
    """Eq (54): y~ = sqrt(2) (cos(omega t + phase), sin(omega t + phase)) + center."""

    radius: float = float(np.sqrt(2.0))
    omega: float = 1.0
    phase: float = 0.25 * np.pi
    center: tuple = (0.0, 0.0)
    size: int = 2
    name: str = "circle"

    def __post_init__(self):
        _finite(self, "radius", "omega", "phase", "center")
        if np.shape(self.center) != (2,):
            raise OptionsError(f"Circle: center must be 2 numbers, got {self.center!r}")

    def _eval(self, t):
        a = self.omega * t + self.phase
        return (self.center[0] + self.radius * math.cos(a), self.center[1] + self.radius * math.sin(a))

    def symbolic(self, t):
        import casadi as cs
        p = cs.SX.sym("circle", 5)           # radius, omega, phase, center
        a = p[1] * t + p[2]
        expr = cs.vertcat(p[3] + p[0] * cs.cos(a), p[4] + p[0] * cs.sin(a))
        return expr, p, np.array([self.radius, self.omega, self.phase, *self.center], dtype=float)

    def derivative(self, t: float, order: int = 1) -> np.ndarray:
        """d^order y~/dt^order (2,) at t (m/s^order), exact."""
        dc, ds = _trig_derivative(self.omega * float(t) + self.phase, self.omega, _order(order))
        return np.array([self.radius * dc, self.radius * ds])


@dataclass(frozen=True)
class Helix(Reference):
    """Eq (58): (0.015 sin t, 0.015 - 0.015 cos t, 0.02 t + 0.5196)."""

    radius: float = 0.015
    rise: float = 0.02
    z0: float = 0.3 * np.sqrt(3.0)
    size: int = 3
    name: str = "helix"

    def __post_init__(self):
        _finite(self, "radius", "rise", "z0")

    def _eval(self, t):
        return (self.radius * math.sin(t), self.radius - self.radius * math.cos(t), self.rise * t + self.z0)

    def symbolic(self, t):
        import casadi as cs
        p = cs.SX.sym("helix", 3)            # radius, rise, z0
        expr = cs.vertcat(p[0] * cs.sin(t), p[0] - p[0] * cs.cos(t), p[1] * t + p[2])
        return expr, p, np.array([self.radius, self.rise, self.z0], dtype=float)

    def derivative(self, t: float, order: int = 1) -> np.ndarray:
        """d^order y~/dt^order (3,) at t (m/s^order), exact."""
        n = _order(order)
        dc, ds = _trig_derivative(float(t), 1.0, n)
        return np.array([self.radius * ds, -self.radius * dc, self.rise if n == 1 else 0.0])


@dataclass(frozen=True)
class RandomPath(Reference):
    """Smooth random planar path: a clamped SciPy CubicSpline through seeded random
    waypoints in the annulus r_min <= |y| <= r_max, starting at ``start`` at rest.

    Parameters
    ----------
    seed : int
        Seed of the waypoints.
    duration : float
        Length (s) covered by waypoints; after it the path holds the last point.
    spacing : float
        Time (s) between waypoints.
    step : float
        Maximum distance (m) between consecutive waypoints.
    """

    seed: int = 0
    duration: float = 20.0
    spacing: float = 2.0
    start: tuple = (1.0, 1.0)
    r_min: float = 0.5
    r_max: float = 1.8
    step: float = 0.5
    size: int = 2
    name: str = "random"
    _spline: object = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        from scipy.interpolate import CubicSpline
        _finite(self, "duration", "spacing", "start", "r_min", "r_max", "step")
        if not (0 < self.r_min < self.r_max) or self.spacing <= 0 or self.duration <= 0 or self.step <= 0:
            raise OptionsError("RandomPath needs 0 < r_min < r_max, spacing > 0, duration > 0, step > 0, got "
                               f"r_min={self.r_min!r}, r_max={self.r_max!r}, spacing={self.spacing!r}, "
                               f"duration={self.duration!r}, step={self.step!r}")
        start = np.asarray(self.start, float)
        if start.shape != (2,) or not (self.r_min <= np.linalg.norm(start) <= self.r_max):
            raise OptionsError(f"RandomPath: start {self.start!r} must be 2 numbers with "
                               f"r_min = {self.r_min} <= |start| <= r_max = {self.r_max}")
        rng = np.random.default_rng(self.seed)
        pts = [start]
        n = int(np.ceil(self.duration / self.spacing))
        tries = 0
        while len(pts) < n + 1:
            tries += 1
            if tries > 10_000 * (n + 1):   # the annulus is too thin for the step
                raise OptionsError(f"RandomPath: no waypoint within step = {self.step} m of {pts[-1].tolist()} "
                                   f"stays in the annulus [{self.r_min}, {self.r_max}] m")
            cand = pts[-1] + rng.uniform(-self.step, self.step, size=2)
            if self.r_min <= np.linalg.norm(cand) <= self.r_max:
                pts.append(cand)
        knots = self.spacing * np.arange(len(pts))
        object.__setattr__(self, "_spline", CubicSpline(knots, np.array(pts), bc_type="clamped"))
        object.__setattr__(self, "_tend", knots[-1])

    @property
    def waypoints(self) -> np.ndarray:
        return self._spline(self._spline.x)

    def _eval(self, t):
        return self._spline(min(max(t, 0.0), self._tend))


class CallableReference(Reference):
    """Wrap any callable ``f(t) -> (size,)``."""

    def __init__(self, fun: Callable[[float], np.ndarray], size: int, name: str = "callable"):
        if not callable(fun):
            raise OptionsError("CallableReference needs a callable")
        try:
            bad = isinstance(size, bool) or int(size) != size or size < 1
        except (TypeError, ValueError):
            bad = True
        if bad:
            raise OptionsError(f"CallableReference needs a positive integer size, got {size!r}")
        self._fun = fun
        self.size = int(size)
        self.name = name

    def _eval(self, t):
        return self._fun(t)


def _unit(v, what):
    v = np.asarray(v, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) < 1e-12:
        raise OptionsError(f"{what} must be 3 finite numbers, not all zero, got {v.tolist()!r}")
    return v / np.linalg.norm(v)


class CirclePath3D(Reference):
    """A circle in a (tilted) plane: p(t) = c + radius (cos(a) e1 + sin(a) e2), a = 2 pi t / period + phase.

    Parameters
    ----------
    center : array_like (3,)
        Centre c (m).
    radius : float
        Radius (m), > 0.
    period : float
        Period T (s), > 0 (negative: clockwise about ``normal``).
    normal : array_like (3,)
        Normal of the plane (any length).  e1 is the direction of ``start_direction``
        projected on the plane (default: the global axis least aligned with the normal), e2 =
        normal x e1.
    phase : float
        Angle (rad) at t = 0.
    """

    name = "circle3d"
    size = 3

    def __init__(self, center, radius: float, period: float, normal=(0.0, 0.0, 1.0), phase: float = 0.0,
                 start_direction=None):
        c = np.asarray(center, dtype=float)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise OptionsError(f"CirclePath3D: center must be 3 finite numbers (m), got {center!r}")
        if not (math.isfinite(radius) and radius > 0):
            raise OptionsError(f"CirclePath3D: radius must be > 0 (m), got {radius!r}")
        if not (math.isfinite(period) and period != 0):
            raise OptionsError(f"CirclePath3D: period must be finite and non-zero (s), got {period!r}")
        if not math.isfinite(phase):
            raise OptionsError(f"CirclePath3D: phase must be finite (rad), got {phase!r}")
        nrm = _unit(normal, "CirclePath3D: normal")
        d = np.eye(3)[np.argmin(np.abs(nrm))] if start_direction is None else _unit(start_direction,
                                                                                    "CirclePath3D: start_direction")
        e1 = d - nrm * (nrm @ d)
        if np.linalg.norm(e1) < 1e-9:
            raise OptionsError("CirclePath3D: start_direction is parallel to the normal")
        e1 /= np.linalg.norm(e1)
        self.center, self.radius, self.period, self.phase = c, float(radius), float(period), float(phase)
        self.normal, self.e1, self.e2 = nrm, e1, np.cross(nrm, e1)

    @classmethod
    def through(cls, point, radius: float, period: float, normal=(0.0, 0.0, 1.0), start_direction=None):
        """The circle that starts at ``point`` (m) at t = 0, its centre at point - radius e1."""
        probe = cls(np.zeros(3), radius, period, normal, 0.0, start_direction)
        return cls(np.asarray(point, float) - radius * probe.e1, radius, period, normal, 0.0, start_direction)

    @property
    def omega(self) -> float:
        """Angular rate 2 pi / period (rad/s)."""
        return 2 * np.pi / self.period

    def _eval(self, t):
        a = self.omega * t + self.phase
        return self.center + self.radius * (np.cos(a) * self.e1 + np.sin(a) * self.e2)

    def velocity(self, t: float) -> np.ndarray:
        """dp/dt (3,) (m/s)."""
        return self.derivative(t, 1)

    def derivative(self, t: float, order: int = 1) -> np.ndarray:
        """d^order p/dt^order (3,) at t (m/s^order), exact."""
        dc, ds = _trig_derivative(self.omega * float(t) + self.phase, self.omega, _order(order))
        return self.radius * (dc * self.e1 + ds * self.e2)

    def symbolic(self, t):
        import casadi as cs
        p = cs.SX.sym("circle3d", 12)        # radius, omega, phase, center, radius e1, radius e2
        a = p[1] * t + p[2]
        expr = p[3:6] + cs.cos(a) * p[6:9] + cs.sin(a) * p[9:12]
        vals = np.concatenate([[self.radius, self.omega, self.phase], self.center,
                               self.radius * self.e1, self.radius * self.e2])
        return expr, p, vals


def _as_rotation(spec, what):
    """scipy Rotation of a 3x3 rotation matrix or unit Euler parameters (w, x, y, z)."""
    from scipy.spatial.transform import Rotation
    a = np.asarray(spec, dtype=float)
    if a.shape == (3, 3):
        if not np.all(np.isfinite(a)) or not np.allclose(a.T @ a, np.eye(3), atol=1e-9) or np.linalg.det(a) < 0:
            raise OptionsError(f"{what} must be a rotation matrix")
        return Rotation.from_matrix(a)
    if a.shape == (4,) and np.all(np.isfinite(a)) and abs(np.linalg.norm(a) - 1) < 1e-9:
        return Rotation.from_quat([a[1], a[2], a[3], a[0]])
    raise OptionsError(f"{what} must be a 3x3 rotation matrix or unit Euler parameters (w, x, y, z), "
                       f"got shape {a.shape}")


class PosePath(Reference):
    """A pose path in the row layout of :class:`sioc.model.FrameOutput` (``parts="pose"``).

    y~(t) = (p~(t), 2 w v) with (w, v) = e_out^* (x) e~(t): the position path (m) then the
    orientation rows that the FrameOutput would show if the frame had the orientation e~(t)
    (``sin(theta) a`` of the rotation from the output's reference orientation e_out to e~(t)).

    Parameters
    ----------
    position : Reference or callable
        p~(t) (3,) (m), e.g. a :class:`CirclePath3D`.
    output_reference : array_like (3, 3) or (4,)
        The FrameOutput's ``reference`` orientation (global).
    orientation : array_like (3, 3) or (4,), optional
        Constant desired orientation (default: ``output_reference``, i.e. zero orientation rows).
    key_times, key_orientations : sequence, optional
        Key frames (s; rotation matrices or Euler parameters) slerped by
        :class:`scipy.spatial.transform.Slerp`; held constant before the first and after the
        last key time.  Exclusive with ``orientation``.
    """

    size = 6
    name = "pose"

    def __init__(self, position, output_reference, orientation=None, key_times=None, key_orientations=None):
        from scipy.spatial.transform import Rotation, Slerp
        self.position = position if isinstance(position, Reference) else CallableReference(position, 3, "position")
        if self.position.size != 3:
            raise ShapeError(f"PosePath: the position path must have size 3, got {self.position.size}")
        self._out = _as_rotation(output_reference, "PosePath: output_reference")
        self._slerp = None
        if key_times is not None or key_orientations is not None:
            if orientation is not None:
                raise OptionsError("PosePath: give either orientation or key_times/key_orientations")
            kt = np.asarray(key_times, dtype=float)
            if kt.ndim != 1 or kt.size < 2 or not np.all(np.isfinite(kt)) or np.any(np.diff(kt) <= 0):
                raise OptionsError("PosePath: key_times must be at least 2 increasing finite times (s)")
            if key_orientations is None or len(key_orientations) != kt.size:
                raise OptionsError(f"PosePath: need {kt.size} key_orientations for {kt.size} key_times")
            rots = Rotation.concatenate([_as_rotation(o, f"PosePath: key_orientations[{i}]")
                                         for i, o in enumerate(key_orientations)])
            self._slerp = Slerp(kt, rots)
            self._kt = (kt[0], kt[-1])
            self._const = None
        else:
            self._const = self._out if orientation is None else _as_rotation(orientation, "PosePath: orientation")
            self._const_rows = self._rows(self._const)

    def _rows(self, rot):
        rel = (self._out.inv() * rot).as_quat()          # (x, y, z, w), scalar last
        return 2.0 * rel[3] * rel[:3]

    def orientation(self, t: float):
        """Desired orientation at t (scipy Rotation)."""
        if self._slerp is None:
            return self._const
        return self._slerp(min(max(float(t), self._kt[0]), self._kt[1]))

    def _eval(self, t):
        rows = self._const_rows if self._slerp is None else self._rows(self.orientation(t))
        return np.concatenate([self.position(t), rows])

    def symbolic(self, t):
        """With a constant orientation: the position path's form and the orientation rows as
        parameters (a slerped orientation has none: None)."""
        import casadi as cs
        pos = symbolic_of(self.position, t) if self._slerp is None else None
        if pos is None:
            return None
        e, p, v = pos
        c = cs.SX.sym("pose_rows", 3)
        return cs.vertcat(e, c), cs.vertcat(p, c), np.concatenate([v, self._const_rows])


class JointTrajectory(Reference):
    """Joint-space reference through waypoints: a SciPy spline per joint (rad or m).

    Parameters
    ----------
    times : array_like (N,)
        Increasing knot times (s), N >= 2.
    waypoints : array_like (N, k)
        Joint values at the knots.
    kind : {"cubic", "quintic"}
        ``"cubic"``: :class:`scipy.interpolate.CubicSpline` with boundary condition ``bc_type``
        (default ``"clamped"``: zero end velocities; ``"not-a-knot"`` to sample a moving path);
        ``"quintic"``: :func:`scipy.interpolate.make_interp_spline` of degree 5 with zero end
        velocities and accelerations.
    Before the first and after the last knot the trajectory holds the end values.
    """

    name = "joint trajectory"

    def __init__(self, times, waypoints, kind: str = "cubic", bc_type="clamped"):
        from scipy.interpolate import CubicSpline, make_interp_spline
        t = np.asarray(times, dtype=float)
        W = np.asarray(waypoints, dtype=float)
        if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise OptionsError("JointTrajectory: times must be at least 2 increasing finite times (s)")
        if W.ndim == 1:
            W = W[:, None]
        if W.ndim != 2 or W.shape[0] != t.size or not np.all(np.isfinite(W)):
            raise ShapeError(f"JointTrajectory: waypoints must be finite with shape ({t.size}, k), got "
                             f"{np.shape(waypoints)}")
        if kind == "cubic":
            try:
                self._spline = CubicSpline(t, W, bc_type=bc_type)
            except ValueError as exc:
                raise OptionsError(f"JointTrajectory: bad bc_type {bc_type!r}: {exc}") from None
        elif kind == "quintic":
            if t.size < 2:
                raise OptionsError("JointTrajectory: a quintic needs at least 2 knots")
            z = [(1, np.zeros(W.shape[1])), (2, np.zeros(W.shape[1]))]
            self._spline = make_interp_spline(t, W, k=5, bc_type=(z, z))
        else:
            raise OptionsError(f"JointTrajectory: kind must be 'cubic' or 'quintic', got {kind!r}")
        self.kind = kind
        self.times = t
        self.size = W.shape[1]
        self._bc = bc_type if kind == "cubic" else None
        self._values = W.copy()

    def _eval(self, t):
        return self._spline(min(max(t, self.times[0]), self.times[-1]))

    def symbolic(self, t):
        """The not-a-knot cubic (``bc_type="not-a-knot"``, e.g. the posture nominal of
        :func:`sioc.experiments.track.nominal_posture`) as CasADi's B-spline interpolant of the
        same knots and values - the same spline (it agrees with SciPy's to rounding: 1e-13 in
        value, 1e-11 in rate on a 200-knot test), clamped to the knot interval as ``_eval`` (the
        rate zero outside, as ``derivative``); None for the other kinds and boundary conditions
        and below 4 knots.  The knots and values are constants of the generated code: another
        trajectory compiles its own (small, ~0.4 s)."""
        bc = getattr(self, "_bc", None)        # None: an object pickled before the form existed
        if self.kind != "cubic" or not isinstance(bc, str) or bc != "not-a-knot" or self.times.size < 4:
            return None
        import casadi as cs
        f = cs.interpolant("joint_trajectory", "bspline", [self.times], self._values.ravel(order="C"))
        tc = cs.fmin(cs.fmax(t, float(self.times[0])), float(self.times[-1]))
        return f(tc), cs.SX.zeros(0), np.zeros(0)

    def derivative(self, t: float, order: int = 1) -> np.ndarray:
        """d^order y~/dt^order at t (zero outside the knot interval)."""
        if t < self.times[0] or t > self.times[-1]:
            return np.zeros(self.size)
        return np.asarray(self._spline(t, order), dtype=float)


class ConstantReference(Reference):
    """A constant y~ (e.g. a nominal posture)."""

    name = "constant"

    def __init__(self, value):
        v = np.asarray(value, dtype=float).ravel()
        if v.size == 0 or not np.all(np.isfinite(v)):
            raise OptionsError("ConstantReference needs finite values")
        self.value = v
        self.size = v.size

    def _eval(self, t):
        return self.value

    def symbolic(self, t):
        import casadi as cs
        p = cs.SX.sym("constant", self.size)
        return p, p, self.value.copy()


class StackedReference(Reference):
    """The concatenation (r1 + r2 + ...,) of references, in order (e.g. a pose and a posture)."""

    name = "stacked"

    def __init__(self, *parts):
        if not parts or not all(isinstance(p, Reference) for p in parts):
            raise OptionsError("StackedReference needs Reference parts")
        self.parts = parts
        self.size = sum(p.size for p in parts)

    def _eval(self, t):
        return np.concatenate([p(t) for p in self.parts])

    def symbolic(self, t):
        return stack_symbolic([symbolic_of(p, t) for p in self.parts])


def symbolic_of(obj, t):
    """``obj.symbolic(t)`` when it describes ``obj``: None if a subclass overrides the values
    (``_eval``, ``__call__`` or ``derivative``) below the class that defines ``symbolic``, or the
    instance replaces one of them, since the form would then describe another function."""
    f = getattr(obj, "symbolic", None)
    if not callable(f):
        return None
    mro = type(obj).__mro__

    def owner(name):
        return next((k for k in mro if name in k.__dict__), None)
    sym = owner("symbolic")
    if sym is None:
        return None
    for nm in ("_eval", "__call__", "derivative"):
        o = owner(nm)
        if o is not None and o is not sym and issubclass(o, sym):
            return None
    if any(nm in getattr(obj, "__dict__", {}) for nm in ("_eval", "__call__", "derivative", "symbolic")):
        return None
    return f(t)


def stack_symbolic(parts):
    """The concatenation of ``symbolic`` forms (expr, params, values), or None if one is None."""
    import casadi as cs
    if any(f is None for f in parts):
        return None
    return (cs.vertcat(*[f[0] for f in parts]), cs.vertcat(*[f[1] for f in parts]),
            np.concatenate([np.asarray(f[2], dtype=float).ravel() for f in parts]))


class TimeFunction:
    """A function of time f(t) (size,) with a CasADi form, e.g. a known disturbance sigma(t)
    (N or N m) that the IOC's C step then evaluates itself.

    Parameters
    ----------
    symbolic : callable
        ``symbolic(t, p) -> expression`` of the scalar CasADi SX ``t`` (s) and the SX column
        ``p`` of the parameters (use casadi functions: ``casadi.sin``...).
    size : int
        Number of entries.
    params : array_like, optional
        Numeric values of ``p``.
    numeric : callable, optional
        ``numeric(t) -> (size,)``: a Python evaluation of the same function (fast, for the
        callers that evaluate in Python, e.g. plants); default: CasADi's evaluation of the
        expression (tens of microseconds).
    name : str
    """

    def __init__(self, symbolic: Callable, size: int, params=(), numeric: Callable | None = None,
                 name: str = "time function"):
        if not callable(symbolic) or (numeric is not None and not callable(numeric)):
            raise OptionsError("TimeFunction needs a callable symbolic(t, p) (and numeric(t), if given)")
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            raise OptionsError(f"TimeFunction needs a positive integer size, got {size!r}")
        self.size, self.name = int(size), name
        self.params = np.asarray(params, dtype=float).ravel()
        if not np.all(np.isfinite(self.params)):
            raise OptionsError(f"TimeFunction {name!r}: params must be finite, got {self.params.tolist()}")
        self._symbolic, self._numeric = symbolic, numeric
        self._build()

    def _build(self) -> None:
        """The CasADi expression (checked); rebuilt after unpickling (SX objects do not pickle)."""
        import casadi as cs
        self._casadi = None
        ts, ps = cs.SX.sym("t"), cs.SX.sym("p", self.params.size)
        try:
            e = self._symbolic(ts, ps)
            e = cs.vec(cs.vertcat(*e) if isinstance(e, (list, tuple)) else cs.SX(e))
        except Exception as exc:       # noqa: BLE001 - any failure of the user's expression
            raise OptionsError(f"TimeFunction {self.name!r}: symbolic(t, p) failed: {exc}") from None
        if e.numel() != self.size:
            raise ShapeError(f"TimeFunction {self.name!r}: symbolic(t, p) has {e.numel()} entries, "
                             f"size is {self.size}")
        self._expr = (ts, ps, e)

    def __getstate__(self):
        d = dict(self.__dict__)
        d.pop("_expr", None); d.pop("_casadi", None)
        return d

    def __setstate__(self, d):
        self.__dict__.update(d)
        self._build()

    def symbolic(self, t):
        """(expr, params, values) as :meth:`Reference.symbolic`."""
        import casadi as cs
        ts, ps, e = self._expr
        p = cs.SX.sym("tf", self.params.size)
        return cs.substitute(e, cs.vertcat(ts, ps), cs.vertcat(t, p)), p, self.params.copy()

    def __call__(self, t: float) -> np.ndarray:
        if self._numeric is not None:
            return self._numeric(t)
        if self._casadi is None:
            import casadi as cs
            ts, ps, e = self._expr
            self._casadi = cs.Function("f", [ts, ps], [e])
        return np.asarray(self._casadi(float(t), self.params), dtype=float).ravel()

    def __repr__(self) -> str:
        return f"TimeFunction({self.name!r}, size={self.size})"


_REFS = {"circle": Circle, "random": RandomPath, "helix": Helix}


def make_reference(spec, size: int | None = None, **kw) -> Reference:
    """A Reference from a name ('circle', 'random', 'helix'), a Reference, or a callable."""
    if isinstance(spec, Reference):
        ref = spec
    elif isinstance(spec, str):
        if spec not in _REFS:
            raise OptionsError(f"unknown reference {spec!r}; valid: {sorted(_REFS)}")
        ref = _REFS[spec](**kw)
    elif callable(spec):
        if size is None:
            raise OptionsError("a callable reference needs its output size")
        ref = CallableReference(spec, size)
    else:
        raise OptionsError(f"cannot make a reference from {spec!r}")
    if size is not None and ref.size != size:
        raise ShapeError(f"reference {ref.name!r} has size {ref.size}, the model has r = {size} outputs")
    return ref
