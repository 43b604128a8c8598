"""Peer benchmark: the acados SQP-RTI NMPCs (sioc.controllers.acados_peer) against the IOC.

Runs inside ``.venv-peers`` (``make bench-peers``, or ``bash scripts/setup_peers.sh`` then
``PYTHONPATH=src .venv-peers/bin/python benchmarks/bench_peers.py``).  Two parts, one run:

1. **Arm, plant of its own** (as before): AcadosNMPC1 closes the loop on the serial arm's circle
   (eq 54) with the disturbances of eq (55); the plant is classical RK4 with ``--substeps``
   steps per sampling period of the same joint-space ODE (inputs held, the disturbance sampled
   at the RK4 stage times).  Per-step median / p99 of ``set + solve + get`` and of the whole
   ``step``, acados' C ``time_tot``, and the RMS / max tracking error over 4-20 s.
2. **IOC and acados side by side on the same states**, for the serial arm (circle, eq 55
   known, Q = 1e12, |u| <= 50 N m; AcadosNMPC1 on the joint-space ODE) and the delta robot
   (translational variant, helix eq 58, Q = 1e13 I3, R = I3, |u| <= 200 N m - the weights of
   the paper's IOC and of this repo's NMPC2 on the delta; AcadosNMPC2 on NMPC2's index-1 DAE,
   backward Euler, with 3 (acados' default) and with 1 Newton iteration of acados' IRK).  The
   IOC closes the loop on the internal plant; each recorded state (t_k, q_k, qdot_k, p_k) is
   then replayed, in order, through (a) the IOC ``step()`` via Python and its C step
   (``sioc_ioc_step`` via ctypes on the same buffers, ``--ioc-reps`` calls from the same warm
   start, their median), and (b) the acados controller's ``step()`` (one RTI: Python
   ``set + solve + get``, and acados' C ``time_tot``).  Medians and p99 over the states with
   t >= ``--window`` s (arm: 3 of 6 s, after the IOC's start-up saturation; delta: 1 of 4 s),
   ratios C/C and Python/Python, in wall-clock time and in CPU time of the calling thread
   (``time.thread_time``: on a loaded machine the wall time of the ms-long acados solve grows
   with preemption far more than that of the IOC's 20-60 us step; the 1-min load average is
   printed with each table).  Each acados controller also closes the
   loop on the internal plant (tracking error after ``--window`` s, saturation).

Prints the figures, then one line ``RESULT {json}``.  If acados cannot run here it says why
and exits 0.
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


def arm_rk4(args) -> dict:
    """Part 1: AcadosNMPC1 on the arm with an RK4 plant of its own (module docstring)."""
    import casadi as cs
    from sioc.controllers.acados_peer import AcadosNMPC1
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
    t0 = time.perf_counter()
    ctrl = AcadosNMPC1(cm, circle, disturbance=dist, disturbance_known=not args.unknown,
                       build_dir=ROOT / "build" / "acados")
    build_s = time.perf_counter() - t0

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
            c_t.append(ctrl.c_time_s)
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
    return res


def _setups(which):
    """(robot, compiled model, reference, disturbance, IOC options, bound, (t_final, window) in s,
    [(label, acados factory)]).  The arm's IOC saturates until about 2.2 s (it starts at rest):
    its window starts at 3 s."""
    from sioc.compiled import compile_model
    from sioc.controllers.acados_peer import AcadosNMPC1, AcadosNMPC2
    from sioc.controllers.ioc import IOCOptions
    from sioc.controllers.references import Circle, Helix
    from sioc.robots import delta_robot, serial_arm
    build = ROOT / "build" / "acados"
    out = []
    if "serial_arm" in which:
        dist = lambda t: np.array([np.sin(t), 1.0 - np.cos(t)])     # eq (55), known
        cm = compile_model(serial_arm())
        out.append(("serial_arm", cm, Circle(), dist,
                    IOCOptions(Q_hat=1e12, R_hat=1.0, u_min=-50.0, u_max=50.0, eta=0.002), 50.0, (6.0, 3.0),
                    [("AcadosNMPC1: joint-space ODE, ERK4, partial condensing HPIPM",
                      lambda cm=cm, dist=dist: AcadosNMPC1(cm, Circle(), disturbance=dist, Q_hat=1e12, R_hat=1.0,
                                                           u_min=-50.0, u_max=50.0, build_dir=build))]))
    if "delta" in which:
        cm = compile_model(delta_robot(variant="translational"))
        mk = lambda its, cm=cm: AcadosNMPC2(cm, Helix(), Q_hat=1e13, R_hat=1.0, u_min=-200.0, u_max=200.0,
                                            newton_iterations=its, build_dir=build)
        what = "AcadosNMPC2: index-1 DAE of NMPC2, IRK Radau IIA 1 stage (backward Euler), condensed qpOASES"
        out.append(("delta", cm, Helix(), None,
                    IOCOptions(Q_hat=1e13, R_hat=1.0, u_min=-200.0, u_max=200.0, eta=0.002, eps=1e-7), 200.0,
                    (4.0, 1.0),
                    [(what + ", 3 IRK Newton iterations (acados default)", lambda: mk(3)),
                     (what + ", 1 IRK Newton iteration", lambda: mk(1))]))
    return out


def _tracking(res, t0, bound):
    """Tracking error |y - y~| (m) after t0 and the saturation of u (u[k] held over (t_{k-1}, t_k])."""
    w = res.t >= t0 - 1e-9
    e = np.linalg.norm(res.error[w], axis=1)
    u, uw = res.u[1:], res.u[1:][w[1:]]
    sat = lambda a: float(np.mean(np.any(np.abs(a) >= bound - 1e-9, axis=1))) if len(a) else 0.0
    return {"status": str(res.status), "reached_s": float(res.t[-1]),
            "rms_norm_m": float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan"),
            "max_norm_m": float(e.max()) if e.size else float("nan"),
            "max_abs_u": float(np.abs(u).max()) if u.size else 0.0,
            "saturated_fraction": sat(u), "saturated_fraction_window": sat(uw),
            "bound_violations": int(res.bound_violations.sum())}


def _ioc_replay(ioc, states, reps, initial):
    """IOC step() via Python and its C step (same buffers, same warm start) on each state:
    wall and thread-CPU times (s), Newton iterations."""
    ioc.reset(initial)                       # the same start as the closed loop
    N = len(states)
    out = {k: np.full(N, np.nan) for k in ("py", "py_cpu", "c", "c_cpu", "its")}
    func = ioc._hot.func
    pc, tt = time.perf_counter, time.thread_time
    for k, st in enumerate(states):
        lam_k = ioc._lk.copy()
        c0 = pc(); c1 = tt(); ioc.step(st.t, st); c2 = tt(); out["py"][k] = pc() - c0
        out["py_cpu"][k] = c2 - c1
        out["its"][k] = ioc.iterations
        cargs = list(ioc._hot.args); cargs[4] = st.t
        ts, tc = [], []
        for _ in range(reps):
            ioc._lk[:] = lam_k
            c0 = pc(); c1 = tt(); func(*cargs); c2 = tt(); ts.append(pc() - c0); tc.append(c2 - c1)
        out["c"][k] = np.median(ts); out["c_cpu"][k] = np.median(tc)
        ioc._lk[:] = ioc._l1
    return out


def _acados_replay(ac, states):
    """One RTI per state, in order (its iterate is the previous state's): whole step(),
    set + solve + get, acados' C time_tot (wall), and thread-CPU times of step() and of the
    solve call (s)."""
    ac.reset(None)
    f0 = ac.failures
    N = len(states)
    out = {k: np.full(N, np.nan) for k in ("py", "py_cpu", "sol", "c", "c_cpu")}
    pc, tt = time.perf_counter, time.thread_time
    for k, st in enumerate(states):
        c0 = pc(); c1 = tt(); ac.step(st.t, st); c2 = tt(); out["py"][k] = pc() - c0
        out["py_cpu"][k] = c2 - c1
        out["sol"][k] = ac.solve_time_s
        out["c"][k] = ac.c_time_s
        out["c_cpu"][k] = ac.solve_cpu_s
    out["failures"] = int(ac.failures - f0)
    return out


def side_by_side(args) -> dict:
    """Part 2 (module docstring): IOC and acados on the same states, C/C and Python/Python."""
    from sioc.controllers.base import PlantState
    from sioc.controllers.ioc import SymplecticIOC
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.integrators import StepOptions
    from sioc.integrators.simulate import velocities_from_momenta
    from sioc.plants import InternalPlant

    out = {}
    for robot, cm, ref, dist, iopts, bound, (T, W), variants in _setups(args.robots.split(",")):
        T = T if args.side_t_final is None else args.side_t_final
        W = W if args.window is None else args.window
        sz = cm.sizes
        plant = lambda: InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10), disturbance=dist)
        # --- the IOC closes the loop; its states are the replayed ones
        ioc = SymplecticIOC(cm, ref, iopts, disturbance=dist)
        res_i = run_closed_loop(ioc, plant(), T, reference=ref, disturbance=dist)
        if res_i.status != "completed":
            raise RuntimeError(f"{robot}: the IOC closed loop did not complete: {res_i.message}")
        qd = velocities_from_momenta(cm, res_i.q, res_i.p, res_i.t)
        states = [PlantState(float(t), q.copy(), v.copy(), p.copy())
                  for t, q, v, p in zip(res_i.t[:-1], res_i.q[:-1], qd[:-1], res_i.p[:-1])]
        keep = np.array([st.t >= W - 1e-9 for st in states])
        med = lambda a: float(np.median(a[keep]) * 1e6)
        p99 = lambda a: float(np.percentile(a[keep], 99) * 1e6)
        print(f"\n{robot} (n={sz.n}, s={sz.s}, m={sz.m}): IOC and acados on the same {int(keep.sum())} states "
              f"of the IOC closed loop, t in [{W:g}, {T:g}] s; medians (p99) in us", flush=True)
        for j, (what, make) in enumerate(variants):
            t0 = time.perf_counter()
            ac = make()
            build_s = time.perf_counter() - t0
            res_a = run_closed_loop(ac, plant(), T, reference=ref, disturbance=dist)
            fail_loop = int(ac.failures)
            # timed passes back to back: IOC (Python step, C step), then acados
            I = _ioc_replay(ioc, states, args.ioc_reps, plant().initial)
            A = _acados_replay(ac, states)
            fail_replay = A["failures"]
            row = {"n": sz.n, "s": sz.s, "m": sz.m, "acados_controller": what, "acados_build_s": build_s,
                   "acados_build_reused": bool(getattr(ac, "build_reused", False)),
                   "states": int(keep.sum()), "window_s": [W, T], "loadavg_1min": os.getloadavg()[0]}
            for key, a in (("ioc_c", I["c"]), ("ioc_c_cpu", I["c_cpu"]), ("ioc_python_step", I["py"]),
                           ("ioc_python_step_cpu", I["py_cpu"]), ("acados_c_time_tot", A["c"]),
                           ("acados_c_solve_cpu", A["c_cpu"]), ("acados_set_solve_get", A["sol"]),
                           ("acados_python_step", A["py"]), ("acados_python_step_cpu", A["py_cpu"])):
                row[key + "_median_us"], row[key + "_p99_us"] = med(a), p99(a)
            row.update({"ioc_iterations_median": float(np.median(I["its"][keep])),
                        "acados_replay_failures": fail_replay,
                        "tracking_ioc": _tracking(res_i, W, bound), "tracking_acados": _tracking(res_a, W, bound),
                        "acados_closed_loop_failures": fail_loop})
            pairs = (("C, wall: IOC step / acados time_tot", "ioc_c", "acados_c_time_tot", "ratio_c_ioc_over_acados"),
                     ("C, thread CPU: IOC step / solve", "ioc_c_cpu", "acados_c_solve_cpu", "ratio_c_cpu_ioc_over_acados"),
                     ("Python: step() / set+solve+get", "ioc_python_step", "acados_set_solve_get",
                      "ratio_python_ioc_over_acados_set_solve_get"),
                     ("Python: step() / step()", "ioc_python_step", "acados_python_step",
                      "ratio_python_ioc_over_acados_step"),
                     ("Python, thread CPU: step()", "ioc_python_step_cpu", "acados_python_step_cpu",
                      "ratio_python_cpu_ioc_over_acados_step"))
            for _, a, b, r in pairs:
                row[r] = row[a + "_median_us"] / row[b + "_median_us"]
            out[robot if j == 0 else f"{robot} #{j + 1}"] = row
            ti, ta = row["tracking_ioc"], row["tracking_acados"]
            print(f"  [{j + 1}] {what}; build {build_s:.1f} s{' (reused)' if row['acados_build_reused'] else ''}")
            print(f"      {'':37s} {'IOC':>17s} {'acados':>17s} {'IOC/acados':>10s}   (load {row['loadavg_1min']:.1f})")
            for label, a, b, r in pairs:
                print(f"      {label:37s} {row[a + '_median_us']:9.1f} ({row[a + '_p99_us']:6.0f}) "
                      f"{row[b + '_median_us']:9.1f} ({row[b + '_p99_us']:6.0f}) {row[r]:10.4f}")
            print(f"      IOC median {row['ioc_iterations_median']:.0f} Newton iterations; acados one RTI iteration, "
                  f"{fail_replay} failed solves in the replay")
            for label, tr, extra in (("IOC", ti, ""), ("acados", ta, f", {fail_loop} failed solves")):
                print(f"      closed loop on the internal plant, {label:6s}: {tr['status']}, |e| after {W:g} s RMS "
                      f"{tr['rms_norm_m']:.3e} m, max {tr['max_norm_m']:.3e} m; max |u| {tr['max_abs_u']:.1f} N m, "
                      f"saturated on {100 * tr['saturated_fraction']:.1f} % of the steps "
                      f"({100 * tr['saturated_fraction_window']:.1f} % after {W:g} s){extra}", flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=20.0, help="part 1: arm closed loop with the RK4 plant (s)")
    ap.add_argument("--substeps", type=int, default=10)
    ap.add_argument("--unknown", action="store_true", help="part 1: disturbance unknown to the controller")
    ap.add_argument("--side-t-final", type=float, default=None,
                    help="part 2: length of the closed loops (s; default 6 for the arm, 4 for the delta)")
    ap.add_argument("--window", type=float, default=None,
                    help="part 2: statistics over t >= this (s; default 3 for the arm, 1 for the delta)")
    ap.add_argument("--ioc-reps", type=int, default=5, help="part 2: C calls of the IOC step per state")
    ap.add_argument("--robots", default="serial_arm,delta", help="part 2: comma-separated robots")
    ap.add_argument("--no-side", action="store_true", help="part 1 only")
    args = ap.parse_args(argv)
    os.environ.setdefault("SIOC_CACHE_DIR", str(ROOT / ".sioc_cache"))
    if str(ROOT / "src") not in sys.path:
        sys.path.insert(0, str(ROOT / "src"))
    try:
        from sioc.controllers.acados_peer import acados_environment
        acados_environment()
        from acados.acados_template import AcadosOcp  # noqa: F401
    except (ImportError, OSError) as exc:
        return _unavailable(f"{type(exc).__name__}: {exc}")
    try:
        res = arm_rk4(args)
    except Exception as exc:            # acados code generation / compilation problems
        return _unavailable(f"building or running the acados solver failed: {type(exc).__name__}: {exc}")
    if not args.no_side:
        res["side_by_side"] = side_by_side(args)
    print("RESULT " + json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
