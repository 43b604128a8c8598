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
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _replay import median_us, replay_ioc, replay_modes, replay_warm  # noqa: E402

os.environ.setdefault("SIOC_DIAGNOSTICS", "1")   # the diagnostics build of the model libraries (bench_phase, ioc_profile, ...)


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
        # the paper's method (its Fig 6 run) and the defaults (end-point velocity term, soft
        # start, extrapolated initial guess): each recorded state replayed in order through the
        # controller's Python side, only the C call timed: warm (10 calls per state and mode,
        # each from the workspace as the loop left it) and cold (one call per state, 3 passes;
        # benchmarks/_replay.py)
        st0 = consistent_initial_state(cm)
        reps = {}
        for label, opts in (("paper", IOCOptions.paper(Q_hat=1e13, R_hat=1.0, u_min=-200, u_max=200)),
                            ("defaults", IOCOptions(Q_hat=1e13, R_hat=1.0, u_min=-200, u_max=200))):
            ctrl = SymplecticIOC(cm, Helix(), opts)
            plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10))
            res = run_closed_loop(ctrl, plant, 2.0)
            k0 = int(np.searchsorted(res.t, 1.0))
            rep = replay_warm(ctrl, res, st0, reps=10, start=k0)
            rep["cold"] = replay_modes(ctrl, res, st0, modes=("auto",), rounds=3, start=k0)["auto"]
            rep["phases"] = replay_ioc(ctrl, res, st0, profile=True, start=k0)["phases"]
            rep["api_us"] = float(np.nanmedian(res.cpu_s)) * 1e6
            reps[label] = rep
        lib = ctrl.lib                 # sioc.compiled.binder.ModelLibrary
        in_use = "reference" if cm.sizes.m <= 3 else "transposed"
        ws = lib.workspace()
        q, p = res.q[600].copy(), res.p[600].copy()
        x = np.concatenate([q, ctrl._l1])
        # phases inside C: min over 200 interleaved samples of 20 calls (robust to the
        # preemptions of a shared machine)
        kinds = {0: "model evaluation F, J", 5: "LU factorization (in use)", 9: "LU, Crout table form",
                 6: "sparse solve", 7: "Ruiz scaling (per step)",
                 3: "zeta2 transposed", 4: "zeta2 reference (m solves)", 2: "dense LU + solve"}
        best = {k: np.inf for k in kinds}
        for _ in range(200):
            for kd in kinds:
                best[kd] = min(best[kd], lib.bench_phase(ws, kd, 20, q, p, x, 0.0, 0.002) / 1e3)
        print(f"delta robot ({variant}): n={n}, s={s}, Newton matrix {n+s}x{n+s}")
        for label, rep in reps.items():
            tt = np.array(rep["auto"]) / 1e3
            med = float(np.median(tt))
            what = "the paper's method" if label == "paper" else "the defaults"
            print(f"  IOC step (C via ctypes), {what}: median {med:8.2f} us   p99 {np.percentile(tt, 99):8.2f} us"
                  f"   median {np.median(rep['iterations']):.0f} iterations   = {100 * med / 2000:.2f} % of the 2 ms period"
                  f"   target <= 30 us; one cold call per state {median_us(rep['cold']):.2f} us")
            print(f"    mode in use (auto, m <= 3): {in_use}; same run, same states: reference (xi2 by m "
                  f"solves) {median_us(rep['reference']):.2f} us, transposed solves "
                  f"{median_us(rep['transposed']):.2f} us")
            print(f"    LCP pivots per step: median {np.median(rep['pivots']):.0f}, max {max(rep['pivots'])}")
            print("    per IOC iteration (in C, profiled replay, medians): "
                  + "  ".join(f"{k} {v:.2f}" for k, v in phase_medians(rep["phases"]).items()) + " us")
            print(f"    IOC step() Python API in the closed loop: median {rep['api_us']:.1f} us")
        print("  phases in C (min of 200 x 20 calls): "
              + "  ".join(f"{kinds[kd]} {v:.2f}" for kd, v in best.items()) + " us")


if __name__ == "__main__":
    main()
