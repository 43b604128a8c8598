"""Energy error of the uncontrolled serial arm against the step length eta, with eta * omega_max.

This is the table behind the thresholds of :func:`sioc.integrators.simulate.check_step_size`
(warn above eta * omega_max = ETA_OMEGA_WARN, refuse above ETA_OMEGA_MAX): the arm starts at
rest from the paper's q0 (both bars horizontal/vertical, the chaotic double-pendulum swing) and
runs 10 s with the midpoint scheme; omega_max is the highest natural frequency of the
constrained linearization at the initial state.  The energy error is max |E - E0| over the run
relative to the maximum kinetic energy of the accurate run (eta = 0.002 s).

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/eta_sweep.py``.
"""
from __future__ import annotations

import numpy as np


def main():
    from sioc.compiled import compile_model, consistent_initial_state
    from sioc.integrators import StepOptions, simulate
    from sioc.integrators.simulate import ETA_OMEGA_MAX, ETA_OMEGA_WARN, natural_frequency_max
    from sioc.robots import serial_arm
    cm = compile_model(serial_arm())
    st = consistent_initial_state(cm)
    w = natural_frequency_max(cm, st.q, st.lam)
    print(f"serial arm: omega_max at the initial state = {w:.4f} rad/s; "
          f"thresholds: warn > {ETA_OMEGA_WARN:g}, refuse > {ETA_OMEGA_MAX:g}")
    scale = None
    print(f"{'eta [s]':>8} {'eta*omega':>10} {'steps':>6} {'status':>10} {'max|E-E0|/Tmax':>16}")
    for eta in (0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0):
        r = simulate(cm, 10.0, options=StepOptions(eta=eta), initial_state=st, check_eta=False)
        if scale is None:
            scale = float(r.kinetic.max())
        dE = float(np.abs(r.energy - r.energy[0]).max())
        print(f"{eta:8g} {eta * w:10.4f} {r.metadata['steps']:6d} {r.status:>10} {dE / scale:16.3e}")


if __name__ == "__main__":
    main()
