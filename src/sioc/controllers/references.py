"""Reference paths y~(t) for the tracked output: circle (eq 54), random spline, helix (eq 58)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import OptionsError, ShapeError

__all__ = ["Reference", "Circle", "RandomPath", "Helix", "CallableReference", "make_reference"]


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
        return (self.center[0] + self.radius * np.cos(a), self.center[1] + self.radius * np.sin(a))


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
        return (self.radius * np.sin(t), self.radius - self.radius * np.cos(t), self.rise * t + self.z0)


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
