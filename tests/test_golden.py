"""Golden closed loops: the controller's inputs on recorded states equal those of the main of
2026-12-25 (before the controller's restructuring, issue 24) to 1e-12 relative.

Every combination of {paper method, defaults} x {no limits, joint limits} x {no delay,
delay 1} x {no posture, posture} on the serial arm (default suite) and on the delta, the
UR5 and the Panda (slow suite); the grid and the recorder are ``tests/golden/``.  The states
are fed in the recorded order to a fresh controller, so its history (warm starts, the soft
start's offset, the pending inputs of the delay) is the recorded one's.
"""
from __future__ import annotations

import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent / "golden"))
import cases  # noqa: E402

from sioc.interfaces import PlantState  # noqa: E402

DATA = pathlib.Path(__file__).resolve().parent / "data" / "golden"
RTOL = 1e-12


def _params():
    out = []
    for case in cases.all_cases():
        marks = [pytest.mark.slow] if case[0] != "serial_arm" else []
        out.append(pytest.param(case, id=cases.case_name(*case), marks=marks))
    return out


def replay(case):
    """(inputs of a fresh controller on the recorded states, the recording); a recording that
    ended in an error (its last input row NaN) must fail with the same error type there."""
    rec = np.load(DATA / f"{cases.case_name(*case)}.npz")
    ctrl, plant = cases.build(*case)
    error = str(rec["error"])
    U = []
    for k in range(len(rec["t"])):
        p = rec["p"][k]
        st = PlantState(float(rec["t"][k]), rec["q"][k].copy(), rec["qdot"][k].copy(),
                        None if np.isnan(p).all() else p.copy())
        if k == 0:
            ctrl.reset(st)
        if error and k == len(rec["t"]) - 1:
            with pytest.raises(Exception) as info:
                ctrl.step(st.t, st)
            assert type(info.value).__name__ == error
            U.append(np.full(rec["u"].shape[1], np.nan))
        else:
            U.append(ctrl.step(st.t, st))
    return np.array(U), rec


@pytest.mark.parametrize("case", _params())
def test_inputs_equal_the_recorded_main(case):
    if case[0] in ("ur5", "panda"):
        pytest.importorskip("yourdfpy")
    U, rec = replay(case)
    gold = rec["u"]
    assert U.shape == gold.shape
    if str(rec["error"]):
        U, gold = U[:-1], gold[:-1]
    scale = np.maximum(1.0, np.abs(gold).max(axis=1))
    rel = np.abs(U - gold).max(axis=1) / scale
    assert rel.max() <= RTOL, (f"step {int(rel.argmax())}: relative difference {rel.max():.2e}")


@pytest.mark.parametrize("case", _params())
def test_the_c_entry_equals_the_full_python_path_bit_for_bit(case):
    """step() (one C entry per step: sioc_ioc_checked_step, or sioc_ioc_endpoint_step with the
    end-point terms, the limit bounds that follow the state and the delay's prediction) and the
    full Python path (_slow_step: measurement processing, the prediction by SymplecticStepper)
    give the same inputs to the bit, and step() takes the C entry on every step after the soft
    start's first."""
    if case[0] in ("ur5", "panda"):
        pytest.importorskip("yourdfpy")
    rec = np.load(DATA / f"{cases.case_name(*case)}.npz")
    fast, _ = cases.build(*case)
    full, _ = cases.build(*case)
    python_steps = []
    inner = fast._slow_step
    fast._slow_step = lambda t, st: python_steps.append(t) or inner(t, st)
    n = len(rec["t"]) - (1 if str(rec["error"]) else 0)
    for k in range(n):
        st = PlantState(float(rec["t"][k]), rec["q"][k].copy(), rec["qdot"][k].copy(), rec["p"][k].copy())
        if k == 0:
            fast.reset(st)
            full.reset(st)
        u_fast, u_full = fast.step(st.t, st), full._slow_step(st.t, st)
        assert np.array_equal(u_fast, u_full), (k, u_fast - u_full)
    first = 1 if fast.options.soft_start > 0 else 0
    assert len(python_steps) == first, python_steps


@pytest.mark.parametrize("case", _params())
def test_the_chunked_loop_equals_the_generic_loop_bit_for_bit(case):
    """run_closed_loop in chunks of C steps (the rollout contract: the controller's C entry and
    the plant's sioc_step, no private fields) gives the generic loop's run to the bit, for every
    option combination (MuJoCo's rollout is tested against its Python loop the same way)."""
    from sioc.experiments.closed_loop import compiled_pairing, run_closed_loop
    if case[0] in ("ur5", "panda"):
        pytest.importorskip("yourdfpy")
    c1, p1 = cases.build(*case)
    c2, p2 = cases.build(*case)
    assert compiled_pairing(c1, p1) is None
    generic = run_closed_loop(c1, p1, 0.3)
    chunked = run_closed_loop(c2, p2, 0.3, chunked=True)
    assert chunked.metadata["loop"] == "chunked" and generic.metadata["loop"] == "generic"
    assert chunked.status == generic.status
    for name in ("u", "q", "p", "y", "iterations", "pivots", "relaxations", "phi_max", "bound_violations"):
        assert np.array_equal(getattr(chunked, name), getattr(generic, name), equal_nan=True), name
