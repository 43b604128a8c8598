"""Benchmark: the full IOC step of the delta robot (paper V.B) and its split.

For both joint variants, states are recorded along a closed-loop run on the helix
(eq 58); each recorded step is replayed through the C IOC step (ctypes) and timed.
Side by side in the same run: the reference mode of the same library (xi2 = J^-1 B by
m solves, the implementation before the transposed output sensitivity).
Split: per IOC iteration from a profiled replay (``ioc_profile``), and model evaluation of
F and J, LU factor + solve of the (n+s) x (n+s) Newton matrix, zeta2 both ways (measured
inside C).  Target (issue 11): <= 30 us, 1.5 % of the 2 ms sampling period.

Run: ``.venv/bin/python benchmarks/bench_delta.py``.
"""
from __future__ import annotations

import os
import time

import numpy as np


def phase_medians(profiles) -> dict:
    """Median over the profiled IOC steps of each phase's time per iteration (us)."""
    keys = [k for k in profiles[0] if k != "iterations"]
    return {k: float(np.median([p[k] / max(1, p["iterations"]) for p in profiles])) / 1e3 for k in keys}


def main():
    from sioc.compiled import compile_model, consistent_initial_state
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.controllers.references import Helix
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    from sioc.robots import delta_robot

    print(f"uptime: {os.popen('uptime').read().strip()}")
    for variant, kw in (("translational", {}), ("paper, hanging", {"gravity": 9.8})):
        cm = compile_model(delta_robot(variant=variant.split(",")[0], **kw))
        n, s = cm.sizes.n, cm.sizes.s
        # the paper's method (its Fig 6 run); the C core is replayed directly below, without the
        # Python-side targets of the end-point velocity term of the IOCOptions defaults
        opts = IOCOptions.paper(Q_hat=1e13, R_hat=1.0, u_min=-200, u_max=200)
        ctrl = SymplecticIOC(cm, Helix(), opts)
        plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10))
        res = run_closed_loop(ctrl, plant, 2.0)
        st0 = consistent_initial_state(cm)
        ctrl.reset(st0)
        times = {"transposed": [], "reference": [], "auto": []}
        its, piv, phases = [], [], []
        pc = time.perf_counter_ns
        for prof in (False, True):
            ctrl.reset(st0)
            for k in range(len(res.t) - 1):
                ctrl._qk[:] = res.q[k]; ctrl._pk[:] = res.p[k]
                ctrl._yref[:] = ctrl._target(res.t[k] + 0.002)
                args = list(ctrl._hot_plain.args); args[4] = res.t[k]
                lam_k = ctrl._lk.copy()
                if res.t[k] >= 1.0:
                    # side by side: the transposed output sensitivity, the
                    # reference (xi2 = J^-1 B by m solves) and the mode in use (auto), interleaved per state
                    for mode in (("auto",) if prof else ("reference", "transposed", "auto")):
                        ctrl.lib.set_ioc_mode(ctrl._ws, mode, profile=prof)
                        for _ in range(1 if prof else 10):
                            ctrl._lk[:] = lam_k
                            t0 = pc(); ctrl._hot_plain.func(*args); t1 = pc()
                            if not prof:
                                times[mode].append(t1 - t0)
                            else:
                                phases.append(ctrl.lib.ioc_profile(ctrl._ws, reset=True))
                    if not prof:
                        its.append(int(ctrl._info[0])); piv.append(int(ctrl._info[3]))
                else:
                    ctrl._hot_plain.func(*args)
                ctrl._lk[:] = ctrl._l1
        lib = ctrl.lib                 # sioc.compiled.binder.ModelLibrary
        lib.set_ioc_mode(ctrl._ws, "auto")
        tt = np.array(times["auto"]) / 1e3
        tr = np.array(times["reference"]) / 1e3
        ttr = np.array(times["transposed"]) / 1e3
        in_use = "reference" if cm.sizes.m <= 3 else "transposed"
        ws = lib.workspace()
        q, p = res.q[600].copy(), res.p[600].copy()
        x = np.concatenate([q, ctrl._l1])
        # phases inside C: min over 200 interleaved samples of 20 calls (robust to the
        # preemptions of a shared machine)
        kinds = {0: "model evaluation F, J", 5: "LU factorization (in use)", 9: "LU, Crout table form",
                 8: "LU, left-looking form", 6: "sparse solve", 7: "Ruiz scaling (per step)",
                 3: "zeta2 transposed", 4: "zeta2 reference (m solves)", 2: "dense LU + solve"}
        best = {k: np.inf for k in kinds}
        for _ in range(200):
            for kd in kinds:
                best[kd] = min(best[kd], lib.bench_phase(ws, kd, 20, q, p, x, 0.0, 0.002) / 1e3)
        med, medr = float(np.median(tt)), float(np.median(tr))
        print(f"delta robot ({variant}): n={n}, s={s}, Newton matrix {n+s}x{n+s}")
        print(f"  IOC step (C via ctypes)  median {med:8.2f} us   p99 {np.percentile(tt, 99):8.2f} us"
              f"   median {np.median(its):.0f} iterations   = {100 * med / 2000:.2f} % of the 2 ms period"
              f"   target <= 30 us")
        print(f"  mode in use (auto, m <= 3): {in_use}; same run, same states: reference (xi2 by m "
              f"solves) {medr:.2f} us, transposed solves {np.median(ttr):.2f} us")
        print(f"  LCP pivots per step: median {np.median(piv):.0f}, max {max(piv)}")
        print("  per IOC iteration (in C, profiled replay, medians): "
              + "  ".join(f"{k} {v:.2f}" for k, v in phase_medians(phases).items()) + " us")
        print("  phases in C (min of 200 x 20 calls): "
              + "  ".join(f"{kinds[kd]} {v:.2f}" for kd, v in best.items()) + " us")
        print(f"  IOC step() Python API in the closed loop: median {np.nanmedian(res.cpu_s) * 1e6:.1f} us")


if __name__ == "__main__":
    main()
