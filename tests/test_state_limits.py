"""Joint position and velocity limits on the next state inside the IOC's LCP (issue 12,
:mod:`sioc.controllers.limits`, ``sioc_ioc_qp_rows`` in ``csrc/iocqp.c``).

Checked against independent references: the QP with limit rows against CasADi's qpOASES
(active-set QP solver), the rows' data against numpy solves of eqs (35)-(40) and against
finite differences of the plain symplectic step; the closed loops against the limits.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from sioc.compiled import consistent_initial_state
from sioc.controllers.base import PlantState
from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.limits import StateLimits
from sioc.controllers.references import Circle, Helix
from sioc.errors import OptionsError
from sioc.experiments.closed_loop import run_closed_loop
from sioc.integrators import StepOptions, SymplecticStepper
from sioc.integrators.simulate import velocities_from_momenta
from sioc.integrators.symplectic import StepStatus
from sioc.lcp import solve_qp_rows
from sioc.plants import InternalPlant

INF = math.inf


# --------------------------------------------------------------------------- references
def qpoases(H, g, lo, hi, G, glo, ghi):
    """min u'Hu - 2 g'u  s.t.  lo <= u <= hi, glo <= G u <= ghi by CasADi's qpOASES (rows
    scaled to max |G_i| = 1 first, the same problem: qpOASES's tolerances are absolute and the
    limit rows have entries ~1e-6)."""
    cs = pytest.importorskip("casadi")
    m = H.shape[0]
    nr = np.abs(G).max(axis=1)
    nr[nr == 0] = 1.0
    G, glo, ghi = G / nr[:, None], glo / nr, ghi / nr
    Hs = 2.0 * 0.5 * (H + H.T)
    solver = cs.conic("S", "qpoases", {"h": cs.DM(Hs).sparsity(), "a": cs.DM(np.ones((G.shape[0], m))).sparsity()},
                      {"printLevel": "none", "error_on_fail": True})
    sol = solver(h=cs.DM(Hs), g=cs.DM(-2.0 * g), a=cs.DM(G), lbx=cs.DM(lo), ubx=cs.DM(hi),
                 lba=cs.DM(glo), uba=cs.DM(ghi))
    return np.array(sol["x"]).ravel()


def relaxed_reference(H, g, lo, hi, G, glo, ghi, relax):
    """The relaxed QP of the policy in (u, s): min u'Hu - 2g'u + sum rho_j s_j^2 over the box
    and the rows with slacks, rho_j = 1 / (relax a_j' H^-1 a_j), by qpOASES."""
    m, p = H.shape[0], G.shape[0]
    Hinv = np.linalg.inv(H)
    rows, b, sgn = [], [], []
    for i in range(p):
        nr = np.abs(G[i]).max()          # scaled rows: the same problem (rho_j s_j^2 is invariant)
        if np.isfinite(ghi[i]):
            rows.append(G[i] / nr); b.append(ghi[i] / nr); sgn.append(i)
        if np.isfinite(glo[i]):
            rows.append(-G[i] / nr); b.append(-glo[i] / nr); sgn.append(i)
    A = np.array(rows)
    L = A.shape[0]
    rho = np.array([1.0 / (relax * a @ Hinv @ a) for a in A])
    # in sigma = sqrt(rho) s (well conditioned): cost |sigma|^2, rows a_j'u - sigma_j / sqrt(rho_j) <= b_j
    HH = np.zeros((m + L, m + L)); HH[:m, :m] = H; HH[m:, m:] = np.eye(L)
    gg = np.concatenate([g, np.zeros(L)])
    AA = np.hstack([A, -np.diag(1.0 / np.sqrt(rho))])
    x = qpoases(HH, gg, np.concatenate([lo, np.full(L, -INF)]), np.concatenate([hi, np.full(L, INF)]),
                AA, np.full(L, -INF), np.array(b))
    return x[:m]


def relaxed_objective(H, g, G, glo, ghi, relax, u):
    """u'Hu - 2 g'u + sum_j rho_j max(0, a_j'u - b_j)^2 of the relaxed policy (scaled rows)."""
    Hinv = np.linalg.inv(H)
    v = float(u @ H @ u - 2 * g @ u)
    for i in range(G.shape[0]):
        nr = np.abs(G[i]).max()
        for a, b in ((G[i] / nr, ghi[i] / nr), (-G[i] / nr, -glo[i] / nr)):
            if np.isfinite(b):
                v += max(0.0, a @ u - b) ** 2 / (relax * a @ Hinv @ a)
    return v


def _rel_err(u, ref, lo, hi):
    finite = np.concatenate([lo[np.isfinite(lo)], hi[np.isfinite(hi)]])
    scale = max(np.abs(ref).max(), np.abs(finite).max() if finite.size else 0.0, 1e-300)
    return float(np.abs(u - ref).max() / scale)


# --------------------------------------------------------------------------- the QP alone
def _random_qp(rng, m, p):
    A = rng.standard_normal((m + 2, m))
    H = A.T @ A + 0.1 * np.eye(m)
    g = 3.0 * rng.standard_normal(m)
    lo = np.where(rng.random(m) < 0.25, -INF, -rng.uniform(0.2, 2.0, m))
    hi = np.where(rng.random(m) < 0.25, INF, rng.uniform(0.2, 2.0, m))
    G = rng.standard_normal((p, m)) * 10.0 ** rng.uniform(-6, 0, (p, 1))   # scales as zeta2
    c = G @ rng.uniform(lo.clip(-1, 1), hi.clip(-1, 1))                      # a feasible point
    w = np.abs(G).sum(axis=1) * rng.uniform(0.05, 0.5, p)
    glo = np.where(rng.random(p) < 0.3, -INF, c - w)
    ghi = np.where(rng.random(p) < 0.3, INF, c + w)
    return H, g, lo, hi, G, glo, ghi


def test_qp_rows_equals_qpoases_on_random_feasible_problems():
    rng = np.random.default_rng(12)
    methods, worst, active_rows = set(), 0.0, 0
    for case in range(60):
        m, p = int(rng.integers(1, 6)), int(rng.integers(1, 5))
        H, g, lo, hi, G, glo, ghi = _random_qp(rng, m, p)
        res = solve_qp_rows(H, g, lo, hi, G, glo, ghi)
        ref = qpoases(H, g, lo, hi, G, glo, ghi)
        err = _rel_err(res.u, ref, lo, hi)
        worst = max(worst, err)
        assert err <= 1e-8, (case, err, res.method)
        assert not res.relaxed and np.all(res.u >= lo) and np.all(res.u <= hi)
        Gu = G @ res.u
        tol = 1e-9 * (np.abs(G).sum(axis=1) * np.abs(res.u).max() + 1e-300)
        assert np.all(Gu <= ghi + tol) and np.all(Gu >= glo - tol)
        methods.add(res.method)
        active_rows += int(np.any(res.z_rows > 0))
    assert {"lemke", "unconstrained"} <= methods and active_rows > 10
    print(f"random feasible QPs: worst relative error vs qpOASES {worst:.2e}")


def test_qp_rows_without_rows_is_the_box_qp_bit_for_bit():
    from sioc.lcp import _library
    rng = np.random.default_rng(3)
    for _ in range(10):
        H, g, lo, hi, G, glo, ghi = _random_qp(rng, 3, 1)
        lib = _library()
        st0, u0, uu0, z0, info0 = lib.ioc_qp(H, g, lo, hi)
        st1, u1, uu1, z1, info1 = lib.ioc_qp_rows(H, g, lo, hi, np.zeros((0, 3)), np.zeros(0), np.zeros(0), 1e-6)
        assert st0 == st1 == 0
        assert np.array_equal(u0, u1) and np.array_equal(z0, z1) and np.array_equal(info0, info1[:5])


def test_dual_active_set_fallback_equals_qpoases():
    """max_pivots = 1 stops Lemke at once: the verified dual active-set method answers."""
    rng = np.random.default_rng(5)
    seen = 0
    for _ in range(30):
        H, g, lo, hi, G, glo, ghi = _random_qp(rng, 4, 3)
        res = solve_qp_rows(H, g, lo, hi, G, glo, ghi, max_pivots=1)
        ref = qpoases(H, g, lo, hi, G, glo, ghi)
        assert _rel_err(res.u, ref, lo, hi) <= 1e-8
        seen += res.method == "dual-active-set"
    assert seen > 5


def test_infeasible_rows_are_relaxed_with_exact_input_bounds():
    """Rows the box cannot satisfy: the input bounds hold exactly, and the answer is the
    relaxed QP of the documented policy (checked against qpOASES in (u, s)); for the small
    default relax its violation is the least one the box admits."""
    # 1) u1 + u2 >= 5 with |u| <= 1: the least violation is 3, at u = (1, 1)
    H = np.array([[2.0, 0.3], [0.3, 1.0]]); g = np.array([-1.0, 0.5])
    lo, hi = -np.ones(2), np.ones(2)
    G = np.array([[1.0, 1.0]]); glo, ghi = np.array([5.0]), np.array([INF])
    res = solve_qp_rows(H, g, lo, hi, G, glo, ghi)
    assert res.relaxed and np.array_equal(res.u, [1.0, 1.0]) and abs(res.violation - 3.0) < 1e-12
    # 2) random infeasible problems (rows shifted away from the box, or glo > ghi)
    rng = np.random.default_rng(8)
    checked = 0
    for case in range(30):
        m, p = int(rng.integers(1, 5)), int(rng.integers(1, 4))
        H, g, lo, hi, G, glo, ghi = _random_qp(rng, m, p)
        lo, hi = np.where(np.isfinite(lo), lo, -1.0), np.where(np.isfinite(hi), hi, 1.0)
        reach = np.abs(G) @ np.maximum(np.abs(lo), np.abs(hi))
        if case % 3 == 0:
            glo, ghi = reach + 1.0 * np.abs(G).sum(axis=1), np.full(p, INF)
        elif case % 3 == 1:
            glo, ghi = np.full(p, -INF), -reach - 0.5 * np.abs(G).sum(axis=1)
        else:
            c = G @ rng.uniform(lo, hi)
            glo, ghi = c + 0.1 * np.abs(G).sum(axis=1), c - 0.1 * np.abs(G).sum(axis=1)   # glo > ghi
        res = solve_qp_rows(H, g, lo, hi, G, glo, ghi)
        assert res.relaxed
        assert np.all(res.u >= lo) and np.all(res.u <= hi)
        ref = relaxed_reference(H, g, lo, hi, G, glo, ghi, 1e-6)
        assert _rel_err(res.u, ref, lo, hi) <= 1e-7, case
        # one one-sided row: its least violation over the box (an LP, by scipy's HiGHS); the
        # relaxed answer is within O(relax) of it
        if case % 3 != 2 and p == 1:
            v_min = min_violation(lo, hi, G, glo, ghi)
            assert res.violation <= v_min * (1 + 1e-4) + 1e-12, (res.violation, v_min)
            checked += 1
    assert checked >= 3


def min_violation(lo, hi, G, glo, ghi):
    """min over the box of the largest violation of one-sided rows: variables (u, t),
    G_i u - t <= ghi_i or -G_i u - t <= -glo_i, t >= 0, min t (scipy.optimize.linprog)."""
    from scipy.optimize import linprog
    m, p = G.shape[1], G.shape[0]
    A = np.zeros((p, m + 1)); b = np.zeros(p)
    for i in range(p):
        s = 1.0 if np.isfinite(ghi[i]) else -1.0
        A[i, :m], A[i, m], b[i] = s * G[i], -1.0, ghi[i] if s > 0 else -glo[i]
    c = np.zeros(m + 1); c[-1] = 1.0
    r = linprog(c, A_ub=A, b_ub=b, bounds=list(zip(lo, hi)) + [(0, None)], method="highs")
    assert r.status == 0
    return float(r.x[-1])


# --------------------------------------------------------------------------- controllers
ARM_LIMITS = StateLimits(position={"J1": (-0.5, 0.45), "J2": (-0.08, 0.08)}, velocity={"J1": 2.0})


def _closed_loop(cm, ref, opts, t_final):
    ctrl = SymplecticIOC(cm, ref, opts)
    plant = InternalPlant(cm, StepOptions(eta=opts.eta, eps=1e-10))
    return ctrl, run_closed_loop(ctrl, plant, t_final)


def _check_controller_qp(ctrl, t, state, x=None):
    """The controller's QP with limit rows (debug_qp) against qpOASES on the same data, and
    the rows' data against numpy solves of eqs (35)-(40) at the iterate."""
    dbg = ctrl.debug_qp(t, state, x=x)
    assert dbg.status is StepStatus.OK
    G, glo, ghi = dbg.limit_rows
    if dbg.limits_relaxed:      # rows incompatible with the bounds: the documented relaxed QP
        relax = ctrl.limits.relax
        ref = relaxed_reference(dbg.H, dbg.g, dbg.u_min, dbg.u_max, G, glo, ghi, relax)
        f = lambda u: relaxed_objective(dbg.H, dbg.g, G, glo, ghi, relax, u)
        # its condition number is ~1/relax: both optima agree in the objective to rounding,
        # and in u to ~sqrt(eps / relax) (1.5e-5 for relax = 1e-6)
        assert f(dbg.u) - f(ref) <= 1e-12 * abs(f(ref)), (f(dbg.u), f(ref))
        tol = math.sqrt(np.finfo(float).eps / relax)
    else:
        ref = qpoases(dbg.H, dbg.g, dbg.u_min, dbg.u_max, G, glo, ghi)
        tol = 1e-8
    err = _rel_err(dbg.u, ref, dbg.u_min, dbg.u_max)
    assert err <= tol, (err, dbg.method, dbg.limits_relaxed, dbg.u, ref)
    assert np.all(dbg.u >= dbg.u_min) and np.all(dbg.u <= dbg.u_max)
    # independent zeta1, zeta2 of the limit rows at the iterate (CasADi functions, numpy solves)
    cm = ctrl.model
    n, s, nl = cm.sizes.n, cm.sizes.s, len(dbg.limit_joints)
    eta = ctrl.options.eta
    xx = np.concatenate([dbg.q_k, ctrl._lk]) if x is None else np.asarray(x, float)
    F, J, _ = (np.array(a) for a in cm.step_residual("midpoint")(dbg.q_k, ctrl._pk, xx, t, eta,
                                                                   np.zeros(cm.sizes.d), np.zeros(3 * cm.sizes.nf)))
    B = np.zeros((n + s, cm.sizes.m)); B[:n] = 0.5 * eta * np.array(cm.input_matrix(dbg.q_k))
    dx = -np.linalg.solve(J, F.ravel())
    xi2 = np.linalg.solve(J, B)
    Th = np.array(cm.output_jacobian(xx[:n]))[-nl:]
    z1 = np.array(cm.output(xx[:n])).ravel()[-nl:] + Th @ dx[:n]
    z2 = Th @ xi2[:n]
    np.testing.assert_allclose(G, z2, rtol=0, atol=1e-7 * np.abs(z2).max())
    np.testing.assert_allclose(dbg.zeta1[-nl:], z1, rtol=0, atol=1e-9 * max(1.0, np.abs(z1).max()))
    return dbg, err


@pytest.mark.parametrize("bounds", [(-50.0, 50.0), ([-INF, -8.0], [8.0, INF]), (-INF, INF)])
def test_serial_arm_controller_qp_with_limits_equals_qpoases(arm, bounds):
    opts = IOCOptions(u_min=bounds[0], u_max=bounds[1], joint_limits=ARM_LIMITS)
    bounded = bool(np.any(np.isfinite(bounds[0])) or np.any(np.isfinite(bounds[1])))
    ctrl0, res = _closed_loop(arm, Circle(), opts, 1.0)
    assert res.status == "completed", res.metadata.get("message")
    ctrl = SymplecticIOC(arm, Circle(), opts)
    ctrl.reset(consistent_initial_state(arm))
    qd = velocities_from_momenta(arm, res.q, res.p, res.t)     # the plant's velocities
    active_rows = inactive = both = 0
    worst = {False: 0.0, True: 0.0}
    count = {False: 0, True: 0}
    for k in list(range(0, 30, 3)) + list(range(30, len(res.t) - 1, 23)):
        st = PlantState(res.t[k], res.q[k], qd[k], res.p[k])
        u = ctrl.step(res.t[k], st)                     # the converged iterate of this state
        q1, l1, _ = ctrl.prediction
        for x in (None, np.concatenate([q1, l1])):
            dbg, err = _check_controller_qp(ctrl, res.t[k], st, x=x)
            worst[dbg.limits_relaxed] = max(worst[dbg.limits_relaxed], err)
            count[dbg.limits_relaxed] += 1
            a = bool(np.any(dbg.z_limits > 0))
            active_rows += a
            inactive += not a
            both += a and bool(np.any(np.isin(dbg.u, np.concatenate([dbg.u_min, dbg.u_max]))))
        assert np.all(u >= ctrl.u_min) and np.all(u <= ctrl.u_max)
    assert active_rows > 0 and inactive > 0
    if bounded:
        assert both > 0          # a limit row and an input bound active together
    assert count[False] > 0
    print(f"arm bounds {bounds}: {count[False]} feasible QPs, worst relative error vs qpOASES "
          f"{worst[False]:.2e}; {count[True]} relaxed QPs, worst {worst[True]:.2e}; "
          f"{active_rows} QPs with active limit rows, {both} with bounds too")


# along 0.3 s of the helix the motor joints turn by ~0.02, 0.008, 0.019 rad at ~0.065 rad/s
DELTA_LIMITS = StateLimits(position={"R1": (-0.35, 0.012), "R2": (-INF, 0.005), "R3": (-0.3, INF)},
                           velocity={"R3": 0.1})


@pytest.mark.slow      # ~30 s per case on the slow VM; CI runs it in make test-slow
@pytest.mark.parametrize("bounds", [(-50.0, 50.0), (-INF, [50.0, 40.0, 200.0])])
def test_delta_controller_qp_with_limits_equals_qpoases(delta_tr, bounds):
    # the paper's method: its start-up drives the motor joints into these limits within 0.3 s
    # (the default soft start moves them too little to reach the limit rows)
    opts = IOCOptions.paper(Q_hat=1e13, R_hat=1.0, u_min=bounds[0], u_max=bounds[1], joint_limits=DELTA_LIMITS)
    _, res = _closed_loop(delta_tr, Helix(), opts, 0.3)
    assert res.status == "completed", res.metadata.get("message")
    ctrl = SymplecticIOC(delta_tr, Helix(), opts)
    ctrl.reset(consistent_initial_state(delta_tr))
    qd = velocities_from_momenta(delta_tr, res.q, res.p, res.t)
    active_rows = inactive = 0
    worst = {False: 0.0, True: 0.0}
    count = {False: 0, True: 0}
    for k in range(0, len(res.t) - 1, 6):
        st = PlantState(res.t[k], res.q[k], qd[k], res.p[k])
        ctrl.step(res.t[k], st)
        q1, l1, _ = ctrl.prediction
        for x in (None, np.concatenate([q1, l1])):
            dbg, err = _check_controller_qp(ctrl, res.t[k], st, x=x)
            worst[dbg.limits_relaxed] = max(worst[dbg.limits_relaxed], err)
            count[dbg.limits_relaxed] += 1
            a = bool(np.any(dbg.z_limits > 0))
            active_rows += a
            inactive += not a
    assert active_rows > 0 and inactive > 0 and count[False] > 0
    print(f"delta bounds {bounds}: {count[False]} feasible QPs, worst relative error vs qpOASES "
          f"{worst[False]:.2e}; {count[True]} relaxed QPs, worst {worst[True]:.2e}; "
          f"{active_rows} QPs with active limit rows")


def test_limit_rows_are_the_step_sensitivity_by_finite_differences(arm):
    """At the converged iterate, -zeta2_theta = d theta(q_{k+1}) / du of the plain symplectic
    step (implicit function theorem through eq 35), checked by central differences."""
    opts = IOCOptions(u_min=-INF, u_max=INF, joint_limits=ARM_LIMITS)
    ctrl = SymplecticIOC(arm, Circle(), opts)
    st0 = consistent_initial_state(arm)
    ctrl.reset(st0)
    state = PlantState(0.0, st0.q, st0.qdot, st0.p)
    u = ctrl.step(0.0, state)
    q1, l1, _ = ctrl.prediction
    dbg = ctrl.debug_qp(0.0, state, x=np.concatenate([q1, l1]))
    # eps 1e-11: the relative change of this step's Newton iterate stalls at ~2e-12 (rounding,
    # measured at the soft-start state of the defaults); the differences' own error is ~h^2
    stepper = SymplecticStepper(arm, StepOptions(eta=opts.eta, eps=1e-11, max_iter=50))
    theta = lambda q: np.array(ctrl.model.output(q)).ravel()[-2:]
    fd = np.zeros((2, arm.sizes.m))
    for c in range(arm.sizes.m):
        h = 1e-4 * max(1.0, abs(u[c]))
        up, um = u.copy(), u.copy()
        up[c] += h; um[c] -= h
        qp_ = stepper.step(st0.q, st0.p, st0.lam, 0.0, u=up, sigma=np.zeros(arm.sizes.d)).q
        qm_ = stepper.step(st0.q, st0.p, st0.lam, 0.0, u=um, sigma=np.zeros(arm.sizes.d)).q
        fd[:, c] = (theta(qp_) - theta(qm_)) / (2 * h)
    G = dbg.limit_rows[0]
    np.testing.assert_allclose(-G, fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max())
    print(f"limit-row sensitivity vs central differences: {np.abs(-G - fd).max() / np.abs(fd).max():.2e} relative")


# --------------------------------------------------------------------------- closed loops
def _joint(ctrl, res, i):
    """theta_i (N+1,) and thetadot_i (N+1,) of limited joint i along a run (from q, p)."""
    cm = ctrl.model
    nl = len(ctrl.limits.joints)
    row = cm.sizes.r - nl + i
    th = np.array([float(np.array(cm.output(q)).ravel()[row]) for q in res.q])
    qd = velocities_from_momenta(cm, res.q, res.p, res.t)
    thd = np.array([float((np.array(cm.output_jacobian(q))[row]) @ v) for q, v in zip(res.q, qd)])
    return th, thd


def test_position_limit_holds_in_closed_loop(arm):
    """The circle drives J1 to ~1.2 rad in 1.2 s; a limit hi = 0.45 rad stops it there.
    Input bounds +-3000 N m let it stop within the two steps the one-step law takes (peak
    748 N m measured).

    Tolerance: on the internal plant (the controller's own scheme) the prediction theta(q_{k+1})
    equals the plant's to 3e-16 rad (measured), and the rows are exact at the converged
    iterate, so the only error is the step's convergence test (eps = 1e-7 with the relaxed
    input update of the safeguard, which engages here: psi contracts by ~0.44 per iteration
    with the joint pinned and a 0.3 m output error): measured violation 9.4e-13 rad; tol 1e-10.
    Without the look-ahead rows the joint is held at the limit with an alternating momentum
    (end-point velocity +-0.77 rad/s, u1 = +-1600 N m every step, measured)."""
    lim = StateLimits(position={"J1": (-0.5, 0.45), "J2": (-INF, INF)}, velocity={"J1": INF})
    free = IOCOptions(u_min=-3000.0, u_max=3000.0)
    ctrl_f, res_f = _closed_loop(arm, Circle(), free, 1.2)
    ctrl, res = _closed_loop(arm, Circle(), IOCOptions(u_min=-3000.0, u_max=3000.0, joint_limits=lim), 1.2)
    assert res_f.status == res.status == "completed"
    th_free = np.array([float(np.array(ctrl.model.output(q)).ravel()[-2]) for q in res_f.q])
    th, thd = _joint(ctrl, res, 0)
    assert th_free.max() > 0.45 + 0.5                     # without the limit J1 crosses it
    viol = th.max() - 0.45
    assert viol <= 1e-10, viol
    assert np.all(np.abs(res.u) <= 3000.0)
    late = res.t >= 0.9
    # stopped at the limit (look-ahead rows): the end-point velocity is ~0 in the last 0.3 s
    assert np.abs(thd[late]).max() < 1e-4
    plain = StateLimits(position={"J1": (-0.5, 0.45), "J2": (-INF, INF)}, velocity={"J1": INF}, lookahead=False)
    ctrl_p, res_p = _closed_loop(arm, Circle(), IOCOptions(u_min=-3000.0, u_max=3000.0, joint_limits=plain), 1.2)
    th_p, thd_p = _joint(ctrl_p, res_p, 0)
    assert th_p.max() - 0.45 <= 1e-8 and np.abs(thd_p[late]).min() > 0.1      # the alternating mode
    print(f"position limit: max violation {viol:.2e} rad (free run {th_free.max():.3f} rad); late |thetadot| "
          f"{np.abs(thd[late]).max():.1e} rad/s (without look-ahead {np.abs(thd_p[late]).max():.2f}, "
          f"|u1| {np.abs(res_p.u[late, 0]).max():.0f} N m); output error at the end "
          f"{np.abs(res.error[-1]).max():.3f} m (free {np.abs(res_f.error[-1]).max():.2e} m)")


def test_velocity_limit_holds_in_closed_loop(arm):
    """J1 follows the circle at ~1 rad/s; vmax = 0.6 rad/s on the end-point velocity."""
    lim = StateLimits(position={"J1": (-INF, INF), "J2": (-INF, INF)}, velocity={"J1": 0.6})
    opts = IOCOptions.paper(u_min=-3000.0, u_max=3000.0, joint_limits=lim)
    ctrl_f, res_f = _closed_loop(arm, Circle(), IOCOptions.paper(u_min=-3000.0, u_max=3000.0), 1.0)
    ctrl, res = _closed_loop(arm, Circle(), opts, 1.0)
    assert res.status == "completed"
    th, thd = _joint(ctrl, res, 0)
    qd_f = velocities_from_momenta(arm, res_f.q, res_f.p, res_f.t)
    thd_free = np.array([float(np.array(ctrl.model.output_jacobian(q))[-2] @ v) for q, v in zip(res_f.q, qd_f)])
    assert thd_free.max() > 0.6 + 0.3
    # the scheme's end-point velocity, the quantity the rows bound
    thd_ep = np.zeros_like(thd)
    thd_ep[0] = thd[0]
    for k in range(len(th) - 1):
        thd_ep[k + 1] = 2 * (th[k + 1] - th[k]) / opts.eta - thd[k]
    ep_err = np.abs(thd_ep[1:] - thd[1:]).max()
    assert thd_ep.max() <= 0.6 + 1e-6
    assert thd.max() <= 0.6 + max(ep_err, 1e-6)
    print(f"velocity limit: max thetadot {thd.max():.6f} rad/s (free {thd_free.max():.3f}); end-point formula "
          f"error vs the plant {ep_err:.2e} rad/s; output error at the end {np.abs(res.error[-1]).max():.3f} m")


def test_limit_with_tight_input_bounds_is_relaxed_not_garbage(arm):
    """Within +-50 N m the one-step law cannot stop J1 (1 rad/s, ~3.3 kg m^2) at its limit:
    the rows are relaxed, the input bounds hold exactly, the run completes, and the overshoot
    is the braking the bounds allow."""
    lim = StateLimits(position={"J1": (-0.5, 0.45), "J2": (-INF, INF)}, velocity={"J1": INF})
    ctrl = _Recording(SymplecticIOC(arm, Circle(), IOCOptions(joint_limits=lim)))
    plant = InternalPlant(arm, StepOptions(eta=0.002, eps=1e-10))
    res = run_closed_loop(ctrl, plant, 1.5)
    assert res.status == "completed"
    assert np.all(res.bound_violations == 0) and np.all(np.abs(res.u) <= 50.0)
    th, thd = _joint(ctrl.inner, res, 0)
    over = th.max() - 0.45
    n_relaxed = int(np.sum(np.array(ctrl.relaxed) > 0))
    assert n_relaxed > 0 and over < 0.1
    print(f"tight bounds: overshoot {over:.4f} rad, {n_relaxed} steps with relaxed rows")


class _Recording:
    """A controller wrapper recording limit_relaxations after every step."""

    def __init__(self, inner):
        self.inner, self.relaxed = inner, []

    def step(self, t, state):
        u = self.inner.step(t, state)
        self.relaxed.append(self.inner.limit_relaxations)
        return u

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_start_outside_the_limit_recovers(arm):
    """q0 has theta_J1 = 0 but the limit is [0.05, 0.45]: infeasible at first (relaxed, input
    bounds exact); the joint enters at full torque, overshoots, comes back (relaxed again:
    measured minimum 0.040 rad, 7 relaxed steps, the last at t = 0.07 s), and from 0.1 s on it
    stays within the limits."""
    lim = StateLimits(position={"J1": (0.05, 0.45), "J2": (-INF, INF)}, velocity={"J1": INF})
    ctrl = _Recording(SymplecticIOC(arm, Circle(), IOCOptions(u_min=-3000.0, u_max=3000.0, joint_limits=lim)))
    res = run_closed_loop(ctrl, InternalPlant(arm, StepOptions(eta=0.002, eps=1e-10)), 0.6)
    assert res.status == "completed" and ctrl.relaxed[0] > 0
    assert np.all(np.abs(res.u) <= 3000.0)
    th, _ = _joint(ctrl.inner, res, 0)
    rel = np.array(ctrl.relaxed)
    after = res.t >= 0.1
    assert np.all(th[after] >= 0.05 - 1e-10) and np.all(th <= 0.45 + 1e-10)
    assert not np.any(rel[res.t[1:] > 0.1])
    print(f"start outside: {int(np.sum(rel > 0))} relaxed steps, the last at t = "
          f"{res.t[1 + np.flatnonzero(rel)[-1]]:.3f} s; minimum after entering {th[5:].min():.4f} rad")


# --------------------------------------------------------------------------- options
@pytest.mark.parametrize("bad, words", [
    ({"position": {"J1": (0.5, 0.5)}}, "lo < hi"),
    ({"position": {"J1": (0.5, -0.5)}}, "lo < hi"),
    ({"position": {"J1": (math.nan, 0.5)}}, "NaN"),
    ({"velocity": {"J1": -1.0}}, "> 0"),
    ({"velocity": {"J1": 0.0}}, "> 0"),
    ({"velocity": {"J1": math.nan}}, "NaN"),
    ({"velocity": {"J1": "fast"}}, "number"),
    ({"position": {"J1": 0.5}}, "(lo, hi)"),
    ({"speed": {"J1": 1.0}}, "unknown keys"),
    ({"position": {"J1": (0, 1)}, "relax": 0.0}, "relax"),
    ({"position": {"J1": (0, 1)}, "lookahead": "yes"}, "lookahead"),
    (42, "joint_limits must be"),
])
def test_bad_joint_limits_raise_options_error(bad, words):
    with pytest.raises(OptionsError, match=None) as exc:
        IOCOptions(joint_limits=bad)
    assert words in str(exc.value)


def test_joint_limits_checked_against_the_model(arm, delta_paper):
    with pytest.raises(OptionsError, match="unknown joint 'J7'"):
        SymplecticIOC(arm, Circle(), IOCOptions(joint_limits={"position": {"J7": (-1, 1)}}))
    with pytest.raises(OptionsError, match="outside \\[-pi, pi\\]"):
        SymplecticIOC(arm, Circle(), IOCOptions(joint_limits={"position": {"J1": (-4, 1)}}))
    with pytest.raises(OptionsError, match="no joint_limits"):
        SymplecticIOC(arm, Circle(), IOCOptions(joint_limits="model"))
    sph = [j.name for j in delta_paper.model.joints if j.kind == "spherical"][0]
    with pytest.raises(OptionsError, match="revolute or prismatic"):
        SymplecticIOC(delta_paper, Helix(), IOCOptions(joint_limits={"velocity": {sph: 1.0}}))


def test_limits_from_a_urdf_model():
    from sioc.model import load_urdf
    from sioc.model.urdf import example_robot_file
    try:
        path = example_robot_file("panda_description/urdf/panda.urdf")
    except Exception:                                      # example-robot-data missing
        pytest.skip("example-robot-data is not installed")
    m = load_urdf(path, locked_joints=["panda_finger_joint1", "panda_finger_joint2"])
    lim = StateLimits.from_model(m)
    file = m.joint_limits
    pos = dict((j, (a, b)) for j, a, b in lim.position)
    vel = dict(lim.velocity)
    assert set(pos) == {j for j, L in file.items() if math.isfinite(L.lower)} and len(pos) >= 7
    for j, (a, b) in pos.items():
        # revolute limits beyond +-pi (joint 4's 3.75 rad) cannot be expressed: no row
        want = tuple(v if abs(v) <= math.pi else math.copysign(INF, v) for v in (file[j].lower, file[j].upper))
        assert (a, b) == want
        assert vel[j] == file[j].velocity
    assert any(abs(L.upper) > math.pi for L in file.values())        # that case is covered


def test_default_off_is_the_paper_method(arm):
    """joint_limits=None (the default): no extra output rows, the box-only QP of sioc_ioc_qp,
    and the same trajectory as an empty StateLimits (which resolves to no limits)."""
    assert IOCOptions().joint_limits is None
    c0, r0 = _closed_loop(arm, Circle(), IOCOptions(), 0.2)
    c1, r1 = _closed_loop(arm, Circle(), IOCOptions(joint_limits=StateLimits()), 0.2)
    assert c0.limits is None and c1.limits is None and c0.model is arm and c0.sizes.r == arm.sizes.r
    assert np.array_equal(r0.u, r1.u) and np.array_equal(r0.q, r1.q)
    dbg = c0.debug_qp(0.0, PlantState(0.0, r0.q[0], np.zeros(arm.sizes.n), r0.p[0]))
    assert dbg.limit_rows is None and dbg.method in ("unconstrained", "lemke", "active-set")
    assert c0.limit_relaxations == 0


def test_limits_take_the_c_entry_in_step_and_in_the_chunked_loop(arm):
    """The joint-limit bounds follow the measured velocity every step: step() computes them in
    its C entry (sioc_ioc_endpoint_step; the full path only for the soft start's first step),
    with the same bits as the full path (tests/test_golden.py), and the chunked closed loop runs
    the same entry."""
    from sioc.experiments.closed_loop import compiled_pairing
    lim = StateLimits(position={"J1": (-0.5, 0.45)})
    ctrl = SymplecticIOC(arm, Circle(), IOCOptions.paper(joint_limits=lim))
    plant = InternalPlant(arm, StepOptions(eta=ctrl.options.eta))
    assert compiled_pairing(ctrl, plant) is None
    python_steps = []
    inner = ctrl._slow_step
    ctrl._slow_step = lambda t, st: python_steps.append(t) or inner(t, st)
    st = plant.reset()
    ctrl.reset(st)
    for _ in range(5):
        st = plant.advance(ctrl.step(st.t, st))
    assert python_steps == [] and ctrl.limit_bounds is not None


def test_velocity_limit_bounds_with_a_delay_follow_the_predicted_state(arm):
    """With input_delay_steps = d the step solved is t_{k+d} -> t_{k+d+1}, so the velocity and
    look-ahead bounds on theta_{k+d+1} come from the predicted theta_{k+d}, thetadot_{k+d}
    (an independent prediction here: SymplecticStepper with the pending input, velocities by
    velocities_from_momenta, theta by the joint-coordinate outputs)."""
    from sioc.compiled import compile_model, consistent_initial_state
    from sioc.controllers.ioc import with_joint_outputs
    lim = StateLimits(position={"J1": (-0.5, 0.45), "J2": (-0.3, 0.3)}, velocity={"J1": 0.2, "J2": 0.4})
    opts = IOCOptions(u_min=-50.0, u_max=50.0, joint_limits=lim, input_delay_steps=1)
    ctrl = SymplecticIOC(arm, Circle(), opts)
    plant = InternalPlant(arm, StepOptions(eta=opts.eta, eps=1e-10), initial_state=consistent_initial_state(arm))
    st = plant.reset()
    ctrl.reset(st)
    stepper = SymplecticStepper(arm, StepOptions(eta=opts.eta, eps=opts.eps, max_iter=opts.max_iter))
    theta_of = compile_model(with_joint_outputs(arm.model, ["J1", "J2"], "chk"))
    u_pend, lam = np.zeros(arm.sizes.m), np.zeros(arm.sizes.s)
    for k in range(30):
        lam_k = ctrl._lk.copy()
        u = ctrl.step(st.t, st)
        pred = stepper.step(st.q, st.p, lam_k, st.t, u_pend)     # the pending input, zero at first
        qd = velocities_from_momenta(arm, pred.q, pred.p, st.t + opts.eta)[0]
        y, Y = np.array(theta_of.output(pred.q)).ravel(), np.array(theta_of.output_jacobian(pred.q))
        r0 = arm.sizes.r
        theta, thetadot = y[r0:], Y[r0:] @ qd
        mid = theta + 0.5 * opts.eta * thetadot
        vmax = np.array([0.2, 0.4])
        lo = np.maximum(np.maximum([-0.5, -0.3], mid - 0.5 * opts.eta * vmax), 0.5 * (np.array([-0.5, -0.3]) + mid))
        hi = np.minimum(np.minimum([0.45, 0.3], mid + 0.5 * opts.eta * vmax), 0.5 * (np.array([0.45, 0.3]) + mid))
        got_lo, got_hi = ctrl.limit_bounds
        np.testing.assert_allclose(got_lo, lo, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got_hi, hi, rtol=0, atol=1e-12)
        u_pend = u
        st = plant.advance(u)
