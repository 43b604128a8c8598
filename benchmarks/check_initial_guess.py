"""Check: the extrapolated initial guess of the IOC iteration (IOCOptions.initial_guess) against
the paper's x^(0) = x_k, on default-option closed loops of the serial arm (circle, eq 55
disturbance, 4 s) and the delta robot (helix, 2 s): the largest differences of u and q over the
run and the Newton iteration counts after 1 s.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/check_initial_guess.py``.
"""
from __future__ import annotations

import numpy as np


def run(name: str, guess: str):
    from sioc.compiled import compile_model
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.controllers.references import Circle, Helix
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    from sioc.robots import delta_robot, serial_arm
    if name == "serial arm":
        cm, ref, T = compile_model(serial_arm()), Circle(), 4.0
        dist = lambda t: np.array([np.sin(t), 1 - np.cos(t)])   # noqa: E731 - eq (55)
        opts = IOCOptions(initial_guess=guess)
    else:
        cm, ref, T, dist = compile_model(delta_robot()), Helix(), 2.0, None
        opts = IOCOptions(Q_hat=1e13, R_hat=1.0, u_min=-200, u_max=200, initial_guess=guess)
    ctrl = SymplecticIOC(cm, ref, opts, disturbance=dist)
    plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10), disturbance=dist)
    return run_closed_loop(ctrl, plant, T, disturbance=dist)


def main():
    for name in ("serial arm", "delta"):
        a, b = run(name, "paper"), run(name, "extrapolate")
        k = int(np.searchsorted(a.t, 1.0))
        hist = lambda r: {int(v): int(c) for v, c in zip(*np.unique(r.iterations[k:], return_counts=True))}  # noqa: E731
        print(f"{name}: {a.status} / {b.status}; max |du| {np.abs(a.u - b.u).max():.2e} N m (max |u| "
              f"{np.abs(a.u).max():.1f}), max |dq| {np.abs(a.q - b.q).max():.2e}; iterations after 1 s: "
              f"paper's x_k {hist(a)} (median {np.median(a.iterations[k:]):.0f}), extrapolated {hist(b)} "
              f"(median {np.median(b.iterations[k:]):.0f})")


if __name__ == "__main__":
    main()
