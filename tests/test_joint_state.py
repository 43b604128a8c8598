"""A controller fed joint encoders: SymplecticIOC.step(t, JointState(t, q_joint, qd_joint)).

The tree embedding (q_joint, qd_joint) -> (q, qdot) (:func:`sioc.dynamics.joint_embedding`) is
generated C and runs inside the controller's one C entry with p = M qdot; checked against the
same states given as (q, qdot) and against :func:`sioc.dynamics.state_from_joint_coordinates`
(CasADi), and for the typed errors of bad encoder values.
"""
from __future__ import annotations

import numpy as np
import pytest

from sioc.compiled import consistent_initial_state
from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.limits import StateLimits
from sioc.controllers.references import Circle, Helix
from sioc.dynamics import coordinate_joints, joint_coordinates, state_from_joint_coordinates
from sioc.errors import MeasurementError, OptionsError
from sioc.integrators import StepOptions
from sioc.interfaces import JointState, PlantState
from sioc.plants import InternalPlant

OPTIONS = {
    "defaults": IOCOptions(),
    "paper": IOCOptions.paper(),
    "limits+delay": IOCOptions(joint_limits=StateLimits(position={"J1": (-0.5, 0.45)}, velocity={"J2": 0.5}),
                               input_delay_steps=1),
}


@pytest.mark.parametrize("name", list(OPTIONS))
def test_joint_states_take_the_c_entry_and_match_the_dae_states(arm, name):
    opts = OPTIONS[name]
    plant = InternalPlant(arm, StepOptions(eta=opts.eta, eps=1e-10), initial_state=consistent_initial_state(arm))
    by_joint, by_dae = SymplecticIOC(arm, Circle(), opts), SymplecticIOC(arm, Circle(), opts)
    python_steps = []
    inner = by_joint._slow_step
    by_joint._slow_step = lambda t, st: python_steps.append(t) or inner(t, st)
    st = plant.reset()
    for k in range(60):
        jc = joint_coordinates(arm, st.q, st.qdot)
        js = JointState(st.t, jc.position, jc.velocity)
        # the generated embedding against CasADi's
        q, qd = state_from_joint_coordinates(arm, js.q_joint, js.qd_joint)
        if k == 0:
            by_joint.reset(js)
            by_dae.reset(PlantState(st.t, q, qd))
        u = by_joint.step(st.t, js)
        u_ref = by_dae.step(st.t, PlantState(st.t, q, qd))
        np.testing.assert_allclose(u, u_ref, rtol=0, atol=1e-9 * max(1.0, np.abs(u_ref).max()))
        st = plant.advance(u)
    assert len(python_steps) == (1 if opts.soft_start > 0 else 0)


def test_bad_encoder_values_are_typed_errors_naming_the_joints(arm):
    ctrl = SymplecticIOC(arm, Circle(), IOCOptions())
    names = list(coordinate_joints(arm))
    k = len(names)
    with pytest.raises(MeasurementError, match=r"shape \(2,\).*J1"):
        ctrl.step(0.0, JointState(0.0, np.zeros(k + 1), np.zeros(k + 1)))
    bad = np.zeros(k); bad[1] = np.nan
    with pytest.raises(MeasurementError, match=names[1]):
        ctrl.step(0.0, JointState(0.0, bad, np.zeros(k)))
    with pytest.raises(MeasurementError, match="qd_joint.*" + names[0]):
        ctrl.step(0.0, JointState(0.0, np.zeros(k), np.array([np.inf] + [0.0] * (k - 1))))


def test_joint_states_of_a_closed_chain_by_its_forward_kinematics(delta_tr, delta_paper):
    """The delta's actuated joints determine its state: ClosedChainJointMap (Newton on Phi = 0,
    theta(q) = q_joint) gives back the plant's q, qdot, and the controller fed joint states
    gives the inputs of the controller fed the DAE states (to the map's rounding, amplified by
    the gain).  The paper variant (9 degrees of freedom, 3 joint coordinates) is refused."""
    from sioc.dynamics import ClosedChainJointMap
    opts = IOCOptions(Q_hat=1e13, u_min=-200.0, u_max=200.0)
    plant = InternalPlant(delta_tr, StepOptions(eta=opts.eta, eps=1e-10))
    by_joint, by_dae = SymplecticIOC(delta_tr, Helix(), opts), SymplecticIOC(delta_tr, Helix(), opts)
    jmap = ClosedChainJointMap(delta_tr)
    st = plant.reset()
    for k in range(40):
        jc = joint_coordinates(delta_tr, st.q, st.qdot)
        q, qd = jmap(jc.position, jc.velocity, st.t)
        assert np.abs(q - st.q).max() < 1e-10 and np.abs(qd - st.qdot).max() < 1e-10
        js = JointState(st.t, jc.position, jc.velocity)
        if k == 0:
            with pytest.warns(RuntimeWarning, match="closed chain"):
                by_joint.reset(js)
            by_dae.reset(st)
        u, u_ref = by_joint.step(st.t, js), by_dae.step(st.t, PlantState(st.t, st.q, st.qdot))
        np.testing.assert_allclose(u, u_ref, rtol=0, atol=1e-6 * max(1.0, np.abs(u_ref).max()))
        st = plant.advance(u_ref)
    with pytest.raises(MeasurementError, match="did not converge"):     # joint values it cannot reach
        jmap(np.array([3.0, 3.0, 3.0]), np.zeros(3))
    jc = joint_coordinates(delta_tr, st.q, st.qdot)
    q, _ = jmap(jc.position, jc.velocity, st.t)         # the map recovers after a failure
    assert np.abs(q - st.q).max() < 1e-10
    ctrl = SymplecticIOC(delta_paper, Helix(), opts)
    with pytest.raises(MeasurementError, match="degrees of freedom"):
        ctrl.step(0.0, JointState(0.0, np.zeros(3), np.zeros(3)))


def test_run_closed_loop_feeds_joint_states(arm):
    from sioc.experiments.closed_loop import run_closed_loop
    runs = {}
    for feed in ("state", "joint"):
        ctrl = SymplecticIOC(arm, Circle(), IOCOptions())
        plant = InternalPlant(arm, StepOptions(eta=ctrl.options.eta, eps=1e-10))
        runs[feed] = run_closed_loop(ctrl, plant, 0.4, measurement=feed)
    a, b = runs["state"], runs["joint"]
    assert a.status == b.status == "completed"
    # the same loop up to the rounding of the joint-coordinate round trip
    assert np.abs(a.u - b.u).max() <= 1e-6 * np.abs(a.u).max()
    assert np.abs(a.error - b.error).max() <= 1e-9
    with pytest.raises(OptionsError, match="measurement"):
        run_closed_loop(SymplecticIOC(arm, Circle(), IOCOptions()), InternalPlant(arm), 0.1, measurement="encoders")
    from sioc.controllers.pd import PDController
    with pytest.raises(OptionsError, match="joint states"):      # a controller that takes (q, qdot) only
        run_closed_loop(PDController(arm, Circle()), InternalPlant(arm), 0.1, measurement="joint")
