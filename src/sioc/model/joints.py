"""Joints and user constraints: each contributes rows of Phi(q, t).

All joints are built from two primitives evaluated by a kinematics context
``kin``: the global position of a point fixed in a body, ``kin.point(body, s)``,
and the global direction of a vector fixed in a body, ``kin.vector(body, a)``
(``body`` None is the ground, whose frame is the global frame).  Each joint only
supplies its residual rows; the Jacobians and Hessians follow by automatic
differentiation (CasADi) and are checked against finite differences in the tests.

Joints are immutable values (frozen dataclasses holding read-only copies of the
caller's arrays), so a frozen model snapshot may share them with its builder.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import ModelError
from .bodies import as_vector

__all__ = ["Joint", "Revolute", "Spherical", "Universal", "Prismatic", "Fixed", "Orientation",
           "CustomConstraint", "perpendicular_pair"]


def perpendicular_pair(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors f, g with (f, g, axis/|axis|) right-handed orthonormal."""
    h = axis / np.linalg.norm(axis)
    trial = np.eye(3)[int(np.argmin(np.abs(h)))]
    f = np.cross(h, trial)
    f /= np.linalg.norm(f)
    g = np.cross(h, f)
    return f, g


def _unit(v, what: str) -> np.ndarray:
    v = as_vector(v, 3, what)
    nv = np.linalg.norm(v)
    if nv < 1e-12:
        raise ModelError(f"{what} must be a non-zero vector")
    return v / nv


@dataclass(frozen=True)
class Joint:
    """Base class: a joint between ``body_i`` (None = ground) and ``body_j``."""

    name: str
    body_i: str | None
    body_j: str

    n_rows = 0
    kind = "joint"

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ModelError(f"joint name must be a non-empty string, got {self.name!r}")
        for which in ("body_i", "body_j"):
            b = getattr(self, which)
            if b is not None and (not isinstance(b, str) or not b):
                raise ModelError(f"joint {self.name!r}: {which} must be a body name (str) or None "
                                 f"for the ground, got {b!r}")
        if self.body_j is None:
            raise ModelError(f"joint {self.name!r}: body_j must be a body (the ground may only be body_i)")
        if self.body_i == self.body_j:
            raise ModelError(f"joint {self.name!r}: connects body {self.body_j!r} to itself")

    def rows(self, kin, t):  # pragma: no cover - abstract
        raise NotImplementedError


def _dot(a, b):
    import casadi as cs
    return cs.dot(a, b)


def _rotation_matrix_frame(F, name):
    try:
        F = np.array(F, dtype=float)
    except (TypeError, ValueError):
        raise ModelError(f"joint {name!r}: frame_j must be a numeric 3x3 rotation matrix") from None
    if F.shape != (3, 3) or not np.all(np.isfinite(F)):
        raise ModelError(f"joint {name!r}: frame_j must be a finite 3x3 rotation matrix")
    if not np.allclose(F.T @ F, np.eye(3), atol=1e-8) or np.linalg.det(F) < 0:
        raise ModelError(f"joint {name!r}: frame_j must be a 3x3 rotation matrix (orthonormal, det +1)")
    F.setflags(write=False)
    return F


def _orientation_rows(kin, body_i, body_j, frame_j):
    """x_i . y_j = y_i . z_j = z_i . x_j = 0, with frame_j holding body i's axes in body j's
    frame at assembly: locks the relative orientation (locally)."""
    E = np.eye(3)
    xi, yi, zi = (kin.vector(body_i, E[:, k]) for k in range(3))
    xj, yj, zj = (kin.vector(body_j, frame_j[:, k]) for k in range(3))
    return [_dot(xi, yj), _dot(yi, zj), _dot(zi, xj)]


@dataclass(frozen=True)
class Spherical(Joint):
    """Ball joint: point_i of body i coincides with point_j of body j (3 rows)."""

    point_i: np.ndarray = None
    point_j: np.ndarray = None
    n_rows = 3
    kind = "spherical"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "point_i", as_vector(self.point_i, 3, f"joint {self.name!r}: point_i"))
        object.__setattr__(self, "point_j", as_vector(self.point_j, 3, f"joint {self.name!r}: point_j"))

    def rows(self, kin, t):
        d = kin.point(self.body_i, self.point_i) - kin.point(self.body_j, self.point_j)
        return [d[0], d[1], d[2]]


@dataclass(frozen=True)
class Revolute(Spherical):
    """Hinge: a spherical joint plus axis_j kept parallel to axis_i (5 rows).

    ``axis_i``/``axis_j`` are the joint axis in the frames of body i and j.  The
    positive sense of rotation (and of a torque actuator) is about axis_i.
    """

    axis_i: np.ndarray = None
    axis_j: np.ndarray = None
    n_rows = 5
    kind = "revolute"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "axis_i", _unit(self.axis_i, f"joint {self.name!r}: axis_i"))
        object.__setattr__(self, "axis_j", _unit(self.axis_j, f"joint {self.name!r}: axis_j"))

    def rows(self, kin, t):
        f, g = perpendicular_pair(self.axis_i)
        hj = kin.vector(self.body_j, self.axis_j)
        return super().rows(kin, t) + [_dot(kin.vector(self.body_i, f), hj),
                                       _dot(kin.vector(self.body_i, g), hj)]


@dataclass(frozen=True)
class Universal(Spherical):
    """Cardan joint: spherical plus axis_i (in i) perpendicular to axis_j (in j): 4 rows."""

    axis_i: np.ndarray = None
    axis_j: np.ndarray = None
    n_rows = 4
    kind = "universal"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "axis_i", _unit(self.axis_i, f"joint {self.name!r}: axis_i"))
        object.__setattr__(self, "axis_j", _unit(self.axis_j, f"joint {self.name!r}: axis_j"))

    def rows(self, kin, t):
        return super().rows(kin, t) + [_dot(kin.vector(self.body_i, self.axis_i),
                                            kin.vector(self.body_j, self.axis_j))]


@dataclass(frozen=True)
class Prismatic(Joint):
    """Slider along axis_i: 5 rows (axes parallel, point_j on the line, no relative spin).

    ``axis_i``/``axis_j``: slide axis in the frames of i and j; ``ref_j``: a vector of
    body j that is perpendicular to the axis and locks the spin about it (it is kept
    perpendicular to the second vector of ``perpendicular_pair(axis_i)``).
    The slide coordinate is (P_j - P_i) . axis; a force actuator pushes body j along +axis.
    """

    point_i: np.ndarray = None
    point_j: np.ndarray = None
    axis_i: np.ndarray = None
    axis_j: np.ndarray = None
    ref_j: np.ndarray = None
    n_rows = 5
    kind = "prismatic"

    def __post_init__(self):
        super().__post_init__()
        for f in ("point_i", "point_j"):
            object.__setattr__(self, f, as_vector(getattr(self, f), 3, f"joint {self.name!r}: {f}"))
        for f in ("axis_i", "axis_j", "ref_j"):
            object.__setattr__(self, f, _unit(getattr(self, f), f"joint {self.name!r}: {f}"))

    def rows(self, kin, t):
        f, g = perpendicular_pair(self.axis_i)
        fi, gi = kin.vector(self.body_i, f), kin.vector(self.body_i, g)
        hj = kin.vector(self.body_j, self.axis_j)
        d = kin.point(self.body_j, self.point_j) - kin.point(self.body_i, self.point_i)
        return [_dot(fi, hj), _dot(gi, hj), _dot(fi, d), _dot(gi, d),
                _dot(gi, kin.vector(self.body_j, self.ref_j))]


@dataclass(frozen=True)
class Fixed(Spherical):
    """Weld: spherical plus relative orientation locked (6 rows).

    ``frame_j`` (3x3) holds, as columns, body i's frame axes expressed in body j's
    frame at assembly; rows keep x_i . y_j = y_i . z_j = z_i . x_j = 0.
    """

    frame_j: np.ndarray = None
    n_rows = 6
    kind = "fixed"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "frame_j", _rotation_matrix_frame(self.frame_j, self.name))

    def rows(self, kin, t):
        return super().rows(kin, t) + _orientation_rows(kin, self.body_i, self.body_j, self.frame_j)


@dataclass(frozen=True)
class Orientation(Joint):
    """Orientation lock without a point: body j keeps its orientation relative to body i
    (3 rows, the rotational rows of :class:`Fixed`).  ``frame_j`` as in :class:`Fixed`."""

    frame_j: np.ndarray = None
    n_rows = 3
    kind = "orientation"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "frame_j", _rotation_matrix_frame(self.frame_j, self.name))

    def rows(self, kin, t):
        return _orientation_rows(kin, self.body_i, self.body_j, self.frame_j)


@dataclass(frozen=True)
class CustomConstraint:
    """User-defined holonomic constraint rows Phi_c(q, t) = 0, scleronomic or rheonomic.

    Parameters
    ----------
    name : str
        Name used in messages.
    function : callable
        ``function(kin, t) -> list or casadi.SX`` of ``n_rows`` CasADi expressions.
        ``kin.point``/``kin.vector``/``kin.coordinates(body)`` give the body
        kinematics as CasADi expressions; ``t`` is the time symbol (s).
    n_rows : int
        Number of rows.
    """

    name: str
    function: Callable
    n_rows: int
    kind = "custom"

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ModelError(f"constraint name must be a non-empty string, got {self.name!r}")
        if not callable(self.function):
            raise ModelError(f"constraint {self.name!r}: function must be callable")
        k = self.n_rows
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or int(k) <= 0:
            raise ModelError(f"constraint {self.name!r}: n_rows must be a positive integer, got {k!r}")
        object.__setattr__(self, "n_rows", int(k))

    def rows(self, kin, t):
        import casadi as cs
        out = self.function(kin, t)
        if isinstance(out, (list, tuple)):
            out = cs.vertcat(*out)
        out = cs.SX(out)
        if out.numel() != self.n_rows:
            raise ModelError(f"constraint {self.name!r}: function returned {out.numel()} rows, "
                             f"declared n_rows={self.n_rows}")
        return [out[k] for k in range(self.n_rows)]
