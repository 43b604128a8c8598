"""Forces: actuators and disturbances (columns of A(q) and W(q)), point forces, damping.

Sign conventions
----------------
* :class:`JointTorque` on a revolute joint between body i and body j applies the
  torque ``+u * a`` to body j and ``-u * a`` to body i, where ``a`` is the joint
  axis (global direction of ``axis_i``).  This is a *relative* joint motor.  On a
  prismatic joint it applies the force ``+u * a`` to body j and ``-u * a`` to body i
  along the slide axis.
* :class:`BodyTorque` applies ``+u * a`` to ``body`` and ``-u * a`` to
  ``reaction_body`` (None = the ground), with ``a`` fixed in the reaction body's
  frame.  With the ground as reaction this is an *absolute* torque.
* Generalized force of a global torque ``tau`` on a body: ``Q_e = 2 L(e)^T tau``;
  of a global force ``F`` at body point ``s``: ``Q_r = F``, ``Q_e = 2 L(e)^T ((A s) x F)``.

Each actuator contributes one column of A(q) (eq 1); each disturbance one column
of W(q) (eq 56), built the same way.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import ModelError
from .bodies import as_number, as_vector

__all__ = ["JointTorque", "BodyTorque", "PointForce", "JointDamping", "Generalized"]


@dataclass(frozen=True)
class Generalized:
    """Base of one-input generalized forces (actuators / disturbances)."""

    name: str

    def column(self, kin, model):  # pragma: no cover - abstract
        """Generalized force (n,) produced by a unit input, as a CasADi expression."""
        raise NotImplementedError


@dataclass(frozen=True)
class JointTorque(Generalized):
    """Motor of a revolute joint (torque, N m) or prismatic joint (force, N)."""

    joint: str = ""

    def column(self, kin, model):
        j = model.joint(self.joint)
        if j.kind == "revolute":
            a = kin.vector(j.body_i, j.axis_i)
            return kin.torque_column(j.body_j, a) - kin.torque_column(j.body_i, a)
        if j.kind == "prismatic":
            a = kin.vector(j.body_i, j.axis_i)
            return kin.force_column(j.body_j, j.point_j, a) - kin.force_column(j.body_i, j.point_i, a)
        raise ModelError(f"actuator {self.name!r}: joint {self.joint!r} is {j.kind}; "
                         "JointTorque needs a revolute or prismatic joint")


@dataclass(frozen=True)
class BodyTorque(Generalized):
    """Torque about ``axis`` (fixed in the reaction body's frame) on ``body``."""

    body: str = ""
    axis: np.ndarray = None
    reaction_body: str | None = None

    def __post_init__(self):
        a = as_vector(self.axis, 3, f"torque {self.name!r}: axis")
        if np.linalg.norm(a) < 1e-12:
            raise ModelError(f"torque {self.name!r}: axis must be non-zero")
        object.__setattr__(self, "axis", a / np.linalg.norm(a))

    def column(self, kin, model):
        model.body_index(self.body)
        a = kin.vector(self.reaction_body, self.axis)
        return kin.torque_column(self.body, a) - kin.torque_column(self.reaction_body, a)


@dataclass(frozen=True)
class PointForce:
    """External force (N, global axes) at a point (m, body frame) of a body.

    ``force`` is a constant (3,) vector or a callable ``force(t) -> (3,)``; it is
    evaluated by the integrator at the midpoint time of every step.
    """

    name: str
    body: str
    point: np.ndarray
    force: object

    def __post_init__(self):
        object.__setattr__(self, "point", as_vector(self.point, 3, f"force {self.name!r}: point"))
        if not callable(self.force):
            object.__setattr__(self, "force", as_vector(self.force, 3, f"force {self.name!r}: force"))

    def value(self, t: float) -> np.ndarray:
        if callable(self.force):
            f = np.asarray(self.force(t), dtype=float)
            if f.shape != (3,) or not np.all(np.isfinite(f)):
                raise ModelError(f"force {self.name!r}: force(t) must return 3 finite numbers, got {f!r}")
            return f
        return self.force


@dataclass(frozen=True)
class JointDamping:
    """Viscous damping torque ``-c * omega_rel`` about a revolute joint axis (N m s/rad).

    A velocity-dependent force: with it the scheme is no longer symplectic (the
    theorem of paper section III.B assumes no velocity term in the external forces).
    """

    name: str
    joint: str
    coefficient: float

    def __post_init__(self):
        c = as_number(self.coefficient, f"damping {self.name!r}: coefficient (finite and >= 0)",
                      nonnegative=True)
        object.__setattr__(self, "coefficient", c)

    def generalized_force(self, kin, model, v):
        import casadi as cs
        j = model.joint(self.joint)
        if j.kind != "revolute":
            raise ModelError(f"damping {self.name!r}: joint {self.joint!r} is not revolute")
        a = kin.vector(j.body_i, j.axis_i)
        col = kin.torque_column(j.body_j, a) - kin.torque_column(j.body_i, a)
        # relative angular rate about the axis = col^T v (virtual power of a unit torque)
        rate = cs.dot(col, v)
        return -self.coefficient * rate * col


Callable  # re-exported for type checkers
