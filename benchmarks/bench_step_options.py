"""Benchmark: SymplecticIOC.step() against the C IOC step for every option combination.

The combinations of {paper method, defaults} x {no limits, joint limits} x {no delay, delay 1}
x {no posture, posture} (the golden closed loops of ``tests/golden/cases.py``) on the serial
arm and the delta (``--robots ur5 panda`` for example-robot-data's arms).  For 12 states of
each recorded loop (``tests/data/golden``; after its first steps) the controller, warmed along
the loop up to that state, is timed interleaved, each call separately:

* ``step()``: the whole public step (checks, the C entry, status handling);
* ``entry``: the C entry step() calls (``sioc_ioc_endpoint_step``) alone, after the same Python-side preparation: with a delay it includes the prediction's
  symplectic steps, i.e. the C step with the same options;
* ``core``: the C IOC step ``sioc_ioc_step`` alone on the same state, already processed by
  the full path (``_measured``, the delay's prediction, ``_prepare``): the IOC iteration only.

* ``joint``: ``step()`` fed the same state as joint coordinates and rates (a
  :class:`~sioc.interfaces.JointState`, trees only): the embedding and p = M qdot run in the
  same C entry.

Prints per combination the medians (us), the ratios step()/entry (what Python adds; issue 24
target: step() <= 1.3x the C step), step()/core and step(JointState)/entry (fed the DAE state) and how many of the timed step() calls ran the Python path (``slow``).

Run: ``PYTHONPATH=src:tests .venv/bin/python benchmarks/bench_step_options.py [--robots ...] [--reps 20]``.
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "golden"))
import cases  # noqa: E402

DATA = ROOT / "tests" / "data" / "golden"


def bench_case(case, reps: int, nstates: int = 12):
    from sioc.dynamics import joint_coordinates
    from sioc.errors import MeasurementError, ModelError
    from sioc.interfaces import JointState, PlantState
    rec = np.load(DATA / f"{cases.case_name(*case)}.npz")
    ctrl, _ = cases.build(*case)
    states = [PlantState(float(rec["t"][k]), rec["q"][k].copy(), rec["qdot"][k].copy(), rec["p"][k].copy())
              for k in range(len(rec["t"]))]
    try:                                  # the same states as joint encoders give them (trees)
        jc = joint_coordinates(ctrl.user_model, rec["q"], rec["qdot"])
        joints = [JointState(float(rec["t"][k]), jc.position[k].copy(), jc.velocity[k].copy())
                  for k in range(len(rec["t"]))]
        ctrl._joint_terms()               # the embedding (trees only)
    except (ModelError, MeasurementError):
        joints = None
    picks = set(np.linspace(10, len(states) - 1, nstates).astype(int).tolist())
    slow = [0]
    full = ctrl._slow_step

    def counted(t, st, _f=full):
        slow[0] += 1
        return _f(t, st)
    ctrl._slow_step = counted
    ctrl.reset(states[0])
    t_step, t_entry, t_core, t_joint, slow_timed = [], [], [], [], 0
    for k, st in enumerate(states):
        if k in picks:
            slow0 = slow[0]
            for _ in range(reps):
                c0 = time.perf_counter(); ctrl.step(st.t, st); t_step.append(time.perf_counter() - c0)
                if joints is not None:
                    js = joints[k]
                    c0 = time.perf_counter(); ctrl.step(js.t, js); t_joint.append(time.perf_counter() - c0)
            # the C entry step() calls, on the same state with the same Python-side preparation
            ctrl._qk[...] = st.q
            ctrl._pk[...] = st.p
            t1 = st.t + ctrl._delay * ctrl.options.eta
            if ctrl._delay:
                ctrl._delay_rows(st.t)
            ctrl._endpoint_rows(t1)
            ctrl._prepare_model(t1, True, ctrl._ep_sigma_c)
            entry = ctrl._ep
            for _ in range(reps):
                ctrl._qk[...] = st.q
                ctrl._pk[...] = st.p
                c0 = time.perf_counter(); entry(st.t); t_entry.append(time.perf_counter() - c0)
            # the C step alone on the same state, processed by the full path
            ctrl._measured(st.t, st)
            t1 = ctrl._predict(st.t) if ctrl._delay else st.t
            ctrl._prepare(t1)
            for _ in range(reps):
                c0 = time.perf_counter(); ctrl._hot_plain(t1); t_core.append(time.perf_counter() - c0)
            slow_timed += slow[0] - slow0
        ctrl.step(st.t, st)
    return {"case": cases.case_name(*case), "step_us": 1e6 * float(np.median(t_step)),
            "core_us": 1e6 * float(np.median(t_core)), "entry_us": 1e6 * float(np.median(t_entry)),
            "joint_us": 1e6 * float(np.median(t_joint)) if t_joint else float("nan"), "slow_steps": slow_timed,
            "iterations": ctrl.stats.iterations}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="+", default=["serial_arm", "delta"], choices=list(cases.ROBOTS))
    ap.add_argument("--reps", type=int, default=20)
    a = ap.parse_args(argv)
    print(f"{'case':48s} {'step() us':>10s} {'entry us':>9s} {'core us':>8s} {'/entry':>7s} {'/core':>6s} "
          f"{'joint us':>9s} {'/entry':>7s} {'slow':>5s}")
    worst = worst_e = worst_j = 0.0
    for case in cases.all_cases():
        if case[0] not in a.robots:
            continue
        b = bench_case(case, a.reps)
        ratio, ratio_e = b["step_us"] / b["core_us"], b["step_us"] / b["entry_us"]
        ratio_j = b["joint_us"] / b["entry_us"]
        worst, worst_e = max(worst, ratio), max(worst_e, ratio_e)
        worst_j = max(worst_j, ratio_j) if ratio_j == ratio_j else worst_j
        print(f"{b['case']:48s} {b['step_us']:10.1f} {b['entry_us']:9.1f} {b['core_us']:8.1f} {ratio_e:7.2f} "
              f"{ratio:6.2f} {b['joint_us']:9.1f} {ratio_j:7.2f} {b['slow_steps']:5d}", flush=True)
    print(f"worst step()/entry {worst_e:.2f}, worst step()/core {worst:.2f}, worst step(JointState)/entry "
          f"{worst_j:.2f} (targets <= 1.3)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
