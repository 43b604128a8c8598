"""Generated functions of time (sioc.compiled.time_function): references and disturbances with a
symbolic form, evaluated by the IOC's C entries and its Python side through the same code."""
from __future__ import annotations

import numpy as np
import pytest

from sioc.compiled import compile_model, consistent_initial_state
from sioc.compiled.time_function import CompiledTimeFunction, compile_time_function
from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.references import (CallableReference, Circle, CirclePath3D, ConstantReference, Helix,
                                         JointTrajectory, PosePath, StackedReference, TimeFunction, symbolic_of)
from sioc.errors import OptionsError, ShapeError
from sioc.experiments.closed_loop import run_closed_loop
from sioc.integrators import StepOptions
from sioc.plants import InternalPlant
from sioc.robots import paper_disturbance, spatial_chain

TIMES = (0.0, 0.37, 1.9, 12.25)
REFS = {
    "circle": Circle(radius=0.8, omega=1.7, phase=0.3, center=(0.2, -0.1)),
    "helix": Helix(radius=0.02, rise=0.03, z0=0.4),
    "circle3d": CirclePath3D([0.4, 0.1, 0.5], 0.1, 4.0, (0.0, 0.5, 1.0), phase=0.2),
    "pose": PosePath(CirclePath3D([0.4, 0.1, 0.5], 0.1, 4.0), np.eye(3),
                     orientation=(np.cos(0.2), np.sin(0.2), 0.0, 0.0)),
    "stacked": StackedReference(Circle(), ConstantReference([0.5, -0.25, 1.0])),
}


@pytest.mark.parametrize("name", sorted(REFS))
def test_generated_reference_equals_the_python_one(name):
    """Values within 1e-15 m (rounding: -march=native may fuse multiply-adds) and the AD rate
    against the exact Python derivative (the position part for the pose)."""
    ref = REFS[name]
    f = CompiledTimeFunction(ref.symbolic, ref.size)
    for t in TIMES:
        assert np.abs(f.value(t) - ref(t)).max() <= 1e-15 * max(1.0, np.abs(ref(t)).max())
        if name == "pose":
            exact = np.concatenate([ref.position.derivative(t), np.zeros(3)])
        elif name == "stacked":
            exact = np.concatenate([Circle().derivative(t), np.zeros(3)])
        else:
            exact = ref.derivative(t)
        assert np.abs(f.derivative(t) - exact).max() <= 1e-14 * max(1.0, np.abs(exact).max())


def test_the_code_depends_on_the_form_only():
    """Circles of other numbers load the same cached library (parameters are inputs), a helix
    another one; the offset input adds to the value."""
    a = CompiledTimeFunction(Circle().symbolic, 2)
    b = CompiledTimeFunction(Circle(radius=0.3, omega=2.0, center=(1.0, 2.0)).symbolic, 2)
    h = CompiledTimeFunction(Helix().symbolic, 3)
    assert a._f._bind.lib._name == b._f._bind.lib._name != h._f._bind.lib._name
    assert np.abs(b.value(0.4) - Circle(radius=0.3, omega=2.0, center=(1.0, 2.0))(0.4)).max() < 1e-15
    b.offset[:] = (1.0, -2.0)
    assert np.abs(b.value(0.4) - Circle(radius=0.3, omega=2.0, center=(2.0, 0.0))(0.4)).max() < 1e-15


def test_no_form_means_no_generated_code():
    """A plain callable, a spline and a subclass that overrides the values have no form (the
    inherited one would describe another function); a form CasADi cannot build gives None."""
    class Shifted(Circle):
        def _eval(self, t):
            return super()._eval(t) + 1.0
    for ref in (CallableReference(lambda t: np.zeros(2), 2), Shifted(),
                JointTrajectory([0.0, 1.0], [[0.0], [1.0]]),
                PosePath(CirclePath3D(np.zeros(3), 0.1, 2.0), np.eye(3), key_times=[0, 1],
                         key_orientations=[np.eye(3), np.eye(3)])):
        assert symbolic_of(ref, None) is None
        assert compile_time_function(lambda t, _r=ref: symbolic_of(_r, t), ref.size) is None
    with pytest.warns(RuntimeWarning, match="bad form: its symbolic form is not used"):
        assert compile_time_function(lambda t: (t, None, ()), 1, what="bad form") is None


def test_not_a_knot_joint_trajectory_is_generated_as_the_same_spline():
    """A not-a-knot cubic JointTrajectory (track's posture nominal) has a form: CasADi's B-spline
    of the same knots (non-uniform here) and values, which is SciPy's spline to rounding (1e-12 of
    the values, 1e-9 of the rates at random times), held at the end values outside the knots with
    a zero rate there; a clamped one, a quintic and one of 3 knots have none."""
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.05, 0.2, 25)) - 0.05
    W = np.c_[np.sin(3 * t), t ** 2, np.cos(t)]
    jt = JointTrajectory(t, W, bc_type="not-a-knot")
    c = compile_time_function(lambda s, _r=jt: symbolic_of(_r, s), 3)
    assert c is not None
    for s_ in rng.uniform(t[0], t[-1], 40):
        assert np.abs(c.value(s_) - jt(s_)).max() <= 1e-12 * np.abs(W).max()
        d = jt.derivative(s_)
        assert np.abs(c.derivative(s_) - d).max() <= 1e-9 * np.abs(d).max()
    for s_, end in ((t[0] - 1.0, W[0]), (t[-1] + 1.0, W[-1])):
        assert np.abs(c.value(s_) - end).max() <= 1e-12 * np.abs(W).max()
        assert np.abs(c.derivative(s_)).max() == 0.0
    for other in (JointTrajectory(t, W), JointTrajectory(t, W, kind="quintic"),
                  JointTrajectory(t[:3], W[:3], bc_type="not-a-knot")):
        assert symbolic_of(other, None) is None


def test_time_function_checks_and_evaluates():
    tf = TimeFunction(lambda t, p: [p[0] * t, p[1]], 2, params=(2.0, 3.0), name="lin")
    assert np.allclose(tf(1.5), [3.0, 3.0])                     # CasADi's evaluation (no numeric)
    f = CompiledTimeFunction(tf.symbolic, 2, rate=False)
    assert np.array_equal(f.value(1.5), [3.0, 3.0])
    with pytest.raises(ShapeError, match="3 entries, size is 2"):
        TimeFunction(lambda t, p: [t, t, t], 2)
    with pytest.raises(OptionsError, match="positive integer size"):
        TimeFunction(lambda t, p: t, 0)
    with pytest.raises(OptionsError, match="params must be finite"):
        TimeFunction(lambda t, p: p[0], 1, params=[np.nan])
    with pytest.raises(OptionsError, match="symbolic"):
        TimeFunction(lambda t, p: p[5], 1)                      # no such parameter
    assert np.array_equal(paper_disturbance(0.7), [np.sin(0.7), 1 - np.cos(0.7)])


def test_controller_generates_reference_and_disturbance(arm):
    """Circle + eq (55): both generated; the controller's internal evaluations are the generated
    ones (Python and C alike); assigning another disturbance takes effect; a plain callable
    reference keeps the Python path.  Closed loops of both kinds agree to 1e-8 N m (|u| up to
    ~30 N m): after the soft start the generated rate is exact where the plain one is a central
    difference (h = 1e-5 s: ~3e-11 m/s of truncation and rounding), which the gains
    Q_hat = 1e12 carry into u at the 1e-9 level."""
    c = SymplecticIOC(arm, Circle(), IOCOptions(), disturbance=paper_disturbance)
    assert c._ref_c is not None and c._dist_c is not None
    assert np.abs(c._dist_fun(0.3) - paper_disturbance(0.3)).max() < 1e-15
    plain = SymplecticIOC(arm, CallableReference(Circle(), 2), IOCOptions(),
                          disturbance=lambda t: paper_disturbance(t))
    assert plain._ref_c is None and plain._dist_c is None
    runs = []
    for ctrl in (c, plain):
        plant = InternalPlant(arm, StepOptions(eta=0.002, eps=1e-10), disturbance=paper_disturbance)
        runs.append(run_closed_loop(ctrl, plant, 1.4, chunked=False))
    assert runs[0].status == runs[1].status == "completed"
    assert np.abs(runs[0].u - runs[1].u).max() < 1e-8
    c.disturbance = lambda t: np.zeros(2)
    assert c._dist_c is None and c._hot.args.dist.fn is None
    c.disturbance = paper_disturbance
    assert c._dist_c is not None and c._hot.args.dist.fn


def test_posture_rows_take_their_targets_from_the_offset():
    """A redundant 5-link chain: the internal reference is the tip's circle and the posture
    held at the initial joint angles (the offset input, set at reset)."""
    cm = compile_model(spatial_chain(5))
    ref = CirclePath3D.through(np.array(cm.output(consistent_initial_state(cm).q)).ravel(), 0.05, 2.0)
    c = SymplecticIOC(cm, ref, IOCOptions())
    assert c.posture_joints and c._ref_c is not None
    c.reset(consistent_initial_state(cm))
    k = len(c.posture_joints)
    assert np.array_equal(c._ref_c.offset[3:3 + k], c.posture_nominal())
    y = c._ref_internal(0.7)
    assert np.abs(y[:3] - ref(0.7)).max() < 1e-15 and np.array_equal(y[3:3 + k], c.posture_nominal())
    assert np.array_equal(c._ref_internal.derivative(0.7)[3:], np.zeros(k))


def test_time_function_pickles():
    """Specs and Dask workers pickle disturbances: the CasADi expression is rebuilt after
    loading (SX objects do not pickle), the values are the same."""
    import pickle

    import casadi as cs
    import cloudpickle
    w = TimeFunction(lambda t, p: cs.vertcat(p[0] * cs.sin(t), p[1]), 2, params=(0.5, 2.0), name="w")
    for tf in (paper_disturbance, w):
        for mod in (pickle, cloudpickle) if tf is paper_disturbance else (cloudpickle,):
            back = mod.loads(mod.dumps(tf))
            assert np.array_equal(back(0.3), tf(0.3)) and back.name == tf.name
            assert CompiledTimeFunction(back.symbolic, tf.size, rate=False).value(0.3).tolist() == \
                CompiledTimeFunction(tf.symbolic, tf.size, rate=False).value(0.3).tolist()


def test_non_finite_generated_values_raise_the_typed_errors(arm):
    """A generated reference or disturbance that turns NaN (sqrt of a negative number after
    t = 0.01 s): the C entry hands the step back and the full path raises the typed error
    naming the value, as for a Python callable."""
    import casadi as cs

    from sioc.compiled import consistent_initial_state
    from sioc.controllers.references import Reference
    from sioc.interfaces import PlantState

    class Fading(Reference):
        size, name = 2, "fading"

        def _eval(self, t):
            return np.array([np.sqrt(0.01 - t) if t <= 0.01 else np.nan, 1.0])

        def symbolic(self, t):
            p = cs.SX.sym("p", 1)
            return cs.vertcat(cs.sqrt(p[0] - t), 1.0), p, np.array([0.01])

    sqrt_dist = TimeFunction(lambda t, p: cs.vertcat(cs.sqrt(p[0] - t), 0.0), 2, params=(0.007,))
    st0 = consistent_initial_state(arm)
    s = PlantState(0.0, st0.q, st0.qdot, st0.p)
    for ref, dist, match in ((Fading(), paper_disturbance, "non-finite"),
                             (Circle(), sqrt_dist, "non-finite")):
        for opts in (IOCOptions(), IOCOptions.paper()):
            ctrl = SymplecticIOC(arm, ref, opts, disturbance=dist)
            assert ctrl._ref_c is not None and ctrl._dist_c is not None
            ctrl.reset(st0)
            with pytest.raises(ShapeError, match=match):
                for k in range(6):
                    ctrl.step(0.002 * k, s)
            # the first step that needs a value past the end: y~ at t_k + eta (+ h for the soft
            # start's rate) > 0.01 s (k = 4 with the defaults, 5 with the paper's method), or
            # sigma at t_k + eta/2 > 0.007 s (k = 4)
            expected = 5 if (dist is paper_disturbance and opts.soft_start == 0) else 4
            assert ctrl.k == expected
