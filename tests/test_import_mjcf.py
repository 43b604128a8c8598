"""sioc.load_mjcf: MuJoCo-compiled MJCF files as sioc models.

* An open chain with every supported element (tests/data/chain.xml) has MuJoCo's own
  accelerations (mj_forward is exact for open chains) at random states.
* Round trip: loading what ``sioc.plants.to_mjcf`` wrote reproduces M, the forces and the
  constraints of the serial arm and the delta robot at random consistent states to 1e-12.
* Closed chains written as MJCF with ``connect`` (a four-bar, a planar five-bar) have, at
  rest, the accelerations of a hard-constraint KKT solve on MuJoCo's own M, bias forces
  and equality Jacobian; ``weld`` reproduces a rigidly nested body.
* Bad files are ModelFileErrors naming the element; tendons and contacts are warned about.
"""
from __future__ import annotations

import pathlib
import warnings

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from _mj_reference import MjReference  # noqa: E402
from _pin_reference import rel_err  # noqa: E402
from sioc import ModelFileError, StepOptions, compile_model, load_mjcf, simulate  # noqa: E402
from sioc.compiled import consistent_initial_state, project_positions, project_velocities  # noqa: E402
from sioc.model import quaternion as quat  # noqa: E402
from sioc.plants import to_mjcf  # noqa: E402
from sioc.robots import delta_robot, serial_arm  # noqa: E402

DATA = pathlib.Path(__file__).parent / "data"
N_STATES = 30


def _load(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")                 # the fixtures ignore nothing
        return load_mjcf(DATA / name)


# ------------------------------------------------------------------ open chain vs MuJoCo
def test_chain_structure():
    m = _load("chain.xml")
    assert [b.name for b in m.bodies] == ["link1", "link2", "link3", "link4", "floater"]
    assert [(j.name, j.kind) for j in m.joints] == [("h1", "revolute"), ("s2", "prismatic"),
                                                    ("b3", "spherical"), ("u4_1", "universal")]
    assert m.frames["tip"].body == "link2" and m.frames["base"].body is None
    assert m.body("link2").mass == pytest.approx(1.5)          # 1.2 + the welded tip's 0.3
    # motors: u = |gear| ctrl; bounds from ctrlrange, and forcerange * |gear| for m2
    assert np.array_equal(m.ctrl_scale, [2.0, 3.0])
    assert np.array_equal(m.input_bounds[0], [-2.0, -6.0]) and np.array_equal(m.input_bounds[1], [2.0, 6.0])
    cm = compile_model(m)
    assert cm.sizes.dof == 1 + 1 + 3 + 2 + 6


def test_fullinertia_and_rotated_principal_frame():
    m = _load("chain.xml")
    mjm = mujoco.MjModel.from_xml_path(str(DATA / "chain.xml"))
    d = mujoco.MjData(mjm)
    mujoco.mj_kinematics(mjm, d)
    full = np.array([[0.05, 0.001, -0.002], [0.001, 0.04, 0.003], [-0.002, 0.003, 0.03]])
    b = mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_BODY, "link1")
    assert np.abs(m.body("link1").inertia - full).max() < 1e-15    # fullinertia is in the body frame
    assert np.abs(m.body("link1").position - d.xipos[b]).max() < 1e-15
    # diaginertia in a principal frame rotated by euler="30 10 -20" (degrees, xyz)
    two = m.body("floater")
    assert np.abs(two.inertia - [[0.02, 0.001, 0.002], [0.001, 0.03, -0.001], [0.002, -0.001, 0.025]]).max() < 1e-15
    assert np.allclose(two.euler_parameters, np.array([0.8, 0.2, 0.4, 0.4]) / np.linalg.norm([0.8, 0.2, 0.4, 0.4]),
                       atol=1e-15)


def test_chain_accelerations_match_mujoco():
    m = _load("chain.xml")
    cm = compile_model(m)
    mjm = mujoco.MjModel.from_xml_path(str(DATA / "chain.xml"))
    ref = MjReference(m, cm, mjm)
    rng = np.random.default_rng(0)
    worst = phi = 0.0
    for _ in range(N_STATES):
        qpos, qvel = ref.random_state(rng)
        ctrl = rng.uniform(-1.0, 1.0, mjm.nu)                   # inside ctrlrange / forcerange
        a_sioc, (Q, QD, *_rest) = ref.sioc_qacc(qpos, qvel, ctrl * m.ctrl_scale)
        phi = max(phi, np.abs(np.array(cm.constraints(Q, 0.0))).max())
        worst = max(worst, rel_err(a_sioc, ref.qacc(qpos, qvel, ctrl=ctrl)))
    assert phi < 1e-12, f"MuJoCo's states violate the sioc constraints by {phi:.2e}"
    assert worst < 1e-9, f"sioc vs MuJoCo accelerations: relative error {worst:.2e}"


# ------------------------------------------------------------------ round trip
def _random_consistent_states(cm, rng, n, spread, walk=5):
    """n consistent (q, qdot): a random walk on the constraint manifold from q0 (steps of
    ``spread`` in the tangent space, each projected back), velocities projected."""
    q = project_positions(cm, cm.model.q0())
    for _ in range(n):
        for _ in range(walk):
            N, _ = _null_space(np.array(cm.constraint_jacobian(q, 0.0)))
            q = project_positions(cm, q + N @ rng.normal(0.0, spread, N.shape[1]))
        yield q.copy(), project_velocities(cm, q, rng.normal(0.0, 1.0, q.size))


def _null_space(J, tol=1e-9):
    _, s, Vt = np.linalg.svd(J)
    rank = int(np.sum(s > tol * s.max()))
    return Vt[rank:].T, rank


@pytest.mark.parametrize("robot", ["serial_arm", "serial_arm_absolute", "delta", "delta_paper"])
def test_round_trip_reproduces_the_model(robot, tmp_path):
    """(serial_arm_absolute: BodyTorque inputs, written as site-transmission motors.)"""
    # delta: the translational variant (its platform orientation lock is exported as three
    # orthogonal slides); delta_paper: spherical joints at both bar ends
    m0 = {"serial_arm": serial_arm, "delta": delta_robot, "delta_paper": lambda: delta_robot(variant="paper"),
          "serial_arm_absolute": lambda: serial_arm(actuation="absolute")}[robot]()
    cm0 = compile_model(m0)
    path = tmp_path / f"{robot}.xml"
    path.write_text(to_mjcf(cm0))
    m1 = load_mjcf(path)
    cm1 = compile_model(m1)
    assert sorted(b.name for b in m1.bodies) == sorted(b.name for b in m0.bodies)
    assert [(a.name, type(a)) for a in m1.actuators] == [(a.name, type(a)) for a in m0.actuators]
    assert np.array_equal(m1.gravity, m0.gravity)
    assert cm1.sizes.dof == cm0.sizes.dof
    perm = np.concatenate([np.arange(7 * m0.body_index(b.name), 7 * m0.body_index(b.name) + 7)
                           for b in m1.bodies])
    rng = np.random.default_rng(1)
    worst = dict.fromkeys(["M", "A", "U_q", "Q", "phi", "tangent"], 0.0)
    for q, qd in _random_consistent_states(cm0, rng, N_STATES, 0.1):
        q1, qd1 = q[perm], qd[perm]
        M0 = np.array(cm0.mass_matrix(q))[np.ix_(perm, perm)]
        worst["M"] = max(worst["M"], rel_err(np.array(cm1.mass_matrix(q1)), M0))
        worst["A"] = max(worst["A"], rel_err(np.array(cm1.input_matrix(q1)), np.array(cm0.input_matrix(q))[perm]))
        worst["U_q"] = max(worst["U_q"], rel_err(np.array(cm1.potential_gradient(q1)),
                                                 np.array(cm0.potential_gradient(q))[perm]))
        F0 = np.array(cm0.velocity_terms(q, qd, 0.0, np.zeros(0))[0]).ravel()[perm]
        F1 = np.array(cm1.velocity_terms(q1, qd1, 0.0, np.zeros(0))[0]).ravel()
        worst["Q"] = max(worst["Q"], rel_err(F1, F0))
        # the same constraint manifold: Phi_1 = 0 there, and the same tangent space
        worst["phi"] = max(worst["phi"], np.abs(np.array(cm1.constraints(q1, 0.0))).max())
        N0, r0 = _null_space(np.array(cm0.constraint_jacobian(q, 0.0))[:, perm])
        J1 = np.array(cm1.constraint_jacobian(q1, 0.0))
        _, r1 = _null_space(J1)
        assert r0 == r1
        worst["tangent"] = max(worst["tangent"], np.abs(J1 @ N0).max())
    for k, v in worst.items():
        assert v < 1e-12, f"{robot}: round trip {k} differs by {v:.2e} (all: {worst})"


# ------------------------------------------------------------------ closed chains
def _hinge_qpos(mjm, m, q):
    """MuJoCo qpos of a hinge mechanism at sioc coordinates q (angles of the relative rotations)."""
    d = mujoco.MjData(mjm)
    mujoco.mj_kinematics(mjm, d)
    R0 = {b: d.xmat[b].reshape(3, 3).copy() for b in range(mjm.nbody)}

    def R(b):
        if b == 0:
            return np.eye(3)
        k = m.body_index(mjm.body(b).name)
        return quat.rotation_matrix(q[7 * k + 3:7 * k + 7])
    qpos = mjm.qpos0.copy()
    for j in range(mjm.njnt):
        assert mjm.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
        c = int(mjm.jnt_bodyid[j])
        p = int(mjm.body_parentid[c])
        Rrel = (R0[p].T @ R0[c]).T @ (R(p).T @ R(c))
        a = mjm.jnt_axis[j] / np.linalg.norm(mjm.jnt_axis[j])
        s = a @ np.array([Rrel[2, 1] - Rrel[1, 2], Rrel[0, 2] - Rrel[2, 0], Rrel[1, 0] - Rrel[0, 1]]) / 2
        qpos[mjm.jnt_qposadr[j]] += np.arctan2(s, (np.trace(Rrel) - 1) / 2)
    return qpos


def _sioc_qdd_min_norm(cm, q, qd, u):
    """The DAE accelerations by a least-squares KKT solve (unique qdd with redundant rows)."""
    n = cm.sizes.n
    F, gamma = cm.velocity_terms(q, qd, 0.0, np.zeros(0))
    M = np.array(cm.mass_matrix(q))
    J = np.array(cm.constraint_jacobian(q, 0.0))
    K = np.block([[M, J.T], [J, np.zeros((J.shape[0], J.shape[0]))]])
    rhs = np.concatenate([np.array(F).ravel() + np.array(cm.input_matrix(q)) @ u, np.array(gamma).ravel()])
    return np.linalg.lstsq(K, rhs, rcond=None)[0][:n]


@pytest.mark.parametrize("name, dof", [("fourbar.xml", 1), ("fivebar.xml", 2)])
def test_closed_chain_matches_mujoco_hard_constraints_at_rest(name, dof):
    m = _load(name)
    assert len(m.constraints) == 0 and [j.kind for j in m.joints].count("spherical") == 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                # redundant rows of a planar loop in 3-D
        cm = compile_model(m)
    assert cm.sizes.dof == dof
    mjm = mujoco.MjModel.from_xml_path(str(DATA / name))
    ref = MjReference(m, cm, mjm)
    d = mujoco.MjData(mjm)
    rng = np.random.default_rng(2)
    worst = closure = 0.0
    for q, _ in _random_consistent_states(cm, rng, N_STATES, 0.2):
        qpos = _hinge_qpos(mjm, m, q)
        u = rng.uniform(-3.0, 3.0, m.m)
        d.qpos[:] = qpos
        d.qvel[:] = 0.0
        d.ctrl[:] = u / m.ctrl_scale
        mujoco.mj_forward(mjm, d)
        Q, _, T, _ = ref.dae_state(qpos, np.zeros(mjm.nv))
        for b in range(len(m.bodies)):                 # e and -e are the same orientation
            e, e_mj = q[7 * b + 3:7 * b + 7], Q[7 * b + 3:7 * b + 7]
            closure = max(closure, np.abs(Q[7 * b:7 * b + 3] - q[7 * b:7 * b + 3]).max(),
                          min(np.abs(e - e_mj).max(), np.abs(e + e_mj).max()))
        Mf = np.zeros((mjm.nv, mjm.nv))
        col = np.zeros(mjm.nv)
        for k in range(mjm.nv):                        # M column by column (no layout assumptions)
            mujoco.mj_mulM(mjm, d, col, np.eye(mjm.nv)[k])
            Mf[:, k] = col
        J = d.efc_J.reshape(-1, mjm.nv)
        K = np.block([[Mf, J.T], [J, np.zeros((J.shape[0], J.shape[0]))]])
        rhs = np.concatenate([d.qfrc_actuator - d.qfrc_bias, np.zeros(J.shape[0])])
        qacc_hard = np.linalg.lstsq(K, rhs, rcond=None)[0][:mjm.nv]
        qdd = _sioc_qdd_min_norm(cm, Q, np.zeros(q.size), u)
        a_sioc = np.linalg.lstsq(T, qdd, rcond=None)[0]
        worst = max(worst, rel_err(a_sioc, qacc_hard))
    assert closure < 1e-12, f"{name}: sioc state and MuJoCo's kinematics differ by {closure:.2e}"
    assert worst < 1e-9, f"{name}: sioc vs MuJoCo hard-constraint accelerations: {worst:.2e}"


@pytest.mark.parametrize("name", ["fourbar.xml", pytest.param("fivebar.xml", marks=pytest.mark.slow)])  # ~15 s
def test_closed_chain_simulates(name):
    """Brief symplectic simulation of the loaded closed chain under constant motor torque.

    The planar loops have one redundant constraint row in 3-D; where the compiler keeps it,
    compile_model eliminates it (pivoted QR at q0), so the KKT matrix stays regular."""
    m = _load(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cm = compile_model(m)
    assert cm.full_constraint_count - cm.sizes.s >= 1, f"{name}: no redundant row was dropped"
    st = consistent_initial_state(cm)
    res = simulate(cm, 0.02, options=StepOptions(eta=1e-3), initial_state=st,
                   inputs=lambda t: 0.5 * np.ones(cm.sizes.m), raise_on_failure=True)
    assert res.phi_max.max() < 1e-10
    moved = np.abs(res.q[-1] - res.q[0]).max()
    assert moved > 1e-4, f"{name}: the mechanism did not move ({moved:.2e})"


def test_weld_reproduces_a_nested_body(tmp_path):
    """A free body welded by <weld> to a pendulum moves as if nested in it (rigid composite)."""
    body = ('<body name="pend" pos="0 0 1"><joint name="h" type="hinge" axis="0 1 0"/>'
            '<inertial pos="0.3 0 0" mass="1" diaginertia="0.01 0.02 0.03"/>{inner}</body>')
    child = ('<inertial pos="0.05 0.01 -0.02" mass="0.5" fullinertia="0.004 0.005 0.006 0.0001 0.0002 0.0003"/>')
    inner = '<body name="w" pos="0.5 0 0.1" euler="0.2 0.3 0.4">' + child + '</body>'
    nested = f'<mujoco><worldbody>{body.format(inner=inner)}</worldbody></mujoco>'
    welded = (f'<mujoco><worldbody>{body.format(inner="")}'
              f'<body name="w" pos="0.5 0 1.1" euler="0.2 0.3 0.4"><freejoint/>{child}</body></worldbody>'
              '<equality><weld name="glue" body1="pend" body2="w"/></equality></mujoco>')
    sites = (f'<mujoco><worldbody><body name="pend" pos="0 0 1"><joint name="h" type="hinge" axis="0 1 0"/>'
             '<inertial pos="0.3 0 0" mass="1" diaginertia="0.01 0.02 0.03"/>'
             '<site name="s1" pos="0.5 0 0.1" euler="0.2 0.3 0.4"/></body>'
             f'<body name="w" pos="0.5 0 1.1" euler="0.2 0.3 0.4"><freejoint/>{child}<site name="s2"/></body>'
             '</worldbody><equality><weld name="glue" site1="s1" site2="s2"/></equality></mujoco>')
    models = {}
    for key, xml in (("nested", nested), ("welded", welded), ("sites", sites)):
        p = tmp_path / f"{key}.xml"
        p.write_text(xml)
        mdl = load_mjcf(p)
        models[key] = (mdl, compile_model(mdl))
        if key == "nested":
            mjm = mujoco.MjModel.from_xml_path(str(p))
    assert [j.kind for j in models["welded"][0].joints] == ["revolute", "fixed"]
    assert [j.kind for j in models["sites"][0].joints] == ["revolute", "fixed"]
    assert len(models["nested"][0].bodies) == 1
    # every model's state from the nested MuJoCo model's kinematics (bodies 'pend' and 'w')
    refs = {k: MjReference(mdl, c, mjm) for k, (mdl, c) in models.items()}
    rng = np.random.default_rng(4)
    worst = phi = 0.0
    for _ in range(N_STATES):
        qpos, qvel = rng.uniform(-np.pi, np.pi, 1), rng.normal(0.0, 2.0, 1)
        want = refs["nested"].qacc(qpos, qvel)
        for key, ref in refs.items():
            a, (Q, QD, *_r) = ref.sioc_qacc(qpos, qvel, np.zeros(0))
            phi = max(phi, np.abs(np.array(ref.cm.constraints(Q, 0.0))).max())
            worst = max(worst, rel_err(a, want))
    assert phi < 1e-12, f"the nested body's pose violates the weld by {phi:.2e}"
    assert worst < 1e-9, f"welded / nested / MuJoCo pendulum accelerations differ by {worst:.2e}"


# ------------------------------------------------------------------ bad input and warnings
def _mjcf(tmp_path, text):
    p = tmp_path / "m.xml"
    p.write_text(text)
    return p


ARM = ('<body name="a" pos="0 0 0"><joint name="j" type="hinge" axis="0 0 1"/>'
       '<inertial pos="0.1 0 0" mass="1" diaginertia="0.1 0.1 0.1"/></body>')


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ModelFileError, match="does not exist"):
        load_mjcf(tmp_path / "nope.xml")
    with pytest.raises(ModelFileError, match="MuJoCo could not compile .*m.xml"):
        load_mjcf(_mjcf(tmp_path, "<mujoco><worldbody><body>"))


@pytest.mark.parametrize("text, match", [
    (f'<mujoco><worldbody>{ARM.replace("hinge", "screw")}</worldbody></mujoco>', "could not compile.*screw"),
    (f'<mujoco><worldbody>{ARM.replace("0 0 1", "0 0 0")}</worldbody></mujoco>', "could not compile.*axis"),
    ('<mujoco><worldbody><body name="a"><joint type="hinge"/></body></worldbody></mujoco>',
     "could not compile.*mass"),
    ('<mujoco><worldbody><body name="a"><joint name="x" type="hinge" axis="1 0 0"/><joint name="y" type="hinge" axis="0 1 0"/>'
     '<joint name="z" type="hinge" axis="0 0 1"/><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/></body>'
     '</worldbody></mujoco>', r"body 'a' has 3 joints \(x, y, z\)"),
    (f'<mujoco><worldbody>{ARM}</worldbody><actuator><position name="p" joint="j"/></actuator></mujoco>',
     "actuator 'p' is not a motor"),
    ('<mujoco><worldbody>' + ARM.replace("</body>", '<site name="s"/></body>') + '</worldbody>'
     '<actuator><motor name="p" site="s" gear="0 0 0 0 0 1"/></actuator></mujoco>',
     "actuator 'p': a site transmission is loaded only as a pure torque .* with a refsite"),
    (f'<mujoco><worldbody><body name="a"><freejoint name="f"/><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>'
     '</body></worldbody><actuator><motor name="p" joint="f"/></actuator></mujoco>',
     "actuator 'p' drives mjJNT_FREE joint 'f'"),
])
def test_bad_mjcf_is_a_model_file_error(tmp_path, text, match):
    with pytest.raises(ModelFileError, match=match):
        load_mjcf(_mjcf(tmp_path, text))


TENDON_ARM = ('<body name="a" pos="0 0 0"><joint name="j" type="hinge" axis="0 0 1"/>'
              '<geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" mass="1"/>'
              '<site name="s_a" pos="0.3 0 0"/></body><site name="s_w" pos="0 0.3 0"/>')
TENDON = '<tendon><spatial name="cable"><site site="s_a"/><site site="s_w"/></spatial></tendon>'


def test_tendons_and_contacts_are_ignored_with_a_warning(tmp_path):
    p = _mjcf(tmp_path, f'<mujoco><worldbody>{TENDON_ARM}</worldbody>{TENDON}</mujoco>')
    with pytest.warns(UserWarning, match=r"ignored: tendons cable; contacts of geoms geom0"):
        m = load_mjcf(p)
    assert [j.name for j in m.joints] == ["j"]


def test_tendon_driving_an_actuator_is_an_error(tmp_path):
    p = _mjcf(tmp_path, f'<mujoco><option><flag contact="disable"/></option><worldbody>{TENDON_ARM}</worldbody>'
                        f'{TENDON}<actuator><motor name="pull" tendon="cable"/></actuator></mujoco>')
    with pytest.raises(ModelFileError, match="actuator 'pull' drives tendon 'cable'"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            load_mjcf(p)


def test_joint_equality_is_a_polynomial_coupling(tmp_path):
    """<equality><joint> (y - y0 = c0 + c1 x + c2 x^2, x = joint2 - x0) as a CustomConstraint:
    its residual at MuJoCo's own kinematics is exactly the polynomial's."""
    xml = ('<mujoco><worldbody><body name="a"><joint name="ja" type="hinge" axis="0 1 0" ref="0.3"/>'
           '<inertial pos="0.2 0 0" mass="1" diaginertia="0.01 0.02 0.03"/>'
           '<body name="b" pos="0.4 0 0"><joint name="jb" type="slide" axis="1 0 0"/>'
           '<inertial pos="0.1 0 0" mass="0.5" diaginertia="0.01 0.01 0.01"/></body></body></worldbody>'
           '<equality><joint name="couple" joint1="ja" joint2="jb" polycoef="0.1 2 -3 0 0"/></equality></mujoco>')
    p = _mjcf(tmp_path, xml)
    m = load_mjcf(p)
    cm = compile_model(m)
    assert [c.name for c in m.constraints] == ["couple"] and cm.sizes.dof == 1
    mjm = mujoco.MjModel.from_xml_path(str(p))
    ref = MjReference(m, cm, mjm)
    rng = np.random.default_rng(6)
    worst = 0.0
    for _ in range(10):
        x = rng.uniform(-0.5, 0.5)
        y = rng.uniform(-1.0, 1.0)
        qpos = mjm.qpos0 + [y, x]
        Q, _, _, _ = ref.dae_state(qpos, np.zeros(2))
        res = np.array(cm.constraints(Q, 0.0)).ravel()
        want = y - (0.1 + 2 * x - 3 * x ** 2)
        worst = max(worst, abs(res[-1] - want), np.abs(res[:-1]).max())
    assert worst < 1e-12, f"joint-equality residual vs the polynomial: {worst:.2e}"
