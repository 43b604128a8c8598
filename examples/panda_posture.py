"""Panda (7 motors) pose tracking with a posture task: 6 pose outputs of ``panda_hand`` leave one
self-motion direction, which the default posture task (low-weight joint rows toward the path's
least-change inverse kinematics) holds.  Fingers locked; URDF from example-robot-data.

    python examples/panda_posture.py            # 4 s on both plants, out/panda_posture
    python examples/panda_posture.py --quick    # 1.2 s, internal plant only (the test suite's form)
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sioc import load_urdf
from sioc.errors import ModelFileError
from sioc.model.urdf import example_robot_file
from sioc.controllers.ioc import IOCOptions
from sioc.experiments.track import track

Q0 = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]     # the usual "ready" posture (rad)
FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]


def robot_file(relative: str) -> Path:
    """A URDF of the example-robot-data package (SystemExit with a hint if it is missing)."""
    try:
        return example_robot_file(relative)
    except ModelFileError as exc:
        sys.exit(f"this example needs {exc}")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run on the internal plant only")
    ap.add_argument("--out", default="out/panda_posture", help="output folder")
    a = ap.parse_args(argv)
    model = load_urdf(robot_file("panda_description/urdf/panda.urdf"), locked_joints=FINGERS)
    lo, hi = model.input_bounds
    # posture defaults: posture="auto" (rank 6 < m = 7), posture_weight 1e8, posture_damping 1e3
    opts = IOCOptions(Q_hat=1e13, R_hat=1.0, u_min=lo, u_max=hi, eta=0.002)
    runs = track(model, "panda_hand", radius=0.1, period=4.0, q0=Q0, t_final=1.2 if a.quick else 4.0,
                 plants=("internal",) if a.quick else ("internal", "mujoco"), options=opts, out=Path(a.out))
    for name, (res, s) in runs.items():
        print(f"{name}: status {res.status}; after 1 s position error {s['position_error_m']:.3e} m, "
              f"orientation error {s['orientation_error_rad']:.3e} rad, bound violations "
              f"{s['bound_violations']}, posture within {s['posture_deviation_rad']:.3e} rad of nominal")
    return runs


if __name__ == "__main__":
    main()
