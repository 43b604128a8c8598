"""SymplecticIOC.step() on the hot path with the default options (issue 11).

With ``IOCOptions()`` (end-point velocity weight Qd_hat = 0.5 eta^2 Q_hat, 1 s soft start)
``step()`` takes the C-checked hot path from the second step on: ``sioc_ioc_endpoint_step``
(csrc/loop.c) computes qdot_k (sparse KKT solve of the post-processing library), ydot_k, the
soft start's blend of the reference and the effective y~_k of the velocity term in C.  Checked
here against the full measurement path (``_slow_step``: the Python implementation, dense KKT
solve by LAPACK and CasADi's output Jacobian) on closed loops of the serial arm and the delta
robot, to rounding; the quantities the C entry computes against independent evaluations; the
typed errors of bad measurements and references with the defaults; and the options the hot
path hands to the full path (joint limits, the delay prediction).
"""
import dataclasses

import numpy as np
import pytest

from sioc.compiled import consistent_initial_state
from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.references import Circle, Helix, JointTrajectory, Reference
from sioc.errors import MeasurementError, ShapeError
from sioc.experiments.closed_loop import run_closed_loop
from sioc.robots import paper_disturbance
from sioc.integrators import StepOptions
from sioc.interfaces import PlantState
from sioc.plants import InternalPlant

# The brief's tolerances: u within 1e-9 relative (to max |u| of the run), positions q within
# 1e-12 relative.  Everything downstream of u (lambda, p) moves with u's rounding, which the
# controller amplifies (at Q_hat = 1e12..1e13 one ulp of the effective y~_k moves u by ~1e-12
# relative), so those are compared with the scale of a rounding difference measured in the same
# run: the full path with its effective y~_k moved by one ulp every step (OneUlpPath); the hot path
# must stay within ULP_FACTOR times that.
U_RTOL, Q_RTOL, ULP_FACTOR = 1e-9, 1e-12, 10.0


class FullPath(SymplecticIOC):
    """The same controller with every step through the full measurement path."""

    def step(self, t, state):
        return self._slow_step(t, state)


class OneUlpPath(FullPath):
    """The full path with the effective y~_k of the velocity term one ulp higher each step."""

    def _velocity_target(self, t, yref1, yref0):
        return np.nextafter(super()._velocity_target(t, yref1, yref0), np.inf)


def _count_full_steps(ctrl):
    """Wrap ctrl._slow_step (the full path) to count its calls; returns the counter list."""
    calls = []
    full = ctrl._slow_step

    def counted(t, state):
        calls.append(t)
        return full(t, state)
    ctrl._slow_step = counted
    return calls


def _loop(cls, cm, ref, opts, T, dist=None, plant_model=None):
    ctrl = cls(cm, ref, opts, disturbance=dist)
    plant = InternalPlant(plant_model or cm, StepOptions(eta=opts.eta, eps=1e-10), disturbance=dist)
    calls = _count_full_steps(ctrl)
    res = run_closed_loop(ctrl, plant, T, chunked=False)
    assert res.status == "completed"
    return res, calls


def _assert_same_run(a, b, ulp):
    """Run ``a`` (hot path) equals ``b`` (full path) to rounding; ``ulp``: b's one-ulp twin."""
    assert np.max(np.abs(a.u - b.u)) <= U_RTOL * np.max(np.abs(b.u))
    assert np.max(np.abs(a.q - b.q)) <= Q_RTOL * np.max(np.abs(b.q))
    for k in ("u", "q", "p"):
        x, y, z = getattr(a, k), getattr(b, k), getattr(ulp, k)
        assert np.max(np.abs(x - y)) <= ULP_FACTOR * np.max(np.abs(z - y)) + 1e-15 * np.max(np.abs(y)), k
    assert np.array_equal(a.iterations, b.iterations)


def _three(cm, ref, opts, T, dist=None):
    """Closed loops of the hot path, the full path and its one-ulp twin; the hot path's count
    of full-path steps."""
    a, calls = _loop(SymplecticIOC, cm, ref, opts, T, dist)
    b, _ = _loop(FullPath, cm, ref, opts, T, dist)
    c, _ = _loop(OneUlpPath, cm, ref, opts, T, dist)
    _assert_same_run(a, b, c)
    return calls


# ------------------------------------------------------------------ closed loops
def test_default_loop_serial_arm_fast_equals_full(arm):
    """Defaults on the arm (circle of eq 54, eq 55 disturbance, from rest: the soft start
    blends the target for 1 s): only the first step takes the full path; u and states equal
    the full path's to rounding."""
    calls = _three(arm, Circle(), IOCOptions(), 1.4, paper_disturbance)
    assert calls == [0.0]


def test_default_loop_delta_fast_equals_full(delta_tr):
    """Defaults on the delta robot (helix of eq 58, the paper's Q_hat and bounds): every step
    after the first on the hot path, u and states as the full path's."""
    calls = _three(delta_tr, Helix(), IOCOptions(Q_hat=1e13, u_min=-200, u_max=200), 0.6)
    assert len(calls) == 1


class _CircleWithRate(Circle):
    """Circle of eq (54) with its analytic derivative (the ``derivative`` branch of the rate)."""

    def derivative(self, t, order=1):
        a = self.omega * t + self.phase
        return self.radius * self.omega * np.array([-np.sin(a), np.cos(a)])


@pytest.mark.parametrize("extra", [
    dict(soft_start=0.0),                                    # Qd only, central-difference rate
    dict(Qd_hat=0.0),                                        # soft start only (no end-point term)
    dict(Qv_hat=3e7),                                        # difference term + Qd + soft start
    dict(Qd_hat=0.0, Qa_hat=2e11, soft_start=0.0),           # look-ahead term only
    dict(Qa_hat=1e11, S_hat=1e-4),                           # look-ahead + Qd + input rate + soft start
    dict(Qd_hat=[[4e6, 1e5], [1e5, 1e6]], soft_start=0.3),   # a full Qd, a short soft start
])
def test_endpoint_options_fast_equals_full(arm, extra):
    opts = IOCOptions(**extra)
    if not opts.endpoint_velocity_weight(2).any() and not np.any(opts.Qa_hat):
        # no velocity term: the one-ulp twin would not differ (no effective y~_k); its own test
        a, calls = _loop(SymplecticIOC, arm, Circle(), opts, 0.8, paper_disturbance)
        b, _ = _loop(FullPath, arm, Circle(), opts, 0.8, paper_disturbance)
        for k in ("u", "q", "p", "iterations"):
            assert np.array_equal(getattr(a, k), getattr(b, k)), k
        assert len(calls) == 1
        return
    calls = _three(arm, Circle(), opts, 0.8, paper_disturbance)
    assert len(calls) == (1 if opts.soft_start > 0 else 0)


@pytest.mark.parametrize("ref", [_CircleWithRate(),
                                 JointTrajectory([0.0, 0.4, 0.8], [[1.0, 1.0], [0.9, 1.2], [1.1, 1.0]])],
                         ids=["circle-derivative", "joint-trajectory"])
@pytest.mark.parametrize("soft", [0.0, 1.0])
def test_reference_derivative_branch(arm, ref, soft):
    """A reference with ``derivative``: without the soft start the rate is the derivative, with
    it the central difference of the blended target (as _reference_rate), on both paths."""
    _three(arm, ref, IOCOptions(soft_start=soft), 0.5, paper_disturbance)


def test_soft_start_after_reset_uses_the_new_offset(arm):
    """One controller, two runs from different states: reset clears the soft start, its first
    step measures the new offset, and the hot path uses it (as fresh full-path controllers)."""
    opts = IOCOptions()
    ctrl = SymplecticIOC(arm, Circle(), opts, disturbance=paper_disturbance)
    start = consistent_initial_state(arm)
    for run in range(2):
        runs = []
        for c in (ctrl, FullPath(arm, Circle(), opts, disturbance=paper_disturbance),
                  OneUlpPath(arm, Circle(), opts, disturbance=paper_disturbance)):
            plant = InternalPlant(arm, StepOptions(eta=opts.eta, eps=1e-10), disturbance=paper_disturbance,
                                  initial_state=start)
            runs.append(run_closed_loop(c, plant, 0.3, chunked=False))
            if c is ctrl:
                end, lam = plant.measured_state(), plant.lam.copy()
        _assert_same_run(*runs)
        soft = ctrl._soft
        start = dataclasses.replace(start, q=end.q, qdot=end.qdot, p=end.p, lam=lam)
    assert not np.allclose(soft[1], 0.0)     # the second run's offset (from a moving state)


# ------------------------------------------------------------------ what the C entry computes
def test_c_endpoint_quantities_match_independent_evaluations(arm, delta_tr):
    """qdot_k (sparse KKT solve in C) against the dense LAPACK solve of [M Phi_q'; Phi_q 0],
    ydot_k against CasADi's dy/dq times it, y~_{k+1} and the effective y~_k against the Python
    formulas (_target, _velocity_target), at the states of a default closed loop; u and the
    prediction (q_{k+1}, p_{k+1}) against a full-path controller fed the same states."""
    for cm, ref, kw in ((arm, Circle(), {}), (delta_tr, Helix(), dict(Q_hat=1e13, u_min=-200, u_max=200))):
        opts = IOCOptions(**kw)
        dist = paper_disturbance if cm is arm else None
        res, _ = _loop(SymplecticIOC, cm, ref, opts, 0.3, dist)
        ctrl = SymplecticIOC(cm, ref, opts, disturbance=dist)
        full = FullPath(cm, ref, opts, disturbance=dist)
        ulp = OneUlpPath(cm, ref, opts, disturbance=dist)
        for c in (ctrl, full, ulp):
            c.reset(consistent_initial_state(cm))
        umax = np.max(np.abs(res.u))
        dev, dev_ulp = np.zeros(4), np.zeros(4)           # u, q1, lambda1, p1
        for k in range(len(res.t) - 1):
            t = res.t[k]
            s = PlantState(t, res.q[k].copy(), np.zeros(cm.sizes.n), res.p[k].copy())
            u = [c.step(t, s) for c in (ctrl, full, ulp)]
            assert np.max(np.abs(u[0] - u[1])) <= U_RTOL * umax
            assert np.max(np.abs(ctrl._q1 - full._q1)) <= Q_RTOL * np.max(np.abs(full._q1))
            for i, (a, b, c) in enumerate(zip([u[0], *ctrl.prediction], [u[1], *full.prediction],
                                              [u[2], *ulp.prediction])):
                dev[i] = max(dev[i], np.max(np.abs(a - b)))
                dev_ulp[i] = max(dev_ulp[i], np.max(np.abs(c - b)))
            if k == 0 or k % 15:
                continue
            qd = ctrl._velocities(res.q[k], res.p[k], t)
            np.testing.assert_allclose(ctrl._ep_qdot, qd, rtol=0, atol=1e-12 * max(1.0, np.abs(qd).max()))
            yd = np.array(cm.output_jacobian(res.q[k])).reshape(cm.sizes.r, -1) @ qd
            np.testing.assert_allclose(ctrl._ydot_k, yd, rtol=0, atol=1e-12 * max(1.0, np.abs(yd).max()))
            y1 = ctrl._target(t + opts.eta)
            np.testing.assert_allclose(ctrl._yref, y1, rtol=1e-15, atol=1e-15)
            yk = ctrl._velocity_target(t, y1, ctrl._target(t))
            np.testing.assert_allclose(ctrl._yref_k, yk, rtol=1e-13, atol=1e-13)
        assert np.all(dev <= ULP_FACTOR * dev_ulp), (dev, dev_ulp)


# ------------------------------------------------------------------ bad measurements and references
def _warm(arm, opts=None):
    """A default controller after 3 hot-path steps of a closed loop, and that loop's record."""
    opts = opts or IOCOptions()
    res, _ = _loop(SymplecticIOC, arm, Circle(), opts, 0.05, paper_disturbance)
    ctrl = SymplecticIOC(arm, Circle(), opts, disturbance=paper_disturbance)
    ctrl.reset(consistent_initial_state(arm))
    for k in range(4):
        ctrl.step(res.t[k], PlantState(res.t[k], res.q[k], np.zeros(arm.sizes.n), res.p[k]))
    return ctrl, res


def test_bad_measurements_raise_the_typed_errors_with_defaults(arm):
    ctrl, res = _warm(arm)
    assert ctrl._ep, "the hot path of the end-point term was not used"
    k, n = 4, arm.sizes.n
    t = res.t[k]
    q = res.q[k].copy(); q[1] = np.nan
    with pytest.raises(MeasurementError, match="non-finite"):
        ctrl.step(t, PlantState(t, q, np.zeros(n), res.p[k]))
    with pytest.raises(MeasurementError, match="shape"):
        ctrl.step(t, PlantState(t, res.q[k][:-1], np.zeros(n), res.p[k]))
    p = res.p[k].copy(); p[0] = np.inf
    with pytest.raises(MeasurementError, match="p must be finite"):
        ctrl.step(t, PlantState(t, res.q[k], np.zeros(n), p))
    q = res.q[k].copy(); q[0] += 0.5                   # far off the manifold: a corrupted q
    with pytest.raises(MeasurementError):
        ctrl.step(t, PlantState(t, q, np.zeros(n), res.p[k]))
    assert ctrl.k == 4                                 # no step was taken


def _hot_and_full(arm):
    """A recorded 0.05 s default loop of the arm and two reset controllers fed its states by the
    caller: the hot path (its full-path steps counted) and the full path."""
    res, _ = _loop(SymplecticIOC, arm, Circle(), IOCOptions(), 0.05, paper_disturbance)
    c1 = SymplecticIOC(arm, Circle(), IOCOptions(), disturbance=paper_disturbance)
    c2 = FullPath(arm, Circle(), IOCOptions(), disturbance=paper_disturbance)
    calls = _count_full_steps(c1)
    st0 = consistent_initial_state(arm)
    c1.reset(st0); c2.reset(st0)
    return res, c1, c2, calls


def test_inconsistent_measurement_is_projected_as_on_the_full_path(arm):
    """A q slightly off the manifold is handed to the full path (projection, velocity from the
    measured qdot); the next steps are on the hot path again; same u as a full-path controller."""
    res, c1, c2, calls = _hot_and_full(arm)
    for k in range(8):
        q = res.q[k].copy()
        if k == 5:
            q[0] += 1e-5
        s = PlantState(res.t[k], q, np.zeros(arm.sizes.n), res.p[k].copy())
        u1, u2 = c1.step(res.t[k], s), c2.step(res.t[k], s)
        np.testing.assert_allclose(u1, u2, rtol=U_RTOL, atol=U_RTOL * 50)
    assert c1.projections == c2.projections == 1
    assert calls == [res.t[0], res.t[5]]


def test_a_measurement_of_q_and_qdot_takes_the_hot_path(arm):
    """A state with qdot and no momentum (encoders) takes the hot path too (p = M qdot after
    the least-change velocity projection, as _measured computes it): only the first step on
    the full path, and the same u as a full-path controller fed the same states, also with a
    qdot slightly off Phi_q qdot + Phi_t = 0 (projected); q off the manifold still goes to the
    full path."""
    res, c1, c2, calls = _hot_and_full(arm)
    for k in range(10):
        q = res.q[k].copy()
        qd = np.asarray(c2._velocities(q, res.p[k], res.t[k]), float).copy()
        if k == 4:
            qd += 1e-6 * np.arange(arm.sizes.n)          # off the velocity constraints
        if k == 7:
            q[0] += 1e-5                                 # off the manifold: full path
        s = PlantState(res.t[k], q, qd, None)
        u1, u2 = c1.step(res.t[k], s), c2.step(res.t[k], s)
        np.testing.assert_allclose(u1, u2, rtol=U_RTOL, atol=U_RTOL * 50)
    assert calls == [res.t[0], res.t[7]]


class _Bad(Circle):
    """A circle whose value at t >= t_bad is ``bad`` (NaN or the wrong length)."""

    def __init__(self, t_bad, bad):
        object.__setattr__(self, "_tb", t_bad)
        object.__setattr__(self, "_bad", bad)

    def _eval(self, t):
        return self._bad if t >= self._tb else super()._eval(t)


@pytest.mark.parametrize("bad,match", [((np.nan, 1.0), "non-finite"), ((1.0,), "shape")])
@pytest.mark.parametrize("t_bad", [0.010005, 0.0099])
def test_bad_reference_raises_the_typed_error_with_defaults(arm, bad, match, t_bad):
    """A reference value that is not finite or has the wrong length, at t_k + eta + h only (a row
    of the rate's central difference: t_bad = 0.010005) or from t_k + eta - h on (0.0099)."""
    ctrl = SymplecticIOC(arm, _Bad(t_bad, bad), IOCOptions(), disturbance=paper_disturbance)
    st0 = consistent_initial_state(arm)
    ctrl.reset(st0)
    s = PlantState(0.0, st0.q, st0.qdot, st0.p)
    for k in range(4):
        ctrl.step(0.002 * k, s)
    assert ctrl._ep
    with pytest.raises(ShapeError, match=match):
        ctrl.step(0.008, s)       # t_k + eta = 0.01


def test_bad_disturbance_raises_the_same_error_as_the_full_path(arm):
    """A disturbance that turns NaN, or to the wrong shape, with the defaults: the hot path hands
    the step to the full path, which raises its typed error (the same as a full-path controller)."""
    st0 = consistent_initial_state(arm)
    s = PlantState(0.0, st0.q, st0.qdot, st0.p)
    for bad in (np.array([np.nan, 0.0]), np.zeros(3), 1.0):
        def dist(t, _b=bad):
            return _b if t > 0.006 else paper_disturbance(t)
        errors = []
        for cls in (SymplecticIOC, FullPath):
            ctrl = cls(arm, Circle(), IOCOptions(), disturbance=dist)
            ctrl.reset(st0)
            for k in range(3):
                ctrl.step(0.002 * k, s)
            with pytest.raises(Exception) as exc:
                ctrl.step(0.006, s)
            errors.append(exc.value)
        assert type(errors[0]) is type(errors[1]) and str(errors[0]) == str(errors[1])
        assert isinstance(errors[0], (ShapeError, MeasurementError, ValueError))


# ------------------------------------------------------------------ options the hot path hands on
def test_delay_prediction_is_never_skipped(arm):
    """input_delay_steps > 0 needs the prediction of _slow_step (the hot path skipped it for the
    paper's options before): step() equals the full path step by step."""
    for opts in (IOCOptions.paper(input_delay_steps=2), IOCOptions(input_delay_steps=1)):
        st0 = consistent_initial_state(arm)
        c1 = SymplecticIOC(arm, Circle(), opts, disturbance=paper_disturbance)
        c2 = FullPath(arm, Circle(), opts, disturbance=paper_disturbance)
        c1.reset(st0); c2.reset(st0)
        s = PlantState(0.0, st0.q, st0.qdot, st0.p)
        for k in range(4):
            assert np.array_equal(c1.step(0.002 * k, s), c2.step(0.002 * k, s))
            for a, b in zip(c1.prediction, c2.prediction):
                assert np.array_equal(a, b)


def test_reference_call_override_is_respected(arm):
    """A Reference whose __call__ is overridden is called as such on the hot path too."""
    class Shifted(Circle):
        def __call__(self, t):
            return Reference.__call__(self, t) + 0.01

    assert len(_three(arm, Shifted(), IOCOptions(), 0.2, paper_disturbance)) == 1


@pytest.fixture(scope="module")
def chain5():
    from sioc.compiled import compile_model
    from sioc.robots import spatial_chain
    return compile_model(spatial_chain(5))


# 51-55 s of a cold default suite (CI, 2026-12-24, whose default suite ran 10:38 in a slow
# moment): in the slow suite, which CI runs as well
@pytest.mark.slow
def test_posture_task_with_defaults_fast_equals_full(chain5):
    """A spatial 5-link chain (rank-deficient output sensitivity: the posture rows are added, so
    the internal model has more outputs than the user's; the KKT solve uses the user's model's
    post-processing library): the defaults on the hot path equal the full path to rounding."""
    s0 = consistent_initial_state(chain5)
    y0 = np.asarray(chain5.output(s0.q), dtype=float).ravel()

    def ref(t):
        return y0 + 0.02 * np.array([np.sin(3 * t), 1 - np.cos(3 * t), 0.5 * np.sin(2 * t)])[:len(y0)]
    opts = IOCOptions(Q_hat=1e8, R_hat=1.0, u_min=-5.0, u_max=5.0, soft_start=0.1)
    probe = SymplecticIOC(chain5, ref, opts)
    assert probe.posture_joints and probe.sizes.r > chain5.sizes.r
    calls = _three(chain5, ref, opts, 0.3)
    assert len(calls) == 1


def test_post_momentum_is_m_qdot_and_the_velocity_residual(arm):
    """sioc_post_momentum (csrc/post.c) against the state maps' M and Phi_q: p = M qdot to 1e-14
    relative, r = max |Phi_q qdot + Phi_t| to 1e-14 (a consistent qdot: rounding level; a
    perturbed one: the perturbation's residual)."""
    from sioc.compiled.binder import PostVelocity
    from sioc.compiled.postprocess import post_library
    from sioc.compiled.state_maps import state_maps
    pv = PostVelocity(post_library(arm))
    maps = state_maps(arm)
    st = consistent_initial_state(arm)
    q, t = st.q, 0.3
    qd = np.asarray(pv(q, st.p, t), float).copy()
    rng = np.random.default_rng(5)
    for v in (qd, qd + 1e-3 * rng.standard_normal(qd.size)):
        p, r = pv.momentum(q, v, t)
        _, J, Pt, M = maps(q, t)
        assert np.abs(p - M @ v).max() <= 1e-14 * np.abs(M @ v).max()
        assert abs(r - np.abs(J @ v + Pt).max()) <= 1e-14 * max(1.0, np.abs(J).max() * np.abs(v).max())
    assert pv.momentum(q, qd, t)[1] < 1e-14
    with pytest.raises(ShapeError):
        pv.momentum(q[:3], qd, t)
