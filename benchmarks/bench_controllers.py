"""Benchmark: per-step time of every controller on both robots, measured in one run.

Each controller closes the loop on the internal symplectic plant (serial arm: circle eq (54)
with the disturbances of eq (55); delta robot, translational variant: helix eq (58)); the
time of every ``step`` call along the run is recorded by ``run_closed_loop`` and summarized
as median and p99 (the first ``--skip`` steps - solver warm-up - are left out).  When
``.venv-peers`` exists, ``benchmarks/bench_peers.py`` runs there as a subprocess and its
acados figure is added.  Prints a table and the ratios IOC/PD and IOC/acados; ``--json``
writes everything to a file.

Run: ``.venv/bin/python benchmarks/bench_controllers.py [--t-final 4] [--json out.json]``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _stats(res, skip):
    cpu = res.cpu_s[1 + skip:]
    cpu = cpu[np.isfinite(cpu)]
    e = np.linalg.norm(res.error[len(res.t) // 2:], axis=1)
    return {"median_us": float(np.median(cpu) * 1e6), "p99_us": float(np.percentile(cpu, 99) * 1e6),
            "steps": int(cpu.size), "status": res.status, "failures": 0,
            "late_error_rms_m": float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")}


def run_peer(t_final: float) -> dict:
    py = ROOT / ".venv-peers" / "bin" / "python"
    if not py.exists():
        return {"available": False, "reason": ".venv-peers does not exist (make bench-peers)"}
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), SIOC_CACHE_DIR=str(ROOT / ".sioc_cache"))
    proc = subprocess.run([str(py), str(ROOT / "benchmarks" / "bench_peers.py"), "--t-final", str(t_final)],
                          capture_output=True, text=True, env=env, cwd=str(ROOT), timeout=3600)
    for line in proc.stdout.splitlines()[::-1]:
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    return {"available": False, "reason": f"bench_peers.py printed no result (exit {proc.returncode}): "
                                          f"{proc.stderr.strip()[-400:]}"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=4.0, help="length of each closed loop (s)")
    ap.add_argument("--skip", type=int, default=10, help="warm-up steps left out of the statistics")
    ap.add_argument("--no-peer", action="store_true", help="do not run the acados peer")
    ap.add_argument("--peer-t-final", type=float, default=20.0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    os.environ.setdefault("SIOC_CACHE_DIR", str(ROOT / ".sioc_cache"))
    from sioc.compiled import compile_model
    from sioc.controllers.references import Circle, Helix
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.reproduce.comparison import DELTA_CONTROLLERS, SERIAL_CONTROLLERS, _make
    from sioc.robots import paper_disturbance
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    from sioc.robots import delta_robot, serial_arm

    T = args.t_final
    out = {"t_final_s": T, "robots": {}}
    setups = [("serial_arm", compile_model(serial_arm()), Circle(), SERIAL_CONTROLLERS, 1e12, 50.0, paper_disturbance),
              ("delta", compile_model(delta_robot(variant="translational")), Helix(), DELTA_CONTROLLERS, 1e13, 200.0, None)]
    for robot, cm, ref, names, Q, bound, dist in setups:
        rows = {}
        for name in names:
            ctrl = _make(name, cm, ref, Q=Q, bound=bound, disturbance=dist, known=True, T=T, jit=True)
            plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10), disturbance=dist)
            res = run_closed_loop(ctrl, plant, T, reference=ref, disturbance=dist)
            rows[name] = _stats(res, args.skip)
            rows[name]["failures"] = int(getattr(ctrl, "failures", 0))
            print(f"{robot:10s} {name:11s} median {rows[name]['median_us']:9.1f} us   p99 {rows[name]['p99_us']:9.1f} us"
                  f"   ({rows[name]['steps']} steps, {res.status}, late |e| RMS {rows[name]['late_error_rms_m']:.2e} m)",
                  flush=True)
        pd = rows.get("PD+gravity", {}).get("median_us", float("nan"))
        ioc = rows["IOC"]["median_us"]
        out["robots"][robot] = {"controllers": rows, "ratio_IOC_over_PD": ioc / pd}
        print(f"{robot}: IOC / PD+gravity = {ioc / pd:.2f}")
    if not args.no_peer:
        peer = run_peer(args.peer_t_final)
        out["acados"] = peer
        if peer.get("available"):
            ioc = out["robots"]["serial_arm"]["controllers"]["IOC"]["median_us"]
            print(f"acados SQP-RTI (arm): solver median {peer['solve_median_us']:.1f} us, step median "
                  f"{peer['step_median_us']:.1f} us, C time_tot median {peer.get('acados_time_tot_median_us', float('nan')):.1f} us, "
                  f"RMS |e| 4-{args.peer_t_final:g} s {peer['rms_norm_m']:.2e} m")
            out["ratio_IOC_over_acados_step"] = ioc / peer["step_median_us"]
            out["ratio_IOC_over_acados_solver"] = ioc / peer["solve_median_us"]
            print(f"serial arm: IOC / acados step = {out['ratio_IOC_over_acados_step']:.2f}, "
                  f"IOC / acados solver = {out['ratio_IOC_over_acados_solver']:.2f}")
            for robot, row in peer.get("side_by_side", {}).items():   # same states, in the peer venv
                print(f"{robot} (same states, bench_peers.py): IOC / acados C = {row['ratio_c_ioc_over_acados']:.3f} "
                      f"({row['ioc_c_median_us']:.1f} / {row['acados_c_time_tot_median_us']:.1f} us), "
                      f"Python = {row['ratio_python_ioc_over_acados_step']:.3f} "
                      f"({row['ioc_python_step_median_us']:.1f} / {row['acados_python_step_median_us']:.1f} us)")
        else:
            print(f"acados peer not run: {peer.get('reason')}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
