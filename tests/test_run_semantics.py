"""Run semantics of simulate() and run_closed_loop(): refusals before the first step, typed
failures with step / time / residual and the partial Result attached, interruption, chunked
post-processing and the step-size check (issue 10, points 4, 5, 8, 9)."""
import tracemalloc
import warnings

import numpy as np
import pytest

from sioc.compiled import consistent_initial_state
from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.references import Circle
from sioc.errors import (ConvergenceError, OptionsError, RunFailure, RunInputError, RunMeasurementError,
                         ShapeError)
from sioc.experiments.closed_loop import run_closed_loop
from sioc.robots import paper_disturbance
from sioc.integrators import StepOptions, simulate, velocities_from_momenta
from sioc.integrators.simulate import ETA_OMEGA_MAX, ETA_OMEGA_WARN, natural_frequency_max
from sioc.interfaces import PlantState, Status
from sioc.plants import InternalPlant
from sioc.results import Result


def _ioc(cm, disturbance=paper_disturbance, **kw):
    opts = dict(Q_hat=1e12, R_hat=1.0, u_min=-50, u_max=50)
    opts.update(kw)
    return SymplecticIOC(cm, Circle(), IOCOptions(**opts), disturbance=disturbance)


def _plant(cm, **kw):
    return InternalPlant(cm, StepOptions(eta=kw.pop("eta", 0.002), eps=1e-10), **kw)


# ------------------------------------------------------------------ refusals before the first step
def test_controller_and_plant_eta_must_agree(arm):
    """A 4 ms plant under a 2 ms IOC ran to 'completed' with 0.27 m error before."""
    with pytest.raises(OptionsError, match=r"eta = 0.002 s but plant 'internal' advances eta = 0.004 s"):
        run_closed_loop(_ioc(arm), _plant(arm, eta=0.004, disturbance=paper_disturbance), 0.1)


@pytest.mark.parametrize("t_final", [0.0009, 0.0, -1.0, np.nan, np.inf])
def test_t_final_without_a_step_is_refused(arm, t_final):
    with pytest.raises(OptionsError, match="t_final"):
        simulate(arm, t_final)
    with pytest.raises(OptionsError, match="t_final"):
        run_closed_loop(_ioc(arm), _plant(arm, disturbance=paper_disturbance), t_final)


@pytest.mark.parametrize("tol", [np.nan, -1e-7, -np.inf, "abc"])
def test_project_tol_must_be_non_negative(tol):
    with pytest.raises(OptionsError, match="project_tol"):
        IOCOptions(project_tol=tol)


def test_project_tol_zero_and_inf_accepted():
    assert IOCOptions(project_tol=0.0).project_tol == 0.0
    assert IOCOptions(project_tol=np.inf).project_tol == np.inf


def test_non_protocol_objects_are_refused(arm):
    class Bare:
        def reset(self, state):
            pass

        def step(self, t, state):
            return np.zeros(2)
    with pytest.raises(OptionsError, match=r"Controller: missing \['name', 'eta', 'u_min', 'u_max', 'reference', 'stats'\]"):
        run_closed_loop(Bare(), _plant(arm), 0.01)


# ------------------------------------------------------------------ bad disturbances
BAD_DISTURBANCES = {
    "scalar": lambda t: 1.0,
    "shape3": lambda t: np.array([np.sin(t), 1 - np.cos(t), 0.0]),
    "nan": lambda t: np.array([np.sin(t), np.nan if t > 0.009 else 0.0]),
    "none": lambda t: None,
}
EXPECT = {"scalar": "returned a scalar", "shape3": r"returned shape \(3,\)", "nan": "non-finite",
          "none": "returned a scalar|did not return numbers"}


def _check_failure(exc, res, first_bad_step):
    assert isinstance(exc, RunFailure) and isinstance(exc, ShapeError)
    assert exc.source == "disturbance"
    assert exc.result is res or exc.result is not None
    assert res.status == Status.FAILED == "failed"
    f = res.metadata["failure"]
    assert f["type"] == "RunInputError" and f["step"] == exc.step
    assert exc.step == first_bad_step and len(res.t) == first_bad_step + 1
    assert np.isfinite(exc.time) and exc.time > 0


@pytest.mark.parametrize("kind", sorted(BAD_DISTURBANCES))
def test_bad_disturbance_in_simulate(arm, kind):
    bad = BAD_DISTURBANCES[kind]
    res = simulate(arm, 0.05, disturbance=bad)
    first = 4 if kind == "nan" else 0          # midpoint t_k + eta/2 > 0.009 from k = 4 on
    assert "disturbance sigma(t) at t = " in res.message and "simulate" in res.message
    assert pytest.approx(res.metadata["failure"]["time"]) == 0.002 * (first + 1)
    with pytest.raises(ShapeError, match=EXPECT[kind]) as info:
        simulate(arm, 0.05, disturbance=bad, raise_on_failure=True)
    _check_failure(info.value, info.value.result, first)


@pytest.mark.parametrize("where", ["ioc", "plant", "record"])
@pytest.mark.parametrize("kind", ["scalar", "shape3", "nan"])
def test_bad_disturbance_in_closed_loop(arm, where, kind):
    """Before: a scalar was broadcast silently, shape (3,) escaped as a raw ValueError with no
    partial result, NaN was reported as an LCP failure."""
    bad = BAD_DISTURBANCES[kind]
    ctrl = _ioc(arm, disturbance=bad if where == "ioc" else paper_disturbance)
    plant = _plant(arm, disturbance=bad if where == "plant" else paper_disturbance)
    kw = {"disturbance": bad} if where == "record" else {}
    res = run_closed_loop(ctrl, plant, 0.05, **kw)
    owner = {"ioc": "IOC internal model", "plant": "InternalPlant", "record": "run_closed_loop record"}[where]
    assert res.status == "failed", res.message
    assert "RunInputError: disturbance sigma(t) at t = " in res.message and owner in res.message
    assert res.metadata["failure"]["type"] == "RunInputError"
    with pytest.raises(ShapeError, match=EXPECT[kind]) as info:
        run_closed_loop(ctrl, plant, 0.05, raise_on_failure=True, **kw)
    exc = info.value
    assert isinstance(exc, RunFailure) and isinstance(exc.result, Result)
    assert exc.result.status == "failed"
    if where != "record":
        first = 4 if kind == "nan" else 0
        assert exc.step == first and len(exc.result.t) == first + 1


# ------------------------------------------------------------------ failures keep the partial result
def test_simulate_returns_failed_result(arm):
    """Newton cap 3 at eps 1e-9 fails at step 13: before, simulate raised."""
    opts = StepOptions(eta=0.002, eps=1e-9, max_iter=3)
    res = simulate(arm, 1.0, options=opts)
    assert res.status == "failed" and res.message.startswith("ConvergenceError: symplectic step 13")
    f = res.metadata["failure"]
    assert f["type"] == "ConvergenceError" and f["step"] == 13 and f["time"] == pytest.approx(0.028)
    assert f["iterations"] == 3 and 0 < f["residual"] < 1e-6
    assert len(res.t) == 14 and res.q.shape == (14, 14)
    assert np.all(np.isfinite(res.qdot)) and np.all(np.isfinite(res.energy))
    with pytest.raises(ConvergenceError) as info:
        simulate(arm, 1.0, options=opts, raise_on_failure=True)
    exc = info.value
    assert exc.step == 13 and exc.time == pytest.approx(0.028) and exc.residual == pytest.approx(f["residual"])
    assert np.array_equal(exc.result.q, res.q) and exc.result.status == "failed"


class _PoisonedPlant(InternalPlant):
    """Reports a NaN measurement at step ``at``."""

    def __init__(self, cm, at, **kw):
        super().__init__(cm, StepOptions(eps=1e-10), **kw)
        self.at = at

    def advance(self, u):
        st = super().advance(u)
        if self.k == self.at:
            q = st.q.copy(); q[0] = np.nan
            return PlantState(st.t, q, st.qdot, None)
        return st


class _WrongU:
    """A protocol-complete controller that returns u of the wrong size at step 2."""

    name, eta, reference = "wrong-u", 0.002, None

    def __init__(self):
        from sioc.interfaces import StepStats
        self.u_min, self.u_max, self.stats, self.k = np.full(2, -np.inf), np.full(2, np.inf), StepStats(), 0

    def reset(self, state):
        self.k = 0

    def step(self, t, state):
        self.k += 1
        return np.zeros(2 if self.k < 3 else 3)


FAILURES = {
    # name: (controller, plant, expected class, expected step)
    "newton_cap": (lambda cm: _ioc(cm, max_iter=1), lambda cm: _plant(cm, disturbance=paper_disturbance),
                   ConvergenceError, 0),
    "measurement": (lambda cm: _ioc(cm), lambda cm: _PoisonedPlant(cm, 3, disturbance=paper_disturbance),
                    RunMeasurementError, 3),
    "controller_u": (lambda cm: _WrongU(), lambda cm: _plant(cm), RunInputError, 2),
    "plant_disturbance": (lambda cm: _ioc(cm), lambda cm: _plant(cm, disturbance=BAD_DISTURBANCES["nan"]),
                          RunInputError, 4),
}


@pytest.mark.parametrize("name", sorted(FAILURES))
def test_every_closed_loop_failure_is_a_typed_run_failure(arm, name):
    make_ctrl, make_plant, cls, step = FAILURES[name]
    res = run_closed_loop(make_ctrl(arm), make_plant(arm), 0.05)
    assert res.status == "failed" and res.message.startswith(cls.__name__)
    assert res.metadata["failure"]["type"] == cls.__name__ and res.metadata["failure"]["step"] == step
    with pytest.raises(cls) as info:
        run_closed_loop(make_ctrl(arm), make_plant(arm), 0.05, raise_on_failure=True)
    exc = info.value
    assert isinstance(exc, RunFailure)
    assert exc.step == step and exc.time == pytest.approx(0.002 * (step + 1))
    assert isinstance(exc.residual, float)            # NaN where no Newton residual applies
    assert isinstance(exc.result, Result) and exc.result.status == "failed" and len(exc.result.t) == step + 1


class _Interrupting(SymplecticIOC):
    def step(self, t, state):
        if self.k == 5:
            raise KeyboardInterrupt
        return super().step(t, state)


def test_keyboard_interrupt_keeps_partial_result(arm):
    ctrl = _Interrupting(arm, Circle(), IOCOptions(), disturbance=paper_disturbance)
    with pytest.raises(KeyboardInterrupt) as info:
        run_closed_loop(ctrl, _plant(arm, disturbance=paper_disturbance), 0.1)
    res = info.value.result
    assert res.status == Status.INTERRUPTED and "interrupted" in res.message
    assert len(res.t) == 6 and np.all(np.isfinite(res.y))

    def inputs(t):
        if t > 0.0099:
            raise KeyboardInterrupt
        return np.zeros(2)
    with pytest.raises(KeyboardInterrupt) as info:
        simulate(arm, 0.1, inputs=inputs)
    res = info.value.result
    assert res.status == "interrupted" and len(res.t) == 6 and np.all(np.isfinite(res.qdot))


# ------------------------------------------------------------------ memory: chunked post-processing
def _velocities_reference(cm, q, p, t):
    """The pre-chunking implementation: one (N, n+s, n+s) batch solve."""
    N, n = q.shape
    s = cm.sizes.s
    Mm = np.array(cm.mass_matrix.map(N)(q.T)).reshape(n, N, n).transpose(1, 0, 2)
    Jm = np.array(cm.constraint_jacobian.map(N)(q.T, t[None, :])).reshape(s, N, n).transpose(1, 0, 2)
    Pt = np.array(cm.constraint_time_derivatives.map(N)(q.T, t[None, :])[0]).T.reshape(N, s)
    K = np.zeros((N, n + s, n + s))
    K[:, :n, :n] = Mm; K[:, :n, n:] = Jm.transpose(0, 2, 1); K[:, n:, :n] = Jm
    return np.linalg.solve(K, np.concatenate([p, -Pt], axis=1)[..., None])[..., 0][:, :n]


def test_chunked_velocities_equal_batch_solve(arm):
    res = simulate(arm, 0.4, disturbance=paper_disturbance, inputs=lambda t: np.array([3.0, -2.0]))
    ref = _velocities_reference(arm, res.q, res.p, res.t)
    out = np.full_like(ref, np.nan)
    got = velocities_from_momenta(arm, res.q, res.p, res.t, out=out, chunk=7)   # 201 rows, ragged last chunk
    assert got is out
    assert np.abs(got - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max())
    assert np.abs(res.qdot - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max())


def test_post_processing_memory_is_bounded_per_step(arm):
    """20 000 steps: the old post-processing allocated ~0.25 GB of (N, 26, 26) temporaries
    (12 KiB per step); the stored trajectory is ~12 MB."""
    st = consistent_initial_state(arm)
    N = 20000
    tracemalloc.start()
    try:
        res = simulate(arm, N * 0.002, initial_state=st)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert res.status == "completed" and len(res.t) == N + 1
    stored = sum(getattr(res, k).nbytes for k in res.names)
    assert peak < stored + 40e6, f"peak {peak / 1e6:.1f} MB for {stored / 1e6:.1f} MB stored"


def test_run_too_long_for_memory_is_refused_before_any_step(arm):
    calls = []

    def inputs(t):
        calls.append(t)
        return np.zeros(2)
    with pytest.raises(OptionsError, match="shorten t_final"):
        simulate(arm, 1e9, inputs=inputs)                     # 5e11 steps, ~300 TB
    assert calls == []
    with pytest.raises(OptionsError, match="shorten t_final"):
        run_closed_loop(_ioc(arm), _plant(arm, disturbance=paper_disturbance), 1e9)


# ------------------------------------------------------------------ step-size sanity
@pytest.mark.parametrize("theta", [(-np.pi / 2, -np.pi / 2), (-np.pi / 2, np.pi / 2), (np.pi / 2, -np.pi / 2)])
def test_natural_frequency_matches_joint_space_linearization(theta):
    """At the equilibria of the arm (hanging, mixed, inverted) omega_max of the DAE linearization
    equals the largest |eigenvalue| of the joint-space ODE's Jacobian (an independent model)."""
    from sioc.compiled import compile_model
    from sioc.compiled.joint_space import joint_space_model
    from sioc.robots import serial_arm
    cm = compile_model(serial_arm(disturbances=False))
    js = joint_space_model(cm)
    x = np.r_[theta, 0.0, 0.0]
    assert np.abs(np.array(js.rhs(x, np.zeros(2), np.zeros(0)))).max() < 1e-12     # an equilibrium
    ev = np.linalg.eigvals(np.array(js.rhs_jacobian(x, np.zeros(2), np.zeros(0))))
    q, qd = js.dae_from_state(x)
    _, lam = cm.accelerations(q, qd)
    assert natural_frequency_max(cm, q, lam) == pytest.approx(np.abs(ev).max(), rel=1e-10)


def test_step_size_check(arm):
    st = consistent_initial_state(arm)
    w = natural_frequency_max(arm, st.q, st.lam)
    with pytest.raises(OptionsError, match=r"eta \* omega_max = 1.36\) exceeds 1"):
        simulate(arm, 2.0, options=StepOptions(eta=1.0))
    with pytest.raises(OptionsError, match="omega_max"):
        run_closed_loop(_ioc(arm, eta=1.0), _plant(arm, eta=1.0, disturbance=paper_disturbance), 3.0)
    eta_warn = 2 * ETA_OMEGA_WARN / w
    assert eta_warn * w < ETA_OMEGA_MAX
    with pytest.warns(RuntimeWarning, match="energy errors of several percent"):
        simulate(arm, 4 * eta_warn, options=StepOptions(eta=eta_warn))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        simulate(arm, 0.01)                                    # the paper's 2 ms: silent
    res = simulate(arm, 2.0, options=StepOptions(eta=1.0), check_eta=False)
    assert len(res.t) == 3
