"""Where the time of one study case goes, as a warm worker runs it (issue 13: cases per minute).

    PYTHONPATH=src python benchmarks/profile_case.py [--repeat 3] [--top 25] [--case 37]

For one case of studies/serial_robustness.toml and one of studies/delta_robustness.toml
(default: case 37 of each, a perturbed plant with sensor noise), the case is first run once
(as a worker's first case of that plant model: imports, C library load, caches), then
``--repeat`` times: reported are the median of the row's ``wall_s`` (the whole case),
``loop_wall_s`` (the closed loop alone), their difference (the per-case overhead) and the
process CPU time per case (less sensitive than wall time to a shared, loaded machine).  Then
one more run under cProfile prints the ``--top`` functions by cumulative time, and the
driver's share: the time to write the row (:meth:`StudyStore.write_row`) and to pickle it
(what the worker sends back).
"""
from __future__ import annotations

import argparse
import cProfile
import io
import pickle
import pstats
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SPECS = [ROOT / "studies" / "serial_robustness.toml", ROOT / "studies" / "delta_robustness.toml"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--specs", nargs="+", default=[str(s) for s in SPECS])
    ap.add_argument("--case", type=int, default=37, help="index of the case in each spec")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--no-profile", action="store_true")
    a = ap.parse_args()
    from sioc.studies import StudyStore, load_spec, run_case
    import sioc.experiments.closed_loop as cl
    loops = []
    inner = cl.run_closed_loop

    def timed(*args, **kw):       # records the loop's own wall time (also for rows without loop_wall_s)
        res = inner(*args, **kw)
        loops.append(float(res.metadata["wall_time_s"]))
        return res
    cl.run_closed_loop = timed
    for s in a.specs:
        c = load_spec(s).cases()[a.case]
        t = time.perf_counter()
        run_case(c)
        first = time.perf_counter() - t
        loops.clear()
        rows, cpus = [], []
        for _ in range(a.repeat):
            c0 = time.process_time()
            rows.append(run_case(c))
            cpus.append(time.process_time() - c0)
        wall = float(np.median([r["wall_s"] for r in rows]))
        loop = float(np.median(loops))
        with tempfile.TemporaryDirectory() as d:
            store = StudyStore(d)
            store.prepare(resume=False, overwrite=False)
            t = time.perf_counter()
            for i, r in enumerate(rows):
                store.write_row({**r, "key": f"{r['key']}{i}"})
            write_ms = (time.perf_counter() - t) / len(rows) * 1e3
        t = time.perf_counter()
        for r in rows:
            pickle.loads(pickle.dumps(r))
        pickle_ms = (time.perf_counter() - t) / len(rows) * 1e3
        print(f"{Path(s).stem} case {a.case} ({c.robot}, mass x{c.mass_scale}, noise {c.noise_std:g} m, "
              f"delay {c.delay_steps}, {rows[0]['steps']} steps, status {rows[0]['status']}): first run "
              f"{first:.3f} s; median of {a.repeat}: case {wall:.3f} s, closed loop {loop:.3f} s, overhead "
              f"{wall - loop:.3f} s ({100 * (wall - loop) / wall:.1f} %); process CPU per case {np.median(cpus):.3f} s; "
              f"driver: write_row {write_ms:.2f} ms, "
              f"pickle round trip {pickle_ms:.3f} ms")
        if not a.no_profile:
            pr = cProfile.Profile()
            pr.enable()
            run_case(c)
            pr.disable()
            buf = io.StringIO()
            pstats.Stats(pr, stream=buf).sort_stats("cumulative").print_stats(a.top)
            print(buf.getvalue())


if __name__ == "__main__":
    main()
