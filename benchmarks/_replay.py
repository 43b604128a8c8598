"""Replay of a controller's C IOC step on the states of a recorded closed loop (benchmarks).

For each recorded step k the controller's own Python side runs as in ``step()`` (measurement,
soft start, the reference rows and velocity targets of its options: ``_measured``,
``_start_soft``, ``_prepare``), then the C call ``sioc_ioc_step`` is timed, once per state, in
the loop's order: state carried between steps in the workspace (the extrapolated initial
guess, the pivot-test scale) is what the loop has.  :func:`replay_modes`: one timed call per
state and pass (cold: the Python work between calls evicts the C code), one pass per
sensitivity mode.  :func:`replay_ioc_interleaved` / :func:`time_steps_interleaved`: several
controllers / steppers state by state, for side-by-side comparisons.  :func:`replay_warm`: repeated calls per state, each from a copy of the
workspace (warm, as the symplectic step is timed; small models only - restoring a workspace
of megabytes flushes the caches).  Any options work: the paper's method and the defaults.
"""
from __future__ import annotations

import time

import numpy as np


def _prepared_steps(ctrl, res, initial_state):
    """Reset ``ctrl`` to ``initial_state`` and yield (k, t_k, C call, its arguments) for each
    recorded step after the controller's own Python side ran for it (measurement from (q, p):
    qdot is unused when p is given; soft start; reference rows, sigma, velocity targets); the
    caller makes the call and passes its status to ``ctrl._finish``."""
    from sioc.interfaces import PlantState
    ctrl.reset(initial_state)
    f = ctrl._hot_plain.func
    zeros = np.zeros(ctrl.sizes.n)
    for k in range(len(res.t) - 1):
        t = float(res.t[k])
        ctrl._measured(t, PlantState(t, res.q[k], zeros, res.p[k]))
        ctrl._start_soft(t)
        ctrl._prepare(t)
        args = list(ctrl._hot_plain.args)
        args[4] = t
        yield k, t, f, args


def replay_ioc(ctrl, res, initial_state, *, mode: str = "auto", start: int = 0,
               profile: bool = False) -> dict:
    """One pass of ``ctrl`` (a SymplecticIOC) over the rows of ``res`` (a closed-loop Result
    run by an identical controller) from ``initial_state``, in IOC sensitivity mode ``mode``
    (``ModelLibrary.set_ioc_mode``).

    Returns {"times": [ns, ...], "iterations": [...], "pivots": [...], "fallbacks": int,
    "phases": [ioc_profile dicts] (with ``profile``)} over the steps k >= ``start``."""
    lib, ws = ctrl.lib, ctrl._ws
    pc = time.perf_counter_ns
    out = {"times": [], "iterations": [], "pivots": [], "fallbacks": 0, "phases": []}
    steps = _prepared_steps(ctrl, res, initial_state)
    lib.set_ioc_mode(ws, mode, profile=profile)
    if profile:
        lib.ioc_profile(ws, reset=True)
    for k, t, f, args in steps:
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


def replay_ioc_interleaved(items, *, profile: bool = False) -> list:
    """:func:`replay_ioc` (mode "auto") of several controllers at once, state by state: for
    each recorded step k every controller's call k in turn, so that a change of the machine's
    speed within a pass (this VM's moves by 2x within seconds) hits every controller alike.
    ``items``: (ctrl, res, initial_state) per controller (independent controllers, loops of
    the same length); returns one :func:`replay_ioc` dict per item.  Who goes first rotates
    from state to state: at N = 64 a call is up to 1.5x slower right after the Python side's
    preparation than right after another call of the same library (its code still cached)."""
    pc = time.perf_counter_ns
    outs = [{"times": [], "iterations": [], "pivots": [], "fallbacks": 0, "phases": []} for _ in items]
    for ctrl, _, _ in items:
        ctrl.lib.set_ioc_mode(ctrl._ws, "auto", profile=profile)
        if profile:
            ctrl.lib.ioc_profile(ctrl._ws, reset=True)
    gens = [_prepared_steps(c, r, s0) for c, r, s0 in items]
    K = len(items)
    for j, steps in enumerate(zip(*gens)):
        for i in [(j + d) % K for d in range(K)]:   # who goes first rotates with the state
            (ctrl, _, _), (_, t, f, args), out = items[i], steps[i], outs[i]
            t0 = pc(); st = f(*args); t1 = pc()
            if profile:
                out["phases"].append(ctrl.lib.ioc_profile(ctrl._ws, reset=True))
            out["times"].append(t1 - t0)
            out["iterations"].append(int(ctrl._info[0]))
            out["pivots"].append(int(ctrl._info[3]))
            out["fallbacks"] += int(ctrl._info[8])
            ctrl._finish(st, t)
    for ctrl, _, _ in items:
        ctrl.lib.set_ioc_mode(ctrl._ws, "auto")
    return outs


def time_steps_interleaved(items, calls: int = 3) -> list:
    """The symplectic step (``SymplecticStepper``'s C call) on the recorded states of several
    loops at once, state by state: for each step k, ``calls`` timed calls of each stepper in
    turn from the recorded (q_k, p_k), u_{k+1} and the multipliers its own last call left.
    ``items``: (stepper, res, initial_state, m); returns a list of ns per item."""
    pc = time.perf_counter_ns
    outs = [[] for _ in items]
    lams = [s0.lam.copy() for _, _, s0, _ in items]
    n = min(len(res.t) for _, res, _, _ in items) - 1
    K = len(items)
    for k in range(n):
        for i in [(k + d) % K for d in range(K)]:   # who goes first rotates with the state
            st, res, _, m = items[i]
            st._qk[:] = res.q[k]; st._pk[:] = res.p[k]; st._lk[:] = lams[i]
            st._u[:m] = res.u[k + 1] if len(res.u) > k + 1 else 0.0
            args = list(st._hot.args); args[4] = res.t[k]
            for _ in range(calls):
                a = pc(); st._hot.func(*args); outs[i].append(pc() - a)
            lams[i] = st._l1.copy()
    return outs


def interleaved_round(builds) -> None:
    """One round of the side-by-side replays of several builds (dicts with ``ctrl``, ``res``,
    ``s0``, ``stepper``, ``m``), state by state: the symplectic step (3 calls per state), the
    IOC step, and the IOC step again with its phase profile; appends to each build's
    ``step``, ``ioc`` (ns) and ``phases`` lists."""
    for b, t in zip(builds, time_steps_interleaved([(b["stepper"], b["res"], b["s0"], b["m"])
                                                    for b in builds])):
        b["step"] += t
    items = [(b["ctrl"], b["res"], b["s0"]) for b in builds]
    for b, rep in zip(builds, replay_ioc_interleaved(items)):
        b["ioc"] += rep["times"]
    for b, rep in zip(builds, replay_ioc_interleaved(items, profile=True)):
        b["phases"] += rep["phases"]


def replay_warm(ctrl, res, initial_state, modes=("auto", "reference", "transposed"), *,
                reps: int = 20, start: int = 0) -> dict:
    """{mode: [ns, ...]}: the warm C call - for each state k >= ``start`` (in the loop's order)
    and each mode, ``reps`` calls, each from a copy of the workspace as the loop left it
    (the extrapolated guess and the pivot-test scale of the sequential loop), the way the
    symplectic step is timed by repeated calls; plus "iterations" / "pivots" / "fallbacks".
    For small models only: restoring a workspace of megabytes (a large model's dense
    fallback matrix) would flush the caches before each call (use :func:`replay_modes`)."""
    lib, ws = ctrl.lib, ctrl._ws
    pc = time.perf_counter_ns
    out = {m: [] for m in modes}
    out.update(iterations=[], pivots=[], fallbacks=0)
    for k, t, f, args in _prepared_steps(ctrl, res, initial_state):
        if k >= start:
            ws0, lam0 = ws.copy(), ctrl._lk.copy()
            for m in modes:
                for _ in range(reps):
                    ws[:] = ws0
                    ctrl._lk[:] = lam0
                    lib.set_ioc_mode(ws, m)
                    t0 = pc(); f(*args); t1 = pc()
                    out[m].append(t1 - t0)
            ws[:] = ws0
            ctrl._lk[:] = lam0
            lib.set_ioc_mode(ws, "auto")
        st = f(*args)                  # the loop's own call (auto mode)
        if k >= start:
            out["iterations"].append(int(ctrl._info[0]))
            out["pivots"].append(int(ctrl._info[3]))
            out["fallbacks"] += int(ctrl._info[8])
        ctrl._finish(st, t)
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
