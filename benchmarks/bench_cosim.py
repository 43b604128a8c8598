"""Benchmark: the MuJoCo co-simulation overhead per sampling instant, beside the IOC step.

For the serial arm (circle of eq 54, eq 55 disturbances) and the delta robot
(translational variant, helix of eq 58), one closed loop IOC + MujocoPlant is run
and, per sampling instant (eta = 2 ms), the following are measured:

* ``advance``: the whole plant step = zero-order hold of u, ``substeps`` MuJoCo
  steps (RK4, 0.2 ms), state refresh, MuJoCo -> sioc map, constraint check, record;
* its parts, re-measured on the recorded states: the MuJoCo stepping alone and the
  state mapping alone (refresh + map + max |Phi| check);
* the IOC ``step()`` through its Python API (includes projecting the measured state
  onto the manifold, which the co-simulation makes necessary for closed chains).

Medians and 99th percentiles in microseconds.  Run:
``.venv/bin/python benchmarks/bench_cosim.py [--json out.json] [--integrator implicitfast]``.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def _stats(x):
    x = np.asarray(x, float) * 1e6
    return {"median_us": float(np.median(x)), "p99_us": float(np.percentile(x, 99)), "samples": int(x.size)}


def bench(robot: str, integrator: str = "RK4", substeps: int = 10, t_final: float | None = None) -> dict:
    import mujoco
    from sioc.compiled import compile_model
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.controllers.references import Circle, Helix
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.robots import paper_disturbance
    from sioc.plants.mujoco_plant import MujocoPlant
    from sioc.robots import delta_robot, serial_arm

    if robot == "serial_arm":
        cm = compile_model(serial_arm())
        # the paper's method: the co-simulation of the paper's runs (sioc.reproduce.cosim)
        opts, ref, dist, bound, T = IOCOptions.paper(), Circle(), paper_disturbance, 50.0, t_final or 3.0
    else:
        cm = compile_model(delta_robot(variant="translational"))
        opts = IOCOptions.paper(Q_hat=1e13, R_hat=1.0, u_min=-200.0, u_max=200.0)
        ref, dist, bound, T = Helix(), None, 200.0, t_final or 2.0
    plant = MujocoPlant(cm, disturbance=dist, u_bound=bound, integrator=integrator, substeps=substeps)
    ctrl = SymplecticIOC(cm, ref, opts, disturbance=dist)
    res = run_closed_loop(ctrl, plant, T, disturbance=dist)
    if res.status != "completed":
        raise RuntimeError(res.message)
    skip = int(0.5 / plant.eta)              # leave out the start-up transient
    out = {"robot": robot, "integrator": integrator, "substeps": substeps, "mujoco_nv": int(plant.mj_model.nv),
           "mujoco_neq": int(plant.mj_model.neq), "steps": len(res.t) - 1,
           "advance": _stats(plant.advance_s[skip:]), "ioc_step_api": _stats(res.cpu_s[1 + skip:])}
    # parts, replayed on the recorded true states
    m, d = plant.mj_model, plant.data
    mj_times, map_times = [], []
    pc = time.perf_counter
    ks = np.linspace(skip, len(plant.true_q) - 2, 300).astype(int)
    for k in ks:
        plant.map.set_state(d, plant.true_q[k], plant.true_qdot[k], plant.times[k])
        d.ctrl[:] = res.u[k + 1]
        t0 = pc()
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        t1 = pc()
        plant._q_prev = plant.true_q[k]
        plant.t = plant.times[k + 1]
        plant._read()
        map_times.append(pc() - t1)
        mj_times.append(t1 - t0)
    out["mujoco_steps"] = _stats(mj_times)
    out["state_map_and_checks"] = _stats(map_times)
    out["cosim_overhead_over_ioc_median"] = out["advance"]["median_us"] / out["ioc_step_api"]["median_us"]
    return out


def main(argv=None):
    argv = list(argv or [])
    integrator = argv[argv.index("--integrator") + 1] if "--integrator" in argv else "RK4"
    results = []
    for robot in ("serial_arm", "delta"):
        r = bench(robot, integrator=integrator)
        results.append(r)
        print(f"{robot}: MuJoCo nv={r['mujoco_nv']}, {r['mujoco_neq']} equality constraints, "
              f"{integrator} x {r['substeps']} substeps per 2 ms ({r['steps']} sampling instants)")
        for key, label in (("advance", "plant advance (ZOH + MuJoCo + map)"),
                           ("mujoco_steps", "  MuJoCo stepping only"),
                           ("state_map_and_checks", "  state map + Phi check + record"),
                           ("ioc_step_api", "IOC step() (Python API)")):
            s = r[key]
            print(f"  {label:38s} median {s['median_us']:8.1f} us   p99 {s['p99_us']:8.1f} us")
        print(f"  co-simulation step / IOC step (medians)  {r['cosim_overhead_over_ioc_median']:.2f}")
    if "--json" in argv:
        Path(argv[argv.index("--json") + 1]).write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
