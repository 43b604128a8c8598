"""Benchmark: qdot from (q, p) at one state, the per-step work of InternalPlant.measured_state.

[M Phi_q^T; Phi_q 0][qdot; mu] = [p; -Phi_t] (eq 17): the dense solve of
``sioc.compiled.state_maps.velocity_from_momentum`` (generated state maps + numpy) against the
sparse KKT solve of the post-processing library through ``binder.PostVelocity`` (what the plant
uses), medians of 2000 calls, side by side, with their largest difference.  ``--compile-n N``
also times the generation + gcc of the state maps of the N-link chain in a fresh cache.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_state_velocity.py [--compile-n 64]``.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np


def _med_us(f, reps=2000):
    f()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter_ns(); f(); ts.append(time.perf_counter_ns() - t0)
    return float(np.median(ts)) / 1e3


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--compile-n", type=int, default=0)
    args = ap.parse_args()
    if args.compile_n:
        os.environ["SIOC_CACHE_DIR"] = tempfile.mkdtemp(prefix="sioc_sv_")
    from sioc.compiled import compile_model, consistent_initial_state
    from sioc.compiled.binder import PostVelocity
    from sioc.compiled.postprocess import post_library
    from sioc.compiled.state_maps import state_maps, velocity_from_momentum
    from sioc.robots import delta_robot, serial_arm, spatial_chain
    print(f"uptime: {os.popen('uptime').read().strip()}")
    if args.compile_n:
        cm = compile_model(spatial_chain(args.compile_n))
        t0 = time.perf_counter(); state_maps(cm); t1 = time.perf_counter()
        print(f"chain{args.compile_n}: state maps generated and compiled in {t1 - t0:.1f} s (fresh cache)")
        return
    for mk in (serial_arm, delta_robot, lambda: spatial_chain(8)):
        cm = compile_model(mk())
        st = consistent_initial_state(cm)
        q, p = st.q.copy(), st.p + 0.1
        maps, pv = state_maps(cm), PostVelocity(post_library(cm))
        dense = _med_us(lambda: velocity_from_momentum(cm, q, p, 0.0, maps))
        sparse = _med_us(lambda: pv(q, p, 0.0))
        d = np.abs(velocity_from_momentum(cm, q, p, 0.0, maps) - pv(q, p, 0.0)).max()
        print(f"{cm.model.name}: dense (state maps + numpy) {dense:.1f} us, sparse KKT (PostVelocity) "
              f"{sparse:.1f} us, ratio {dense / sparse:.1f}, max |difference| {d:.1e}")


if __name__ == "__main__":
    main()
