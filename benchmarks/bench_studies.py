"""Throughput and memory of `sioc study` on this machine: the serial-arm and delta
robustness studies (100 + 100 cases) with 1 and with 2 LocalCluster workers.

    PYTHONPATH=src python benchmarks/bench_studies.py [--workers 1 2] [--out results/bench_studies]

First every distinct plant model of the two specs is built once in this process (the C
libraries land in ~/.cache/sioc, so neither timed run pays the builds); then, for each worker
count, one LocalCluster runs both studies into a fresh directory.  Reported: cases per minute
(cases / wall time of the two run_study calls, cluster start excluded), the speed-up, the
load average before and after (the machine is shared), and each worker's resident memory
over its cases (first / median / last case, MiB; from the rows' worker_rss_mb).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SPECS = [ROOT / "studies" / "serial_robustness.toml", ROOT / "studies" / "delta_robustness.toml"]


def warm(specs):
    from sioc.studies.case import compiled_model, run_case
    from sioc.studies.spec import load_spec
    seen = set()
    for s in specs:
        for c in load_spec(s).cases():
            k = (c.robot, c.robot_variant, c.mass_scale, c.inertia_scale, c.damping)
            if k not in seen:
                seen.add(k)
                compiled_model(c.robot, c.mass_scale, c.inertia_scale, c.damping, c.robot_variant)
                run_case(c.__class__(**{**c.as_dict(), "t_final": 2 * c.eta, "window_s": 0.0}))
    return len(seen)


def memory(rows):
    by = {}
    for r in sorted(rows, key=lambda r: r["finished_unix_s"]):
        by.setdefault(r["worker_pid"], []).append(r["worker_rss_mb"])
    return {str(pid): {"cases": len(v), "first_mb": round(v[0], 1), "median_mb": round(float(np.median(v)), 1),
                       "last_mb": round(v[-1], 1), "max_mb": round(max(v), 1)} for pid, v in by.items()}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", default=str(ROOT / "results" / "bench_studies"))
    ap.add_argument("--specs", nargs="+", default=[str(s) for s in SPECS])
    a = ap.parse_args()
    from distributed import Client
    from sioc.studies import StudyStore, load_spec, run_study
    from sioc.studies.runner import local_cluster
    t = time.perf_counter()
    n_models = warm(a.specs)
    print(f"warm-up: {n_models} distinct plant models built/loaded in {time.perf_counter() - t:.1f} s")
    report = {"cpus": os.cpu_count(), "runs": {}}
    for w in a.workers:
        out = Path(a.out) / f"w{w}"
        shutil.rmtree(out, ignore_errors=True)
        cluster = local_cluster(w)
        client = Client(cluster)
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        n = 0
        rows = []
        for s in a.specs:
            spec = load_spec(s)
            rep = run_study(spec, out / spec.name, client=client, progress=False)
            n += rep.written
            rows += StudyStore(out / spec.name).rows()
        wall = time.perf_counter() - t0
        load1 = os.getloadavg()
        client.close()
        cluster.close()
        status = {}
        for r in rows:
            status[r["status"]] = status.get(r["status"], 0) + 1
        report["runs"][w] = {"cases": n, "wall_s": round(wall, 1), "cases_per_minute": round(60 * n / wall, 1),
                             "loadavg_before": load0, "loadavg_after": load1, "by_status": status,
                             "case_wall_median_s": round(float(np.median([r["wall_s"] for r in rows])), 3),
                             "memory_per_worker": memory(rows)}
        print(json.dumps({w: report["runs"][w]}, indent=1))
    if 1 in report["runs"] and 2 in report["runs"]:
        report["speedup_2_over_1"] = round(report["runs"][2]["cases_per_minute"] / report["runs"][1]["cases_per_minute"], 2)
        print("speed-up (2 workers / 1 worker):", report["speedup_2_over_1"])
    Path(a.out).mkdir(parents=True, exist_ok=True)
    (Path(a.out) / "bench_studies.json").write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
