"""Benchmark: where the compile time of a model goes, and how it grows with N (issue 11).

For the spatial N-link chain (:func:`sioc.robots.spatial_chain`) and each N, cold builds
(a fresh private library cache, so gcc runs every time), split into phases:

* ``model``     - :func:`sioc.compile_model` (CasADi symbolic model and its analysis functions);
* ``residual``  - the symbolic residual F and Newton matrix J (``CompiledModel.step_residual``);
* ``function``  - construction of the CasADi functions that are generated (CSE included);
* ``samples``   - numeric J at three points (``_newton_matrix_samples``, for the pivot order);
* ``analyze``   - the static-pivot sparse analysis (``sparse.analyze``);
* ``codegen``   - CasADi C code generation (``CodeGenerator.add`` / ``dump``);
* ``gcc``       - compiling and loading the shared library (``cbuild.build_library``);
* ``other``     - the rest of ``CompiledModel.library`` (C tables, checks, binding);
* ``ioc``       - with ``--ioc``: building the IOC controller on top (its posture copy of the model
  and that library, which shares every unit but the outputs with the first one).

Wall-clock times, and CPU times (``cpu``: this process and its compilers; ``gcc cpu``: the
compilers alone), since on a shared machine the wall clock of parallel compiles depends on the
load.  The phases are timed by wrapping those functions (nothing else changes), so the script
measures the tree on ``PYTHONPATH`` as it is: run it on two trees to compare them.  Also
prints the size of the generated model C (bytes and lines; the hand-written core excluded)
and the fitted exponents (log-log least squares over N >= 8).

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_compile.py [--n 8 16 32] [--ioc]``.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import resource
import tempfile
import time
import warnings

import numpy as np

PHASES = ("model", "residual", "function", "samples", "analyze", "codegen", "gcc", "other")


def _cpu(who) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


class _Timer:
    def __init__(self):
        self.t = {k: 0.0 for k in PHASES}
        self.depth = 0
        self.gen_bytes = 0
        self.gen_lines = 0
        self.units = 0
        self.gcc_cpu = 0.0

    def wrap(self, owner, attr, phase, on_call=None):
        orig = getattr(owner, attr)
        timer = self

        def wrapped(*a, **k):
            if timer.depth:                    # nested inside another timed phase
                return orig(*a, **k)
            if on_call is not None:
                on_call(a, k)
            timer.depth += 1
            t0, c0 = time.perf_counter(), _cpu(resource.RUSAGE_CHILDREN)
            try:
                return orig(*a, **k)
            finally:
                timer.t[phase] += time.perf_counter() - t0
                if phase == "gcc":
                    timer.gcc_cpu += _cpu(resource.RUSAGE_CHILDREN) - c0
                timer.depth -= 1
        setattr(owner, attr, wrapped)
        return orig


def _count_sources(timer, args, kwargs):
    from sioc.compiled import cbuild
    sources = args[0] if args else kwargs["sources"]
    core = {cbuild.core_source(f) for f in ("core.c", "sparse.c", "iocqp.c", "lemke.c")}
    for name, text in sources.items():
        if text in core:
            continue
        timer.gen_bytes += len(text)
        timer.gen_lines += text.count("\n")
        timer.units += 1


@contextlib.contextmanager
def instrumented():
    import casadi as cs
    from sioc.compiled import cbuild, functions, sparse
    timer = _Timer()
    saved = []
    for owner, attr, phase, hook in (
            (functions.CompiledModel, "step_residual", "residual", None),
            (cs.Function, "__init__", "function", None),
            (functions, "_newton_matrix_samples", "samples", None),
            (sparse, "analyze", "analyze", None),
            (cs.CodeGenerator, "add", "codegen", None),
            (cs.CodeGenerator, "dump", "codegen", None),
            (cbuild, "build_library", "gcc", lambda a, k: _count_sources(timer, a, k))):
        saved.append((owner, attr, timer.wrap(owner, attr, phase, hook)))
    try:
        yield timer
    finally:
        for owner, attr, orig in reversed(saved):
            setattr(owner, attr, orig)


def measure(k: int, ioc: bool) -> dict:
    from sioc.compiled import compile_model
    from sioc.robots import spatial_chain
    os.environ["SIOC_CACHE_DIR"] = tempfile.mkdtemp(prefix=f"sioc_bench_compile_{k}_")
    mdl = spatial_chain(k)
    with instrumented() as tm:
        c0 = _cpu(resource.RUSAGE_SELF) + _cpu(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cm = compile_model(mdl)
        t1 = time.perf_counter()
        tm.t["model"] = t1 - t0
        f_model = tm.t["function"]
        lib = cm.library("midpoint")
        t2 = time.perf_counter()
        inner = sum(tm.t[p] for p in PHASES if p not in ("model", "other")) - f_model
        tm.t["other"] = (t2 - t1) - inner
        tm.t["function"] -= f_model          # functions built by compile_model count as "model"
        cpu = _cpu(resource.RUSAGE_SELF) + _cpu(resource.RUSAGE_CHILDREN) - c0
        row = {"N": k, "n": cm.sizes.n, "s": cm.sizes.s, "nx": cm.sizes.n + cm.sizes.s,
               "total": t2 - t0, "cpu": cpu, "gcc_cpu": tm.gcc_cpu, **tm.t, "bytes": tm.gen_bytes, "lines": tm.gen_lines,
               "units": tm.units, "jnz": lib.jnz}
    if ioc:
        from sioc.controllers.ioc import IOCOptions, SymplecticIOC
        y0 = np.asarray(cm.output(cm.model.q0()), dtype=float).ravel()
        t3 = time.perf_counter()
        SymplecticIOC(cm, lambda t: y0, IOCOptions(eta=0.002))
        row["ioc"] = time.perf_counter() - t3
    return row


def fit(ns, vs):
    ns, vs = np.asarray(ns, float), np.asarray(vs, float)
    ok = (ns >= 8) & np.isfinite(vs) & (vs > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(ns[ok]), np.log(vs[ok]), 1)[0])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[8, 16, 32])
    ap.add_argument("--ioc", action="store_true", help="also time building the IOC controller")
    args = ap.parse_args(argv)
    print(f"uptime: {os.popen('uptime').read().strip()}", flush=True)
    head = "".join(f"{p:>9}" for p in PHASES)
    print(f"{'N':>3} {'nx':>5} {'total s':>8} {'cpu s':>7} {'gcc cpu':>7}{head} {'ioc s':>7} {'gen kB':>8} {'lines':>8} {'units':>5}"
          f" {'J nnz':>6}  load", flush=True)
    rows = []
    for k in args.n:
        r = measure(k, args.ioc)
        rows.append(r)
        ph = "".join(f"{r[p]:9.2f}" for p in PHASES)
        print(f"{k:3d} {r['nx']:5d} {r['total']:8.2f} {r['cpu']:7.2f} {r['gcc_cpu']:7.2f}{ph} {r.get('ioc', float('nan')):7.2f} "
              f"{r['bytes'] / 1024:8.0f} {r['lines']:8d} {r['units']:5d} {r['jnz']:6d}  "
              f"{os.getloadavg()[0]:.2f}", flush=True)
    ns = [r["N"] for r in rows]
    keys = ("total", "cpu", "gcc_cpu", *PHASES, "bytes", "lines") + (("ioc",) if args.ioc else ())
    print("exponents (N >= 8): " + ", ".join(f"{k} {fit(ns, [r[k] for r in rows]):.2f}" for k in keys))
    print(f"uptime: {os.popen('uptime').read().strip()}", flush=True)


if __name__ == "__main__":
    main()
