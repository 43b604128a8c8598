"""Issue 12 targets of the IOC's defaults, measured (not a unit test).

The defaults of ``IOCOptions`` are the extensions chosen by the closed-loop analysis
(Qd_hat = 0.5 eta^2 Q_hat, soft start 1.0 s); ``IOCOptions.paper`` is the paper's method.  For
every bundled robot (``sioc.robots``: the serial arm on the circle of eq 54/55, the delta
(translational) on the helix of eq 58, ``spatial_chain(3)`` on a tilted circle about a bent
posture (0.5, 0.8, 1.5) rad) and a spatial 3-joint arm of our own (benchmarks/data/spatial3.urdf, a tilted circle):

* chatter: RMS second difference of u after 1 s (N m), internal symplectic plant, started
  at rest at the path's start point, for every Q_hat/R_hat in 1e10 ... 1e14;
* tracking: RMS output error over the last second (m), same runs, and the ratio
  defaults / paper (target <= 2); also from an on-path start (the path's position and velocity);
* start-up: first input from an on-path start against the path's peak torque (max |u| of
  the defaults run after 1.5 s), target <= 1.05;
* model error: MuJoCo co-simulation (serial arm and delta) with mass_scale 0.8 ... 1.2:
  saturated steps and max error after 1 s (target: none, and <= 1e-4 m).

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/robustness_targets.py [--quick] [--json out.json]
[--robots serial_arm,delta,spatial_chain3,spatial3] [--no-mujoco]``
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def spatial_arm():
    from sioc import load_urdf
    from sioc.model import PointOutput
    m = load_urdf(HERE / "data" / "spatial3.urdf")
    m.add_output(PointOutput("tip", "fore", (0.4, 0.0, 0.0)))
    return m


def spatial_reference():
    from sioc.controllers.references import CallableReference
    c = np.array([0.6, 0.0, 0.5])

    def f(t):
        return c + np.array([0.1 * np.cos(t), 0.1 * np.sin(t), 0.05 * np.sin(t)])
    return CallableReference(f, 3, "tilted circle")


def chain_reference(cm):
    """A tilted circle (radius 0.05 m, 1 rad/s) of the tip of spatial_chain(3) about its point at
    the bent posture (0.5, 0.8, 1.5) rad (the hanging posture is singular, and at (0.4, 0.6, 0.5) rad
    the circle passes near the reach limit: 0.03 m error at every weight); returns (ref, q there)."""
    from sioc.controllers.references import CallableReference
    from sioc.dynamics import state_from_joint_coordinates
    qb, _ = state_from_joint_coordinates(cm, [0.5, 0.8, 1.5])
    c = np.array(cm.output(qb)).ravel()

    def f(t):
        return c + np.array([0.05 * (np.cos(t) - 1.0), 0.05 * np.sin(t), 0.025 * np.sin(t)])
    return CallableReference(f, 3, "tilted circle"), qb


def robots():
    from sioc.compiled import compile_model
    from sioc.controllers.references import Circle, Helix
    from sioc.robots import paper_disturbance
    from sioc.robots import delta_robot, serial_arm, spatial_chain
    chain = compile_model(spatial_chain(3))
    chain_ref, chain_q = chain_reference(chain)
    return {
        "serial_arm": dict(cm=compile_model(serial_arm()), ref=Circle(), dist=paper_disturbance, bound=50.0),
        "delta": dict(cm=compile_model(delta_robot(variant="translational")), ref=Helix(), dist=None, bound=200.0),
        "spatial_chain3": dict(cm=chain, ref=chain_ref, dist=None, bound=50.0, q_guess=chain_q),
        "spatial3": dict(cm=compile_model(spatial_arm()), ref=spatial_reference(), dist=None, bound=50.0),
    }


def start_state(cm, ref, moving: bool, q_guess=None):
    from sioc.analysis.closed_loop import path_state
    from sioc.compiled import consistent_initial_state
    q, qd = path_state(cm, ref, 0.0, q_guess)
    return consistent_initial_state(cm, q, qd if moving else np.zeros_like(qd), 0.0)


def run(rb, opts, T, init, plant="internal", mass_scale=1.0):
    from sioc.controllers.ioc import SymplecticIOC
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.integrators import StepOptions
    from sioc.plants import InternalPlant
    cm, ref, dist = rb["cm"], rb["ref"], rb["dist"]
    if plant == "internal":
        p = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10), disturbance=dist, initial_state=init)
    else:
        from sioc.plants.mujoco_plant import MujocoPlant
        p = MujocoPlant(cm, disturbance=dist, u_bound=rb["bound"], mass_scale=mass_scale, initial_state=init)
    ctrl = SymplecticIOC(cm, ref, opts, disturbance=dist)
    return run_closed_loop(ctrl, p, T, disturbance=dist)


def metrics(res, bound, t0=1.0):
    u, t = res.u[1:], res.t[1:]
    sel = t > t0 + 1e-9
    d2 = np.diff(u[sel], 2, axis=0)
    err = np.linalg.norm(res.error, axis=1)
    last = res.t > res.t[-1] - 1.0
    return {"status": str(res.status),
            "chatter_Nm": float(np.sqrt((d2 ** 2).sum(1).mean())) if d2.size else float("nan"),
            "max_err_after_1s_m": float(err[res.t > t0].max()),
            "rms_err_last_1s_m": float(np.sqrt((err[last] ** 2).mean())),
            "saturated_steps_after_1s": int(np.sum(np.any(np.abs(u[sel]) >= bound * (1 - 1e-12), axis=1))),
            "u_first_abs_max": float(np.abs(u[0]).max())}


def _safe(fn):
    try:
        return fn()
    except Exception as exc:       # a failed run is a measured outcome
        return {"status": f"failed: {type(exc).__name__}: {exc}"[:200]}


def _ratio(a, b, key="rms_err_last_1s_m"):
    try:
        return float(a[key] / b[key])
    except (KeyError, TypeError, ZeroDivisionError):
        return float("nan")


def main(argv):
    from sioc.controllers.ioc import IOCOptions
    quick = "--quick" in argv
    T = 2.5 if quick else 4.0
    out = {"T_s": T}
    R = robots()
    ratios = [1e10, 1e12, 1e14] if quick else [1e10, 1e11, 1e12, 1e13, 1e14]
    only = argv[argv.index("--robots") + 1].split(",") if "--robots" in argv else list(R)
    for name in only:
        rb = R[name]
        b = rb["bound"]
        rest = start_state(rb["cm"], rb["ref"], moving=False, q_guess=rb.get("q_guess"))
        moving = start_state(rb["cm"], rb["ref"], moving=True, q_guess=rb.get("q_guess"))
        rows = []
        for Q in ratios:
            row = {"Q_over_R": Q}
            for key, o in (("paper", IOCOptions.paper(Q_hat=Q, u_min=-b, u_max=b)),
                           ("default", IOCOptions(Q_hat=Q, u_min=-b, u_max=b))):
                row[key] = _safe(lambda: metrics(run(rb, o, T, rest), b))
                row[key + "_on_path"] = _safe(lambda: metrics(run(rb, o, T, moving), b))
            row["error_ratio_default_over_paper"] = _ratio(row["default"], row["paper"])
            row["error_ratio_default_over_paper_on_path"] = _ratio(row["default_on_path"], row["paper_on_path"])
            rows.append(row)
            print(name, f"{Q:.0e}", {k: row[k] for k in ("paper", "default", "error_ratio_default_over_paper",
                                                          "error_ratio_default_over_paper_on_path")}, flush=True)
        out[name] = {"sweep_from_rest": rows}
        o = IOCOptions(Q_hat=1e13, u_min=-b, u_max=b)
        ref_run = run(rb, o, T, moving)
        peak = float(np.abs(ref_run.u[1:][ref_run.t[1:] > 1.5]).max())
        out[name]["start_on_path"] = {"first_input_abs_max": float(np.abs(ref_run.u[1]).max()),
                                      "path_peak_torque": peak,
                                      "ratio": float(np.abs(ref_run.u[1]).max() / peak),
                                      "paper_ratio": float(np.abs(run(rb, IOCOptions.paper(Q_hat=1e13, u_min=-b, u_max=b),
                                                                      0.01, moving).u[1]).max() / peak)}
        print(name, "start", out[name]["start_on_path"], flush=True)
        if name in ("serial_arm", "delta") and "--no-mujoco" not in argv:
            mj = []
            for ms in ([0.8, 1.2] if quick else [0.8, 0.9, 1.0, 1.1, 1.2]):
                for key, oo in (("paper", IOCOptions.paper(Q_hat=1e13, u_min=-b, u_max=b)),
                                ("default", IOCOptions(Q_hat=1e13, u_min=-b, u_max=b))):
                    r = _safe(lambda: metrics(run(rb, oo, T, rest, plant="mujoco", mass_scale=ms), b))
                    mj.append({"mass_scale": ms, "options": key, **r})
                    print(name, "mujoco", mj[-1], flush=True)
            out[name]["mujoco_mass_error"] = mj
    if "--json" in argv:
        Path(argv[argv.index("--json") + 1]).write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
