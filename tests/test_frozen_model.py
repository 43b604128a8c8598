"""The frozen model: compile_model compiles an immutable snapshot of the builder.

Before the snapshot, the C library (built lazily from ``cm.model``) could describe a
model changed after compile_model while the sizes came from compile time: adding a
40-row custom constraint and stepping crashed the process.
"""
from __future__ import annotations

import pickle

import numpy as np
import pytest

from sioc.compiled import compile_model, consistent_initial_state
from sioc.errors import ModelError
from sioc.integrators import StepOptions, SymplecticStepper, simulate
from sioc.model import (CustomConstraint, JointTorque, Model, PointOutput, RigidBody, Spherical)
from sioc.model import quaternion as quat
from sioc.robots import serial_arm

E_X = quat.from_axis_angle((0, 1, 0), np.pi / 2)


def _pendulum(name):
    m = Model(name, gravity=(0, -9.8, 0))
    m.add_body(RigidBody.cylinder("bar", 1.0, 1.0, 0.01, (0.5, 0, 0), E_X))
    m.revolute("pin", None, "bar", point=(0, 0, 0), axis=(0, 0, 1))
    m.add_actuator(JointTorque("motor", joint="pin"))
    m.add_output(PointOutput("tip", "bar", (0, 0, 0.5), components=(0, 1)))
    return m


def _forty_rows(kin, t):
    r, _ = kin.coordinates("bar")
    return [r[0] - 0.5 + 0 * k for k in range(40)]


def test_changing_the_builder_after_compile_changes_nothing_compiled():
    builder = _pendulum("frozen_pendulum")
    cm = compile_model(builder)
    sizes = cm.sizes
    st = consistent_initial_state(cm)
    # add a 40-row constraint to the builder, then step (before the snapshot: the lazily
    # built C library had 46 rows for 6-row buffers and the process crashed)
    builder.add_constraint(CustomConstraint("forty", _forty_rows, 40))
    stepper = SymplecticStepper(cm, StepOptions(eta=1e-3))
    out = stepper.step(st.q, st.p, st.lam, 0.0, u=[0.5])
    assert out.q.shape == (7,) and out.lam.shape == (6,) and out.phi_max < 1e-10
    # grow it further: a body, a joint, an actuator and an output
    builder.add_body(RigidBody("extra", 1.0, np.eye(3), (2, 0, 0)))
    builder.add_joint(Spherical("ball", "bar", "extra", point_i=(0, 0, 0.5), point_j=(-1, 0, 0)))
    builder.add_actuator(JointTorque("motor2", joint="pin"))
    builder.add_output(PointOutput("tip2", "extra", (0, 0, 0)))
    assert builder.s == 6 + 1 + 3 + 40 and builder.n == 14
    res = simulate(cm, 0.05, options=StepOptions(eta=1e-3), initial_state=st)
    assert np.abs(res.phi_max).max() < 1e-10 and res.q.shape == (51, 7)
    # the compiled model and its snapshot are unchanged
    assert cm.sizes == sizes and (sizes.n, sizes.s, sizes.m, sizes.r) == (7, 6, 1, 2)
    assert cm.model is not builder and cm.model.frozen and not builder.frozen
    assert cm.model.s == 6 and [c.name for c in cm.model.constraints] == []
    assert [b.name for b in cm.model.bodies] == ["bar"]
    # the builder still compiles into its own, larger model
    with pytest.warns(UserWarning, match=r"forty \(custom rows 0-39\)"):   # 40 copies of one row
        cm2 = compile_model(builder)
    assert cm2.sizes.n == 14 and cm2.full_constraint_count == 50 and cm2.sizes.m == 2


def test_frozen_snapshot_refuses_every_change():
    cm = compile_model(_pendulum("frozen_refuses"))
    snap = cm.model
    body = RigidBody("other", 1.0, np.eye(3))
    for call in (lambda: snap.add_body(body),
                 lambda: snap.revolute("j2", None, "bar", point=(0, 0, 0), axis=(0, 0, 1)),
                 lambda: snap.spherical("j3", None, "bar", point=(0, 0, 0)),
                 lambda: snap.add_constraint(CustomConstraint("c", _forty_rows, 40)),
                 lambda: snap.add_actuator(JointTorque("m2", joint="pin")),
                 lambda: snap.add_output(PointOutput("o2", "bar", (0, 0, 0))),
                 lambda: snap.bodies.append(body),
                 lambda: snap.joints.pop(),
                 lambda: snap.constraints.extend([1]),
                 lambda: snap.actuators.__setitem__(0, None),
                 lambda: snap.outputs.clear()):
        with pytest.raises(ModelError, match="frozen"):
            call()
    with pytest.raises(ModelError, match="frozen"):
        snap.name = "renamed"
    with pytest.raises(ModelError, match="frozen"):
        snap.gravity = np.zeros(3)
    with pytest.raises(ValueError):             # read-only array
        snap.gravity[1] = 0.0
    assert snap.n == 7 and snap.s == 6 and snap.m == 1 and snap.name == "frozen_refuses"


def test_snapshot_is_reused_and_survives_pickling():
    cm = compile_model(_pendulum("frozen_reuse"))
    assert cm.model.freeze() is cm.model
    cm2 = compile_model(cm.model)               # compiling a snapshot again
    assert cm2.model is cm.model and cm2.sizes == cm.sizes
    back = pickle.loads(pickle.dumps(cm.model))
    assert back.frozen and back.summary() == cm.model.summary()
    with pytest.raises(ModelError, match="frozen"):
        back.bodies.append(None)


def test_items_do_not_alias_the_callers_arrays():
    """Bodies and joints keep private read-only copies: changing the caller's arrays
    (or being unable to, because they were made read-only) is no longer possible."""
    pos = np.array([0.5, 0.0, 0.0])
    inertia = np.diag([0.1, 0.1, 0.01])
    b = RigidBody("bar", 1.0, inertia, pos, E_X)
    pos[0] = 99.0; inertia[0, 0] = 99.0
    assert b.position[0] == 0.5 and b.inertia[0, 0] == 0.1
    assert pos.flags.writeable and inertia.flags.writeable
    p_i = np.array([0.0, 0.0, 0.0])
    j = Spherical("ball", None, "bar", point_i=p_i, point_j=(0, 0, -0.5))
    p_i[0] = 1.0
    assert j.point_i[0] == 0.0 and not j.point_i.flags.writeable


def test_sizes_come_from_the_compiled_functions(arm):
    sz = arm.sizes
    assert sz.n == arm.mass_matrix.size1_out(0) == arm.model.n
    assert sz.s == arm.constraints.size1_out(0) == arm.constraint_jacobian.size1_out(0)
    assert sz.m == arm.input_matrix.size2_out(0) and sz.r == arm.output.size1_out(0)
    assert sz.d == arm.disturbance_matrix.size2_out(0)
    res = arm.step_residual("midpoint")
    assert res.size1_in(2) == sz.n + sz.s          # x = (q_{k+1}, lambda_{k+1})


def test_compiled_robot_snapshot_reads_like_the_builder():
    builder = serial_arm()
    cm = compile_model(builder)
    assert cm.model.summary() == builder.summary()
    assert np.array_equal(cm.model.q0(), builder.q0())
    assert cm.model.constraint_rows() == builder.constraint_rows()
    assert cm.model.joint("J1") is builder.joint("J1")       # immutable items are shared
