"""Check: the defaults (no joint limits) give bit-identical closed loops on two source trees.

Runs four fixed closed loops (serial arm: default options with the paper's disturbance, 1 s;
Qv_hat + one-sided bounds, 0.6 s; ``IOCOptions.robust`` + S_hat, 0.6 s; delta robot, helix,
0.3 s) on the internal plant and saves q, p, u, iterations and pivots to an .npz; with
``--compare other.npz`` it reports every array that differs bitwise.

Run from the repository root (base = the commit before the joint limits; BASE any scratch
directory)::

    BASE=$(mktemp -d); git archive a3e8863 src | tar -x -C "$BASE"
    PYTHONPATH="$BASE/src" .venv/bin/python benchmarks/check_default_unchanged.py "$BASE/base.npz"
    PYTHONPATH=src .venv/bin/python benchmarks/check_default_unchanged.py "$BASE/new.npz" --compare "$BASE/base.npz"
"""
from __future__ import annotations

import argparse

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="npz file to write")
    ap.add_argument("--compare", default=None, help="npz of the other source tree")
    args = ap.parse_args(argv)
    from sioc.compiled import compile_model
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.controllers.references import Circle, Helix
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.robots import paper_disturbance
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    from sioc.robots import delta_robot, serial_arm

    arm = compile_model(serial_arm())
    delta = compile_model(delta_robot(variant="translational"))
    cases = {
        "arm_default": (arm, Circle(), IOCOptions(), paper_disturbance, 1.0),
        "arm_qv_inf": (arm, Circle(), IOCOptions(Qv_hat=3e7, u_min=[-np.inf, -8.0], u_max=[8.0, np.inf]),
                       paper_disturbance, 0.6),
        "arm_robust": (arm, Circle(), IOCOptions.robust(S_hat=1e-3), None, 0.6),
        "delta_default": (delta, Helix(), IOCOptions(Q_hat=1e13), None, 0.3),
    }
    out = {}
    for name, (cm, ref, opts, dist, T) in cases.items():
        ctrl = SymplecticIOC(cm, ref, opts, disturbance=dist)
        plant = InternalPlant(cm, StepOptions(eta=opts.eta, eps=1e-10), disturbance=dist)
        res = run_closed_loop(ctrl, plant, T, disturbance=dist)
        if res.status != "completed":
            raise SystemExit(f"{name}: {res.status}")
        for k in ("q", "p", "u", "iterations", "pivots"):
            out[f"{name}.{k}"] = np.asarray(getattr(res, k))
    np.savez(args.out, **out)
    print(f"saved {len(out)} arrays to {args.out}")
    if args.compare:
        other = np.load(args.compare)
        bad = [k for k in out if k not in other.files or not np.array_equal(out[k], other[k])]
        print(f"{len(out)} arrays compared bitwise: {len(bad)} differ {bad}")
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
