"""Benchmark: the posture rows' lagged Hessian (``IOCOptions.posture_refresh``, issue 11).

For a redundant arm the IOC's defaults add one posture row per joint (r = 3 + m), so the
exact iteration computes zeta2 = C J^-1 B by r transposed solves and H = zeta2' Q zeta2 in
O(m^2 r): O(N^2) for the spatial N-link chain, against O(N) for the rest of the iteration.
With ``posture_refresh = K > 0`` the posture rows' part of H is recomputed at the first
iteration of every K-th step (and at the third and later iterations of a step) and reused
at the others, whose gradient stays exact (one solve and one transposed solve).

For each N this builds the chain once and runs one closed loop per K (the defaults otherwise,
internal plant); then it replays each loop's recorded states through its controller's C IOC
step (``benchmarks/_replay.py``, one cold call per state), every (N, K) once per round for
``--rounds`` rounds, so that the machine's speed changes hit every N and K alike, and prints
the median IOC step, its ratio to K = 0 (every iteration exact), the iterations, the largest
difference of u and q from the K = 0 loop, the IOC phases per iteration (a profiled pass per
round: medians, so with K = 10 the lagged iterations') and the cost exponent over N of each K.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_posture_refresh.py [--n 8 16 32 64]
[--refresh 0 1 10] [--t-final 0.3] [--rounds 5]`` (compiles the chain and its posture model
per N: about a minute at N = 64; ``SIOC_CACHE_DIR`` is honoured).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _replay import replay_ioc  # noqa: E402
from bench_scaling import ETA, fit_exponent, phase_medians, yardstick, plant_eps  # noqa: E402

os.environ.setdefault("SIOC_DIAGNOSTICS", "1")   # the diagnostics build of the model libraries (bench_phase, ioc_profile, ...)


def build(n: int, refresh: list[int], t_final: float):
    from sioc.compiled import compile_model, consistent_initial_state
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    from sioc.robots import spatial_chain
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cm = compile_model(spatial_chain(n))
        cm.library("midpoint")
    s0 = consistent_initial_state(cm)
    y0 = np.asarray(cm.output(s0.q), dtype=float).ravel()

    def ref(t):
        return y0 + 0.03 * np.array([np.sin(3 * t), 1 - np.cos(3 * t), 0.5 * np.sin(2 * t)])[:len(y0)]
    # the plant's tolerance as bench_scaling.py: 1e-9 beyond 500 unknowns (rounding floor)
    eps = plant_eps(cm.sizes.n + cm.sizes.s)
    runs = []
    for k in refresh:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ctrl = SymplecticIOC(cm, ref, IOCOptions(eta=ETA, Q_hat=1e8, R_hat=1.0, u_min=-50.0,
                                                     u_max=50.0, posture_refresh=k))
        res = run_closed_loop(ctrl, InternalPlant(cm, StepOptions(eta=ETA, eps=eps)), t_final,
                              check_eta=False)
        if res.status != "completed":
            raise RuntimeError(f"chain{n}, posture_refresh={k}: closed loop {res.status}")
        runs.append(dict(k=k, ctrl=ctrl, res=res, times=[], its=[], phases=[]))
    return dict(n=n, m=cm.sizes.m, s0=s0, runs=runs, build_s=time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[8, 16, 32, 64])
    ap.add_argument("--refresh", type=int, nargs="+", default=[0, 1, 10])
    ap.add_argument("--t-final", type=float, default=0.3)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    if 0 not in args.refresh:
        args.refresh = [0] + args.refresh
    medians = {k: [] for k in args.refresh}
    builds = [build(n, args.refresh, args.t_final) for n in args.n]
    print(yardstick(), "(before the rounds)", flush=True)
    # every (N, K) pass in each round, so that the VM's speed changes (about 1.5x within a
    # minute on this machine) hit every N alike and the exponent is a side-by-side figure too
    for _ in range(args.rounds):
        for b in builds:
            for r in b["runs"]:
                rep = replay_ioc(r["ctrl"], r["res"], b["s0"])
                r["times"] += rep["times"]; r["its"] += rep["iterations"]
                r["phases"] += replay_ioc(r["ctrl"], r["res"], b["s0"], profile=True)["phases"]
    print(yardstick(), "(after the rounds)", flush=True)
    for b in builds:
        n = b["n"]
        base = b["runs"][0]
        t_base = np.median(base["times"]) / 1e3
        print(f"chain{n} (m = {b['m']}, r = {3 + b['m']}; built and run in {b['build_s']:.0f} s), "
              f"{len(base['res'].t) - 1} steps x {args.rounds} rounds alternating:", flush=True)
        for r in b["runs"]:
            t = np.median(r["times"]) / 1e3
            medians[r["k"]].append(t)
            du = float(np.abs(r["res"].u - base["res"].u).max())
            dq = float(np.abs(r["res"].q - base["res"].q).max())
            print(f"  posture_refresh {r['k']:4d}: IOC step {t:8.1f} us ({t / t_base:4.2f}x)  "
                  f"iterations mean {np.mean(r['its']):.3f} max {max(r['its'])}  "
                  f"closed loop vs 0: max |du| {du:.1e} N m, max |dq| {dq:.1e}", flush=True)
            ph = phase_medians(r["phases"])       # per iteration, median over the steps
            print("      per iteration (us): " + "  ".join(f"{key} {v:.1f}" for key, v in ph.items()),
                  flush=True)
    if len(args.n) > 1:
        print("cost exponent over N = " + ", ".join(map(str, args.n)) + ": " + ", ".join(
            f"posture_refresh {k}: {fit_exponent(args.n, medians[k]):.2f}" for k in args.refresh))


if __name__ == "__main__":
    main()
