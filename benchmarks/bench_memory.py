"""Benchmark: peak memory and time per step of a long ``simulate`` of the serial arm.

Runs ``simulate`` of the paper's serial arm (uncontrolled, from q0 at rest, eta = 0.002 s;
``--disturbance`` adds eq (55), which pumps energy into the arm until a Newton step fails
after ~150 000 steps)
for ``--steps`` steps (default 10^6, i.e. 2000 s of simulated time) and prints

* the peak resident set size of the process (``resource.getrusage(RUSAGE_SELF).ru_maxrss``),
  before and after the run, against the target of 2 GiB;
* the bytes per step of the stored trajectory (the Result's arrays);
* wall time per step of the stepping loop (``metadata["wall_time_s"]``) and of the whole call
  (including the chunked post-processing: velocities from momenta, energies, outputs).

Before the chunked post-processing, 10^6 steps needed about 11 GiB (12 KiB per step of
(N, n+s, n+s) temporaries) and ended in an untyped error.  Since issue 11 the steps run in C
chunks (``sioc_step_rows``) and the post-processing in generated C
(:mod:`sioc.compiled.postprocess`, no temporaries; through CasADi it took 195 s for 10^6 rows).

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_memory.py [--steps N] [--json FILE]``.
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import numpy as np


def _peak_rss_bytes() -> int:
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(r) * (1 if sys.platform == "darwin" else 1024)     # kB on Linux, bytes on macOS


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--disturbance", action="store_true", help="apply the eq (55) disturbance")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    from sioc.compiled import compile_model, consistent_initial_state
    from sioc.integrators import StepOptions, simulate
    from sioc.robots import serial_arm

    cm = compile_model(serial_arm())
    st = consistent_initial_state(cm)
    eta = 0.002
    dist = (lambda t: np.array([np.sin(t), 1.0 - np.cos(t)])) if args.disturbance else None
    simulate(cm, 10 * eta, options=StepOptions(eta=eta), initial_state=st, disturbance=dist)   # warm-up
    before = _peak_rss_bytes()
    c0 = time.perf_counter()
    res = simulate(cm, args.steps * eta, options=StepOptions(eta=eta), initial_state=st, disturbance=dist)
    total = time.perf_counter() - c0
    peak = _peak_rss_bytes()
    stored = sum(getattr(res, k).nbytes for k in res.names)
    N = res.metadata["steps"]
    out = {"steps": N, "status": str(res.status), "peak_rss_GiB": peak / 2**30,
           "peak_rss_before_run_GiB": before / 2**30, "stored_trajectory_GiB": stored / 2**30,
           "stored_bytes_per_step": stored / (N + 1), "loop_us_per_step": 1e6 * res.metadata["wall_time_s"] / N,
           "total_us_per_step": 1e6 * total / N, "post_processing_s": total - res.metadata["wall_time_s"],
           "max_abs_phi": float(res.phi_max.max()),
           "target_peak_rss_GiB": 2.0}
    print(f"simulate serial arm, {N} steps (eta = {eta} s, {N * eta:g} s simulated), status {res.status}")
    print(f"  peak RSS {out['peak_rss_GiB']:.3f} GiB (before the run {out['peak_rss_before_run_GiB']:.3f} GiB; "
          f"target <= 2 GiB: {'met' if out['peak_rss_GiB'] <= 2.0 else 'NOT met'})")
    print(f"  stored trajectory {out['stored_trajectory_GiB']:.3f} GiB ({out['stored_bytes_per_step']:.0f} B per step)")
    print(f"  time per step: loop {out['loop_us_per_step']:.2f} us, whole call {out['total_us_per_step']:.2f} us "
          f"(post-processing {out['post_processing_s']:.1f} s)")
    print(f"  max |Phi| {out['max_abs_phi']:.2e}")
    if res.status != "completed":
        print(f"  {res.message}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return out


if __name__ == "__main__":
    main()
