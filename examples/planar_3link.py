"""Your own robot: a planar 3-link arm (3 motors) tracking a 2-D point (r = 2 < m = 3).

The arm is built with sioc's model API (three homogeneous bars joined by revolute joints about
+Z, gravity -Y).  The tool point's (X, Y) follows a circle; the one-step IOC problem leaves one
input direction unseen by the output, so the default posture task (a low-weight joint-space
output toward the start posture, see :mod:`sioc.controllers.ioc`) holds the null space.

    python examples/planar_3link.py            # 4 s, figures and Result in out/planar_3link
    python examples/planar_3link.py --quick    # 1.2 s (the form the test suite runs)
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import sioc
from sioc.controllers.ioc import IOCOptions
from sioc.controllers.references import Circle
from sioc.controllers.ioc import posture_joints
from sioc.experiments.track import joint_state, nominal_posture, run_tracking
from sioc.model import JointTorque, Model, PointOutput, RigidBody
from sioc.model import quaternion as quat

LENGTHS = (0.5, 0.4, 0.3)      # m
MASSES = (2.0, 1.5, 1.0)       # kg
THETA0 = np.radians([30.0, 40.0, 30.0])   # start posture (rad, relative joint angles)


def planar_arm(lengths=LENGTHS, masses=MASSES, radius=0.02) -> Model:
    """A planar arm of len(lengths) bars along +X at q0 (joint angles zero), joints about +Z."""
    m = Model("planar_3link", gravity=(0.0, -9.81, 0.0))
    x = 0.0
    along_x = quat.from_axis_angle((0.0, 1.0, 0.0), np.pi / 2)     # local z (bar axis) -> global X
    prev = None
    for i, (L, mass) in enumerate(zip(lengths, masses), start=1):
        m.add_body(RigidBody.cylinder(f"link{i}", mass, L, radius, (x + L / 2, 0.0, 0.0), along_x))
        m.revolute(f"J{i}", prev, f"link{i}", point=(x, 0.0, 0.0), axis=(0.0, 0.0, 1.0))
        m.add_actuator(JointTorque(f"M{i}", joint=f"J{i}"))
        prev, x = f"link{i}", x + L
    # tip of the last bar: its local +z end... along_x maps local z to global X
    m.add_output(PointOutput("tip", prev, (0.0, 0.0, lengths[-1] / 2), components=(0, 1)))
    return m


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run (1.2 s) for the test suite")
    ap.add_argument("--out", default="out/planar_3link", help="output folder")
    ap.add_argument("--no-posture", action="store_true", help="turn the posture task off (drifts)")
    a = ap.parse_args(argv)
    cm = sioc.compile_model(planar_arm())
    init = joint_state(cm, THETA0)
    tip = np.array(cm.output(init.q)).ravel()
    radius, omega = 0.1, 2 * np.pi / 4.0
    ref = Circle(radius=radius, omega=omega, phase=0.0, center=(tip[0] - radius, tip[1]))
    init = joint_state(cm, THETA0, reference=ref)
    t_final = 1.2 if a.quick else 4.0
    # posture task (default "auto": on, since rank 2 < m = 3); its nominal follows the path's
    # least-change inverse kinematics, so the posture rows do not contradict the point path
    nominal = None if a.no_posture else nominal_posture(cm, ref, init, t_final, posture_joints(cm.model))
    opts = IOCOptions(Q_hat=1e13, R_hat=1.0, u_min=-60.0, u_max=60.0, eta=0.002,
                      posture=False if a.no_posture else "auto", posture_nominal=nominal)
    runs = run_tracking(cm, ref, init, opts, t_final=t_final, plants=("internal",), out=Path(a.out),
                        after=1.0)
    for name, (res, summary) in runs.items():
        print(f"{name}: status {res.status}; error after 1 s {summary['position_error_m']:.3e} m; "
              f"posture deviation {summary.get('posture_deviation_rad', float('nan')):.3e} rad")
    return runs


if __name__ == "__main__":
    main()
