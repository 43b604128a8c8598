"""The virtual experiment (paper sec. V.B, Fig 5) with MuJoCo in place of V-rep.

The symplectic IOC runs through its ``step()`` API against :class:`MujocoPlant`
(the model exported to MJCF, advanced by MuJoCo's own integrator, the state mapped
back at every sampling instant) and, side by side, against the internal symplectic
plant of the numerical reproduction.  :func:`cosim_serial` covers the serial arm
(sec. V.A: circle of eq 54 with the eq 55 disturbances known to the controller,
random path; both actuation layouts), :func:`cosim_delta` the delta robot (helix
of eq 58 for 15 s, Q = 1e13 I3, R = I3, |u| <= 200 N m).  Each writes
``summary.json``, Markdown tables, PNG figures, MuJoCo renderings and an animation.

Robustness cases (MuJoCo plant only, controller unchanged): plant masses +-10 %,
measurement noise 1e-5 m (orientations 1e-5 rad, velocities 1e-4 m/s and rad/s),
actuators saturating at 80 % of the controller's bound, joint dry friction.  They are
the study specs ``cosim_robustness_serial`` / ``cosim_robustness_delta``
(:data:`ROBUSTNESS_SPECS`; ``studies/<name>.toml`` in a checkout, rerun with
``sioc study studies/<name>.toml``), run through :func:`sioc.studies.run_study` in this
process into ``<out>/robustness_study``; the tables and figures are drawn from the
study's rows and saved Results.  Tracking errors are reported on the *true* MuJoCo
state (and, for noise, also on the measured one).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..compiled import compile_model
from ..errors import SiocError
from ..controllers.ioc import IOCOptions, SymplecticIOC
from ..controllers.references import Circle, Helix, RandomPath
from ..integrators import StepOptions
from ..plants import InternalPlant
from ..plants.mujoco_plant import MujocoPlant
from ..results import atomic_write_text
from ..robots import delta_robot, paper_disturbance, serial_arm
from ..experiments import plots
from ..experiments.closed_loop import run_closed_loop
from ..experiments.metrics import control_stats, tracking_stats
from .tables import fmt, markdown_table
from .uncontrolled import prepare_output_dir

__all__ = ["cosim_serial", "cosim_delta", "cosim_delta_controllers", "FIG7_MUJOCO_CONTROLLERS", "run_pair", "render_scene",
           "ROBUSTNESS_SPECS", "run_robustness_study", "PAPER_DELTA_VIRTUAL_ERROR_M"]

class MujocoUnavailableError(SiocError, RuntimeError):
    """The co-simulation needs the optional package ``mujoco``, which cannot be imported."""


def _require_mujoco() -> None:
    try:
        import mujoco  # noqa: F401
    except ImportError as exc:
        raise MujocoUnavailableError(f"cosim needs the Python package 'mujoco' (pip install mujoco): {exc}") from None


#: The paper's statement on its V-rep virtual experiment of the delta robot (sec. V.B)
PAPER_DELTA_VIRTUAL_ERROR_M = 1e-3

#: robot -> the shipped study spec of its co-simulation robustness cases (:func:`sioc.studies.shipped_spec`)
ROBUSTNESS_SPECS = {"serial_arm": "cosim_robustness_serial", "delta": "cosim_robustness_delta"}


def _case_name(params) -> str:
    """Label of a robustness case from its deviations from the nominal CaseParams
    ("masses +10%", "noise 1e-5 m", "actuator 80%", "friction", or "name=value, ...")."""
    from ..studies import CaseParams
    nominal = CaseParams()
    parts = []
    for k in ("mass_scale", "inertia_scale", "noise_std", "actuator_limit", "actuator_gain", "friction",
              "damping", "delay_steps"):
        v = getattr(params, k)
        if v == getattr(nominal, k):
            continue
        parts.append({"mass_scale": lambda: f"masses {100 * (v - 1):+.0f}%", "noise_std": lambda: f"noise {v:g} m".replace("e-0", "e-"),
                      "actuator_limit": lambda: f"actuator {100 * v:.0f}%", "friction": lambda: "friction"}
                     .get(k, lambda: f"{k}={v:g}")())
    return ", ".join(parts) or "nominal"


def run_robustness_study(robot: str, out, *, t_final: float | None = None, window_s: float | None = None,
                         progress: bool = False):
    """Run the shipped robustness spec of ``robot`` (:data:`ROBUSTNESS_SPECS`) in this process
    into ``out`` (a study directory, rewritten).  ``t_final`` / ``window_s`` (s) replace the
    spec's run length and error window start (the quick mode).  Returns (spec, {case name: (CaseParams, row dict, Result)},
    StudyReport); each Result has ``y_true``, ``error_true``, ``u_applied`` and a NaN
    ``advance_s`` (plant timings are not recorded by a study case)."""
    from ..results import Result
    from ..studies import StudyStore, load_spec, run_study
    from ..studies.spec import shipped_spec
    spec = load_spec(shipped_spec(ROBUSTNESS_SPECS[robot]))
    base = {k: float(v) for k, v in (("t_final", t_final), ("window_s", window_s)) if v is not None}
    if base:
        spec = spec.with_base(**base)
    rep = run_study(spec, out, executor="inprocess", overwrite=True, progress=progress)
    store = StudyStore(out)
    rows = {r["key"]: r for r in store.rows()}
    cases = {}
    for c in spec.cases():
        res = Result.load(store.results_dir / c.key())
        res = res.with_arrays(advance_s=np.full(len(res.t), np.nan))
        cases[_case_name(c)] = (c, rows[c.key()], res)
    return spec, cases, rep


def _deviations(params) -> dict:
    """The parameters of a case that differ from the nominal CaseParams."""
    from ..studies import CaseParams
    nominal = CaseParams()
    return {k: getattr(params, k) for k in ("mass_scale", "inertia_scale", "noise_std", "actuator_limit",
                                            "actuator_gain", "friction", "damping", "delay_steps")
            if getattr(params, k) != getattr(nominal, k)}


def _study_info(spec, rep, sdir) -> dict:
    """Where the robustness cases came from, and the command that reruns them."""
    return {"spec": str(spec.source), "study_dir": str(sdir), "cases": rep.total, "wall_s": rep.wall_s,
            "by_status": rep.by_status,
            "command": f"sioc study studies/{Path(spec.source).name} --out results/studies/{spec.name}"}


def _check_study_mujoco(integrator, substeps):
    """The robustness specs run MujocoPlant's defaults (RK4, 10 substeps per period)."""
    if (integrator, substeps) != ("RK4", 10):
        from ..errors import OptionsError
        raise OptionsError(f"the robustness study cases run MuJoCo RK4 with 10 substeps (the spec); got "
                           f"integrator={integrator!r}, substeps={substeps!r}: pass robustness=False")


def _tag(name: str) -> str:
    name = name.replace("+", "plus").replace("-", "minus").replace("%", "pct")
    return "".join(c if c.isalnum() else "_" for c in name).strip("_").lower()


def run_mujoco(cm, reference, opts: IOCOptions, t_final: float, *, disturbance=None, progress=False,
               desc=None, **plant_kw):
    """IOC against :class:`MujocoPlant`; the Result gets the true outputs and plant timings."""
    bound = np.maximum(np.abs(np.asarray(opts.u_min, float)), np.abs(np.asarray(opts.u_max, float)))
    plant = MujocoPlant(cm, eta=opts.eta, disturbance=disturbance, u_bound=bound, **plant_kw)
    ctrl = SymplecticIOC(cm, reference, opts, disturbance=disturbance)
    res = run_closed_loop(ctrl, plant, t_final, disturbance=disturbance, progress=progress, desc=desc,
                          metadata={"plant_options": plant.options, "Q_hat": str(opts.Q_hat),
                                    "R_hat": str(opts.R_hat), "bound": float(np.max(bound))})
    N = len(res.t)
    hist = plant.history()
    y_true = np.full_like(res.y, np.nan)
    n = min(N, len(hist["y"]))
    y_true[:n] = hist["y"][:n]
    adv = np.full(N, np.nan)
    a = np.array(plant.advance_s[:N - 1])
    adv[1:1 + len(a)] = a
    ua = np.full_like(res.u, np.nan)
    ua[1:1 + len(hist["u_applied"][:N - 1])] = hist["u_applied"][:N - 1]
    res = res.with_arrays(y_true=y_true, error_true=y_true - res.y_ref, advance_s=adv, u_applied=ua)
    res.metadata["projections"] = int(ctrl.projections)
    return res, plant


def run_internal(cm, reference, opts: IOCOptions, t_final: float, *, disturbance=None, progress=False,
                 desc=None):
    """IOC against the internal symplectic plant (the numerical reproduction)."""
    ctrl = SymplecticIOC(cm, reference, opts, disturbance=disturbance)
    plant = InternalPlant(cm, StepOptions(eta=opts.eta, eps=1e-10), disturbance=disturbance)
    res = run_closed_loop(ctrl, plant, t_final, disturbance=disturbance, progress=progress, desc=desc,
                          metadata={"Q_hat": str(opts.Q_hat), "R_hat": str(opts.R_hat)})
    return res.with_arrays(y_true=res.y, error_true=res.error, advance_s=np.full(len(res.t), np.nan),
                           u_applied=res.u)


def run_pair(cm, reference, opts, t_final, *, disturbance=None, progress=False, label="", **plant_kw):
    """(internal Result, MuJoCo Result, MujocoPlant) for one task."""
    ri = run_internal(cm, reference, opts, t_final, disturbance=disturbance, progress=progress,
                      desc=f"{label} internal")
    rm, plant = run_mujoco(cm, reference, opts, t_final, disturbance=disturbance, progress=progress,
                           desc=f"{label} MuJoCo", **plant_kw)
    return ri, rm, plant


def _stats(res, t0, t1, names, bound, plant_bound=None):
    """Statistics of one co-simulation run over [t0, t1] (s); ``plant_bound`` (N m) where the
    plant's actuators saturate (default: from the run's ``plant_options`` metadata)."""
    ts = tracking_stats(res, t0, t1)
    true = tracking_stats(res.with_arrays(error=res.error_true), t0, t1)
    u = res.u[1:]
    adv = res.advance_s[np.isfinite(res.advance_s)]
    ua = res.u_applied[1:]
    po = res.metadata.get("plant_options")
    if plant_bound is not None:
        plant_bound = np.broadcast_to(np.asarray(plant_bound, float), u.shape[1:])
    else:
        plant_bound = (np.asarray(po["u_bound"], float) * po["actuator_scale"]) if po else np.full(u.shape[1:], np.inf)
    sat = (np.abs(ua) >= plant_bound * (1 - 1e-12)) if ua.size else np.zeros((0, 1), bool)
    w = (res.t >= t0 - 1e-9) & (res.t <= t1 + 1e-9)
    wsat = sat[w[1:]] if ua.size else sat
    return {"status": res.status, "message": res.message, "steps": int(res.metadata["steps"]),
            "t_end_s": float(res.t[-1]),
            "tracking_measured": ts, "tracking_true": true,
            "max_true_error_after_1s_m": (float(np.nanmax(np.linalg.norm(res.error_true[res.t >= 1.0], axis=1)))
                                          if np.any(res.t >= 1.0) else float("nan")),
            "first_time_true_error_above_1e-3_m_s": _first_above(res.t, res.error_true, 1e-3, after=0.5),
            "first_time_true_error_above_1e-4_m_s": _first_above(res.t, res.error_true, 1e-4, after=1.0),
            "control": control_stats(res, t0, t1, names),
            "max_abs_u": float(np.abs(u).max()) if u.size else 0.0,
            "bound_violations": int(res.metadata["bound_violations"]),
            "bounds_held": bool(res.metadata["bound_violations"] == 0 and (not u.size or np.abs(u).max() <= bound + 1e-9)),
            "plant_bound_Nm": plant_bound.tolist(),
            "max_abs_u_applied": float(np.nanmax(np.abs(ua))) if ua.size else 0.0,
            "fraction_of_steps_plant_saturated": float(np.mean(np.any(sat, axis=1))) if sat.size else 0.0,
            "fraction_of_steps_plant_saturated_in_window": (float(np.mean(np.any(wsat, axis=1)))
                                                            if wsat.size else 0.0),
            "first_unsaturated_time_s": _first_free(res.t[1:], sat),
            "newton_iterations_median": float(np.median(res.iterations[1:])) if len(res.t) > 1 else float("nan"),
            "newton_iterations_max": int(res.iterations.max()),
            "newton_iterations_median_after_1s": (float(np.median(res.iterations[res.t >= 1.0]))
                                                  if np.any(res.t >= 1.0) else float("nan")),
            "max_abs_phi": float(np.nanmax(res.phi_max)) if len(res.t) > 1 else 0.0,
            "max_abs_phi_in_window": float(np.nanmax(res.phi_max[w])) if np.any(w) else float("nan"),
            "controller_step_median_us": float(np.nanmedian(res.cpu_s) * 1e6) if len(res.t) > 1 else float("nan"),
            "plant_advance_median_us": float(np.median(adv) * 1e6) if adv.size else None,
            "plant_advance_p99_us": float(np.percentile(adv, 99) * 1e6) if adv.size else None,
            "projections": res.metadata.get("projections"),
            "wall_time_s": float(res.metadata["wall_time_s"])}


def _first_above(t, err, level, after):
    """First time >= ``after`` with |err| > level (None if never)."""
    e = np.linalg.norm(err, axis=1)
    k = np.flatnonzero((t >= after) & ~(e <= level))
    return float(t[k[0]]) if k.size else None


def _first_free(t, sat):
    """Time after which the plant never saturates again (0 if it never does)."""
    if not sat.size or not np.any(sat):
        return 0.0
    last = int(np.flatnonzero(np.any(sat, axis=1))[-1])
    return float(t[last + 1]) if last + 1 < len(t) else float("inf")


# ---------------------------------------------------------------------------------- rendering
def _gl_context(width, height):
    """An offscreen OpenGL context: EGL, then OSMesa (None if neither works)."""
    errors = []
    for backend in ("egl", "osmesa"):
        try:
            if backend == "egl":
                from mujoco.egl import GLContext
            else:
                from mujoco.osmesa import GLContext
            ctx = GLContext(width, height)
            ctx.make_current()
            return ctx, backend, errors
        except Exception as exc:  # noqa: BLE001 - any failure of a GL backend means "try the next"
            errors.append(f"{backend}: {type(exc).__name__}: {exc}")
    return None, None, errors


def render_scene(plant: MujocoPlant, qs, *, trail=None, reference=None, width=640, height=480,
                 distance=None, azimuth=135.0, elevation=-25.0, lookat=None):
    """Render the MuJoCo scene at sioc coordinates ``qs`` (k, n) offscreen.

    ``trail`` / ``reference`` (N, 3) or (N, 2) are drawn as small spheres (orange / grey).
    Returns (images list of (height, width, 3) uint8, backend name) or raises RuntimeError
    when no offscreen OpenGL backend is available.
    """
    import mujoco
    if os.environ.get("MUJOCO_GL", "").lower() in ("disable", "disabled", "off", "false", "0"):
        raise RuntimeError("offscreen rendering disabled by MUJOCO_GL")
    ctx, backend, errors = _gl_context(width, height)
    if ctx is None:
        raise RuntimeError("no offscreen OpenGL backend: " + "; ".join(errors))
    m = plant.mj_model
    d = mujoco.MjData(m)
    try:
        con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        scene = mujoco.MjvScene(m, maxgeom=4000)
        cam = mujoco.MjvCamera()
        opt = mujoco.MjvOption()
        pert = mujoco.MjvPerturb()
        pts = [plant.map.layout.q_ref.reshape(-1, 7)[:, :3]]
        if reference is not None:
            r = np.asarray(reference, float)
            pts.append(np.column_stack([r, np.zeros(len(r))]) if r.shape[1] == 2 else r)
        pts = np.vstack(pts)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        cam.lookat[:] = (lo + hi) / 2 if lookat is None else lookat
        ext = max(np.ptp(pts, axis=0).max(), 0.2)
        cam.distance = 2.4 * ext if distance is None else distance
        cam.azimuth, cam.elevation = azimuth, elevation
        rect = mujoco.MjrRect(0, 0, width, height)
        images = []

        def dots(pts, rgba, size):
            if pts is None:
                return
            pts = np.asarray(pts, float)
            if pts.shape[1] == 2:
                pts = np.column_stack([pts, np.zeros(len(pts))])
            stride = max(1, len(pts) // 150)
            for p in pts[::stride]:
                if scene.ngeom >= scene.maxgeom:
                    break
                mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                                    np.array([size, 0, 0]), p, np.eye(3).ravel(), np.array(rgba, np.float32))
                scene.ngeom += 1

        for k, q in enumerate(qs):
            d.qpos[:] = plant.map.qpos(q)
            mujoco.mj_forward(m, d)
            mujoco.mjv_updateScene(m, d, opt, pert, cam, mujoco.mjtCatBit.mjCAT_ALL, scene)
            dots(reference, (0.5, 0.5, 0.5, 0.6), 0.003 * ext)
            if trail is not None:
                dots(trail[k] if isinstance(trail, list) else trail, (1.0, 0.45, 0.0, 1.0), 0.004 * ext)
            mujoco.mjr_render(rect, scene, con)
            rgb = np.zeros((height, width, 3), np.uint8)
            mujoco.mjr_readPixels(rgb, None, rect, con)
            images.append(np.flipud(rgb).copy())
        return images, backend
    finally:
        try:
            ctx.free()
        except Exception:  # noqa: BLE001
            pass


def _render_outputs(out: Path, plant, res, times, *, label, planar, limits, fps=12, anim_T=None):
    view = dict(azimuth=90.0, elevation=-89.9) if planar else dict(azimuth=135.0, elevation=-20.0)
    """Still images at ``times`` and a GIF: MuJoCo offscreen, else matplotlib; says which."""
    from PIL import Image
    info = {"times_s": list(times)}
    idx = [int(np.argmin(np.abs(res.t - tt))) for tt in times if tt <= res.t[-1] + 1e-9]
    Tan = res.t[-1] if anim_T is None else min(anim_T, res.t[-1])
    every = max(1, int(round(1.0 / (fps * (res.t[1] - res.t[0])))))
    aidx = np.arange(0, int(np.searchsorted(res.t, Tan + 1e-9)), every)
    yt = res.y_true
    try:
        imgs, backend = render_scene(plant, [res.q[k] for k in idx], trail=[yt[:k + 1] for k in idx],
                                     reference=res.y_ref, **view)
        paths = []
        for k, img in zip(idx, imgs):
            p = out / f"{label}_mujoco_t{res.t[k]:.2f}s.png"
            Image.fromarray(img).save(p)
            paths.append(str(p))
        frames, _ = render_scene(plant, [res.q[k] for k in aidx], trail=[yt[:k + 1] for k in aidx],
                                 reference=res.y_ref, width=480, height=360, **view)
        gif = out / f"{label}_mujoco.gif"
        Image.fromarray(frames[0]).save(gif, save_all=True, append_images=[Image.fromarray(f) for f in frames[1:]],
                                        duration=int(1000 / fps), loop=0)
        info.update({"renderer": f"MuJoCo offscreen OpenGL ({backend})", "images": paths, "animation": str(gif)})
    except (RuntimeError, ImportError, OSError, ValueError) as exc:
        info["renderer"] = f"matplotlib fallback (MuJoCo offscreen rendering unavailable: {exc})"
        p = plots.plt()
        paths = []
        for k in idx:
            fig = p.figure(figsize=(5, 5))
            ax = fig.add_subplot(111) if planar else fig.add_subplot(111, projection="3d")
            plots.plot_mechanism(ax, plant.model, res.q[k], planar=planar)
            ax.set_title(f"{label}, t = {res.t[k]:.2f} s")
            paths.append(str(plots.save(fig, out / f"{label}_skeleton_t{res.t[k]:.2f}s.png")))
        try:
            gif = plots.animate_mechanism(plant.model, res.window(0, Tan), out / f"{label}_skeleton.gif", fps=fps,
                                          planar=planar, trail=yt, reference=res.y_ref, title=label,
                                          limits=limits)
            info["animation"] = str(gif)
        except (ImportError, RuntimeError, ValueError) as exc2:
            info["animation"] = f"not written: {exc2}"
        info["images"] = paths
    return info


# ---------------------------------------------------------------------------------- figures
def _fig_serial(out, runs, bound):
    p = plots.plt()
    fig, ax = p.subplots(1, 2, figsize=(12, 5.5))
    for a, key, title in ((ax[0], "circle", "circle (eq 54)"), (ax[1], "random", "random path")):
        ri, rm = runs[key]
        a.plot(ri.y_ref[:, 0], ri.y_ref[:, 1], "k--", lw=1.2, label="reference")
        a.plot(ri.y[:, 0], ri.y[:, 1], color="C0", lw=1.4, label="IOC + internal plant")
        a.plot(rm.y_true[:, 0], rm.y_true[:, 1], color="C1", lw=0.8, label="IOC + MuJoCo")
        a.set_aspect("equal"); a.set_xlabel("X [m]"); a.set_ylabel("Y [m]")
        a.set_title(f"Fig 2 (co-simulation): {title}"); a.legend(fontsize=8, loc="lower left"); a.grid(alpha=0.3)
    paths = [plots.save(fig, out / "fig2_paths_cosim.png")]
    ri, rm = runs["circle"]
    fig, ax = p.subplots(3, 1, figsize=(10, 9), sharex=True)
    for i, lab in enumerate(("E_x", "E_y")):
        ax[i].plot(ri.t, ri.error[:, i], lw=1.2, label=f"{lab} internal")
        ax[i].plot(rm.t, rm.error_true[:, i], lw=0.8, label=f"{lab} MuJoCo")
        tz = 4.0 if ri.t[-1] > 4.0 else ri.t[-1] / 2
        w = ri.t >= tz
        if np.any(w):
            lim = 1.3 * max(np.abs(ri.error[w, i]).max(), np.nanmax(np.abs(rm.error_true[rm.t >= tz, i])))
            ax[i].set_ylim(-lim, lim)
        ax[i].set_ylabel("tracking error [m]"); ax[i].legend(fontsize=8); ax[i].grid(alpha=0.3)
    ax[0].set_title("Fig 3a (co-simulation): tracking errors on the circle (y-axis zoomed to the window)")
    for i in range(2):
        ax[2].plot(ri.t[1:], ri.u[1:, i], lw=1.6, color=f"C{i}", label=f"M{i+1} internal")
        ax[2].plot(rm.t[1:], rm.u[1:, i], "--", lw=0.8, color="k" if i == 0 else "0.45", label=f"M{i+1} MuJoCo")
    ax[2].axhline(bound, color="r", ls="--", lw=1); ax[2].axhline(-bound, color="r", ls="--", lw=1)
    ax[2].set_ylabel("input [N m]"); ax[2].set_xlabel("t [s]"); ax[2].legend(fontsize=8, ncol=2); ax[2].grid(alpha=0.3)
    ax[2].set_title(f"Fig 3b (co-simulation): inputs, bounds +-{bound:g} N m")
    paths.append(plots.save(fig, out / "fig3_errors_inputs_cosim.png"))
    return [str(x) for x in paths]


def _fig_robustness(out, base, robust, title, name):
    p = plots.plt()
    fig, ax = p.subplots(figsize=(10, 4.5))
    ax.semilogy(base.t, np.linalg.norm(base.error_true, axis=1) + 1e-16, lw=1.0, color="k", label="nominal MuJoCo")
    for k, (case, r) in enumerate(robust.items()):
        ax.semilogy(r.t, np.linalg.norm(r.error_true, axis=1) + 1e-16, lw=0.7, color=f"C{k}", label=case)
    ax.set_xlabel("t [s]"); ax.set_ylabel("|true tracking error| [m]"); ax.set_title(title)
    ax.legend(fontsize=8, ncol=3); ax.grid(alpha=0.3, which="both")
    return str(plots.save(fig, out / name))


def _fig_delta(out, pairs, bound):
    p = plots.plt()
    paths = []
    fig = p.figure(figsize=(12, 5.5))
    ax3 = fig.add_subplot(121, projection="3d")
    ax2 = fig.add_subplot(122)
    first = True
    for k, (variant, (ri, rm)) in enumerate(pairs.items()):
        if first:
            ax3.plot(*ri.y_ref.T, "k--", lw=1.2, label="reference (eq 58)")
            ax2.plot(ri.y_ref[:, 0], ri.y_ref[:, 1], "k--", lw=1.2, label="reference")
            first = False
        ax3.plot(*ri.y.T, color=f"C{2 * k}", lw=1.2, label=f"{variant}: internal")
        ax3.plot(*rm.y_true.T, color=f"C{2 * k + 1}", lw=0.8, label=f"{variant}: MuJoCo")
        ax2.plot(ri.y[:, 0], ri.y[:, 1], color=f"C{2 * k}", lw=1.2, label=f"{variant}: internal")
        ax2.plot(rm.y_true[:, 0], rm.y_true[:, 1], color=f"C{2 * k + 1}", lw=0.8, label=f"{variant}: MuJoCo")
    ax3.set_xlabel("X [m]"); ax3.set_ylabel("Y [m]"); ax3.set_zlabel("Z [m]"); ax3.legend(fontsize=7)
    ax3.set_title("Fig 7a (co-simulation): P_r trajectories")
    ax2.set_aspect("equal"); ax2.set_xlabel("X [m]"); ax2.set_ylabel("Y [m]"); ax2.grid(alpha=0.3)
    ax2.set_xlim(-0.03, 0.03); ax2.set_ylim(-0.01, 0.04); ax2.legend(fontsize=7)
    ax2.set_title("top view (zoomed to the helix)")
    paths.append(plots.save(fig, out / "fig7a_paths_cosim.png"))
    fig, ax = p.subplots(len(pairs), 1, figsize=(10, 3.6 * len(pairs)), squeeze=False)
    for a, (variant, (ri, rm)) in zip(ax[:, 0], pairs.items()):
        for i in range(ri.u.shape[1]):
            a.plot(ri.t[1:], ri.u[1:, i], lw=1.2, color=f"C{i}", label=f"M{i+1} internal")
            a.plot(rm.t[1:], rm.u[1:, i], "--", lw=0.8, color=f"C{i}", label=f"M{i+1} MuJoCo")
        a.axhline(bound, color="r", ls="--", lw=1); a.axhline(-bound, color="r", ls="--", lw=1)
        a.set_ylabel("input [N m]"); a.grid(alpha=0.3); a.legend(fontsize=7, ncol=3)
        a.set_title(f"Fig 7b (co-simulation): inputs, {variant} variant, bounds +-{bound:g} N m")
    ax[-1, 0].set_xlabel("t [s]")
    paths.append(plots.save(fig, out / "fig7b_inputs_cosim.png"))
    fig, ax = p.subplots(figsize=(10, 4.5))
    for k, (variant, (ri, rm)) in enumerate(pairs.items()):
        ax.semilogy(ri.t, np.linalg.norm(ri.error, axis=1) + 1e-16, color=f"C{2 * k}", lw=1.2, label=f"{variant}: internal")
        ax.semilogy(rm.t, np.linalg.norm(rm.error_true, axis=1) + 1e-16, color=f"C{2 * k + 1}", lw=0.8,
                    label=f"{variant}: MuJoCo")
    ax.axhline(PAPER_DELTA_VIRTUAL_ERROR_M, color="k", ls=":", lw=1, label="paper's V-rep experiment: ~1e-3 m")
    ax.axhline(1e-4, color="r", ls="--", lw=0.8, label="target 1e-4 m")
    ax.set_xlabel("t [s]"); ax.set_ylabel("|y - y_ref| [m]"); ax.legend(fontsize=8); ax.grid(alpha=0.3, which="both")
    ax.set_title("delta robot: tracking error, internal plant vs MuJoCo co-simulation")
    paths.append(plots.save(fig, out / "delta_errors_cosim.png"))
    fig, ax = p.subplots(figsize=(10, 3.5))
    for k, (variant, (ri, rm)) in enumerate(pairs.items()):
        ax.plot(rm.t[1:], rm.iterations[1:], lw=0.6, color=f"C{2 * k + 1}", label=f"{variant}: MuJoCo")
    ax.set_xlabel("t [s]"); ax.set_ylabel("Newton iterations"); ax.legend(fontsize=8); ax.grid(alpha=0.3)
    ax.set_title("Fig 6 (co-simulation): IOC iterations per step")
    paths.append(plots.save(fig, out / "fig6_iterations_cosim.png"))
    return [str(x) for x in paths]


# ---------------------------------------------------------------------------------- experiments
def cosim_serial(out, *, quick: bool = False, progress: bool = True, integrator: str = "RK4",
                 substeps: int = 10, robustness: bool = True) -> dict:
    """Serial arm against MuJoCo: Tables I-II and Figs 2-3 beside the internal plant, robustness.

    Parameters
    ----------
    out : path
        Output folder.
    quick : bool
        4.5 s runs, statistics over 4-4.5 s (for tests); else 20 s, 4-20 s.
    integrator, substeps : MuJoCo integrator and steps per 2 ms sampling period.
    robustness : bool
        Run the robustness cases: the study spec ``cosim_robustness_serial`` (masses +-10 %,
        noise 1e-5 m, actuators at 80 %, 0.5 N m dry friction at both joints) in this process,
        into ``<out>/robustness_study`` (needs the default MuJoCo integrator and substeps).
    """
    _require_mujoco()
    out = prepare_output_dir(out)
    T = 4.5 if quick else 20.0
    t0, t1 = 4.0, T
    names = ["M1", "M2"]
    bound = 50.0
    opts = IOCOptions.paper(Q_hat=1e12, R_hat=1.0, u_min=-bound, u_max=bound, eta=0.002)
    kw = dict(integrator=integrator, substeps=substeps)
    cm = compile_model(serial_arm())
    cm_abs = compile_model(serial_arm(actuation="absolute"))
    dist = paper_disturbance
    runs = {}
    ri, rm, plant_circle = run_pair(cm, Circle(), opts, T, disturbance=dist, progress=progress, label="circle", **kw)
    runs["circle"] = (ri, rm)
    runs["circle (absolute torques)"] = run_pair(cm_abs, Circle(), opts, T, disturbance=dist, progress=progress,
                                                 label="circle abs", **kw)[:2]
    rnd = RandomPath(seed=0, duration=T)
    ri, rm, plant_rnd = run_pair(cm, rnd, opts, T, disturbance=dist, progress=progress, label="random", **kw)
    runs["random"] = (ri, rm)
    # the other MuJoCo integrator on the circle
    other = "implicitfast" if integrator == "RK4" else "RK4"
    rm_other, _ = run_mujoco(cm, Circle(), opts, T, disturbance=dist, progress=progress,
                                   desc=f"circle MuJoCo {other}", integrator=other, substeps=substeps)
    robust, rcases = {}, {}
    if robustness:
        _check_study_mujoco(integrator, substeps)
        rspec, rcases, rrep = run_robustness_study("serial_arm", out / "robustness_study",
                                                   t_final=T if quick else None, progress=progress)
        robust = {name: res for name, (_, _, res) in rcases.items()}
    summary = {"robot": "serial_arm", "quick": quick, "window_s": [t0, t1], "t_final_s": T,
               "mujoco": {"integrator": integrator, "substeps": substeps, "timestep_s": 0.002 / substeps},
               "controller": {"Q_hat": 1e12, "R_hat": 1.0, "bound_Nm": bound, "eta_s": 0.002,
                              "disturbance_known": True},
               "runs": {}, "robustness": {}, "figures": {}, "tables": {}}
    rows1, rows2 = [], []
    for task, (ri, rm) in runs.items():
        si, sm = _stats(ri, t0, t1, names, bound), _stats(rm, t0, t1, names, bound)
        ratio = sm["tracking_true"]["norm"]["rms_m"] / si["tracking_true"]["norm"]["rms_m"]
        summary["runs"][task] = {"internal": si, "mujoco": sm, "rms_ratio_mujoco_over_internal": ratio,
                                 "within_factor_3": bool(ratio <= 3.0)}
        for plant_name, s in (("internal", si), ("MuJoCo", sm)):
            tr = s["tracking_true"]
            rows1.append([task, plant_name, fmt(tr["X"]["rms_m"]), fmt(tr["X"]["max_abs_m"]), fmt(tr["Y"]["rms_m"]),
                          fmt(tr["Y"]["max_abs_m"]), s["status"]])
            c = s["control"]
            rows2.append([task, plant_name] + [f"{c[j][k]:.2f}" for j in names for k in ("rms", "max", "min")]
                         + [s["bound_violations"]])
        rows1.append([task, "ratio MuJoCo / internal (norm RMS)", f"{ratio:.3f}", "", "", "", ""])
    s_other = _stats(rm_other, t0, t1, names, bound)
    summary["runs"]["circle"][f"mujoco_{other}"] = s_other
    tr = s_other["tracking_true"]
    rows1.append(["circle", f"MuJoCo {other}", fmt(tr["X"]["rms_m"]), fmt(tr["X"]["max_abs_m"]), fmt(tr["Y"]["rms_m"]),
                  fmt(tr["Y"]["max_abs_m"]), s_other["status"]])
    rows1.append(["circle", "paper IOC (Table I)", "5.000e-06", "1.100e-05", "1.000e-05", "1.600e-05", ""])
    rows2.append(["circle", "paper IOC (Table II)", "10.31", "14.24", "-15.24", "3.52", "4.51", "-5.51", ""])
    h1 = ["task", "plant", "E_x RMS [m]", "E_x max abs [m]", "E_y RMS [m]", "E_y max abs [m]", "status"]
    h2 = ["task", "plant", "M1 RMS", "M1 max", "M1 min", "M2 RMS", "M2 max", "M2 min", "bound violations"]
    note = (f"\nWindow {t0:g}-{t1:g} s, errors of the true plant output, inputs in N m. MuJoCo {integrator} at "
            f"{2.0 / substeps:g} ms (substeps {substeps}), IOC at 2 ms; eq (55) disturbances on the joints, known "
            "to the controller.\n")
    atomic_write_text(out / "table1_tracking_errors_cosim.md",
                      "# Table I (co-simulation) - tracking errors\n\n" + markdown_table(rows1, h1) + note)
    atomic_write_text(out / "table2_control_inputs_cosim.md",
                      "# Table II (co-simulation) - control inputs\n\n" + markdown_table(rows2, h2) + note)
    base = runs["circle"][1]
    rows3 = []
    for case, r in [("nominal", base)] + list(robust.items()):
        pb = None if case == "nominal" else bound * min(1.0, rcases[case][0].actuator_limit)
        s = _stats(r, t0, t1, names, bound, plant_bound=pb)
        if case != "nominal":
            summary["robustness"][case] = s
        rows3.append([case, fmt(s["tracking_true"]["norm"]["rms_m"]), fmt(s["tracking_true"]["norm"]["max_abs_m"]),
                      f"{s['max_abs_u']:.2f}", f"{s['max_abs_u_applied']:.2f}", s["bound_violations"],
                      f"{s['fraction_of_steps_plant_saturated']:.3f}", f"{s['first_unsaturated_time_s']:.3f}",
                      s["status"]])
    summary["robustness_cases"] = {c: _deviations(p) for c, (p, _, _) in rcases.items()}
    if rcases:
        summary["robustness_study"] = _study_info(rspec, rrep, out / "robustness_study")
    friction = max([p.friction for p, _, _ in rcases.values()] + [0.0])
    h3 = ["case (MuJoCo plant)", "norm E RMS [m]", "norm E max [m]", "max abs u [N m]", "max abs u applied [N m]", "bound violations",
          "fraction of steps the plant saturates", "saturation-free after [s]", "status"]
    atomic_write_text(out / "table_robustness_serial.md",
                      "# Serial arm, circle: robustness in co-simulation\n\n" + markdown_table(rows3, h3)
                      + f"\nWindow {t0:g}-{t1:g} s, true errors. Friction case: {friction:g} N m dry friction "
                      "(MuJoCo frictionloss) at both joints. Noise case: 1e-5 m on positions, 1e-5 rad on "
                      "orientations, 1e-4 m/s and rad/s on velocities. The cases are the study "
                      "`studies/cosim_robustness_serial.toml` (rerun: `sioc study "
                      "studies/cosim_robustness_serial.toml`).\n")
    summary["tables"] = {"I": str(out / "table1_tracking_errors_cosim.md"),
                         "II": str(out / "table2_control_inputs_cosim.md"),
                         "robustness": str(out / "table_robustness_serial.md")}
    figs = summary["figures"]
    f = _fig_serial(out, runs, bound)
    figs["fig2_paths_cosim"], figs["fig3_errors_inputs_cosim"] = f
    figs["robustness"] = _fig_robustness(out, base, robust, "Serial arm, circle: robustness cases (MuJoCo plant)",
                                         "robustness_serial.png")
    times = (0.0, 2.0, T)
    summary["rendering"] = _render_outputs(out, plant_circle, runs["circle"][1], times,
                                           label="serial_circle", planar=True,
                                           limits=((-2.1, 2.1), (-2.1, 2.1)), anim_T=2.0 if quick else 6.4)
    for task, (ri, rm) in runs.items():
        rm.save(out / "runs" / f"{_tag(task)}_mujoco")
        ri.save(out / "runs" / f"{_tag(task)}_internal")
    for case, r in robust.items():
        r.save(out / "runs" / f"robustness_{_tag(case)}")
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def cosim_delta(out, *, quick: bool = False, variants=("translational", "paper"), progress: bool = True,
                integrator: str = "RK4", substeps: int = 10, robustness: bool = True) -> dict:
    """Delta robot against MuJoCo (the paper's virtual experiment, sec. V.B): helix of eq (58).

    Parameters
    ----------
    out : path
    quick : bool
        1.5 s runs, statistics over 1-1.5 s; else 15 s, 1-15 s.
    variants : sequence of {"translational", "paper"}
        Delta joint variants (see :func:`sioc.robots.delta_robot`).
    robustness : bool
        Run the robustness cases: the study spec ``cosim_robustness_delta`` (translational
        variant; masses +-10 %, noise 1e-5 m, actuators at 80 %, 0.2 N m dry friction on every
        joint dof) in this process, into ``<out>/robustness_study`` (needs the default MuJoCo
        integrator and substeps, and "translational" among ``variants``).
    """
    _require_mujoco()
    out = prepare_output_dir(out)
    T = 1.5 if quick else 15.0
    t0, t1 = 1.0, T
    names = ["M1", "M2", "M3"]
    bound = 200.0
    opts = IOCOptions.paper(Q_hat=1e13, R_hat=1.0, u_min=-bound, u_max=bound, eta=0.002)
    kw = dict(integrator=integrator, substeps=substeps)
    summary = {"robot": "delta", "quick": quick, "window_s": [t0, t1], "t_final_s": T,
               "mujoco": {"integrator": integrator, "substeps": substeps, "timestep_s": 0.002 / substeps},
               "controller": {"Q_hat": "1e13 I3", "R_hat": "I3", "bound_Nm": bound, "eta_s": 0.002},
               "paper_statement": {"virtual_experiment_stable_error_m": PAPER_DELTA_VIRTUAL_ERROR_M,
                                   "text": "For the proposed IOC method, the stable tracking errors are at the "
                                           "magnitude of order of 10^-3 m (V-rep virtual experiment)."},
               "targets": {"stable_error_after_1s_m": 1e-4, "bounds_held": True, "no_newton_failure_s": T},
               "runs": {}, "robustness": {}, "figures": {}, "rendering": {}}
    pairs, plants = {}, {}
    rows = []
    for variant in variants:
        cm = compile_model(delta_robot(variant=variant))
        ri, rm, plant = run_pair(cm, Helix(), opts, T, progress=progress, label=f"delta {variant}", **kw)
        pairs[variant] = (ri, rm)
        plants[variant] = plant
        si, sm = _stats(ri, t0, t1, names, bound), _stats(rm, t0, t1, names, bound)
        target = bool(sm["status"] == "completed" and sm["max_true_error_after_1s_m"] <= 1e-4 and sm["bounds_held"])
        summary["runs"][variant] = {"internal": si, "mujoco": sm, "mujoco_meets_targets": target,
                                    "mujoco_within_paper_1e-3_m": bool(sm["status"] == "completed" and
                                                                       sm["max_true_error_after_1s_m"] <= 1e-3)}
        if cm.sizes.dof > 3:     # the platform of the under-actuated variant may tip over (README)
            summary["runs"][variant]["failure_expected"] = "under-actuated variant: platform rotation uncontrolled"
        for plant_name, s in (("internal", si), ("MuJoCo", sm)):
            tr = s["tracking_true"]["norm"]
            rows.append([variant, plant_name, fmt(tr["rms_m"]), fmt(tr["max_abs_m"]), fmt(s["max_true_error_after_1s_m"]),
                         f"{s['max_abs_u']:.2f}", s["bound_violations"], f"{s['newton_iterations_median_after_1s']:.0f}",
                         fmt(s["max_abs_phi_in_window"]), f"{s['t_end_s']:.3f}", s["status"]])
        rm.save(out / "runs" / f"{variant}_mujoco")
        ri.save(out / "runs" / f"{variant}_internal")
    rows.append(["paper (V-rep)", "virtual experiment", "~1e-3", "", "", "<= 200", "", "3", "", "15", ""])
    h = ["variant", "plant", "norm E RMS [m]", "norm E max [m]", "max norm E after 1 s [m]", "max abs u [N m]",
         "bound violations", "Newton its (median, t >= 1 s)", "max abs Phi [m]", "t_end [s]", "status"]
    msgs = "".join(f"\n- {v} / {p}: {summary['runs'][v][k]['message']}" for v in summary["runs"]
                   for k, p in (("internal", "internal"), ("mujoco", "MuJoCo")) if summary["runs"][v][k]["message"])
    atomic_write_text(out / "table_delta_cosim.md",
                      "# Delta robot: helix of eq (58), internal plant vs MuJoCo co-simulation\n\n"
                      + markdown_table(rows, h)
                      + f"\nWindow {t0:g}-{t1:g} s, errors of the true plant output; MuJoCo {integrator} at "
                        f"{2.0 / substeps:g} ms, IOC at 2 ms, Q = 1e13 I3, R = I3, |u| <= 200 N m.\n"
                      + (f"\nStopped runs:{msgs}\n" if msgs else ""))
    summary["tables"] = {"delta": str(out / "table_delta_cosim.md")}
    figs = summary["figures"]
    figs["fig7a"], figs["fig7b"], figs["errors"], figs["fig6"] = _fig_delta(out, pairs, bound)
    if robustness and variants:
        _check_study_mujoco(integrator, substeps)
        v0 = "translational"
        if v0 not in pairs:
            from ..errors import OptionsError
            raise OptionsError(f"the robustness study runs the translational delta; variants = {variants!r}")
        rspec, rcases, rrep = run_robustness_study("delta", out / "robustness_study",
                                                   t_final=T if quick else None, progress=progress)
        robust = {}
        rows3 = []
        for case, (cp, _, r) in rcases.items():
            robust[case] = r
            s = _stats(r, t0, t1, names, bound, plant_bound=bound * min(1.0, cp.actuator_limit))
            s["meets_targets"] = bool(s["status"] == "completed" and s["max_true_error_after_1s_m"] <= 1e-4
                                      and s["bounds_held"])
            summary["robustness"][case] = s
            rows3.append([case, fmt(s["tracking_true"]["norm"]["rms_m"]), fmt(s["max_true_error_after_1s_m"]),
                          fmt(s["tracking_measured"]["norm"]["rms_m"]), f"{s['max_abs_u']:.2f}",
                          f"{s['max_abs_u_applied']:.2f}", s["bound_violations"],
                          f"{s['fraction_of_steps_plant_saturated']:.3f}", f"{s['first_unsaturated_time_s']:.3f}",
                          s["status"]])
            r.save(out / "runs" / f"robustness_{_tag(case)}")
        summary["robustness_variant"] = v0
        summary["robustness_cases"] = {c: _deviations(p) for c, (p, _, _) in rcases.items()}
        summary["robustness_study"] = _study_info(rspec, rrep, out / "robustness_study")
        friction = max([p.friction for p, _, _ in rcases.values()] + [0.0])
        h3 = ["case (MuJoCo plant)", "true norm E RMS [m]", "true max norm E after 1 s [m]", "measured norm E RMS [m]",
              "max abs u [N m]", "max abs u applied [N m]", "bound violations", "fraction of steps the plant saturates",
              "saturation-free after [s]", "status"]
        atomic_write_text(out / "table_robustness_delta.md",
                          f"# Delta robot ({v0}): robustness in co-simulation\n\n" + markdown_table(rows3, h3)
                          + f"\nWindow {t0:g}-{t1:g} s. Friction case: {friction:g} N m dry friction (MuJoCo "
                            "frictionloss) on every joint dof. Noise case: 1e-5 m on positions, 1e-5 rad on "
                            "orientations, 1e-4 m/s and rad/s on velocities. Actuator case: the plant saturates at "
                            "160 N m, the controller assumes 200 N m. The cases are the study "
                            "`studies/cosim_robustness_delta.toml` (rerun: `sioc study "
                            "studies/cosim_robustness_delta.toml`).\n")
        summary["tables"]["robustness"] = str(out / "table_robustness_delta.md")
        figs["robustness"] = _fig_robustness(out, pairs[v0][1], robust,
                                             f"Delta robot ({v0}): robustness cases (MuJoCo plant)",
                                             "robustness_delta.png")
    for variant in variants:
        ri, rm = pairs[variant]
        times = (0.0, 4.02, 15.0) if not quick else (0.0, 0.75, T)
        summary["rendering"][variant] = _render_outputs(
            out, plants[variant], rm, times, label=f"delta_{variant}", planar=False,
            limits=((-0.8, 0.8), (-0.8, 0.8), (-0.1, 0.9)), anim_T=None if not quick else T)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    return summary


#: controllers of the Fig 7 analogue in MuJoCo (labels of :mod:`sioc.reproduce.comparison`)
FIG7_MUJOCO_CONTROLLERS = ("IOC", "NMPC2", "PD+gravity")


def cosim_delta_controllers(out, *, t_final: float = 15.0, controllers=FIG7_MUJOCO_CONTROLLERS,
                            progress: bool = True, jit: bool = False) -> dict:
    """Fig 7 analogue of the virtual experiment: IOC, NMPC2 and PD on the MuJoCo delta.

    The paper's Fig 7 shows IOC, NMPC2 and PID in its V-rep experiment; here each
    controller (the paper's tuning, :mod:`sioc.reproduce.comparison`: Q = 1e13 I3,
    R = I3, |u| <= 200 N m; PD Kd = 30 I3, Kp = 1.3e4 diag(5, 1, 1) with gravity
    feedforward) runs through ``step()`` against :class:`MujocoPlant` (translational
    variant, helix of eq 58, ``t_final`` s).  Errors are those of the true MuJoCo state.
    Writes ``fig7_mujoco_controllers.png``, ``fig7_mujoco_controllers.md`` and
    ``summary_fig7_mujoco.json`` into ``out``; returns the summary dict (per controller:
    max / RMS error after 1 s in m, max |u| in N m, status, controller CPU median in us).
    """
    from .comparison import _make
    _require_mujoco()
    out = prepare_output_dir(out)
    cm = compile_model(delta_robot(variant="translational"))
    helix = Helix()
    T = float(t_final)
    runs, summary = {}, {"robot": "delta (translational)", "plant": "MuJoCo", "t_final_s": T,
                         "controllers": {}}
    for name in controllers:
        ctrl = _make(name, cm, helix, Q=1e13, bound=200.0, disturbance=None, known=True, T=T, jit=jit)
        plant = MujocoPlant(cm, eta=0.002, u_bound=200.0)
        res = run_closed_loop(ctrl, plant, T, reference=helix, progress=progress,
                              desc=f"{name} | MuJoCo delta", metadata={"controller_label": name})
        hist = plant.history()
        n = min(len(res.t), len(hist["y"]))
        err = np.full_like(res.y, np.nan)
        err[:n] = hist["y"][:n] - res.y_ref[:n]
        runs[name] = (res, err)
        w = res.t >= 1.0
        e = np.linalg.norm(err[w], axis=1) if w.any() else np.array([np.nan])
        cpu = res.cpu_s[1:][np.isfinite(res.cpu_s[1:])]
        summary["controllers"][name] = {
            "status": str(res.status), "message": res.message, "reached_s": float(res.t[-1]),
            "max_error_after_1s_m": float(np.nanmax(e)), "rms_error_after_1s_m": float(np.sqrt(np.nanmean(e ** 2))),
            "max_abs_u_Nm": float(np.abs(res.u[1:]).max()) if len(res.u) > 1 else 0.0,
            "controller_cpu_median_us": float(np.median(cpu) * 1e6) if cpu.size else float("nan")}
        res.save(out / "runs_fig7_mujoco" / _tag(name))
    summary["figure"] = str(_fig7_mujoco(out, runs))
    rows = [[k, v["status"], f"{v['reached_s']:.2f}", fmt(v["max_error_after_1s_m"]),
             fmt(v["rms_error_after_1s_m"]), f"{v['max_abs_u_Nm']:.1f}", f"{v['controller_cpu_median_us']:.0f}"]
            for k, v in summary["controllers"].items()]
    atomic_write_text(out / "fig7_mujoco_controllers.md",
                      "# Fig 7 analogue: IOC, NMPC2, PD on the MuJoCo delta (helix, eq 58)\n\n"
                      + markdown_table(rows, ["controller", "status", "reached [s]", "max |E| after 1 s [m]",
                                              "RMS |E| after 1 s [m]", "max |u| [N m]", "CPU median [us]"]))
    atomic_write_text(out / "summary_fig7_mujoco.json", json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def _fig7_mujoco(out, runs):
    """One 3-D path panel per controller, and the error norms on a log axis."""
    from .delta import _few_ticks
    p = plots.plt()
    n = len(runs)
    fig = p.figure(figsize=(5.0 * n, 8.6))
    gs = fig.add_gridspec(2, n, height_ratios=(1.4, 1))
    for i, (name, (res, err)) in enumerate(runs.items()):
        ax = fig.add_subplot(gs[0, i], projection="3d")
        yr = res.y_ref
        y = yr + err
        ax.plot(yr[:, 0], yr[:, 1], yr[:, 2], "k--", lw=1.0, label="reference (eq 58)")
        ax.plot(y[:, 0], y[:, 1], y[:, 2], color=f"C{i}", lw=1.0, label=f"{name} (MuJoCo)")
        ax.set_xlabel("X [m]"); ax.set_ylabel("Y [m]"); ax.set_zlabel("Z [m]"); _few_ticks(ax)
        ax.set_title(f"{name}: {res.status}, to {res.t[-1]:.2f} s", fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
    ax = fig.add_subplot(gs[1, :])
    for i, (name, (res, err)) in enumerate(runs.items()):
        ax.semilogy(res.t, np.maximum(np.linalg.norm(err, axis=1), 1e-12), lw=0.7, color=f"C{i}", label=name)
    ax.set_xlabel("t [s]"); ax.set_ylabel("|y - y~| [m] (true MuJoCo state)"); ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle("Fig 7 analogue, virtual experiment: delta robot in MuJoCo, IOC / NMPC2 / PD")
    return plots.save(fig, out / "fig7_mujoco_controllers.png")
