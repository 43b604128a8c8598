"""Redundant constraints: dependent rows of Phi_q eliminated at compile time.

Mechanisms: a planar crank-rocker four-bar and a planar two-dof five-bar modelled
with 3-D revolute joints (3 dependent rows each: the out-of-plane rows of the
loop), and a bar held by two identical hinges (5 dependent rows).  Each is
compiled, initialized, integrated and controlled without a LinAlgError; the
accelerations are compared with an independent minimum-norm solution of the full
(singular but consistent) KKT system and, for the double hinge, with the closed
form of a bar pendulum.
"""
from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from sioc.compiled import compile_model, consistent_initial_state
from sioc.errors import ConstraintRankError
from sioc.integrators import StepOptions, SymplecticStepper, simulate
from sioc.model import CustomConstraint, JointTorque, Model, PointOutput, RigidBody
from sioc.model import quaternion as quat
from sioc.plants import InternalPlant

G = 9.81
MASS, RADIUS = 1.0, 0.02


def _bar_between(name, P, Q):
    """Homogeneous cylinder from P to Q (local z axis along Q - P, planar P, Q)."""
    P, Q = np.asarray(P, float), np.asarray(Q, float)
    d = (Q - P) / np.linalg.norm(Q - P)
    axis = np.cross([0.0, 0.0, 1.0], d)
    e = quat.from_axis_angle(axis / np.linalg.norm(axis), np.pi / 2)
    return RigidBody.cylinder(name, MASS, np.linalg.norm(Q - P), RADIUS, (P + Q) / 2, e)


def _circle_intersection(B, rb, D, rd):
    """Upper intersection (larger y) of circles |X - B| = rb and |X - D| = rd (plane z = 0)."""
    B, D = np.asarray(B, float)[:2], np.asarray(D, float)[:2]
    dist = np.linalg.norm(D - B)
    a = (rb ** 2 - rd ** 2 + dist ** 2) / (2 * dist)
    h = np.sqrt(rb ** 2 - a ** 2)
    mid = B + a * (D - B) / dist
    perp = np.array([-(D - B)[1], (D - B)[0]]) / dist
    X = mid + h * perp if perp[1] > 0 else mid - h * perp
    return np.array([X[0], X[1], 0.0])


def four_bar(name="rd_four_bar", crank_deg=60.0):
    """Crank-rocker (Grashof: 1 + 3.5 < 3 + 2.5, no singular configuration): ground
    pivots A = (0, 0), D = (3, 0), crank AB 1 m, coupler BC 3.5 m, rocker CD 2.5 m;
    four revolutes about Z, gravity -Y.  Motor on jA, output: Y of the crank tip B."""
    A, D = np.zeros(3), np.array([3.0, 0, 0])
    th = np.radians(crank_deg)
    B = np.array([np.cos(th), np.sin(th), 0.0])
    C = _circle_intersection(B, 3.5, D, 2.5)
    m = Model(name, gravity=(0, -G, 0))
    m.add_body(_bar_between("crank", A, B))
    m.add_body(_bar_between("coupler", B, C))
    m.add_body(_bar_between("rocker", D, C))
    z = (0, 0, 1)
    m.revolute("jA", None, "crank", point=A, axis=z)
    m.revolute("jB", "crank", "coupler", point=B, axis=z)
    m.revolute("jC", "coupler", "rocker", point=C, axis=z)
    m.revolute("jD", None, "rocker", point=D, axis=z)
    m.add_actuator(JointTorque("motor", joint="jA"))
    m.add_output(PointOutput("crank_tip", "crank", (0, 0, 0.5), components=(1,)))
    return m


def five_bar(name="rd_five_bar"):
    """Planar five-bar (2 dof): pivots A = (0, 0), E = (2, 0), cranks 1 m at 100 and
    80 degrees, distal links 1.5 m meeting at C; five revolutes about Z."""
    A, E = np.zeros(3), np.array([2.0, 0, 0])
    B = np.array([np.cos(np.radians(100)), np.sin(np.radians(100)), 0.0])
    D = E + np.array([np.cos(np.radians(80)), np.sin(np.radians(80)), 0.0])
    C = _circle_intersection(B, 1.5, D, 1.5)
    m = Model(name, gravity=(0, -G, 0))
    m.add_body(_bar_between("left", A, B))
    m.add_body(_bar_between("left_distal", B, C))
    m.add_body(_bar_between("right_distal", C, D))
    m.add_body(_bar_between("right", E, D))
    z = (0, 0, 1)
    m.revolute("jA", None, "left", point=A, axis=z)
    m.revolute("jB", "left", "left_distal", point=B, axis=z)
    m.revolute("jC", "left_distal", "right_distal", point=C, axis=z)
    m.revolute("jD", "right_distal", "right", point=D, axis=z)
    m.revolute("jE", None, "right", point=E, axis=z)
    m.add_actuator(JointTorque("motor_A", joint="jA"))
    m.add_actuator(JointTorque("motor_E", joint="jE"))
    return m


def double_hinge(name="rd_double_hinge"):
    """A 1 m bar along +X hinged at the origin about Z by two identical revolutes."""
    m = Model(name, gravity=(0, -G, 0))
    m.add_body(_bar_between("link", (0, 0, 0), (1, 0, 0)))
    m.revolute("hingeA", None, "link", point=(0, 0, 0), axis=(0, 0, 1))
    m.revolute("hingeB", None, "link", point=(0, 0, 0), axis=(0, 0, 1))
    return m


MODELS = {"four_bar": (four_bar, 3, 1), "five_bar": (five_bar, 3, 2), "double_hinge": (double_hinge, 5, 1)}


def _compile(maker):
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        cm = compile_model(maker())
    msgs = [str(w.message) for w in rec if issubclass(w.category, UserWarning)]
    return cm, msgs


@pytest.fixture(scope="module", params=list(MODELS))
def case(request):
    maker, n_dropped, dof = MODELS[request.param]
    cm, msgs = _compile(maker)
    return request.param, cm, msgs, n_dropped, dof


@pytest.fixture(scope="module")
def fb():
    return _compile(four_bar)[0]


def _named_rows(message):
    """{(owner, kind, index)} of the rows named as 'owner (kind rows 0-4)' / '(kind row 3)'
    / '(kind rows 3, 4)' in ``message``."""
    found = set()
    for owner, kind, spec in re.findall(r"(\w+) \((\w+) rows? ([0-9][0-9, -]*)\)", message):
        for part in spec.split(","):
            a, _, b = part.strip().partition("-")
            found |= {(owner, kind, k) for k in range(int(a), int(b or a) + 1)}
    return found


def _full_kkt_min_norm(cm, q, qd, u=None):
    """Independent accelerations: minimum-norm (pseudo-inverse) solution of the FULL,
    rank-deficient but consistent KKT system built from every row of the model."""
    import casadi as cs
    n = cm.sizes.n
    qs, vs = cs.SX.sym("q", n), cs.SX.sym("v", n)
    Phi = cm.model.symbolic_constraints(qs, 0.0)
    J = cs.jacobian(Phi, qs)
    gam = -cs.mtimes(cs.jacobian(cs.mtimes(J, vs), qs), vs)
    f = cs.Function("full", [qs, vs], [J, gam])
    Jf, gf = (np.array(x) for x in f(q, qd))
    M = np.array(cm.mass_matrix(q))
    Q = np.array(cm.velocity_terms(q, qd, 0.0, np.zeros(0))[0]).ravel()
    if u is not None:
        Q = Q + np.array(cm.input_matrix(q)) @ u
    sf = Jf.shape[0]
    K = np.block([[M, Jf.T], [Jf, np.zeros((sf, sf))]])
    rhs = np.concatenate([Q, gf.ravel()])
    sol = np.linalg.pinv(K, rcond=1e-12) @ rhs
    assert np.abs(K @ sol - rhs).max() < 1e-9          # the full system is consistent
    return sol[:n], Jf.T @ sol[n:]


# ---------------------------------------------------------------- compile
def test_dependent_rows_are_dropped_and_named_once(case):
    name, cm, msgs, n_dropped, dof = case
    assert cm.full_constraint_count == cm.model.s
    assert len(cm.dropped_rows) == n_dropped
    assert cm.sizes.s == cm.model.s - n_dropped == cm.constraint_rank
    assert cm.sizes.dof == dof == cm.sizes.n - cm.sizes.s
    # the kept rows are independent: Phi_q(q0) has full row rank s
    q0 = cm._normalized_q0()
    Jk = np.array(cm.constraint_jacobian(q0, 0.0))
    assert Jk.shape == (cm.sizes.s, cm.sizes.n)
    assert np.linalg.matrix_rank(Jk) == cm.sizes.s
    # the full Jacobian's rank (SVD, independent of the pivoted QR) equals s
    Jf = np.array(cm.full_constraint_jacobian(q0, 0.0))
    assert np.linalg.matrix_rank(Jf) == cm.sizes.s
    # one warning, naming every dropped row by its owner
    assert len(msgs) == 1
    assert _named_rows(msgs[0]) == {(r.owner, r.kind, r.index) for r in cm.dropped_constraint_rows}
    assert [cm.constraint_rows()[i] for i in range(cm.sizes.s)] == \
        [cm.model.constraint_rows()[k] for k in cm.kept_rows]
    # normalization rows are always kept
    assert set(range(len(cm.model.bodies))) <= set(cm.kept_rows)


def test_double_hinge_drops_the_second_hinge():
    cm, msgs = _compile(double_hinge)
    assert {r.owner for r in cm.dropped_constraint_rows} == {"hingeB"}
    assert "hingeA" in msgs[0] and "hingeB" in msgs[0]


# ---------------------------------------------------------------- initial state, accelerations
def test_initial_state_and_accelerations_match_the_full_kkt_system(case):
    name, cm, _, _, _ = case
    rng = np.random.default_rng(5)
    st = consistent_initial_state(cm, qdot0=rng.standard_normal(cm.sizes.n))
    assert np.abs(np.array(cm.full_constraints(st.q, 0.0))).max() < 1e-12    # dropped rows too
    Jf = np.array(cm.full_constraint_jacobian(st.q, 0.0))
    assert np.abs(Jf @ st.qdot).max() < 1e-12
    assert st.lam.shape == (cm.sizes.s,)
    u = np.linspace(1.0, 2.0, cm.sizes.m) if cm.sizes.m else None
    qdd, lam = cm.accelerations(st.q, st.qdot, 0.0, u)
    qdd_ref, force_ref = _full_kkt_min_norm(cm, st.q, st.qdot, u)
    scale = np.abs(qdd_ref).max()
    assert np.abs(qdd - qdd_ref).max() < 1e-9 * scale
    # the generalized constraint force is unique even though the full multipliers are not
    Jk = np.array(cm.constraint_jacobian(st.q, 0.0))
    assert np.abs(Jk.T @ lam - force_ref).max() < 1e-8 * max(1.0, np.abs(force_ref).max())


def test_double_hinge_is_a_bar_pendulum():
    """theta'' = -(m g l / 2) cos(theta) / (m l^2 / 3 + m r^2 / 4) for the bar at rest
    along +X (theta = 0): the closed form, independent of any KKT solve."""
    cm, _ = _compile(double_hinge)
    st = consistent_initial_state(cm)
    qdd, _ = cm.accelerations(st.q, st.qdot)
    I_pivot = MASS * (3 * RADIUS ** 2 + 1.0) / 12 + MASS * 0.25
    alpha = -(MASS * G * 0.5) / I_pivot
    np.testing.assert_allclose(qdd[:3], [0.0, 0.5 * alpha, 0.0], rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------- simulate and plant
@pytest.mark.parametrize("variant", ["midpoint", "start"])
def test_simulate_one_second_keeps_all_rows_and_energy(case, variant):
    name, cm, _, _, _ = case
    st = consistent_initial_state(cm)
    res = simulate(cm, 1.0, options=StepOptions(eta=1e-3, eps=1e-9, variant=variant),
                   initial_state=st)
    assert len(res) == 1001
    Phi = np.array(cm.full_constraints.map(len(res))(res.q.T, res.t[None, :])).T
    assert np.abs(Phi).max() < 1e-12, f"{name}: full |Phi| {np.abs(Phi).max():.2e}"
    assert res.kinetic.max() > 0.5                     # it does move (J)
    dE = np.abs(res.energy - res.energy[0]).max()
    assert dE < 1e-4 * res.kinetic.max(), f"{name}: energy error {dE:.2e} J"
    for k in (0, 500, 1000):
        cm.check_constraint_rank(res.q[k], res.t[k], step=k, time=res.t[k])


def test_internal_plant_advances(case):
    name, cm, _, _, _ = case
    opts = StepOptions(eta=2e-3, eps=1e-9)
    plant = InternalPlant(cm, opts)
    plant.reset()
    u = np.full(cm.sizes.m, 0.3)
    ref = simulate(cm, 0.2, options=opts, initial_state=plant.initial, inputs=lambda t: u)
    for k in range(100):
        state = plant.advance(u)
    np.testing.assert_allclose(state.q, ref.q[-1], atol=1e-12)
    np.testing.assert_allclose(state.qdot, ref.qdot[-1], atol=1e-9)
    assert np.abs(np.array(cm.full_constraint_jacobian(state.q, state.t)) @ state.qdot).max() < 1e-9


# ---------------------------------------------------------------- closed loop
def test_ioc_closed_loop_on_the_four_bar_reproduces_a_known_input(fb):
    """Reference = the output of an open-loop run under u_true(t); the IOC, tracking it
    on an internal plant, must find u_true again (an independent check of the
    reduced Newton step inside the controller)."""
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.controllers.references import CallableReference
    from sioc.experiments.closed_loop import run_closed_loop
    eta = 2e-3
    st = consistent_initial_state(fb)
    # torque holding the crank at rest: y'' is affine in u at zero velocity
    yq = np.array(fb.output_jacobian(st.q))
    a0 = (yq @ fb.accelerations(st.q, st.qdot, 0.0, [0.0])[0])[0]
    a1 = (yq @ fb.accelerations(st.q, st.qdot, 0.0, [1.0])[0])[0] - a0
    u_hold = -a0 / a1

    def u_true(t):
        return np.array([u_hold + 0.5 * np.sin(2 * np.pi * t)])

    T = 1.0
    opts = StepOptions(eta=eta, eps=1e-10)
    truth = simulate(fb, T, options=opts, initial_state=st, inputs=u_true)
    grid, yt = truth.t, truth.y[:, 0]
    assert 0.86 < yt.min() and yt.max() < 0.95        # crank between 60 and 72 degrees: y invertible
    ref = CallableReference(lambda t: np.array([np.interp(t, grid, yt)]), 1, "open_loop")
    # Q/R = 1e16: the weight-ratio error (~R u / (Q (dy/du)^2)) is ~1e-9 m.  The paper's method:
    # its deadbeat output law recovers u_true; the defaults' end-point velocity term also needs
    # the reference's rate, which the interpolated reference lacks past t = T (clamped)
    ctrl = SymplecticIOC(fb, ref, IOCOptions.paper(eta=eta, Q_hat=1e16, u_min=-200.0, u_max=200.0))
    plant = InternalPlant(fb, opts, initial_state=st)
    res = run_closed_loop(ctrl, plant, T)
    assert res.status == "completed", res.meta.get("message")
    assert np.abs(res.error).max() < 1e-8                          # measured 1.3e-9 m
    u_expected = np.array([u_true(t)[0] for t in res.t[:-1]])     # u[k] acts over (t_{k-1}, t_k]
    assert np.abs(res.u[1:, 0] - u_expected).max() < 5e-3         # measured 2.2e-3 N m (of 6.7)
    assert np.nanmax(res.phi_max) < 1e-9


# ---------------------------------------------------------------- rank changes along a run
def _parallelogram(crank_deg):
    """Parallelogram four-bar (pivots (0,0), (2,0), cranks 1 m): at crank angle 0 all
    bars are collinear - the change point where the planar loop loses a rank."""
    th = np.radians(crank_deg)
    A, D = np.zeros(3), np.array([2.0, 0, 0])
    B = np.array([np.cos(th), np.sin(th), 0.0]); C = D + B
    m = Model("rd_parallelogram", gravity=(0, -G, 0))
    m.add_body(_bar_between("crank", A, B))
    m.add_body(_bar_between("coupler", B, C))
    m.add_body(_bar_between("rocker", D, C))
    for nm, bi, bj, P in (("jA", None, "crank", A), ("jB", "crank", "coupler", B),
                          ("jC", "coupler", "rocker", C), ("jD", None, "rocker", D)):
        m.revolute(nm, bi, bj, point=P, axis=(0, 0, 1))
    return m


def _flattened(q60):
    """Coordinates of the 60-degree parallelogram moved to its change point: crank and
    rocker rotated by -60 degrees about their pivots, the coupler translated."""
    Rz = quat.rotation_matrix(quat.from_axis_angle((0, 0, 1), -np.pi / 3))
    flat = q60.copy()
    for b, pivot in ((0, np.zeros(3)), (2, np.array([2.0, 0, 0]))):
        flat[7 * b:7 * b + 3] = pivot + Rz @ (q60[7 * b:7 * b + 3] - pivot)
        flat[7 * b + 3:7 * b + 7] = quat.from_rotation_matrix(Rz @ quat.rotation_matrix(q60[7 * b + 3:7 * b + 7]))
    flat[7:10] += np.array([1.0, 0, 0]) - np.array([0.5, np.sqrt(3) / 2, 0])
    return flat


def test_singular_configuration_raises_constraint_rank_error_naming_the_loop():
    cm, _ = _compile(lambda: _parallelogram(60.0))
    flat = _flattened(cm._normalized_q0())
    assert np.abs(np.array(cm.constraints(flat, 0.0))).max() < 1e-12
    cm.check_constraint_rank(cm._normalized_q0())  # fine at q0
    with pytest.raises(ConstraintRankError) as info:
        cm.check_constraint_rank(flat, 0.0, step=12, time=0.025)
    exc = info.value
    assert exc.step == 12 and exc.time == 0.025 and isinstance(exc, RuntimeError)
    assert exc.joints == ("jA", "jB", "jC", "jD")
    assert "jA" in str(exc) and "step 12" in str(exc)
    # the index-1 solve at that configuration refuses too, instead of returning garbage
    with pytest.raises(ConstraintRankError, match="jB"):
        cm.accelerations(flat, np.zeros(cm.sizes.n))


def test_dropped_row_that_stops_being_implied_raises():
    """A pendulum hinged at the origin plus a custom row 'centroid x = 0.5': at q0 (bar
    along +X) its gradient lies in the span of the hinge rows, so it is dropped, but it
    is not implied - once the bar swings the check names it."""
    m = Model("rd_xlock", gravity=(0, -G, 0))
    m.add_body(_bar_between("link", (0, 0, 0), (1, 0, 0)))
    m.revolute("pin", None, "link", point=(0, 0, 0), axis=(0, 0, 1))
    m.add_constraint(CustomConstraint("xlock", lambda kin, t: [kin.coordinates("link")[0][0] - 0.5], 1))
    cm, msgs = _compile(lambda: m)
    assert [r.owner for r in cm.dropped_constraint_rows] == ["xlock"] and "xlock" in msgs[0]
    st = consistent_initial_state(cm)
    stepper = SymplecticStepper(cm, StepOptions(eta=1e-3))
    q, p, lam = st.q, st.p, st.lam
    for k in range(99):
        r = stepper.step(q, p, lam, k * 1e-3, k=k)
        q, p, lam = r.q, r.p, r.lam
    with pytest.raises(ConstraintRankError, match="xlock") as info:
        cm.check_constraint_rank(q, 0.099, step=99, time=0.099)
    assert info.value.joints == ("xlock",)
    # the stepper itself re-checks every RANK_CHECK_EVERY = 100 steps along a run
    from sioc.integrators.symplectic import RANK_CHECK_EVERY
    assert RANK_CHECK_EVERY == 100
    with pytest.raises(ConstraintRankError, match="xlock") as info:
        stepper.step(q, p, lam, 0.099, k=99)
    assert info.value.joints == ("xlock",) and info.value.step == 99


@pytest.mark.slow      # ~14 s; CI runs it in make test-slow
def test_a_singular_newton_matrix_is_explained_by_the_rank_check():
    """When the C core reports SINGULAR (status 3), the stepper runs the rank check at
    q_k first: at the parallelogram's change point the error names the loop; at a
    regular configuration it stays a ConvergenceError.  (The C status is forced here:
    at the exact change point round-off keeps the LU pivots non-zero.)"""
    from sioc.errors import ConvergenceError
    cm, _ = _compile(lambda: _parallelogram(60.0))
    st = consistent_initial_state(cm)
    stepper = SymplecticStepper(cm, StepOptions(eta=1e-3))
    stepper._hot = lambda *args: 3          # the pre-bound C call of sioc_step
    with pytest.raises(ConvergenceError, match="singular"):
        stepper.step(st.q, st.p, st.lam, 0.0, k=4)
    flat = _flattened(st.q)
    with pytest.raises(ConstraintRankError) as info:
        stepper.step(flat, np.zeros(cm.sizes.n), np.zeros(cm.sizes.s), 0.5, k=7)
    assert info.value.step == 7 and info.value.time == pytest.approx(0.501)
    assert info.value.joints == ("jA", "jB", "jC", "jD")
