"""Benchmark: SymplecticIOC.step() fed (q, p) states against (q, qdot) states (a robot's
encoders measure velocities, MuJoCo's state is qpos/qvel), side by side on the same recorded
closed loop of the serial arm with the defaults (circle of eq 54, after the 1 s soft start).

A (q, qdot) state takes the hot path too: p = M(q) qdot and the velocity-constraint residual
in C (``sioc_post_momentum``, csrc/post.c), the least-change projection in Python only when the
residual is above rounding.  Prints the medians of both, alternating rounds, and their ratio.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_step_qdot.py [--rounds 3]``.
"""
from __future__ import annotations

import argparse
import time
import warnings

import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    from sioc.compiled import compile_model
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.controllers.references import Circle
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.integrators import StepOptions
    from sioc.interfaces import PlantState
    from sioc.plants import InternalPlant
    from sioc.robots import serial_arm
    warnings.simplefilter("ignore")
    cm = compile_model(serial_arm())
    ctrl = SymplecticIOC(cm, Circle(), IOCOptions())
    plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10))
    res = run_closed_loop(ctrl, plant, 1.5)
    qdots = [np.asarray(ctrl._velocities(q, p, t), float).copy() for q, p, t in zip(res.q, res.p, res.t)]
    start = int(np.searchsorted(res.t, 1.0))

    def run(kind):
        ctrl.reset(plant.reset())
        ts = []
        for k in range(len(res.t) - 1):
            t, q = float(res.t[k]), res.q[k]
            st = (PlantState(t, q, qdots[k], res.p[k]) if kind == "p" else PlantState(t, q, qdots[k], None))
            t0 = time.perf_counter_ns(); ctrl.step(t, st); ts.append(time.perf_counter_ns() - t0)
        return ts[start:]
    out = {"p": [], "qdot": []}
    for _ in range(args.rounds):
        for kind in ("p", "qdot"):
            out[kind] += run(kind)
    mp, mq = np.median(out["p"]) / 1e3, np.median(out["qdot"]) / 1e3
    print(f"serial arm, IOC defaults, states t in [1, 1.5] s, {args.rounds} alternating rounds:")
    print(f"  step() with (q, p)     {mp:8.2f} us")
    print(f"  step() with (q, qdot)  {mq:8.2f} us   ratio {mq / mp:.2f}")


if __name__ == "__main__":
    main()
