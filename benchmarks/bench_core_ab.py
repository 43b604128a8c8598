"""Benchmark: the C core of a git revision against the working tree's, side by side (issue 11).

A change to the hand-written C (``src/sioc/csrc``) is measured here on the same model in one
process: library A is compiled from the C files of ``--rev`` (read with ``git show``; the
Python side, the generated model code and the pivot order are the working tree's), library B
from the working tree.  For the spatial N-link chain, each library runs one closed loop with the
defaults (0.2 s, internal plant); the recorded states are then replayed through each library's C
IOC step and its symplectic step (3 calls per state), state by state with A and B in turn
(``benchmarks/_replay.py``: ``replay_ioc_interleaved``, ``time_steps_interleaved``), for
``--rounds`` rounds, so that this VM's speed changes (2x within seconds) hit both alike.
Prints the medians, the IOC phases per iteration, the ratios B / A, and how far B's closed loop
is from A's (the same bits unless the change is meant to round differently).

Only revisions whose C functions the working tree's binder can load are comparable (the C API
has to be the same), and whose ``sparse.c`` reads the LU that the working tree's
``sioc.compiled.sparse`` emits (the two forms of issue 24: ``SIOC_FACTOR_GEN_COLS``); the model
libraries are the diagnostics builds (the IOC phase profile).

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_core_ab.py --rev 2cffe9e [--n 64] [--rounds 5]
[--head-terms 0]``
(compiles two libraries per N; ``SIOC_CACHE_DIR`` is honoured).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _replay import interleaved_round  # noqa: E402
from bench_scaling import ETA, phase_medians, yardstick, plant_eps  # noqa: E402

os.environ.setdefault("SIOC_DIAGNOSTICS", "1")   # the diagnostics build of the model libraries (bench_phase, ioc_profile, ...)

ROOT = Path(__file__).resolve().parents[1]
CSRC = ("core.c", "loop.c", "sparse.c", "denselu.c", "iocqp.c", "lemke.c", "post.c", "diagnostics.c")


def sources_at(rev: str) -> dict:
    """{file name: text} of the C core at git revision ``rev`` (the files it has)."""
    out = {}
    for name in CSRC:
        proc = subprocess.run(["git", "show", f"{rev}:src/sioc/csrc/{name}"], cwd=ROOT,
                              capture_output=True, text=True)
        if proc.returncode == 0:
            out[name] = proc.stdout
    return out


def build(n: int, texts: dict | None, head_terms: int | None = None):
    """The chain's model, closed loop, controller and stepper with the C core ``texts``
    (None: the working tree's) and, if given, sparse.HEAD_MAX_TERMS = head_terms."""
    from sioc.compiled import cbuild, compile_model, consistent_initial_state, sparse
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.integrators import StepOptions
    from sioc.integrators.symplectic import SymplecticStepper
    from sioc.plants import InternalPlant
    from sioc.robots import spatial_chain
    keep_src, keep_head = cbuild.core_source, sparse.HEAD_MAX_TERMS
    if texts is not None:
        if "SIOC_FACTOR_GEN_COLS" not in texts["sparse.c"]:
            raise SystemExit("--rev predates the LU tables the working tree emits (issue 24's two "
                             "forms): its sparse.c cannot be compiled with them")
        cbuild.core_source = lambda name: texts[name] if name in texts else keep_src(name)
    if head_terms is not None:
        sparse.HEAD_MAX_TERMS = head_terms
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cm = compile_model(spatial_chain(n))
            s0 = consistent_initial_state(cm)
            y0 = np.asarray(cm.output(s0.q), dtype=float).ravel()

            def ref(t):
                return y0 + 0.03 * np.array([np.sin(3 * t), 1 - np.cos(3 * t), 0.5 * np.sin(2 * t)])[:len(y0)]
            eps = plant_eps(cm.sizes.n + cm.sizes.s)
            ctrl = SymplecticIOC(cm, ref, IOCOptions(eta=ETA, Q_hat=1e8, R_hat=1.0, u_min=-50.0, u_max=50.0))
            res = run_closed_loop(ctrl, InternalPlant(cm, StepOptions(eta=ETA, eps=eps)), 0.2,
                                  check_eta=False)
            stepper = SymplecticStepper(cm, StepOptions(eta=ETA, eps=eps))
    finally:
        cbuild.core_source, sparse.HEAD_MAX_TERMS = keep_src, keep_head
    return dict(ctrl=ctrl, res=res, s0=s0, stepper=stepper, m=cm.sizes.m, ioc=[], phases=[], step=[])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", required=True, help="git revision of library A's C core")
    ap.add_argument("--n", type=int, nargs="+", default=[64])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--head-terms", type=int, default=None,
                    help="B's sparse.HEAD_MAX_TERMS (0: no straight-line head, as A before it)")
    args = ap.parse_args()
    old = sources_at(args.rev)
    for n in args.n:
        a, b = build(n, old), build(n, None, args.head_terms)
        print(yardstick(), "(before the rounds)", flush=True)
        both = (a, b)
        for _ in range(args.rounds):             # state by state, in turn
            interleaved_round(both)
        print(yardstick(), "(after the rounds)", flush=True)
        du = float(np.abs(a["res"].u - b["res"].u).max())
        dq = float(np.abs(a["res"].q - b["res"].q).max())
        print(f"chain{n}: A = C core of {args.rev}, B = working tree"
              + ("" if args.head_terms is None else f" (HEAD_MAX_TERMS {args.head_terms})")
              + f"; {args.rounds} rounds, state by state; "
              f"B's closed loop vs A's: max |du| {du:.1e} N m, max |dq| {dq:.1e}", flush=True)
        for label, x in (("A", a), ("B", b)):
            st, ioc = np.median(x["step"]) / 1e3, np.median(x["ioc"]) / 1e3
            ph = phase_medians(x["phases"])
            print(f"  {label}: symplectic step {st:8.1f} us ({st / (np.median(a['step']) / 1e3):4.2f}x) | "
                  f"IOC step {ioc:8.1f} us ({ioc / (np.median(a['ioc']) / 1e3):4.2f}x) | per IOC iteration: "
                  + "  ".join(f"{k} {v:.1f}" for k, v in ph.items()), flush=True)


if __name__ == "__main__":
    main()
