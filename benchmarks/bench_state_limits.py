"""Benchmark: cost of one IOC step with and without joint limits on the serial arm.

One closed loop without limits (circle eq (54), internal plant, 1 s) gives the measured states;
every controller then steps from exactly those states (``step(t_k, state_k)`` in a loop, the
same order for all), interleaved round by round so that machine noise hits all cases alike.
Cases:

* ``off``        - the paper's method (joint_limits None),
* ``pos-static`` - position limits on J1, J2 that never bind (+-3 rad), look-ahead off: constant
                   rows, no per-step Python work (the cost of the rows in the C core alone),
* ``pos-far``    - the same with the look-ahead rows (default): bounds updated per step,
* ``pos-active`` - J1 limited to hi = 0.45 rad (active from ~0.45 s of the states on),
* ``pos+vel``    - as pos-active plus a velocity limit on J1.

Every case with a finite position limit updates its bounds per step from theta_k, thetadot_k
(the look-ahead rows; one output evaluation in C and a few numpy operations); the states carry
the plant's qdot, so no velocity is recovered from p.

Prints the median and p90 of the step time (microseconds) and the ratio to ``off``.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_state_limits.py [--rounds 5]``.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=1.0, help="length of the recorded loop (s)")
    ap.add_argument("--rounds", type=int, default=5, help="passes over the states per case")
    args = ap.parse_args(argv)
    os.environ.setdefault("SIOC_CACHE_DIR", str(ROOT / ".sioc_cache"))
    from sioc.compiled import compile_model, consistent_initial_state
    from sioc.controllers.base import PlantState
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.controllers.limits import StateLimits
    from sioc.controllers.references import Circle
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.integrators import StepOptions
    from sioc.integrators.simulate import velocities_from_momenta
    from sioc.plants import InternalPlant
    from sioc.robots import serial_arm

    arm = compile_model(serial_arm())
    inf = np.inf
    cases = {
        "off": None,
        "pos-static": StateLimits(position={"J1": (-3.0, 3.0), "J2": (-3.0, 3.0)}, lookahead=False),
        "pos-far": StateLimits(position={"J1": (-3.0, 3.0), "J2": (-3.0, 3.0)}),
        "pos-active": StateLimits(position={"J1": (-0.5, 0.45), "J2": (-inf, inf)}),
        "pos+vel": StateLimits(position={"J1": (-0.5, 0.45), "J2": (-inf, inf)}, velocity={"J1": 2.0}),
    }
    bounds = dict(u_min=-3000.0, u_max=3000.0)
    ref_ctrl = SymplecticIOC(arm, Circle(), IOCOptions(**bounds))
    res = run_closed_loop(ref_ctrl, InternalPlant(arm, StepOptions(eta=0.002, eps=1e-10)), args.t_final)
    qd = velocities_from_momenta(arm, res.q, res.p, res.t)      # the plant's velocities, as it reports them
    states = [PlantState(res.t[k], res.q[k], qd[k], res.p[k]) for k in range(len(res.t) - 1)]
    ctrls = {name: SymplecticIOC(arm, Circle(), IOCOptions(**bounds, joint_limits=lim))
             for name, lim in cases.items()}
    times = {name: [] for name in cases}
    active = {name: 0 for name in cases}
    init = consistent_initial_state(arm)
    for rnd in range(args.rounds):
        for name, ctrl in ctrls.items():
            ctrl.reset(init)
            for k, st in enumerate(states):
                t0 = time.perf_counter()
                ctrl.step(res.t[k], st)
                times[name].append(time.perf_counter() - t0)
                if rnd == 0 and ctrl.limits is not None:
                    lo, hi = ctrl.limit_bounds
                    th = np.array(ctrl.model.output(ctrl.prediction[0])).ravel()[-len(lo):]
                    active[name] += int(np.any(th >= hi - 1e-9) or np.any(th <= lo + 1e-9))
    base = np.median(times["off"])
    print(f"serial arm, {len(states)} states x {args.rounds} rounds, bounds +-3000 N m")
    print(f"{'case':12s} {'median us':>10s} {'p90 us':>10s} {'ratio':>7s} {'steps at a limit':>17s}")
    for name in cases:
        t = np.array(times[name]) * 1e6
        print(f"{name:12s} {np.median(t):10.1f} {np.percentile(t, 90):10.1f} "
              f"{np.median(times[name]) / base:7.2f} {active[name]:17d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
