"""The chunked C loops of issue 11 give the per-step paths' results exactly.

* ``simulate``: steps in chunks of ``sioc_step_rows`` (csrc/loop.c) against one C call per
  step (``chunked=False``): bit-identical trajectories, the same failures at the same step.
* ``run_closed_loop``: SymplecticIOC + InternalPlant in chunks of ``sioc_rollout_rows`` against
  the generic protocol loop (``chunked=False``): bit-identical records (except the timing
  ``cpu_s``), the same failures; the steps that need Python inside a chunked run (projection,
  spectral radius, a raising callable) and the pairs it does not support.
* ``SymplecticIOC.step``: the C-checked hot path against the full measurement path.
* post-processing in generated C (``sioc.compiled.postprocess``) against the CasADi / LAPACK
  functions of ``sioc.integrators.simulate``.
"""
import importlib

import numpy as np
import pytest

from sioc.compiled import compile_model, consistent_initial_state
from sioc.compiled.postprocess import postprocess_rows
from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.references import Circle
from sioc.errors import ConvergenceError, MeasurementError, RunFailure
from sioc.experiments.closed_loop import compiled_pairing, run_closed_loop
from sioc.integrators import StepOptions, simulate, velocities_from_momenta
from sioc.integrators.simulate import energies, outputs
from sioc.interfaces import PlantState
from sioc.plants import InternalPlant
from sioc.robots import paper_disturbance, serial_arm
from sioc.testing import all_joints_model

simulate_module = importlib.import_module("sioc.integrators.simulate")

TRAJECTORY = ("t", "q", "p", "lam", "u", "sigma", "iterations", "phi_max")
RECORD = ("t", "q", "p", "y", "y_ref", "error", "u", "sigma", "iterations", "pivots", "phi_max",
          "spectral_radius", "bound_violations", "relaxations")


@pytest.fixture(scope="module")
def all_joints():
    """Point forces (a function of t), a rheonomic constraint, quaternions, disturbance."""
    return compile_model(all_joints_model("all_joints_loops"))


def _same(a, b, names):
    for k in names:
        x, y = getattr(a, k), getattr(b, k)
        assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True), k


def _inputs(t):
    return np.array([3.0 * np.sin(5 * t), -2.0 + np.cos(3 * t)])


# ------------------------------------------------------------------ simulate
@pytest.mark.parametrize("chunk", [7, 512])
def test_simulate_chunks_give_the_per_step_trajectory(arm, monkeypatch, chunk):
    monkeypatch.setattr(simulate_module, "STEP_CHUNK", chunk)
    kw = dict(inputs=_inputs, disturbance=paper_disturbance)
    a = simulate(arm, 0.3, **kw)
    b = simulate(arm, 0.3, chunked=False, **kw)
    assert a.status == b.status == "completed" and len(a.t) == 151
    _same(a, b, TRAJECTORY + ("qdot", "energy", "y"))


@pytest.mark.slow      # 40-80 s on the 2-core VM (durations of a cold-cache run); in CI's make test-slow
def test_simulate_chunks_with_point_forces_and_rheonomic_constraint(all_joints, monkeypatch):
    monkeypatch.setattr(simulate_module, "STEP_CHUNK", 16)
    u = lambda t: np.array([0.1 * np.sin(t), 0.2, -0.05])          # noqa: E731
    sig = lambda t: np.array([0.3 * np.cos(2 * t)])                  # noqa: E731
    opts = StepOptions(eta=0.005, eps=1e-10)
    kw = dict(options=opts, inputs=u, disturbance=sig, check_eta=False)
    a = simulate(all_joints, 0.2, **kw)
    b = simulate(all_joints, 0.2, chunked=False, **kw)
    assert a.status == "completed" and all_joints.sizes.nf == 1
    _same(a, b, TRAJECTORY)


@pytest.mark.parametrize("case", ["newton_cap", "disturbance_nan", "inputs_raise"])
def test_simulate_chunk_failures_are_the_per_step_failures(arm, monkeypatch, case):
    """The failing step inside a chunk (not its first) is reported with the same type, step,
    message, residual and partial trajectory."""
    monkeypatch.setattr(simulate_module, "STEP_CHUNK", 10)
    kw = {"newton_cap": dict(options=StepOptions(eta=0.002, eps=1e-9, max_iter=3)),
          "disturbance_nan": dict(disturbance=lambda t: np.array([np.nan if t > 0.0305 else 0.0, 0.0])),
          "inputs_raise": dict(inputs=lambda t: np.zeros(2) if t < 0.0295 else np.zeros(3))}[case]
    a = simulate(arm, 0.1, **kw)
    b = simulate(arm, 0.1, chunked=False, **kw)
    assert a.status == b.status == "failed"
    assert a.message == b.message and a.metadata["failure"] == b.metadata["failure"]
    assert a.metadata["failure"]["step"] in (13, 15)        # inside the second chunk
    _same(a, b, TRAJECTORY + ("qdot", "energy"))


def test_simulate_interrupt_inside_a_chunk_keeps_the_steps_before(arm, monkeypatch):
    monkeypatch.setattr(simulate_module, "STEP_CHUNK", 64)

    def inputs(t):
        if t > 0.0299:
            raise KeyboardInterrupt
        return np.ones(2)
    with pytest.raises(KeyboardInterrupt) as info:
        simulate(arm, 0.2, inputs=inputs)
    res = info.value.result
    ref = simulate(arm, 0.03, inputs=lambda t: np.ones(2), chunked=False)
    assert res.status == "interrupted" and len(res.t) == 16
    _same(res, ref, TRAJECTORY)


# ------------------------------------------------------------------ post-processing in C
def _casadi_post(cm, q, p, t):
    """The post-processing through the CasADi functions and LAPACK (the independent reference)."""
    qd = velocities_from_momenta(cm, q, p, t)
    T, V = energies(cm, q, qd)
    return {"qdot": qd, "kinetic": T, "potential": V, "energy": T + V, "y": outputs(cm, q)}


def _close_to_rounding(cm, got: dict, ref: dict, q, t):
    """C against CasADi / LAPACK to rounding: the same expressions in another arithmetic order.

    qdot solves the KKT system K [qdot; mu] = [p; -Phi_t]: each backward-stable solve is
    within gamma kappa of the exact one (gamma = (n + s) eps, kappa the largest 2-norm condition
    number of K over the rows), so the two within 2 gamma kappa max|qdot|; the kinetic energy,
    quadratic in qdot, within twice that relative to its scale plus its own evaluation; the
    potential energy and the outputs (no solve) within 32 ulps of their scale."""
    n, s = cm.sizes.n, cm.sizes.s
    kappa = 1.0
    for qk, tk in zip(q, t):
        M = np.array(cm.mass_matrix(qk)).reshape(n, n)
        G = np.array(cm.constraint_jacobian(qk, tk)).reshape(s, n)
        kappa = max(kappa, np.linalg.cond(np.block([[M, G.T], [G, np.zeros((s, s))]])))
    eps = np.finfo(float).eps
    rel = 2 * (n + s) * eps * kappa
    tol = {"qdot": rel, "kinetic": 2 * rel + 32 * eps, "potential": 32 * eps, "y": 32 * eps}
    tol["energy"] = tol["kinetic"] + tol["potential"]
    for k, r in tol.items():
        x, y = got[k], ref[k]
        assert x.shape == y.shape and np.all(np.isfinite(x)), k
        err = np.abs(x - y).max()
        assert err <= r * max(1.0, np.abs(y).max()), (k, err, r, kappa)


# all_joints (30-34 s cold in CI) runs in the slow suite, which CI runs too; the arm stays here
@pytest.mark.parametrize("model", ["arm", pytest.param("all_joints", marks=pytest.mark.slow)])
def test_post_processing_in_c_matches_casadi(request, model):
    cm = request.getfixturevalue(model)
    st = consistent_initial_state(cm)            # all_joints: Phi_t = -0.1 cos(t) != 0 (rheonomic)
    res = simulate(cm, st.t + 0.25, initial_state=st, options=StepOptions(eta=0.005, eps=1e-10),
                   inputs=(lambda t: np.full(cm.sizes.m, 0.5)), chunked=False, check_eta=False)
    N = len(res.t)
    got = {"qdot": np.full((N, cm.sizes.n), np.nan), "kinetic": np.full(N, np.nan),
           "potential": np.full(N, np.nan), "y": np.full((N, cm.sizes.r), np.nan)}
    bad = postprocess_rows(cm, res.q, res.p, res.t, **got)
    assert bad == 0
    got["energy"] = got["kinetic"] + got["potential"]
    _close_to_rounding(cm, got, _casadi_post(cm, res.q, res.p, res.t), res.q, res.t)
    # the momenta are the model's: M qdot + Phi_q' mu = p with Phi_q qdot = -Phi_t
    k = N // 2
    qd = got["qdot"]
    G = np.array(cm.constraint_jacobian(res.q[k], res.t[k])).reshape(-1, cm.sizes.n)
    Pt = np.array(cm.constraint_time_derivatives(res.q[k], res.t[k])[0]).ravel()
    assert np.abs(G @ qd[k] + Pt).max() <= 1e-10 * max(1.0, np.abs(qd).max())


@pytest.mark.parametrize("variant", ["midpoint", "start"])
def test_simulate_post_processes_every_run_in_c(arm, variant):
    """Every run length post-processes in the generated C of the model library the steps ran on
    (no threshold, no CasADi in the run): the record is that of the library's sioc_post_rows bit
    for bit and agrees with the CasADi / LAPACK functions to rounding."""
    from sioc.compiled.postprocess import post_library
    for t_final in (0.002, 0.2):                 # 2 and 101 samples
        res = simulate(arm, t_final, inputs=_inputs, disturbance=paper_disturbance,
                       options=StepOptions(variant=variant))
        N = len(res.t)
        assert res.status == "completed" and N == round(t_final / 0.002) + 1
        post = post_library(arm, variant)
        assert post.lib is arm.library(variant).lib      # the run's own library, no second one
        got = {"qdot": np.full((N, arm.sizes.n), np.nan), "kinetic": np.full(N, np.nan),
               "potential": np.full(N, np.nan), "y": np.full((N, arm.sizes.r), np.nan)}
        assert post.rows(res.q, res.p, res.t, **got) == 0
        for k in got:
            assert np.array_equal(getattr(res, k), got[k]), k
        assert np.array_equal(res.energy, res.kinetic + res.potential)
        _close_to_rounding(arm, {k: getattr(res, k) for k in ("qdot", "kinetic", "potential", "energy", "y")},
                           _casadi_post(arm, res.q, res.p, res.t), res.q, res.t)


def test_post_processing_of_a_model_from_its_posture_copy(arm):
    """A model whose own library is not loaded takes the post-processing of a loaded copy with
    appended outputs (the IOC's posture copy: the same M, Phi, U), its y the copy's first r
    rows, without building a library of its own; the same to rounding as the CasADi functions."""
    from sioc.compiled.postprocess import post_library
    from sioc.robots import serial_arm
    res = simulate(arm, 0.2, inputs=_inputs, disturbance=paper_disturbance)
    cm = compile_model(serial_arm())
    ctrl = SymplecticIOC(cm, Circle(), IOCOptions.paper(posture=True))
    assert ctrl.model is not cm and ctrl.model.sizes.r > cm.sizes.r
    post = post_library(cm)
    assert post.lib is ctrl.lib.lib and not any(k[0] == "lib" for k in cm._libs)
    N = len(res.t)
    got = {"qdot": np.empty((N, cm.sizes.n)), "kinetic": np.empty(N), "potential": np.empty(N),
           "y": np.empty((N, cm.sizes.r))}
    assert post.rows(res.q, res.p, res.t, **got) == 0
    got["energy"] = got["kinetic"] + got["potential"]
    _close_to_rounding(cm, got, _casadi_post(cm, res.q, res.p, res.t), res.q, res.t)
    for k in ("qdot", "kinetic", "potential", "y"):      # the same code as the arm's own library
        assert np.array_equal(got[k], getattr(res, k)), k


# ------------------------------------------------------------------ closed loop
def _pair(cm, plant_cm=None, ioc=None, plant=None):
    opts = dict(Q_hat=1e12, R_hat=1.0, u_min=-50, u_max=50)
    opts.update(ioc or {})
    c = SymplecticIOC(cm, Circle(), IOCOptions.paper(**opts), disturbance=paper_disturbance)
    pk = dict(disturbance=paper_disturbance)
    pk.update(plant or {})
    sub = pk.pop("substeps", 1)
    eps = pk.pop("eps", 1e-10)
    max_iter = pk.pop("max_iter", 50)
    p = InternalPlant(plant_cm or cm, StepOptions(eta=0.002, eps=eps, max_iter=max_iter), substeps=sub, **pk)
    return c, p


def _both(cm, t_final, plant_cm=None, ioc=None, plant=None, **kw):
    c1, p1 = _pair(cm, plant_cm, ioc, plant)
    c2, p2 = _pair(cm, plant_cm, ioc, plant)
    assert compiled_pairing(c1, p1) is None
    a = run_closed_loop(c1, p1, t_final, chunked=True, **kw)
    b = run_closed_loop(c2, p2, t_final, **kw)
    assert a.metadata["loop"] == "chunked" and b.metadata["loop"] == "generic"
    return a, b, (c1, p1), (c2, p2)


def test_chunked_closed_loop_gives_the_generic_records(arm):
    """0.8 s: the start-up under saturation and the tracking, four chunks of LOOP_CHUNK steps."""
    a, b, (c1, p1), (c2, p2) = _both(arm, 0.8)
    assert a.status == b.status == "completed" and a.metadata["bound_violations"] == 0
    _same(a, b, RECORD)
    assert np.all(np.isfinite(a.cpu_s[1:])) and np.all(a.cpu_s[1:] > 0)
    # the objects end in the same state (a run can be continued either way)
    assert c1.k == c2.k == 400 and c1.stats == c2.stats
    for x in ("_lk", "_u", "_yref", "_q1", "_p1", "_sig"):
        assert np.array_equal(getattr(c1, x), getattr(c2, x)), x
    assert p1.t == p2.t and p1.k == p2.k and p1.phi_max == p2.phi_max
    for x in ("q", "p", "lam"):
        assert np.array_equal(getattr(p1, x), getattr(p2, x)), x


def test_chunked_closed_loop_velocity_term_substeps_and_plant_model(arm):
    heavy = compile_model(serial_arm(mass=2.4))
    a, b, *_ = _both(arm, 0.6, plant_cm=heavy, ioc=dict(Qv_hat=1e3), plant=dict(substeps=2))
    assert a.status == b.status == "completed"
    _same(a, b, RECORD)


def test_steps_needing_python_inside_a_chunked_run(arm):
    """Every measurement projected (project_tol = 0) and the spectral radius every 25 steps:
    those steps run the generic code between chunks."""
    a, b, *_ = _both(arm, 0.2, ioc=dict(project_tol=0.0), spectral_radius_every=25)
    assert a.status == "completed"
    _same(a, b, RECORD)
    assert np.isfinite(a.spectral_radius[1::25]).all()


NAN_LATE = lambda t: np.array([np.nan if t > 0.3 else np.sin(t), 0.0])     # noqa: E731
KICK = lambda t: np.array([1e6 if t > 0.3 else np.sin(t), 0.0])            # noqa: E731


@pytest.mark.parametrize("case", ["ioc_newton_cap", "plant_newton_cap", "plant_disturbance",
                                  "ioc_disturbance", "plant_kick", "ioc_kick"])
def test_chunked_closed_loop_failures_are_the_generic_failures(arm, case):
    """At step 0 (the C step of a chunk's first row) and at step 150 (inside the first chunk: a
    callable raising, a 1e6 N m disturbance that Newton cannot absorb in 4 iterations)."""
    kw = {"ioc_newton_cap": dict(ioc=dict(max_iter=2, eps=1e-12)),
          "plant_newton_cap": dict(plant=dict(max_iter=2, eps=1e-14)),
          "plant_disturbance": dict(plant=dict(disturbance=NAN_LATE)),
          "ioc_disturbance": dict(), "ioc_kick": dict(ioc=dict(max_iter=4)),
          "plant_kick": dict(plant=dict(disturbance=KICK, max_iter=4))}[case]
    bad = {"ioc_disturbance": NAN_LATE, "ioc_kick": KICK}.get(case)
    if bad is not None:
        c1, p1 = _pair(arm, **kw); c2, p2 = _pair(arm, **kw)
        c1.disturbance = c2.disturbance = bad
        a = run_closed_loop(c1, p1, 0.6, chunked=True)
        b = run_closed_loop(c2, p2, 0.6)
    else:
        a, b, *_ = _both(arm, 0.6, **kw)
    assert a.status == b.status == "failed", (a.message, b.message)
    assert a.message == b.message and a.metadata["failure"] == b.metadata["failure"]
    _same(a, b, RECORD)
    assert a.metadata["failure"]["step"] == (0 if "newton_cap" in case else 150)
    with pytest.raises(RunFailure) as info:
        c, p = _pair(arm, **kw)
        if bad is not None:
            c.disturbance = bad
        run_closed_loop(c, p, 0.6, raise_on_failure=True, chunked=True)
    assert info.value.step == a.metadata["failure"]["step"] and type(info.value).__name__ == \
        a.metadata["failure"]["type"]


def test_pairs_the_chunked_loop_does_not_support_use_the_generic_loop(arm):
    c, p = _pair(arm, ioc=dict(S_hat=1e-3))
    assert "S_hat" in compiled_pairing(c, p)
    c, p = _pair(arm)
    c.disturbance = lambda t: np.zeros(arm.sizes.d)        # no symbolic form: Python every step
    assert "disturbance" in compiled_pairing(c, p)

    class Sub(SymplecticIOC):
        def step(self, t, state):
            return super().step(t, state)
    assert "Sub" in compiled_pairing(Sub(arm, Circle(), IOCOptions.paper()), p)

    class Same(SymplecticIOC):         # inherits step(): its C entry is the same
        pass
    assert compiled_pairing(Same(arm, Circle(), IOCOptions.paper()), p) is None
    # the robust options (end-point term, soft start) run in chunks with the generic loop's bits
    c1, p1 = _pair(arm, ioc=dict(Qd_hat=None, soft_start=0.2))
    c2, p2 = _pair(arm, ioc=dict(Qd_hat=None, soft_start=0.2))
    a = run_closed_loop(c1, p1, 0.1, chunked=True)
    assert a.metadata["loop"] == "chunked"
    _same(a, run_closed_loop(c2, p2, 0.1), RECORD)


# ------------------------------------------------------------------ IOC step() hot path
def test_ioc_step_hot_path_equals_the_full_measurement_path(arm):
    """step() on float64 (n,) measurements checks them in C; the full path (_slow_step) gives
    the same u, prediction and counters, also for an off-manifold measurement (projected) and
    a measurement without momentum."""
    res = run_closed_loop(*_pair(arm), 0.1)
    c1, _ = _pair(arm); c2, _ = _pair(arm)
    st0 = consistent_initial_state(arm)
    c1.reset(st0); c2.reset(st0)
    for k in range(0, 50, 7):
        q = res.q[k].copy()
        if k == 21:
            q[0] += 1e-5                   # off the manifold: projected
        s = PlantState(res.t[k], q, np.zeros(arm.sizes.n), res.p[k].copy())
        u1, u2 = c1.step(res.t[k], s), c2._slow_step(res.t[k], s)
        assert np.array_equal(u1, u2) and c1.stats == c2.stats
        for a, b in zip(c1.prediction, c2.prediction):
            assert np.array_equal(a, b)
    assert c1.projections == c2.projections == 1
    with pytest.raises(MeasurementError, match="q"):
        q = res.q[3].copy(); q[2] = np.nan
        c1.step(res.t[3], PlantState(res.t[3], q, np.zeros(arm.sizes.n), res.p[3]))
    with pytest.raises(ConvergenceError):       # the C status still raises the typed error
        c1._ep_func = lambda args, t: 1        # the C entry reports "not converged"
        c1.step(res.t[4], PlantState(res.t[4], res.q[4], np.zeros(arm.sizes.n), res.p[4]))


def test_ioc_hot_path_calls_an_overridden_reference(arm):
    """A Reference whose __call__ is overridden is called as such (the hot path evaluates
    ``_eval`` directly only for Reference.__call__ itself)."""
    class Shifted(Circle):
        def __call__(self, t):
            return super().__call__(t) + 0.01

    c1 = SymplecticIOC(arm, Shifted(), IOCOptions.paper(), disturbance=paper_disturbance)
    c2 = SymplecticIOC(arm, Shifted(), IOCOptions.paper(), disturbance=paper_disturbance)
    assert c1._ref_eval is None
    st0 = consistent_initial_state(arm)
    c1.reset(st0); c2.reset(st0)
    s = PlantState(0.0, st0.q, st0.qdot, st0.p)
    assert np.array_equal(c1.step(0.0, s), c2._slow_step(0.0, s))
    assert np.array_equal(c1._yref, Shifted()(0.002))
