"""Replay of a controller's C IOC step on the states of a recorded closed loop (benchmarks).

For each recorded step k the controller's own Python side runs as in ``step()`` (measurement,
soft start, the reference rows and velocity targets of its options: ``_measured``,
``_start_soft``, ``_prepare``), then the C call ``sioc_ioc_step`` is timed, once per state, in
the loop's order: state carried between steps in the workspace (the extrapolated initial
guess, the pivot-test scale) is what the loop has.  (Repeating a call on one state would
either change that state or, restoring the workspace - megabytes for large models, its dense
fallback matrix - flush the caches before the timed call.)  Each sensitivity mode is one
such pass.  Any options work: the paper's method and the defaults.
"""
from __future__ import annotations

import time

import numpy as np


def replay_ioc(ctrl, res, initial_state, *, mode: str = "auto", start: int = 0,
               profile: bool = False) -> dict:
    """One pass of ``ctrl`` (a SymplecticIOC) over the rows of ``res`` (a closed-loop Result
    run by an identical controller) from ``initial_state``, in IOC sensitivity mode ``mode``
    (``ModelLibrary.set_ioc_mode``).

    Returns {"times": [ns, ...], "iterations": [...], "pivots": [...], "fallbacks": int,
    "phases": [ioc_profile dicts] (with ``profile``)} over the steps k >= ``start``."""
    from sioc.interfaces import PlantState
    lib, ws = ctrl.lib, ctrl._ws
    ctrl.reset(initial_state)
    lib.set_ioc_mode(ws, mode, profile=profile)
    f = ctrl._hot_plain.func
    pc = time.perf_counter_ns
    out = {"times": [], "iterations": [], "pivots": [], "fallbacks": 0, "phases": []}
    zeros = np.zeros(ctrl.sizes.n)
    if profile:
        lib.ioc_profile(ws, reset=True)
    for k in range(len(res.t) - 1):
        t = float(res.t[k])
        # the measured (q, p) (qdot unused when p is given: the controller derives it from p)
        ctrl._measured(t, PlantState(t, res.q[k], zeros, res.p[k]))
        ctrl._start_soft(t)
        ctrl._prepare(t)              # the reference rows, sigma (the controller's disturbance)
        args = list(ctrl._hot_plain.args)
        args[4] = t
        t0 = pc(); st = f(*args); t1 = pc()
        if k >= start:
            if profile:
                out["phases"].append(lib.ioc_profile(ws, reset=True))
            out["times"].append(t1 - t0)
            out["iterations"].append(int(ctrl._info[0]))
            out["pivots"].append(int(ctrl._info[3]))
            out["fallbacks"] += int(ctrl._info[8])
        elif profile:
            lib.ioc_profile(ws, reset=True)
        ctrl._finish(st, t)
    lib.set_ioc_mode(ws, "auto")
    return out


def replay_modes(ctrl, res, initial_state, modes=("auto", "reference", "transposed"), *,
                 rounds: int = 1, start: int = 0) -> dict:
    """{mode: [ns, ...]}: ``rounds`` passes of :func:`replay_ioc` per mode, interleaved
    (mode by mode within each round), plus "iterations" / "pivots" / "fallbacks" of the
    first "auto" pass."""
    out = {m: [] for m in modes}
    for _ in range(rounds):
        for m in modes:
            rep = replay_ioc(ctrl, res, initial_state, mode=m, start=start)
            out[m] += rep["times"]
            if m == "auto" and "iterations" not in out:
                out.update(iterations=rep["iterations"], pivots=rep["pivots"], fallbacks=rep["fallbacks"])
    return out


def median_us(ns) -> float:
    return float(np.median(ns)) / 1e3 if len(ns) else float("nan")
