"""The IOC output sensitivity zeta2 = C J^-1 B (eqs 36, 40) by transposed solves (issue 11).

``output_sensitivity`` in core.c computes Z = J^-T [C'; 0] by transposed solves of the sparse
static-pivot LU (or of the dense fallback LU) and zeta2 = Z' B, and the state update
xi2 u = J^-1 (B u) by one solve, instead of forming xi2 = J^-1 B by m solves.  Checked here:

* the transposed solve against numpy (sparse LU and dense fallback),
* the sensitivity against numpy's C solve(J, B) (several blocks of right-hand sides, zero and
  sparse rows of C),
* the IOC step, closed loop, psi map and debug QP against the previous implementation (kept
  as the workspace's "reference" mode), to 1e-12.
"""
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from sioc.compiled import compile_model, consistent_initial_state  # noqa: E402
from sioc.controllers.base import PlantState  # noqa: E402
from sioc.controllers.ioc import IOCOptions, SymplecticIOC  # noqa: E402
from sioc.errors import CompilationError, ShapeError  # noqa: E402
from sioc.integrators import StepOptions  # noqa: E402
from sioc.integrators.symplectic import SymplecticStepper  # noqa: E402
from sioc.robots import spatial_chain  # noqa: E402

ETA = 0.002


@pytest.fixture(scope="module")
def chain5():
    return compile_model(spatial_chain(5))


@pytest.fixture(scope="module")
def four_bar():
    from test_redundant import four_bar as fb
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return compile_model(fb())


MODELS = ["arm", "delta_tr", "chain5", "four_bar"]


def _point(cm, seed=0):
    """(lib, ws, qk, pk, x): a perturbed iterate x = (q, lambda) near the consistent q0."""
    lib = cm.library("midpoint")
    ws = lib.workspace()
    s0 = consistent_initial_state(cm)
    rng = np.random.default_rng(seed)
    x = np.concatenate([s0.q + 1e-3 * rng.standard_normal(cm.sizes.n),
                        0.1 * rng.standard_normal(cm.sizes.s)])
    return lib, ws, s0.q, s0.p + 0.1 * rng.standard_normal(cm.sizes.n), x


#: solver settings: the static-pivot sparse LU, and tau > 1 (every pivot rejected: the
#: counted dense partial-pivoting fallback)
SOLVERS = {"sparse": 0.0, "fallback": 2.0}


@pytest.mark.parametrize("mode", sorted(SOLVERS))
@pytest.mark.parametrize("name", MODELS)
def test_transposed_solve_matches_numpy(request, name, mode):
    lib, ws, qk, pk, x = _point(request.getfixturevalue(name))
    lib.set_solver(ws, "sparse", SOLVERS[mode])
    F, J = lib.eval_newton_sparse(ws, qk, pk, x, 0.0, ETA)
    Jd = J.toarray()
    rng = np.random.default_rng(1)
    for k in (1, 3, 11):                      # one column, a partial block, 8 + 3
        Bm = rng.standard_normal((lib.nx, k))
        st, X, fb = lib.newton_solve_t(ws, J, Bm)
        assert st == 0 and fb == (1 if mode == "fallback" else 0)
        ref = np.linalg.solve(Jd.T, Bm)
        assert np.abs(X - ref).max() <= 1e-9 * np.abs(ref).max()
        # backward error of one LU solve
        scale = np.abs(Jd).max() * np.abs(X).max()
        assert np.abs(Jd.T @ X - Bm).max() <= 1e-13 * scale
    st, x1, _ = lib.newton_solve_t(ws, J, F)
    assert st == 0 and x1.shape == F.shape
    assert np.allclose(Jd.T @ x1, F, rtol=0, atol=1e-13 * np.abs(Jd).max() * np.abs(x1).max())


def _sensitivity_references(lib, ws, cm, qk, pk, x, C):
    """(accurate C J^-1 B, LAPACK's error on it): J^-1 B by numpy with two steps of
    iterative refinement on long-double residuals (J is a saddle-point matrix, unscaled
    cond(J) ~ 1e12-1e13, so a plain double solve is accurate only to ~1e-12-1e-9 of the
    largest entry), and the larger error of the two double-precision LAPACK evaluations
    C solve(J, B) and solve(J', C')' B against it."""
    _, J = lib.eval_newton(ws, qk, pk, x, 0.0, ETA)
    A, _ = lib.eval_inputs(ws, qk)
    n, s = cm.sizes.n, cm.sizes.s
    B = np.vstack([0.5 * ETA * A, np.zeros((s, A.shape[1]))])
    X = np.linalg.solve(J, B).astype(np.longdouble)
    for _ in range(2):
        R = B.astype(np.longdouble) - J.astype(np.longdouble) @ X
        X = X + np.linalg.solve(J, R.astype(float))
    ref = (C.astype(np.longdouble) @ X[:n]).astype(float)
    fwd = C @ np.linalg.solve(J, B)[:n]
    Cp = np.hstack([C, np.zeros((C.shape[0], s))])
    trn = np.linalg.solve(J.T, Cp.T).T @ B
    return ref, max(np.abs(fwd - ref).max(), np.abs(trn - ref).max())


@pytest.mark.parametrize("mode", sorted(SOLVERS))
@pytest.mark.parametrize("name", MODELS)
def test_output_sensitivity_matches_numpy(request, name, mode):
    cm = request.getfixturevalue(name)
    lib, ws, qk, pk, x = _point(cm, seed=2)
    lib.set_solver(ws, "sparse", SOLVERS[mode])
    n = cm.sizes.n
    rng = np.random.default_rng(3)
    _, Yq = lib.eval_output(ws, x[:n])
    C = np.vstack([Yq,                                   # the output rows of eq (40)
                   rng.standard_normal((9, n)),          # dense rows: blocks of 16, 8, 4
                   np.zeros((1, n)),                     # a zero row (a zero row of zeta2)
                   np.eye(n)[[n - 1, 0]]])               # single-coordinate rows
    st, Z, fb = lib.output_sensitivity(ws, qk, pk, x, 0.0, ETA, C)
    assert st == 0 and fb == (1 if mode == "fallback" else 0)
    assert Z.shape == (C.shape[0], cm.sizes.m)
    ref, err_lapack = _sensitivity_references(lib, ws, cm, qk, pk, x, C)
    # as accurate as LAPACK on the same problem (or to 1e-12 of the largest entry)
    assert np.abs(Z - ref).max() <= max(10 * err_lapack, 1e-12 * np.abs(ref).max())
    assert np.all(Z[Yq.shape[0] + 9] == 0.0)
    # a single row alone gives the same row
    st, z1, _ = lib.output_sensitivity(ws, qk, pk, x, 0.0, ETA, C[-1:])
    assert st == 0 and np.abs(z1[0] - Z[-1]).max() <= 1e-13 * np.abs(Z).max()


def test_output_sensitivity_rejects_bad_shapes(arm):
    lib, ws, qk, pk, x = _point(arm)
    with pytest.raises(ShapeError, match="C must have shape"):
        lib.output_sensitivity(ws, qk, pk, x, 0.0, ETA, np.zeros((2, arm.sizes.n + 1)))
    with pytest.raises(ShapeError, match="rows"):
        lib.newton_solve_t(ws, lib.eval_newton_sparse(ws, qk, pk, x, 0.0, ETA)[1], np.zeros(3))
    with pytest.raises(ValueError, match="IOC mode"):
        lib.set_ioc_mode(ws, "fast")


def _controller(cm, mode):
    s0 = consistent_initial_state(cm)
    y0 = np.asarray(cm.output(s0.q), dtype=float).ravel()
    ref = lambda t: y0 + 0.02 * np.array([np.sin(3 * t), 1 - np.cos(3 * t), 0.5 * np.sin(2 * t)])[:len(y0)]
    ctrl = SymplecticIOC(cm, ref, IOCOptions.paper(Q_hat=1e8, R_hat=1.0, u_min=-5.0, u_max=5.0))
    ctrl.lib.set_ioc_mode(ctrl._ws, mode)
    ctrl.reset(s0)
    return ctrl, s0


def _closed_loop(cm, mode, steps=40):
    ctrl, s0 = _controller(cm, mode)
    plant = SymplecticStepper(cm, StepOptions(eta=ctrl.options.eta, eps=1e-10))
    q, p, lam = s0.q.copy(), s0.p.copy(), s0.lam.copy()
    us, its = [], []
    for k in range(steps):
        t = k * ctrl.options.eta
        u = ctrl.step(t, PlantState(t, q, np.zeros(cm.sizes.n), p))
        its.append(ctrl.iterations)
        r = plant.step(q, p, lam, t, u=u)
        q, lam, p = r.q, r.lam, r.p
        us.append(np.concatenate([u, q]))
    return np.array(us), its, ctrl


@pytest.mark.parametrize("name", ["arm", "delta_tr", "chain5"])
def test_ioc_closed_loop_equals_reference(request, name):
    """Same closed loop as the previous implementation (xi2 = J^-1 B by m solves): states to
    1e-12; the input (Q_hat = 1e8, a high-gain function of the measured q) over the first
    10 steps to 1e-12 (afterwards the last-bit differences of q come back amplified, as for
    the sparse against the dense LU in test_sparse_solve)."""
    cm = request.getfixturevalue(name)
    new, its_new, ctrl = _closed_loop(cm, "transposed")
    old, its_old, _ = _closed_loop(cm, "reference")
    m = cm.sizes.m
    if name == "chain5":
        assert ctrl.sizes.r > m                # posture rows: more outputs than inputs
    assert its_new == its_old
    assert np.abs(new[:, m:] - old[:, m:]).max() <= 1e-12 * max(1.0, np.abs(old[:, m:]).max())
    assert np.abs(new[:10, :m] - old[:10, :m]).max() <= 1e-12 * max(1.0, np.abs(old[:, :m]).max())
    assert np.abs(old[:, :m]).max() > 1e-3                   # the inputs are not trivial


@pytest.mark.parametrize("name", ["arm", "delta_tr", "chain5"])
def test_debug_qp_and_psi_equal_reference(request, name):
    """One IOC iteration from a perturbed iterate: the QP (H, g, zeta2), its solution and
    x^(j+1) of sioc_ioc_debug, and psi of sioc_ioc_psi, in both modes."""
    cm = request.getfixturevalue(name)
    out = {}
    for mode in ("transposed", "reference"):
        ctrl, s0 = _controller(cm, mode)
        st = PlantState(0.0, s0.q, np.zeros(cm.sizes.n), s0.p)
        ctrl.step(0.0, st)
        rng = np.random.default_rng(5)
        x = np.concatenate([s0.q + 1e-3 * rng.standard_normal(cm.sizes.n), s0.lam])
        psi = ctrl._psi_c(0.0, x)
        dbg = ctrl.debug_qp(0.0, st, x=x)
        out[mode] = (dbg, psi)
    (d1, p1), (d0, p0) = out["transposed"], out["reference"]

    def close(a, b):
        a, b = np.asarray(a, float), np.asarray(b, float)
        return np.abs(a - b).max() <= 1e-12 * max(1e-300, np.abs(b).max())
    for key in ("H", "g", "zeta2", "u", "u_unc", "x_new"):
        assert close(getattr(d1, key), getattr(d0, key)), key
    assert close(p1, p0)
    assert np.abs(d0.zeta2).max() > 0 and np.abs(p0 - x).max() > 0


@pytest.mark.parametrize("name", ["arm", "delta_tr", "chain5"])
def test_auto_mode_picks_the_mode_with_fewer_solves(request, name):
    """A fresh workspace's mode ("auto") is the reference (m single solves) for m <= 3 - the
    arm (m = 2), the delta (m = 3) - and the blocked transposed solves otherwise: the 5-link
    chain (m = 5).  Same closed loop to the last bit as the mode it picks."""
    cm = request.getfixturevalue(name)
    auto, its_auto, ctrl = _closed_loop(cm, "auto")
    picked = "reference" if ctrl.sizes.m <= 3 else "transposed"
    assert picked == ("transposed" if name == "chain5" else "reference")
    ref, its_ref, _ = _closed_loop(cm, picked)
    assert its_auto == its_ref and np.array_equal(auto, ref)


def test_profile_counts_iterations(delta_tr, monkeypatch):
    """The IOC phase profile (diagnostics build: SIOC_DIAGNOSTICS=1 gives the controller that
    library) times every phase of every iteration; a user's library has no profiler."""
    ctrl, _ = _controller(delta_tr, "transposed")
    assert not ctrl.lib.diagnostics
    with pytest.raises(CompilationError, match="diagnostics build"):
        ctrl.lib.set_ioc_mode(ctrl._ws, "transposed", profile=True)
    monkeypatch.setenv("SIOC_DIAGNOSTICS", "1")
    ctrl, s0 = _controller(delta_tr, "transposed")
    assert ctrl.lib.diagnostics
    ctrl.lib.set_ioc_mode(ctrl._ws, "transposed", profile=True)
    ctrl.lib.ioc_profile(ctrl._ws, reset=True)
    ctrl.step(0.0, PlantState(0.0, s0.q, np.zeros(delta_tr.sizes.n), s0.p))
    prof = ctrl.lib.ioc_profile(ctrl._ws)
    assert prof["iterations"] == ctrl.iterations >= 1
    assert all(prof[k] > 0 for k in ctrl.lib.IOC_PHASES)
    assert ctrl.lib.ioc_profile(ctrl._ws)["iterations"] == 0          # reset
