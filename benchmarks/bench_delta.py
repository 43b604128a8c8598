"""Benchmark: the full IOC step of the delta robot (paper V.B) and its split.

For both joint variants, states are recorded along a closed-loop run on the helix
(eq 58); each recorded step is replayed through the C IOC step (ctypes) and timed.
Split: model evaluation of F and J, LU factor + solve of the (n+s) x (n+s) Newton
matrix (both measured inside C), times the median iteration count.
Target: well under 5 % of the 2 ms sampling period (100 us).

Run: ``.venv/bin/python benchmarks/bench_delta.py``.
"""
from __future__ import annotations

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
        times, its = [], []
        pc = time.perf_counter_ns
        for k in range(len(res.t) - 1):
            ctrl._qk[:] = res.q[k]; ctrl._pk[:] = res.p[k]
            ctrl._yref[:] = ctrl.reference(res.t[k] + 0.002)
            args = list(ctrl._hot.args); args[4] = res.t[k]
            lam_k = ctrl._lk.copy()
            if res.t[k] >= 1.0:
                for _ in range(10):
                    ctrl._lk[:] = lam_k
                    t0 = pc(); ctrl._hot.func(*args); times.append(pc() - t0)
                its.append(int(ctrl._info[0]))
            else:
                ctrl._hot.func(*args)
            ctrl._lk[:] = ctrl._l1
        times = np.array(times) / 1e3
        lib = ctrl.lib                 # sioc.compiled.binder.ModelLibrary
        ws = lib.workspace()
        q, p = res.q[600].copy(), res.p[600].copy()
        x = np.concatenate([q, ctrl._l1])
        ev = lib.bench_phase(ws, 0, 20000, q, p, x, 0.0, 0.002) / 1e3
        lu = lib.bench_phase(ws, 1, 5000, q, p, x, 0.0, 0.002) / 1e3
        med = float(np.median(times))
        print(f"delta robot ({variant}): n={n}, s={s}, Newton matrix {n+s}x{n+s}")
        print(f"  IOC step (C via ctypes)  median {med:8.2f} us   p99 {np.percentile(times, 99):8.2f} us"
              f"   median {np.median(its):.0f} iterations   = {100 * med / 2000:.2f} % of the 2 ms period")
        print(f"    model evaluation F, J  {ev:8.2f} us per iteration")
        print(f"    LU factor + solve      {lu:8.2f} us per iteration")
        print(f"  IOC step() Python API in the closed loop: median {np.nanmedian(res.cpu_s) * 1e6:.1f} us")


if __name__ == "__main__":
    main()
