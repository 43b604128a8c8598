"""sioc.dynamics against independent references.

* Tree robots of ``example-robot-data`` (double pendulum, UR5, Panda with the hand merged):
  at 30 random states, inverse dynamics = Pinocchio's RNEA, holding torques = its gravity
  torques, forward dynamics read in joint space = its ABA, joint coordinates = its q, v,
  and the DAE state from joint coordinates = the state built from Pinocchio's kinematics
  (``_pin_reference``), all to 1e-9 relative.
* A hinge-slide-hinge MJCF tree (prismatic coordinates) against MuJoCo's kinematics and
  ``mj_inverse``.
* Closed chains (delta robot, both variants; the four-bar and five-bar MJCF files, which
  have redundant rows): inverse dynamics reproduces the inputs of a forward simulation,
  holding torques equal a virtual-work computation (README figures for the delta),
  forward dynamics with dropped rows equals the full-row (singular) KKT system solved by
  least squares; uniqueness is reported false for two motors acting on the same motion.
* Finite-difference checks of the joint rates / accelerations and of the embedding's
  velocity map.
"""
from __future__ import annotations

import importlib.metadata
import warnings
from pathlib import Path

import numpy as np
import pytest

import sioc
from sioc import dynamics as dy
from sioc import load_mjcf, load_urdf
from sioc.compiled import compile_model, consistent_initial_state, project_positions, project_velocities
from sioc.errors import ModelError, ShapeError
from sioc.model import JointTorque

DATA = Path(__file__).parent / "data"
N_STATES = 30
TOL = 1e-9
FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]
ROBOTS = {
    "double_pendulum": ("double_pendulum_description/urdf/double_pendulum.urdf", {}, {}),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", {}, {}),
    "panda": ("panda_description/urdf/panda.urdf", {"locked_joints": FINGERS}, {"locked": FINGERS}),
}


def per_state_rel(x, ref):
    """max over states of max|x_k - ref_k| / max|ref_k|."""
    x, ref = np.atleast_2d(x), np.atleast_2d(ref)
    return float(np.max(np.abs(x - ref).max(axis=1) / np.abs(ref).max(axis=1)))


def wrap(a):
    return -((-np.asarray(a) + np.pi) % (2 * np.pi) - np.pi)


def same_up_to_quaternion_sign(q, q_ref, qd=None, qd_ref=None):
    """Max deviation of DAE states, each body's Euler parameters (and their rates) compared up
    to the common sign +-e (both describe the same rotation)."""
    q, q_ref = q.reshape(-1, 7), q_ref.reshape(-1, 7)
    sign = np.sign(np.sum(q[:, 3:] * q_ref[:, 3:], axis=1))[:, None]
    dev = max(np.abs(q[:, :3] - q_ref[:, :3]).max(), np.abs(sign * q[:, 3:] - q_ref[:, 3:]).max())
    if qd is not None:
        qd, qd_ref = qd.reshape(-1, 7), qd_ref.reshape(-1, 7)
        dev = max(dev, np.abs(qd[:, :3] - qd_ref[:, :3]).max(), np.abs(sign * qd[:, 3:] - qd_ref[:, 3:]).max())
    return dev


# ----------------------------------------------------------------------------- Pinocchio
_robot_cache = {}


def robot(name):
    """(model, cm, PinReference, samples) with 30 random Pinocchio states mapped to the DAE."""
    if name in _robot_cache:
        return _robot_cache[name]
    pytest.importorskip("pinocchio")
    import pinocchio as pin
    from _pin_reference import PinReference
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed")
    rel, kw, pkw = ROBOTS[name]
    path = dist.locate_file("cmeel.prefix/share/example-robot-data/robots") / rel
    m = load_urdf(path, **kw)
    cm = compile_model(m)
    ref = PinReference(m, cm, path, **pkw)
    rng = np.random.default_rng(7)
    S = {k: [] for k in ("q", "v", "vd", "Q", "QD", "QDD", "tau", "g", "tau_rand", "aba")}
    for _ in range(N_STATES):
        q, v = ref.random_state(rng)
        vd = rng.normal(0.0, 2.0, ref.model.nv)
        Q, QD, T, a0 = ref.dae_state(q, v)
        tau_rand = rng.normal(0.0, 5.0, cm.sizes.m)
        vals = dict(q=q, v=v, vd=vd, Q=Q, QD=QD, QDD=T @ vd + a0,
                    tau=pin.rnea(ref.model, ref.data, q, v, vd)[ref.act_v],
                    g=pin.computeGeneralizedGravity(ref.model, ref.data, q)[ref.act_v],
                    tau_rand=tau_rand, aba=pin.aba(ref.model, ref.data, q, v, ref.torques(tau_rand)))
        for k, x in vals.items():
            S[k].append(np.array(x, float))
    S = {k: np.array(x) for k, x in S.items()}
    # Pinocchio's q / v index of each sioc joint coordinate
    file_name = {v: k for k, v in m.joint_names.items()}
    jids = [ref.model.getJointId(file_name[j]) for j in dy.coordinate_joints(cm)]
    S["idx_q"] = np.array([ref.model.joints[j].idx_q for j in jids])
    S["idx_v"] = np.array([ref.model.joints[j].idx_v for j in jids])
    S["path"] = path
    _robot_cache[name] = (m, cm, ref, S)
    return _robot_cache[name]


@pytest.mark.parametrize("name", list(ROBOTS))
def test_inverse_dynamics_along_trajectory_equals_rnea(name):
    _, cm, _, S = robot(name)
    res = dy.inverse_dynamics(cm, S["Q"], S["QD"], S["QDD"])
    assert res.u.shape == (N_STATES, cm.sizes.m) and res.lam.shape == (N_STATES, cm.sizes.s)
    assert per_state_rel(res.u, S["tau"]) <= TOL
    assert res.unique and np.all(res.rank == cm.sizes.m)
    assert res.consistent(TOL)
    one = dy.inverse_dynamics(cm, S["Q"][3], S["QD"][3], S["QDD"][3])       # single state
    assert one.u.shape == (cm.sizes.m,) and isinstance(one.rank, int)
    assert per_state_rel(one.u, S["tau"][3]) <= TOL


@pytest.mark.parametrize("name", list(ROBOTS))
def test_holding_torques_equal_gravity_torques(name):
    _, cm, _, S = robot(name)
    res = dy.holding_torques(cm, S["Q"])
    assert per_state_rel(res.u, S["g"]) <= TOL
    assert res.unique and res.consistent(TOL)


@pytest.mark.parametrize("name", list(ROBOTS))
def test_forward_dynamics_in_joint_space_equals_aba(name):
    _, cm, _, S = robot(name)
    thdd = []
    for k in range(N_STATES):
        fd = dy.forward_dynamics(cm, S["Q"][k], S["QD"][k], S["tau_rand"][k])
        assert fd.lam.shape == (cm.sizes.s,)
        Jq = np.array(cm.constraint_jacobian(S["Q"][k], 0.0))
        assert np.allclose(fd.constraint_force, -Jq.T @ fd.lam, rtol=0, atol=1e-12)
        thdd.append(dy.joint_coordinates(cm, S["Q"][k], S["QD"][k], fd.qddot).acceleration)
    assert per_state_rel(np.array(thdd), S["aba"][:, S["idx_v"]]) <= TOL


@pytest.mark.parametrize("name", list(ROBOTS))
def test_joint_coordinates_and_tree_state_match_pinocchio(name):
    _, cm, _, S = robot(name)
    jc = dy.joint_coordinates(cm, S["Q"], S["QD"])
    assert jc.joints == dy.coordinate_joints(cm) and set(jc.kinds) == {"revolute"}
    th_pin, thd_pin = S["q"][:, S["idx_q"]], S["v"][:, S["idx_v"]]
    # unwrapped along the samples: equal to Pinocchio's angles modulo 2 pi
    assert np.abs(wrap(jc.position - th_pin)).max() <= 1e-12
    assert per_state_rel(jc.velocity, thd_pin) <= TOL
    q, qd = dy.state_from_joint_coordinates(cm, th_pin, thd_pin)
    for k in range(N_STATES):
        assert same_up_to_quaternion_sign(q[k], S["Q"][k], qd[k], S["QD"][k]) <= 1e-12
    assert np.abs(np.array(cm.constraints(q[0], 0.0))).max() <= 1e-13
    q0, _ = dy.state_from_joint_coordinates(cm, np.zeros(len(jc.joints)))
    assert np.abs(q0 - consistent_initial_state(cm).q).max() <= 1e-14


def test_two_motors_on_one_joint_are_reported_not_unique():
    pytest.importorskip("pinocchio")
    _, _, _, S = robot("double_pendulum")
    m = load_urdf(S["path"])
    joint = m.actuators[0].joint
    m.add_actuator(JointTorque("second_motor", joint=joint))
    cm = compile_model(m)
    res = dy.inverse_dynamics(cm, S["Q"], S["QD"], S["QDD"])
    assert not res.unique and np.all(res.rank == cm.sizes.m - 1)
    assert res.consistent(TOL)
    tau = S["tau"]
    # least norm: the two motors of joint 1 share its torque equally; motor 2 is unchanged
    assert per_state_rel(res.u[:, [0, 2]], np.column_stack([tau[:, 0] / 2, tau[:, 0] / 2])) <= TOL
    assert per_state_rel(res.u[:, 1], tau[:, 1]) <= TOL
    one = dy.holding_torques(cm, S["Q"][0])
    assert not one.unique and one.rank == 2


# ----------------------------------------------------------------------------- prismatic tree vs MuJoCo
SLIDER_XML = """<mujoco model="slider_arm">
  <option gravity="0.5 -0.3 -9.81"><flag contact="disable"/></option>
  <worldbody>
    <body name="base" pos="0 0 0.2">
      <joint name="h1" type="hinge" axis="0 0.3 1"/>
      <inertial pos="0.1 0.02 0" mass="2" diaginertia="0.05 0.04 0.03"/>
      <body name="carriage" pos="0.3 0 0" euler="0.2 0.1 0">
        <joint name="s2" type="slide" axis="1 0.2 0"/>
        <inertial pos="0.05 0 0.02" mass="1.2" diaginertia="0.02 0.015 0.01"/>
        <body name="link" pos="0.2 0 0">
          <joint name="h3" type="hinge" axis="1 0 0"/>
          <inertial pos="0 0.1 0.05" mass="0.7" diaginertia="0.01 0.012 0.008"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="m1" joint="h1"/><motor name="m2" joint="s2"/><motor name="m3" joint="h3"/>
  </actuator>
</mujoco>
"""


@pytest.fixture(scope="module")
def slider(tmp_path_factory):
    mujoco = pytest.importorskip("mujoco")
    from _mj_reference import MjReference, disable_extras
    p = tmp_path_factory.mktemp("slider") / "slider.xml"
    p.write_text(SLIDER_XML)
    m = load_mjcf(p)
    cm = compile_model(m)
    mjm = disable_extras(mujoco.MjModel.from_xml_path(str(p)))
    return m, cm, MjReference(m, cm, mjm), mujoco


def test_prismatic_tree_against_mujoco(slider):
    m, cm, ref, mujoco = slider
    assert dy.coordinate_joints(cm) == ("h1", "s2", "h3")
    assert dy.joint_coordinates(cm, consistent_initial_state(cm).q).kinds == ("revolute", "prismatic", "revolute")
    rng = np.random.default_rng(3)
    worst = {"pos": 0.0, "vel": 0.0, "state": 0.0, "inv": 0.0}
    for _ in range(N_STATES):
        qpos, qvel = ref.random_state(rng)
        qpos[1] = rng.uniform(-0.3, 0.3)
        qacc = rng.normal(0.0, 2.0, 3)
        Q, QD, T, a0 = ref.dae_state(qpos, qvel)
        jc = dy.joint_coordinates(cm, Q, QD)
        worst["pos"] = max(worst["pos"], np.abs(wrap(jc.position - qpos)).max())
        worst["vel"] = max(worst["vel"], per_state_rel(jc.velocity, qvel))
        q, qd = dy.state_from_joint_coordinates(cm, qpos, qvel)
        worst["state"] = max(worst["state"], same_up_to_quaternion_sign(q, Q, qd, QD))
        ref.d.qpos[:] = qpos; ref.d.qvel[:] = qvel; ref.d.qacc[:] = qacc
        mujoco.mj_inverse(ref.m, ref.d)
        u = dy.inverse_dynamics(cm, Q, QD, T @ qacc + a0).u
        worst["inv"] = max(worst["inv"], per_state_rel(u, ref.d.qfrc_inverse))
    assert worst["pos"] <= 1e-12 and worst["state"] <= 1e-12, worst
    assert worst["vel"] <= TOL and worst["inv"] <= TOL, worst


def test_joint_rates_and_embedding_by_finite_differences(slider):
    """theta_dot, theta_ddot of joint_coordinates and qdot of state_from_joint_coordinates
    against central differences along theta(t) = th0 + w t + a t^2 / 2."""
    _, cm, _, _ = slider
    rng = np.random.default_rng(4)
    th0, w, a = rng.normal(0, 0.5, 3), rng.normal(0, 1.0, 3), rng.normal(0, 1.0, 3)
    h = 1e-5

    def state(t):
        return dy.state_from_joint_coordinates(cm, th0 + w * t + 0.5 * a * t * t, w + a * t)

    (qp, qdp), (q0, qd0), (qm, qdm) = state(h), state(0.0), state(-h)
    assert np.abs((qp - qm) / (2 * h) - qd0).max() <= 1e-8          # embedding velocity map
    qdd0 = (qdp - qdm) / (2 * h)
    jc = dy.joint_coordinates(cm, q0, qd0, qdd0)
    assert np.abs(jc.position - th0).max() <= 1e-13
    assert np.abs(jc.velocity - w).max() <= 1e-12
    assert np.abs(jc.acceleration - a).max() <= 1e-7
    # theta_dot = d theta/dt along an arbitrary consistent motion (not the embedding's)
    th_p = dy.joint_coordinates(cm, q0 + h * qd0).position
    th_m = dy.joint_coordinates(cm, q0 - h * qd0).position
    assert np.abs((th_p - th_m) / (2 * h) - jc.velocity).max() <= 1e-8


def test_reference_configuration_sets_the_zero(slider):
    _, cm, _, _ = slider
    th_r = np.array([0.4, 0.1, -0.7])
    q_r, _ = dy.state_from_joint_coordinates(cm, th_r)
    th = np.array([-1.2, 0.25, 2.0])
    q, qd = dy.state_from_joint_coordinates(cm, th, np.ones(3))
    rel = dy.joint_coordinates(cm, q, qd, reference=q_r)
    assert np.abs(dy.joint_coordinates(cm, q_r, reference=q_r).position).max() <= 1e-14
    assert np.abs(wrap(rel.position - (th - th_r))).max() <= 1e-13
    assert np.abs(rel.velocity - 1.0).max() <= 1e-13
    q2, _ = dy.state_from_joint_coordinates(cm, rel.position, reference=q_r)
    assert same_up_to_quaternion_sign(q2, q) <= 1e-13


# ----------------------------------------------------------------------------- closed chains
def _compile_quiet(model):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return compile_model(model)


@pytest.fixture(scope="module")
def fourbar():
    return _compile_quiet(load_mjcf(DATA / "fourbar.xml"))


@pytest.fixture(scope="module")
def fivebar():
    return _compile_quiet(load_mjcf(DATA / "fivebar.xml"))


def test_closed_chain_inverse_dynamics_reproduces_a_forward_simulation(fourbar):
    """Integrate the index-1 DAE of the four-bar (crank motor u(t)) with SciPy, then
    recover u(t) and lambda(t) along the simulated trajectory in one call."""
    from scipy.integrate import solve_ivp
    cm = fourbar
    n = cm.sizes.n
    u_of = lambda t: np.array([2.0 * np.sin(3.0 * t) - 1.0])            # noqa: E731
    st = consistent_initial_state(cm)

    def rhs(t, x):
        return np.concatenate([x[n:], dy.forward_dynamics(cm, x[:n], x[n:], u_of(t), t).qddot])

    sol = solve_ivp(rhs, (0.0, 0.5), np.concatenate([st.q, st.qdot]), rtol=1e-10, atol=1e-12,
                    t_eval=np.linspace(0.0, 0.5, 26))
    assert sol.success
    X = sol.y.T
    assert np.abs(X[-1, :n] - X[0, :n]).max() > 0.05                     # it moved
    QDD = np.array([dy.forward_dynamics(cm, x[:n], x[n:], u_of(t), t).qddot for t, x in zip(sol.t, X)])
    lam = np.array([dy.forward_dynamics(cm, x[:n], x[n:], u_of(t), t).lam for t, x in zip(sol.t, X)])
    res = dy.inverse_dynamics(cm, X[:, :n], X[:, n:], QDD, t=sol.t)
    U = np.array([u_of(t) for t in sol.t])
    assert per_state_rel(res.u, U) <= TOL
    assert per_state_rel(res.lam, lam) <= TOL
    assert res.unique and res.consistent(TOL)


@pytest.mark.parametrize("which", ["delta_tr", "delta_paper", "fourbar", "fivebar"])
def test_forward_inverse_roundtrip_on_closed_chains(which, request):
    cm = request.getfixturevalue(which)
    rng = np.random.default_rng(11)
    st = consistent_initial_state(cm)
    for _ in range(3):
        q = project_positions(cm, st.q + 0.02 * rng.normal(size=cm.sizes.n))
        v = project_velocities(cm, q, rng.normal(size=cm.sizes.n))
        u = rng.normal(0.0, 3.0, cm.sizes.m)
        fd = dy.forward_dynamics(cm, q, v, u)
        res = dy.inverse_dynamics(cm, q, v, fd.qddot)
        assert res.unique and res.rank == cm.sizes.m
        assert np.abs(res.u - u).max() <= TOL * np.abs(u).max()
        assert np.abs(res.lam - fd.lam).max() <= TOL * np.abs(fd.lam).max()
        # the PD controller's batch CasADi path gives the same u where it is unique
        ff = dy.inverse_dynamics_function(cm)(q, v, fd.qddot, 0.0, np.zeros(cm.sizes.d), np.zeros(3 * cm.sizes.nf))
        assert np.abs(np.array(ff).ravel() - u).max() <= TOL * np.abs(u).max()


@pytest.mark.parametrize("which", ["fourbar", "fivebar"])
def test_forward_dynamics_with_dropped_rows_equals_full_system(which, request):
    """The compiled model keeps s independent rows; the full-row KKT matrix is singular.
    Its least-squares solution gives the same accelerations and generalized constraint force."""
    import casadi as cs
    cm = request.getfixturevalue(which)
    assert cm.dropped_rows
    n = cm.sizes.n
    rng = np.random.default_rng(5)
    st = consistent_initial_state(cm)
    q = project_positions(cm, st.q + 0.02 * rng.normal(size=n))
    v = project_velocities(cm, q, rng.normal(size=n))
    u = rng.normal(0.0, 2.0, cm.sizes.m)
    fd = dy.forward_dynamics(cm, q, v, u)
    qs = cs.SX.sym("q", n)
    Jf_sym = cm.full_constraint_jacobian(qs, 0.0)
    gam = -np.array(cs.Function("g", [qs], [cs.jacobian(cs.mtimes(Jf_sym, v), qs) @ v])(q)).ravel()
    Jf = np.array(cm.full_constraint_jacobian(q, 0.0))
    Q = np.array(cm.velocity_terms(q, v, 0.0, np.zeros(0))[0]).ravel() + np.array(cm.input_matrix(q)) @ u
    K = np.block([[np.array(cm.mass_matrix(q)), Jf.T], [Jf, np.zeros((Jf.shape[0],) * 2)]])
    assert np.linalg.matrix_rank(K) < K.shape[0]
    sol = np.linalg.lstsq(K, np.concatenate([Q, gam]), rcond=None)[0]
    assert per_state_rel(fd.qddot, sol[:n]) <= TOL
    assert per_state_rel(fd.constraint_force, -Jf.T @ sol[n:]) <= TOL


def test_delta_holding_torques_readme_and_virtual_work(delta_tr):
    from sioc.reproduce.delta import holding_torques, holding_torques_virtual_work
    st = consistent_initial_state(delta_tr)
    res = dy.holding_torques(delta_tr, st.q)
    assert np.allclose(res.u, [9.3562, 7.3333, 5.7034], rtol=0, atol=5e-5)      # README
    assert res.unique and res.residual < 1e-10
    assert np.allclose(res.u, holding_torques_virtual_work(delta_tr, st.q), rtol=1e-6, atol=1e-6)
    u_old, resid = holding_torques(delta_tr, st.q)                               # the experiment's wrapper
    assert np.array_equal(u_old, res.u) and resid == res.residual


def test_delta_paper_variant_cannot_hold_itself(delta_paper):
    res = dy.holding_torques(delta_paper, consistent_initial_state(delta_paper).q)
    assert res.unique and res.residual > 0.1 and not res.consistent()


@pytest.mark.parametrize("which", ["fourbar", "fivebar"])
def test_loop_holding_torques_equal_virtual_work(which, request):
    from sioc.reproduce.delta import holding_torques_virtual_work
    cm = request.getfixturevalue(which)
    q = consistent_initial_state(cm).q
    res = dy.holding_torques(cm, q)
    assert res.unique and res.consistent(TOL)
    assert np.allclose(res.u, holding_torques_virtual_work(cm, q), rtol=1e-6, atol=1e-6)
    assert np.abs(res.u).min() > 0.1                                               # not trivially zero


def test_redundant_actuation_of_a_loop_is_least_norm():
    """Motors on the crank A and on the rocker D of the one-dof four-bar: the inputs are not
    unique; the returned u reproduces the motion and is orthogonal to the null space of
    [A, -Phi_q^T] (computed independently by scipy)."""
    import scipy.linalg
    m = load_mjcf(DATA / "fourbar.xml")
    m.add_actuator(JointTorque("MD", joint="D"))
    cm = _compile_quiet(m)
    rng = np.random.default_rng(2)
    st = consistent_initial_state(cm)
    q = project_positions(cm, st.q + 0.02 * rng.normal(size=cm.sizes.n))
    v = project_velocities(cm, q, rng.normal(size=cm.sizes.n))
    fd = dy.forward_dynamics(cm, q, v, [1.5, -0.7])
    res = dy.inverse_dynamics(cm, q, v, fd.qddot)
    assert not res.unique and res.rank == 1 and res.consistent(TOL)
    back = dy.forward_dynamics(cm, q, v, res.u)
    assert per_state_rel(back.qddot, fd.qddot) <= TOL
    B = np.hstack([np.array(cm.input_matrix(q)), -np.array(cm.constraint_jacobian(q, 0.0)).T])
    N = scipy.linalg.null_space(B)
    assert N.shape[1] == 1
    du = N[:2, 0]
    assert abs(res.u @ du) <= TOL * np.linalg.norm(res.u) * np.linalg.norm(du)
    assert np.linalg.norm(res.u) < np.linalg.norm([1.5, -0.7])


# ----------------------------------------------------------------------------- errors and wiring
def test_bad_input_is_typed(fourbar, arm):
    cm = fourbar
    n = cm.sizes.n
    with pytest.raises(ShapeError, match="qddot"):
        dy.inverse_dynamics(cm, np.zeros((4, n)), np.zeros(n), np.zeros((3, n)))
    with pytest.raises(ShapeError, match="q must have shape"):
        dy.joint_coordinates(cm, np.zeros(n + 1))
    with pytest.raises(ShapeError, match="non-finite"):
        dy.forward_dynamics(cm, np.full(n, np.nan), np.zeros(n))
    with pytest.raises(ModelError, match="closed chain"):
        dy.state_from_joint_coordinates(cm, np.zeros(len(dy.coordinate_joints(cm))))
    with pytest.raises(ModelError, match="CompiledModel"):
        dy.holding_torques(cm.model, np.zeros(n))
    with pytest.raises(ShapeError, match="no samples"):
        dy.holding_torques(cm, np.zeros((0, n)))
    bad_ref = consistent_initial_state(cm).q.copy()
    bad_ref[0] += 0.1
    with pytest.raises(ModelError, match="reference configuration violates"):
        dy.joint_coordinates(cm, consistent_initial_state(cm).q, reference=bad_ref)
    k = len(dy.coordinate_joints(arm))
    with pytest.raises(ShapeError, match="q_joint"):
        dy.state_from_joint_coordinates(arm, np.zeros(k + 1))


def test_public_export_and_pd_feedforward_path(arm):
    from sioc.controllers.pd import feedforward_function
    assert sioc.dynamics is dy and "dynamics" in sioc.__all__
    assert feedforward_function(arm) is dy.inverse_dynamics_function(arm)
