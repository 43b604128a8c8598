"""A closed chain: a planar four-bar (MJCF with ``<connect>``) whose crank angle follows a joint
trajectory (a SciPy quintic spline through waypoints) with the IOC, on the internal plant and on
MuJoCo.

    python examples/fourbar.py            # 4 s, figures and Results in out/fourbar
    python examples/fourbar.py --quick    # 1.2 s, internal plant only (the test suite's form)
"""
from __future__ import annotations

import argparse
import warnings
from pathlib import Path


import sioc
from sioc.controllers.ioc import IOCOptions
from sioc.controllers.references import JointTrajectory
from sioc.experiments.track import run_tracking
from sioc.model import JointOutput

HERE = Path(__file__).resolve().parent


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run on the internal plant only")
    ap.add_argument("--out", default="out/fourbar", help="output folder")
    a = ap.parse_args(argv)
    model = sioc.load_mjcf(HERE / "fourbar.xml")
    model.add_output(JointOutput("crank_angle", "A"))              # rad, zero at the file's pose
    with warnings.catch_warnings():       # the planar loop's out-of-plane rows are dependent: dropped
        warnings.simplefilter("ignore", UserWarning)
        cm = sioc.compile_model(model)
    # crank swing 0 -> 0.4 -> -0.2 -> 0 rad, at rest at the knots' ends (quintic, SciPy)
    ref = JointTrajectory([0.0, 1.0, 2.5, 4.0], [[0.0], [0.4], [-0.2], [0.0]], kind="quintic")
    lo, hi = model.input_bounds
    opts = IOCOptions(Q_hat=1e12, R_hat=1.0, u_min=lo, u_max=hi, eta=0.002)
    init = sioc.consistent_initial_state(cm)
    plants = ("internal",) if a.quick else ("internal", "mujoco")
    runs = run_tracking(cm, ref, init, opts, t_final=1.2 if a.quick else 4.0, plants=plants, out=Path(a.out),
                        after=0.5, error_threshold=1e-3)
    for name, (res, s) in runs.items():
        print(f"{name}: status {res.status}; crank error after 0.5 s {s['joint_error']:.3e} rad; "
              f"bound violations {s['bound_violations']}")
    return runs


if __name__ == "__main__":
    main()
