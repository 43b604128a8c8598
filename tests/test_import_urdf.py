"""sioc.load_urdf on the robots of ``example-robot-data`` against Pinocchio and MuJoCo.

At 30 random states per robot the DAE of the loaded model gives the same joint-space
accelerations as Pinocchio's ABA, the same inverse-dynamics torques as its RNEA and the
same gravity torques, to 1e-9 relative (see ``_pin_reference`` for the state map, built
from Pinocchio's kinematics only); MuJoCo loading the same URDF (meshes stripped)
agrees on the accelerations.
"""
from __future__ import annotations

import importlib.metadata
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")
mujoco = pytest.importorskip("mujoco")

from _mj_reference import MjReference, disable_extras  # noqa: E402
from _pin_reference import PinReference, rel_err  # noqa: E402
from sioc import ModelFileError, load_urdf  # noqa: E402
from sioc.compiled import compile_model  # noqa: E402
from sioc.errors import ModelError  # noqa: E402

N_STATES = 30
TOL = 1e-9


def _robots_dir():
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed")
    return dist.locate_file("cmeel.prefix/share/example-robot-data/robots")


ROBOTS = {
    "double_pendulum": "double_pendulum_description/urdf/double_pendulum.urdf",
    "double_pendulum_continuous": "double_pendulum_description/urdf/double_pendulum_continuous.urdf",
    "ur5": "ur_description/urdf/ur5_robot.urdf",
    "panda": "panda_description/urdf/panda.urdf",
    "so100": "so_arm_description/urdf/so100.urdf",
}
FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]

# (robot, load_urdf options, PinReference options)
CASES = {
    "double_pendulum": ("double_pendulum", {}, {}),
    "double_pendulum_continuous": ("double_pendulum_continuous", {}, {}),
    "ur5": ("ur5", {}, {}),
    "panda_hand_merged": ("panda", {"locked_joints": FINGERS}, {"locked": FINGERS}),
    "panda_hand_fixed": ("panda", {"locked_joints": FINGERS, "merge_fixed": False}, {"locked": FINGERS}),
    "panda_mimic_fingers": ("panda", {}, {"mimic": True}),
    "panda_hand_open": ("panda", {"locked_joints": {"panda_finger_joint1": 0.03}},
                        {"locked": {"panda_finger_joint1": 0.03, "panda_finger_joint2": 0.03}}),
    "so100": ("so100", {}, {}),
}


def path_of(robot):
    return _robots_dir() / ROBOTS[robot]


_cache = {}


def loaded(case):
    if case not in _cache:
        robot, kw, pkw = CASES[case]
        m = load_urdf(path_of(robot), **kw)
        cm = compile_model(m)
        _cache[case] = (m, cm, PinReference(m, cm, path_of(robot), **pkw))
    return _cache[case]


def _pin_forward(ref, q, v, tau, mimic):
    if not mimic:
        return pin.aba(ref.model, ref.data, q, v, tau)
    # Pinocchio's ABA does not take mimic joints; CRBA and the bias forces do
    M = pin.crba(ref.model, ref.data, q)
    M = np.triu(M) + np.triu(M, 1).T
    return np.linalg.solve(M, tau - pin.nonLinearEffects(ref.model, ref.data, q, v))


@pytest.mark.parametrize("case", list(CASES))
def test_dynamics_match_pinocchio(case):
    m, cm, ref = loaded(case)
    mimic = CASES[case][2].get("mimic", False)
    assert ref.model.nv == m.m == cm.sizes.dof, (ref.model.nv, m.m, cm.sizes.dof)
    rng = np.random.default_rng(list(CASES).index(case))
    worst = {"aba": 0.0, "rnea": 0.0, "gravity": 0.0, "phi": 0.0}
    for _ in range(N_STATES):
        q, v = ref.random_state(rng)
        u = rng.normal(0.0, 5.0, m.m)
        vdot = rng.normal(0.0, 3.0, ref.model.nv)
        a_sioc, (Q, QD) = ref.sioc_joint_accelerations(q, v, u)
        phi = np.abs(np.array(cm.constraints(Q, 0.0))).max()
        phiv = np.abs(np.array(cm.constraint_jacobian(Q, 0.0)) @ QD).max()
        worst["phi"] = max(worst["phi"], phi, phiv)
        worst["aba"] = max(worst["aba"], rel_err(a_sioc, _pin_forward(ref, q, v, ref.torques(u), mimic)))
        tau = pin.rnea(ref.model, ref.data, q, v, vdot)
        worst["rnea"] = max(worst["rnea"], rel_err(ref.sioc_inverse_dynamics(q, v, vdot), tau[ref.act_v]))
        g = pin.computeGeneralizedGravity(ref.model, ref.data, q)
        worst["gravity"] = max(worst["gravity"],
                               rel_err(ref.sioc_inverse_dynamics(q, 0 * v, 0 * vdot), g[ref.act_v]))
    assert worst["phi"] < 1e-12, f"{case}: Pinocchio's states violate the sioc constraints: {worst}"
    for k in ("aba", "rnea", "gravity"):
        assert worst[k] < TOL, f"{case}: {k} relative error {worst[k]:.2e} (all: {worst})"


def test_floating_base_matches_pinocchio_free_flyer():
    path = path_of("ur5")
    m = load_urdf(path, floating_base=True)
    cm = compile_model(m)
    assert len(m.bodies) == 7 and m.m == 6 and cm.sizes.dof == 12
    ref = PinReference(m, cm, path, floating=True)
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(N_STATES):
        q, v = ref.random_state(rng)
        u = rng.normal(0.0, 5.0, m.m)
        a_sioc, _ = ref.sioc_joint_accelerations(q, v, u)
        worst = max(worst, rel_err(a_sioc, pin.aba(ref.model, ref.data, q, v, ref.torques(u))))
    assert worst < TOL, f"free-flying UR5: ABA relative error {worst:.2e}"


def _stripped(path, tmp_path):
    """The URDF without visual / collision elements (MuJoCo would load their meshes)."""
    tree = ET.parse(path)
    for link in tree.getroot().findall("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
    out = tmp_path / path.name
    tree.write(out)
    return out


@pytest.mark.parametrize("robot", ["double_pendulum", "ur5", "so100"])
def test_accelerations_match_mujoco_loading_the_same_urdf(robot, tmp_path):
    path = _stripped(path_of(robot), tmp_path)
    mjm = disable_extras(mujoco.MjModel.from_xml_path(str(path)))
    m = load_urdf(path)
    cm = compile_model(m)
    ref = MjReference(m, cm, mjm)
    inv = {v: k for k, v in m.joint_names.items()}
    act = [int(mjm.jnt_dofadr[mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_JOINT, inv[a.joint])])
           for a in m.actuators]
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(N_STATES):
        qpos, qvel = ref.random_state(rng)
        u = rng.normal(0.0, 3.0, m.m)
        f = np.zeros(mjm.nv)
        f[act] = u
        a_sioc, _ = ref.sioc_qacc(qpos, qvel, u)
        worst = max(worst, rel_err(a_sioc, ref.qacc(qpos, qvel, qfrc=f)))
    assert worst < TOL, f"{robot}: sioc vs MuJoCo accelerations, relative error {worst:.2e}"


def test_panda_accelerations_match_mujoco_on_the_exported_mjcf():
    """The Panda's mimic fingers are a soft equality in MuJoCo; with the fingers locked its
    MJCF export (an open chain: no constraint rows in MuJoCo) agrees to round-off."""
    from sioc.plants import build_mujoco
    m, cm, _ = loaded("panda_hand_merged")
    mjm, smap, _ = build_mujoco(cm, visual=False)
    ref = MjReference(m, cm, disable_extras(mjm), centroid_frames=True)
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(N_STATES):
        qpos, qvel = ref.random_state(rng)
        u = rng.normal(0.0, 3.0, m.m)
        a_sioc, _ = ref.sioc_qacc(qpos, qvel, u)
        worst = max(worst, rel_err(a_sioc, ref.qacc(qpos, qvel, ctrl=u)))
    assert worst < TOL, f"Panda: sioc vs MuJoCo (export) accelerations, relative error {worst:.2e}"


# ------------------------------------------------------------------ model data
def test_frames_name_every_link_and_follow_pinocchio():
    _, _, ref = loaded("ur5")
    m = load_urdf(path_of("ur5"))                            # its own copy: outputs are added
    names = {ln.get("name") for ln in ET.parse(path_of("ur5")).getroot().findall("link")}
    assert set(m.frames) == names
    assert m.frames["world"].body is None and m.frames["base_link"].body is None
    assert m.frames["tool0"].body == "wrist_3_link"          # merged through ee_fixed_joint
    outs = {ln: m.frames[ln].point_output(f"p_{ln}") for ln in ("tool0", "ee_link", "forearm_link")}
    for o in outs.values():
        m.add_output(o)
    cm2 = compile_model(m)
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(10):
        q, v = ref.random_state(rng)
        Q, _, _, _ = ref.dae_state(q, v)
        y = np.array(cm2.output(Q)).ravel()
        pin.framesForwardKinematics(ref.model, ref.data, q)
        want = np.concatenate([ref.data.oMf[ref.model.getFrameId(ln)].translation for ln in outs])
        worst = max(worst, np.abs(y - want).max())
    assert worst < 1e-13, f"frame origins vs Pinocchio: {worst:.2e} m"
    with pytest.raises(ModelError, match="ground"):
        m.frames["world"].point_output()


def test_limits_and_bounds_from_the_file():
    m, _, _ = loaded("ur5")
    root = ET.parse(path_of("ur5")).getroot()
    eff = {j.get("name"): float(j.find("limit").get("effort")) for j in root.findall("joint")
           if j.get("type") != "fixed"}
    lo, hi = m.input_bounds
    assert [a.joint for a in m.actuators] == list(eff)
    assert np.array_equal(hi, list(eff.values())) and np.array_equal(lo, -hi)
    lim = m.joint_limits["shoulder_pan_joint"]
    ref = root.find("joint[@name='shoulder_pan_joint']/limit")
    assert (lim.lower, lim.upper, lim.velocity) == (float(ref.get("lower")), float(ref.get("upper")),
                                                   float(ref.get("velocity")))
    # the double pendulum gives effort = 0 and lower = upper = 0: "no limit"
    dp = load_urdf(path_of("double_pendulum"))
    assert np.all(np.isinf(dp.input_bounds[1])) and math.isinf(dp.joint_limits["joint1"].upper)
    assert dp.joint_limits["joint1"].damping == 0.05


def test_mimic_is_a_coupling_constraint():
    m, cm, _ = loaded("panda_mimic_fingers")
    assert [c.name for c in m.constraints] == ["panda_finger_joint2_mimic"]
    assert "panda_finger_joint2_motor" not in [a.name for a in m.actuators]
    assert m.m == 8 and cm.sizes.dof == 8                   # 9 joints, one coupled


def test_damping_option_adds_joint_damping():
    m = load_urdf(path_of("double_pendulum"), damping=True)
    assert [(d.joint, d.coefficient) for d in m.dampings] == [("joint1", 0.05), ("joint2", 0.05)]


# ------------------------------------------------------------------ bad input
LINK = '<link name="{0}"><inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>'
JOINT = '<joint name="{0}" type="{1}"><parent link="{2}"/><child link="{3}"/><axis xyz="{4}"/></joint>'


def _urdf(tmp_path, body):
    p = tmp_path / "robot.urdf"
    p.write_text(f'<?xml version="1.0"?>\n<robot name="r">{body}</robot>\n')
    return p


@pytest.mark.parametrize("body, match", [
    (LINK.format("a") + LINK.format("b") + JOINT.format("j", "screw", "a", "b", "0 0 1"),
     r"joint 'j' has unknown type 'screw'"),
    (LINK.format("a") + LINK.format("b") + JOINT.format("j", "planar", "a", "b", "0 0 1"),
     r"joint 'j' has type 'planar'"),
    (LINK.format("a") + LINK.format("b") + LINK.format("c") + JOINT.format("j", "floating", "a", "b", "0 0 1")
     + '<joint name="m" type="revolute"><parent link="b"/><child link="c"/><axis xyz="0 0 1"/>'
       '<mimic joint="j"/></joint>',
     r"joint 'm' mimics 'j', which is not a movable joint"),
    (LINK.format("a") + '<link name="b"/>' + JOINT.format("j", "revolute", "a", "b", "0 0 1"),
     r"link 'b' has no inertia .* moved by joint 'j'"),
    (LINK.format("a") + LINK.format("b") + JOINT.format("j", "revolute", "a", "b", "0 0 0"),
     r"joint 'j' has a zero or invalid axis"),
    (LINK.format("a") + LINK.format("b") + LINK.format("c") + JOINT.format("j1", "revolute", "a", "c", "0 0 1")
     + JOINT.format("j2", "revolute", "b", "c", "0 0 1"),
     r"do not form a tree: link 'c' is the child of joints 'j1' and 'j2'"),
    (LINK.format("a") + LINK.format("b") + LINK.format("c") + JOINT.format("j1", "revolute", "a", "b", "0 0 1"),
     r"do not form a tree: 2 root links"),
    (LINK.format("a") + LINK.format("b") + JOINT.format("j1", "revolute", "a", "b", "0 0 1")
     + JOINT.format("j2", "revolute", "b", "a", "0 0 1"),
     r"do not form a tree"),
    (LINK.format("a") + JOINT.format("j", "revolute", "a", "ghost", "0 0 1"),
     r"joint 'j': child link 'ghost' does not exist"),
])
def test_bad_urdf_is_a_model_file_error(tmp_path, body, match):
    with pytest.raises(ModelFileError, match=match):
        load_urdf(_urdf(tmp_path, body))


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ModelFileError, match="does not exist"):
        load_urdf(tmp_path / "nope.urdf")
    p = tmp_path / "broken.urdf"
    p.write_text('<robot name="r"><link name="a">')
    with pytest.raises(ModelFileError, match="not well-formed XML"):
        load_urdf(p)
    p.write_text('<mujoco/>')
    with pytest.raises(ModelFileError, match="not <robot>"):
        load_urdf(p)


def test_floating_base_without_mass_is_an_error(tmp_path):
    p = _urdf(tmp_path, '<link name="a"/>' + LINK.format("b") + JOINT.format("j", "revolute", "a", "b", "0 0 1"))
    assert len(load_urdf(p).bodies) == 1                     # fixed base: 'a' is the ground
    with pytest.raises(ModelFileError, match="link 'a' has no inertia .* floating base"):
        load_urdf(p, floating_base=True)


def test_floating_joint_makes_a_free_body(tmp_path):
    """A URDF ``floating`` joint: the child is a free body (Pinocchio: a free-flyer joint)."""
    body = (LINK.format("a") + LINK.format("b") + LINK.format("c")
            + '<joint name="f" type="floating"><parent link="a"/><child link="b"/><origin xyz="0 0 1"/></joint>'
            + '<joint name="r" type="revolute"><parent link="b"/><child link="c"/><origin xyz="0.3 0 0" rpy="0.1 0.2 0.3"/>'
              '<axis xyz="0 1 0"/><limit effort="7" velocity="1" lower="-1" upper="1"/></joint>')
    p = _urdf(tmp_path, body)
    m = load_urdf(p)
    cm = compile_model(m)
    assert [b.name for b in m.bodies] == ["b", "c"] and [j.name for j in m.joints] == ["r"]
    assert [a.name for a in m.actuators] == ["r_motor"] and cm.sizes.dof == 7
    ref = PinReference(m, cm, p)
    assert ref.model.nv == 7
    rng = np.random.default_rng(8)
    worst = 0.0
    for _ in range(N_STATES):
        q, v = ref.random_state(rng)
        u = rng.normal(0.0, 2.0, 1)
        a, _ = ref.sioc_joint_accelerations(q, v, u)
        worst = max(worst, rel_err(a, pin.aba(ref.model, ref.data, q, v, ref.torques(u))))
    assert worst < TOL, f"floating joint: ABA relative error {worst:.2e}"
