"""The planar serial manipulator of paper section V.A (Fig 1a), as plain model data.

Two homogeneous bars, l1 = l2 = 1 m, m1 = m2 = 2 kg, moving in the global XY
plane under gravity -9.8 m/s^2 along -Y.  Reading the paper's q0, each bar's long
axis is its local z axis and its local x axis is the global Z axis (the joint
axis).  Bars are solid cylinders of radius ``bar_radius`` (default 0.01 m, not
given in the paper) so that the axial inertia is not zero; the transverse inertia
m (3 rho^2 + l^2) / 12 = 0.16672 kg m^2 is what matters for the planar motion.

q0 = (0.5, 0, 0, -0.7071, 0, 0.7071, 0,  1, 0.5, 0, -0.5, 0.5, 0.5, 0.5): bar 1
lies along +X from the origin, bar 2 along +Y from (1, 0); the tip P_r is at (1, 1).

Actuation
---------
``"relative"`` (default, the physical motors): M1 acts between ground and bar 1
at joint J1, M2 between bar 1 and bar 2 at joint J2 (:class:`JointTorque`).
``"absolute"``: M1 and M2 are torques from the ground on bar 1 and bar 2
(:class:`BodyTorque`); the paper's Table II NMPC column matches this layout.
Positive torques turn counter-clockwise about +Z.  The disturbances of eq (55)
act on the joints (relative), sigma1 at J1 and sigma2 at J2; :data:`paper_disturbance` is
their time course sigma(t).
"""
from __future__ import annotations

import math
from typing import Literal

import numpy as np

from ..controllers.references import TimeFunction
from ..errors import ModelError
from ..model import (BodyTorque, JointDamping, JointTorque, Model, PointOutput, Revolute,
                     RigidBody)

__all__ = ["serial_arm", "SERIAL_ARM_Q0", "paper_disturbance"]

SERIAL_ARM_Q0 = np.array([0.5, 0, 0, -0.7071, 0, 0.7071, 0, 1, 0.5, 0, -0.5, 0.5, 0.5, 0.5])


def _paper_disturbance_value(t: float) -> np.ndarray:
    return np.array((math.sin(t), 1.0 - math.cos(t)))


def _paper_disturbance_form(t, p):
    import casadi as cs
    return cs.vertcat(cs.sin(t), 1.0 - cs.cos(t))


#: Eq (55): sigma(t) = (sin t, 1 - cos t) N m at the joints (the disturbance inputs sigma1,
#: sigma2 of ``serial_arm(disturbances=True)``); a TimeFunction, so that the IOC's C step
#: evaluates it itself (``paper_disturbance(t)`` returns the (2,) array)
paper_disturbance = TimeFunction(_paper_disturbance_form, 2, numeric=_paper_disturbance_value,
                                 name="eq (55) disturbance")


def serial_arm(*, actuation: Literal["relative", "absolute"] = "relative",
               disturbances: bool = True, bar_radius: float = 0.01,
               length: float = 1.0, mass: float = 2.0, gravity: float = 9.8,
               joint_damping: float = 0.0) -> Model:
    """Build the paper's 2-link planar arm.

    Parameters
    ----------
    actuation : {"relative", "absolute"}
        Actuator layout: ``"relative"`` (physical motors, M1 between ground and bar 1 at
        J1, M2 between bar 1 and bar 2 at J2) or ``"absolute"`` (M1, M2 torques from the
        ground on bar 1 and bar 2; matches the paper's Table II NMPC column).
    disturbances : bool
        Add the two joint disturbance inputs sigma1, sigma2 (eq 55, 56).
    bar_radius : float
        Bar radius rho (m) for the inertia.
    length, mass : float
        Bar length (m) and mass (kg), both bars.
    gravity : float
        Magnitude (m/s^2) of gravity along -Y.
    joint_damping : float
        Viscous damping (N m s/rad) at both joints (0: none).
    """
    if actuation not in ("relative", "absolute"):
        raise ModelError(f"unknown actuation {actuation!r}; valid: 'relative', 'absolute'")
    for what, value, lower in (("length", length, ">"), ("mass", mass, ">"), ("bar_radius", bar_radius, ">"),
                               ("joint_damping", joint_damping, ">="), ("gravity", gravity, "")):
        try:
            x = float(value)
        except (TypeError, ValueError):
            x = float("nan")
        if (isinstance(value, bool) or not np.isfinite(x) or (lower == ">" and x <= 0)
                or (lower == ">=" and x < 0)):
            raise ModelError(f"serial_arm: {what} must be a finite number{' ' + lower + ' 0' if lower else ''}, "
                             f"got {value!r}")
    m = Model("serial_arm" if actuation == "relative" else "serial_arm_abs",
              gravity=(0.0, -gravity, 0.0))
    q0 = SERIAL_ARM_Q0
    half = length / 2
    m.add_body(RigidBody.cylinder("bar1", mass, length, bar_radius, q0[0:3], q0[3:7]))
    m.add_body(RigidBody.cylinder("bar2", mass, length, bar_radius, q0[7:10], q0[10:14]))
    x_local = (1.0, 0.0, 0.0)          # local x axis = global Z (joint axis)
    m.add_joint(Revolute("J1", None, "bar1", point_i=(0, 0, 0), point_j=(0, 0, half),
                         axis_i=(0, 0, 1), axis_j=x_local))
    m.add_joint(Revolute("J2", "bar1", "bar2", point_i=(0, 0, -half), point_j=(0, 0, -half),
                         axis_i=x_local, axis_j=x_local))
    if actuation == "relative":
        m.add_actuator(JointTorque("M1", joint="J1"))
        m.add_actuator(JointTorque("M2", joint="J2"))
    else:
        m.add_actuator(BodyTorque("M1", body="bar1", axis=(0, 0, 1), reaction_body=None))
        m.add_actuator(BodyTorque("M2", body="bar2", axis=(0, 0, 1), reaction_body=None))
    if disturbances:
        m.add_disturbance(JointTorque("sigma1", joint="J1"))
        m.add_disturbance(JointTorque("sigma2", joint="J2"))
    if joint_damping > 0:
        m.add_force(JointDamping("damping1", "J1", joint_damping))
        m.add_force(JointDamping("damping2", "J2", joint_damping))
    m.add_output(PointOutput("P_r", "bar2", (0, 0, half), components=(0, 1)))
    return m
