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
        opts = IOCOptions(Q_hat=1e13, R_hat=1.0, u_min=-200, u_max=200)
        ctrl = SymplecticIOC(cm, Helix(), opts)
        plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10))
        res = run_closed_loop(ctrl, plant, 2.0)
        st0 = consistent_initial_state(cm)
        ctrl.reset(st0)
        times = {"transposed": [], "reference": []}
        its, piv = [], []
        pc = time.perf_counter_ns
        for prof in (False, True):
            ctrl.reset(st0)
            for k in range(len(res.t) - 1):
                ctrl._qk[:] = res.q[k]; ctrl._pk[:] = res.p[k]
                ctrl._yref[:] = ctrl._target(res.t[k] + 0.002)
                args = list(ctrl._hot.args); args[4] = res.t[k]
                lam_k = ctrl._lk.copy()
                if res.t[k] >= 1.0:
                    # side by side: the transposed output sensitivity (default) and the
                    # reference (xi2 = J^-1 B by m solves), interleaved per state
                    for mode in (("transposed",) if prof else ("reference", "transposed")):
                        ctrl.lib.set_ioc_mode(ctrl._ws, mode, profile=prof)
                        for _ in range(1 if prof else 10):
                            ctrl._lk[:] = lam_k
                            t0 = pc(); ctrl._hot.func(*args); t1 = pc()
                            if not prof:
                                times[mode].append(t1 - t0)
                    if not prof:
                        its.append(int(ctrl._info[0])); piv.append(int(ctrl._info[3]))
                else:
                    ctrl._hot.func(*args)
                ctrl._lk[:] = ctrl._l1
        lib = ctrl.lib                 # sioc.compiled.binder.ModelLibrary
        phases = lib.ioc_profile(ctrl._ws, reset=True)
        lib.set_ioc_mode(ctrl._ws, "transposed")
        nit = max(1, phases.pop("iterations"))
        tt = np.array(times["transposed"]) / 1e3
        tr = np.array(times["reference"]) / 1e3
        ws = lib.workspace()
        q, p = res.q[600].copy(), res.p[600].copy()
        x = np.concatenate([q, ctrl._l1])
        ev = lib.bench_phase(ws, 0, 20000, q, p, x, 0.0, 0.002) / 1e3
        lu = lib.bench_phase(ws, 1, 5000, q, p, x, 0.0, 0.002) / 1e3
        zt = lib.bench_phase(ws, 3, 5000, q, p, x, 0.0, 0.002) / 1e3
        zr = lib.bench_phase(ws, 4, 5000, q, p, x, 0.0, 0.002) / 1e3
        med, medr = float(np.median(tt)), float(np.median(tr))
        print(f"delta robot ({variant}): n={n}, s={s}, Newton matrix {n+s}x{n+s}")
        print(f"  IOC step (C via ctypes)  median {med:8.2f} us   p99 {np.percentile(tt, 99):8.2f} us"
              f"   median {np.median(its):.0f} iterations   = {100 * med / 2000:.2f} % of the 2 ms period"
              f"   target <= 30 us")
        print(f"  reference IOC step (xi2 by m solves, same run) median {medr:8.2f} us"
              f"   ratio reference / transposed {medr / med:.2f}")
        print(f"  LCP pivots per step: median {np.median(piv):.0f}, max {max(piv)}")
        print("  per IOC iteration (in C, profiled replay): "
              + "  ".join(f"{k} {v / nit / 1e3:.2f}" for k, v in phases.items()) + " us")
        print(f"    model evaluation F, J  {ev:8.2f} us per iteration")
        print(f"    LU factor + solve      {lu:8.2f} us per iteration")
        print(f"    zeta2 = C J^-1 B       {zt:8.2f} us transposed, {zr:8.2f} us reference")
        print(f"  IOC step() Python API in the closed loop: median {np.nanmedian(res.cpu_s) * 1e6:.1f} us")


if __name__ == "__main__":
    main()
