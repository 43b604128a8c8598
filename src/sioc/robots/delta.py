"""The spatial parallel delta robot of paper section V.B (Fig 1b), as plain model data.

Reconstruction of the geometry (the text, eq (58) and Table III leave gaps; this
reading reproduces Table III to its rounding and closes the mechanism exactly):

* 7 bodies, n = 49: arms 1-3 (lengths l = 0.5, 0.4, 0.3 m), the platform (body 4,
  the paper's "workspace"), lower bars 5-7 (bar i+4 hangs on arm i).  Every bar's
  long axis is its local z axis.
* The arms lie horizontal and radial at azimuths theta = 210, 330, 90 deg; each
  has a revolute joint to the ground at radius R_b = 0.4/sqrt(3) m in the plane
  Z = 0 with the horizontal tangential axis a = (sin theta, -cos theta, 0); a
  positive torque lifts the arm tip toward +Z.
* The lower bars join the arm tips to the platform.  The platform joints lie at
  radius R_b around the platform centroid, which is at height h = 0.3 sqrt(3) m
  (the 0.5196 of eq 58; Table III's 0.52 is rounded).  The lower-bar lengths follow:
  L = sqrt(l^2 + h^2) = 0.721110, 0.655744, 0.600000 m.  Table III's Z = 0.23 for
  body 5 is a misprint for 0.26 (= h/2).
* Bars are round, section area 8e-4 m^2, density 2.74e3 kg/m^3; the platform is
  a prism of equilateral-triangle section (circumradius 0.02 m), thickness 0.05 m
  along its local x axis (vertical at q0).
* Body frames: the arms' local x is global Z, local z radial (its sign as in
  Table III); the lower bars' local z points from the platform joint to the arm
  tip, their spin about z taken from Table III; the platform frame is Table III's.

Joint variants
--------------
``"paper"``: spherical joints at both ends of each lower bar: s = 40 and 9 degrees
of freedom (the 3 arm angles, 3 unactuated platform rotations, 3 harmless bar spins).
``"translational"``: universal joints at the elbows (cross axes: the arm's hinge
axis and the bar-normal b x a, which locks the bar spin) and an orientation lock of
the platform (the effect of a real delta's parallelograms): s = 46, 3 degrees of freedom.

The tracked output P_r is the platform centroid; inputs M1-M3 are the hinge torques.
"""
from __future__ import annotations

from typing import Literal

import numpy as np

from ..errors import ModelError
from ..model import (JointTorque, Model, PointOutput, Revolute, RigidBody, Spherical, Universal,
                     quaternion as quat)

__all__ = ["delta_robot", "DELTA_TABLE_III", "DELTA_GEOMETRY"]

#: Table III as printed (centroid X, Y, Z in m; Euler parameters e0..e3)
DELTA_TABLE_III = np.array([
    [-0.417, -0.240, 0.00, -0.683, -0.183, 0.683, -0.183],
    [0.373, -0.215, 0.00, -0.683, 0.183, 0.683, 0.183],
    [0.000, 0.381, 0.00, -0.5, 0.5, 0.5, 0.5],
    [0.000, 0.000, 0.52, -0.5, 0.5, 0.5, 0.5],
    [-0.417, -0.240, 0.23, -0.078, 0.689, 0.621, -0.366],
    [0.373, -0.215, 0.26, -0.309, -0.686, -0.652, -0.091],
    [0.000, 0.381, 0.26, -0.176, 0.659, 0.706, 0.189]])

DELTA_GEOMETRY = {
    "arm_lengths_m": (0.5, 0.4, 0.3),
    "azimuths_deg": (210.0, 330.0, 90.0),
    "base_radius_m": 0.4 / np.sqrt(3.0),
    "platform_height_m": 0.3 * np.sqrt(3.0),
    "bar_section_m2": 8e-4,
    "density_kg_m3": 2.74e3,
    "platform_circumradius_m": 0.02,
    "platform_thickness_m": 0.05,
}


def _frame(x, z):
    """Rotation matrix with columns (x, y, z), y = z cross x (x re-orthogonalized to z)."""
    z = np.asarray(z, float) / np.linalg.norm(z)
    x = np.asarray(x, float) - np.dot(x, z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _same_sign_quat(R, e_table):
    e = quat.from_rotation_matrix(R)
    return e if np.dot(e, e_table) >= 0 else -e


def delta_robot(*, variant: Literal["paper", "translational"] = "translational", gravity: float = -9.8,
                table_q0: bool = True) -> Model:
    """Build the paper's delta robot.

    Parameters
    ----------
    variant : {"paper", "translational"}
        Joint variant: ``"paper"`` (spherical joints at both bar ends, as printed: 9 dof,
        the platform's rotations unactuated; it does not track with gravity -Z) or
        ``"translational"`` (universal elbows and a platform orientation lock, the effect
        of a real delta's parallelograms: 3 dof, the variant that tracks; the default).  See :mod:`sioc.robots.delta`.
    gravity : float
        Gravity along Z in m/s^2 (default -9.8: platform above the base; +9.8 for a
        hanging delta).
    table_q0 : bool
        Start from Table III as printed (Z5 misprint corrected), to be projected onto
        Phi = 0 by the model layer; otherwise start from the exact reconstruction.
    """
    if variant not in ("paper", "translational"):
        raise ModelError(f"unknown delta variant {variant!r}; valid: 'paper', 'translational'")
    G = DELTA_GEOMETRY
    Rb, h, A_sec, rho = G["base_radius_m"], G["platform_height_m"], G["bar_section_m2"], G["density_kg_m3"]
    radius = np.sqrt(A_sec / np.pi)
    m = Model(f"delta_{variant}", gravity=(0.0, 0.0, gravity))
    table = DELTA_TABLE_III.copy()
    table[4, 2] = 0.26                       # misprint 0.23 -> 0.26
    Z = np.array([0.0, 0.0, 1.0])
    arms, bars = [], []
    # exact reconstruction of the poses
    for i, (l, th) in enumerate(zip(G["arm_lengths_m"], np.radians(G["azimuths_deg"]))):
        radial = np.array([np.cos(th), np.sin(th), 0.0])
        a = np.array([np.sin(th), -np.cos(th), 0.0])
        e_tab = table[i, 3:] / np.linalg.norm(table[i, 3:])
        zsign = np.sign(np.dot(quat.rotation_matrix(e_tab)[:, 2], radial))
        R_arm = _frame(Z, zsign * radial)
        arms.append(dict(l=l, th=th, radial=radial, a=a, R=R_arm, zsign=zsign,
                         r=(Rb + l / 2) * radial, e=_same_sign_quat(R_arm, e_tab)))
        tip = (Rb + l) * radial
        pj = np.array([0, 0, h]) + Rb * radial
        L = np.sqrt(l ** 2 + h ** 2)
        e_tabb = table[4 + i, 3:] / np.linalg.norm(table[4 + i, 3:])
        R_bar = _frame(quat.rotation_matrix(e_tabb)[:, 0], tip - pj)
        bars.append(dict(L=L, tip=tip, pj=pj, R=R_bar, r=(tip + pj) / 2, e=_same_sign_quat(R_bar, e_tabb)))
    # the platform frame of Table III, re-orthonormalized (the printed digits are rounded)
    A_tab = quat.rotation_matrix(table[3, 3:] / np.linalg.norm(table[3, 3:]))
    R_plat = _frame(A_tab[:, 0], A_tab[:, 2])
    e_plat = _same_sign_quat(R_plat, table[3, 3:])

    def pose(k, r_exact, e_exact):
        if table_q0:
            return table[k, :3], table[k, 3:]
        return r_exact, e_exact

    for i, arm in enumerate(arms):
        mass = rho * A_sec * arm["l"]
        m.add_body(RigidBody.cylinder(f"arm{i+1}", mass, arm["l"], radius, *pose(i, arm["r"], arm["e"])))
    # platform: equilateral-triangle prism; symmetry axis = local x
    side = G["platform_circumradius_m"] * np.sqrt(3.0)
    t = G["platform_thickness_m"]
    mp = rho * (np.sqrt(3.0) / 4 * side ** 2) * t
    Ip = [mp * side ** 2 / 12, mp * side ** 2 / 24 + mp * t ** 2 / 12, mp * side ** 2 / 24 + mp * t ** 2 / 12]
    m.add_body(RigidBody("platform", mp, np.diag(Ip), *pose(3, np.array([0, 0, h]), e_plat)))
    for i, bar in enumerate(bars):
        mass = rho * A_sec * bar["L"]
        m.add_body(RigidBody.cylinder(f"bar{i+5}", mass, bar["L"], radius, *pose(4 + i, bar["r"], bar["e"])))
    for i, (arm, bar) in enumerate(zip(arms, bars)):
        half = arm["l"] / 2
        a_local = arm["R"].T @ arm["a"]
        a_local = np.round(a_local)          # exactly +-(0, 1, 0) by construction
        m.add_joint(Revolute(f"R{i+1}", None, f"arm{i+1}", point_i=Rb * arm["radial"],
                             point_j=(0, 0, -arm["zsign"] * half), axis_i=arm["a"], axis_j=a_local))
        tip_arm = (0, 0, arm["zsign"] * half)
        top_bar = (0, 0, bar["L"] / 2)
        if variant == "paper":
            m.add_joint(Spherical(f"S{i+1}_elbow", f"arm{i+1}", f"bar{i+5}", point_i=tip_arm, point_j=top_bar))
        else:
            a_bar = bar["R"].T @ arm["a"]
            m.add_joint(Universal(f"U{i+1}_elbow", f"arm{i+1}", f"bar{i+5}", point_i=tip_arm, point_j=top_bar,
                                  axis_i=a_local, axis_j=np.cross([0.0, 0.0, 1.0], a_bar)))
        m.add_joint(Spherical(f"S{i+1}_platform", f"bar{i+5}", "platform", point_i=(0, 0, -bar["L"] / 2),
                              point_j=R_plat.T @ (Rb * arm["radial"])))
    if variant == "translational":
        from ..model import Orientation
        m.add_joint(Orientation("platform_orientation", None, "platform", frame_j=R_plat.T))
    for i in range(3):
        m.add_actuator(JointTorque(f"M{i+1}", joint=f"R{i+1}"))
    m.add_output(PointOutput("P_r", "platform", (0, 0, 0)))
    m.exact_q0 = np.concatenate([np.concatenate([a["r"], a["e"]]) for a in arms]
                                + [np.concatenate([[0, 0, h], e_plat])]
                                + [np.concatenate([b["r"], b["e"]]) for b in bars])
    return m
