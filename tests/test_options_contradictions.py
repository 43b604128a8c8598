"""Settings that contradict each other are one typed error at construction naming both."""
from __future__ import annotations

import numpy as np
import pytest

from sioc.controllers.ioc import IOCOptions, SymplecticIOC
from sioc.controllers.limits import StateLimits, resolve_limits
from sioc.controllers.references import Circle
from sioc.errors import OptionsError


def test_posture_weights_without_a_posture_task(arm):
    with pytest.raises(OptionsError, match=r"posture_weight.*posture=False"):
        SymplecticIOC(arm, Circle(), IOCOptions(posture=False, posture_weight=1e6))
    # the serial arm has no redundancy (output rank 2 = m): "auto" leaves the task off
    with pytest.raises(OptionsError, match=r"posture_nominal, posture_damping|posture_damping.*posture_nominal"):
        SymplecticIOC(arm, Circle(), IOCOptions(posture_nominal=np.zeros(2), posture_damping=1.0))
    with pytest.raises(OptionsError, match=r"posture='auto'.*no redundancy"):
        SymplecticIOC(arm, Circle(), IOCOptions(posture_refresh=3))
    SymplecticIOC(arm, Circle(), IOCOptions(posture=True, posture_weight=1e6))     # consistent


def test_lookahead_weight_without_a_reference_rate(arm):
    def path(t):                          # a plain callable: no rate, no symbolic form
        return np.array([np.cos(t), np.sin(t)])
    with pytest.raises(OptionsError, match=r"Qa_hat.*rate"):
        SymplecticIOC(arm, path, IOCOptions(Qa_hat=1e11))
    SymplecticIOC(arm, path, IOCOptions())                    # no look-ahead: the rate is not needed
    SymplecticIOC(arm, Circle(), IOCOptions(Qa_hat=1e11))     # Circle has its rate


def test_state_limits_outside_the_model_files_range():
    pytest.importorskip("yourdfpy")
    from sioc import load_urdf
    from sioc.model.urdf import example_robot_file
    panda = load_urdf(example_robot_file("panda_description/urdf/panda.urdf"),
                      locked_joints=["panda_finger_joint1", "panda_finger_joint2"])
    lo, hi = panda.joint_limits["panda_joint1"].lower, panda.joint_limits["panda_joint1"].upper
    with pytest.raises(OptionsError, match=r"panda_joint1.*outside the joint's range"):
        resolve_limits(StateLimits(position={"panda_joint1": (lo - 0.1, 0.0)}), panda)
    ok = resolve_limits(StateLimits(position={"panda_joint1": (lo + 0.1, hi - 0.1)}, velocity={"panda_joint2": 1.0}),
                        panda)
    assert ok.joints == ("panda_joint1", "panda_joint2")


def test_options_by_group_are_the_flat_options():
    from sioc.controllers.ioc_options import IOCWeights, MeasurementPolicy, PostureTask, SolverSettings
    o = IOCOptions.of(weights=IOCWeights(Q_hat=1e13, Qd_hat=0.0), bounds=(-200.0, 200.0),
                      posture=PostureTask(mode=True, weight=1e6), measurement=MeasurementPolicy(project_tol=1e-6),
                      solver=SolverSettings(eps=1e-8, initial_guess="paper"), input_delay_steps=1)
    assert o == IOCOptions(Q_hat=1e13, Qd_hat=0.0, u_min=-200.0, u_max=200.0, posture=True, posture_weight=1e6,
                           project_tol=1e-6, eps=1e-8, initial_guess="paper", input_delay_steps=1)
    assert o.weights.Q_hat == 1e13 and o.posture_task.weight == 1e6 and o.solver.eps == 1e-8
    assert IOCOptions.of() == IOCOptions()
    with pytest.raises(OptionsError, match="initial_guess"):      # the groups are checked by the options
        IOCOptions.of(solver=SolverSettings(initial_guess="guess"))
