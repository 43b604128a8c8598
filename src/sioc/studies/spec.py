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
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from ..errors import OptionsError

__all__ = ["StudySpecError", "CaseParams", "StudySpec", "RandomSpec", "load_spec", "parse_spec",
           "PLANTS", "CONTROLLERS", "REFERENCES", "IOC_METHODS", "STARTS", "SPECS_DIR", "shipped_spec"]

PLANTS = ("internal", "mujoco")
CONTROLLERS = ("ioc", "pd", "nmpc1", "nmpc2", "acados")
REFERENCES = ("default", "circle", "random", "helix")
#: ``ioc_method``: the IOC preset, :meth:`IOCOptions.paper` or :meth:`IOCOptions.robust` (issue 12)
IOC_METHODS = ("paper", "robust")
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
        Bundled robot (``"serial_arm"``, ``"delta"``; :func:`sioc.robots.get_robot`), or
        ``"spatial3"``, the spatial 3-joint test arm :func:`sioc.robots.spatial_arm3`
        (:data:`sioc.robots.TEST_ROBOTS`).
    robot_variant : str
        Passed as ``variant=`` to the robot builder when not empty (the delta's
        ``"paper"`` / ``"translational"`` joints).
    reference : str
        ``"default"`` (circle of eq 54 for the serial arm, helix of eq 58 for the delta),
        ``"circle"``, ``"helix"`` or ``"random"`` (seeded by ``seed``); ``"default"`` of
        ``"spatial3"`` is its tilted circle (:func:`sioc.studies.case.spatial3_reference`).
    controller : str
        ``"ioc"``, ``"pd"``, ``"nmpc1"``, ``"nmpc2"`` or ``"acados"`` (the peer; a case is
        recorded as ``skipped`` with the reason when it is not importable).
    ioc_method : str
        ``"paper"`` (:meth:`~sioc.controllers.ioc.IOCOptions.paper`, every extension off) or
        ``"robust"`` (:meth:`~sioc.controllers.ioc.IOCOptions.robust`: Qd_hat = 0.5 eta^2 Q_hat,
        1 s soft start); always one of the two presets, never the bare IOCOptions default.
        Controller ``"ioc"`` only.
    Q_hat, R_hat, Qv_hat : float
        Controller weights (scalars times identity; eq 37, Qv the velocity-term extension).
    bound : float
        Symmetric input bound |u| <= bound (N m or N).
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
    reference: str = "default"
    controller: str = "ioc"
    ioc_method: str = "paper"
    Q_hat: float = 1e12
    R_hat: float = 1.0
    Qv_hat: float = 0.0
    bound: float = 50.0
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
            _check_type(f.name, v, f.type, f.name)
            if f.type == "float":
                object.__setattr__(self, f.name, float(v))
        choices = {"plant": PLANTS, "controller": CONTROLLERS, "reference": REFERENCES,
                   "ioc_method": IOC_METHODS, "start": STARTS}
        for nm, ok in choices.items():
            if getattr(self, nm) not in ok:
                raise StudySpecError(f"{getattr(self, nm)!r} is not one of {list(ok)}", nm)
        if self.ioc_method != "paper" and self.controller != "ioc":
            raise StudySpecError(f"applies to controller 'ioc' only, not {self.controller!r}", "ioc_method")
        from ..robots import ROBOTS, TEST_ROBOTS
        if self.robot not in ROBOTS and self.robot not in TEST_ROBOTS:
            raise StudySpecError(f"unknown robot {self.robot!r}; bundled: {sorted(ROBOTS) + sorted(TEST_ROBOTS)}",
                                 "robot")
        if self.robot_variant:
            import inspect
            if "variant" not in inspect.signature({**ROBOTS, **TEST_ROBOTS}[self.robot]).parameters:
                raise StudySpecError(f"robot {self.robot!r} has no variants", "robot_variant")
        positive = ("R_hat", "bound", "eta", "t_final", "mass_scale", "inertia_scale", "actuator_gain",
                    "actuator_limit")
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
        if self.friction > 0 and self.plant != "mujoco":
            raise StudySpecError("dry friction needs plant = 'mujoco' (the internal DAE plant has none)",
                                 "friction")

    def as_dict(self) -> dict:
        """The parameters as a plain dict (field order)."""
        return dataclasses.asdict(self)

    def key(self) -> str:
        """Deterministic case key: the first 16 hex digits of SHA-256 of the canonical JSON of
        the parameters (sorted keys, shortest round-trip float repr; inf as the string "inf")."""
        return case_key(self.as_dict())


def case_key(params: dict) -> str:
    """Hash of a parameter dict (see :meth:`CaseParams.key`)."""
    canon = {k: (repr(v) if isinstance(v, float) and not math.isfinite(v) else v) for k, v in params.items()}
    text = json.dumps(canon, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


_TYPES = {"str": (str,), "float": (int, float), "int": (int,), "bool": (bool,)}


def _check_type(name, value, typ, where):
    ok = _TYPES[typ]
    if isinstance(value, bool) and typ != "bool":
        raise StudySpecError(f"expected {typ}, got the boolean {value!r}", where)
    if not isinstance(value, ok):
        raise StudySpecError(f"expected {typ}, got {type(value).__name__} {value!r}", where)


_FIELD_TYPES = {f.name: f.type for f in fields(CaseParams)}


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
                    try:
                        c = CaseParams(**{**point, **d})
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
    if name not in _FIELD_TYPES:
        raise StudySpecError(f"unknown case parameter; valid: {sorted(_FIELD_TYPES)}", where)
    if _FIELD_TYPES[name] == "float" and isinstance(value, str) and value in ("inf", "+inf"):
        value = math.inf
    _check_type(name, value, _FIELD_TYPES[name], where)
    return float(value) if _FIELD_TYPES[name] == "float" else value


def _grid(tab, where) -> tuple:
    """A product grid table (parameter -> non-empty list of values) as ((param, values), ...)."""
    tab = _table(tab, where, _FIELD_TYPES)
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
    base = _table(data.get("base", {}), "base", _FIELD_TYPES)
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
            tab = _table(r.get(kind, {}), f"random.{kind}", _FIELD_TYPES)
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
