"""Record the golden closed loops of :mod:`cases` (run once on the main of 2026-12-25, before
the controller's restructuring; ``tests/test_golden.py`` replays them).

    PYTHONPATH=src:tests .venv/bin/python tests/golden/record.py [robot or part of a case name ...]

For each case: the internal plant from its initial state, the controller stepped STEPS times;
the states it was given (t, q, qdot, p) and the inputs it returned are saved to
``tests/data/golden/<case>.npz``.  A case whose run fails records the steps up to the failure
and the error's type (its state is the last one, its input row NaN).
"""
from __future__ import annotations

import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import cases  # noqa: E402

OUT = pathlib.Path(__file__).resolve().parents[1] / "data" / "golden"


def record(case) -> dict:
    ctrl, plant = cases.build(*case)
    st = plant.reset()
    ctrl.reset(st)
    T, Q, QD, P, U = [], [], [], [], []
    error = ""
    for k in range(cases.STEPS):
        t = st.t
        T.append(t); Q.append(st.q.copy()); QD.append(st.qdot.copy())
        P.append(st.p.copy() if st.p is not None else np.full_like(st.q, np.nan))
        try:
            u = ctrl.step(t, st)
        except Exception as exc:          # noqa: BLE001 - recorded: the replay must fail the same way
            error = type(exc).__name__
            U.append(np.full(ctrl.sizes.m, np.nan))
            break
        U.append(u.copy())
        st = plant.advance(u)
    return dict(t=np.array(T), q=np.array(Q), qdot=np.array(QD), p=np.array(P), u=np.array(U),
                error=np.array(error))


def main(argv):
    """argv: robot names or parts of case names (default: every case)."""
    OUT.mkdir(parents=True, exist_ok=True)
    for case in cases.all_cases():
        if argv and not any(a == case[0] or a in cases.case_name(*case) for a in argv):
            continue
        rec = record(case)
        name = cases.case_name(*case)
        np.savez_compressed(OUT / f"{name}.npz", **rec)
        u = rec["u"]
        print(f"{name:45s} steps {len(u):4d} |u|max {np.abs(u).max() if u.size else 0:9.3g} {rec['error']}",
              flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
