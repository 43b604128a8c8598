"""The controller-option grid of the golden closed loops (issue 24's targets).

Every combination of {paper method, defaults} x {no limits, joint limits} x {no delay, delay 1}
x {no posture, posture} on four robots (the paper's serial arm, the delta, example-robot-data's
UR5 and Panda along ``sioc track``'s pose circle).  :func:`build` returns a fresh controller and
the plant it was recorded against; ``record.py`` writes the states the controller saw and the
inputs it returned (``tests/data/golden/``), and ``tests/test_golden.py`` feeds the same states
in the same order to a fresh controller and compares the inputs.
"""
from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import replace

import numpy as np

ROBOTS = ("serial_arm", "delta", "ur5", "panda")
METHODS = ("paper", "defaults")
STEPS = 100                    # 0.2 s at eta = 2 ms

#: (robot file, frame, start posture, locked joints) of the track robots
TRACK = {
    "ur5": ("ur_description/urdf/ur5_robot.urdf", "tool0", [0.3, -1.3, 1.6, -1.9, -1.57, 0.2], None),
    "panda": ("panda_description/urdf/panda.urdf", "panda_hand", [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
              ["panda_finger_joint1", "panda_finger_joint2"]),
}


def combos():
    """(method, limits, delay, posture) for every combination, in a fixed order."""
    return list(itertools.product(METHODS, (False, True), (0, 1), (False, True)))


def case_name(robot, method, limits, delay, posture) -> str:
    return f"{robot}-{method}-{'limits' if limits else 'nolimits'}-delay{delay}-{'posture' if posture else 'noposture'}"


def all_cases():
    return [(robot, *c) for robot in ROBOTS for c in combos()]


def _paper_disturbance():
    try:
        from sioc.robots.serial_arm import paper_disturbance
    except ImportError:
        from sioc.experiments.serial import paper_disturbance
    return paper_disturbance


def _limits_around(joints, theta0, width=0.02, vmax=0.3):
    """Position limits theta0 +- width on the first two joints, a velocity limit on the third."""
    from sioc.controllers.limits import StateLimits
    pos = {j: (max(-math.pi, float(a) - width), min(math.pi, float(a) + width)) for j, a in zip(joints[:2], theta0[:2])}
    vel = {joints[2]: vmax} if len(joints) > 2 else {joints[0]: vmax}
    return StateLimits(position=pos, velocity=vel)


_BASE = {}


def _base(robot):
    """(compiled model, reference, disturbance, initial state, base options, limits) of a robot."""
    if robot in _BASE:
        return _BASE[robot]
    from sioc.compiled import compile_model, consistent_initial_state
    from sioc.controllers.ioc import IOCOptions
    from sioc.controllers.limits import StateLimits
    from sioc.controllers.references import Circle, Helix
    from sioc.robots import delta_robot, serial_arm
    inf = math.inf
    if robot == "serial_arm":
        cm = compile_model(serial_arm())
        out = (cm, Circle(), _paper_disturbance(), consistent_initial_state(cm),
               IOCOptions(Q_hat=1e12, R_hat=1.0, u_min=-50.0, u_max=50.0),
               StateLimits(position={"J1": (-0.5, 0.45), "J2": (-0.01, 0.01)}, velocity={"J1": 0.2}))
    elif robot == "delta":
        cm = compile_model(delta_robot(variant="translational"))
        out = (cm, Helix(), None, consistent_initial_state(cm),
               IOCOptions(Q_hat=1e13, R_hat=1.0, u_min=-200.0, u_max=200.0),
               StateLimits(position={"R1": (-0.35, 0.0005), "R2": (-inf, 0.0005), "R3": (-0.0005, inf)},
                           velocity={"R1": 0.01, "R2": 0.01}))
    else:
        from sioc import load_urdf
        from sioc.experiments.track import track_problem
        from sioc.model.urdf import example_robot_file
        rel, frame, q0, locked = TRACK[robot]
        model = load_urdf(example_robot_file(rel), locked_joints=locked)
        lo, hi = model.input_bounds
        opts = IOCOptions(Q_hat=1e13, u_min=lo, u_max=hi, eta=0.002, posture=True)
        pb = track_problem(model, frame, q0=q0, t_final=1.0, options=opts)
        from sioc.controllers.ioc import posture_joints
        joints = posture_joints(pb.cm.model)
        out = (pb.cm, pb.reference, None, pb.initial, replace(pb.options, posture="auto"),
               _limits_around(joints, np.asarray(q0, float)))
    _BASE[robot] = out
    return out


def build(robot, method, limits, delay, posture):
    """A fresh (controller, plant) for one case."""
    from sioc.controllers.ioc import PAPER_METHOD, SymplecticIOC
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    cm, ref, dist, init, opts, lim = _base(robot)
    kw = dict(PAPER_METHOD) if method == "paper" else {}
    kw["joint_limits"] = lim if limits else None
    kw["input_delay_steps"] = delay
    if posture:
        kw["posture"] = True
    else:
        kw["posture"] = False
        kw["posture_nominal"] = None
    o = replace(opts, **kw)
    with warnings.catch_warnings():       # the Panda without its posture task warns of the drift
        warnings.simplefilter("ignore", RuntimeWarning)
        ctrl = SymplecticIOC(cm, ref, o, disturbance=dist)
    plant = InternalPlant(cm, StepOptions(eta=o.eta, eps=1e-10, max_iter=50), disturbance=dist, initial_state=init)
    return ctrl, plant
