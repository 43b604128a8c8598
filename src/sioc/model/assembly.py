"""The multibody model: bodies, joints, forces, outputs, and its symbolic kinematics.

Coordinates: body ``b`` (in the order added) owns ``q[7b:7b+3]`` (centroid
position r, m) and ``q[7b+3:7b+7]`` (Euler parameters e).  n = 7 * bodies.
Constraint rows, in order: one Euler-parameter normalization ``e.e - 1`` per
body, then the rows of each joint and custom constraint in the order added.

Builder and snapshot
--------------------
A :class:`Model` is a builder: ``add_body``, ``revolute``, ... grow it.
:meth:`Model.freeze` returns an immutable snapshot (``frozen`` is True): every
mutator of the snapshot raises :class:`~sioc.errors.ModelError`, its item lists
refuse changes, and changing the builder afterwards does not change the
snapshot.  :func:`sioc.compiled.compile_model` compiles such a snapshot, so
everything compiled (CasADi functions, sizes, the C library built lazily later)
describes one fixed model.  The items (bodies, joints, forces, outputs) are
immutable values with private read-only arrays, so the snapshot shares them with
the builder; only the containers are copied.  (A :class:`CustomConstraint` or
:class:`PointForce` callable is shared as given: it must not change its behaviour.)
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..errors import ModelError
from . import quaternion as quat
from .bodies import RigidBody, as_vector
from .forces import BodyTorque, Generalized, JointDamping, JointTorque, PointForce
from .joints import (CustomConstraint, Fixed, Joint, Orientation, Prismatic, Revolute, Spherical,
                     Universal, perpendicular_pair)
from .outputs import Output, PointOutput

__all__ = ["Model", "Kinematics", "ConstraintRow"]

_ITEM_LISTS = ("bodies", "joints", "constraints", "actuators", "disturbances", "point_forces",
               "dampings", "outputs")


class _FrozenList(list):
    """A list of a frozen model: reads like a list, every mutation raises ModelError."""

    def __init__(self, items, model_name: str, what: str):
        super().__init__(items)
        self._args = (model_name, what)
        self._what = f"{what} of the frozen model {model_name!r}"

    def __reduce__(self):
        return (_FrozenList, (list(self),) + self._args)

    def _refuse(self, *args, **kwargs):
        raise ModelError(f"the {self._what} cannot be changed; change the builder Model and "
                         "compile it again")

    append = extend = insert = remove = pop = clear = sort = reverse = _refuse
    __setitem__ = __delitem__ = __iadd__ = __imul__ = _refuse


def _mutator(method):
    """Decorate a Model method that changes the model: refused on a frozen snapshot."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        if self.frozen:
            raise ModelError(f"model {self.name!r} is frozen (compiled); {method.__name__}() is not "
                             "allowed: change the builder Model and compile it again")
        return method(self, *args, **kwargs)
    return wrapper


@dataclass(frozen=True)
class ConstraintRow:
    """Where a row of Phi comes from (for messages)."""

    owner: str   # joint / constraint / body name
    kind: str    # 'normalization', 'revolute', ...
    index: int   # row within its owner


class Kinematics:
    """Symbolic kinematics of a model at coordinates ``q`` (CasADi SX column, n x 1)."""

    def __init__(self, model: "Model", q):
        import casadi as cs
        self._cs = cs
        self.model = model
        self.q = q
        self._cache = {}

    def coordinates(self, body):
        """(r, e) of ``body`` as CasADi expressions (3x1, 4x1)."""
        b = self.model.body_index(body)
        return self.q[7 * b:7 * b + 3], self.q[7 * b + 3:7 * b + 7]

    def rotation(self, body):
        if body is None:
            return None
        if body not in self._cache:
            _, e = self.coordinates(body)
            self._cache[body] = quat.rotation_matrix(e)
        return self._cache[body]

    def point(self, body, s):
        """Global position of body-frame point ``s`` (ground: s is global)."""
        cs = self._cs
        s = cs.DM(np.asarray(s, dtype=float))
        if body is None:
            return cs.SX(s)
        r, _ = self.coordinates(body)
        return r + cs.mtimes(self.rotation(body), s)

    def vector(self, body, a):
        """Global direction of body-frame vector ``a`` (ground: a is global)."""
        cs = self._cs
        a = cs.DM(np.asarray(a, dtype=float))
        if body is None:
            return cs.SX(a)
        return cs.mtimes(self.rotation(body), a)

    def torque_column(self, body, tau):
        """Generalized force (n x 1) of the global torque ``tau`` acting on ``body``."""
        cs = self._cs
        col = cs.SX.zeros(self.model.n, 1)
        if body is None:
            return col
        b = self.model.body_index(body)
        _, e = self.coordinates(body)
        col[7 * b + 3:7 * b + 7] = 2 * cs.mtimes(quat.L_matrix(e).T, tau)
        return col

    def force_column(self, body, s, F):
        """Generalized force (n x 1) of the global force ``F`` at body point ``s``."""
        cs = self._cs
        col = cs.SX.zeros(self.model.n, 1)
        if body is None:
            return col
        b = self.model.body_index(body)
        _, e = self.coordinates(body)
        arm = cs.mtimes(self.rotation(body), cs.DM(np.asarray(s, dtype=float)))
        col[7 * b:7 * b + 3] = F
        col[7 * b + 3:7 * b + 7] = 2 * cs.mtimes(quat.L_matrix(e).T, cs.cross(arm, F))
        return col


class Model:
    """A multibody model under construction (plain data + validation).

    Parameters
    ----------
    name : str
        Name of the model (used for caches and reports).
    gravity : array_like, shape (3,)
        Uniform gravity acceleration (m/s^2), global axes.

    Examples
    --------
    >>> m = Model("pendulum", gravity=(0, -9.8, 0))
    >>> m.add_body(RigidBody.cylinder("bar", 1.0, 1.0, 0.01, (0.5, 0, 0), (0.5, 0.5, 0.5, 0.5)))
    'bar'
    >>> m.revolute("hinge", None, "bar", point=(0, 0, 0), axis=(0, 0, 1))
    'hinge'
    """

    def __init__(self, name: str = "model", gravity=(0.0, 0.0, -9.81)):
        self.name = str(name)
        self.gravity = as_vector(gravity, 3, "gravity")
        self.bodies: list[RigidBody] = []
        self.joints: list[Joint] = []
        self.constraints: list[CustomConstraint] = []
        self.actuators: list[Generalized] = []
        self.disturbances: list[Generalized] = []
        self.point_forces: list[PointForce] = []
        self.dampings: list[JointDamping] = []
        self.outputs: list[Output] = []
        self._names: set[str] = set()
        self._frozen = False

    # ---------------------------------------------------------------- snapshot
    @property
    def frozen(self) -> bool:
        """True for an immutable snapshot made by :meth:`freeze`."""
        return self.__dict__.get("_frozen", False)

    def __setattr__(self, key, value):
        if self.__dict__.get("_frozen", False):
            raise ModelError(f"model {self.name!r} is frozen (compiled); attribute {key!r} cannot be set")
        object.__setattr__(self, key, value)

    def __delattr__(self, key):
        if self.__dict__.get("_frozen", False):
            raise ModelError(f"model {self.name!r} is frozen (compiled); attribute {key!r} cannot be deleted")
        object.__delattr__(self, key)

    def freeze(self) -> "Model":
        """An immutable snapshot of this model (``self`` if it is already frozen).

        The snapshot has its own item lists (which refuse changes) and gravity
        array; the immutable items are shared.  Adding bodies, joints or
        constraints to ``self`` afterwards leaves the snapshot unchanged.

        Raises
        ------
        ModelError
            If the model is not complete enough to compile (see :meth:`validate`).
        """
        if self.frozen:
            return self
        self.validate()
        snap = object.__new__(type(self))
        d = dict(self.__dict__)
        for key in _ITEM_LISTS:
            d[key] = _FrozenList(d[key], self.name, key)
        g = np.array(self.gravity, dtype=float)
        g.setflags(write=False)
        d["gravity"] = g
        d["_names"] = frozenset(self._names)
        d["_frozen"] = True
        snap.__dict__.update(d)
        return snap

    def __copy__(self):
        if self.frozen:
            return self          # immutable: a copy is the snapshot itself
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        for key in _ITEM_LISTS:
            new.__dict__[key] = list(self.__dict__[key])
        new.__dict__["_names"] = set(self._names)
        return new

    def __deepcopy__(self, memo):
        return self.__copy__()   # the items are immutable values

    # ---------------------------------------------------------------- sizes
    @property
    def n(self) -> int:
        """Number of coordinates (7 per body)."""
        return 7 * len(self.bodies)

    @property
    def s(self) -> int:
        """Number of constraint rows (normalizations + joints + custom)."""
        return len(self.bodies) + sum(j.n_rows for j in self.joints) + sum(c.n_rows for c in self.constraints)

    @property
    def m(self) -> int:
        """Number of control inputs."""
        return len(self.actuators)

    @property
    def r(self) -> int:
        """Number of output coordinates."""
        return sum(o.size for o in self.outputs)

    @property
    def d(self) -> int:
        """Number of disturbance inputs."""
        return len(self.disturbances)

    # ---------------------------------------------------------------- lookup
    def body_index(self, name) -> int:
        for k, b in enumerate(self.bodies):
            if b.name == name:
                return k
        raise ModelError(f"unknown body {name!r}; bodies are {[b.name for b in self.bodies]}")

    def body(self, name) -> RigidBody:
        return self.bodies[self.body_index(name)]

    def joint(self, name) -> Joint:
        for j in self.joints:
            if j.name == name:
                return j
        raise ModelError(f"unknown joint {name!r}; joints are {[j.name for j in self.joints]}")

    @_mutator
    def _claim(self, name: str, what: str):
        if name in self._names:
            raise ModelError(f"{what} name {name!r} is already used in model {self.name!r}")
        self._names.add(name)

    def _check_body(self, name, what, allow_ground=True):
        if name is None and allow_ground:
            return
        if name is None:
            raise ModelError(f"{what}: needs a body, not the ground")
        try:
            self.body_index(name)
        except ModelError as exc:
            raise ModelError(f"{what}: {exc}") from None

    # ---------------------------------------------------------------- building
    @_mutator
    def add_body(self, body: RigidBody) -> str:
        if not isinstance(body, RigidBody):
            raise ModelError(f"add_body expects a RigidBody, got {type(body).__name__}")
        self._claim(body.name, "body")
        self.bodies.append(body)
        return body.name

    @_mutator
    def add_joint(self, joint: Joint) -> str:
        if not isinstance(joint, Joint):
            raise ModelError(f"add_joint expects a Joint, got {type(joint).__name__}")
        self._check_body(joint.body_i, f"joint {joint.name!r}")
        self._check_body(joint.body_j, f"joint {joint.name!r}", allow_ground=False)
        self._claim(joint.name, "joint")
        self.joints.append(joint)
        return joint.name

    @_mutator
    def add_constraint(self, constraint: CustomConstraint) -> str:
        if not isinstance(constraint, CustomConstraint):
            raise ModelError("add_constraint expects a CustomConstraint")
        self._claim(constraint.name, "constraint")
        self.constraints.append(constraint)
        return constraint.name

    def _add_generalized(self, item, where: list, what: str) -> str:
        if not isinstance(item, Generalized):
            raise ModelError(f"{what} must be a JointTorque or BodyTorque, got {type(item).__name__}")
        if isinstance(item, JointTorque):
            j = self.joint(item.joint)
            if j.kind not in ("revolute", "prismatic"):
                raise ModelError(f"{what} {item.name!r}: joint {item.joint!r} is {j.kind}; "
                                 "needs revolute or prismatic")
        if isinstance(item, BodyTorque):
            self._check_body(item.body, what, allow_ground=False)
            self._check_body(item.reaction_body, what)
        if isinstance(item, BodyTorque) and item.reaction_body == item.body:
            raise ModelError(f"{what} {item.name!r}: body and reaction_body are both {item.body!r}")
        self._claim(item.name, what)
        where.append(item)
        return item.name

    @_mutator
    def add_actuator(self, actuator: Generalized) -> str:
        """Add a control input (a column of A(q)); inputs are ordered as added."""
        return self._add_generalized(actuator, self.actuators, "actuator")

    @_mutator
    def add_disturbance(self, disturbance: Generalized) -> str:
        """Add a disturbance input sigma_k (a column of W(q), eq 56)."""
        return self._add_generalized(disturbance, self.disturbances, "disturbance")

    @_mutator
    def add_force(self, force) -> str:
        if isinstance(force, PointForce):
            self._check_body(force.body, f"force {force.name!r}", allow_ground=False)
            self._claim(force.name, "force")
            self.point_forces.append(force)
        elif isinstance(force, JointDamping):
            if self.joint(force.joint).kind != "revolute":
                raise ModelError(f"damping {force.name!r}: joint {force.joint!r} is not revolute")
            self._claim(force.name, "force")
            self.dampings.append(force)
        else:
            raise ModelError(f"add_force expects PointForce or JointDamping, got {type(force).__name__}")
        return force.name

    @_mutator
    def add_output(self, output: Output) -> str:
        """Add a tracked output (PointOutput, FrameOutput, JointOutput); stacked as added."""
        if not isinstance(output, Output):
            raise ModelError("add_output expects a PointOutput, FrameOutput or JointOutput")
        output = output.bind(self)
        self._claim(output.name, "output")
        self.outputs.append(output)
        return output.name

    # ------------------------------------------- joints from global geometry at q0
    def _pose0(self, body):
        if body is None:
            return np.zeros(3), np.eye(3)
        b = self.body(body)
        e = b.euler_parameters / np.linalg.norm(b.euler_parameters)
        return b.position, quat.rotation_matrix(e)

    def _local_point(self, body, p):
        r, A = self._pose0(body)
        return A.T @ (np.asarray(p, dtype=float) - r)

    def _local_vector(self, body, a):
        _, A = self._pose0(body)
        return A.T @ np.asarray(a, dtype=float)

    @_mutator
    def revolute(self, name, body_i, body_j, *, point, axis) -> str:
        """Add a revolute joint through global ``point`` about global ``axis`` at q0."""
        point = as_vector(point, 3, f"joint {name!r}: point")
        axis = as_vector(axis, 3, f"joint {name!r}: axis")
        self._check_body(body_i, f"joint {name!r}"); self._check_body(body_j, f"joint {name!r}", allow_ground=False)
        return self.add_joint(Revolute(name, body_i, body_j,
                                       point_i=self._local_point(body_i, point),
                                       point_j=self._local_point(body_j, point),
                                       axis_i=self._local_vector(body_i, axis),
                                       axis_j=self._local_vector(body_j, axis)))

    @_mutator
    def spherical(self, name, body_i, body_j, *, point) -> str:
        """Add a spherical joint at global ``point`` at q0."""
        point = as_vector(point, 3, f"joint {name!r}: point")
        self._check_body(body_i, f"joint {name!r}"); self._check_body(body_j, f"joint {name!r}", allow_ground=False)
        return self.add_joint(Spherical(name, body_i, body_j,
                                        point_i=self._local_point(body_i, point),
                                        point_j=self._local_point(body_j, point)))

    @_mutator
    def universal(self, name, body_i, body_j, *, point, axis_i, axis_j) -> str:
        """Add a universal joint at ``point`` with cross axes (global at q0) fixed in i and j."""
        point = as_vector(point, 3, f"joint {name!r}: point")
        ai = as_vector(axis_i, 3, f"joint {name!r}: axis_i")
        aj = as_vector(axis_j, 3, f"joint {name!r}: axis_j")
        if abs(np.dot(ai, aj)) > 1e-9 * np.linalg.norm(ai) * np.linalg.norm(aj):
            raise ModelError(f"joint {name!r}: universal axes must be perpendicular at q0")
        self._check_body(body_i, f"joint {name!r}"); self._check_body(body_j, f"joint {name!r}", allow_ground=False)
        return self.add_joint(Universal(name, body_i, body_j,
                                        point_i=self._local_point(body_i, point),
                                        point_j=self._local_point(body_j, point),
                                        axis_i=self._local_vector(body_i, ai),
                                        axis_j=self._local_vector(body_j, aj)))

    @_mutator
    def prismatic(self, name, body_i, body_j, *, point, axis) -> str:
        """Add a prismatic joint along global ``axis`` through ``point`` at q0."""
        point = as_vector(point, 3, f"joint {name!r}: point")
        axis = as_vector(axis, 3, f"joint {name!r}: axis")
        self._check_body(body_i, f"joint {name!r}"); self._check_body(body_j, f"joint {name!r}", allow_ground=False)
        if np.linalg.norm(axis) < 1e-12:
            raise ModelError(f"joint {name!r}: axis must be a non-zero vector")
        ai = self._local_vector(body_i, axis)
        f, _ = perpendicular_pair(ai)
        _, Ai = self._pose0(body_i)
        return self.add_joint(Prismatic(name, body_i, body_j,
                                        point_i=self._local_point(body_i, point),
                                        point_j=self._local_point(body_j, point),
                                        axis_i=ai, axis_j=self._local_vector(body_j, axis),
                                        ref_j=self._local_vector(body_j, Ai @ f)))

    @_mutator
    def fixed(self, name, body_i, body_j, *, point) -> str:
        """Weld body j to body i at global ``point`` with their relative orientation at q0."""
        point = as_vector(point, 3, f"joint {name!r}: point")
        self._check_body(body_i, f"joint {name!r}"); self._check_body(body_j, f"joint {name!r}", allow_ground=False)
        _, Ai = self._pose0(body_i)
        _, Aj = self._pose0(body_j)
        return self.add_joint(Fixed(name, body_i, body_j,
                                    point_i=self._local_point(body_i, point),
                                    point_j=self._local_point(body_j, point),
                                    frame_j=Aj.T @ Ai))

    @_mutator
    def orientation_lock(self, name, body_i, body_j) -> str:
        """Keep body j's orientation relative to body i as it is at q0 (3 rows)."""
        self._check_body(body_i, f"joint {name!r}"); self._check_body(body_j, f"joint {name!r}", allow_ground=False)
        _, Ai = self._pose0(body_i)
        _, Aj = self._pose0(body_j)
        return self.add_joint(Orientation(name, body_i, body_j, frame_j=Aj.T @ Ai))

    # ---------------------------------------------------------------- data
    def q0(self) -> np.ndarray:
        """Initial coordinates as given by the bodies (not yet projected), shape (n,)."""
        if not self.bodies:
            raise ModelError(f"model {self.name!r} has no bodies")
        return np.concatenate([np.concatenate([b.position, b.euler_parameters]) for b in self.bodies])

    def constraint_rows(self) -> list[ConstraintRow]:
        rows = [ConstraintRow(b.name, "normalization", 0) for b in self.bodies]
        for j in self.joints:
            rows += [ConstraintRow(j.name, j.kind, k) for k in range(j.n_rows)]
        for c in self.constraints:
            rows += [ConstraintRow(c.name, "custom", k) for k in range(c.n_rows)]
        return rows

    def validate(self):
        """Check the model is complete enough to compile; raise ModelError otherwise."""
        if not self.bodies:
            raise ModelError(f"model {self.name!r} has no bodies")

    def summary(self) -> str:
        return (f"model {self.name!r}: {len(self.bodies)} bodies, n={self.n}, s={self.s}, "
                f"m={self.m}, r={self.r}, d={self.d}, joints={[j.name for j in self.joints]}")

    # ---------------------------------------------------------------- symbolic
    def kinematics(self, q) -> Kinematics:
        return Kinematics(self, q)

    def symbolic_constraints(self, q, t):
        """Phi(q, t) as a CasADi SX column (s x 1)."""
        import casadi as cs
        kin = self.kinematics(q)
        rows = []
        for b in range(len(self.bodies)):
            e = q[7 * b + 3:7 * b + 7]
            rows.append(cs.dot(e, e) - 1)
        for j in self.joints:
            rows += list(j.rows(kin, t))
        for c in self.constraints:
            rows += list(c.rows(kin, t))
        return cs.vertcat(*rows)

    def symbolic_mass_matrix(self, q):
        """M(q) (n x n): blockdiag(m I3, 4 G(e)^T J G(e)) per body."""
        import casadi as cs
        blocks = []
        for b, body in enumerate(self.bodies):
            e = q[7 * b + 3:7 * b + 7]
            G = quat.G_matrix(e)
            blocks.append(cs.SX.eye(3) * body.mass)
            blocks.append(4 * cs.mtimes([G.T, cs.DM(body.inertia), G]))
        return cs.diagcat(*blocks)

    def symbolic_potential(self, q):
        """Gravity potential U(q) = -sum_b m_b g . r_b (J)."""
        U = 0
        for b, body in enumerate(self.bodies):
            U = U - body.mass * sum(self.gravity[k] * q[7 * b + k] for k in range(3))
        return U

    def symbolic_input_matrix(self, q):
        import casadi as cs
        kin = self.kinematics(q)
        cols = [a.column(kin, self) for a in self.actuators]
        return cs.horzcat(*cols) if cols else cs.SX.zeros(self.n, 0)

    def symbolic_disturbance_matrix(self, q):
        import casadi as cs
        kin = self.kinematics(q)
        cols = [a.column(kin, self) for a in self.disturbances]
        return cs.horzcat(*cols) if cols else cs.SX.zeros(self.n, 0)

    def symbolic_applied_forces(self, q, v, fext):
        """Non-potential applied forces Q_a(q, v) (n x 1): point forces and damping.

        ``fext`` is a (3 * number of point forces) column of force values.
        """
        import casadi as cs
        kin = self.kinematics(q)
        Q = cs.SX.zeros(self.n, 1)
        for k, f in enumerate(self.point_forces):
            Q += kin.force_column(f.body, f.point, fext[3 * k:3 * k + 3])
        for dmp in self.dampings:
            Q += dmp.generalized_force(kin, self, v)
        return Q

    def symbolic_outputs(self, q):
        import casadi as cs
        kin = self.kinematics(q)
        rows = []
        for o in self.outputs:
            rows += o.rows(kin)
        return cs.vertcat(*rows) if rows else cs.SX.zeros(0, 1)
