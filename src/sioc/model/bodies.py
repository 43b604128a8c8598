"""Rigid bodies: mass, centroidal inertia in body axes, initial pose.

A :class:`RigidBody` is an immutable value: its arrays are private read-only
copies of what the caller passed, so a model snapshot (:meth:`Model.freeze`) can
share bodies with the builder it came from.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelError

__all__ = ["RigidBody", "as_vector", "as_number", "TRIANGLE_RTOL"]

#: Relative tolerance of the triangle inequality of the principal moments of inertia,
#: I1 + I2 >= I3 (1 - TRIANGLE_RTOL) for every permutation.  A flat plate sits exactly
#: on the boundary (I3 = I1 + I2); 1e-6 accepts such data rounded to single precision
#: (7 significant digits) and rejects anything physically impossible by more than that.
TRIANGLE_RTOL = 1e-6


def as_vector(value, size: int, what: str) -> np.ndarray:
    """A private, read-only, finite float copy of ``value`` with shape (size,), or ModelError."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ModelError(f"{what} must be {size} numbers, got {value!r}") from None
    if arr.shape != (size,):
        raise ModelError(f"{what} must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{what} must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def as_number(value, what: str, *, positive: bool = False, nonnegative: bool = False) -> float:
    """A finite float from ``value`` (optionally > 0 or >= 0), or ModelError naming ``what``."""
    if isinstance(value, (str, bytes)):
        raise ModelError(f"{what} must be a finite number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ModelError(f"{what} must be a finite number, got {value!r}") from None
    if not np.isfinite(x) or (positive and x <= 0) or (nonnegative and x < 0):
        req = "a positive finite number" if positive else ("a finite number >= 0" if nonnegative
                                                            else "a finite number")
        raise ModelError(f"{what} must be {req}, got {value!r}")
    return x


@dataclass(frozen=True)
class RigidBody:
    """A rigid body with 7 coordinates: centroid position r (m) and Euler parameters e.

    Parameters
    ----------
    name : str
        Unique name of the body.
    mass : float
        Mass in kg, > 0.
    inertia : array_like, shape (3, 3) or (3,)
        Inertia tensor about the centroid in body axes (kg m^2), symmetric positive
        definite; a vector is read as the diagonal.
    position : array_like, shape (3,)
        Initial global position of the centroid (m).
    euler_parameters : array_like, shape (4,)
        Initial Euler parameters (e0, e1, e2, e3) of the body frame; they may be
        rounded (the model projects them onto |e| = 1 with the other constraints).
    """

    name: str
    mass: float
    inertia: np.ndarray
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    euler_parameters: np.ndarray = field(default_factory=lambda: np.array([1.0, 0, 0, 0]))

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name or self.name == "ground":
            raise ModelError(f"body name must be a non-empty string other than 'ground', got {self.name!r}")
        mass = as_number(self.mass, f"body {self.name!r}: mass", positive=True)
        try:
            J = np.array(self.inertia, dtype=float)
        except (TypeError, ValueError):
            raise ModelError(f"body {self.name!r}: inertia must be a numeric (3, 3) matrix") from None
        if J.shape == (3,):
            J = np.diag(J)
        if J.shape != (3, 3):
            raise ModelError(f"body {self.name!r}: inertia must have shape (3, 3) or (3,), got {J.shape}")
        if not np.all(np.isfinite(J)):
            raise ModelError(f"body {self.name!r}: inertia must be finite")
        if not np.allclose(J, J.T, rtol=1e-12, atol=1e-14 * max(1.0, np.abs(J).max())):
            raise ModelError(f"body {self.name!r}: inertia must be symmetric")
        eig = np.linalg.eigvalsh(J)
        if eig.min() <= 0:
            raise ModelError(f"body {self.name!r}: inertia must be positive definite "
                             f"(eigenvalues {eig.tolist()})")
        # principal moments of a real mass distribution: I1 + I2 >= I3 (eig is ascending,
        # so the binding permutation is the two smallest against the largest)
        if eig[0] + eig[1] < eig[2] * (1.0 - TRIANGLE_RTOL):
            raise ModelError(f"body {self.name!r}: inertia is physically impossible: principal moments "
                             f"{eig.tolist()} break the triangle inequality I1 + I2 >= I3 "
                             f"({eig[0]:.6g} + {eig[1]:.6g} < {eig[2]:.6g}; relative tolerance "
                             f"{TRIANGLE_RTOL:g})")
        pos = as_vector(self.position, 3, f"body {self.name!r}: position")
        e = as_vector(self.euler_parameters, 4, f"body {self.name!r}: euler_parameters")
        if np.linalg.norm(e) < 0.5:
            raise ModelError(f"body {self.name!r}: euler_parameters {e.tolist()} are far from unit norm")
        J.setflags(write=False); pos.setflags(write=False); e.setflags(write=False)
        object.__setattr__(self, "mass", mass)
        object.__setattr__(self, "inertia", J)
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "euler_parameters", e)

    @staticmethod
    def cylinder(name: str, mass: float, length: float, radius: float, position, euler_parameters):
        """Homogeneous solid cylinder (bar) whose long axis is the local z axis.

        ``mass`` in kg, ``length`` and ``radius`` in m, both > 0.
        """
        mass = as_number(mass, f"body {name!r}: mass", positive=True)
        length = as_number(length, f"body {name!r}: cylinder length", positive=True)
        radius = as_number(radius, f"body {name!r}: cylinder radius", positive=True)
        It = mass * (3 * radius ** 2 + length ** 2) / 12.0
        Ia = mass * radius ** 2 / 2.0
        return RigidBody(name, mass, np.diag([It, It, Ia]), position, euler_parameters)
