"""Baselines side by side (paper section V, Tables I-II, Figs 2-3 and 7): the symplectic IOC
against PD + feedforward (the paper's "PID"), NMPC1 and NMPC2, all on the SAME plant,
reference, disturbance and disturbance knowledge, tuned as the paper says:

* IOC and both NMPCs: Q = 1e12 I, R = I, |u| <= 50 N m (arm); Q = 1e13 I, R = I,
  |u| <= 200 N m (delta); eta = 0.002 s; NMPC horizon 5 x 0.002 s;
* PD: Kp = Kd = 30 I2 (arm); Kd = 30 I3, Kp = 1.3e4 diag(5, 1, 1) (delta); both
  feedforwards (gravity compensation, inverse dynamics of the reference).

``sioc reproduce serial`` / ``sioc reproduce delta`` (without ``--no-baselines``) call
:func:`compare_serial` / :func:`compare_delta` into ``<out>/baselines``; every number of the written tables comes from runs made in the same
call (CPU times too: median and p99 of the controller's ``step`` per sampling instant,
measured by :func:`sioc.experiments.closed_loop.run_closed_loop`).  Statistics over 4-20 s,
ordinary RMS (see :mod:`sioc.experiments.metrics` on the printed eq (57)).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..compiled import compile_model
from ..controllers.ioc import PAPER_METHOD
from ..controllers.references import Circle, Helix
from ..controllers.registry import make_controller
from ..errors import SiocError
from ..integrators import StepOptions
from ..plants import InternalPlant
from ..results import atomic_write_text
from ..robots import delta_robot, paper_disturbance, serial_arm
from ..experiments import plots
from ..experiments.closed_loop import run_closed_loop
from ..experiments.metrics import control_stats, tracking_stats
from .serial import PAPER_TABLE_I, PAPER_TABLE_II
from .tables import fmt, markdown_table, write_csv

__all__ = ["compare_serial", "compare_delta", "PAPER_CPU_S", "SERIAL_CONTROLLERS", "DELTA_CONTROLLERS"]

#: the paper's average online CPU time per step (s), section V.A
PAPER_CPU_S = {"PID": 1.20e-5, "NMPC1": 2.86e-4, "NMPC2": 8.11e-4, "IOC": 4.48e-4}
SERIAL_CONTROLLERS = ("IOC", "PD+gravity", "PD+ID", "NMPC1", "NMPC2")
DELTA_CONTROLLERS = ("IOC", "NMPC2", "PD+gravity", "PD+ID")
_PAPER_KEY = {"IOC": "IOC", "PD+gravity": "PID", "PD+ID": "PID", "NMPC1": "NMPC1", "NMPC2": "NMPC2"}


#: comparison label -> controller name in :mod:`sioc.controllers.registry`
_REGISTRY_NAME = {"IOC": "ioc", "PD+gravity": "pd", "PD+ID": "pd", "NMPC1": "nmpc1", "NMPC2": "nmpc2"}


def _options(name, *, Q, bound, known, T, jit) -> dict:
    """The paper's tuning of controller ``name`` (see the module docstring) as registry options.

    The IOC runs the paper's method (:data:`sioc.controllers.ioc.PAPER_METHOD`: the robust
    extensions that are the defaults of IOCOptions switched off), as these baselines reproduce
    the paper's Tables I-II and Figs 2-3, 7."""
    if name == "IOC":
        return dict(PAPER_METHOD, Q_hat=Q, R_hat=1.0, u_min=-bound, u_max=bound, eta=0.002,
                    disturbance_known=known)
    if name in ("PD+gravity", "PD+ID"):      # the paper's gains for the robot (paper_pd_options)
        return dict(feedforward="gravity" if name == "PD+gravity" else "inverse_dynamics",
                    disturbance_known=known, precompute_s=T + 0.01)
    if name == "NMPC1":
        return dict(Q_hat=Q, R_hat=1.0, u_min=-bound, u_max=bound, disturbance_known=known)
    if name == "NMPC2":
        return dict(Q_hat=Q, R_hat=1.0, u_min=-bound, u_max=bound, disturbance_known=known, jit=jit)
    raise ValueError(f"unknown controller {name!r}; valid: {sorted(set(SERIAL_CONTROLLERS) | set(DELTA_CONTROLLERS))}")


def _make(name, cm, reference, *, Q, bound, disturbance, known, T, jit):
    """Controller ``name`` (a label of :data:`SERIAL_CONTROLLERS` / :data:`DELTA_CONTROLLERS`),
    built by :func:`sioc.controllers.registry.make_controller`."""
    opts = _options(name, Q=Q, bound=bound, known=known, T=T, jit=jit)
    return make_controller(_REGISTRY_NAME[name], cm, reference, disturbance=disturbance, **opts)


def _make_plant(kind, cm, disturbance):
    if kind == "internal":
        return InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10), disturbance=disturbance)
    if kind == "joint_space":
        from ..plants.joint_space import JointSpacePlant
        return JointSpacePlant(cm, eta=0.002, disturbance=disturbance)
    raise ValueError(f"unknown plant {kind!r}; valid: ['internal', 'joint_space']")


def _run_stats(res, ctrl, t0, t1, names):
    cpu = res.cpu_s[1:]
    cpu = cpu[np.isfinite(cpu)]
    its = res.iterations[1:]
    return {"tracking": tracking_stats(res, t0, t1), "control": control_stats(res, t0, t1, names),
            "cpu_median_us": float(np.median(cpu) * 1e6) if cpu.size else float("nan"),
            "cpu_p99_us": float(np.percentile(cpu, 99) * 1e6) if cpu.size else float("nan"),
            "cpu_mean_us": float(np.mean(cpu) * 1e6) if cpu.size else float("nan"),
            "iterations_median": float(np.median(its)) if its.size else 0.0,
            "iterations_max": int(its.max()) if its.size else 0,
            "solver_failures": int(getattr(ctrl, "failures", 0)),
            "bound_violations": int(res.bound_violations.sum()),
            "max_abs_u": float(np.abs(res.u[1:]).max()) if len(res.u) > 1 else 0.0,
            "saturated_fraction": float(np.mean(np.any(np.abs(res.u[1:]) >= np.asarray(ctrl.u_max) - 1e-9, axis=1)))
            if len(res.u) > 1 else 0.0,
            "status": res.status, "message": res.message, "wall_time_s": res.metadata.get("wall_time_s")}


def _config_label(plant, known):
    return f"{plant}_{'known' if known else 'unknown'}"


def _serial_tables(stats: dict, names) -> tuple[str, list, list, list]:
    rows1, rows2, rows3 = [], [], []
    ref_cpu = stats.get("PD+gravity", {}).get("cpu_median_us", float("nan"))
    for name, st in stats.items():
        tr, co = st["tracking"], st["control"]
        rows1.append([name] + [fmt(tr[a][k]) for a in ("X", "Y") for k in ("rms_m", "max_abs_m")])
        rows2.append([name] + [fmt(co[j][k], "{:.2f}") for j in names for k in ("rms", "max", "min")])
        rows3.append([name, fmt(st["cpu_median_us"], "{:.1f}"), fmt(st["cpu_p99_us"], "{:.1f}"),
                      fmt(st["cpu_median_us"] / ref_cpu, "{:.2f}"), st["iterations_median"],
                      st["solver_failures"], st["bound_violations"], st["status"]])
    for col, label in (("IOC", "paper IOC"), ("NMPC1", "paper NMPC1 (a)"), ("NMPC2", "paper NMPC2 (b)"),
                       ("PID", "paper PID")):
        p1, p2 = PAPER_TABLE_I[col], PAPER_TABLE_II[col]
        rows1.append([label] + [fmt(p1[a][k]) for a in ("X", "Y") for k in ("rms", "max_abs")])
        rows2.append([label] + [fmt(p2[j][k], "{:.2f}") for j in ("M1", "M2") for k in ("rms", "max", "min")])
        rows3.append([label, fmt(PAPER_CPU_S[col] * 1e6, "{:.1f}"), "", fmt(PAPER_CPU_S[col] / PAPER_CPU_S["PID"], "{:.2f}"),
                      "", "", "", ""])
    return rows1, rows2, rows3


# ------------------------------------------------------------------ figures
_COLORS = {"IOC": "C0", "PD+gravity": "C3", "PD+ID": "C1", "NMPC1": "C2", "NMPC2": "C4"}


def _fig_paths(path, runs, title, limits=None, plane=(0, 1)):
    p = plots.plt()
    fig, ax = p.subplots(figsize=(6.5, 6.2))
    first = next(iter(runs.values()))
    a, b = plane
    ax.plot(first.y_ref[:, a], first.y_ref[:, b], "k--", lw=1.5, label="reference")
    for name, res in runs.items():
        ax.plot(res.y[:, a], res.y[:, b], color=_COLORS.get(name), lw=0.9, label=name)
    ax.set_aspect("equal"); ax.grid(alpha=0.3)
    lab = "XYZ"
    ax.set_xlabel(f"{lab[a]} [m]"); ax.set_ylabel(f"{lab[b]} [m]"); ax.set_title(title)
    if limits:
        ax.set_xlim(*limits[0]); ax.set_ylim(*limits[1])
    ax.legend(fontsize=8, loc="lower left")
    return plots.save(fig, path)


def _fig_errors(path, runs, title):
    p = plots.plt()
    fig, ax = p.subplots(figsize=(10, 4.5))
    for name, res in runs.items():
        e = np.linalg.norm(res.error, axis=1)
        ax.semilogy(res.t[1:], np.maximum(e[1:], 1e-12), color=_COLORS.get(name), lw=0.8, label=name)
    ax.set_xlabel("t [s]"); ax.set_ylabel("|y - y~| [m]"); ax.set_title(title)
    ax.grid(alpha=0.3, which="both"); ax.legend(fontsize=8, ncol=len(runs))
    return plots.save(fig, path)


def _fig_inputs(path, runs, bound, title, names):
    p = plots.plt()
    m = len(names)
    fig, ax = p.subplots(m, 1, figsize=(10, 2.6 * m + 0.6), sharex=True)
    ax = np.atleast_1d(ax)
    for i in range(m):
        for name, res in runs.items():
            ax[i].plot(res.t[1:], res.u[1:, i], color=_COLORS.get(name), lw=0.7, label=name)
        ax[i].axhline(bound, color="r", ls="--", lw=1)
        ax[i].axhline(-bound, color="r", ls="--", lw=1, label=f"bounds +-{bound:g} N m" if i == 0 else None)
        ax[i].set_ylabel(f"{names[i]} [N m]"); ax[i].grid(alpha=0.3)
    ax[0].set_title(title); ax[0].legend(fontsize=8, ncol=len(runs) + 1, loc="upper right")
    ax[-1].set_xlabel("t [s]")
    return plots.save(fig, path)


def _fig_cpu(path, cpu: dict, title):
    p = plots.plt()
    fig, ax = p.subplots(figsize=(8, 3.8))
    names = list(cpu)
    med = [cpu[n][0] for n in names]; p99 = [cpu[n][1] for n in names]
    x = np.arange(len(names))
    ax.bar(x - 0.2, med, 0.4, label="median"); ax.bar(x + 0.2, p99, 0.4, label="p99")
    ax.set_yscale("log"); ax.set_xticks(x); ax.set_xticklabels(names, rotation=15)
    ax.axhline(2000, color="r", ls="--", lw=1, label="sampling period 2 ms")
    ax.set_ylabel("controller step [us]"); ax.set_title(title); ax.grid(alpha=0.3, axis="y"); ax.legend(fontsize=8)
    return plots.save(fig, path)


# ------------------------------------------------------------------ serial arm
def compare_serial(out, *, t_final: float = 20.0, quick: bool = False, plants=("internal", "joint_space"),
                   disturbance_known=(True, False), controllers=SERIAL_CONTROLLERS, progress: bool = True,
                   jit: bool | None = None) -> dict:
    """IOC, PD+gravity, PD+ID, NMPC1, NMPC2 on the serial arm's circle (eq 54) with the
    disturbance of eq (55): every plant x disturbance-knowledge configuration.

    Parameters
    ----------
    out : path
        Output folder (tables ``tables.md`` + CSV, figures, ``summary.json``, runs/).
    t_final : float
        Length of each run (s); statistics over 4 s .. t_final.
    quick : bool
        6 s runs (statistics over 4-6 s), NMPC2 without JIT: for tests.
    plants : tuple of {"internal", "joint_space"}
        The paper's symplectic DAE plant and/or the finer solve_ivp joint-space plant.
    disturbance_known : tuple of bool
        Whether the controllers' models include sigma(t) (the plant always has it).
    controllers : tuple of str
        Subset of :data:`SERIAL_CONTROLLERS`.
    jit : bool, optional
        JIT-compile NMPC2's NLP (default: not quick).

    Returns
    -------
    dict
        The summary (also written to ``summary.json``).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    T = 6.0 if quick else float(t_final)
    t0, t1 = 4.0, T
    jit = (not quick) if jit is None else bool(jit)
    cm = compile_model(serial_arm())
    circle = Circle()
    names = ("M1", "M2")
    summary = {"robot": "serial_arm", "reference": "circle eq (54)", "disturbance": "eq (55)",
               "window_s": [t0, t1], "t_final_s": T, "quick": quick, "configs": {}, "figures": {},
               "paper_cpu_s": PAPER_CPU_S,
               "tuning": {"IOC": "Q=1e12 I2, R=I2, |u|<=50", "NMPC1/NMPC2": "Q=1e12 I2, R=I2, |u|<=50, 5 x 0.002 s",
                          "PD": "Kp=Kd=30 I2, |u|<=50"}}
    md = ["# Baselines side by side - serial arm, circle (eq 54), disturbance (eq 55)\n",
          f"Window {t0:g}-{t1:g} s, ordinary RMS; inputs in N m; CPU = controller step per sampling "
          "instant (median / p99 over the run, same process), ratio = median / PD+gravity median.\n"]
    started = time.perf_counter()
    for plant_kind in plants:
        for known in disturbance_known:
            label = _config_label(plant_kind, known)
            runs, stats = {}, {}
            for name in controllers:
                ctrl = _make(name, cm, circle, Q=1e12, bound=50.0, disturbance=paper_disturbance, known=known,
                             T=T, jit=jit)
                plant = _make_plant(plant_kind, cm, paper_disturbance)
                res = run_closed_loop(ctrl, plant, T, reference=circle, disturbance=paper_disturbance,
                                      progress=progress, desc=f"{name} | {plant_kind} | sigma {'known' if known else 'unknown'}",
                                      metadata={"controller_label": name, "disturbance_known": known})
                res.save(out / "runs" / label / name.replace("+", "_"))
                runs[name] = res
                stats[name] = _run_stats(res, ctrl, t0, t1, names)
            summary["configs"][label] = {"plant": plant_kind, "disturbance_known": known, "controllers": stats}
            r1, r2, r3 = _serial_tables(stats, names)
            h1 = ["controller", "E_x RMS [m]", "E_x max abs [m]", "E_y RMS [m]", "E_y max abs [m]"]
            h2 = ["controller", "M1 RMS", "M1 max", "M1 min", "M2 RMS", "M2 max", "M2 min"]
            h3 = ["controller", "CPU median [us]", "CPU p99 [us]", "ratio to PD", "iterations (median)",
                  "solver failures", "bound violations", "status"]
            md.append(f"\n## Plant `{plant_kind}`, disturbance {'known' if known else 'unknown'} to the controllers\n")
            md.append("\n### Table I - tracking errors\n\n" + markdown_table(r1, h1))
            md.append("\n### Table II - control inputs\n\n" + markdown_table(r2, h2))
            md.append("\n### CPU time per step\n\n" + markdown_table(r3, h3))
            write_csv(out / f"table1_{label}.csv", h1, r1)
            write_csv(out / f"table2_{label}.csv", h2, r2)
            write_csv(out / f"cpu_{label}.csv", h3, r3)
            figs = summary["figures"]
            cfg = f"{plant_kind} plant, sigma {'known' if known else 'unknown'}"
            figs[f"paths_{label}"] = str(_fig_paths(out / f"fig2_paths_{label}.png", runs,
                                                    f"Fig 2 style: tip paths, {cfg}", ((-2.0, 2.0), (-2.0, 2.0))))
            figs[f"errors_{label}"] = str(_fig_errors(out / f"fig3a_errors_{label}.png", runs,
                                                      f"Fig 3a style: tracking error norm, {cfg}"))
            figs[f"inputs_{label}"] = str(_fig_inputs(out / f"fig3b_inputs_{label}.png", runs, 50.0,
                                                      f"Fig 3b style: control inputs, {cfg}", names))
            figs[f"cpu_{label}"] = str(_fig_cpu(out / f"cpu_{label}.png",
                                                {n: (s["cpu_median_us"], s["cpu_p99_us"]) for n, s in stats.items()},
                                                f"controller step time, {cfg}"))
    summary["total_wall_s"] = time.perf_counter() - started
    summary["ordering"] = _ordering(summary)
    atomic_write_text(out / "tables.md", "".join(md))
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def _ordering(summary) -> dict:
    """Controllers sorted by tracking-error norm RMS per configuration (smallest first)."""
    out = {}
    for label, cfg in summary["configs"].items():
        pairs = [(n, s["tracking"]["norm"]["rms_m"]) for n, s in cfg["controllers"].items()]
        pairs = [(n, v) for n, v in pairs if np.isfinite(v)]
        out[label] = [n for n, _ in sorted(pairs, key=lambda p: p[1])]
    return out


# ------------------------------------------------------------------ delta robot
def compare_delta(out, *, t_final: float = 20.0, quick: bool = False, variant: str = "translational",
                  controllers=DELTA_CONTROLLERS, paper_variant: bool = False, progress: bool = True,
                  jit: bool | None = None) -> dict:
    """IOC, NMPC2 and PD (+gravity, +inverse dynamics) on the delta robot's helix (eq 58).

    Q = 1e13 I3, R = I3, |u| <= 200 N m for IOC and NMPC2; PD Kd = 30 I3, Kp = 1.3e4 diag(5, 1, 1).
    ``variant="translational"`` (3 dof, orientation-locked platform) is the comparison;
    ``paper_variant=True`` also runs every controller on the ``"paper"`` variant (9 dof:
    spherical joints everywhere, platform rotation unactuated) and records what happens.

    Returns
    -------
    dict
        The summary (also written to ``summary.json``).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    T = 4.0 if quick else float(t_final)
    t0, t1 = (1.0 if quick else 4.0), T
    jit = (not quick) if jit is None else bool(jit)
    helix = Helix()
    names = ("M1", "M2", "M3")
    variants = [variant] + (["paper"] if paper_variant and variant != "paper" else [])
    cm0 = compile_model(delta_robot(variant=variant))
    t_reach = _reachable_until(cm0, helix, T)
    if t_reach < t1:
        t1 = max(t0 + 0.5, t_reach - 0.002)
    summary = {"robot": "delta", "reference": "helix eq (58)", "window_s": [t0, t1], "t_final_s": T,
               "helix_reachable_until_s": t_reach,
               "quick": quick, "variants": {}, "figures": {},
               "tuning": {"IOC/NMPC2": "Q=1e13 I3, R=I3, |u|<=200", "PD": "Kd=30 I3, Kp=1.3e4 diag(5,1,1), |u|<=200"}}
    md = ["# Baselines side by side - delta robot, helix (eq 58)\n",
          f"Window {t0:g}-{t1:g} s, ordinary RMS; inputs in N m; CPU median / p99 of the controller step.\n",
          f"\nThe helix rises 0.02 m/s; it leaves the reachable workspace of the model at t = {t_reach:.3f} s "
          "(a leg fully stretched), so the statistics stop before it.\n" if t_reach < T else ""]
    for var in variants:
        cm = compile_model(delta_robot(variant=var))
        runs, stats = {}, {}
        for name in controllers:
            try:
                ctrl = _make(name, cm, helix, Q=1e13, bound=200.0, disturbance=None, known=True, T=T, jit=jit)
            except SiocError as exc:      # e.g. a reference outside the workspace
                stats[name] = {"status": "not run", "message": f"{type(exc).__name__}: {exc}"}
                continue
            plant = InternalPlant(cm, StepOptions(eta=0.002, eps=1e-10))
            res = run_closed_loop(ctrl, plant, T, reference=helix, progress=progress,
                                  desc=f"{name} | delta {var}", metadata={"controller_label": name, "variant": var})
            res.save(out / "runs" / var / name.replace("+", "_"))
            runs[name] = res
            st = _run_stats(res, ctrl, t0, t1, names)
            if var == "paper":
                st["platform_rotation_deg_max"] = _platform_rotation_deg(cm, res)
            stats[name] = st
        summary["variants"][var] = {"controllers": stats}
        rows1, rows2, rows3 = [], [], []
        for name, st in stats.items():
            if "tracking" not in st:
                rows1.append([name, "not run", st["message"][:120]]); continue
            tr, co = st["tracking"], st["control"]
            rows1.append([name] + [fmt(tr[a][k]) for a in ("X", "Y", "Z") for k in ("rms_m", "max_abs_m")]
                         + [fmt(tr["norm"]["rms_m"])])
            rows2.append([name] + [fmt(co[j][k], "{:.2f}") for j in names for k in ("rms", "max", "min")])
            rows3.append([name, fmt(st["cpu_median_us"], "{:.1f}"), fmt(st["cpu_p99_us"], "{:.1f}"),
                          st["iterations_median"], st["solver_failures"], st["bound_violations"],
                          fmt(st["saturated_fraction"], "{:.3f}"), st["status"]]
                         + ([fmt(st.get("platform_rotation_deg_max", float("nan")), "{:.2f}")] if var == "paper" else []))
        h1 = ["controller"] + [f"E_{a} {k}" for a in "XYZ" for k in ("RMS [m]", "max abs [m]")] + ["norm E RMS [m]"]
        h2 = ["controller"] + [f"{j} {k}" for j in names for k in ("RMS", "max", "min")]
        h3 = (["controller", "CPU median [us]", "CPU p99 [us]", "iterations (median)", "solver failures",
               "bound violations", "saturated fraction", "status"] + (["platform rotation max [deg]"] if var == "paper" else []))
        md.append(f"\n## Variant `{var}`\n\n### Tracking errors\n\n" + markdown_table(rows1, h1)
                  + "\n### Control inputs\n\n" + markdown_table(rows2, h2) + "\n### CPU, solver, bounds\n\n" + markdown_table(rows3, h3))
        if runs:
            figs = summary["figures"]
            figs[f"paths_{var}"] = str(_fig_paths(out / f"fig7a_paths_xy_{var}.png", runs,
                                                  f"Fig 7a style: platform centroid (X-Y), delta {var}"))
            figs[f"errors_{var}"] = str(_fig_errors(out / f"errors_{var}.png", runs,
                                                    f"tracking error norm, delta {var}"))
            figs[f"inputs_{var}"] = str(_fig_inputs(out / f"fig7b_inputs_{var}.png", runs, 200.0,
                                                    f"Fig 7b style: control inputs, delta {var}", names))
    atomic_write_text(out / "tables.md", "".join(md))
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def _reachable_until(cm, reference, T, dt=0.01) -> float:
    """First time (s, to dt) at which the IK of ``reference`` fails, or T if it never does."""
    from ..compiled.inverse_kinematics import inverse_kinematics
    from ..compiled.joint_coordinates import reference_configuration
    from ..errors import WorkspaceError
    q = reference_configuration(cm)
    for t in np.arange(0.0, T + 1e-9, dt):
        try:
            q = inverse_kinematics(cm, reference(t), q, check_singular=False, tol=1e-11)
        except WorkspaceError:
            return float(t)
    return float(T)


def _platform_rotation_deg(cm, res) -> float:
    """Largest rotation (deg) of the platform from its initial orientation along a run."""
    from ..model import quaternion as quat
    b = cm.model.body_index("platform")
    e0 = res.q[0, 7 * b + 3:7 * b + 7]
    A0 = quat.rotation_matrix(e0 / np.linalg.norm(e0))
    worst = 0.0
    for q in res.q[::25]:
        e = q[7 * b + 3:7 * b + 7]
        R = A0.T @ quat.rotation_matrix(e / np.linalg.norm(e))
        worst = max(worst, float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))))
    return worst
