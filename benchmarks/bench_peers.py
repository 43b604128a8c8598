"""Peer benchmark: the acados SQP-RTI NMPC (sioc.controllers.acados_peer) closing the loop on
the serial arm's circle (eq 54) with the disturbances of eq (55).

Runs inside ``.venv-peers`` (``make bench-peers``, or ``bash scripts/setup_peers.sh`` then
``PYTHONPATH=src .venv-peers/bin/python benchmarks/bench_peers.py``).  The plant is a plant
of its own: classical RK4 with ``--substeps`` steps per sampling period of the same
joint-space ODE (inputs held, the disturbance sampled at the RK4 stage times).  Prints the
per-step median / p99 time of the controller (``set + solve + get``, and the whole ``step``
including the (q, qdot) -> joint-state map) and the RMS / max tracking error over 4-20 s,
then one line ``RESULT {json}``.  If acados cannot run here it says why and exits 0.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _unavailable(why: str) -> int:
    print(f"bench_peers: acados cannot run here: {why}")
    print("bench_peers: create the peer environment with `make bench-peers` "
          "(or `bash scripts/setup_peers.sh`) and run this script with .venv-peers/bin/python")
    print("RESULT " + json.dumps({"available": False, "reason": why}))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=20.0)
    ap.add_argument("--substeps", type=int, default=10)
    ap.add_argument("--unknown", action="store_true", help="disturbance unknown to the controller")
    args = ap.parse_args(argv)
    os.environ.setdefault("SIOC_CACHE_DIR", str(ROOT / ".sioc_cache"))
    if str(ROOT / "src") not in sys.path:
        sys.path.insert(0, str(ROOT / "src"))
    try:
        from sioc.controllers.acados_peer import AcadosNMPC1, acados_environment
        acados_environment()
        import casadi as cs
        from acados.acados_template import AcadosOcp  # noqa: F401
    except (ImportError, OSError) as exc:
        return _unavailable(f"{type(exc).__name__}: {exc}")
    from sioc.compiled import compile_model
    from sioc.compiled.joint_space import joint_space_model
    from sioc.controllers.base import PlantState
    from sioc.controllers.references import Circle
    from sioc.robots import serial_arm

    dist = lambda t: np.array([np.sin(t), 1.0 - np.cos(t)])     # eq (55)
    cm = compile_model(serial_arm())
    js = joint_space_model(cm)
    circle = Circle()
    eta = 0.002
    try:
        t0 = time.perf_counter()
        ctrl = AcadosNMPC1(cm, circle, disturbance=dist, disturbance_known=not args.unknown,
                           build_dir=ROOT / "build" / "acados")
        build_s = time.perf_counter() - t0
    except Exception as exc:            # acados code generation / compilation problems
        return _unavailable(f"building the acados solver failed: {type(exc).__name__}: {exc}")

    # plant of its own: RK4 of the same joint-space ODE, `substeps` per sampling period
    ns = args.substeps
    k = js.k
    x = cs.SX.sym("x", 2 * k); u = cs.SX.sym("u", 2); S = cs.SX.sym("S", 2, 2 * ns + 1)
    hs = eta / ns
    xk = x
    for j in range(ns):
        s0, s1, s2 = S[:, 2 * j], S[:, 2 * j + 1], S[:, 2 * j + 2]
        k1 = js.rhs(xk, u, s0)
        k2 = js.rhs(xk + hs / 2 * k1, u, s1)
        k3 = js.rhs(xk + hs / 2 * k2, u, s1)
        k4 = js.rhs(xk + hs * k3, u, s2)
        xk = xk + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    rk4 = cs.Function("rk4", [x, u, S], [xk])
    tip = js.embedding

    N = int(round(args.t_final / eta))
    xs = js.state_from_dae(js.q_ref, np.zeros(cm.sizes.n))
    ctrl.reset(None)
    solve_t = np.zeros(N); step_t = np.zeros(N); c_t = []
    err = np.zeros((N + 1, 2)); U = np.zeros((N, 2))
    err[0] = np.array(tip(xs[:k], xs[k:])[2]).ravel() - circle(0.0)
    for i in range(N):
        t = i * eta
        q, qd, _ = tip(xs[:k], xs[k:])
        st = PlantState(t, np.array(q).ravel(), np.array(qd).ravel())
        c0 = time.perf_counter()
        ui = ctrl.step(t, st)
        step_t[i] = time.perf_counter() - c0
        solve_t[i] = ctrl.solve_time_s
        if i % 10 == 0:
            c_t.append(float(np.ravel(ctrl.solver.get_stats("time_tot"))[0]))
        U[i] = ui
        Sg = np.array([dist(t + j * hs / 2) for j in range(2 * ns + 1)]).T
        xs = np.array(rk4(xs, ui, Sg)).ravel()
        err[i + 1] = np.array(tip(xs[:k], xs[k:])[2]).ravel() - circle(t + eta)
    tt = eta * np.arange(N + 1)
    w = tt >= 4.0 - 1e-9
    e = err[w]
    res = {"available": True, "controller": ctrl.name, "t_final_s": args.t_final, "plant": f"RK4 x{ns} per 2 ms",
           "disturbance_known": not args.unknown, "build_s": build_s,
           "solve_median_us": float(np.median(solve_t) * 1e6), "solve_p99_us": float(np.percentile(solve_t, 99) * 1e6),
           "acados_time_tot_median_us": float(np.median(c_t) * 1e6) if c_t else float("nan"),
           "step_median_us": float(np.median(step_t) * 1e6), "step_p99_us": float(np.percentile(step_t, 99) * 1e6),
           "rms_x_m": float(np.sqrt(np.mean(e[:, 0] ** 2))), "rms_y_m": float(np.sqrt(np.mean(e[:, 1] ** 2))),
           "rms_norm_m": float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))),
           "max_abs_m": float(np.abs(e).max()), "failures": int(ctrl.failures),
           "max_abs_u": float(np.abs(U).max()), "bound_violations": int(np.sum(np.abs(U) > 50.0 + 1e-12))}
    print(f"acados SQP-RTI (ERK4, N=5 x 2 ms, partial condensing HPIPM) on the arm circle, "
          f"{args.t_final:g} s, sigma {'known' if not args.unknown else 'unknown'}:")
    print(f"  solver set+solve+get: median {res['solve_median_us']:.1f} us, p99 {res['solve_p99_us']:.1f} us")
    print(f"  acados time_tot (C, RTI iteration only): median {res['acados_time_tot_median_us']:.1f} us")
    print(f"  whole step (with q -> theta map): median {res['step_median_us']:.1f} us, p99 {res['step_p99_us']:.1f} us")
    print(f"  tracking 4-{args.t_final:g} s: RMS E_x {res['rms_x_m']:.3e} m, E_y {res['rms_y_m']:.3e} m, "
          f"|E| {res['rms_norm_m']:.3e} m, max {res['max_abs_m']:.3e} m; failures {res['failures']}, "
          f"max |u| {res['max_abs_u']:.2f} N m")
    print("RESULT " + json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
