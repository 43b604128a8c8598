"""Symplecticity of the one-step map on the constraint manifold (paper section III.B, eq 21).

The map is tested in the serial arm's joint-angle chart (theta, p_theta) with
the exact Jacobian S (implicit function theorem + CasADi AD):

* ``variant="start"`` (SHAKE-like) is exactly symplectic: |S^T J S - J| at round-off;
* ``variant="midpoint"`` (the paper's scheme) has a defect O(eta^3);
* joint damping (a velocity-dependent force, excluded by the Theorem) breaks
  symplecticity of both at first order in eta.
"""
import numpy as np
import pytest

from sioc.analysis import (JointAngleChart, defect_table, joint_chart_step, joint_state,
                           manifold_step, manifold_symplecticity_defect, symplecticity_defect)
from sioc.analysis.symplecticity import fitted_slope, symplectic_form
from sioc.errors import ModelError, OptionsError

ETAS = (0.016, 0.008, 0.004, 0.002)


def _states(seed, k, speed=2.0):
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-np.pi, np.pi, 2), rng.uniform(-speed, speed, 2), rng.uniform(0.002, 0.01))
            for _ in range(k)]


@pytest.fixture(scope="module")
def damped_arm():
    from sioc.compiled import compile_model
    from sioc.robots import serial_arm
    return compile_model(serial_arm(joint_damping=0.5))


@pytest.fixture(scope="module")
def spatial_chain():
    """A non-planar 5-dof chain (spherical + universal joints) for the generic local chart."""
    from sioc.compiled import compile_model, consistent_initial_state
    from sioc.model import Model, RigidBody
    m = Model("sph_univ_chain", gravity=(0, 0, -9.81))
    m.add_body(RigidBody.cylinder("b1", 1.5, 1.0, 0.05, (0, 0, -0.5), (1, 0, 0, 0)))
    m.add_body(RigidBody("b2", 0.8, (0.05, 0.07, 0.03), (0, 0, -1.4), (1, 0, 0, 0)))
    m.spherical("S", None, "b1", point=(0, 0, 0))
    m.universal("U", "b1", "b2", point=(0, 0, -1.0), axis_i=(1, 0, 0), axis_j=(0, 1, 0))
    cm = compile_model(m)
    st = consistent_initial_state(cm, qdot0=np.random.default_rng(3).normal(size=cm.sizes.n))
    return cm, st


# ---------------------------------------------------------------- the chart itself
def test_joint_chart_embedding_is_on_manifold(arm):
    chart = JointAngleChart(arm)
    rng = np.random.default_rng(0)
    for _ in range(5):
        th = rng.uniform(-2 * np.pi, 2 * np.pi, 2)
        q = chart.q(th)
        assert np.abs(np.array(arm.constraints(q, 0.0))).max() < 1e-14
        assert np.allclose(np.angle(np.exp(1j * (chart.theta(q) - th))), 0, atol=1e-13)
    # theta = 0 is the paper's (projected) q0: bar 1 along +X, bar 2 along +Y
    q0 = chart.q([0.0, 0.0])
    assert np.allclose(q0[[0, 1, 7, 8]], [0.5, 0.0, 1.0, 0.5], atol=1e-4)


def test_joint_chart_rejects_non_planar_chain(spatial_chain):
    with pytest.raises(ModelError):
        JointAngleChart(spatial_chain[0])


# ---------------------------------------------------------------- exact symplecticity
def test_start_variant_is_symplectic_on_manifold(arm):
    for th, thd, eta in _states(1, 5):
        d = symplecticity_defect(arm, th, thd, eta, "start")
        assert d <= 1e-12, (th, thd, eta, d)


def test_start_variant_det_is_one(arm):
    for th, thd, eta in _states(2, 4):
        st = joint_chart_step(arm, th, joint_state(arm, th, thd)[2], eta, "start")
        assert abs(st.det - 1.0) <= 1e-12, (th, thd, eta, st.det - 1)
        assert st.residual < 1e-12


def test_start_variant_symplectic_in_local_chart(arm, spatial_chain):
    th, thd, eta = _states(3, 1)[0]
    assert symplecticity_defect(arm, th, thd, eta, "start", chart="local") <= 1e-12
    cm, st = spatial_chain
    step = manifold_step(cm, st.q, st.qdot, 0.005, "start")
    assert step.S.shape == (10, 10)
    assert step.defect <= 1e-12
    assert manifold_symplecticity_defect(cm, st.q, st.qdot, 0.005, "midpoint") > 1e-9


def test_momentum_argument_equivalent(arm):
    th, thd = np.array([0.4, 1.1]), np.array([1.5, -2.0])
    _, _, pth = joint_state(arm, th, thd)
    for chart in ("joint", "local"):
        a = symplecticity_defect(arm, th, thd, 0.008, "midpoint", chart=chart)
        b = symplecticity_defect(arm, th, pth, 0.008, "midpoint", momentum=True, chart=chart)
        assert a == pytest.approx(b, rel=1e-9)


# ---------------------------------------------------------------- the paper's scheme: O(eta^3)
def test_midpoint_variant_defect_is_third_order(arm):
    for th, thd in [((0.4, 1.1), (1.5, -2.0)), ((-1.2, 2.5), (-0.8, 1.0))]:
        ds = [symplecticity_defect(arm, th, thd, e, "midpoint") for e in ETAS]
        assert min(ds) > 1e-12, ds                      # not exactly symplectic
        slope = fitted_slope(ETAS, ds)
        print(f"midpoint defects {['%.3e' % d for d in ds]}, slope {slope:.3f}")
        assert abs(slope - 3.0) <= 0.4, (ds, slope)
        # the local chart sees the same order
        dl = [symplecticity_defect(arm, th, thd, e, "midpoint", chart="local") for e in ETAS]
        assert abs(fitted_slope(ETAS, dl) - 3.0) <= 0.4, dl


# ---------------------------------------------------------------- velocity-dependent force
def test_damping_breaks_symplecticity(arm, damped_arm):
    th, thd = (0.4, 1.1), (1.5, -2.0)
    for variant in ("start", "midpoint"):
        d_free = symplecticity_defect(arm, th, thd, 0.01, variant)
        d_damp = symplecticity_defect(damped_arm, th, thd, 0.01, variant)
        assert d_damp > 1e-6
        assert d_damp > 1e3 * max(d_free, 1e-15), (variant, d_free, d_damp)
        st = joint_chart_step(damped_arm, th, joint_state(damped_arm, th, thd)[2], 0.01, variant)
        assert st.det < 1.0 - 1e-4                      # phase-space volume contracts
        ds = [symplecticity_defect(damped_arm, th, thd, e, variant) for e in ETAS]
        slope = fitted_slope(ETAS, ds)
        print(f"{variant} damped defects {['%.3e' % d for d in ds]}, slope {slope:.3f}")
        assert abs(slope - 1.0) <= 0.2, (ds, slope)


def test_defect_table(arm, damped_arm):
    tab = defect_table((0.008, 0.004), models={0.0: arm, 0.5: damped_arm})
    assert len(tab.rows) == 2 * 2 * 2
    assert {(v, c) for v, c, _, _ in tab.rows} == set(tab.slopes)
    rows = {(v, c, e): d for v, c, e, d in tab.rows}
    assert rows[("start", 0.0, 0.004)] <= 1e-12
    assert rows[("midpoint", 0.0, 0.004)] > 1e-12
    assert abs(tab.slopes[("midpoint", 0.0)] - 3.0) < 0.4
    assert abs(tab.slopes[("start", 0.5)] - 1.0) < 0.2
    assert "slope" in tab.format()


def test_defect_table_builds_missing_models_with_the_arm_it_is_given(arm):
    """The analysis names no robot (issue 24): a damping without a model needs ``arm``."""
    with pytest.raises(OptionsError, match="pass arm"):
        defect_table((0.008,), dampings=(0.0, 0.5), models={0.0: arm})
    built = []

    def builder(c):
        from sioc.robots import serial_arm
        built.append(c)
        return serial_arm(joint_damping=c)
    tab = defect_table((0.008,), arm=builder, dampings=(0.0, 0.5), variants=("start",), models={0.0: arm})
    assert built == [0.5] and len(tab.rows) == 2


def test_arm_sweep_needs_an_arm_builder():
    from sioc.analysis.closed_loop import arm_sweep
    with pytest.raises(OptionsError, match="builder"):
        arm_sweep("serial_arm")


# ---------------------------------------------------------------- S is the exact Jacobian
@pytest.mark.parametrize("variant", ["start", "midpoint"])
@pytest.mark.parametrize("damped", [False, True])
def test_jacobian_matches_finite_differences(arm, damped_arm, variant, damped):
    cm = damped_arm if damped else arm
    th = np.array([0.4, 1.1])
    _, _, pth = joint_state(cm, th, [1.5, -2.0])
    eta = 0.01
    st = joint_chart_step(cm, th, pth, eta, variant)
    h = 1e-5
    FD = np.zeros((4, 4))
    for j in range(4):
        dz = np.zeros(4)
        dz[j] = h
        a = joint_chart_step(cm, th + dz[:2], pth + dz[2:], eta, variant, jacobian=False).z1
        b = joint_chart_step(cm, th - dz[:2], pth - dz[2:], eta, variant, jacobian=False).z1
        FD[:, j] = (a - b) / (2 * h)
    assert np.abs(FD - st.S).max() < 1e-6


def test_angle_wrap_does_not_break_momentum(arm):
    # theta2 crosses +pi during the step: the Euler parameters of q(theta) flip sign
    # relative to the (-pi, pi] chart; S must stay exact and symplectic.
    st = joint_chart_step(arm, [-1.2346, 3.1355], joint_state(arm, [-1.2346, 3.1355], [-1.4, 2.1])[2],
                          0.0068, "start")
    assert st.z1[1] > np.pi
    assert st.defect <= 1e-12


def test_bad_arguments(arm):
    with pytest.raises(OptionsError):
        symplecticity_defect(arm, (0, 0), (0, 0), 0.01, "trapezoid")
    with pytest.raises(OptionsError):
        symplecticity_defect(arm, (0, 0), (0, 0), -0.01, "start")
    with pytest.raises(OptionsError):
        symplecticity_defect(arm, (0, 0), (0, 0), 0.01, "start", chart="polar")
    J4 = symplectic_form(2)
    assert np.array_equal(J4, [[0, 0, 1, 0], [0, 0, 0, 1], [-1, 0, 0, 0], [0, -1, 0, 0]])
