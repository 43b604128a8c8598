"""Throughput and memory of `sioc study` on this machine: the serial-arm and delta
robustness studies (100 + 100 cases) with 1 and with 2 LocalCluster workers.

    PYTHONPATH=src python benchmarks/bench_studies.py [--workers 1 2] [--out results/bench_studies]

First every distinct plant model of the two specs is built once in this process (the C
libraries land in ~/.cache/sioc, so neither timed run pays the builds); then, for each worker
count, one LocalCluster runs both studies into a fresh directory.  Reported: cases per minute
(cases / wall time of the two run_study calls, cluster start excluded), the speed-up, the
load average before and after (the machine is shared), and each worker's memory over its
cases, from the rows: resident memory after the case (``worker_rss_mb``) and peak resident
memory so far (``worker_peak_rss_mb``, ru_maxrss), first / median / last / max (MiB), and
their growth over the worker's *steady* cases (MiB per 100 cases): the sum of the increments
over the cases that did not load a plant model new to that worker (a robustness grid loads
one per mass scale, 5 per spec here, a few MiB each; that is not growth over the study).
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
    """Build (or load from ~/.cache/sioc) every distinct plant model of the specs in this
    process, by a two-step run of one case per model, so the timed runs pay no C build."""
    from sioc.studies.case import run_case
    from sioc.studies.spec import load_spec
    seen = set()
    for s in specs:
        for c in load_spec(s).cases():
            k = (c.robot, c.robot_variant, c.robot_sha256, c.mass_scale, c.inertia_scale, c.damping)
            if k not in seen:
                seen.add(k)
                run_case(c.__class__(**{**c.as_dict(), "t_final": 2 * c.eta, "window_s": 0.0}))
    return len(seen)


def memory(rows):
    """Per worker pid: rss / peak rss first, median, last, max (MiB), and the growth over its
    steady cases (those whose plant model the worker had already loaded), per 100 cases."""
    by = {}
    for r in sorted(rows, key=lambda r: r["finished_unix_s"]):
        by.setdefault(r["worker_pid"], []).append(r)
    out = {}
    for pid, rs in by.items():
        rss = np.array([r["worker_rss_mb"] for r in rs], float)
        peak = np.array([r["worker_peak_rss_mb"] for r in rs], float)
        seen, steady = set(), []
        for i, r in enumerate(rs):
            model = (r["robot"], r.get("robot_variant", ""), r["mass_scale"], r["inertia_scale"], r["damping"])
            steady.append(i > 0 and model in seen)
            seen.add(model)
        steady = np.array(steady)
        n_steady = int(steady.sum())
        per100 = 100.0 / n_steady if n_steady else float("nan")
        d_rss, d_peak = np.diff(rss, prepend=rss[0]), np.diff(peak, prepend=peak[0])
        out[str(pid)] = {"cases": len(rs), "steady_cases": n_steady,
                         "rss_first_mb": round(rss[0], 1), "rss_median_mb": round(float(np.median(rss)), 1),
                         "rss_last_mb": round(rss[-1], 1), "rss_max_mb": round(float(rss.max()), 1),
                         "peak_first_mb": round(peak[0], 1), "peak_median_mb": round(float(np.median(peak)), 1),
                         "peak_last_mb": round(peak[-1], 1),
                         "rss_steady_growth_mb_per_100_cases": round(float(d_rss[steady].sum()) * per100, 2),
                         "peak_steady_growth_mb_per_100_cases": round(float(d_peak[steady].sum()) * per100, 2)}
    return out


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
