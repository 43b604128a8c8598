"""What model files add to a :class:`~sioc.model.Model`: named frames, joint limits, input
bounds, and the helpers both importers share (composite inertia of welded links, joint
coordinates for coupling constraints).

An imported model carries these plain attributes besides the usual model data:

``frames`` : dict[str, Frame]
    One frame per URDF link / MJCF body (merged ones included), by name.
``joint_limits`` : dict[str, JointLimits]
    Position, velocity and effort limits per movable joint (sioc joint name).
``input_bounds`` : tuple of two ndarray (m,)
    Default actuator bounds (u_min, u_max) in N m or N (+-inf: unbounded), for
    ``u_min`` / ``u_max`` of the controllers.
``ctrl_scale`` : ndarray (m,)  (MJCF only)
    MuJoCo ``ctrl = u / ctrl_scale`` (|gear| * gain of each motor).
``joint_names`` : dict[str, str]
    File joint name -> sioc joint name (they differ only where a joint has the name of
    a link: the joint is then ``<name>_joint``).
``source`` : str
    The file the model was read from.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ModelError, ModelFileError
from .outputs import PointOutput, joint_coordinate

__all__ = ["Frame", "JointLimits", "ModelFileError", "composite_inertia", "joint_coordinate"]


@dataclass(frozen=True)
class Frame:
    """A frame fixed in a body (a URDF link or MJCF body, merged or not).

    Attributes
    ----------
    name : str
        Link / body name in the file.
    body : str or None
        The sioc body carrying the frame (None: the ground).
    position : ndarray (3,)
        Origin of the frame in the body frame (m), measured from the body centroid
        (for the ground: global coordinates).
    rotation : ndarray (3, 3)
        The frame's axes (columns) in the body frame.
    """

    name: str
    body: str | None
    position: np.ndarray
    rotation: np.ndarray

    def point_output(self, name: str | None = None, components=(0, 1, 2), offset=(0.0, 0.0, 0.0)) -> PointOutput:
        """A :class:`PointOutput` tracking the frame origin (plus ``offset``, in frame axes, m)."""
        if self.body is None:
            raise ModelError(f"frame {self.name!r} is fixed to the ground; it cannot be an output")
        p = self.position + self.rotation @ np.asarray(offset, float)
        return PointOutput(name or self.name, self.body, p, components)


@dataclass(frozen=True)
class JointLimits:
    """Limits of one movable joint as given in the file (rad or m; rad/s or m/s; N m or N).

    ``lower``/``upper``/``velocity``/``effort`` are +-inf where the file gives none.
    ``damping`` (N m s/rad or N s/m) and ``friction`` (N m or N) are the file's values.
    """

    joint: str
    kind: str
    lower: float = -math.inf
    upper: float = math.inf
    velocity: float = math.inf
    effort: float = math.inf
    damping: float = 0.0
    friction: float = 0.0


def composite_inertia(parts, what: str):
    """Mass, centroid and inertia of rigidly joined parts.

    Parameters
    ----------
    parts : iterable of (mass, centroid (3,), inertia (3, 3))
        Each part's mass (kg), global centroid (m) and centroidal inertia in global axes (kg m^2).
    what : str
        Name for messages.

    Returns
    -------
    mass : float
    centroid : ndarray (3,)
    inertia : ndarray (3, 3)
        About the composite centroid, global axes (parallel-axis theorem).
    """
    parts = [(float(m), np.asarray(c, float), np.asarray(J, float)) for m, c, J in parts if m > 0]
    mass = sum(p[0] for p in parts)
    if mass <= 0:
        raise ModelFileError(f"{what}: no mass")
    c = sum(m * r for m, r, _ in parts) / mass
    J = np.zeros((3, 3))
    for m, r, Jp in parts:
        d = r - c
        J += Jp + m * (d @ d * np.eye(3) - np.outer(d, d))
    return mass, c, 0.5 * (J + J.T)
