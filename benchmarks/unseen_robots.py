"""Check: ``sioc track`` on robots the test suite does not use - six arms of example-robot-data and
a handwritten MJCF cart with a two-link arm (a prismatic joint) - from their zero postures
(which most of them have at a kinematic singularity: refused with a WorkspaceError) and from a
regular posture (tracked), 1.2 s on the internal plant and MuJoCo.  Prints one row per case:
status, the errors after 1 s, the controller's step() median.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/unseen_robots.py [--plants internal mujoco]``
(compiles each robot: ~5 min with a cold cache).
"""
from __future__ import annotations

import argparse
import tempfile
import warnings
from pathlib import Path

CART = """<mujoco model="cart_arm">
  <option gravity="0 0 -9.81"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <body name="cart" pos="0 0 0.1">
      <joint name="slide" type="slide" axis="1 0 0"/>
      <geom type="box" size="0.1 0.05 0.05" mass="2"/>
      <body name="arm1" pos="0 0 0.05">
        <joint name="j1" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.4" size="0.02" mass="1"/>
        <body name="arm2" pos="0 0 0.4">
          <joint name="j2" type="hinge" axis="0 1 0"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.02" mass="0.5"/>
          <site name="tip" pos="0 0 0.3"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="slide" ctrlrange="-100 100" ctrllimited="true"/>
    <motor joint="j1" ctrlrange="-50 50" ctrllimited="true"/>
    <motor joint="j2" ctrlrange="-50 50" ctrllimited="true"/>
  </actuator>
</mujoco>
"""

# (label, example-robot-data file or "cart", frame, keyword arguments of track)
CASES = [
    ("Kinova Gen2 (6)", "kinova_description/robots/kinova.urdf", "j2s6s200_end_effector", {}),
    ("Kinova Gen2 (6)", "kinova_description/robots/kinova.urdf", "j2s6s200_end_effector",
     {"q0": [0, 3.5, 1.5, 0.3, 0.5, 0.2]}),
    ("xArm7 (7 > 6)", "xarm_description/urdf/xarm7.urdf", "link_eef", {}),
    ("xArm7 (7 > 6)", "xarm_description/urdf/xarm7.urdf", "link_eef", {"q0": [0, 0.3, 0, 0.8, 0, 0.5, 0]}),
    ("Unitree Z1 (7 > 6)", "z1_description/urdf/z1.urdf", "gripperMover", {}),
    ("SO-100 (6 > 3, position)", "so_arm_description/urdf/so100.urdf", "jaw", {"parts": "position"}),
    ("TriFinger finger (3, position)", "finger_edu_description/robots/finger_edu.urdf", "finger_tip_link",
     {"parts": "position", "radius": 0.05}),
    ("TriFinger finger (3, position)", "finger_edu_description/robots/finger_edu.urdf", "finger_tip_link",
     {"parts": "position", "radius": 0.05, "q0": [0, 0.6, -1.2]}),
    ("planar 2-DoF (position, in plane)", "asr_twodof_description/urdf/TwoDofs.urdf", "Tip",
     {"parts": "position", "radius": 0.03, "normal": (0, 0, 1), "q0": [0.3, 0.6]}),
    ("double pendulum, link2 frame", "double_pendulum_description/urdf/double_pendulum_continuous.urdf", "link2",
     {"parts": "position", "q0": [0.3, 0.6]}),
    ("Panda, finger slide free", "panda_description/urdf/panda.urdf", "panda_hand",
     {"locked_joints": ["panda_finger_joint2"], "q0": [0, -0.785, 0, -2.356, 0, 1.571, 0.785, 0.02]}),
    ("MJCF cart + 2-link arm (slide, 3 > 2)", "cart", "tip",
     {"parts": "position", "normal": (0, 1, 0), "radius": 0.05, "q0": [0, 0.4, 0.6]}),
]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plants", nargs="+", default=["internal", "mujoco"])
    ap.add_argument("--t-final", type=float, default=1.2)
    args = ap.parse_args()
    from sioc.experiments.track import track
    from sioc.model.urdf import example_robot_file
    tmp = Path(tempfile.mkdtemp(prefix="sioc_unseen_"))
    (tmp / "cart.xml").write_text(CART)
    print("| robot | start | plant | status | position error | orientation error | step() median |")
    print("|---|---|---|---|---|---|---|")
    for i, (label, rel, frame, kw) in enumerate(CASES):
        path = tmp / "cart.xml" if rel == "cart" else example_robot_file(rel)
        kw = dict(kw)
        locked = kw.pop("locked_joints", None)
        start = "zero" if "q0" not in kw else "q0 = " + " ".join(f"{v:g}" for v in kw["q0"])
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                runs = track(str(path), frame, t_final=args.t_final, plants=tuple(args.plants),
                             out=tmp / f"case{i}", locked_joints=locked, **kw)
        except Exception as exc:           # noqa: BLE001 - the typed refusal is the result
            print(f"| {label} | {start} | - | {type(exc).__name__}: {str(exc)[:150]}... | | | |")
            continue
        for plant, (res, s) in runs.items():
            ori = s.get("orientation_error_rad")
            print(f"| {label} | {start} | {plant} | {s['status']} | {s['position_error_m']:.1e} m | "
                  f"{'-' if ori is None else f'{ori:.1e} rad'} | {s['step_time_us_median']:.0f} us |", flush=True)


if __name__ == "__main__":
    main()
