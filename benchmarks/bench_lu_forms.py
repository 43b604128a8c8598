"""Benchmark: the forms of the sparse Newton factorization and solve, side by side (issue 11).

For spatial N-link chains (``sioc.robots.spatial_chain``), in C (``sioc_bench_phase``, no
interpreter in the loop; best of 30 samples of 50 calls, interleaved): the numeric
factorization in use (straight-line C: inline up to ``STRAIGHT_LINE_MAX_TERMS`` Crout terms,
split into units up to ``SPLIT_MAX_TERMS``) against the term-table form on the same J, the
solve in use against its table form, and the model evaluation of F and J for scale.  Also
checks that the forms give the same bits (``sparse_factor_compare``).  The model libraries are
the diagnostics builds (``SIOC_DIAGNOSTICS``), which hold the table form of small models too.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_lu_forms.py [N ...]`` (default 8 16 32 64).
"""
from __future__ import annotations

import os
import sys

import numpy as np

os.environ.setdefault("SIOC_DIAGNOSTICS", "1")   # the diagnostics build of the model libraries (bench_phase, ioc_profile, ...)


def main(argv=None):
    from sioc.compiled import compile_model, consistent_initial_state, sparse
    from sioc.robots import spatial_chain
    ns = [int(a) for a in (argv or [])] or [8, 16, 32, 64]
    print(f"uptime: {os.popen('uptime').read().strip()}")
    kinds = {5: "factor (in use)", 9: "factor (table form)", 6: "solve (in use)",
             10: "solve (table form)", 0: "eval F, J"}
    libs = {}
    for N in ns:
        cm = compile_model(spatial_chain(N))
        lib = cm.library("midpoint")
        s0 = consistent_initial_state(cm)
        x = np.concatenate([s0.q, s0.lam])
        ws = lib.workspace()
        _, J = lib.eval_newton_sparse(ws, s0.q, s0.p, x, 0.0, 0.002)
        c = lib.sparse_factor_compare(ws, J)
        terms = sparse.crout_terms(lib.lib.sioc_symbolic).terms
        libs[N] = (lib, ws, s0.q, s0.p, x, c, terms)
    best = {N: {k: np.inf for k in kinds} for N in ns}
    for _ in range(30):
        for N, (lib, ws, q, p, x, _, _) in libs.items():
            for k in kinds:
                best[N][k] = min(best[N][k], lib.bench_phase(ws, k, 50, q, p, x, 0.0, 0.002) / 1e3)
    for N, (lib, ws, q, p, x, c, terms) in libs.items():
        form = ("inline straight-line" if terms <= sparse.STRAIGHT_LINE_MAX_TERMS else
                "split straight-line" if c["straight_line"] else c["factor_form"])
        b = best[N]
        print(f"chain{N}: {terms} Crout terms ({form}); same bits as the table form: "
              f"{c['d_tab'] == 0.0 and c['d_solve'] == 0.0}; "
              + "  ".join(f"{kinds[k]} {b[k]:.2f} us" for k in kinds)
              + f"  | factor table / in use {b[9] / b[5]:.2f}, solve {b[10] / b[6]:.2f}")
    print(f"uptime: {os.popen('uptime').read().strip()}")


if __name__ == "__main__":
    main(sys.argv[1:])
