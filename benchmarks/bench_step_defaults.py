"""Benchmark: SymplecticIOC.step() with the DEFAULT options against the C step with the same options.

``IOCOptions()`` switches on the end-point velocity weight (Qd_hat = 0.5 eta^2 Q_hat) and a 1 s
soft start.  ``step()`` then takes the hot path from its second step: ``sioc_ioc_endpoint_step``
(csrc/loop.c) computes qdot_k (sparse KKT solve of the post-processing library), ydot_k, the soft
start's blend and the effective y~_k in C.  References and disturbances with a symbolic form
(Circle, Helix, the TimeFunction of eq 55: ``Reference.symbolic``) are generated as C
(:mod:`sioc.compiled.time_function`) and evaluated by the C entry too; others are evaluated in
Python before the call (the split below shows what is left in Python).

On the serial arm (circle of eq 54, eq 55 disturbance) and the delta robot (helix of eq 58),
states are recorded along a default closed loop with the internal plant; for each of a set of
states (after the soft start, and inside it) the following are timed interleaved, each call
separately, and the medians printed side by side:

* the C core ``sioc_ioc_step`` on the controller's buffers (same weights, y~ and effective y~_k:
  the C step with the same options), through its 23-argument ctypes call as bench_step.py and
  bench_loop.py time it, and behind the measurement checks through the one-pointer struct call
  (``sioc_ioc_checked_step``, about a microsecond less marshalling),
* the C entry ``sioc_ioc_endpoint_step`` (the core plus what depends on the measured state),
* ``step()`` (hot path) and ``_slow_step()`` (the full Python measurement path, the one every
  default step took before),

with the ratio step() / C core (issue 11 target: <= 1.5 on the arm) and a split of step():
the C entry, the reference rows (``_endpoint_rows``), the internal model's disturbance and
point forces (``_prepare_model``), ``_finish``, and the remainder (checks, copies, calls).  For context, the paper's options
(``IOCOptions.paper()``, the hot path without the end-point term) on the same states.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_step_defaults.py [--reps 30] [--json FILE]``.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _load() -> str:
    try:
        with open("/proc/loadavg") as fh:
            return " ".join(fh.read().split()[:3])
    except OSError:
        return "?"


def bench_robot(name, cm, ref, opts, dist, T, reps):
    from sioc.compiled import consistent_initial_state
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.integrators import StepOptions
    from sioc.interfaces import PlantState
    from sioc.plants import InternalPlant

    eta = opts.eta
    ctrl = SymplecticIOC(cm, ref, opts, disturbance=dist)
    plant = InternalPlant(cm, StepOptions(eta=eta, eps=1e-10), disturbance=dist)
    res = run_closed_loop(ctrl, plant, T, chunked=False)
    assert res.status == "completed", res.status
    n = cm.sizes.n
    st0 = consistent_initial_state(cm)
    late = np.linspace(int(1.2 / eta), len(res.t) - 2, 24).astype(int)     # after the soft start
    early = np.linspace(5, int(0.9 / eta), 8).astype(int)                   # inside it
    pc = time.perf_counter_ns
    out = {}
    for label, ks in (("after the soft start", late), ("inside the soft start", early)):
        T_ = {k: [] for k in ("core", "checked", "entry", "step", "slow", "rows", "model", "finish")}
        for k in ks:
            t = float(res.t[k])
            ctrl.reset(st0)
            # the controller as in the loop at step k: soft start measured at t_0, y~_k held
            s0 = PlantState(res.t[0], res.q[0], np.zeros(n), res.p[0])
            ctrl.step(res.t[0], s0)
            ctrl._yref_time = t
            ctrl._yref[:] = ctrl._target(t)
            yprev = ctrl._yref.copy()
            s = PlantState(t, res.q[k].copy(), np.zeros(n), res.p[k].copy())
            ctrl.step(t, s)
            lam = ctrl._lk.copy()
            ep = ctrl._ep
            assert ep, "the end-point hot path was not built"
            core, args = ctrl._hot_plain.func, list(ctrl._hot_plain.args)
            args[4] = t

            def again():
                ctrl._lk[:] = lam
                ctrl._yref[:] = yprev
                ctrl._yref_time = t
            for _ in range(reps):
                again(); t0 = pc(); core(*args); T_["core"].append(pc() - t0)
                again(); t0 = pc(); ctrl._hot(t); T_["checked"].append(pc() - t0)
                again(); t0 = pc(); ep(t); T_["entry"].append(pc() - t0)
                again(); t0 = pc(); ctrl.step(t, s); T_["step"].append(pc() - t0)
                again(); t0 = pc(); ctrl._endpoint_rows(t); T_["rows"].append(pc() - t0)
                again(); t0 = pc(); ctrl._prepare_model(t, True, ctrl._ep_sigma_c); T_["model"].append(pc() - t0)
                again(); t0 = pc(); ctrl._finish(0, t); T_["finish"].append(pc() - t0)
                again(); t0 = pc(); ctrl._slow_step(t, s); T_["slow"].append(pc() - t0)
        out[label] = {k: float(np.median(v)) / 1e3 for k, v in T_.items()}
    # the paper's options on the late states (the existing hot path), for context
    popts = IOCOptions.paper(**{f: getattr(opts, f) for f in ("Q_hat", "R_hat", "u_min", "u_max", "eta")})
    pctrl = SymplecticIOC(cm, ref, popts, disturbance=dist)
    pc_core, pc_step = [], []
    for k in late:
        t = float(res.t[k])
        pctrl.reset(st0)
        s = PlantState(t, res.q[k].copy(), np.zeros(n), res.p[k].copy())
        pctrl.step(t, s)
        lam = pctrl._lk.copy()
        core, args = pctrl._hot_plain.func, list(pctrl._hot_plain.args)
        args[4] = t
        for _ in range(reps):
            pctrl._lk[:] = lam; t0 = pc(); core(*args); pc_core.append(pc() - t0)
            pctrl._lk[:] = lam; t0 = pc(); pctrl.step(t, s); pc_step.append(pc() - t0)
    out["paper options"] = {"core": float(np.median(pc_core)) / 1e3, "step": float(np.median(pc_step)) / 1e3}
    out["iterations_median"] = float(np.median(res.iterations[late]))
    return out


def report(name, o):
    print(f"{name}:  (median Newton iterations after the soft start {o['iterations_median']:.0f})")
    for label in ("after the soft start", "inside the soft start"):
        d = o[label]
        c = d["core"]
        other = d["step"] - d["entry"] - d["rows"] - d["model"] - d["finish"]
        print(f"  {label}:")
        print(f"    C core sioc_ioc_step, same options   {c:8.2f} us   (ctypes call with 23 arguments, as "
              "bench_step / bench_loop time it)")
        print(f"    C core behind the checks (one-pointer struct call, sioc_ioc_checked_step) {d['checked']:.2f} us")
        print(f"    C entry sioc_ioc_endpoint_step       {d['entry']:8.2f} us   "
              f"(+{d['entry'] - c:.2f} us: qdot_k KKT solve, ydot_k, targets)")
        print(f"    step() defaults, hot path            {d['step']:8.2f} us   ratio to C core {d['step'] / c:.2f}"
              f" (target <= 1.5), to C entry {d['step'] / d['entry']:.2f}")
        print(f"      split: C entry {d['entry']:.2f} + reference rows {d['rows']:.2f} + disturbance etc "
              f"{d['model']:.2f} + _finish {d['finish']:.2f} + checks/copies/calls {other:.2f} us")
        print(f"    step() full path (_slow_step)        {d['slow']:8.2f} us   ratio to C core {d['slow'] / c:.2f}")
    p = o["paper options"]
    print(f"  paper options, same states: C core {p['core']:.2f} us, step() {p['step']:.2f} us, "
          f"ratio {p['step'] / p['core']:.2f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=30, help="timed calls of each kind per state")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from sioc.compiled import compile_model
    from sioc.controllers.ioc import IOCOptions
    from sioc.controllers.references import Circle, Helix
    from sioc.robots import paper_disturbance
    from sioc.robots import delta_robot, serial_arm

    out = {"load_before": _load()}
    print(f"load average before {out['load_before']}")
    arm = compile_model(serial_arm())
    out["serial_arm"] = bench_robot("serial arm", arm, Circle(), IOCOptions(), paper_disturbance, 3.0, args.reps)
    report("serial arm (IOCOptions())", out["serial_arm"])
    delta = compile_model(delta_robot(variant="translational"))
    out["delta"] = bench_robot("delta", delta, Helix(), IOCOptions(Q_hat=1e13, u_min=-200, u_max=200), None,
                               2.0, args.reps)
    report("delta robot, translational (IOCOptions(Q_hat=1e13, u_min=-200, u_max=200))", out["delta"])
    out["load_after"] = _load()
    print(f"load average after {out['load_after']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return out


if __name__ == "__main__":
    main()
