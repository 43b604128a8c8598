"""Benchmark: the IOC step time on imported robots (UR5: 6 motors, 6 pose outputs; Panda: 7
motors, 6 pose outputs + 7 posture rows), along the pose circle of ``sioc track``.

For states recorded along a closed-loop run (internal plant, r = 0.1 m, T = 4 s), prints the
median and 99th percentile of

* ``C``: the C core alone (``sioc_ioc_step`` through its pre-bound ctypes call: Newton
  iterations with the QP/LCP inside), at the measured state already processed;
* ``Python``: the whole ``SymplecticIOC.step`` (measurement checks, momentum from qdot,
  reference evaluation, the C call, status handling),

with the Newton iterations per step.  Run: ``.venv/bin/python benchmarks/bench_robots.py``
(``--quick`` for fewer repetitions); needs example-robot-data.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

ROBOTS = {
    "ur5": ("ur_description/urdf/ur5_robot.urdf", "tool0", [0.3, -1.3, 1.6, -1.9, -1.57, 0.2], None),
    "panda": ("panda_description/urdf/panda.urdf", "panda_hand", [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
              ["panda_finger_joint1", "panda_finger_joint2"]),
}


def _percentiles(ts):
    ts = np.asarray(ts) * 1e6
    return {"median_us": float(np.median(ts)), "p99_us": float(np.percentile(ts, 99))}


def bench(robot: str, reps: int, t_run: float) -> dict:
    from sioc import load_urdf
    from sioc.controllers.ioc import IOCOptions
    from sioc.experiments.track import track
    from sioc.interfaces import PlantState
    rel, frame, q0, locked = ROBOTS[robot]
    from sioc.model.urdf import example_robot_file
    model = load_urdf(example_robot_file(rel), locked_joints=locked)
    lo, hi = model.input_bounds
    opts = IOCOptions(Q_hat=1e13, u_min=lo, u_max=hi, eta=0.002)
    runs = track(model, frame, q0=q0, t_final=t_run, plants=("internal",), options=opts)
    res, summary = runs["internal"]
    # a fresh controller with the same options (posture nominal included) replays the states
    ctrl = summary["_controller"]
    idx = np.linspace(1, len(res.t) - 2, 40).astype(int)
    qd = np.gradient(res.q, res.t, axis=0)
    t_c, t_py, its = [], [], []
    for k in idx:
        st = PlantState(float(res.t[k]), res.q[k].copy(), qd[k].copy(), res.p[k].copy())
        ctrl.step(st.t, st)                         # warm (lambda guess, reference time)
        for _ in range(reps):
            c0 = time.perf_counter(); ctrl.step(st.t, st); t_py.append(time.perf_counter() - c0)
        ctrl._measured(st.t, st)
        for _ in range(reps):
            c0 = time.perf_counter(); ctrl._hot_plain(st.t); t_c.append(time.perf_counter() - c0)
        its.append(ctrl.stats.iterations)
    sz = ctrl.sizes
    return {"robot": robot, "n": sz.n, "s": sz.s, "m": sz.m, "r_internal": sz.r,
            "posture_rows": len(ctrl.posture_joints), "C": _percentiles(t_c), "Python": _percentiles(t_py),
            "newton_iterations_median": float(np.median(its)),
            "closed_loop_cpu_median_us": summary["step_time_us_median"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--robots", nargs="+", default=list(ROBOTS), choices=list(ROBOTS))
    a = ap.parse_args(argv)
    reps = 20 if a.quick else 200
    out = [bench(r, reps, 1.0) for r in a.robots]
    for b in out:
        print(f"{b['robot']:6s} n={b['n']:3d} s={b['s']:3d} m={b['m']} r={b['r_internal']:2d}: "
              f"C {b['C']['median_us']:7.1f} us (p99 {b['C']['p99_us']:7.1f}), "
              f"Python step {b['Python']['median_us']:7.1f} us (p99 {b['Python']['p99_us']:7.1f}), "
              f"{b['newton_iterations_median']:.0f} Newton iterations")
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
