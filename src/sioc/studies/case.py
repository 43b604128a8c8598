"""One study case: a pure function of its :class:`~sioc.studies.spec.CaseParams` -> one row.

:func:`run_case` builds the robot, the (possibly perturbed) plant model and the controller,
runs :func:`sioc.experiments.run_closed_loop` with ``raise_on_failure=False`` and reduces the
Result to a flat row of metrics.  Typed sioc errors of the run (a failed step, bad options)
become a row with ``status = "failed"`` and the failure reason; an unavailable peer
controller (acados outside ``.venv-peers``) a row with ``status = "skipped"`` and the reason.
Anything else propagates, so the executor can retry the case.

Compiled models are cached per worker process (:func:`compiled_model`), so a worker pays
the C build of a perturbed model once per distinct perturbation.

A model-file robot (``robot = "arm.urdf"``) is set up by
:func:`sioc.experiments.track.track_problem`, the code path of ``sioc track``: the file is
loaded, the tracked frame becomes a :class:`~sioc.model.FrameOutput`, the reference is the
circle (or held pose) through the frame's start point and the run starts on it; the
perturbed plant is another load of the same file with that output and the perturbation.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import resource
import time

import numpy as np

from ..errors import SiocError
from .spec import CaseParams

__all__ = ["run_case", "compiled_model", "PerturbedPlant", "ROW_METRICS", "spatial3_reference"]

#: metric columns of a row (besides the parameters and ``key``)
ROW_METRICS = ("status", "message", "failure_type", "failure_step", "failure_time_s", "failure_residual",
               "steps", "error_rms_m", "error_max_m", "orientation_error_rms_rad", "orientation_error_max_rad",
               "saturated_fraction", "saturated_fraction_window", "newton_iterations_mean",
               "newton_iterations_max", "cpu_median_us", "cpu_p99_us", "wall_s", "loop_wall_s", "worker_pid",
               "worker_rss_mb", "worker_peak_rss_mb", "finished_unix_s")


def compiled_model(robot: str, mass_scale: float = 1.0, inertia_scale: float = 1.0, damping: float = 0.0,
                   variant: str = ""):
    """The compiled bundled ``robot``, with every body's mass times ``mass_scale``, its inertia
    tensor times ``mass_scale * inertia_scale`` (kg m^2) and viscous damping ``damping``
    (N m s/rad) added at every revolute joint.  Cached per process (16 models); the nominal
    parameters return the very same object as ``compiled_model(robot)``."""
    return _compiled(str(robot), float(mass_scale), float(inertia_scale), float(damping), str(variant))


@functools.lru_cache(maxsize=16)
def _compiled(robot: str, mass_scale: float, inertia_scale: float, damping: float, variant: str):
    from ..compiled import compile_model
    from ..robots import TEST_ROBOTS, get_robot
    model = get_robot(TEST_ROBOTS.get(robot, robot), **({"variant": variant} if variant else {}))
    return compile_model(_perturb(model, mass_scale, inertia_scale, damping))


def _perturb(model, mass_scale: float, inertia_scale: float, damping: float):
    """``model`` (freshly built; changed in place) with masses times mass_scale, inertia
    tensors times mass_scale * inertia_scale (kg m^2) and viscous damping (N m s/rad) at every
    revolute joint; the nominal parameters leave it untouched."""
    from ..model.forces import JointDamping
    if (mass_scale, inertia_scale, damping) == (1.0, 1.0, 0.0):
        return model
    model.bodies[:] = [dataclasses.replace(b, mass=b.mass * mass_scale,
                                           inertia=np.asarray(b.inertia) * (mass_scale * inertia_scale))
                       for b in model.bodies]
    model.name = f"{model.name}_m{mass_scale:.6g}_i{inertia_scale:.6g}_c{damping:.6g}"
    if damping > 0:
        for j in list(model.joints):
            if j.kind == "revolute":
                model.add_force(JointDamping(f"study_damping_{j.name}", j.name, damping))
    return model


def _file_problem_key(p: CaseParams) -> tuple:
    return (p.robot_path, p.robot_sha256, p.frame, p.frame_parts, "hold" if p.reference == "hold" else "circle",
            p.path_radius, p.path_period, p.path_normal, p.q0, p.t_final)


@functools.lru_cache(maxsize=8)
def _file_problem(key: tuple):
    """The :class:`~sioc.experiments.track.TrackProblem` of a model-file case (cached per
    process: the load, the frame output, the nominal compile, the start state)."""
    from ..experiments.track import track_problem
    path, _sha, frame, parts, kind, radius, period, normal, q0, t_final = key
    return track_problem(path, frame, parts=parts, path=kind, radius=radius, period=period, normal=normal,
                         q0=list(q0) if q0 else None, t_final=t_final)


@functools.lru_cache(maxsize=16)
def _file_compiled(key: tuple, mass_scale: float, inertia_scale: float, damping: float):
    """The plant model of a model-file case: another load of the file with the problem's
    frame output and the perturbation (:func:`_perturb`); the nominal one is the problem's."""
    pb = _file_problem(key)
    if (mass_scale, inertia_scale, damping) == (1.0, 1.0, 0.0):
        return pb.cm
    from ..compiled import compile_model
    from ..experiments.track import load_model_file
    model = load_model_file(key[0])
    model.add_output(pb.output)
    return compile_model(_perturb(model, mass_scale, inertia_scale, damping))


class PerturbedPlant:
    """A :class:`~sioc.interfaces.Plant` wrapper adding actuator gain and saturation, an input
    delay and (optionally) measurement noise to a plant.

    Parameters
    ----------
    plant : Plant
        The true plant.
    gain : float
        Applied input = gain * u (after the delay).
    limit : float or array (m,)
        Applied input clipped to [-limit, limit] (N m); inf: no saturation.
    delay_steps : int
        u computed at t_k is applied over (t_{k+delay}, t_{k+delay+1}]; zeros before.
    noise_std : float
        Std (m) of Gaussian noise on every measured coordinate q; qdot gets noise_std / 0.1 s.
    seed : int
        Seed of the noise.
    hide_momentum : bool
        Pass p = None to the controller (a plant with another model has another momentum).

    The true states are kept in ``true_q`` (list of (n,) arrays, one per sample): the inner
    plant's own ``true_q`` record when it has one (MujocoPlant adds its measurement noise
    itself), else the state it returns.
    """

    def __init__(self, plant, *, gain=1.0, limit=math.inf, delay_steps=0, noise_std=0.0, seed=0,
                 hide_momentum=False):
        self.plant = plant
        self.name = f"{plant.name}*"
        self.eta, self.model = plant.eta, plant.model
        self.gain, self.limit = float(gain), np.asarray(limit, float)
        self.delay_steps, self.noise_std, self.seed = int(delay_steps), float(noise_std), int(seed)
        self.hide = bool(hide_momentum) or self.noise_std > 0
        self.true_q = []
        self.applied = []

    @property
    def initial(self):
        return self.plant.initial

    @property
    def phi_max(self):
        return self.plant.phi_max

    def _measure(self, st):
        from ..interfaces import PlantState
        inner_true = getattr(self.plant, "true_q", None)      # a plant that adds its own noise (MujocoPlant)
        self.true_q.append(np.array(inner_true[-1] if inner_true else st.q))
        q, qd = st.q, st.qdot
        if self.noise_std > 0:
            q = q + self.noise_std * self.rng.standard_normal(q.shape)
            qd = qd + (self.noise_std / 0.1) * self.rng.standard_normal(qd.shape)
        return PlantState(st.t, q, qd, None if self.hide else st.p)

    def reset(self):
        self.rng = np.random.default_rng(self.seed)
        self.true_q, self.applied = [], []
        self.queue = [None] * self.delay_steps
        return self._measure(self.plant.reset())

    def advance(self, u):
        u = np.asarray(u, float)
        self.queue.append(u)
        ua = self.queue.pop(0)
        ua = np.zeros_like(u) if ua is None else ua
        ua = np.clip(self.gain * ua, -self.limit, self.limit)
        self.applied.append(ua)
        return self._measure(self.plant.advance(ua))


def _paper_disturbance(robot):
    if robot == "serial_arm":
        from ..robots import paper_disturbance
        return paper_disturbance
    return None


def spatial3_reference():
    """The ``"default"`` reference of ``robot = "spatial3"``: a tilted circle of the tip,
    y~(t) = (0.6 + 0.1 cos t, 0.1 sin t, 0.5 + 0.05 sin t) m (period 2 pi s; as in
    benchmarks/robustness_targets.py)."""
    from ..controllers.references import CallableReference
    c = np.array([0.6, 0.0, 0.5])

    def f(t):
        return c + np.array([0.1 * np.cos(t), 0.1 * np.sin(t), 0.05 * np.sin(t)])
    return CallableReference(f, 3, "tilted circle")


def _reference(p: CaseParams):
    if p.is_model_file:
        return _file_problem(_file_problem_key(p)).reference
    from ..controllers.references import Circle, Helix, RandomPath
    name = p.reference
    if name == "default":
        if p.robot == "spatial3":
            return spatial3_reference()
        name = "circle" if p.robot == "serial_arm" else "helix"
    return {"circle": Circle, "helix": Helix}[name]() if name != "random" else RandomPath(seed=p.seed)


def _bounds(p: CaseParams, cm):
    """(u_min, u_max): +-bound, intersected with a model file's input bounds (N m or N)."""
    if not p.is_model_file:
        return -p.bound, p.bound
    m = cm.sizes.m
    lo, hi = getattr(cm.model, "input_bounds", None) or (np.full(m, -np.inf), np.full(m, np.inf))
    return np.maximum(np.asarray(lo, float), -p.bound), np.minimum(np.asarray(hi, float), p.bound)


def _controller(p: CaseParams, cm, ref, dist):
    from ..controllers.registry import OPTIONS, make_controller, CONTROLLERS
    lo, hi = _bounds(p, cm)
    opts = {"Q_hat": p.Q_hat, "R_hat": p.R_hat, "u_min": lo, "u_max": hi, "eta": p.eta}
    if p.controller == "ioc" and p.compensate_delay:
        opts["input_delay_steps"] = p.delay_steps
    cls = CONTROLLERS.get(p.controller)
    names = {f.name for f in dataclasses.fields(OPTIONS[cls])} if cls in OPTIONS else set(opts) | {"disturbance_known"}
    if "Qv_hat" in names:
        opts["Qv_hat"] = p.Qv_hat
    elif p.Qv_hat:
        from .spec import StudySpecError
        raise StudySpecError(f"controller {p.controller!r} has no velocity weight", "Qv_hat")
    if "disturbance_known" in names:
        opts["disturbance_known"] = p.disturbance_known
    if p.is_model_file and "posture_nominal" in names:       # the moving nominal of sioc track
        nominal = _file_problem(_file_problem_key(p)).options.posture_nominal
        if nominal is not None:
            opts["posture_nominal"] = nominal
    opts = {k: v for k, v in opts.items() if k in names}
    if p.controller == "ioc":     # the options named by ioc_method (spec.IOC_METHODS)
        from ..controllers.ioc import IOCOptions, SymplecticIOC
        preset = {"default": IOCOptions, "paper": IOCOptions.paper, "robust": IOCOptions.robust}[p.ioc_method]
        return SymplecticIOC(cm, ref, preset(**opts), disturbance=dist)
    return make_controller(p.controller, cm, ref, disturbance=dist, **opts)


def _initial_state(p: CaseParams, cm_nominal, cm, ref):
    """The plant's initial state for ``p.start`` (None: the plant's default, the model's poses)."""
    if p.start == "model":
        return None
    from ..analysis.closed_loop import path_state
    from ..compiled import consistent_initial_state
    q, qd = path_state(cm_nominal, ref, 0.0)
    return consistent_initial_state(cm, q, np.zeros_like(qd), 0.0)


def _plant(p: CaseParams, cm_nominal, dist, ref=None):
    from ..integrators import StepOptions
    damping = p.damping if p.plant == "internal" else 0.0
    initial = None
    if p.is_model_file:
        key = _file_problem_key(p)
        cm = _file_compiled(key, p.mass_scale, p.inertia_scale, damping)
        initial = _file_problem(key).initial
        if cm is not cm_nominal:      # the same state; momentum and multipliers of the plant's model
            from ..compiled import consistent_initial_state
            initial = consistent_initial_state(cm, initial.q, initial.qdot, initial.t)
    else:
        cm = compiled_model(p.robot, p.mass_scale, p.inertia_scale, damping, p.robot_variant)
        initial = _initial_state(p, cm_nominal, cm, ref)
    if p.plant == "internal":
        from ..plants import InternalPlant
        inner = InternalPlant(cm, StepOptions(eta=p.eta, eps=1e-10), disturbance=dist, initial_state=initial)
        noise = p.noise_std
    else:
        from ..plants.mujoco_plant import MujocoPlant
        inner = MujocoPlant(cm, eta=p.eta, disturbance=dist, friction=p.friction, damping=p.damping,
                            noise_std=p.noise_std, seed=p.seed, initial_state=initial)
        noise = 0.0
    perturbed = cm is not cm_nominal
    lo, hi = _bounds(p, cm_nominal)
    return PerturbedPlant(inner, gain=p.actuator_gain, limit=p.actuator_limit * np.maximum(np.abs(lo), np.abs(hi)),
                          delay_steps=p.delay_steps, noise_std=noise, seed=p.seed,
                          hide_momentum=perturbed or p.plant == "mujoco")


def _worker_memory():
    rss = float("nan")
    try:
        import psutil
        rss = psutil.Process().memory_info().rss / 2**20
    except ImportError:       # pragma: no cover - psutil comes with distributed
        pass
    return rss, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _empty_row(p: CaseParams, status: str, message: str, failure_type: str = "") -> dict:
    row = {"key": p.key(), **p.as_dict(), "status": status, "message": message, "failure_type": failure_type,
           "failure_step": -1, "failure_time_s": float("nan"), "failure_residual": float("nan"), "steps": 0}
    for nm in ("error_rms_m", "error_max_m", "orientation_error_rms_rad", "orientation_error_max_rad",
               "saturated_fraction", "saturated_fraction_window", "newton_iterations_mean", "cpu_median_us",
               "cpu_p99_us"):
        row[nm] = float("nan")
    row["newton_iterations_max"] = -1
    row["loop_wall_s"] = float("nan")
    return row


def run_case(params, *, result_path=None) -> dict:
    """Run one case and return its row (a flat dict: ``key``, the parameters, ROW_METRICS).

    Parameters
    ----------
    params : CaseParams or dict
        The case.
    result_path : path, optional
        Also save the full Result there (:meth:`sioc.results.Result.save`).

    Row metrics: ``error_rms_m`` / ``error_max_m`` (m) of the Euclidean error |y - y~| of the
    position rows of the outputs (all rows of the bundled robots; a tracked frame's position)
    at the *true* plant state over t >= window_s; ``orientation_error_rms_rad`` / ``_max_rad``
    the angle (rad, arcsin of the norm of the ``sin(theta) a`` rows) of a tracked frame's
    orientation error (NaN without orientation rows); ``saturated_fraction`` the share of
    steps in which some controller input sits at its bound (|u| >= bound (1 - 1e-9)),
    ``saturated_fraction_window`` the same over the steps ending at t >= window_s;
    ``newton_iterations_mean`` / ``_max`` of the controller; ``cpu_median_us`` /
    ``cpu_p99_us`` the controller's time per step (us); ``wall_s`` the whole case (s,
    including the build); ``loop_wall_s`` the closed loop alone (s; wall_s - loop_wall_s is
    the case's overhead: setup and reduction); ``worker_rss_mb`` / ``worker_peak_rss_mb`` the worker process's
    resident memory after the case (MiB); ``finished_unix_s`` the time the case ended (Unix s).
    The saved Result has the extra arrays ``y_true`` / ``error_true`` (outputs and errors of
    the true plant state, m) and ``u_applied`` (the input the plant applied after the delay,
    gain and actuator limit; NaN at t0).
    """
    from ..controllers.registry import PeerUnavailableError
    from ..experiments.closed_loop import run_closed_loop
    from ..experiments.track import output_row_kinds
    from ..integrators.simulate import outputs
    p = params if isinstance(params, CaseParams) else CaseParams(**params)
    w0 = time.perf_counter()
    dist = _paper_disturbance(p.robot) if p.disturbance else None
    try:
        if p.is_model_file:
            cm = _file_problem(_file_problem_key(p)).cm
        else:
            cm = compiled_model(p.robot, variant=p.robot_variant)
        if dist is not None and not cm.sizes.d:
            dist = None
        ref = _reference(p)
        ctrl = _controller(p, cm, ref, dist)
        plant = _plant(p, cm, dist, ref)
        res = run_closed_loop(ctrl, plant, p.t_final, disturbance=dist, raise_on_failure=False)
    except PeerUnavailableError as exc:
        row = _empty_row(p, "skipped", str(exc), type(exc).__name__)
    except SiocError as exc:
        row = _empty_row(p, "failed", f"{type(exc).__name__}: {exc}", type(exc).__name__)
    else:
        meta = res.metadata
        row = _empty_row(p, str(meta["status"]), str(meta.get("message", "")))
        fail = meta.get("failure") or {}
        row.update(failure_type=str(fail.get("type", "")), failure_step=int(fail.get("step", -1) or -1),
                   failure_time_s=float(fail.get("time", float("nan")) or float("nan")),
                   failure_residual=_num(fail.get("residual")), steps=int(meta["steps"]),
                   loop_wall_s=float(meta["wall_time_s"]))
        n = len(res.t)
        qt = np.asarray(plant.true_q[:n])
        y_true = outputs(plant.model, qt)
        e_rows = y_true - res.y_ref[:len(qt)]
        kinds = np.array(output_row_kinds(plant.model.model))
        w = res.t[:len(qt)] >= p.window_s - 1e-12
        if np.any(w):
            err = np.linalg.norm(e_rows[w][:, kinds == "position"], axis=1)
            row["error_rms_m"] = float(np.sqrt(np.mean(err ** 2)))
            row["error_max_m"] = float(np.max(err))
            if np.any(kinds == "orientation"):
                ang = np.arcsin(np.minimum(np.linalg.norm(e_rows[w][:, kinds == "orientation"], axis=1), 1.0))
                row["orientation_error_rms_rad"] = float(np.sqrt(np.mean(ang ** 2)))
                row["orientation_error_max_rad"] = float(np.max(ang))
        u = res.u[1:]
        if len(u):
            lo, hi = np.asarray(ctrl.u_min, float), np.asarray(ctrl.u_max, float)
            tol = 1e-9 * np.maximum(np.abs(lo), np.abs(hi))
            sat = np.any((u >= hi - tol) | (u <= lo + tol), axis=1)
            row["saturated_fraction"] = float(np.mean(sat))
            ws = res.t[1:len(u) + 1] >= p.window_s - 1e-12
            row["saturated_fraction_window"] = float(np.mean(sat[ws])) if np.any(ws) else float("nan")
            its = res.iterations[1:]
            row["newton_iterations_mean"] = float(np.mean(its))
            row["newton_iterations_max"] = int(np.max(its))
            cpu = res.cpu_s[1:][np.isfinite(res.cpu_s[1:])]
            if cpu.size:
                row["cpu_median_us"] = float(np.median(cpu) * 1e6)
                row["cpu_p99_us"] = float(np.percentile(cpu, 99) * 1e6)
        if result_path is not None:
            ua = np.full((len(res.t), res.u.shape[1]), np.nan)
            ap = np.asarray(plant.applied, float).reshape(-1, res.u.shape[1])[:len(res.t) - 1]
            ua[1:1 + len(ap)] = ap
            res.with_arrays(y_true=y_true, error_true=e_rows, u_applied=ua).save(result_path)
    rss, peak = _worker_memory()
    row.update(wall_s=time.perf_counter() - w0, worker_pid=os.getpid(), worker_rss_mb=rss,
               worker_peak_rss_mb=peak, finished_unix_s=time.time())
    return row


def _num(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")
