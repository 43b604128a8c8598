"""Contract test: every registered robot compiles, and every registered controller runs on it
through the shared interface (reset, step(t, state) -> u within bounds) against the internal plant."""
import numpy as np
import pytest

from sioc.compiled import compile_model
from sioc.controllers.references import Circle, Helix
from sioc.controllers.registry import CONTROLLERS, make_controller
from sioc.experiments.closed_loop import run_closed_loop
from sioc.integrators import StepOptions
from sioc.plants import InternalPlant
from sioc.robots import ROBOTS, get_robot

ROBOT_SETUP = {"serial_arm": ({}, Circle(), 50.0, 1e12), "delta": ({"variant": "translational"}, Helix(), 200.0, 1e13)}


@pytest.fixture(scope="module", params=sorted(ROBOTS))
def robot(request):
    name = request.param
    kw, ref, bound, Q = ROBOT_SETUP[name]
    return name, compile_model(get_robot(name, **kw)), ref, bound, Q


def test_every_robot_is_registered_with_a_setup():
    assert set(ROBOTS) == set(ROBOT_SETUP)


def test_unknown_robot_lists_valid():
    with pytest.raises(ValueError, match="serial_arm"):
        get_robot("hexapod")


@pytest.mark.parametrize("controller", sorted(CONTROLLERS))
def test_controller_contract(robot, controller):
    name, cm, ref, bound, Q = robot
    opts = dict(u_min=-bound, u_max=bound)
    if controller in ("ioc", "nmpc1", "nmpc2"):
        opts.update(Q_hat=Q, R_hat=1.0)
    if controller == "nmpc1" and name != "serial_arm":
        pytest.skip("NMPC1 is the paper's joint-space baseline of the serial arm only")
    if controller == "pd":
        opts["precompute_s"] = 0.1     # the reference table for this 0.05 s run, not 20 s of IK
    ctrl = make_controller(controller, cm, ref, **opts)
    plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10))
    res = run_closed_loop(ctrl, plant, 0.05, reference=ref)
    assert res.status == "completed", res.message
    assert res.u.shape == (26, cm.sizes.m)
    assert np.all(res.u >= -bound) and np.all(res.u <= bound)
    assert np.all(np.isfinite(res.y))


def test_unknown_controller_lists_valid(robot):
    _, cm, ref, _, _ = robot
    with pytest.raises(ValueError, match="ioc"):
        make_controller("lqr", cm, ref)


# ------------------------------------------------------------------ the declared interfaces
from sioc.interfaces import Controller, Plant, StepStats  # noqa: E402

CONTROLLER_ATTRS = ("name", "eta", "u_min", "u_max", "reference", "stats")
PLANT_ATTRS = ("name", "eta", "model", "initial", "phi_max")


def _check_controller(ctrl, cm):
    assert isinstance(ctrl, Controller)
    for a in CONTROLLER_ATTRS:
        assert hasattr(ctrl, a), a
    assert isinstance(ctrl.name, str) and ctrl.name
    assert ctrl.eta == 0.002
    assert np.asarray(ctrl.u_min).shape == (cm.sizes.m,) and np.asarray(ctrl.u_max).shape == (cm.sizes.m,)
    assert callable(ctrl.reference) and np.asarray(ctrl.reference(0.1)).shape == (cm.sizes.r,)
    assert isinstance(ctrl.stats, StepStats)


def _check_plant(plant, cm):
    assert isinstance(plant, Plant)
    for a in PLANT_ATTRS:
        assert hasattr(plant, a), a
    assert isinstance(plant.name, str) and plant.name
    assert plant.eta == 0.002 and plant.model is cm
    assert plant.initial.q.shape == (cm.sizes.n,)
    assert isinstance(float(plant.phi_max), float)
    assert isinstance(plant.stats, StepStats)


@pytest.mark.parametrize("controller", sorted(CONTROLLERS))
def test_controller_follows_interfaces(robot, controller):
    name, cm, ref, bound, Q = robot
    if controller == "nmpc1" and name != "serial_arm":
        pytest.skip("NMPC1 is the paper's joint-space baseline of the serial arm only")
    opts = dict(u_min=-bound, u_max=bound)
    if controller == "pd":
        opts["precompute_s"] = 0.1     # the reference table for this 0.01 s run, not 20 s of IK
    ctrl = make_controller(controller, cm, ref, **opts)
    _check_controller(ctrl, cm)
    plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10))
    res = run_closed_loop(ctrl, plant, 0.01, reference=ref)
    assert ctrl.stats == StepStats(**{f: int(getattr(ctrl.stats, f)) for f in StepStats.__dataclass_fields__})
    assert res.iterations[-1] == ctrl.stats.iterations
    if controller == "ioc":
        assert ctrl.stats.iterations > 0 and res.pivots[-1] == ctrl.stats.pivots


def test_acados_peer_declares_interfaces():
    """The acados peer needs .venv-peers to run; here its class must declare what the loop reads."""
    from sioc.controllers.acados_peer import AcadosNMPC1
    assert isinstance(AcadosNMPC1.stats, property) and isinstance(AcadosNMPC1.name, str)
    from sioc.controllers.acados_peer import acados_available
    if not acados_available():
        return
    from sioc.controllers.registry import make_controller as mk
    from sioc.robots import get_robot
    cm = compile_model(get_robot("serial_arm"))
    _check_controller(mk("acados", cm, Circle()), cm)


def test_plants_follow_interfaces(robot):
    name, cm, *_ = robot
    from sioc.plants.joint_space import JointSpacePlant
    plants = [InternalPlant(cm, StepOptions(eta=0.002))]
    if name == "serial_arm":
        plants.append(JointSpacePlant(cm, eta=0.002))
    try:
        from sioc.plants.mujoco_plant import MujocoPlant
        plants.append(MujocoPlant(cm, eta=0.002))
    except ImportError:
        pass
    for plant in plants:
        _check_plant(plant, cm)
        plant.reset()
        plant.advance(np.zeros(cm.sizes.m))
        assert plant.stats.iterations > 0, plant.name
