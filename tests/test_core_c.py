"""The C core boundary: re-entrancy, sizes checked at load, typed binder, option checks,
exact infinite bounds, and the controller's own IOC QP against BVLS (issue 10)."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from sioc.compiled import compile_model, consistent_initial_state
from sioc.controllers.base import PlantState
from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.references import Circle, Helix
from sioc.errors import CompilationError, OptionsError, ShapeError
from sioc.experiments.closed_loop import run_closed_loop
from sioc.integrators import StepOptions, SymplecticStepper
from sioc.integrators.symplectic import StepStatus
from sioc.plants import InternalPlant
from sioc.robots import paper_disturbance, spatial_chain

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- helpers
def _closed_loop(cm, ref, opts, t_final, disturbance=None):
    ctrl = SymplecticIOC(cm, ref, opts, disturbance=disturbance)
    plant = InternalPlant(cm, StepOptions(eta=opts.eta, eps=1e-10), disturbance=disturbance)
    return run_closed_loop(ctrl, plant, t_final, disturbance=disturbance)


@pytest.fixture(scope="module")
def arm_states(arm):
    """Measured states (t, q, p) along 1 s of the paper's circle (start-up saturation: the
    paper's method, whose start-up kick the default soft start removes)."""
    res = _closed_loop(arm, Circle(), IOCOptions.paper(), 1.0, paper_disturbance)
    assert res.status == "completed"
    return res


def _replay(ctrl, cm, res, n_steps):
    st0 = consistent_initial_state(cm)
    ctrl.reset(st0)
    U = np.zeros((n_steps, cm.sizes.m))
    X = np.zeros((n_steps, cm.sizes.n + cm.sizes.s))
    zero = np.zeros(cm.sizes.n)
    for k in range(n_steps):
        U[k] = ctrl.step(res.t[k], PlantState(res.t[k], res.q[k], zero, res.p[k]))
        q1, l1, _ = ctrl.prediction
        X[k, :cm.sizes.n] = q1
        X[k, cm.sizes.n:] = l1
    return U, X


def _run_threads(funcs):
    out = [None] * len(funcs)
    errors = []
    barrier = threading.Barrier(len(funcs))

    def worker(i):
        try:
            barrier.wait()
            out[i] = funcs[i]()
        except BaseException as exc:   # pragma: no cover - reported below
            errors.append(exc)
    threads = [threading.Thread(target=worker, args=(i,)) for i in range(len(funcs))]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors, errors
    return out


# --------------------------------------------------------------------------- re-entrancy
def test_two_ioc_controllers_in_threads_are_bit_identical_to_sequential(arm, arm_states):
    """ctypes releases the GIL: with the scratch in a per-controller workspace two
    controllers on one CompiledModel (one .so) may run concurrently."""
    n_steps = len(arm_states.t) - 1
    make = [lambda: SymplecticIOC(arm, Circle(), IOCOptions(), disturbance=paper_disturbance),
            lambda: SymplecticIOC(arm, Circle(), IOCOptions(Q_hat=3e11, u_min=-30, u_max=30),
                                  disturbance=paper_disturbance)]
    seq = [_replay(f(), arm, arm_states, n_steps) for f in make]
    assert not np.array_equal(seq[0][0], seq[1][0])        # the two runs really differ
    for _ in range(3):
        ctrls = [f() for f in make]
        par = _run_threads([lambda c=c: _replay(c, arm, arm_states, n_steps) for c in ctrls])
        for (u_s, x_s), (u_p, x_p) in zip(seq, par):
            assert np.array_equal(u_s, u_p)
            assert np.array_equal(x_s, x_p)


def test_two_steppers_in_threads_are_bit_identical_to_sequential(arm, arm_states):
    res = arm_states
    lam = consistent_initial_state(arm).lam
    n_steps = len(res.t) - 1

    def run(stepper, sign):
        Q = np.zeros((n_steps, arm.sizes.n))
        for k in range(n_steps):
            out = stepper.step(res.q[k], res.p[k], lam, res.t[k], u=sign * res.u[k + 1],
                               sigma=paper_disturbance(res.t[k] + 0.001))
            Q[k] = out.q
        return Q

    seq = [run(SymplecticStepper(arm), s) for s in (1.0, -1.0)]
    assert not np.array_equal(seq[0], seq[1])
    for _ in range(3):
        steppers = [SymplecticStepper(arm), SymplecticStepper(arm)]
        par = _run_threads([lambda s=s, g=g: run(s, g) for s, g in zip(steppers, (1.0, -1.0))])
        for a, b in zip(seq, par):
            assert np.array_equal(a, b)


# --------------------------------------------------------------------------- sizes at load
def test_model_changed_after_compile_is_a_compilation_error_not_a_segfault():
    """Adding a 40-row constraint after compile_model, then stepping, used to build the C
    library from the changed model with the old sizes and crash the process."""
    script = textwrap.dedent("""
        import numpy as np
        from sioc.compiled import compile_model, consistent_initial_state
        from sioc.errors import CompilationError
        from sioc.integrators import SymplecticStepper
        from sioc.model import CustomConstraint
        from sioc.robots import serial_arm
        model = serial_arm()
        cm = compile_model(model)
        st = consistent_initial_state(cm)
        model.add_constraint(CustomConstraint(
            "extra", lambda kin, t: [kin.coordinates("bar1")[0][0] - 0.5 for _ in range(40)], 40))
        try:
            stepper = SymplecticStepper(cm)
            out = stepper.step(st.q, st.p, st.lam, 0.0)
            assert np.all(np.isfinite(out.q))
            print("STEPPED")
        except CompilationError as exc:
            assert "compile" in str(exc), exc
            print("COMPILATION_ERROR")
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          cwd=ROOT, env={**os.environ,
                                         "PYTHONPATH": str(ROOT / "src")}, timeout=600)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
    assert proc.stdout.strip().splitlines()[-1] in ("STEPPED", "COMPILATION_ERROR")


def test_library_sizes_are_checked_against_the_compiled_model(arm):
    from dataclasses import replace
    from sioc.compiled.binder import ModelLibrary
    raw = arm.library("midpoint").lib
    ModelLibrary(raw, arm.sizes, "midpoint", "serial_arm")          # consistent: accepted
    with pytest.raises(CompilationError, match=r"s=52.*s=12|s=12.*s=52"):
        ModelLibrary(raw, replace(arm.sizes, s=52), "midpoint", "serial_arm")
    with pytest.raises(CompilationError, match="variant='start'"):
        ModelLibrary(raw, arm.sizes, "start", "serial_arm")


def test_typed_binder_rejects_wrong_buffers(arm):
    lib = arm.library("midpoint")
    ws = lib.workspace()
    n = arm.sizes.n
    with pytest.raises(ShapeError):
        lib.eval_inputs(ws, np.zeros(n + 1))
    with pytest.raises(ShapeError):
        lib.step_call(np.zeros(3), *[np.zeros(k) for k in (n, n, 12, 2, 2, 1, n, 12, n, 8)],
                      eta=0.002, eps=1e-7, max_iter=5)
    import ctypes
    with pytest.raises(ctypes.ArgumentError):      # a short workspace never reaches C
        lib._eval_inputs(np.zeros(4), np.zeros(n), np.zeros((n, 2), order="F"),
                         np.zeros((n, 2), order="F"))


# --------------------------------------------------------------------------- option checks
@pytest.mark.parametrize("kw", [dict(max_iter=2 ** 31), dict(max_iter=2 ** 40), dict(max_iter=True),
                                dict(max_iter=5.0), dict(max_iter=0), dict(eps=float("nan")),
                                dict(eps=True), dict(eta=float("nan")), dict(max_iter="5")])
def test_step_settings_refused(kw):
    with pytest.raises(OptionsError):
        StepOptions(**kw)
    with pytest.raises(OptionsError):
        IOCOptions(**kw)


def test_step_settings_accepted_at_the_int_limit():
    assert StepOptions(max_iter=2 ** 31 - 1).max_iter == 2 ** 31 - 1
    assert StepOptions(max_iter=np.int64(7)).max_iter == 7


# --------------------------------------------------------------------------- infinite bounds
def test_delta_one_sided_infinite_bound_equals_unreachable_finite_bound(delta_tr):
    """u_min = -inf must act like an unreachable finite bound: the same closed loop to
    round-off and no spurious BOUND_VIOLATION (main: up to 96 N m apart)."""
    runs = {}
    for lo in (-np.inf, -1e4):
        # the paper's method: its start-up kick makes the upper bound active (the default soft
        # start avoids it)
        opts = IOCOptions.paper(Q_hat=1e13, R_hat=1.0, u_min=lo, u_max=50.0)
        res = _closed_loop(delta_tr, Helix(), opts, 0.6)
        assert res.status == "completed", res.metadata.get("message")
        runs[lo] = res
    a, b = runs[-np.inf], runs[-1e4]
    assert np.abs(a.u).max() < 1e4 and np.any(a.u[1:] == 50.0)   # upper bound active
    scale = np.abs(b.u).max()
    assert np.abs(a.u - b.u).max() <= 1e-9 * scale
    assert np.abs(a.q - b.q).max() <= 1e-9


# --------------------------------------------------------------------------- QP vs BVLS
def _psd_sqrt(A):
    w, V = np.linalg.eigh(0.5 * (A + A.T))
    return (V * np.sqrt(np.clip(w, 0.0, None))).T      # S with S' S = A


def _bvls_of_debug(dbg, cm):
    """Reference u of eq (37) incl. the velocity term, by BVLS on the stacked form
    [S_Q zeta2; S_V zeta2; S_R] u ~ [S_Q e; S_V (e - d_k); 0], from the debug data."""
    Qhat = dbg.Q - dbg.Qv
    dk = np.array(cm.output(dbg.q_k)).ravel() - dbg.y_ref_k
    SQ, SV, SR = _psd_sqrt(Qhat), _psd_sqrt(dbg.Qv), _psd_sqrt(dbg.R)
    A = np.vstack([SQ @ dbg.zeta2, SV @ dbg.zeta2, SR])
    b = np.concatenate([SQ @ dbg.e, SV @ (dbg.e - dk), np.zeros(dbg.R.shape[0])])
    sol = lsq_linear(A, b, bounds=(dbg.u_min, dbg.u_max), method="bvls", tol=1e-15, max_iter=2000)
    assert sol.success
    # the stacked form has the same Hessian and gradient as the core's QP
    np.testing.assert_allclose(A.T @ A, dbg.H, rtol=1e-9, atol=1e-12 * np.abs(dbg.H).max())
    np.testing.assert_allclose(A.T @ b, dbg.g, rtol=1e-9, atol=1e-9 * np.abs(dbg.g).max() + 1e-300)
    return sol.x


def _independent_zeta(cm, ctrl, dbg, t, sigma, fext, variant="midpoint"):
    """zeta2 and e of eqs (36)-(40) at x^(0) from the CasADi functions (numpy solves)."""
    n, s = cm.sizes.n, cm.sizes.s
    eta = ctrl.options.eta
    x = np.concatenate([dbg.q_k, ctrl._lk])
    F, J, _ = (np.array(a) for a in cm.step_residual(variant)(dbg.q_k, ctrl._pk, x, t, eta,
                                                                sigma, fext))
    B = np.zeros((n + s, cm.sizes.m))
    B[:n] = 0.5 * eta * np.array(cm.input_matrix(dbg.q_k))
    dx = -np.linalg.solve(J, F.ravel())
    xi2 = np.linalg.solve(J, B)
    Yq = np.array(cm.output_jacobian(x[:n]))
    e = np.array(cm.output(x[:n])).ravel() + Yq @ dx[:n] - dbg.y_ref
    return Yq @ xi2[:n], e


def _check_debug_qp(cm, ctrl, t, state, sigma=None, fext=None):
    # the controller's own QP is over its internal outputs: the user's rows plus, for
    # redundant actuation (m > output rank), the posture rows (sioc.controllers.ioc)
    cm = ctrl.model
    dbg = ctrl.debug_qp(t, state)
    assert dbg.status is StepStatus.OK
    u_ref = _bvls_of_debug(dbg, cm)
    finite = np.concatenate([dbg.u_min[np.isfinite(dbg.u_min)], dbg.u_max[np.isfinite(dbg.u_max)]])
    scale = max(np.abs(u_ref).max(), np.abs(finite).max() if finite.size else 0.0)
    err = np.abs(dbg.u - u_ref).max() / scale
    assert err <= 1e-9, (err, dbg.method, dbg.u, u_ref)
    assert np.all(dbg.u >= dbg.u_min) and np.all(dbg.u <= dbg.u_max)
    # the QP data themselves agree with an independent evaluation of eqs (36)-(40)
    sig = np.zeros(cm.sizes.d) if sigma is None else sigma
    fe = np.zeros(3 * cm.sizes.nf) if fext is None else fext
    Z, e = _independent_zeta(cm, ctrl, dbg, t, sig, fe)
    np.testing.assert_allclose(dbg.zeta2, Z, rtol=0, atol=1e-7 * np.abs(Z).max())
    np.testing.assert_allclose(dbg.e, e, rtol=0, atol=1e-7 * max(np.abs(e).max(), 1e-12))
    return dbg, err


@pytest.mark.parametrize("bounds", [
    (-50.0, 50.0),
    ([-np.inf, -8.0], [8.0, np.inf]),          # one-sided on each input
    ([-np.inf, -np.inf], [6.0, np.inf]),       # one input unbounded
    ([-10.0, -np.inf], [np.inf, 3.0]),
])
@pytest.mark.parametrize("Qv", [0.0, 3e7])
def test_serial_arm_controller_qp_equals_bvls(arm, arm_states, bounds, Qv):
    res = arm_states
    opts = IOCOptions(u_min=bounds[0], u_max=bounds[1], Qv_hat=Qv)
    ctrl = SymplecticIOC(arm, Circle(), opts, disturbance=paper_disturbance)
    ctrl.reset(consistent_initial_state(arm))
    methods = set()
    active = 0
    for k in list(range(0, 40, 3)) + list(range(200, len(res.t) - 1, 60)):
        st = PlantState(res.t[k], res.q[k], np.zeros(arm.sizes.n), res.p[k])
        dbg, _ = _check_debug_qp(arm, ctrl, res.t[k], st, sigma=paper_disturbance(res.t[k] + 0.001))
        methods.add(dbg.method)
        active += int(np.any(dbg.u == dbg.u_min) or np.any(dbg.u == dbg.u_max))
    assert active > 0 and "lemke" in methods


@pytest.mark.parametrize("bounds", [
    (-50.0, 50.0),
    (-np.inf, [50.0, 40.0, 200.0]),
    ([-30.0, -np.inf, -np.inf], [np.inf, 30.0, np.inf]),
])
def test_delta_controller_qp_equals_bvls(delta_tr, bounds):
    opts = IOCOptions(Q_hat=1e13, R_hat=1.0, u_min=bounds[0], u_max=bounds[1])
    res = _closed_loop(delta_tr, Helix(), opts, 0.1)
    assert res.status == "completed"
    ctrl = SymplecticIOC(delta_tr, Helix(), opts)
    ctrl.reset(consistent_initial_state(delta_tr))
    active = 0
    for k in range(0, len(res.t) - 1, 5):
        st = PlantState(res.t[k], res.q[k], np.zeros(delta_tr.sizes.n), res.p[k])
        dbg, _ = _check_debug_qp(delta_tr, ctrl, res.t[k], st)
        active += int(np.any(dbg.u == dbg.u_min) or np.any(dbg.u == dbg.u_max))
    assert active > 0




def _chain_case(k):
    cm = compile_model(spatial_chain(k))
    L = 0.3 * k
    ref = lambda t: np.array([0.1 * L + 0.3 * L * np.sin(3 * t), 0.2 * L * (1 - np.cos(3 * t)),
                              -L + 0.1 * L * np.sin(2 * t)])
    rng = np.random.default_rng(k)
    lo = np.where(rng.random(k) < 0.4, -np.inf, -rng.uniform(0.01, 0.1, k))
    hi = np.where(rng.random(k) < 0.4, np.inf, rng.uniform(0.01, 0.1, k))
    if k == 1:
        lo, hi = np.array([-np.inf]), np.array([0.01])
    opts = IOCOptions(Q_hat=1e8, R_hat=1.0, u_min=lo, u_max=hi)
    return cm, ref, opts


@pytest.mark.parametrize("k", [1, 3])      # m = 8 (> 60 s: an 8-link chain) runs with -m slow below
def test_chain_controller_qp_equals_bvls(k):
    cm, ref, opts = _chain_case(k)
    assert cm.sizes.m == k
    res = _closed_loop(cm, ref, opts, 0.1)
    assert res.status == "completed", res.metadata.get("message")
    ctrl = SymplecticIOC(cm, ref, opts)
    ctrl.reset(consistent_initial_state(cm))
    active = 0
    for j in range(0, len(res.t) - 1, 4):
        st = PlantState(res.t[j], res.q[j], np.zeros(cm.sizes.n), res.p[j])
        dbg, _ = _check_debug_qp(cm, ctrl, res.t[j], st)
        active += int(np.any(dbg.u == dbg.u_min) or np.any(dbg.u == dbg.u_max))
    assert active > 0


@pytest.mark.slow
@pytest.mark.parametrize("k", [2, 4, 5, 6, 7, 8])
def test_chain_controller_qp_equals_bvls_all_m(k):
    test_chain_controller_qp_equals_bvls(k)
