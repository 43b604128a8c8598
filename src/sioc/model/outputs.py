"""Tracked outputs y(q): positions of body points, frame poses, joint coordinates.

Every output is an :class:`Output` with a ``size`` and ``rows(kin)`` returning that many
CasADi expressions of the coordinates; the model stacks them in the order added (y of
eq 1), and their Jacobians follow by automatic differentiation.

* :class:`PointOutput` - the global position of a point fixed in a body (m).
* :class:`FrameOutput` - the pose of a frame fixed in a body: the global position of its
  origin (m) and its orientation error relative to a reference orientation, taken from
  the relative Euler parameters e_r = e_ref^* (x) e_frame = (w, v):
  ``2 w v = sin(theta) a`` (rad for small errors), with a the unit axis and theta the
  angle of the rotation from the reference to the frame, in the reference axes.  It is
  zero when the frame has the reference orientation, has the rotation vector's Jacobian
  there, and is even in e (e and -e give the same value).  A constant-orientation pose
  is tracked by the reference (p(t), 0, 0, 0).
* :class:`JointOutput` - the coordinate of a revolute (rad) or prismatic (m) joint,
  zero at the model's q0, for joint-space references.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelError
from . import quaternion as quat
from .bodies import as_vector

__all__ = ["Output", "PointOutput", "FrameOutput", "JointOutput", "joint_coordinate"]


class Output:
    """Base class of outputs (``name``, ``size``, ``rows(kin)``).

    :meth:`bind` is called by :meth:`sioc.model.Model.add_output`: it validates the
    output against the model and returns the output to store (with any model data it
    needs resolved).  ``body`` and ``point`` name a point of a body the output follows
    (used for drawing).
    """

    name: str
    body: str | None
    point: np.ndarray

    @property
    def size(self) -> int:  # pragma: no cover - abstract
        raise NotImplementedError

    def rows(self, kin):  # pragma: no cover - abstract
        raise NotImplementedError

    def bind(self, model) -> "Output":
        model._check_body(self.body, f"output {self.name!r}", allow_ground=False)
        return self


@dataclass(frozen=True)
class PointOutput(Output):
    """Global position (m) of ``point`` (body frame) of ``body``; optional component subset.

    ``components`` selects global axes, e.g. ``(0, 1)`` for X and Y of a planar arm.
    Several outputs stack in the order they are added to the model.
    """

    name: str
    body: str
    point: np.ndarray
    components: tuple[int, ...] = (0, 1, 2)

    def __post_init__(self):
        object.__setattr__(self, "point", as_vector(self.point, 3, f"output {self.name!r}: point"))
        try:
            comps = tuple(int(c) for c in self.components)
        except (TypeError, ValueError):
            raise ModelError(f"output {self.name!r}: components must be distinct values in (0, 1, 2), "
                             f"got {self.components!r}") from None
        if not comps or any(c not in (0, 1, 2) for c in comps) or len(set(comps)) != len(comps):
            raise ModelError(f"output {self.name!r}: components must be distinct values in (0, 1, 2), "
                             f"got {self.components!r}")
        object.__setattr__(self, "components", comps)

    @property
    def size(self) -> int:
        return len(self.components)

    def rows(self, kin):
        p = kin.point(self.body, self.point)
        return [p[c] for c in self.components]


def _qmul(a, b):
    """Hamilton product a (x) b of two 4-vectors (CasADi or NumPy), scalar first."""
    import casadi as cs
    return cs.vertcat(a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                      a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                      a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                      a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0])


def _rotation(R, what):
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.allclose(R.T @ R, np.eye(3), atol=1e-9) \
            or np.linalg.det(R) < 0:
        raise ModelError(f"{what} must be a 3x3 rotation matrix")
    return R


@dataclass(frozen=True)
class FrameOutput(Output):
    """Pose of a frame fixed in ``body``: position (3 rows, m) then orientation error (3 rows).

    Parameters
    ----------
    name : str
    body : str
    point : array_like (3,)
        Frame origin in the body frame (m).
    rotation : array_like (3, 3)
        Frame axes (columns) in the body frame (default: the body axes).
    reference : array_like (3, 3) or (4,), optional
        Reference orientation of the frame (a global rotation matrix or Euler parameters);
        default: the frame's orientation at the model's q0 (set by :meth:`bind`).
    parts : {"pose", "position", "orientation"}
        Which rows: all six (default), the position only, or the orientation only.

    The orientation rows are ``2 w v`` of e_r = e_ref^* (x) e_frame = (w, v), i.e.
    ``sin(theta) a`` in the reference axes (see the module docstring); the map is
    one-to-one for |theta| < pi/2.
    """

    name: str
    body: str
    point: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    reference: np.ndarray | None = None
    parts: str = "pose"

    def __post_init__(self):
        object.__setattr__(self, "point", as_vector(self.point, 3, f"output {self.name!r}: point"))
        object.__setattr__(self, "rotation", _rotation(self.rotation, f"output {self.name!r}: rotation"))
        if self.parts not in ("pose", "position", "orientation"):
            raise ModelError(f"output {self.name!r}: parts must be 'pose', 'position' or 'orientation', "
                             f"got {self.parts!r}")
        if self.reference is not None:
            ref = np.asarray(self.reference, dtype=float)
            if ref.shape == (3, 3):
                ref = quat.from_rotation_matrix(_rotation(ref, f"output {self.name!r}: reference"))
            ref = as_vector(ref, 4, f"output {self.name!r}: reference")
            if abs(np.linalg.norm(ref) - 1) > 1e-9:
                raise ModelError(f"output {self.name!r}: reference Euler parameters must have unit norm")
            object.__setattr__(self, "reference", ref)

    @property
    def size(self) -> int:
        return 6 if self.parts == "pose" else 3

    def bind(self, model) -> "FrameOutput":
        super().bind(model)
        if self.reference is not None:
            return self
        b = model.body(self.body)
        e = b.euler_parameters / np.linalg.norm(b.euler_parameters)
        R = quat.rotation_matrix(e) @ self.rotation
        return FrameOutput(self.name, self.body, self.point, self.rotation, R, self.parts)

    def frame_parameters(self, kin):
        """Euler parameters of the frame (4x1 CasADi): e_body (x) e_rotation."""
        _, e = kin.coordinates(self.body)
        import casadi as cs
        return _qmul(e, cs.DM(quat.from_rotation_matrix(self.rotation)))

    def rows(self, kin):
        import casadi as cs
        if self.reference is None:
            raise ModelError(f"output {self.name!r}: no reference orientation (add it to a model first)")
        out = []
        if self.parts in ("pose", "position"):
            p = kin.point(self.body, self.point)
            out += [p[0], p[1], p[2]]
        if self.parts in ("pose", "orientation"):
            r = self.reference
            er = _qmul(cs.DM([r[0], -r[1], -r[2], -r[3]]), self.frame_parameters(kin))
            out += [2 * er[0] * er[1], 2 * er[0] * er[2], 2 * er[0] * er[3]]
        return out


def joint_coordinate(model, joint_name: str, kin):
    """The coordinate of a revolute (rad) or prismatic (m) joint as a CasADi expression.

    Zero at the model's q0.  Revolute: the angle theta of the relative rotation
    A_i^T A_j = Rot(axis_i, theta) A_i0^T A_j0, theta = atan2(g . R f, f . R f) with
    (f, g, axis_i) orthonormal (even in the Euler parameters; branch cut at +-pi).
    Prismatic: (P_j - P_i) . a with a the global slide axis (the sense of a JointTorque).
    """
    import casadi as cs
    from .joints import perpendicular_pair
    j = model.joint(joint_name)
    if j.kind == "prismatic":
        d = kin.point(j.body_j, j.point_j) - kin.point(j.body_i, j.point_i)
        return cs.dot(d, kin.vector(j.body_i, j.axis_i))
    if j.kind != "revolute":
        raise ModelError(f"joint {joint_name!r} is {j.kind}; a coordinate needs revolute or prismatic")

    def pose0(body):
        if body is None:
            return np.eye(3)
        b = model.body(body)
        return quat.rotation_matrix(b.euler_parameters / np.linalg.norm(b.euler_parameters))
    C = pose0(j.body_i).T @ pose0(j.body_j)
    f, g = perpendicular_pair(j.axis_i)
    Af = kin.vector(j.body_j, C.T @ f)                 # A_j C^T f, global
    fi, gi = kin.vector(j.body_i, f), kin.vector(j.body_i, g)
    return cs.atan2(cs.dot(gi, Af), cs.dot(fi, Af))


@dataclass(frozen=True)
class JointOutput(Output):
    """Coordinate of a revolute (rad) or prismatic (m) joint, zero at the model's q0
    (:func:`joint_coordinate`; positive in the sense of its JointTorque).

    ``offset`` (rad or m) is added: with offset = the file's joint value at q0 the output
    is the joint position of a URDF / MJCF file.  ``body``/``point`` are resolved by
    :meth:`bind` (the joint's child body and point).
    """

    name: str
    joint: str
    offset: float = 0.0
    body: str | None = None
    point: np.ndarray | None = None

    def __post_init__(self):
        off = float(self.offset)
        if not np.isfinite(off):
            raise ModelError(f"output {self.name!r}: offset must be finite")
        object.__setattr__(self, "offset", off)

    @property
    def size(self) -> int:
        return 1

    def bind(self, model) -> "JointOutput":
        try:
            j = model.joint(self.joint)
        except ModelError as exc:
            raise ModelError(f"output {self.name!r}: {exc}") from None
        if j.kind not in ("revolute", "prismatic"):
            raise ModelError(f"output {self.name!r}: joint {self.joint!r} is {j.kind}; "
                             "a JointOutput needs a revolute or prismatic joint")
        return JointOutput(self.name, self.joint, self.offset, j.body_j, np.asarray(j.point_j, float))

    def rows(self, kin):
        return [joint_coordinate(kin.model, self.joint, kin) + self.offset]
