"""UR5 pose tracking from its URDF (example-robot-data): the tool frame ``tool0`` runs a circle of
radius 0.1 m and period 4 s in a tilted plane at constant orientation, under the URDF's effort
limits, with the IOC on the internal plant and on MuJoCo.

    python examples/ur5_pose.py            # 4 s on both plants, figures and Results in out/ur5_pose
    python examples/ur5_pose.py --quick    # 1.2 s, internal plant only (the test suite's form)

Needs ``pip install example-robot-data`` (URDF files only are used; meshes are ignored).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sioc.controllers.ioc import IOCOptions
from sioc.experiments.track import track
from sioc import load_urdf
from sioc.errors import ModelFileError
from sioc.model.urdf import example_robot_file

Q0 = [0.3, -1.3, 1.6, -1.9, -1.57, 0.2]      # start posture (rad), away from the stretched singularity


def robot_file(relative: str) -> Path:
    """A URDF of the example-robot-data package (SystemExit with a hint if it is missing)."""
    try:
        return example_robot_file(relative)
    except ModelFileError as exc:
        sys.exit(f"this example needs {exc}")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run on the internal plant only")
    ap.add_argument("--out", default="out/ur5_pose", help="output folder")
    a = ap.parse_args(argv)
    model = load_urdf(robot_file("ur_description/urdf/ur5_robot.urdf"))
    lo, hi = model.input_bounds                      # +-150 / +-28 N m from <limit effort>
    # Q_hat / R_hat = 1e13: the one-step law's error scales like R/Q (6.6e-6 m measured)
    opts = IOCOptions(Q_hat=1e13, R_hat=1.0, u_min=lo, u_max=hi, eta=0.002)
    runs = track(model, "tool0", path="circle", radius=0.1, period=4.0, normal=(0.0, 0.5, 1.0), q0=Q0,
                 t_final=1.2 if a.quick else 4.0, plants=("internal",) if a.quick else ("internal", "mujoco"),
                 options=opts, out=Path(a.out))
    for name, (res, s) in runs.items():
        print(f"{name}: status {res.status}; after 1 s position error {s['position_error_m']:.3e} m, "
              f"orientation error {s['orientation_error_rad']:.3e} rad, bound violations {s['bound_violations']}")
    return runs


if __name__ == "__main__":
    main()
