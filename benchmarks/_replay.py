"""Replay of a controller's C IOC step on the states of a recorded closed loop (benchmarks).

For each recorded step k the controller's own Python side runs as in ``step()`` (measurement,
soft start, the reference rows and velocity targets of its options: ``_measured``,
``_start_soft``, ``_prepare``), then only the C call ``sioc_ioc_step`` is timed.  Repeated
timings of one state start from a copy of the workspace as the sequential loop left it, so
state carried between steps in the workspace (the extrapolated initial guess, the pivot-test
scale) is what the loop would have, not what the previous repetition left.  Any options work:
the paper's method and the defaults (end-point velocity term, soft start, extrapolated guess).
"""
from __future__ import annotations

import time

import numpy as np


def replay_ioc(ctrl, res, initial_state, *, modes=("auto",), reps: int = 1, start: int = 0,
               profile: bool = False) -> dict:
    """Replay ``ctrl`` (a SymplecticIOC) on the rows of ``res`` (a closed-loop Result run by
    an identical controller) from ``initial_state``.

    Returns {"times": {mode: [ns, ...]}, "iterations": [...], "pivots": [...],
    "fallbacks": int, "phases": [ioc_profile dicts]} over the steps k >= ``start``; ``modes``
    are IOC sensitivity modes (``ModelLibrary.set_ioc_mode``), each timed ``reps`` times per
    state (with ``profile`` the phase split of one call per state instead)."""
    from sioc.interfaces import PlantState
    lib, ws = ctrl.lib, ctrl._ws
    ctrl.reset(initial_state)
    lib.set_ioc_mode(ws, "auto", profile=profile)
    f = ctrl._hot_plain.func
    pc = time.perf_counter_ns
    out = {"times": {m: [] for m in modes}, "iterations": [], "pivots": [], "fallbacks": 0, "phases": []}
    for k in range(len(res.t) - 1):
        t = float(res.t[k])
        # the measured (q, p) (qdot unused when p is given: the controller derives it from p)
        ctrl._measured(t, PlantState(t, res.q[k], np.zeros(ctrl.sizes.n), res.p[k]))
        ctrl._start_soft(t)
        ctrl._prepare(t)              # the reference rows, sigma (the controller's disturbance)
        args = list(ctrl._hot_plain.args)
        args[4] = t
        if k >= start:
            ws0, lam0 = ws.copy(), ctrl._lk.copy()
            for mode in (("auto",) if profile else modes):
                for _ in range(1 if profile else reps):
                    ws[:] = ws0
                    ctrl._lk[:] = lam0
                    lib.set_ioc_mode(ws, mode, profile=profile)
                    t0 = pc(); st = f(*args); t1 = pc()
                    if profile:
                        out["phases"].append(lib.ioc_profile(ws, reset=True))
                    else:
                        out["times"][mode].append(t1 - t0)
            lib.set_ioc_mode(ws, "auto", profile=profile)
            out["iterations"].append(int(ctrl._info[0]))
            out["pivots"].append(int(ctrl._info[3]))
            out["fallbacks"] += int(ctrl._info[8])
        else:
            st = f(*args)
        ctrl._finish(st, t)
    lib.set_ioc_mode(ws, "auto")
    return out


def median_us(ns) -> float:
    return float(np.median(ns)) / 1e3 if len(ns) else float("nan")
