"""A spatial 3-joint arm (base yaw, shoulder and elbow pitch), read from the URDF bundled with
sioc (``sioc/robots/data/spatial3.urdf``, the same file as ``benchmarks/data/spatial3.urdf``).

Not one of the paper's robots: it is issue 12's "unseen" test arm, used by the robustness
studies (``robot = "spatial3"`` in a study spec).  Links: turret 2 kg, upper arm 0.5 m /
1.5 kg, forearm 0.4 m / 1 kg; gravity -9.81 m/s^2 along Z; output ``tip``: the forearm's end
point (3 rows, m).  At q = 0 the arm points along +X, the tip at (0.9, 0, 0.3) m.
"""
from __future__ import annotations

from importlib import resources

from ..model import Model

__all__ = ["spatial_arm3", "SPATIAL3_URDF"]

#: the bundled URDF (a path inside the installed package)
SPATIAL3_URDF = resources.files("sioc.robots") / "data" / "spatial3.urdf"


def spatial_arm3() -> Model:
    """The spatial 3-joint arm of :data:`SPATIAL3_URDF` with the output ``tip`` (m)."""
    from ..model import PointOutput
    from ..model.urdf import load_urdf
    with resources.as_file(SPATIAL3_URDF) as path:
        m = load_urdf(path)
    m.add_output(PointOutput("tip", "fore", (0.4, 0.0, 0.0)))
    return m
