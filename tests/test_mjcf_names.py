"""MJCF export of hostile names (issue 10, point 10): every attribute value is escaped.

A body named ``bar" gravcomp="1`` must not inject a ``gravcomp`` attribute, and names with
``"``, ``<``, ``&``, ``'`` (and a newline) must come back intact from MuJoCo's own parser
(``mj_id2name``), with the state map still exact.
"""
import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from sioc.compiled.functions import CompiledModel  # noqa: E402
from sioc.model import BodyTorque, JointTorque, Model, PointOutput, RigidBody  # noqa: E402
from sioc.model import quaternion as quat  # noqa: E402
from sioc.plants import build_mujoco, to_mjcf  # noqa: E402
from sioc.testing import random_model_state  # noqa: E402

INJECT = 'bar" gravcomp="1'
BODY = "link <1> & 'two' \"three\""
JOINT = 'hinge "a" & <b> \'c\''
JOINT2 = "elbow\n<&>'\""
ACT = "motor & <m> 'x' \"y\""
ACT2 = '" torque <&'


def _hostile_model():
    """Ground -JOINT- BODY -JOINT2- INJECT (a planar double pendulum), a ball joint to a third
    body and a revolute from it to the ground that closes the loop, so that equality and site
    names carry the hostile names too."""
    m = Model('model "q" <&> \'r\'', gravity=(0.0, 0.0, -9.81))
    m.add_body(RigidBody(BODY, 1.0, (0.01, 0.08, 0.08), (0.5, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
    m.add_body(RigidBody(INJECT, 0.5, (0.01, 0.04, 0.04), (1.5, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
    m.add_body(RigidBody("c&<'\"", 0.3, (0.01, 0.02, 0.015), (1.5, 0.0, -0.5),
                         quat.from_axis_angle((0, 1, 0), 0.2)))
    m.revolute(JOINT, None, BODY, point=(0.0, 0.0, 0.0), axis=(0, 1, 0))
    m.revolute(JOINT2, BODY, INJECT, point=(1.0, 0.0, 0.0), axis=(0, 1, 0))
    m.spherical("ball '<&>\"", INJECT, "c&<'\"", point=(1.5, 0.0, -0.25))
    m.revolute("close \"x\" <&>", None, "c&<'\"", point=(1.5, 0.0, -1.0), axis=(0, 1, 0))
    m.add_actuator(JointTorque(ACT, joint=JOINT))
    m.add_actuator(BodyTorque(ACT2, body=INJECT, axis=(0, 1, 0), reaction_body=BODY))
    m.add_output(PointOutput("tip", INJECT, (0.5, 0.0, 0.0)))
    return CompiledModel(m)


@pytest.fixture(scope="module")
def hostile():
    cm = _hostile_model()
    mjm, smap, xml = build_mujoco(cm, prefer_closing=("close \"x\" <&>",))
    return cm, mjm, smap, xml


def _names(mjm, obj, count):
    return [mujoco.mj_id2name(mjm, obj, i) for i in range(count)]


def test_injected_attribute_is_only_a_name():
    m = Model("inject", gravity=(0.0, 0.0, -9.81))
    m.add_body(RigidBody(INJECT, 1.0, (0.01, 0.08, 0.08), (0.5, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
    m.revolute("j", None, INJECT, point=(0.0, 0.0, 0.0), axis=(0, 1, 0))
    xml = to_mjcf(m)
    mjm = mujoco.MjModel.from_xml_string(xml)
    bid = mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_BODY, INJECT)
    assert bid == 1
    assert mujoco.mj_id2name(mjm, mujoco.mjtObj.mjOBJ_BODY, bid) == INJECT
    assert mjm.body_gravcomp[bid] == 0.0          # the injection would have set it to 1


def test_hostile_names_survive_mujoco_parser(hostile):
    cm, mjm, smap, xml = hostile
    model = cm.model
    bodies = _names(mjm, mujoco.mjtObj.mjOBJ_BODY, mjm.nbody)
    assert set(b.name for b in model.bodies) <= set(bodies)
    joints = _names(mjm, mujoco.mjtObj.mjOBJ_JOINT, mjm.njnt)
    assert {JOINT, JOINT2, "ball '<&>\""} <= set(joints)     # tree joints carry the sioc names
    assert _names(mjm, mujoco.mjtObj.mjOBJ_ACTUATOR, mjm.nu) == [ACT, ACT2]
    eqs = _names(mjm, mujoco.mjtObj.mjOBJ_EQUALITY, mjm.neq)
    assert eqs == ['eq_close "x" <&>_0', 'eq_close "x" <&>_1']      # the loop-closing revolute
    sites = _names(mjm, mujoco.mjtObj.mjOBJ_SITE, mjm.nsite)
    assert f"act_{ACT2}" in sites and f"act_{ACT2}_ref" in sites
    assert bytes(mjm.names).split(b"\0")[0].decode() == model.name      # the model name comes first
    assert np.all(mjm.body_gravcomp == 0.0)
    # the actuators drive the right transmissions: the hinge, and a site pair
    assert mjm.actuator_trntype[0] == mujoco.mjtTrn.mjTRN_JOINT
    assert mujoco.mj_id2name(mjm, mujoco.mjtObj.mjOBJ_JOINT, mjm.actuator_trnid[0, 0]) == JOINT
    assert mjm.actuator_trntype[1] == mujoco.mjtTrn.mjTRN_SITE


def test_hostile_names_state_map_is_exact(hostile):
    cm, mjm, smap, _ = hostile
    d = mujoco.MjData(mjm)
    rng = np.random.default_rng(7)
    q, qd = random_model_state(cm, rng, scale=0.05, qdot_scale=0.5)
    smap.set_state(d, q, qd, 0.0)
    q2, qd2 = smap.sioc_state(d, q)
    assert np.abs(q2 - q).max() < 1e-10 and np.abs(qd2 - qd).max() < 1e-10
    assert smap.equality_violation(d) < 1e-9
