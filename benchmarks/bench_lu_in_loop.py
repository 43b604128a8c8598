"""Benchmark: the forms of the sparse LU inside the closed loop, side by side (issue 11).

``bench_lu_forms.py`` times the factorization forms in a tight loop, where the code and the
tables stay in cache.  Inside the IOC iteration the model evaluation, the sensitivity and the
QP run between two factorizations, and on large models the straight-line form's code (about
28 bytes of machine code per Crout term) no longer fits in L2.  This benchmark builds the
spatial N-link chain once per form, in one process:

* ``split``: the split straight-line factorization and solve (-O1 units, constant indices),
* ``tables``: the table form, the terms as interleaved 16-bit pairs (``sioc_ct``),
* ``head``: the split straight-line code for the leading columns up to ``--head-terms`` Crout
  terms (``sparse.HEAD_MAX_TERMS``), then the table form (``sparse.straight_line_columns``),

runs one closed loop per form (the defaults, 0.2 s, internal plant), then replays the recorded
states through each library's C IOC step (``benchmarks/_replay.py``, one cold call per state)
and times the symplectic step on the same states (3 calls per state), state by state with the
forms in turn (``_replay.replay_ioc_interleaved`` / ``time_steps_interleaved``), for ``--rounds``
rounds, so that the machine's speed changes hit every form alike.  Prints the
medians, the IOC phase split per iteration and the ratios to the form the thresholds pick.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_lu_in_loop.py [--n 32 64] [--rounds 3]``
(compiles one library per form and N: minutes at N = 64; ``SIOC_CACHE_DIR`` is honoured).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _replay import interleaved_round  # noqa: E402
from bench_scaling import ETA, phase_medians, yardstick, plant_eps  # noqa: E402

os.environ.setdefault("SIOC_DIAGNOSTICS", "1")   # the diagnostics build of the model libraries (bench_phase, ioc_profile, ...)

FORMS = {"split": dict(split=10 ** 9), "tables": dict(split=0, head=0),
         # the straight-line head (sparse.HEAD_MAX_TERMS, or --head-terms) and then the tables
         "head": dict(split=0),
         # the Newton residual's code, each with the LU form the thresholds pick: one
         # straight-line function of the whole model, or per-shape functions of the pieces
         "straight": dict(shared=10 ** 12), "shared": dict(shared=0)}
LU_FORMS = ("split", "tables", "head")


def _form(form: str) -> dict:
    """The thresholds of a form: FORMS[form], or for "head<T>" the head form with T terms."""
    if form.startswith("head") and form[4:].isdigit():
        return dict(FORMS["head"], head=int(form[4:]))
    return FORMS[form]


def build(n: int, form: str):
    from sioc.compiled import compile_model, consistent_initial_state, sparse
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.integrators import StepOptions
    from sioc.integrators.symplectic import SymplecticStepper
    from sioc.plants import InternalPlant
    from sioc.robots import spatial_chain
    from sioc.compiled import functions
    keep = sparse.SPLIT_MAX_TERMS, functions.SHARED_MIN_JNZ, sparse.HEAD_MAX_TERMS
    sparse.SPLIT_MAX_TERMS = _form(form).get("split", keep[0])
    functions.SHARED_MIN_JNZ = _form(form).get("shared", keep[1])
    sparse.HEAD_MAX_TERMS = _form(form).get("head", keep[2])
    try:
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cm = compile_model(spatial_chain(n))
            lib = cm.library("midpoint")
        tc = time.perf_counter() - t0
    finally:
        sparse.SPLIT_MAX_TERMS, functions.SHARED_MIN_JNZ, sparse.HEAD_MAX_TERMS = keep
    s0 = consistent_initial_state(cm)
    y0 = np.asarray(cm.output(s0.q), dtype=float).ravel()

    def ref(t):
        return y0 + 0.03 * np.array([np.sin(3 * t), 1 - np.cos(3 * t), 0.5 * np.sin(2 * t)])[:len(y0)]
    eps = plant_eps(cm.sizes.n + cm.sizes.s)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ctrl = SymplecticIOC(cm, ref, IOCOptions(eta=ETA, Q_hat=1e8, R_hat=1.0, u_min=-50.0, u_max=50.0))
    res = run_closed_loop(ctrl, InternalPlant(cm, StepOptions(eta=ETA, eps=eps)), 0.2, check_eta=False)
    stepper = SymplecticStepper(cm, StepOptions(eta=ETA, eps=eps))
    terms = int(sparse.crout_terms(lib.lib.sioc_symbolic).terms)
    return dict(form=form, ctrl=ctrl, res=res, s0=s0, stepper=stepper, m=cm.sizes.m, compile_s=tc,
                terms=terms, jnz=int(lib.jnz), ioc=[], phases=[], step=[])


def main():
    from sioc.compiled import sparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[32, 64])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--forms", nargs="+", default=list(LU_FORMS),
                    help="the LU forms (default), or 'straight shared': the Newton residual's "
                         "code as one function or shared per piece shape; head<T>: the "
                         "head form with a head of T terms")
    ap.add_argument("--head-terms", type=int, default=None,
                    help="Crout terms of the 'head' form's straight-line head (default: "
                         "sparse.HEAD_MAX_TERMS)")
    args = ap.parse_args()
    for f in args.forms:
        if f not in FORMS and not (f.startswith("head") and f[4:].isdigit()):
            ap.error(f"unknown form {f!r} (one of {', '.join(FORMS)}, or head<T>)")
    if args.head_terms is not None:
        FORMS["head"]["head"] = args.head_terms
    from sioc.compiled import functions
    for n in args.n:
        builds = [build(n, f) for f in args.forms]
        terms = builds[0]["terms"]
        if set(args.forms) <= set(LU_FORMS):
            pick = ("split" if terms <= sparse.SPLIT_MAX_TERMS else "head" if sparse.HEAD_MAX_TERMS > 0
                    else "tables")
        else:
            pick = "shared" if builds[0]["jnz"] > functions.SHARED_MIN_JNZ else "straight"
        pick = pick if pick in args.forms else args.forms[0]
        print(yardstick(), "(before the rounds)", flush=True)
        for _ in range(args.rounds):             # state by state, in turn
            interleaved_round(builds)
        print(yardstick(), "(after the rounds)", flush=True)
        base = next(b for b in builds if b["form"] == pick)
        print(f"chain{n}: {terms} Crout terms, {builds[0]['jnz']} nonzeros of J; the thresholds pick "
              f"'{pick}' (SPLIT_MAX_TERMS {sparse.SPLIT_MAX_TERMS}, SHARED_MIN_JNZ "
              f"{functions.SHARED_MIN_JNZ}); {args.rounds} rounds, state by state", flush=True)
        for b in builds:
            st, ioc = np.median(b["step"]) / 1e3, np.median(b["ioc"]) / 1e3
            ph = phase_medians(b["phases"])
            print(f"  {b['form']:8s} compile {b['compile_s']:6.1f} s | symplectic step {st:8.1f} us "
                  f"({st / (np.median(base['step']) / 1e3):4.2f}x) | IOC step {ioc:8.1f} us "
                  f"({ioc / (np.median(base['ioc']) / 1e3):4.2f}x) | per IOC iteration: factor "
                  f"{ph['factor']:6.1f} eval {ph['eval_F_J']:6.1f} zeta2 {ph['zeta2']:6.1f} "
                  f"xi1+output {ph['xi1_output']:5.1f} QP assembly {ph['qp_assembly']:5.1f} "
                  f"QP {ph['qp']:5.1f} us; median iterations "
                  f"{np.median([p['iterations'] for p in b['phases']]):.0f}", flush=True)


if __name__ == "__main__":
    main()
