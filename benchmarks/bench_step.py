"""Benchmark: one symplectic step and one IOC step of the serial arm, and their split.

Prints medians over many repetitions measured side by side in one run:
* the C step called through ctypes (what the simulator and the IOC wrapper call),
* its parts measured inside C (model evaluation of F and J; LU factor + solve),
* the ctypes call overhead (an empty C function), the Python wrapper overhead,
* one dense LU of the same (n+s) x (n+s) Newton matrix by LAPACK through SciPy.
The states are taken along a real closed-loop run (circle of eq 54 with eq 55
disturbances), so iteration counts are the ones the controller meets.

Run: ``make bench`` or ``.venv/bin/python benchmarks/bench_step.py``.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("SIOC_DIAGNOSTICS", "1")   # the diagnostics build of the model libraries (bench_phase, ioc_profile, ...)


def median_us(fun, reps=20000, warm=500):
    for _ in range(warm):
        fun()
    ts = np.empty(reps)
    pc = time.perf_counter_ns
    for i in range(reps):
        t0 = pc(); fun(); ts[i] = pc() - t0
    return float(np.median(ts) / 1e3), float(np.percentile(ts, 99) / 1e3)


def main(argv=None):
    import scipy.linalg as sla
    from sioc.compiled import compile_model, consistent_initial_state
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.controllers.references import Circle
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.integrators import StepOptions, SymplecticStepper
    from sioc.plants import InternalPlant
    from sioc.robots import serial_arm

    cm = compile_model(serial_arm())
    n, s = cm.sizes.n, cm.sizes.s
    dist = lambda t: np.array([np.sin(t), 1 - np.cos(t)])
    # states along a closed loop: 4 s of the paper's circle, with the paper's method (the
    # step time compared with the paper's 448 us; the C core is called directly below, without
    # the Python-side targets of the end-point velocity term of the IOCOptions defaults)
    ctrl = SymplecticIOC(cm, Circle(), IOCOptions.paper(), disturbance=dist)
    plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10), disturbance=dist)
    res = run_closed_loop(ctrl, plant, 4.0, disturbance=dist)
    ks = np.linspace(600, len(res.t) - 2, 64).astype(int)   # after start-up saturation
    st0 = consistent_initial_state(cm)
    lam = np.array(st0.lam)

    stepper = SymplecticStepper(cm, StepOptions(eta=0.002))
    lib = stepper.lib                  # sioc.compiled.binder.ModelLibrary
    ws = lib.workspace()
    out = {}

    # --- uncontrolled step: the raw C call, then the Python wrapper (validation + copies)
    q, p = res.q[ks[0]].copy(), res.p[ks[0]].copy()
    np.copyto(stepper._qk, q); np.copyto(stepper._pk, p); np.copyto(stepper._lk, lam)
    hot = stepper._hot                 # pre-resolved sioc_step (binder.HotCall)
    cfun, args = hot.func, list(hot.args)
    args[4] = res.t[ks[0]]
    out["step_c_us"], out["step_c_p99_us"] = median_us(lambda: cfun(*args))
    iters = int(stepper._info[0]) if cfun(*args) == 0 else -1
    out["step_iterations"] = iters
    out["step_hotcall_us"], _ = median_us(lambda: hot(res.t[ks[0]]))
    out["step_python_us"], _ = median_us(lambda: stepper.step(q, p, lam, res.t[ks[0]]), reps=5000)
    x = np.concatenate([q, lam]); sig = np.zeros(2)
    reps = 200000
    out["eval_F_J_ns"] = lib.bench_phase(ws, 0, reps, q, p, x, 0.0, 0.002, sig)
    out["lu_factor_solve_ns"] = lib.bench_phase(ws, 1, reps, q, p, x, 0.0, 0.002, sig)
    out["ctypes_call_ns"] = median_us(lib.noop)[0] * 1e3
    F, Jm = lib.eval_newton(ws, q, p, x, 0.0, 0.002, sig)
    out["scipy_lu_factor_us"], _ = median_us(lambda: sla.lu_factor(Jm, check_finite=False), reps=5000)
    out["scipy_lu_factor_solve_us"], _ = median_us(
        lambda: sla.lu_solve(sla.lu_factor(Jm, check_finite=False), F, check_finite=False), reps=5000)

    # --- full IOC step (Newton + LCP) on closed-loop states: each recorded state replayed
    # in order through the controller's own Python side, only the C call timed: warm (20 calls
    # per state and mode, each from the workspace as the loop left it) and cold (one call per
    # state, 3 passes) (benchmarks/_replay.py); the paper's method and the defaults (end-point
    # velocity term, soft start, extrapolated guess)
    sys.path.insert(0, str(Path(__file__).parent))
    from _replay import median_us as med_ns, replay_ioc, replay_modes, replay_warm
    runs = {"paper": (ctrl, res)}
    dctrl = SymplecticIOC(cm, Circle(), IOCOptions(), disturbance=dist)
    runs["defaults"] = (dctrl, run_closed_loop(dctrl, InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10),
                                                                    disturbance=dist), 4.0, disturbance=dist))
    out["ioc_mode_in_use"] = "reference" if cm.sizes.m <= 3 else "transposed"
    out["ioc"] = {}
    for label, (c, r) in runs.items():
        rep = replay_warm(c, r, st0, reps=20, start=int(ks[0]))
        cold = replay_modes(c, r, st0, modes=("auto",), rounds=3, start=int(ks[0]))
        prof = replay_ioc(c, r, st0, profile=True, start=int(ks[0]))
        tt = np.array(rep["auto"]) / 1e3
        ph = prof["phases"]
        keys = [k for k in ph[0] if k != "iterations"]
        out["ioc"][label] = {
            "c_us": float(np.median(tt)), "c_p99_us": float(np.percentile(tt, 99)),
            "reference_c_us": med_ns(rep["reference"]),
            "transposed_c_us": med_ns(rep["transposed"]),
            "iterations": float(np.median(rep["iterations"])), "cold_c_us": med_ns(cold["auto"]),
            "phase_us": {k: float(np.median([p[k] / max(1, p["iterations"]) for p in ph])) / 1e3 for k in keys}}
    out["ioc_step_c_us"] = out["ioc"]["paper"]["c_us"]
    k0 = ks[0]
    from sioc.controllers.base import PlantState
    stt = PlantState(res.t[k0], res.q[k0], np.zeros(n), res.p[k0])
    def api():
        ctrl._lk[:] = ctrl._l1
        ctrl.step(res.t[k0], stt)
    out["ioc_step_python_api_us"], _ = median_us(api, reps=5000)
    out["ioc_closed_loop_step_api_median_us"] = float(np.median(res.cpu_s[1:]) * 1e6)
    out["ioc_closed_loop_iterations_median"] = float(np.median(res.iterations[ks]))

    print(f"uptime: {os.popen('uptime').read().strip()}")
    print(f"serial arm: n={n}, s={s}, Newton matrix {n+s}x{n+s}")
    print(f"  symplectic step (C via ctypes)   median {out['step_c_us']:7.2f} us  p99 {out['step_c_p99_us']:.2f} us"
          f"  ({iters} Newton iterations)   target <= 10 us")
    print(f"    model evaluation F, J (in C)   {out['eval_F_J_ns']/1e3:7.2f} us per iteration")
    print(f"    LU factor + solve (in C)       {out['lu_factor_solve_ns']/1e3:7.2f} us per iteration")
    print(f"    ctypes call overhead           {out['ctypes_call_ns']/1e3:7.2f} us")
    print(f"    via binder HotCall(t)          {out['step_hotcall_us']:7.2f} us")
    print(f"    Python wrapper step()          {out['step_python_us']:7.2f} us (validation + copies)")
    print(f"  scipy.linalg.lu_factor same J    {out['scipy_lu_factor_us']:7.2f} us"
          f"  (factor+solve {out['scipy_lu_factor_solve_us']:.2f} us)")
    print(f"  ratio step_c / scipy LU factor   {out['step_c_us']/out['scipy_lu_factor_us']:7.2f}")
    for label, d in out["ioc"].items():
        what = "the paper's method" if label == "paper" else "the defaults"
        print(f"  IOC step Newton+LCP (C), {what:18s} median {d['c_us']:7.2f} us  p99 {d['c_p99_us']:.2f} us"
              f"  (median {d['iterations']:.0f} iterations, states t in [1.2, 4] s)   target <= 10 us;"
              f" one cold call per state {d['cold_c_us']:.2f} us")
        print(f"    mode in use (auto, m <= 3): {out['ioc_mode_in_use']}; same run, same states: "
              f"reference (xi2 by m solves) {d['reference_c_us']:.2f} us, transposed solves {d['transposed_c_us']:.2f} us")
        print("    per IOC iteration (in C, profiled replay, medians): "
              + "  ".join(f"{k} {v:.2f}" for k, v in d["phase_us"].items()) + " us")
    print(f"  IOC step() Python API (paper)    {out['ioc_step_python_api_us']:7.2f} us  (repeated calls at one "
          "state; step() / C step side by side over the same states: bench_step_defaults.py)")
    print(f"  IOC in closed loop (API, median) {out['ioc_closed_loop_step_api_median_us']:7.2f} us"
          f"  (median iterations {out['ioc_closed_loop_iterations_median']:.0f})")
    if argv and "--json" in argv:
        Path(argv[argv.index("--json") + 1]).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
