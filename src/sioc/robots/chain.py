"""A spatial N-link chain built on the public model API: the scaling and multi-input test model.

``spatial_chain(k)`` hangs k cylinders (mass ``mass`` kg, length ``link`` m) from the ground by k
actuated revolute joints whose axes alternate between x and y; the output is the tip position
(x, y, z) in m.  Used by ``benchmarks/bench_scaling.py`` (issue 11) and by the tests of the IOC
QP for m = 1..8 inputs.
"""
from __future__ import annotations

from ..errors import ModelError
from ..model import JointTorque, Model, PointOutput, Revolute, RigidBody

__all__ = ["spatial_chain"]


def spatial_chain(k: int, link: float = 0.3, mass: float = 1.0) -> Model:
    """Hanging spatial chain of ``k`` links and ``k`` actuated revolute joints (alternating x / y
    axes), gravity -9.8 m/s^2 along Z; output ``tip``: the last link's end point (3 rows, m)."""
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ModelError(f"spatial_chain: k must be a positive integer number of links, got {k!r}")
    mdl = Model(f"chain{k}", gravity=(0.0, 0.0, -9.8))
    h = link / 2
    for i in range(k):
        mdl.add_body(RigidBody.cylinder(f"l{i}", mass, link, 0.02, (0.0, 0.0, -(i * link + h)),
                                        (1.0, 0.0, 0.0, 0.0)))
    for i in range(k):
        axis = (1.0, 0.0, 0.0) if i % 2 == 0 else (0.0, 1.0, 0.0)
        mdl.add_joint(Revolute(f"J{i}", None if i == 0 else f"l{i - 1}", f"l{i}",
                               point_i=(0.0, 0.0, 0.0) if i == 0 else (0.0, 0.0, -h),
                               point_j=(0.0, 0.0, h), axis_i=axis, axis_j=axis))
        mdl.add_actuator(JointTorque(f"M{i}", joint=f"J{i}"))
    mdl.add_output(PointOutput("tip", f"l{k - 1}", (0.0, 0.0, -h), components=(0, 1, 2)))
    return mdl
