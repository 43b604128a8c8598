"""MuJoCo co-simulation: the MJCF export against the DAE, the state map, the plant's failure paths.

Accuracy ladder (see sioc.plants.mjcf_writer, "Constraint solver"):
* open chains: mj_forward equals the DAE to round-off (no constraint rows);
* closed chains: MuJoCo's model quantities in a hard KKT solve equal the DAE to
  round-off; mj_forward with the soft-constraint regularization iterated away
  (refined_forward) to < 1e-6; plain mj_forward differs by the regularization
  R = (1 - d)/d A, d = 0.9999 (measured 5e-5 to 2e-3 relative).
"""
import warnings

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from sioc.compiled import compile_model, consistent_initial_state  # noqa: E402
from sioc.errors import ModelError  # noqa: E402
from sioc.experiments.closed_loop import run_closed_loop  # noqa: E402
from sioc.model import (BodyTorque, JointDamping, JointTorque, Model, PointOutput,  # noqa: E402
                        RigidBody, quaternion as quat)
from sioc.plants.mjcf_writer import build_mujoco, to_mjcf  # noqa: E402
from sioc.plants.mujoco_plant import MujocoPlant, PlantDivergenceError  # noqa: E402
from sioc.robots import delta_robot, serial_arm  # noqa: E402
from sioc.testing import all_joints_model, random_model_state  # noqa: E402


@pytest.fixture(scope="module")
def models():
    out = {}
    for key, build in (("relative", lambda: serial_arm()), ("absolute", lambda: serial_arm(actuation="absolute")),
                       ("translational", lambda: delta_robot(variant="translational")),
                       ("paper", lambda: delta_robot(variant="paper"))):
        out[key] = compile_model(build())
    return out


def _rel_err(smap, q, qdd, data):
    a_s, l_s = smap.sioc_body_accelerations(q, qdd)
    a_m, l_m = smap.body_accelerations(data)
    ref = np.sqrt(np.sum(a_s ** 2) + np.sum(l_s ** 2))
    return float(np.sqrt(np.sum((a_m - a_s) ** 2) + np.sum((l_m - l_s) ** 2)) / ref)


def _states(cm, rng, k=3):
    st = consistent_initial_state(cm)
    yield st.q, np.zeros(cm.sizes.n), np.zeros(cm.sizes.m), np.zeros(cm.sizes.d)
    for _ in range(k):
        q, qd = random_model_state(cm, rng, scale=0.05, qdot_scale=0.5)
        yield q, qd, rng.uniform(-5, 5, cm.sizes.m), rng.uniform(-2, 2, cm.sizes.d)


def _load(cm, smap, data, q, qd, u, sig, t=0.0):
    smap.set_state(data, q, qd, t)
    data.ctrl[:] = u
    data.qfrc_applied[:] = 0.0
    data.xfrc_applied[:] = 0.0
    if cm.sizes.d:
        smap.applied_forces(data, cm.model.disturbances, sig)
    smap.point_forces(data, t)
    mujoco.mj_forward(smap.mj_model, data)


def _check_load(cm, mjm, smap):
    """Total mass, body poses at q0, constraint residuals at q0."""
    st = consistent_initial_state(cm)
    assert mjm.body_mass[smap.body_ids].sum() == pytest.approx(sum(b.mass for b in cm.model.bodies), rel=1e-14)
    d = mujoco.MjData(mjm)
    mujoco.mj_forward(mjm, d)                    # qpos0 = the reference configuration
    q, qd = smap.sioc_state(d)
    assert np.abs(q - st.q).max() < 1e-12
    assert np.abs(qd).max() == 0.0
    assert np.abs(np.array(cm.constraints(q, 0.0))).max() < 1e-12
    assert smap.equality_violation(d) < 1e-12
    return d


@pytest.mark.parametrize("actuation", ["relative", "absolute"])
def test_serial_arm_mj_forward_equals_dae(models, actuation):
    cm = models[actuation]
    mjm, smap, xml = build_mujoco(cm, ctrl_range=(-50, 50))
    assert mjm.nv == 2 and mjm.neq == 0 and mjm.nu == 2
    assert np.allclose(mjm.actuator_ctrlrange, [[-50, 50]] * 2)
    d = _check_load(cm, mjm, smap)
    rng = np.random.default_rng(1)
    for q, qd, u, sig in _states(cm, rng):
        _load(cm, smap, d, q, qd, u, sig)
        q2, qd2 = smap.sioc_state(d, q)
        assert np.abs(q2 - q).max() < 1e-12 and np.abs(qd2 - qd).max() < 1e-12
        qdd, _ = cm.accelerations(q, qd, 0.0, u, sig)
        assert _rel_err(smap, q, qdd, d) < 1e-6


@pytest.mark.parametrize("variant", ["translational", "paper"])
def test_delta_mujoco_dynamics_equal_dae(models, variant):
    cm = models[variant]
    mjm, smap, xml = build_mujoco(cm)
    # spherical platform joints close the loops exactly with connect constraints
    assert all(e[0] == "connect" for e in smap.layout.equalities)
    assert mjm.nv - 3 * mjm.neq == cm.sizes.dof
    d = _check_load(cm, mjm, smap)
    rng = np.random.default_rng(2)
    soft = []
    for q, qd, u, _ in _states(cm, rng):
        _load(cm, smap, d, q, qd, u, None)
        assert smap.equality_violation(d) < 1e-12
        qdd, _ = cm.accelerations(q, qd, 0.0, u)
        soft.append(_rel_err(smap, q, qdd, d))              # plain mj_forward: regularized
        smap.refined_forward(d, 3)
        assert _rel_err(smap, q, qdd, d) < 1e-6             # MuJoCo's solver, regularization removed
        d.qacc[:] = smap.hard_accelerations(d)
        assert _rel_err(smap, q, qdd, d) < 1e-9             # MuJoCo's model, hard constraints
    # the documented size of MuJoCo's soft-constraint error at d = 0.9999
    assert 1e-6 < max(soft) < 5e-3


def _ring(kind):
    """Three bodies hung from the ground by ball joints; ``close`` closes the loop."""
    m = Model(f"ring_{kind}", gravity=(0, 0, -9.81))
    rot = quat.from_axis_angle
    m.add_body(RigidBody("a", 1.0, (0.02, 0.03, 0.01), (0.0, 0.0, 0.5), rot((1, 2, 3), 0.3)))
    m.add_body(RigidBody("b", 0.7, (0.01, 0.02, 0.015), (0.5, 0.0, 1.0), rot((0, 1, 1), 0.6)))
    m.add_body(RigidBody("c", 0.9, (0.02, 0.01, 0.02), (1.0, 0.0, 0.5), rot((1, 0, 1), -0.4)))
    m.spherical("s_a", None, "a", point=(0, 0, 0))
    m.spherical("s_ab", "a", "b", point=(0.0, 0.0, 1.0))
    m.spherical("s_bc", "b", "c", point=(1.0, 0.0, 1.0))
    if kind == "revolute":
        m.revolute("close", None, "c", point=(1.0, 0, 0), axis=(0, 1, 0.2))
    elif kind == "universal":
        m.universal("close", None, "c", point=(1.0, 0, 0), axis_i=(0, 1, 0), axis_j=(1, 0, 0))
    elif kind == "prismatic":
        m.prismatic("close", None, "c", point=(1.0, 0, 0), axis=(0, 0, 1))
    elif kind == "fixed":
        m.fixed("close", None, "c", point=(1.0, 0, 0))
    elif kind == "orientation":
        m.orientation_lock("close", None, "c")
    else:
        m.spherical("close", None, "c", point=(1.0, 0, 0))
    if kind in ("revolute", "prismatic"):
        m.add_actuator(JointTorque("u_close", joint="close"))
    m.add_actuator(BodyTorque("u_b", body="b", axis=(0, 0, 1), reaction_body="a"))
    m.add_output(PointOutput("tip", "b", (0, 0, 0)))
    return m


@pytest.mark.parametrize("kind", ["spherical", "revolute", "universal", "prismatic", "fixed", "orientation"])
@pytest.mark.parametrize("as_closure", [False, True])
def test_every_joint_kind_in_tree_and_as_loop_closure(kind, as_closure):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from sioc.compiled.functions import CompiledModel
        cm = CompiledModel(_ring(kind))
    mjm, smap, _ = build_mujoco(cm, prefer_closing=("close",) if as_closure else ())
    assert ("close" in smap.layout.closures) == (as_closure or kind == "spherical")
    d = mujoco.MjData(mjm)
    rng = np.random.default_rng(4)
    aux = any(b.aux for b in smap.layout.bodies)
    for _ in range(2):
        q, qd = random_model_state(cm, rng, scale=0.02, qdot_scale=0.5)
        u = rng.normal(size=cm.sizes.m)
        _load(cm, smap, d, q, qd, u, None, t=0.3)
        q2, qd2 = smap.sioc_state(d, q)
        assert np.abs(q2 - q).max() < 1e-10 and np.abs(qd2 - qd).max() < 1e-10
        qdd, _ = cm.accelerations(q, qd, 0.3, u)
        d.qacc[:] = smap.hard_accelerations(d)
        # an auxiliary body (universal / prismatic / orientation closures) adds 1e-3 of the lightest mass
        assert _rel_err(smap, q, qdd, d) < (1e-4 if aux else 1e-8)


def test_open_chain_with_every_force_kind():
    """all_joints_model without its custom constraint: every tree joint kind, point
    force, damping, reaction torque and disturbance."""
    m = all_joints_model()
    m.constraints.clear()
    from sioc.compiled.functions import CompiledModel
    cm = CompiledModel(m)
    mjm, smap, _ = build_mujoco(cm)
    d = mujoco.MjData(mjm)
    rng = np.random.default_rng(5)
    for _ in range(3):
        q, qd = random_model_state(cm, rng, scale=0.05, qdot_scale=0.5)
        u, sig = rng.normal(size=cm.sizes.m), rng.normal(size=cm.sizes.d)
        _load(cm, smap, d, q, qd, u, sig, t=0.3)
        qdd, _ = cm.accelerations(q, qd, 0.3, u, sig)
        assert _rel_err(smap, q, qdd, d) < 1e-9


def test_unsupported_features_raise_model_error():
    with pytest.raises(ModelError, match="drive"):           # rheonomic CustomConstraint
        to_mjcf(all_joints_model())
    m = _ring("revolute")
    m.add_force(JointDamping("damp_close", "close", 0.1))
    with pytest.raises(ModelError, match="damp_close"):
        to_mjcf(m, prefer_closing=("close",))
    with pytest.raises(ModelError, match="integrator"):
        to_mjcf(serial_arm(), integrator="verlet")


class _Hold:
    """A controller that returns a constant input and can sabotage the plant at step k."""

    name = "hold"
    eta = 0.002
    reference = None

    def __init__(self, m, plant=None, at=None, action=None):
        from sioc.interfaces import StepStats
        self.u = np.zeros(m)
        self.u_min, self.u_max = np.full(m, -np.inf), np.full(m, np.inf)
        self.stats = StepStats()
        self.plant, self.at, self.action, self.k = plant, at, action, 0

    def reset(self, state):
        self.k = 0

    def step(self, t, state):
        if self.k == self.at:
            self.action(self.plant)
        self.k += 1
        return self.u


def test_plant_matches_internal_simulation_open_loop(models):
    """Uncontrolled serial arm with the eq (55) disturbance: MuJoCo RK4 at 0.2 ms against
    the symplectic scheme at 0.2 ms over 0.5 s (both second order or better)."""
    from sioc.robots import paper_disturbance
    from sioc.integrators import StepOptions, simulate
    cm = models["relative"]
    plant = MujocoPlant(cm, disturbance=paper_disturbance, substeps=10)
    res = run_closed_loop(_Hold(2), plant, 0.5, disturbance=paper_disturbance)
    assert res.status == "completed"
    ref = simulate(cm, 0.5, options=StepOptions(eta=0.0002, eps=1e-8), disturbance=paper_disturbance)
    yr = ref.y[::10]
    assert np.abs(res.y - yr).max() < 1e-6
    hist = plant.history()
    assert np.allclose(hist["y"], res.y)       # no noise: measured = true


def test_plant_noise_is_seeded_and_documented_size(models):
    cm = models["relative"]
    a = MujocoPlant(cm, noise_std=1e-5, seed=3)
    b = MujocoPlant(cm, noise_std=1e-5, seed=3)
    sa, sb = a.reset(), b.reset()
    assert np.array_equal(sa.q, sb.q)
    dq = sa.q - a.true_q[0]
    assert 1e-7 < np.abs(dq[[0, 1, 2, 7, 8, 9]]).max() < 1e-4
    assert np.allclose([np.linalg.norm(sa.q[3:7]), np.linalg.norm(sa.q[10:14])], 1.0, atol=1e-14)


def test_actuator_limited_in_plant(models):
    cm = models["relative"]
    plant = MujocoPlant(cm, u_bound=50.0, actuator_scale=0.8)
    plant.reset()
    plant.advance(np.array([100.0, -100.0]))
    assert np.allclose(plant.data.actuator_force, [40.0, -40.0])
    assert np.allclose(plant.history()["u_applied"][0], [40.0, -40.0])


def test_nan_state_stops_cosimulation_with_partial_result(models):
    cm = models["relative"]
    plant = MujocoPlant(cm)

    def poison(p):
        p.data.qvel[0] = np.nan
    res = run_closed_loop(_Hold(2, plant, 20, poison), plant, 0.2)
    assert res.status == "failed"
    assert "PlantDivergenceError" in res.message and "non-finite" in res.message
    assert len(res.t) == 21 and np.all(np.isfinite(res.q))


def test_broken_loop_stops_cosimulation(models):
    cm = models["translational"]
    plant = MujocoPlant(cm, max_violation=1e-3)

    def cut(p):
        p.data.eq_active[:] = 0                  # the platform comes off its bars
    res = run_closed_loop(_Hold(3, plant, 5, cut), plant, 0.5)
    assert res.status == "failed"
    assert "kinematic loop broken" in res.message and "S" in res.message
    assert 5 < len(res.t) < 250
    with pytest.raises(PlantDivergenceError, match="broken"):
        plant.reset()
        plant.data.eq_active[:] = 0
        for _ in range(250):
            plant.advance(np.zeros(3))


def test_short_ioc_cosimulation_delta(models):
    """IOC (paper options) against MuJoCo on the translational delta for 0.4 s (the paper's
    method: the defaults' 1 s soft start would still be joining the helix at 0.4 s)."""
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.controllers.references import Helix
    cm = models["translational"]
    ctrl = SymplecticIOC(cm, Helix(), IOCOptions.paper(Q_hat=1e13, R_hat=1.0, u_min=-200, u_max=200))
    plant = MujocoPlant(cm, u_bound=200.0)
    res = run_closed_loop(ctrl, plant, 0.4)
    assert res.status == "completed", res.message
    assert res.metadata["bound_violations"] == 0
    assert np.abs(res.u).max() <= 200.0
    assert np.linalg.norm(res.error[-50:], axis=1).max() < 1e-4


def test_cosim_delta_quick_writes_tables_figures_renderings(tmp_path):
    from sioc.reproduce.cosim import cosim_delta
    s = cosim_delta(tmp_path, quick=True, variants=("translational",), robustness=False, progress=False)
    run = s["runs"]["translational"]
    assert run["mujoco"]["status"] == "completed" and run["mujoco_meets_targets"]
    assert run["mujoco"]["max_true_error_after_1s_m"] < 1e-4 and run["mujoco"]["bounds_held"]
    assert (tmp_path / "summary.json").exists() and (tmp_path / "table_delta_cosim.md").exists()
    for f in s["figures"].values():
        assert (tmp_path / f).exists()
    rend = s["rendering"]["translational"]
    assert rend["renderer"].startswith(("MuJoCo offscreen", "matplotlib fallback"))
    assert all((tmp_path / p).exists() for p in rend["images"]) and len(rend["images"]) == 3
