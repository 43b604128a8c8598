"""Study specifications: TOML -> frozen dataclasses -> a deterministic list of cases.

A spec file has four tables (every key is checked; an unknown key, a value of the wrong
type or an empty grid raises :class:`StudySpecError` naming the key)::

    [study]                     # name, description, retries, save_results
    name = "serial_robustness"
    retries = 2                 # re-runs of a case whose worker died or raised

    [base]                      # the parameters every case starts from (see CaseParams)
    robot = "serial_arm"
    t_final = 1.0

    [grid]                      # product grid: every combination of these lists
    mass_scale = [0.9, 1.0, 1.1]
    controller = ["ioc", "nmpc1"]

    [[grids]]                   # optional: further product grids; the cases are the union
    delay_steps = [1]           # ([grid] first, then each [[grids]] table, duplicates dropped)

    [random]                    # optional: n seeded random draws per grid point
    n = 10
    seed = 1
    uniform = { noise_std = [0.0, 1e-5] }   # low, high
    choice = { delay_steps = [0, 1] }

A robot can also be a model file (``robot = "arm.urdf"`` or an MJCF ``"arm.xml"``, relative
to the spec file, or ``"example-robot-data:ur_description/urdf/ur5_robot.urdf"`` from that
package), loaded with :func:`sioc.load_urdf` / :func:`sioc.load_mjcf`; the case then names
the tracked frame and path as ``sioc track`` does (``frame``, ``frame_parts``, ``reference``
= ``"circle"`` or ``"hold"``, ``path_radius``, ``path_period``, ``path_normal``, ``q0``;
:func:`sioc.experiments.track.track_problem`), and its key includes the SHA-256 of the
file's content, so an edited file is never taken for a finished case.

The cases are ``grid point x random draw`` in a fixed order; each is a :class:`CaseParams`
whose :meth:`CaseParams.key` is a hash of its canonical parameters, so the same spec always
yields the same keys (the basis of ``--resume``).
"""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from ..errors import OptionsError

__all__ = ["StudySpecError", "CaseParams", "StudySpec", "RandomSpec", "load_spec", "parse_spec",
           "PLANTS", "CONTROLLERS", "REFERENCES", "FILE_REFERENCES", "FILE_FIELDS", "is_model_file",
           "resolve_robot_file", "EXAMPLE_ROBOT_DATA", "IOC_METHODS", "STARTS", "SPECS_DIR", "shipped_spec"]

PLANTS = ("internal", "mujoco")
CONTROLLERS = ("ioc", "pd", "nmpc1", "nmpc2", "acados")
REFERENCES = ("default", "circle", "random", "helix")
#: references of a model-file robot (``sioc track``'s paths; "default" is "circle")
FILE_REFERENCES = ("default", "circle", "hold")
#: parameters of a model-file robot only; a bundled robot's case leaves them out of its
#: row and key (so the keys of bundled-robot studies do not depend on them)
FILE_FIELDS = ("robot_sha256", "robot_path", "frame", "frame_parts", "path_radius", "path_period",
               "path_normal", "q0")
#: set by the loader, not by a spec
_DERIVED = ("robot_sha256", "robot_path")
#: prefix of a robot file of the PyPI package example-robot-data
EXAMPLE_ROBOT_DATA = "example-robot-data:"
_MODEL_SUFFIXES = (".urdf", ".xml", ".mjcf")
#: ``ioc_method``: the IOC options: "default" (the IOCOptions defaults), or a preset named
#: explicitly, :meth:`IOCOptions.robust` (today equal to the defaults) or :meth:`IOCOptions.paper`
IOC_METHODS = ("default", "robust", "paper")
#: ``start``: the plant's initial state
STARTS = ("model", "path")


class StudySpecError(OptionsError):
    """A study spec is malformed; ``key`` names the offending entry (e.g. ``"grid.mass_scale"``)."""

    def __init__(self, message: str, key: str = ""):
        super().__init__(f"{key}: {message}" if key else message)
        self.key = key


@dataclass(frozen=True)
class CaseParams:
    """The parameters of one closed-loop case (all plain scalars, so a case hashes canonically).

    Attributes
    ----------
    robot : str
        Bundled robot (``"serial_arm"``, ``"delta"``; :func:`sioc.robots.get_robot`), or a
        model file: a ``.urdf`` or MJCF ``.xml`` / ``.mjcf`` path (in a spec: relative to the
        spec file; in Python: to the working directory) or
        ``"example-robot-data:<path in its robots folder>"``, or ``"spatial3"``, the spatial 3-joint test arm
        :func:`sioc.robots.spatial_arm3` (:data:`sioc.robots.TEST_ROBOTS`).
    robot_variant : str
        Passed as ``variant=`` to the robot builder when not empty (the delta's
        ``"paper"`` / ``"translational"`` joints).
    robot_sha256 : str
        Model file only: SHA-256 (hex) of the file's bytes, filled in when empty; a case
        whose file no longer has this hash is refused (the file was edited).  In the key.
    robot_path : str
        Model file only: the resolved absolute path (filled in; not in the key, so a study
        can be moved and resumed).
    frame : str
        Model file only (required): the tracked frame (``model.frames``, e.g. a URDF link
        ``"tool0"``, or a body name), as ``sioc track --frame``.
    frame_parts : str
        Model file only: ``"pose"`` (6 rows: position in m, then ``sin(theta) a`` of the
        orientation error) or ``"position"`` (the frame origin, 3 rows, m).
    path_radius, path_period : float
        Model file only: radius (m) and period (s) of the circle through the frame's start
        point (``sioc track --radius --period``).
    path_normal : tuple of 3 floats
        Model file only: normal of the circle's plane (``sioc track --normal``).
    q0 : tuple of floats
        Model file only: start posture, one angle (rad) per revolute joint, zero = the file's
        zero configuration; empty: all zero.
    reference : str
        ``"default"`` (circle of eq 54 for the serial arm, helix of eq 58 for the delta, the
        circle through the frame's start point for a model file), ``"circle"``, ``"helix"``
        or ``"random"`` (seeded by ``seed``; bundled robots), ``"hold"`` (the frame's start
        pose; model files); ``"default"`` of
        ``"spatial3"`` is its tilted circle (:func:`sioc.studies.case.spatial3_reference`).
    controller : str
        ``"ioc"``, ``"pd"``, ``"nmpc1"``, ``"nmpc2"`` or ``"acados"`` (the peer; a case is
        recorded as ``skipped`` with the reason when it is not importable).
    Q_hat, R_hat, Qv_hat : float
        Controller weights (scalars times identity; eq 37, Qv the velocity-term extension).
    ioc_method : str
        ``"default"``: the IOCOptions defaults (the robust extensions of issue 12: end-point
        velocity weight, 1 s soft start); ``"robust"``: that preset named explicitly
        (:meth:`~sioc.controllers.ioc.IOCOptions.robust`, Qd_hat = 0.5 eta^2 Q_hat, 1 s soft
        start; the same options as the defaults today); ``"paper"``: the paper's method
        (:meth:`~sioc.controllers.ioc.IOCOptions.paper`, every extension off).  IOC only.
    compensate_delay : bool
        The IOC knows the input delay and compensates it (``IOCOptions.input_delay_steps =
        delay_steps``: it predicts the state ``delay_steps`` periods ahead).  IOC only.
    bound : float
        Symmetric input bound |u| <= bound (N m or N); for a model file intersected with the
        file's bounds (a URDF's effort limits, an MJCF's ctrlrange).  Default (NaN): the
        robot's default, 50 for the bundled robots, inf (the file's bounds alone) for a file.
    eta : float
        Sampling period (s), shared by controller and plant.
    t_final : float
        Length of the run (s).
    window_s : float
        Error statistics over t >= window_s (s), to leave out the start-up transient.
    plant : str
        ``"internal"`` (the symplectic DAE plant) or ``"mujoco"`` (:class:`MujocoPlant`).
    start : str
        Initial state of the plant: ``"model"`` (the bodies' initial poses, at rest) or
        ``"path"`` (on the reference at t = 0, by inverse kinematics, at rest).
    mass_scale, inertia_scale : float
        Plant body masses times mass_scale; inertia tensors times mass_scale * inertia_scale.
    damping : float
        Viscous damping (N m s/rad) at every revolute joint of the plant.
    friction : float
        Dry joint friction (N m) of the plant (MuJoCo plant only).
    actuator_gain : float
        The plant applies actuator_gain * u.
    actuator_limit : float
        The plant's actuators saturate at actuator_limit * bound (inf: never).
    noise_std : float
        Measurement noise (m) on the measured coordinates (internal plant: Gaussian on q, and
        noise_std / 0.1 s on qdot; MuJoCo plant: see :class:`MujocoPlant`).
    delay_steps : int
        The input computed at t_k is applied delay_steps sampling periods later (u = 0 before).
    disturbance : bool
        The plant is driven by the robot's paper disturbance (eq 55; none for the delta).
    disturbance_known : bool
        The controller's internal model includes that disturbance.
    seed : int
        Seed of the noise (and of a random reference).
    """

    robot: str = "serial_arm"
    robot_variant: str = ""
    robot_sha256: str = ""
    robot_path: str = ""
    frame: str = ""
    frame_parts: str = "pose"
    path_radius: float = 0.1
    path_period: float = 4.0
    path_normal: tuple = (0.0, 0.5, 1.0)
    q0: tuple = ()
    reference: str = "default"
    controller: str = "ioc"
    Q_hat: float = 1e12
    R_hat: float = 1.0
    Qv_hat: float = 0.0
    ioc_method: str = "default"
    compensate_delay: bool = False
    bound: float = math.nan
    eta: float = 0.002
    t_final: float = 1.0
    window_s: float = 0.0
    plant: str = "internal"
    start: str = "model"
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    damping: float = 0.0
    friction: float = 0.0
    actuator_gain: float = 1.0
    actuator_limit: float = math.inf
    noise_std: float = 0.0
    delay_steps: int = 0
    disturbance: bool = True
    disturbance_known: bool = True
    seed: int = 0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "bound" and isinstance(v, float) and math.isnan(v):
                continue
            _check_type(f.name, v, f.type, f.name)
            if f.type == "float":
                object.__setattr__(self, f.name, float(v))
            elif f.type == "tuple":
                object.__setattr__(self, f.name, tuple(float(x) for x in v))
        choices = {"plant": PLANTS, "controller": CONTROLLERS, "ioc_method": IOC_METHODS, "start": STARTS}
        for nm, ok in choices.items():
            if getattr(self, nm) not in ok:
                raise StudySpecError(f"{getattr(self, nm)!r} is not one of {list(ok)}", nm)
        if self.ioc_method != "default" and self.controller != "ioc":
            raise StudySpecError(f"applies to controller 'ioc' only, not {self.controller!r}", "ioc_method")
        if is_model_file(self.robot):
            self._check_model_file()
        else:
            self._check_bundled()
        positive = ("R_hat", "bound", "eta", "t_final", "mass_scale", "inertia_scale", "actuator_gain",
                    "actuator_limit", "path_radius", "path_period")
        for nm in positive:
            v = getattr(self, nm)
            if not v > 0 or (math.isinf(v) and nm != "actuator_limit" and nm != "bound"):
                raise StudySpecError(f"must be > 0 (and finite), got {v!r}", nm)
        for nm in ("Q_hat", "Qv_hat", "damping", "friction", "noise_std", "window_s", "delay_steps", "seed"):
            v = getattr(self, nm)
            if not (math.isfinite(v) and v >= 0):
                raise StudySpecError(f"must be finite and >= 0, got {v!r}", nm)
        if self.window_s >= self.t_final:
            raise StudySpecError(f"window start {self.window_s} s must be before t_final = {self.t_final} s",
                                 "window_s")
        if self.controller != "ioc":
            if self.ioc_method != "default":
                raise StudySpecError(f"only the IOC has a method choice (controller {self.controller!r})",
                                     "ioc_method")
            if self.compensate_delay:
                raise StudySpecError(f"only the IOC compensates a known delay (controller {self.controller!r})",
                                     "compensate_delay")
        if self.friction > 0 and self.plant != "mujoco":
            raise StudySpecError("dry friction needs plant = 'mujoco' (the internal DAE plant has none)",
                                 "friction")

    def _check_bundled(self):
        from ..robots import ROBOTS, TEST_ROBOTS
        ROBOTS = {**ROBOTS, **TEST_ROBOTS}
        if self.robot not in ROBOTS:
            raise StudySpecError(f"unknown robot {self.robot!r}; bundled: {sorted(ROBOTS)}, or a model file "
                                 f"(.urdf, MJCF .xml / .mjcf, or {EXAMPLE_ROBOT_DATA}<path>)", "robot")
        if self.robot_variant:
            import inspect
            if "variant" not in inspect.signature(ROBOTS[self.robot]).parameters:
                raise StudySpecError(f"robot {self.robot!r} has no variants", "robot_variant")
        defaults = {f.name: f.default for f in fields(CaseParams)}
        for nm in FILE_FIELDS:
            if getattr(self, nm) != defaults[nm]:
                raise StudySpecError(f"applies to a model-file robot only, not the bundled {self.robot!r}", nm)
        if self.reference not in REFERENCES:
            raise StudySpecError(f"{self.reference!r} is not one of {list(REFERENCES)} (robot {self.robot!r})",
                                 "reference")
        if math.isnan(self.bound):
            object.__setattr__(self, "bound", 50.0)

    def _check_model_file(self):
        if self.robot_variant:
            raise StudySpecError("variants are for bundled robots; a model file has none", "robot_variant")
        path = self.robot_path or resolve_robot_file(self.robot)
        sha, info = _model_file_info(path)
        if self.robot_sha256 and self.robot_sha256 != sha:
            raise StudySpecError(f"the file {path} changed since the case was made (SHA-256 {sha[:16]}..., "
                                 f"the case has {self.robot_sha256[:16]}...); reload the spec", "robot")
        object.__setattr__(self, "robot_path", str(path))
        object.__setattr__(self, "robot_sha256", sha)
        if isinstance(info, str):
            raise StudySpecError(info, "robot")
        if not self.frame:
            raise StudySpecError(f"a model-file robot needs the tracked frame (e.g. a URDF link); frames of "
                                 f"{Path(path).name}: {_listing(info['frames'])}", "frame")
        from ..experiments.track import check_frame
        try:
            check_frame(info["model"], self.frame)
        except OptionsError as exc:
            raise StudySpecError(f"{Path(path).name}: {exc}", "frame") from None
        if self.frame_parts not in ("pose", "position"):
            raise StudySpecError(f"{self.frame_parts!r} is not one of ['pose', 'position']", "frame_parts")
        if len(self.path_normal) != 3 or not all(math.isfinite(x) for x in self.path_normal) \
                or not any(self.path_normal):
            raise StudySpecError(f"expected 3 finite numbers, not all zero, got {list(self.path_normal)}",
                                 "path_normal")
        k = len(info["revolute"])
        if self.q0 and len(self.q0) != k:
            raise StudySpecError(f"expected {k} angles (rad), one per revolute joint {info['revolute']}, got "
                                 f"{len(self.q0)}", "q0")
        if not all(math.isfinite(x) for x in self.q0):
            raise StudySpecError(f"expected finite angles (rad), got {list(self.q0)}", "q0")
        if self.reference not in FILE_REFERENCES:
            raise StudySpecError(f"{self.reference!r} is not one of {list(FILE_REFERENCES)} (model file "
                                 f"{Path(path).name})", "reference")
        if math.isnan(self.bound):
            object.__setattr__(self, "bound", math.inf)

    @property
    def is_model_file(self) -> bool:
        """True when ``robot`` is a model file (not a bundled robot)."""
        return is_model_file(self.robot)

    def as_dict(self) -> dict:
        """The parameters as a plain dict (field order); a bundled robot's case leaves out
        the model-file parameters (:data:`FILE_FIELDS`, all at their defaults)."""
        d = dataclasses.asdict(self)
        if not self.is_model_file:
            for nm in FILE_FIELDS:
                del d[nm]
        return d

    def key(self) -> str:
        """Deterministic case key: the first 16 hex digits of SHA-256 of the canonical JSON of
        the parameters of :meth:`as_dict` (sorted keys, shortest round-trip float repr; inf as
        the string "inf"), without ``robot_path`` (the file's location; its content is in
        ``robot_sha256``)."""
        d = self.as_dict()
        d.pop("robot_path", None)
        return case_key(d)


def case_key(params: dict) -> str:
    """Hash of a parameter dict (see :meth:`CaseParams.key`)."""
    canon = {k: (repr(v) if isinstance(v, float) and not math.isfinite(v) else v) for k, v in params.items()}
    text = json.dumps(canon, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


_TYPES = {"str": (str,), "float": (int, float), "int": (int,), "bool": (bool,), "tuple": (list, tuple)}


def _check_type(name, value, typ, where):
    ok = _TYPES[typ]
    if isinstance(value, bool) and typ != "bool":
        raise StudySpecError(f"expected {typ}, got the boolean {value!r}", where)
    if not isinstance(value, ok):
        what = "a list of numbers" if typ == "tuple" else typ
        raise StudySpecError(f"expected {what}, got {type(value).__name__} {value!r}", where)
    if typ == "tuple" and not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
        raise StudySpecError(f"expected a list of numbers, got {value!r}", where)


def is_model_file(robot: str) -> bool:
    """Whether a ``robot`` value names a model file (``.urdf``, ``.xml``, ``.mjcf`` or the
    example-robot-data prefix) rather than a bundled robot."""
    return isinstance(robot, str) and (robot.startswith(EXAMPLE_ROBOT_DATA)
                                       or robot.lower().endswith(_MODEL_SUFFIXES))


def resolve_robot_file(robot: str, base=None) -> Path:
    """Absolute path of a model-file ``robot``: ``example-robot-data:<rel>`` in that package
    (:func:`sioc.model.urdf.example_robot_file`), else ``robot`` relative to the folder
    ``base`` (the spec's; default the working directory).  StudySpecError (key ``robot``)
    if the file does not exist."""
    from ..errors import ModelFileError
    if robot.startswith(EXAMPLE_ROBOT_DATA):
        from ..model.urdf import example_robot_file
        try:
            return Path(example_robot_file(robot[len(EXAMPLE_ROBOT_DATA):])).resolve()
        except ModelFileError as exc:
            raise StudySpecError(str(exc), "robot") from None
    p = Path(robot).expanduser()
    if not p.is_absolute():
        p = Path(base or ".") / p
    p = p.resolve()
    if not p.is_file():
        raise StudySpecError(f"model file {robot!r} not found ({p})", "robot")
    return p


#: (path, SHA-256) -> what the checks need of the loaded model (or the load error's message)
_FILE_INFO: dict = {}


def _model_file_info(path):
    """(SHA-256 hex of the file, info): info is a dict of the loaded model (only read), its
    frame names and revolute joints, or the message of the load error."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise StudySpecError(f"cannot read the model file: {exc}", "robot") from None
    sha = hashlib.sha256(data).hexdigest()
    key = (str(path), sha)
    if key not in _FILE_INFO:
        from ..errors import SiocError
        from ..experiments.track import load_model_file
        try:
            model = load_model_file(path)
        except SiocError as exc:
            _FILE_INFO[key] = f"cannot load the model file: {type(exc).__name__}: {exc}"
        else:
            _FILE_INFO[key] = {"model": model, "frames": sorted(getattr(model, "frames", {}) or {}),
                               "revolute": [j.name for j in model.joints if j.kind == "revolute"]}
    return sha, _FILE_INFO[key]


def _listing(names, k=12):
    names = list(names)
    return ", ".join(names[:k]) + (f", ... ({len(names)} in all)" if len(names) > k else "")


_FIELD_TYPES = {f.name: f.type for f in fields(CaseParams)}
#: the parameters a spec may set
_SPEC_FIELDS = {k: v for k, v in _FIELD_TYPES.items() if k not in _DERIVED}


@dataclass(frozen=True)
class RandomSpec:
    """Seeded random draws: ``n`` per grid point; ``uniform`` maps a parameter to (low, high),
    ``loguniform`` likewise (log-uniform, low > 0), ``choice`` to a tuple of values."""

    n: int
    seed: int = 0
    uniform: tuple = ()
    loguniform: tuple = ()
    choice: tuple = ()


@dataclass(frozen=True)
class StudySpec:
    """A parsed study: base parameters, product grid (name -> values) and random draws."""

    name: str
    description: str = ""
    base: tuple = ()           # ((param, value), ...)
    grid: tuple = ()           # ((param, (v1, v2, ...)), ...)
    extra_grids: tuple = ()    # further grids like ``grid`` ([[grids]] tables), cases unioned
    random: RandomSpec | None = None
    retries: int = 2
    save_results: bool = False
    source: str = ""

    def cases(self) -> list[CaseParams]:
        """Every case, in a deterministic order (each grid in row-major order of the keys as
        written, ``grid`` first then ``extra_grids``; the random draws of each grid point);
        duplicates are dropped."""
        base = dict(self.base)
        out, seen = [], set()
        rng = np.random.default_rng(self.random.seed) if self.random else None
        grids = [("grid", self.grid)] if self.grid or not self.extra_grids else []
        grids += [(f"grids[{i}]", g) for i, g in enumerate(self.extra_grids)]
        for gname, grid in grids:
            names = [k for k, _ in grid]
            combos = itertools.product(*[v for _, v in grid]) if names else [()]
            for combo in combos:
                point = {**base, **dict(zip(names, combo))}
                draws = [{}]
                if self.random is not None:
                    draws = [self._draw(rng) for _ in range(self.random.n)]
                for d in draws:
                    params = {**point, **d}
                    try:
                        if is_model_file(params.get("robot", "")):
                            base_dir = Path(self.source).parent if self.source else None
                            params["robot_path"] = str(resolve_robot_file(params["robot"], base_dir))
                        c = CaseParams(**params)
                    except StudySpecError as exc:
                        where = gname if exc.key in names else "random" if exc.key in d else "base"
                        raise StudySpecError(str(exc).split(": ", 1)[-1], f"{where}.{exc.key}") from None
                    k = c.key()
                    if k not in seen:
                        seen.add(k)
                        out.append(c)
        return out

    def with_base(self, **params) -> "StudySpec":
        """This study with base parameters replaced or added (e.g. a shorter ``t_final`` for a
        quick run); StudySpecError if a parameter is unknown, invalid or varied by a grid."""
        gridded = {k for g in (self.grid,) + self.extra_grids for k, _ in g}
        for k, v in params.items():
            if k in gridded:
                raise StudySpecError("varied by a grid of the study; cannot be set in the base", f"base.{k}")
            params[k] = _param(k, v, f"base.{k}")
        spec = dataclasses.replace(self, base=tuple({**dict(self.base), **params}.items()))
        spec.cases()
        return spec

    def restrict(self, **values) -> "StudySpec":
        """This study with its grids restricted to ``values`` (param -> allowed values) on the
        named axes (e.g. a coarser sweep for a quick run); a grid left with an empty axis is
        dropped.  StudySpecError if a name is not a grid axis or nothing is left."""
        axes = {k for g in (self.grid,) + self.extra_grids for k, _ in g}
        for k in values:
            if k not in axes:
                raise StudySpecError(f"not varied by any grid; grid axes: {sorted(axes)}", f"grid.{k}")
        keep = {k: {_param(k, v, f"grid.{k}") for v in vs} for k, vs in values.items()}

        def cut(grid):
            g = tuple((k, tuple(v for v in vs if k not in keep or v in keep[k])) for k, vs in grid)
            return g if all(vs for _, vs in g) else None
        main = cut(self.grid) if self.grid else None
        extra = tuple(g for g in (cut(x) for x in self.extra_grids) if g)
        if main is None and not extra:
            raise StudySpecError(f"no case left after restricting to {values}", "grid")
        spec = dataclasses.replace(self, grid=main or (), extra_grids=extra)
        spec.cases()
        return spec

    def _draw(self, rng) -> dict:
        d = {}
        r = self.random
        for nm, (lo, hi) in r.uniform:
            d[nm] = _cast(nm, float(rng.uniform(lo, hi)))
        for nm, (lo, hi) in r.loguniform:
            d[nm] = _cast(nm, float(np.exp(rng.uniform(np.log(lo), np.log(hi)))))
        for nm, vals in r.choice:
            d[nm] = vals[int(rng.integers(len(vals)))]
        return d


def _cast(name, x):
    return int(round(x)) if _FIELD_TYPES[name] == "int" else x


def _table(obj, where, allowed):
    if not isinstance(obj, dict):
        raise StudySpecError(f"expected a table, got {type(obj).__name__}", where)
    unknown = sorted(set(obj) - set(allowed))
    if unknown:
        raise StudySpecError(f"unknown key(s) {unknown}; valid: {sorted(allowed)}",
                             f"{where}.{unknown[0]}" if where else unknown[0])
    return obj


def _param(name, value, where):
    if name not in _SPEC_FIELDS:
        raise StudySpecError(f"unknown case parameter; valid: {sorted(_SPEC_FIELDS)}", where)
    if _FIELD_TYPES[name] == "float" and isinstance(value, str) and value in ("inf", "+inf"):
        value = math.inf
    _check_type(name, value, _FIELD_TYPES[name], where)
    if _FIELD_TYPES[name] == "tuple":
        return tuple(float(x) for x in value)
    return float(value) if _FIELD_TYPES[name] == "float" else value


def _grid(tab, where) -> tuple:
    """A product grid table (parameter -> non-empty list of values) as ((param, values), ...)."""
    tab = _table(tab, where, _SPEC_FIELDS)
    out = []
    for k, vals in tab.items():
        if not isinstance(vals, list):
            raise StudySpecError(f"a grid entry must be a list of values, got {vals!r}", f"{where}.{k}")
        if not vals:
            raise StudySpecError("empty grid (no values): the study would have no cases", f"{where}.{k}")
        out.append((k, tuple(_param(k, v, f"{where}.{k}[{i}]") for i, v in enumerate(vals))))
    return tuple(out)


def parse_spec(data: dict, source: str = "") -> StudySpec:
    """Build a :class:`StudySpec` from a parsed TOML document (a dict); StudySpecError names the key."""
    _table(data, "", ("study", "base", "grid", "grids", "random"))
    study = _table(data.get("study", {}), "study", ("name", "description", "retries", "save_results"))
    name = study.get("name", Path(source).stem if source else "study")
    for k, typ in (("name", str), ("description", str)):
        if k in study and not isinstance(study[k], typ):
            raise StudySpecError(f"expected a string, got {study[k]!r}", f"study.{k}")
    retries = study.get("retries", 2)
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise StudySpecError(f"expected an integer >= 0, got {retries!r}", "study.retries")
    save = study.get("save_results", False)
    if not isinstance(save, bool):
        raise StudySpecError(f"expected true or false, got {save!r}", "study.save_results")
    base = _table(data.get("base", {}), "base", _SPEC_FIELDS)
    base_t = tuple((k, _param(k, v, f"base.{k}")) for k, v in base.items())
    grid_t = _grid(data.get("grid", {}), "grid")
    extra = data.get("grids", [])
    if not isinstance(extra, list):
        raise StudySpecError(f"expected an array of tables ([[grids]]), got {type(extra).__name__}", "grids")
    extra_t = tuple(_grid(g, f"grids[{i}]") for i, g in enumerate(extra))
    rnd = None
    if "random" in data:
        r = _table(data["random"], "random", ("n", "seed", "uniform", "loguniform", "choice"))
        n = r.get("n")
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise StudySpecError(f"expected an integer >= 1 (draws per grid point), got {n!r}", "random.n")
        seed = r.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise StudySpecError(f"expected an integer >= 0, got {seed!r}", "random.seed")
        parts = {}
        for kind in ("uniform", "loguniform", "choice"):
            tab = _table(r.get(kind, {}), f"random.{kind}", _SPEC_FIELDS)
            items = []
            for k, v in tab.items():
                where = f"random.{kind}.{k}"
                if not isinstance(v, list) or not v:
                    raise StudySpecError(f"expected a non-empty list, got {v!r}", where)
                if kind == "choice":
                    items.append((k, tuple(_param(k, x, f"{where}[{i}]") for i, x in enumerate(v))))
                    continue
                if _FIELD_TYPES[k] not in ("float", "int"):
                    raise StudySpecError(f"{kind} draws need a numeric parameter, {k} is {_FIELD_TYPES[k]}", where)
                if len(v) != 2 or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
                    raise StudySpecError(f"expected [low, high], got {v!r}", where)
                lo, hi = float(v[0]), float(v[1])
                if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi) or (kind == "loguniform" and lo <= 0):
                    raise StudySpecError(f"need finite low <= high{' and low > 0' if kind == 'loguniform' else ''}, "
                                         f"got {v!r}", where)
                items.append((k, (lo, hi)))
            parts[kind] = tuple(items)
        if not any(parts.values()):
            raise StudySpecError("no parameter to draw (give uniform, loguniform or choice)", "random")
        rnd = RandomSpec(n=n, seed=seed, **parts)
    spec = StudySpec(name=name, description=study.get("description", ""), base=base_t, grid=grid_t,
                     extra_grids=extra_t, random=rnd, retries=retries, save_results=save, source=source)
    spec.cases()          # validate every case now (the error names the key)
    return spec


#: the study specs shipped inside the package (``studies/<name>.toml`` in a checkout links here)
SPECS_DIR = Path(__file__).resolve().parent / "specs"


def shipped_spec(name: str) -> Path:
    """Path of the shipped spec ``name`` (e.g. ``"cosim_robustness_delta"``); StudySpecError
    listing the shipped ones if there is none."""
    path = SPECS_DIR / f"{name}.toml"
    if not path.is_file():
        have = sorted(p.stem for p in SPECS_DIR.glob("*.toml"))
        raise StudySpecError(f"no shipped study spec {name!r}; shipped: {have}", "spec")
    return path


def load_spec(path) -> StudySpec:
    """Read and parse a TOML study spec (StudySpecError on a syntax error or a malformed entry)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise StudySpecError(f"cannot read the spec: {exc}", str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        raise StudySpecError(f"TOML syntax error: {exc}", str(path)) from None
    return parse_spec(data, source=str(path))
