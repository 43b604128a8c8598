"""Benchmark: the chunked C loops of issue 11 side by side with the bare C steps (serial arm).

Prints, measured in one run (medians unless said otherwise):

* the bare C step (``sioc_step`` through its pre-resolved ctypes call), per step, over the
  states of an uncontrolled swing from q0;
* the C chunk loop (``sioc_step_rows``, one call per STEP_CHUNK steps) per step over the same
  swing, and ``simulate`` per step: its stepping loop (``metadata["wall_time_s"]`` / N) and the
  whole call (including the post-processing: velocities, energies, outputs), median over
  ``--repeats`` runs of ``--steps`` steps; the post-processing per row in C and through CasADi;
* the IOC C step (``sioc_ioc_step``) over closed-loop states of the paper's circle with the
  eq (55) disturbance, and ``SymplecticIOC.step()`` from Python on the same states;
* the closed loop IOC + internal plant per step: the generic protocol loop against the
  chunked C loop (wall time of the run loop / N and of the whole call), and the sum of the two
  C steps it contains;

with the ratios the issue's targets name (simulate <= 1.2x the bare C step; IOC step() via
Python <= 1.5x the IOC C step).  The load average (``/proc/loadavg``) is printed before and
after: the machine is shared, so compare ratios measured in one run.

With ``--chain N [N ...]`` it times instead, per spatial N-link chain (:func:`sioc.robots.spatial_chain`,
the chain of ``bench_scaling.py``), ``simulate`` of ``--chain-seconds`` s (default 1 s, eta = 2 ms:
500 steps) from rest under constant inputs (``check_eta=False``: eta omega_max is 0.09 / 0.14 at 32 / 64
links), the whole call against its stepping loop alone
(``metadata["wall_time_s"]``) of the same runs, medians over ``--repeats`` runs, and the ratio
(issue 24: the post-processing of a short run costs next to nothing in C).

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_loop.py [--steps N] [--repeats R] [--json FILE]``
or ``... bench_loop.py --chain 32 64 [--chain-seconds 1] [--repeats R]``.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import time

import numpy as np

os.environ.setdefault("SIOC_DIAGNOSTICS", "1")   # the diagnostics build of the model libraries (bench_phase, ioc_profile, ...)


def _load() -> str:
    try:
        with open("/proc/loadavg") as fh:
            return " ".join(fh.read().split()[:3])
    except OSError:
        return "?"


def _median_call_us(fun, reps: int, warm: int = 200) -> float:
    for _ in range(warm):
        fun()
    ts = np.empty(reps)
    pc = time.perf_counter_ns
    for i in range(reps):
        t0 = pc(); fun(); ts[i] = pc() - t0
    return float(np.median(ts) / 1e3)


def chain_simulate(ns, seconds: float, repeats: int, eta: float = 0.002) -> dict:
    """simulate of ``seconds`` s on spatial N-link chains: whole call and stepping loop per run."""
    from sioc.compiled import compile_model, consistent_initial_state
    from sioc.integrators import StepOptions, simulate
    from sioc.robots import spatial_chain
    out = {"load_before": _load()}
    opts = StepOptions(eta=eta)
    for k in ns:
        cm = compile_model(spatial_chain(k))
        st0 = consistent_initial_state(cm)
        u = np.full(cm.sizes.m, 0.05)

        def run(t_final):
            c0 = time.perf_counter()
            res = simulate(cm, t_final, options=opts, initial_state=st0, inputs=lambda t: u, check_eta=False)
            total = time.perf_counter() - c0
            assert res.status == "completed", res.message
            return total, res.metadata["wall_time_s"], len(res.t) - 1
        run(10 * eta)                                  # build and load the library outside the timings
        rows = [run(seconds) for _ in range(repeats)]
        N = rows[0][2]
        tot = float(np.median([r[0] for r in rows]))
        loop = float(np.median([r[1] for r in rows]))
        out[f"chain{k}"] = {"n": cm.sizes.n, "s": cm.sizes.s, "steps": N, "total_ms": 1e3 * tot,
                            "loop_ms": 1e3 * loop, "ratio": tot / loop, "runs": rows}
        print(f"chain{k} (n = {cm.sizes.n}, s = {cm.sizes.s}): simulate {seconds:g} s, eta = {eta} s ({N} steps), "
              f"median of {repeats} runs: whole call {1e3 * tot:8.2f} ms ({1e3 * tot / N:.3f} ms per step), "
              f"stepping loop {1e3 * loop:8.2f} ms ({1e3 * loop / N:.3f} ms per step); ratio {tot / loop:.3f}"
              "   target <= 1.5", flush=True)
    out["load_after"] = _load()
    print(f"load average before {out['load_before']}, after {out['load_after']}")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="steps of each simulate run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--loop-seconds", type=float, default=2.0, help="closed-loop run length (s)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--chain", type=int, nargs="+", default=None,
                    help="time simulate on spatial chains of these sizes instead (see the docstring)")
    ap.add_argument("--chain-seconds", type=float, default=1.0, help="simulated time of each chain run (s)")
    args = ap.parse_args(argv)
    if args.chain:
        out = chain_simulate(args.chain, args.chain_seconds, args.repeats)
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(out, fh, indent=2)
        return out
    from sioc.compiled import compile_model, consistent_initial_state
    from sioc.compiled.postprocess import post_library, postprocess_rows
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.controllers.references import Circle
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.robots import paper_disturbance
    from sioc.integrators import StepOptions, SymplecticStepper, simulate
    sim_mod = importlib.import_module("sioc.integrators.simulate")
    from sioc.interfaces import PlantState
    from sioc.plants import InternalPlant
    from sioc.robots import serial_arm

    out = {"load_before": _load()}
    cm = compile_model(serial_arm())
    st0 = consistent_initial_state(cm)
    eta = 0.002
    N = args.steps
    opts = StepOptions(eta=eta)
    post_library(cm)                                  # build outside the timings
    simulate(cm, 20 * eta, options=opts, initial_state=st0)

    # ---- simulate: whole call, loop, per-step path
    runs = []
    for _ in range(args.repeats):
        c0, p0 = time.perf_counter(), time.process_time()
        res = simulate(cm, N * eta, options=opts, initial_state=st0)
        total, cpu = time.perf_counter() - c0, time.process_time() - p0
        runs.append((res.metadata["wall_time_s"] / N, total / N, cpu / N))
    out["simulate_loop_us"] = 1e6 * float(np.median([r[0] for r in runs]))
    out["simulate_total_us"] = 1e6 * float(np.median([r[1] for r in runs]))
    out["simulate_total_cpu_us"] = 1e6 * float(np.median([r[2] for r in runs]))
    Nps = min(N, 5000)
    per = []
    for _ in range(args.repeats):
        r2 = simulate(cm, Nps * eta, options=opts, initial_state=st0, chunked=False)
        per.append(r2.metadata["wall_time_s"] / Nps)
    out["simulate_per_step_path_loop_us"] = 1e6 * float(np.median(per))

    # ---- the bare C step on the swing's states (each call timed), the chunk loop per step
    stepper = SymplecticStepper(cm, opts)
    hot = stepper._hot
    f, a = hot.func, list(hot.args)
    ks = np.linspace(0, N - 1, 2000).astype(int)
    pc = time.perf_counter_ns
    times = []
    for k in ks:
        np.copyto(stepper._qk, res.q[k]); np.copyto(stepper._pk, res.p[k]); np.copyto(stepper._lk, res.lam[k])
        a[4] = res.t[k]
        for _ in range(5):
            t0 = pc(); f(*a); times.append(pc() - t0)
    times = np.array(times) / 1e3
    out["bare_c_step_median_us"] = float(np.median(times))
    out["bare_c_step_mean_us"] = float(np.mean(times))
    out["ctypes_noop_us"] = _median_call_us(stepper.lib.noop, 20000)
    Q, P, L = res.q.copy(), res.p.copy(), res.lam.copy()
    stepper.bind_trajectory(Q, P, L)
    rows = stepper.bind_rows(res.t.copy(), np.zeros((N + 1, cm.sizes.m)), np.zeros((N + 1, cm.sizes.d)),
                             np.zeros(N + 1), np.zeros(N + 1, dtype=np.int32), sim_mod.STEP_CHUNK)
    chunk_t, chunk_cpu = [], []
    for _ in range(args.repeats):
        c0, p0 = time.perf_counter(), time.process_time()
        for k0 in range(0, N, sim_mod.STEP_CHUNK):
            st, done = rows.call(k0, min(sim_mod.STEP_CHUNK, N - k0))
            assert st == 0
        chunk_t.append((time.perf_counter() - c0) / N)
        chunk_cpu.append((time.process_time() - p0) / N)
    out["c_chunk_loop_us"] = 1e6 * float(np.median(chunk_t))
    out["c_chunk_loop_cpu_us"] = 1e6 * float(np.median(chunk_cpu))
    # the same two, less exposed to preemption on a loaded machine: the median over chunks of
    # one chunk's time per step, and the median over many short simulate runs
    per_chunk = []
    for _ in range(args.repeats):
        for k0 in range(0, N - sim_mod.STEP_CHUNK + 1, sim_mod.STEP_CHUNK):
            c0 = time.perf_counter()
            rows.call(k0, sim_mod.STEP_CHUNK)
            per_chunk.append((time.perf_counter() - c0) / sim_mod.STEP_CHUNK)
    out["c_chunk_loop_median_chunk_us"] = 1e6 * float(np.median(per_chunk))
    Ns = 4100                             # short runs (4100 steps each)
    short = []
    for _ in range(4 * args.repeats + 1):
        c0 = time.perf_counter()
        simulate(cm, Ns * eta, options=opts, initial_state=st0)
        short.append((time.perf_counter() - c0) / Ns)
    out["simulate_total_short_runs_median_us"] = 1e6 * float(np.median(short))
    out["short_run_steps"] = Ns

    # ---- post-processing per row: C against CasADi
    M = min(len(res.t), 20000)
    q, p, t = res.q[:M], res.p[:M], res.t[:M]
    qd, T, V, y = np.empty((M, cm.sizes.n)), np.empty(M), np.empty(M), np.empty((M, cm.sizes.r))
    best = np.inf
    for _ in range(args.repeats):
        c0 = time.perf_counter()
        postprocess_rows(cm, q, p, t, qdot=qd, kinetic=T, potential=V, y=y)
        best = min(best, time.perf_counter() - c0)
    out["post_c_us_per_row"] = 1e6 * best / M
    out["post_c_dense_fallback_rows"] = post_library(cm).fallbacks
    Mc = min(M, 4000)
    c0 = time.perf_counter()
    qd2 = sim_mod.velocities_from_momenta(cm, q[:Mc], p[:Mc], t[:Mc])
    sim_mod.energies(cm, q[:Mc], qd2)
    sim_mod.outputs(cm, q[:Mc])
    out["post_casadi_us_per_row"] = 1e6 * (time.perf_counter() - c0) / Mc

    # ---- IOC: C step and step() via Python on closed-loop states
    def pair():
        c = SymplecticIOC(cm, Circle(), IOCOptions.paper(), disturbance=paper_disturbance)
        pl = InternalPlant(cm, StepOptions(eta=eta, eps=1e-10), disturbance=paper_disturbance)
        return c, pl
    ctrl, plant = pair()
    cl = run_closed_loop(ctrl, plant, 4.0, chunked=False)
    kk = np.linspace(600, len(cl.t) - 2, 48).astype(int)
    c_times, py_times = [], []
    for k in kk:
        ctrl.reset(st0)
        ctrl.k = 1
        state = PlantState(cl.t[k], cl.q[k].copy(), np.zeros(cm.sizes.n), cl.p[k].copy())
        ctrl.step(cl.t[k], state)                     # buffers at this state
        lam = ctrl._lk.copy()
        fa = list(ctrl._hot_plain.args); fa[4] = cl.t[k]
        fi = ctrl._hot_plain.func
        for _ in range(30):
            ctrl._lk[:] = lam
            t0 = pc(); fi(*fa); c_times.append(pc() - t0)
        for _ in range(30):
            ctrl._lk[:] = lam
            t0 = pc(); ctrl.step(cl.t[k], state); py_times.append(pc() - t0)
    out["ioc_c_step_us"] = float(np.median(c_times) / 1e3)
    out["ioc_step_python_us"] = float(np.median(py_times) / 1e3)

    # ---- closed loop per step: generic against chunked
    gen, chk, gen_tot, chk_tot, gen_cpu, chk_cpu = [], [], [], [], [], []
    Ncl = int(round(args.loop_seconds / eta))
    for _ in range(max(1, args.repeats // 2 + 1)):
        for chunked, acc, tot, cpu in ((False, gen, gen_tot, gen_cpu), (True, chk, chk_tot, chk_cpu)):
            c, pl = pair()
            c0 = time.perf_counter()
            r = run_closed_loop(c, pl, args.loop_seconds, chunked=chunked)
            tot.append((time.perf_counter() - c0) / Ncl)
            acc.append(r.metadata["wall_time_s"] / Ncl)
            cpu.append(float(np.mean(r.cpu_s[1:])))
            assert r.status == "completed" and r.metadata["loop"] == ("chunked" if chunked else "generic")
    out["closed_loop_generic_controller_mean_us"] = 1e6 * float(np.median(gen_cpu))
    out["closed_loop_chunked_controller_mean_us"] = 1e6 * float(np.median(chk_cpu))
    out["closed_loop_generic_us"] = 1e6 * float(np.median(gen))
    out["closed_loop_chunked_us"] = 1e6 * float(np.median(chk))
    out["closed_loop_generic_total_us"] = 1e6 * float(np.median(gen_tot))
    out["closed_loop_chunked_total_us"] = 1e6 * float(np.median(chk_tot))
    out["load_after"] = _load()

    b = out["bare_c_step_median_us"]
    print(f"serial arm (n = {cm.sizes.n}, s = {cm.sizes.s}), eta = {eta} s; load average before {out['load_before']}")
    print(f"  bare C step via ctypes (swing states)   median {b:7.2f} us  mean {out['bare_c_step_mean_us']:.2f} us"
          f"  (empty ctypes call {out['ctypes_noop_us']:.2f} us)")
    print(f"  C chunk loop (sioc_step_rows) per step       {out['c_chunk_loop_us']:7.2f} us   "
          f"ratio to bare C step {out['c_chunk_loop_us'] / b:.3f}")
    print(f"  simulate, stepping loop per step             {out['simulate_loop_us']:7.2f} us   "
          f"ratio {out['simulate_loop_us'] / b:.3f}")
    print(f"  simulate, whole call per step ({N} steps) {out['simulate_total_us']:7.2f} us   "
          f"ratio {out['simulate_total_us'] / b:.3f}   target <= 1.2")
    print(f"  CPU time per step (process_time, less exposed to the shared machine's load): C chunk loop "
          f"{out['c_chunk_loop_cpu_us']:.2f} us, simulate whole call {out['simulate_total_cpu_us']:.2f} us, "
          f"ratio {out['simulate_total_cpu_us'] / out['c_chunk_loop_cpu_us']:.3f}")
    cm_ = out["c_chunk_loop_median_chunk_us"]
    print(f"  medians less exposed to preemption: C chunk loop per step (median over chunks) {cm_:.2f} us; "
          f"simulate whole call per step (median of {4 * args.repeats + 1} runs of {out['short_run_steps']} steps) "
          f"{out['simulate_total_short_runs_median_us']:.2f} us; ratio {out['simulate_total_short_runs_median_us'] / cm_:.3f}"
          f", to the bare C step {out['simulate_total_short_runs_median_us'] / b:.3f}")
    print(f"  simulate per-step path (chunked=False) loop  {out['simulate_per_step_path_loop_us']:7.2f} us   "
          f"ratio {out['simulate_per_step_path_loop_us'] / b:.3f}")
    print(f"  post-processing per row: C {out['post_c_us_per_row']:.3f} us (best of {args.repeats}) "
          f"({out['post_c_dense_fallback_rows']} of {M} rows by the dense LU), CasADi {out['post_casadi_us_per_row']:.2f} us")
    ic = out["ioc_c_step_us"]
    print(f"  IOC C step (sioc_ioc_step)                   {ic:7.2f} us")
    print(f"  IOC step() via Python                        {out['ioc_step_python_us']:7.2f} us   "
          f"ratio {out['ioc_step_python_us'] / ic:.3f}   target <= 1.5")
    print(f"  closed loop ({args.loop_seconds:g} s from rest, start-up included) per step:")
    print(f"    generic loop   {out['closed_loop_generic_us']:8.2f} us (whole call {out['closed_loop_generic_total_us']:.2f} us);"
          f" controller step() mean {out['closed_loop_generic_controller_mean_us']:.2f} us")
    print(f"    chunked C loop {out['closed_loop_chunked_us']:8.2f} us (whole call {out['closed_loop_chunked_total_us']:.2f} us);"
          f" controller C time mean {out['closed_loop_chunked_controller_mean_us']:.2f} us")
    print(f"    ratio generic / chunked {out['closed_loop_generic_us'] / out['closed_loop_chunked_us']:.2f}; chunked per step"
          f" / (its C controller mean + bare C step) "
          f"{out['closed_loop_chunked_us'] / (out['closed_loop_chunked_controller_mean_us'] + b):.3f}")
    print(f"  load average after {out['load_after']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return out


if __name__ == "__main__":
    main()
