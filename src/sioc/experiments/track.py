"""Track a Cartesian pose path with the IOC on a user's robot (issue 9, part 6).

:func:`track` loads a URDF or MJCF file (or takes a :class:`~sioc.model.Model`), adds a
:class:`~sioc.model.FrameOutput` on the named frame (its reference orientation is the frame's
orientation at the start posture, so the orientation rows are ``sin(theta) a`` of the
orientation error, well away from their branch at theta = pi/2), starts on the path at rest
in the joints' start posture plus the path's velocity, and runs the
:class:`~sioc.controllers.ioc.SymplecticIOC` against the internal plant and against MuJoCo
(:class:`~sioc.plants.MujocoPlant`), under the model's input bounds (a URDF's effort limits).
Each run is written as a Result, with a figure of the position / orientation error (log
scale, m and rad), the inputs with their bounds (N m) and, with a posture task, the posture
deviation (rad).  ``sioc track MODEL_FILE --frame tool0 --path circle`` is the same from the
command line.

:func:`run_tracking` is the model-agnostic part (a compiled model, a reference, an initial
state), used by the examples.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..compiled import compile_model, consistent_initial_state
from ..compiled.initial_state import InitialState
from ..compiled.inverse_kinematics import kinematic_conditioning, output_kinematic_rank, output_rates_to_velocities
from ..compiled.joint_reference import reference_derivatives
from ..controllers.ioc import IOCOptions, SymplecticIOC
from ..dynamics import coordinate_joints, state_from_joint_coordinates
from ..controllers.references import CirclePath3D, PosePath
from ..errors import ModelError, OptionsError, WorkspaceError
from ..integrators import StepOptions
from ..model import FrameOutput, JointOutput
from ..model import quaternion as quat
from .closed_loop import run_closed_loop

__all__ = ["joint_state", "run_tracking", "track", "track_problem", "TrackProblem", "check_frame",
           "output_row_kinds", "load_model_file"]


def joint_state(cm, theta, theta_dot=None, *, reference=None, t0: float = 0.0) -> InitialState:
    """A consistent DAE state of a tree of revolute and prismatic joints from joint coordinates
    (rad or m, zero at the model's q0).

    Parameters
    ----------
    cm : CompiledModel
        A tree of revolute, prismatic and fixed joints (:func:`sioc.dynamics.state_from_joint_coordinates`).
    theta : array_like (k,)
        Joint coordinates of :func:`sioc.dynamics.coordinate_joints` (the revolute and prismatic
        joints in model order): angles (rad) and slides (m).
    theta_dot : array_like (k,), optional
        Joint rates (rad/s, m/s); default zero.  Exclusive with ``reference``.
    reference : callable, optional
        y~(t) (r,): the velocities are then the minimum-norm qdot with y_q qdot = dy~/dt(t0)
        (5-point differences), so that a run starts on the path with the path's velocity.
    """
    joints = coordinate_joints(cm)
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (len(joints),):
        raise OptionsError(f"joint_state: theta must have {len(joints)} entries for the joints {list(joints)}, "
                           f"got shape {theta.shape}")
    thd = np.zeros(len(joints)) if theta_dot is None else np.asarray(theta_dot, dtype=float)
    q, qd = state_from_joint_coordinates(cm, theta, thd)
    if reference is not None:
        if theta_dot is not None:
            raise OptionsError("joint_state: give theta_dot or reference, not both")
        _, yd, _ = reference_derivatives(reference, t0)
        qd = output_rates_to_velocities(cm, q, yd, t0)
    return consistent_initial_state(cm, q, qd, t0)


def output_row_kinds(model) -> list[str]:
    """Kind of every output row: 'position' (m), 'orientation' (rad), 'joint' (rad or m)."""
    kinds = []
    for o in model.outputs:
        if isinstance(o, FrameOutput):
            kinds += (["position"] * 3 if o.parts in ("pose", "position") else []) + \
                     (["orientation"] * 3 if o.parts in ("pose", "orientation") else [])
        elif isinstance(o, JointOutput):
            kinds.append("joint")
        else:
            kinds += ["position"] * o.size
    return kinds


def _summary(res, controller, cm, after: float) -> dict:
    """Error figures of one run: worst norms after ``after`` s, bound violations, posture."""
    kinds = np.array(output_row_kinds(cm.model))
    w = res.t >= after - 1e-12
    out = {"status": str(res.status), "message": res.message, "after_s": after,
           "bound_violations": int(np.sum(res.bound_violations)), "steps": int(len(res.t) - 1)}
    err = np.asarray(res.error)
    for kind, key in (("position", "position_error_m"), ("orientation", "orientation_error_rad"),
                      ("joint", "joint_error")):
        rows = kinds == kind
        if rows.any() and w.any():
            e = np.linalg.norm(err[w][:, rows], axis=1)
            if kind == "orientation":     # the rows are sin(theta) a of the orientation error
                e = np.arcsin(np.minimum(e, 1.0))
            out[key] = float(np.max(e))
    cpu = np.asarray(res.cpu_s)[1:]
    out["step_time_us_median"] = float(np.nanmedian(cpu) * 1e6) if cpu.size else float("nan")
    lo, hi = controller.u_min, controller.u_max
    out["saturated_fraction"] = float(np.mean(np.any((np.abs(res.u[1:] - hi) < 1e-9) |
                                                     (np.abs(res.u[1:] - lo) < 1e-9), axis=1)))
    if controller.posture_joints:
        r = cm.sizes.r
        full = np.array([np.array(controller.model.output(q)).ravel()[r:] for q in res.q])
        dev = np.abs(full - np.array([controller.posture_nominal(tt) for tt in res.t]))
        out["posture_deviation_rad"] = float(dev.max())
        out["posture_joints"] = list(controller.posture_joints)
    out["output_rank"] = int(controller.output_rank)
    return out


def _figure(res, controller, cm, summary, path: Path, title: str) -> Path:
    from .plots import plt, save
    kinds = np.array(output_row_kinds(cm.model))
    t = res.t
    panels = [k for k in ("position", "orientation", "joint") if (kinds == k).any()]
    has_posture = bool(controller.posture_joints)
    n = len(panels) + 1 + int(has_posture)
    fig, axes = plt().subplots(n, 1, figsize=(7.5, 2.3 * n), sharex=True)
    axes = np.atleast_1d(axes)
    units = {"position": "m", "orientation": "rad", "joint": "rad or m"}
    for ax, k in zip(axes, panels):
        e = np.linalg.norm(res.error[:, kinds == k], axis=1)
        ax.semilogy(t, np.maximum(e, 1e-16), lw=1)
        ax.set_ylabel(f"|{k} error| ({units[k]})")
        ax.axvline(summary["after_s"], color="0.6", ls=":", lw=1)
        ax.grid(True, which="both", alpha=0.3)
    ax = axes[len(panels)]
    lo, hi = controller.u_min, controller.u_max
    for i in range(res.u.shape[1]):
        line, = ax.plot(t[1:], res.u[1:, i], lw=1, label=f"u{i + 1}")
        for b in (lo[i], hi[i]):
            if np.isfinite(b):
                ax.axhline(b, color=line.get_color(), ls="--", lw=0.6)
    ax.set_ylabel("input u (N m or N)\n(dashed: bounds)")
    ax.legend(fontsize=6, ncol=min(7, res.u.shape[1]), loc="upper right")
    ax.grid(True, alpha=0.3)
    if has_posture:
        ax = axes[-1]
        r = cm.sizes.r
        full = np.array([np.array(controller.model.output(q)).ravel()[r:] for q in res.q])
        nominal = np.array([controller.posture_nominal(tt) for tt in t])
        for i, j in enumerate(controller.posture_joints):
            ax.plot(t, full[:, i] - nominal[:, i], lw=1, label=j)
        ax.axhline(0.1, color="k", ls="--", lw=0.6); ax.axhline(-0.1, color="k", ls="--", lw=0.6)
        slide = any(controller.model.model.joint(j).kind == "prismatic" for j in controller.posture_joints)
        ax.set_ylabel(f"posture - nominal ({'rad, m' if slide else 'rad'})\n(dashed: +-0.1)")
        ax.legend(fontsize=6, ncol=4)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(title, fontsize=9)
    return save(fig, path)


def run_tracking(cm, reference, initial: InitialState, options: IOCOptions | None = None, *,
                 t_final: float = 4.0, plants=("internal", "mujoco"), out=None, after: float = 1.0,
                 error_threshold: float | None = 1e-3, mujoco_substeps: int = 10, progress: bool = False,
                 name: str | None = None) -> dict:
    """Run the IOC on ``cm`` tracking ``reference`` from ``initial`` against each plant.

    Parameters
    ----------
    cm : CompiledModel
        Controller and plant model (its outputs are the tracked rows).
    reference : Reference
        y~(t) (r,).
    initial : InitialState
        Start state (on the path: see :func:`joint_state`).
    options : IOCOptions
        Weights, bounds (default: the model's ``input_bounds`` when they exist), eta; default
        ``IOCOptions()`` (its defaults include the robust extensions: end-point velocity
        weight and 1 s soft start, see :mod:`sioc.controllers.ioc`).
    t_final : float
        End time (s).
    plants : sequence of {"internal", "mujoco"}
        The internal symplectic plant (same model, eps 1e-10) and/or MuJoCo (RK4,
        ``mujoco_substeps`` steps per sampling period, ctrlrange = the bounds).
    out : path, optional
        Folder for ``<plant>.json/.npz`` Results, ``<plant>.png`` figures and ``summary.json``.
    after : float
        Start (s) of the window of the error figures.
    error_threshold : float, optional
        The degradation criterion of :func:`run_closed_loop` (after ``after``).

    Returns
    -------
    dict plant -> (Result, summary dict); ``summary["_controller"]`` is the run's controller.
    """
    opts = options if options is not None else IOCOptions()
    name = name or cm.model.name
    runs = {}
    for plant_name in plants:
        ctrl = SymplecticIOC(cm, reference, opts)
        if plant_name == "internal":
            from ..plants import InternalPlant
            plant = InternalPlant(cm, StepOptions(eta=opts.eta, eps=1e-10, max_iter=50), initial_state=initial)
        elif plant_name == "mujoco":
            from ..plants import MujocoPlant
            bound = np.maximum(np.abs(ctrl.u_min), np.abs(ctrl.u_max))
            plant = MujocoPlant(cm, eta=opts.eta, substeps=mujoco_substeps, initial_state=initial, u_bound=bound)
        else:
            raise OptionsError(f"unknown plant {plant_name!r}; valid: 'internal', 'mujoco'")
        res = run_closed_loop(ctrl, plant, t_final, progress=progress, error_threshold=error_threshold,
                              error_after=after, metadata={"experiment": "track", "robot": name})
        summary = _summary(res, ctrl, cm, after)
        summary.update(Q_hat=_weight(opts.Q_hat), R_hat=_weight(opts.R_hat), Qv_hat=_weight(opts.Qv_hat),
                       eta=opts.eta, posture_weight=opts.posture_weight, t_final=float(t_final))
        runs[plant_name] = (res, summary)
        summary["_controller"] = ctrl        # for benchmarks / inspection; not written to JSON
        if out is not None:
            folder = Path(out)
            folder.mkdir(parents=True, exist_ok=True)
            res.save(folder / plant_name)
            _figure(res, ctrl, cm, summary, folder / f"{plant_name}.png",
                    f"{name}: IOC on the {plant_name} plant, status {res.status}")
    if out is not None:
        (Path(out) / "summary.json").write_text(json.dumps({k: public(v[1]) for k, v in runs.items()},
                                                           indent=2, default=str))
    return runs


def nominal_posture(cm, reference, initial: InitialState, t_final: float, joints, dt: float = 0.02):
    """The path's least-change inverse kinematics as a joint trajectory (rad) of ``joints``.

    :func:`sioc.compiled.joint_reference.joint_space_reference` solves the IK of ``reference``
    on a grid of ``dt`` s from ``initial.q`` with continuation (the minimum-norm Newton step
    leaves the self-motion where the previous sample had it); the joint angles become a
    :class:`JointTrajectory` (not-a-knot cubic splines).  Used as the moving nominal of the
    posture task of a redundant robot, whose joints must move with the path.
    """
    import casadi as cs
    from ..compiled.joint_reference import joint_space_reference
    from ..controllers.references import JointTrajectory
    from ..model.imported import joint_coordinate
    grid = np.arange(0.0, t_final + 2 * dt, dt)
    jr = joint_space_reference(cm, reference, grid, q_guess=initial.q)
    # the coordinates the posture rows measure (JointOutput: rad or m, zero at q0), angles
    # unwrapped along the path
    model = cm.model
    q = cs.SX.sym("q", cm.sizes.n)
    kin = model.kinematics(q)
    f = cs.Function("posture_coordinates", [q], [cs.vertcat(*[joint_coordinate(model, j, kin) for j in joints])])
    theta = np.array(f.map(len(jr.t))(jr.q.T)).T.reshape(len(jr.t), len(joints))
    for c, j in enumerate(joints):
        if model.joint(j).kind == "revolute":
            theta[:, c] = np.unwrap(theta[:, c])
    return JointTrajectory(jr.t, theta, bc_type="not-a-knot")


def public(summary: dict) -> dict:
    """The JSON-serializable part of a run summary (keys not starting with '_')."""
    return {k: v for k, v in summary.items() if not k.startswith("_")}


def _weight(w):
    a = np.asarray(w, dtype=float)
    return float(a) if a.ndim == 0 else a.tolist()


def load_model_file(path, *, locked_joints=None):
    """A Model from a ``.urdf`` or MJCF (``.xml``/``.mjcf``) file."""
    from ..model.mjcf_import import load_mjcf
    from ..model.urdf import load_urdf
    p = Path(path)
    if p.suffix.lower() == ".urdf":
        return load_urdf(p, locked_joints=locked_joints)
    if locked_joints:
        raise OptionsError("locked_joints applies to URDF files only")
    return load_mjcf(p)


@dataclass(frozen=True)
class TrackProblem:
    """What :func:`track` runs, before any run: the pieces :func:`run_tracking` takes.

    Attributes
    ----------
    model : Model
        The robot with the tracked :class:`~sioc.model.FrameOutput` added (its only output).
    output : FrameOutput
        That output (its reference orientation fixed: the frame's at the start posture), so a
        perturbed copy of the robot (another load of the same file) can carry the same rows.
    cm : CompiledModel
        ``compile_model(model)``.
    reference : Reference
        y~(t): :class:`PosePath` (6 rows) for ``parts="pose"``, the :class:`CirclePath3D`
        (3 rows, m) for ``parts="position"``.
    initial : InitialState
        On the path at t = 0 with the path's velocity (:func:`joint_state`).
    options : IOCOptions
        The given options (default: Q_hat = 1e13, R_hat = 1, eta = 2 ms, the model's input
        bounds) with the moving ``posture_nominal`` filled in for a redundant robot.
    """

    model: object
    output: FrameOutput
    cm: object
    reference: object
    initial: InitialState
    options: IOCOptions


def _frame_of(model, frame: str):
    """(body, point (3,), rotation (3, 3)) of a frame in ``model.frames`` or of a body name;
    OptionsError naming the valid frames otherwise."""
    frames = getattr(model, "frames", {}) or {}
    if frame in frames:
        fr = frames[frame]
        if fr.body is None:
            raise OptionsError(f"model {model.name!r}: frame {frame!r} is fixed to the ground; it cannot be "
                               "tracked")
        return fr.body, np.asarray(fr.position, float), np.asarray(fr.rotation, float)
    try:
        model.body(frame)
    except Exception:
        raise OptionsError(f"model {model.name!r} has no frame or body {frame!r}; frames: "
                           f"{sorted(frames)}") from None
    return frame, np.zeros(3), np.eye(3)


def check_frame(model, frame: str) -> None:
    """OptionsError unless ``frame`` is a movable frame or body of ``model`` (the check
    :func:`track_problem` makes first, without compiling anything)."""
    _frame_of(model, frame)


def track_problem(model, frame: str, *, parts: str = "pose", path: str = "circle", radius: float = 0.1,
                  period: float = 4.0, normal=(0.0, 0.5, 1.0), q0=None, t_final: float = 4.0,
                  options: IOCOptions | None = None, locked_joints=None) -> TrackProblem:
    """Build what :func:`track` runs (parameters as there); the study runner
    (:mod:`sioc.studies.case`) runs these pieces under its own plants.

    ``parts`` : {"pose", "position"}: track the frame's pose (6 rows: position in m, then
    ``sin(theta) a`` of the orientation error) or its origin only (3 rows, m).
    """
    from ..model import Model
    if parts not in ("pose", "position"):
        raise OptionsError(f"unknown parts {parts!r}; valid: 'pose', 'position'")
    if path not in ("circle", "hold"):
        raise OptionsError(f"unknown path {path!r}; valid: 'circle', 'hold'")
    if not isinstance(model, Model):
        model = load_model_file(model, locked_joints=locked_joints)
    if model.outputs:
        raise OptionsError(f"model {model.name!r} already has outputs {[o.name for o in model.outputs]}; "
                           "track adds the frame output itself")
    body, point, rot = _frame_of(model, frame)
    cm0 = compile_model(model)
    joints = coordinate_joints(cm0)
    theta0 = np.zeros(len(joints)) if q0 is None else np.asarray(q0, dtype=float)
    if theta0.shape != (len(joints),):
        raise OptionsError(f"q0 must have {len(joints)} entries (joints {list(joints)}), got shape {theta0.shape}")
    try:
        q, _ = state_from_joint_coordinates(cm0, theta0)
    except ModelError as exc:
        raise ModelError(f"{exc}; track sets its start posture by joint coordinates: lock the other joints "
                         "(locked_joints, sioc track --lock NAME), e.g. a gripper's mimic or closed-chain joints") from None
    i = cm0.model.body_index(body)
    e = q[7 * i + 3:7 * i + 7]
    R_frame = quat.rotation_matrix(e / np.linalg.norm(e)) @ rot
    p_frame = q[7 * i:7 * i + 3] + quat.rotation_matrix(e / np.linalg.norm(e)) @ point
    output = FrameOutput(f"{frame}_{parts}", body, point, rot, R_frame, parts)
    model.add_output(output)
    cm = compile_model(model)
    if path == "circle":
        pos = CirclePath3D.through(p_frame, radius, period, normal)
    else:
        pos = CirclePath3D.through(p_frame, radius, 1e300, normal)    # a constant point, numerically
    ref = PosePath(pos, R_frame) if parts == "pose" else pos
    if path == "circle":
        # a start at a kinematic singularity of the frame (e.g. an arm stretched straight at
        # its zero posture) cannot move along the path: fail here, naming it, instead of a
        # diverging run (holding such a pose is fine)
        g = output_kinematic_rank(cm)         # the rows' rank at a generic posture
        if g == 0:
            raise WorkspaceError(
                f"model {model.name!r}: no posture of the joints moves frame {frame!r} ({parts}) (e.g. a "
                "point on its own joint's axis), so no path can be followed; track another frame", time=0.0)
        # rows no posture moves (a planar arm's out-of-plane row) are no singularity; a path
        # that needs them fails below, where its start rate cannot be met
        ratio = kinematic_conditioning(cm, q, rank=g)
        if ratio < 1e-8:
            raise WorkspaceError(
                f"model {model.name!r}: the start posture q0 = {np.array2string(theta0, precision=4)} (rad, m) "
                f"(joints {list(joints)}) is a kinematic singularity of frame {frame!r} ({parts}): "
                f"sigma_min/sigma_max of [Phi_q; y_q] = {ratio:.2e}, so the path's motion asks for unbounded "
                "joint rates there; start from another posture (q0, sioc track --q0)", time=0.0)
    init = joint_state(cm, theta0, reference=ref)
    y0 = np.array(cm.output(init.q)).ravel()
    if np.abs(y0 - ref(0.0)).max() > 1e-9:
        raise WorkspaceError(f"start pose of {frame!r} is off the path by {np.abs(y0 - ref(0.0)).max():.2e}")
    if options is None:
        lo, hi = getattr(model, "input_bounds", None) or (-np.inf, np.inf)
        options = IOCOptions(Q_hat=1e13, R_hat=1.0, u_min=lo, u_max=hi, eta=0.002)
    if options.posture is not False and options.posture_nominal is None and path != "hold":
        from ..controllers.ioc import output_sensitivity_rank, posture_joints
        if options.posture is True or output_sensitivity_rank(cm) < cm.sizes.m:
            options = replace(options, posture_nominal=nominal_posture(cm, ref, init, t_final,
                                                                       posture_joints(cm.model)))
    return TrackProblem(model=model, output=output, cm=cm, reference=ref, initial=init, options=options)


def track(model, frame: str, *, path: str = "circle", radius: float = 0.1, period: float = 4.0,
          normal=(0.0, 0.5, 1.0), q0=None, t_final: float = 4.0, plants=("internal", "mujoco"),
          options: IOCOptions | None = None, out=None, after: float = 1.0,
          error_threshold: float | None = 1e-3, locked_joints=None, mujoco_substeps: int = 10,
          progress: bool = False, parts: str = "pose") -> dict:
    """Track a pose path of frame ``frame`` of a robot with the IOC (module docstring).

    Parameters
    ----------
    model : path or Model
        A URDF / MJCF file or a sioc Model (a tree of revolute and prismatic joints with
        JointTorque motors; lock others, e.g. mimic joints, with ``locked_joints``).
    frame : str
        Name in ``model.frames`` (e.g. ``"tool0"``) or a body name.
    path : {"circle", "hold"}
        ``"circle"``: the frame's origin runs a circle of ``radius`` (m) and ``period`` (s) in
        the plane of normal ``normal`` (tilted by default) through its start point, at constant
        orientation; ``"hold"``: the start pose.
    q0 : array_like (k,), optional
        Start posture: joint values (revolute rad, prismatic m, in model order), zero = the
        file's zero configuration (default).  A start at a kinematic singularity of the frame
        (an arm stretched straight, common at zero) is refused with a WorkspaceError.
    options : IOCOptions, optional
        Default: Q_hat = 1e13, Qv_hat = 0, R_hat = 1, eta = 2 ms, bounds = the model's
        ``input_bounds`` (a URDF's effort limits; +-inf where unbounded), the other fields the
        IOCOptions defaults (end-point velocity weight Qd_hat = 0.5 eta^2 Q_hat, 1 s soft start:
        a user's robot gets the robust law, not the paper's bare one).
    parts : {"pose", "position"}
        Track the whole pose (default) or the frame origin only (3 rows, m).
    Other parameters as in :func:`run_tracking`.

    Returns
    -------
    dict plant -> (Result, summary)
    """
    pb = track_problem(model, frame, parts=parts, path=path, radius=radius, period=period, normal=normal,
                       q0=q0, t_final=t_final, options=options, locked_joints=locked_joints)
    return run_tracking(pb.cm, pb.reference, pb.initial, pb.options, t_final=t_final, plants=plants, out=out,
                        after=after, error_threshold=error_threshold, mujoco_substeps=mujoco_substeps,
                        progress=progress, name=pb.model.name)
