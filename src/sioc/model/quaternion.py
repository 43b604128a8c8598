"""Euler-parameter (unit quaternion) kinematics, Nikravesh conventions.

Euler parameters ``e = (e0, e1, e2, e3)`` with scalar part ``e0``.  The
rotation matrix is ``A(e) = L(e) G(e)^T`` where

* ``G(e)`` (3x4) gives the body-frame angular velocity ``omega' = 2 G(e) e_dot``,
* ``L(e)`` (3x4) gives the global angular velocity ``omega = 2 L(e) e_dot``.

Every function works on NumPy arrays and on CasADi symbols alike (it only uses
indexing, products and ``vertcat``-style construction through ``_mat``).

The quaternion (Hamilton) product :func:`product` and :func:`conjugate` are the only
implementation of quaternion algebra in sioc: NumPy arrays of shape (..., 4) are
multiplied along their leading axes (broadcast), CasADi columns (4 x 1 SX, MX or DM)
symbolically.  With this convention ``A(product(a, b)) = A(a) A(b)``: the product of
Euler parameters composes the rotations (MuJoCo's ``mju_mulQuat`` is the same product,
see ``tests/test_quaternion.py``).
"""
from __future__ import annotations

import numpy as np

from ..errors import ShapeError

try:  # CasADi is a hard dependency, but keep the numeric path importable alone
    import casadi as cs
except ImportError:  # pragma: no cover
    cs = None

__all__ = ["G_matrix", "L_matrix", "rotation_matrix", "from_axis_angle", "from_rotation_matrix",
           "is_symbolic", "product", "conjugate"]


def is_symbolic(x) -> bool:
    return cs is not None and isinstance(x, (cs.SX, cs.MX, cs.DM))


def _mat(rows, like):
    if is_symbolic(like):
        return cs.vertcat(*[cs.horzcat(*r) for r in rows])
    return np.array(rows, dtype=float)


def product(a, b):
    """Hamilton product a * b of quaternions (scalar part first), so that A(a * b) = A(a) A(b).

    Parameters
    ----------
    a, b : array_like (..., 4), or CasADi column (4 x 1)
        NumPy inputs broadcast along their leading axes (e.g. (4,) with (B, 4) gives (B, 4)).
        If either is a CasADi SX, MX or DM, both are taken as 4 x 1 columns (a NumPy or
        list operand is converted to a DM) and the result is a CasADi 4 x 1 column.

    Returns
    -------
    ndarray (broadcast shape of a and b) or CasADi column (4 x 1)
    """
    if is_symbolic(a) or is_symbolic(b):
        a = a if is_symbolic(a) else cs.DM(np.asarray(a, dtype=float))
        b = b if is_symbolic(b) else cs.DM(np.asarray(b, dtype=float))
        if a.numel() != 4 or b.numel() != 4:
            raise ShapeError(f"quaternion product needs 4-element columns, got {a.shape} and {b.shape}")
        a0, a1, a2, a3 = a[0], a[1], a[2], a[3]
        b0, b1, b2, b3 = b[0], b[1], b[2], b[3]
        return cs.vertcat(a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
                          a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                          a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
                          a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape[-1:] != (4,) or b.shape[-1:] != (4,):
        raise ShapeError(f"quaternion product needs arrays of shape (..., 4), got {a.shape} and {b.shape}")
    a0, a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    b0, b1, b2, b3 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
                     a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                     a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
                     a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0], axis=-1)


def conjugate(e):
    """Conjugate (e0, -e1, -e2, -e3): the inverse rotation for a unit quaternion.

    ``e``: array_like (..., 4) (NumPy result of the same shape) or a CasADi column (4 x 1).
    """
    if is_symbolic(e):
        if e.numel() != 4:
            raise ShapeError(f"quaternion conjugate needs a 4-element column, got {e.shape}")
        return cs.vertcat(e[0], -e[1], -e[2], -e[3])
    e = np.asarray(e, dtype=float)
    if e.shape[-1:] != (4,):
        raise ShapeError(f"quaternion conjugate needs an array of shape (..., 4), got {e.shape}")
    return np.concatenate([e[..., :1], -e[..., 1:]], axis=-1)


def G_matrix(e):
    """G(e), 3x4: body-frame angular velocity omega' = 2 G(e) e_dot."""
    e0, e1, e2, e3 = e[0], e[1], e[2], e[3]
    return _mat([[-e1, e0, e3, -e2],
                 [-e2, -e3, e0, e1],
                 [-e3, e2, -e1, e0]], e)


def L_matrix(e):
    """L(e), 3x4: global angular velocity omega = 2 L(e) e_dot."""
    e0, e1, e2, e3 = e[0], e[1], e[2], e[3]
    return _mat([[-e1, e0, -e3, e2],
                 [-e2, e3, e0, -e1],
                 [-e3, -e2, e1, e0]], e)


def rotation_matrix(e):
    """A(e) = L(e) G(e)^T, 3x3, body-to-global rotation (exact only for |e| = 1)."""
    if is_symbolic(e):
        return cs.mtimes(L_matrix(e), G_matrix(e).T)
    e = np.asarray(e, dtype=float)
    return L_matrix(e) @ G_matrix(e).T


def from_axis_angle(axis, angle: float) -> np.ndarray:
    """Euler parameters of a rotation by ``angle`` (rad) about unit ``axis``."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def from_rotation_matrix(R) -> np.ndarray:
    """Euler parameters (e0 >= 0) of a proper rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    cand = np.array([tr, R[0, 0], R[1, 1], R[2, 2]])
    i = int(np.argmax(cand))
    if i == 0:
        e0 = 0.5 * np.sqrt(1 + tr)
        e = [e0, (R[2, 1] - R[1, 2]) / (4 * e0), (R[0, 2] - R[2, 0]) / (4 * e0),
             (R[1, 0] - R[0, 1]) / (4 * e0)]
    elif i == 1:
        e1 = 0.5 * np.sqrt(1 + 2 * R[0, 0] - tr)
        e = [(R[2, 1] - R[1, 2]) / (4 * e1), e1, (R[0, 1] + R[1, 0]) / (4 * e1),
             (R[0, 2] + R[2, 0]) / (4 * e1)]
    elif i == 2:
        e2 = 0.5 * np.sqrt(1 + 2 * R[1, 1] - tr)
        e = [(R[0, 2] - R[2, 0]) / (4 * e2), (R[0, 1] + R[1, 0]) / (4 * e2), e2,
             (R[1, 2] + R[2, 1]) / (4 * e2)]
    else:
        e3 = 0.5 * np.sqrt(1 + 2 * R[2, 2] - tr)
        e = [(R[1, 0] - R[0, 1]) / (4 * e3), (R[0, 2] + R[2, 0]) / (4 * e3),
             (R[1, 2] + R[2, 1]) / (4 * e3), e3]
    e = np.array(e)
    return e if e[0] >= 0 else -e
