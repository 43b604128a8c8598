"""Bad-input catalogue (issue 10, target 1): every row is one bad action on the public
API or the ``sioc`` command line and the behaviour the issue asks for.

Each row ``C(id, point, action, expect)`` names the issue point it checks (``"8"``,
``"9"``, ... or ``"api"`` for general input validation), a callable ``action(ctx)``
doing the bad thing with the shared compiled models of ``ctx``, and what must happen:

* ``Raises(exc, *words)``: a typed :mod:`sioc.errors` exception of class ``exc`` whose
  message contains every word (case-insensitive); anything else - a return value
  (silent acceptance) or an untyped exception (a traceback from inside the library) -
  fails the row with a message saying which;
* ``Warns(category, *words)``: the call completes and emits that warning;
* ``Works(check)``: the call returns and ``check(result)`` holds (mechanisms the issue
  says must be handled, e.g. redundant constraints);
* ``Fails(exc, *words)``: a run either raises ``exc`` or returns a Result with status
  ``"failed"`` (never ``"completed"``) whose ``metadata["failure"]`` names ``exc`` or a
  subclass of it, with step, time and residual, and whose message contains the words;
* ``SafeOrRefused(exc, check)``: typed refusal, or success with ``check`` true;
* ``Cli(*words)``: the action runs the ``sioc`` console script; it must exit non-zero
  (not by a signal), print no ``Traceback``, and its last stderr line must say
  ``error`` and contain the words (one line naming the problem);
* ``Proc()``: the action runs a Python script in a subprocess (for faults that could
  kill the interpreter); the script must exit 0 (it prints ``typed <Error>`` when the
  library refuses with a typed error).
"""
from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
import textwrap
import traceback
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

import sioc
from sioc import compile_model, consistent_initial_state, simulate
from sioc.compiled import project_positions
from sioc.errors import (CompilationError, ConstraintRankError, ConvergenceError, InitialStateError, LCPError,
                         MeasurementError, ModelError, OptionsError, ResultFileError, RunFailure,
                         ShapeError, SiocError)
from sioc.integrators import StepOptions, SymplecticStepper
from sioc.interfaces import PlantState
from sioc.model import (BodyTorque, CustomConstraint, JointDamping, JointTorque, Model,
                        PointForce, PointOutput, Revolute, RigidBody, Spherical)
from sioc.model import quaternion as quat
from sioc.results import Result

SRC = Path(sioc.__file__).resolve().parents[1]
NAN, INF = float("nan"), float("inf")
E_X = quat.from_axis_angle((0, 1, 0), np.pi / 2)    # body z axis along global +X
E_Y = quat.from_axis_angle((1, 0, 0), -np.pi / 2)   # body z axis along global +Y


# ============================================================================ expectations
def _words(obj):
    if isinstance(obj.words, str):
        object.__setattr__(obj, "words", (obj.words,))


@dataclass(frozen=True)
class Raises:
    exc: type
    words: tuple = ()
    check: Callable | None = None       # extra check on the exception
    __post_init__ = _words


@dataclass(frozen=True)
class Warns:
    category: type
    words: tuple = ()
    __post_init__ = _words


@dataclass(frozen=True)
class Works:
    check: Callable | None = None


@dataclass(frozen=True)
class Fails:
    exc: type
    words: tuple = ()
    __post_init__ = _words


@dataclass(frozen=True)
class SafeOrRefused:
    exc: type
    check: Callable


@dataclass(frozen=True)
class Cli:
    words: tuple = ()
    __post_init__ = _words


@dataclass(frozen=True)
class Proc:
    pass


@dataclass(frozen=True)
class C:
    id: str
    point: str
    action: Callable
    expect: object


def raises(exc, *words, check=None):
    return Raises(exc, tuple(words), check)


def _lower(s) -> str:
    return str(s).lower()


def _untyped(exc: BaseException) -> str:
    tb = traceback.extract_tb(exc.__traceback__)
    where = next((f"{Path(f.filename).name}:{f.lineno}" for f in reversed(tb)
                  if "sioc" in f.filename and "test_bad_input" not in f.filename), "?")
    return f"untyped {type(exc).__name__} escaped from the library ({where}): {exc}"


# ============================================================================ shared context
def _bar(name, centre, e, length=1.0, mass=1.0):
    return RigidBody.cylinder(name, mass, length, 0.01, centre, e)


def _one_link(name="cat_one_link"):
    m = Model(name, gravity=(0, -9.8, 0))
    m.add_body(_bar("link", (0.5, 0, 0), E_X))
    return m


def _pendulum(name="cat_pendulum"):
    m = _one_link(name)
    m.revolute("hinge", None, "link", point=(0, 0, 0), axis=(0, 0, 1))
    return m


def _double_hinge():
    m = _one_link("cat_double_hinge")
    m.revolute("hingeA", None, "link", point=(0, 0, 0), axis=(0, 0, 1))
    m.revolute("hingeB", None, "link", point=(0, 0, 0), axis=(0, 0, 1))
    return m


def _four_bar():
    """Planar four-bar of revolutes about Z modelled in 3-D: 3 redundant rows."""
    m = Model("cat_four_bar", gravity=(0, -9.8, 0))
    m.add_body(_bar("crank", (0, 0.5, 0), E_Y))
    m.add_body(_bar("coupler", (1, 1, 0), E_X, length=2.0))
    m.add_body(_bar("rocker", (2, 0.5, 0), E_Y))
    m.revolute("jA", None, "crank", point=(0, 0, 0), axis=(0, 0, 1))
    m.revolute("jB", "crank", "coupler", point=(0, 1, 0), axis=(0, 0, 1))
    m.revolute("jC", "coupler", "rocker", point=(2, 1, 0), axis=(0, 0, 1))
    m.revolute("jD", None, "rocker", point=(2, 0, 0), axis=(0, 0, 1))
    return m


def _quiet_compile(model):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return compile_model(model)


class Ctx:
    """Lazily built shared objects (one compile per model and module)."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self._n = 0

    def dir(self, name: str) -> Path:
        self._n += 1
        d = self.tmp / f"{self._n:03d}_{name}"
        d.mkdir(parents=True)
        return d

    @cached_property
    def arm(self):
        from sioc.robots import serial_arm
        return compile_model(serial_arm())

    @cached_property
    def arm0(self):
        return consistent_initial_state(self.arm)

    @cached_property
    def delta(self):
        from sioc.robots import delta_robot
        return compile_model(delta_robot(variant="translational"))

    @cached_property
    def hinge(self):
        return _quiet_compile(_double_hinge())

    @cached_property
    def four_bar(self):
        return _quiet_compile(_four_bar())

    def state(self, q=None, qdot=None, t=0.0, p=None):
        s = self.arm0
        return PlantState(t, s.q.copy() if q is None else q, s.qdot.copy() if qdot is None else qdot, p)

    def off(self, dx=10.0):
        """The arm's consistent q with bar 1 moved ``dx`` metres along X."""
        q = self.arm0.q.copy()
        q[0] += dx
        return q

    def ioc(self, reference="circle", disturbance=None, model=None, **opts):
        from sioc.controllers.ioc import IOCOptions, SymplecticIOC
        cm = self.arm if model is None else model
        c = SymplecticIOC(cm, reference, IOCOptions(**opts), disturbance=disturbance)
        c.reset(self.arm0 if model is None else consistent_initial_state(cm))
        return c

    def pd(self, reference="circle", disturbance=None, **opts):
        from sioc.controllers.pd import PDController, paper_pd_options
        opts.setdefault("precompute_s", 0.02)
        c = PDController(self.arm, reference, paper_pd_options(self.arm, **opts), disturbance=disturbance)
        c.reset(self.state())
        return c

    def plant(self, model=None, disturbance=None, **opts):
        from sioc.plants import InternalPlant
        return InternalPlant(self.arm if model is None else model, StepOptions(**opts), disturbance=disturbance)

    def loop(self, t_final=0.02, controller=None, plant=None, **kw):
        from sioc.experiments.closed_loop import run_closed_loop
        return run_closed_loop(controller or self.ioc(), plant or self.plant(), t_final, **kw)

    @cached_property
    def small_result(self):
        return Result({"t": np.linspace(0, 1, 5), "q": np.arange(10.0).reshape(5, 2)},
                      {"model": "m", "status": "completed"})

    def saved(self, name):
        """A small Result saved under a fresh folder: (folder, stem, paths)."""
        d = self.dir(name)
        paths = self.small_result.save(d / "run")
        return d, d / "run", paths


# ============================================================================ subprocess helpers
def _env(**extra):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    env.update({k: str(v) for k, v in extra.items()})
    return env


def _sioc_cmd():
    script = Path(sys.executable).with_name("sioc")
    return [str(script)] if script.exists() else [sys.executable, "-m", "sioc.cli"]


def cli(*argv, cwd=None, pre=None, timeout=120):
    """Run the sioc console script; ``pre(ctx)`` may return extra argv (e.g. tmp paths)."""
    def run(ctx):
        args = [a(ctx) if callable(a) else a for a in argv]
        return subprocess.run(_sioc_cmd() + args, capture_output=True, text=True, timeout=timeout,
                              cwd=(cwd(ctx) if callable(cwd) else cwd) or ctx.dir("cwd"), env=_env())
    return run


_PROLOGUE = """
import sys, warnings, numpy as np
from sioc.errors import SiocError
def main():
{body}
try:
    main()
except SiocError as exc:
    print("typed", type(exc).__name__, str(exc).splitlines()[0][:200])
"""


def script(body, timeout=90, cwd=None, env=None):
    """Run ``body`` (the inside of a function) in a fresh interpreter."""
    def run(ctx):
        d = ctx.dir("proc")
        code = _PROLOGUE.format(body=textwrap.indent(textwrap.dedent(body), "    "))
        e = _env(**(env(ctx, d) if env else {}))
        return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              timeout=timeout, cwd=d, env=e)
    return run


# ============================================================================ action helpers
def body(name, mass=1.0, inertia=np.eye(3), **kw):
    return lambda ctx: RigidBody(name, mass, inertia, **kw)


def _rot(axis, angle):
    return quat.rotation_matrix(quat.from_axis_angle(axis, angle))


def _triangle_rotated():
    R = _rot((1, 1, 0), 0.7)
    return R @ np.diag([0.1, 0.1, 0.5]) @ R.T


def on_link(fn):
    """Action on a fresh one-link model (plus a hinge when needed)."""
    return lambda ctx: fn(_one_link())


def on_pendulum(fn):
    return lambda ctx: fn(_pendulum())


def robot(builder, **kw):
    def run(ctx):
        from sioc import robots
        return getattr(robots, builder)(**kw)
    return run


def step_opts(**kw):
    return lambda ctx: StepOptions(**kw)


def ioc_opts(**kw):
    def run(ctx):
        from sioc.controllers.ioc import IOCOptions
        return IOCOptions(**kw)
    return run


def ioc_build(**kw):
    return lambda ctx: ctx.ioc(**kw)


def pd_opts(**kw):
    def run(ctx):
        from sioc.controllers.pd import PDOptions
        return PDOptions(**kw)
    return run


def nmpc1_opts(**kw):
    def run(ctx):
        from sioc.controllers.nmpc import NMPC1Options
        return NMPC1Options(**kw)
    return run


def nmpc2_opts(**kw):
    def run(ctx):
        from sioc.controllers.nmpc import NMPC2Options
        return NMPC2Options(**kw)
    return run


def ioc_step(state):
    """IOC step at t = 0 from ``state(ctx)``."""
    return lambda ctx: ctx.ioc().step(0.0, state(ctx))


def pd_step(state):
    return lambda ctx: ctx.pd().step(0.0, state(ctx))


def stepper_step(**kw):
    def run(ctx):
        s = ctx.arm0
        args = dict(q=s.q, p=s.p, lam=s.lam, t=0.0)
        args.update(kw)
        return SymplecticStepper(ctx.arm).step(**args)
    return run


def sim(t_final=0.02, model=None, **kw):
    return lambda ctx: simulate(ctx.arm if model is None else model(ctx), t_final, **kw)


def lemke(M, q, **kw):
    def run(ctx):
        from sioc.lcp import lemke as _lemke
        return _lemke(M, q, **kw)
    return run


def qp(zeta2=np.eye(2), e=np.ones(2), Q=np.eye(2), R=np.eye(2), lo=-np.ones(2), hi=np.ones(2)):
    def run(ctx):
        from sioc.lcp import solve_ioc_qp
        return solve_ioc_qp(zeta2, e, Q, R, lo, hi)
    return run


def load_after(prepare):
    """Result.load on the stem returned by ``prepare(ctx)``."""
    return lambda ctx: Result.load(prepare(ctx))


def _truncated(ctx):
    d, stem, paths = ctx.saved("truncated")
    for p in paths.values():
        raw = Path(p).read_bytes()
        Path(p).write_bytes(raw[: len(raw) // 2])
    return stem


def _garbage(ctx):
    d, stem, paths = ctx.saved("garbage")
    for p in paths.values():
        Path(p).write_bytes(b"\x00\x13garbage\xff" * 37)
    return stem


def _npz(ctx, name, **arrays):
    d = ctx.dir(name)
    np.savez(d / "run.npz", **arrays)
    for ext, text in ((".json", arrays.get("__metadata__")),):
        if text is not None:
            (d / f"run{ext}").write_text(str(text))
    return d / "run"


def _bad_json(ctx):
    d, stem, paths = ctx.saved("badjson")
    with np.load(paths["npz"]) as z:
        arrays = {k: z[k] for k in z.files if k != "__metadata__"}
    np.savez(paths["npz"], __metadata__=np.array('{"status": "completed", '), **arrays)
    Path(paths["json"]).write_text('{"status": "completed", ')
    return stem


def _json_list(ctx):
    d, stem, paths = ctx.saved("jsonlist")
    with np.load(paths["npz"]) as z:
        arrays = {k: z[k] for k in z.files if k != "__metadata__"}
    np.savez(paths["npz"], __metadata__=np.array("[1, 2, 3]"), **arrays)
    Path(paths["json"]).write_text("[1, 2, 3]")
    return stem


def _no_time(ctx):
    return _npz(ctx, "notime", q=np.zeros((3, 2)), __metadata__=np.array('{"status": "completed"}'))


def _pickled(ctx):
    d = ctx.dir("pickled")
    np.savez(d / "run.npz", t=np.array([0.0, 1.0]), obj=np.array([{"a": 1}, None], dtype=object),
             __metadata__=np.array("{}"))
    return d / "run"


def _nan_metadata_roundtrip(ctx):
    d = ctx.dir("nanmeta")
    Result({"t": np.arange(3.0)}, {"x": NAN, "y": -INF, "nested": {"z": INF}}).save(d / "run")
    return Result.load(d / "run").metadata


def _nan_meta_ok(meta):
    return (isinstance(meta["x"], float) and math.isnan(meta["x"]) and meta["y"] == -INF
            and meta["nested"]["z"] == INF)


def _csv_quoting(ctx):
    from sioc.reproduce.tables import write_csv
    p = ctx.dir("csv") / "table.csv"
    header = ["controller", "rms X", "rms Y", "max", "plant"]
    write_csv(p, header, [["IOC tuned (Q=4e12, Qv=3e7)", 1.0, 2.0, 3.0, "internal"]])
    with open(p, newline="") as f:
        return list(csv.reader(f))


def _failing_inputs(t):
    return np.zeros(2) if t < 0.005 else np.full(2, 1e12)


def _failed_partial(res):
    return (isinstance(res, Result) and res.status == "failed" and 2 <= len(res) < 11
            and np.all(np.isfinite(res.q)) and res.message)


def _has_partial(exc):
    return (exc.result is not None and exc.result.status == "failed" and len(exc.result) >= 2
            and exc.step >= 0 and math.isfinite(exc.time))


def _off_projection_ok(st):
    return np.isfinite(st.q).all() and st.q_correction > 1.0


def _redundant_state_ok(st):
    return np.all(np.isfinite(st.q)) and np.all(np.isfinite(st.lam))


def _accel_ok(out):
    qdd, lam = out
    return np.all(np.isfinite(qdd)) and np.all(np.isfinite(lam))


def _completed(res):
    return isinstance(res, Result) and res.status == "completed" and float(np.max(res.phi_max)) < 1e-8


def _hinge_plant(ctx):
    from sioc.plants import InternalPlant
    plant = InternalPlant(ctx.hinge, StepOptions())
    plant.reset()
    for _ in range(10):
        st = plant.advance(np.zeros(0))
    return st


def _one_sided_bounds(ctx):
    """Point 1: on the delta robot (m = 3) an infinite lower bound must give the same closed
    loop as an unreachable finite one (the issue measured 96 N m apart).  With u_max = 100 N m
    active from the start; u_min = -1e3 and -1e4 give bit-identical loops on main, -inf
    differed by 24 N m at step 5."""
    from sioc.plants import InternalPlant
    out = []
    for lo in (-INF, -1e4):
        c = ctx.ioc(reference="helix", model=ctx.delta, Q_hat=1e13, R_hat=1.0, u_min=lo, u_max=100.0)
        plant = InternalPlant(ctx.delta, StepOptions())
        out.append(ctx.loop(0.1, controller=c, plant=plant))
    return out


def _same_loops(pair):
    a, b = pair
    if not (a.status == b.status == "completed" and len(a) == len(b)):
        return False, f"status {a.status!r} / {b.status!r}: {a.message} {b.message}"
    du = np.abs(a.u - b.u).max(axis=1)
    return (du.max() <= 1e-6 * max(1.0, np.max(np.abs(b.u))),
            f"u with u_min = -inf differs by {du.max():.3g} N m (step {int(du.argmax())})")


def _mjcf_injection(ctx):
    from sioc.plants import to_mjcf      # the writer moved to plants/mjcf_writer.py in the module split
    m = Model("cat_inject", gravity=(0, -9.8, 0))
    m.add_body(_bar('bar" gravcomp="1', (0.5, 0, 0), E_X))
    m.revolute("hinge", None, 'bar" gravcomp="1', point=(0, 0, 0), axis=(0, 0, 1))
    return to_mjcf(m)


def _mjcf_safe(xml):
    root = ET.fromstring(xml)
    bodies = list(root.iter("body"))
    return bodies and not any("gravcomp" in b.attrib for b in bodies)


# ============================================================================ the catalogue
CASES: list[C] = []


def add(id, point, action, expect):
    CASES.append(C(id, point, action, expect))


# ---------------------------------------------------------------- model building (api, 8)
add("body_mass_zero", "api", body("forearm", 0.0), raises(ModelError, "forearm", "mass"))
add("body_mass_negative", "api", body("forearm", -2.0), raises(ModelError, "forearm", "mass"))
add("body_mass_nan", "api", body("forearm", NAN), raises(ModelError, "forearm", "mass"))
add("body_mass_inf", "api", body("forearm", INF), raises(ModelError, "forearm", "mass"))
add("body_mass_string", "api", body("forearm", "heavy"), raises(ModelError, "forearm", "mass"))
add("body_inertia_negative", "api", body("forearm", inertia=np.diag([1.0, -1.0, 1.0])),
    raises(ModelError, "forearm", "inertia"))
add("body_inertia_zero_axis", "api", body("forearm", inertia=np.diag([1.0, 0.0, 1.0])),
    raises(ModelError, "forearm", "inertia"))
add("body_inertia_nan", "api", body("forearm", inertia=[1.0, NAN, 1.0]), raises(ModelError, "forearm", "inertia"))
add("body_inertia_asymmetric", "api", body("forearm", inertia=[[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]),
    raises(ModelError, "forearm", "symmetric"))
add("body_inertia_shape", "api", body("forearm", inertia=np.ones((2, 2))), raises(ModelError, "forearm", "shape"))
add("body_inertia_string", "api", body("forearm", inertia="diag"), raises(ModelError, "forearm", "inertia"))
add("body_inertia_triangle_diag", "8", body("forearm", inertia=[0.1, 0.1, 0.5]),
    raises(ModelError, "forearm", "triangle"))
add("body_inertia_triangle_rotated", "8", body("forearm", inertia=_triangle_rotated()),
    raises(ModelError, "forearm", "triangle"))
add("body_position_shape", "api", body("forearm", position=(0.0, 0.0)), raises(ModelError, "forearm", "position"))
add("body_position_inf", "api", body("forearm", position=(0.0, INF, 0.0)), raises(ModelError, "forearm", "position"))
add("body_euler_zero", "api", body("forearm", euler_parameters=(0, 0, 0, 0)),
    raises(ModelError, "forearm", "euler_parameters"))
add("body_euler_nan", "api", body("forearm", euler_parameters=(1, NAN, 0, 0)),
    raises(ModelError, "forearm", "euler_parameters"))
add("body_named_ground", "api", body("ground"), raises(ModelError, "ground"))
add("body_empty_name", "api", body(""), raises(ModelError, "name"))
add("model_duplicate_body", "api", on_link(lambda m: m.add_body(_bar("link", (0, 0, 0), E_X))),
    raises(ModelError, "link", "already used"))
add("model_add_body_not_a_body", "api", on_link(lambda m: m.add_body("link2")), raises(ModelError, "RigidBody"))
add("joint_unknown_body", "api",
    on_link(lambda m: m.revolute("elbow", None, "ghost", point=(0, 0, 0), axis=(0, 0, 1))),
    raises(ModelError, "ghost", "elbow"))
add("joint_body_to_itself", "api",
    on_link(lambda m: m.revolute("loop", "link", "link", point=(0, 0, 0), axis=(0, 0, 1))),
    raises(ModelError, "loop", "itself"))
add("joint_revolute_zero_axis", "api",
    on_link(lambda m: m.revolute("hinge", None, "link", point=(0, 0, 0), axis=(0, 0, 0))),
    raises(ModelError, "hinge", "axis"))
add("joint_prismatic_zero_axis", "api",
    on_link(lambda m: m.prismatic("slider", None, "link", point=(0, 0, 0), axis=(0, 0, 0))),
    raises(ModelError, "slider", "axis"))
add("joint_universal_not_perpendicular", "api",
    on_link(lambda m: m.universal("cardan", None, "link", point=(0, 0, 0), axis_i=(0, 1, 1), axis_j=(0, 0, 1))),
    raises(ModelError, "cardan", "perpendicular"))
add("joint_universal_zero_axis", "api",
    on_link(lambda m: m.universal("cardan", None, "link", point=(0, 0, 0), axis_i=(0, 0, 0), axis_j=(0, 0, 1))),
    raises(ModelError, "cardan", "axis"))
add("joint_point_nan", "api",
    on_link(lambda m: m.revolute("hinge", None, "link", point=(0, NAN, 0), axis=(0, 0, 1))),
    raises(ModelError, "hinge", "point"))
add("joint_point_shape", "api",
    on_link(lambda m: m.spherical("ball", None, "link", point=(0, 0))), raises(ModelError, "ball", "point"))
add("joint_duplicate_name", "api",
    on_pendulum(lambda m: m.spherical("hinge", None, "link", point=(0, 0, 0))),
    raises(ModelError, "hinge", "already used"))
add("joint_spherical_same_body", "api",
    lambda ctx: Spherical("loop", "link", "link", point_i=(0, 0, 0), point_j=(0, 0, 1)),
    raises(ModelError, "loop", "itself"))
add("joint_ground_as_body_j", "api",
    lambda ctx: Revolute("r", "link", None, point_i=(0, 0, 0), point_j=(0, 0, 0), axis_i=(0, 0, 1),
                         axis_j=(0, 0, 1)), raises(ModelError, "body_j"))


def _ball(m):
    m.spherical("ball", None, "link", point=(0, 0, 0))
    m.add_actuator(JointTorque("motor", joint="ball"))


add("actuator_on_spherical_joint", "api", on_link(_ball), raises(ModelError, "motor", "ball"))
add("actuator_unknown_joint", "api", on_link(lambda m: m.add_actuator(JointTorque("motor", joint="nowhere"))),
    raises(ModelError, "nowhere"))
add("body_torque_zero_axis", "api", lambda ctx: BodyTorque("twist", body="link", axis=(0, 0, 0)),
    raises(ModelError, "twist", "axis"))
add("body_torque_unknown_body", "api",
    on_link(lambda m: m.add_actuator(BodyTorque("twist", body="ghost", axis=(0, 0, 1)))), raises(ModelError, "ghost"))
add("damping_negative", "api", lambda ctx: JointDamping("damper", "hinge", -1.0),
    raises(ModelError, "damper", "coefficient"))
add("damping_nan", "api", lambda ctx: JointDamping("damper", "hinge", NAN), raises(ModelError, "damper"))
add("point_force_nan", "api", lambda ctx: PointForce("push", "link", (0, 0, 0), (1.0, NAN, 0.0)),
    raises(ModelError, "push", "force"))
add("point_force_unknown_body", "api",
    on_link(lambda m: m.add_force(PointForce("push", "ghost", (0, 0, 0), (1, 0, 0)))), raises(ModelError, "ghost"))
add("output_unknown_body", "api", on_link(lambda m: m.add_output(PointOutput("tip", "ghost", (0, 0, 0)))),
    raises(ModelError, "ghost"))
add("output_bad_components", "api", lambda ctx: PointOutput("tip", "link", (0, 0, 0), components=(0, 3)),
    raises(ModelError, "tip", "components"))
add("model_gravity_nan", "api", lambda ctx: Model("g", gravity=(0, NAN, 0)), raises(ModelError, "gravity"))
add("model_gravity_shape", "api", lambda ctx: Model("g", gravity=(0, -9.8)), raises(ModelError, "gravity"))
add("custom_constraint_zero_rows", "api", lambda ctx: CustomConstraint("c", lambda kin, t: [], 0),
    raises(ModelError, "c", "n_rows"))
add("custom_constraint_not_callable", "api", lambda ctx: CustomConstraint("c", 42, 1),
    raises(ModelError, "callable"))
add("compile_not_a_model", "api", lambda ctx: compile_model("serial_arm"), raises(ModelError, "Model"))
add("compile_empty_model", "api", lambda ctx: compile_model(Model("empty")), raises(ModelError, "no bodies"))

# ---------------------------------------------------------------- robots (8)
add("robot_serial_arm_length_zero", "8", robot("serial_arm", length=0.0), raises(ModelError, "length"))
add("robot_serial_arm_length_negative", "8", robot("serial_arm", length=-1.0), raises(ModelError, "length"))
add("robot_serial_arm_length_nan", "8", robot("serial_arm", length=NAN), raises(ModelError, "length"))
add("robot_serial_arm_mass_negative", "8", robot("serial_arm", mass=-2.0), raises(ModelError, "mass"))
add("robot_serial_arm_mass_zero", "8", robot("serial_arm", mass=0.0), raises(ModelError, "mass"))
add("robot_serial_arm_radius_zero", "8", robot("serial_arm", bar_radius=0.0), raises(ModelError, "radius"))
add("robot_serial_arm_radius_negative", "8", robot("serial_arm", bar_radius=-0.01), raises(ModelError, "radius"))
add("robot_serial_arm_bad_actuation", "api", robot("serial_arm", actuation="sideways"),
    raises(ModelError, "sideways"))
add("robot_serial_arm_damping_negative", "8", robot("serial_arm", joint_damping=-1.0),
    raises(ModelError, "damping"))
add("robot_serial_arm_damping_nan", "8", robot("serial_arm", joint_damping=NAN), raises(ModelError, "damping"))
add("robot_serial_arm_gravity_nan", "api", robot("serial_arm", gravity=NAN), raises(ModelError, "gravity"))
add("robot_delta_bad_variant", "api", robot("delta_robot", variant="hexapod"), raises(ModelError, "hexapod"))
add("robot_delta_gravity_nan", "api", robot("delta_robot", gravity=NAN), raises(ModelError, "gravity"))
add("robot_registry_unknown_name", "api", lambda ctx: __import__("sioc.robots").robots.get_robot("hexapod"),
    raises(ModelError, "hexapod", "serial_arm"))
add("robot_registry_unknown_option", "api",
    lambda ctx: __import__("sioc.robots").robots.get_robot("serial_arm", wheels=4), raises(ModelError, "wheels"))

# ---------------------------------------------------------------- compile and initial states (2, 3, 8, 10)
add("init_q0_wrong_shape", "api", lambda ctx: consistent_initial_state(ctx.arm, q0=np.zeros(13)),
    raises(InitialStateError, "q0", "shape"))
add("init_q0_nan", "api", lambda ctx: consistent_initial_state(ctx.arm, q0=np.full(14, NAN)),
    raises(InitialStateError, "q0"))
add("init_qdot0_wrong_shape", "api", lambda ctx: consistent_initial_state(ctx.arm, qdot0=np.zeros(3)),
    raises(InitialStateError, "qdot0"))
add("init_qdot0_inf", "api", lambda ctx: consistent_initial_state(ctx.arm, qdot0=np.full(14, INF)),
    raises(InitialStateError, "qdot0"))
add("init_q0_10m_off", "8", lambda ctx: consistent_initial_state(ctx.arm, q0=ctx.off()),
    raises(InitialStateError))
add("init_q0_10m_off_allowed", "8",
    lambda ctx: consistent_initial_state(ctx.arm, q0=ctx.off(), allow_large_projection=True),
    Works(_off_projection_ok))
add("init_t0_nan", "api", lambda ctx: consistent_initial_state(ctx.arm, t0=NAN), raises(SiocError, "t0"))
add("init_not_a_compiled_model", "api", lambda ctx: consistent_initial_state(_pendulum()),
    raises(SiocError, "CompiledModel"))
add("project_positions_wrong_shape", "api", lambda ctx: project_positions(ctx.arm, np.zeros(5)),
    raises(InitialStateError, "q0"))
add("accelerations_q_wrong_shape", "api", lambda ctx: ctx.arm.accelerations(np.zeros(3), np.zeros(14)),
    raises(ShapeError, "q"))
add("accelerations_u_wrong_shape", "api",
    lambda ctx: ctx.arm.accelerations(ctx.arm0.q, np.zeros(14), u=np.zeros(5)), raises(ShapeError, "u"))
add("scheme_variant_unknown", "api", lambda ctx: ctx.arm.step_residual("rk4"), raises(ModelError, "rk4"))
add("redundant_compile_warns", "2", lambda ctx: compile_model(_double_hinge()), Warns(UserWarning, "redundant"))
add("redundant_compile_warns_four_bar", "2", lambda ctx: compile_model(_four_bar()), Warns(UserWarning, "redundant"))
add("redundant_initial_state", "2", lambda ctx: consistent_initial_state(ctx.hinge), Works(_redundant_state_ok))
add("redundant_accelerations", "2",
    lambda ctx: ctx.hinge.accelerations(project_positions(ctx.hinge, ctx.hinge.model.q0()), np.zeros(7)),
    Works(_accel_ok))
add("redundant_simulate_hinge", "2", sim(0.02, model=lambda ctx: ctx.hinge), Works(_completed))
add("redundant_simulate_four_bar", "2", sim(0.02, model=lambda ctx: ctx.four_bar), Works(_completed))
def _xlock_pendulum():
    """A pendulum hinged at the origin plus a custom row 'centroid x = 0.5': at q0 (bar along
    +X) its gradient lies in the span of the hinge rows, so compile_model drops it, but it is
    not implied; once the bar swings the rank of Phi_q changes."""
    m = _one_link("cat_xlock")
    m.revolute("pin", None, "link", point=(0, 0, 0), axis=(0, 0, 1))
    m.add_constraint(CustomConstraint("xlock", lambda kin, t: [kin.coordinates("link")[0][0] - 0.5], 1))
    return _quiet_compile(m)


# Long runs of the redundant mechanisms keep completing (the periodic rank check along the run
# must not fire on rows that stay implied) ...
add("redundant_simulate_four_bar_long", "2", sim(0.5, model=lambda ctx: ctx.four_bar), Works(_completed))
# ... but a dropped row that stops being implied ended in status "completed" (the run silently
# ignored the constraint): the stepper now re-checks the chosen rows every RANK_CHECK_EVERY steps.
add("redundant_rank_change_in_simulate", "2", sim(0.5, model=lambda ctx: _xlock_pendulum()),
    Fails(ConstraintRankError, "xlock"))
add("redundant_internal_plant", "2", _hinge_plant, Works(lambda st: np.all(np.isfinite(st.q))))
add("model_grown_after_compile", "3", script("""
    from sioc import compile_model
    from sioc.integrators import SymplecticStepper
    from sioc.model import CustomConstraint
    from sioc.robots import serial_arm
    m = serial_arm()
    cm = compile_model(m)
    m.add_constraint(CustomConstraint("extra", lambda kin, t: [kin.coordinates("bar1")[0][0] - 0.5] * 40, 40))
    st = SymplecticStepper(cm)
    from sioc import consistent_initial_state
    s = consistent_initial_state(cm)
    r = st.step(s.q, s.p, s.lam, 0.0)
    print("stepped", r.q.shape)
"""), Proc())
add("model_name_escapes_cache", "10", script("""
    import os
    from pathlib import Path
    from sioc import compile_model
    from sioc.model import Model, RigidBody
    from sioc.model import quaternion as quat
    m = Model("../../cat_escaped", gravity=(0, -9.8, 0))
    m.add_body(RigidBody.cylinder("link", 1.0, 1.0, 0.01, (0.5, 0, 0), quat.from_axis_angle((0, 1, 0), 1.5707963267948966)))
    m.revolute("hinge", None, "link", point=(0, 0, 0), axis=(0, 0, 1))
    cm = compile_model(m)
    cm.library()
    cache = Path(os.environ["SIOC_CACHE_DIR"]).resolve()
    outside = [p for p in cache.parents[1].rglob("*cat_escaped*") if cache not in p.resolve().parents]
    assert not outside, f"files outside the cache: {outside}"
    print("inside")
""", env=lambda ctx, d: {"SIOC_CACHE_DIR": d / "a" / "b" / "cache"}), Proc())
add("mjcf_name_injection", "10", _mjcf_injection, SafeOrRefused(ModelError, _mjcf_safe))

_CACHE_BUILD = """
    from sioc import compile_model, simulate
    from sioc.model import Model, RigidBody
    from sioc.model import quaternion as quat
    m = Model("cat_cache_probe", gravity=(0, -9.8, 0))
    m.add_body(RigidBody.cylinder("link", 1.0, 1.0, 0.01, (0.5, 0, 0), quat.from_axis_angle((0, 1, 0), 1.5707963267948966)))
    m.revolute("hinge", None, "link", point=(0, 0, 0), axis=(0, 0, 1))
    cm = compile_model(m)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        res = simulate(cm, 0.01)
    print("status", res.status, "warnings", len(rec), [str(w.message)[:80] for w in rec])
"""


_CACHE_SEED: dict = {}


def _seed_cache(ctx) -> list[Path]:
    """The probe model's cache entries (library + sidecar), built in the test session's cache
    (persistent: usually no compile at all); each corruption row copies them into a fresh
    cache of its own and corrupts the copy."""
    key = id(ctx)
    if key not in _CACHE_SEED:
        d = ctx.dir("cache_seed")
        code = _PROLOGUE.format(body=textwrap.indent(textwrap.dedent(_CACHE_BUILD), "    "))
        first = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=90,
                               cwd=d, env=_env())
        assert first.returncode == 0, first.stderr[-2000:]
        from sioc.compiled.cbuild import cache_dir
        _CACHE_SEED[key] = sorted(p for p in cache_dir().glob("*cat_cache_probe*") if p.is_file())
    return _CACHE_SEED[key]


def _corrupt_cache(mode):
    def body_(ctx, d):
        import shutil
        cache = d / "cache"
        cache.mkdir(parents=True)
        for p in _seed_cache(ctx):
            shutil.copy2(p, cache / p.name)
        env = _env(SIOC_CACHE_DIR=cache)
        code = _PROLOGUE.format(body=textwrap.indent(textwrap.dedent(_CACHE_BUILD), "    "))
        libs = [p for p in cache.rglob("*") if p.is_file() and p.suffix in (".so", ".dylib", ".dll")]
        assert libs, f"no library in {cache}"
        for p in libs:
            raw = p.read_bytes()
            p.write_bytes(raw[: len(raw) // 3] if mode == "truncated" else b"\x7fELF" + b"\x00garbage" * 500)
        second = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=90,
                                cwd=d, env=env)
        return second
    return lambda ctx: body_(ctx, ctx.dir("cache_" + mode))


def _cache_rebuilt(proc):
    return (proc.returncode == 0 and "status completed" in proc.stdout
            and "warnings 0" not in proc.stdout), f"rc={proc.returncode} {proc.stdout[-500:]} {proc.stderr[-800:]}"


add("cache_truncated_library", "6", _corrupt_cache("truncated"), Works(_cache_rebuilt))
add("cache_garbage_library", "6", _corrupt_cache("garbage"), Works(_cache_rebuilt))

# ---------------------------------------------------------------- StepOptions (8)
add("step_eta_zero", "api", step_opts(eta=0.0), raises(OptionsError, "eta"))
add("step_eta_negative", "api", step_opts(eta=-0.002), raises(OptionsError, "eta"))
add("step_eta_nan", "api", step_opts(eta=NAN), raises(OptionsError, "eta"))
add("step_eta_inf", "api", step_opts(eta=INF), raises(OptionsError, "eta"))
add("step_eta_string", "api", step_opts(eta="fast"), raises(OptionsError, "eta"))
add("step_eps_zero", "api", step_opts(eps=0.0), raises(OptionsError, "eps"))
add("step_eps_one", "api", step_opts(eps=1.0), raises(OptionsError, "eps"))
add("step_eps_nan", "api", step_opts(eps=NAN), raises(OptionsError, "eps"))
add("step_max_iter_zero", "api", step_opts(max_iter=0), raises(OptionsError, "max_iter"))
add("step_max_iter_fraction", "api", step_opts(max_iter=2.5), raises(OptionsError, "max_iter"))
add("step_max_iter_nan", "api", step_opts(max_iter=NAN), raises(OptionsError, "max_iter"))
add("step_max_iter_2_31", "8", step_opts(max_iter=2 ** 31), raises(OptionsError, "max_iter"))
add("step_max_iter_2_40", "8", step_opts(max_iter=2 ** 40), raises(OptionsError, "max_iter"))
add("step_max_iter_bool", "8", step_opts(max_iter=True), raises(OptionsError, "max_iter"))
add("step_max_iter_string", "api", step_opts(max_iter="50"), raises(OptionsError, "max_iter"))
add("step_variant_unknown", "api", step_opts(variant="rk4"), raises(OptionsError, "variant"))
# Point 8 "eta = 1 s is accepted": the merged step-size check (check_step_size, run by simulate
# and run_closed_loop before any step) *refuses* eta * omega_max > 1 with an OptionsError and
# warns above 0.05.  On the serial arm (omega_max = 1.355 rad/s at q0) eta = 1 s gives 1.36, so
# these rows expect the refusal, and eta = 0.05 s (0.068) the warning.  The check is made where a
# run starts: an InternalPlant or an IOC on its own is not a run (run_closed_loop compares the
# controller's and the plant's eta, then checks the plant's), so the plant / IOC rows go
# through run_closed_loop.
add("step_eta_1s_refused", "8", sim(2.0, options=StepOptions(eta=1.0)), raises(OptionsError, "eta", "omega_max"))
add("step_eta_warns", "8", sim(0.1, options=StepOptions(eta=0.05)), Warns(RuntimeWarning, ("eta", "omega_max")))
add("loop_eta_1s_refused", "8",
    lambda ctx: ctx.loop(2.0, controller=ctx.ioc(eta=1.0), plant=ctx.plant(eta=1.0)),
    raises(OptionsError, "eta", "omega_max"))
add("loop_eta_warns", "8",
    lambda ctx: ctx.loop(0.1, controller=ctx.ioc(eta=0.05), plant=ctx.plant(eta=0.05)),
    Warns(RuntimeWarning, ("eta", "omega_max")))
add("stepper_not_a_model", "api", lambda ctx: SymplecticStepper(_pendulum()), raises(OptionsError, "CompiledModel"))
add("stepper_q_wrong_shape", "api", stepper_step(q=np.zeros(3)), raises(ShapeError, "q"))
add("stepper_q_nan", "api", stepper_step(q=np.full(14, NAN)), raises(ShapeError, "q"))
add("stepper_u_wrong_shape", "api", stepper_step(u=np.zeros(3)), raises(ShapeError, "u"))
add("stepper_sigma_nan", "api", stepper_step(sigma=np.array([NAN, 0.0])), raises(ShapeError, "sigma"))
add("stepper_t_nan", "api", stepper_step(t=NAN), raises(SiocError, "t"))

# ---------------------------------------------------------------- IOCOptions (api, 8)
add("ioc_eta_zero", "api", ioc_opts(eta=0.0), raises(OptionsError, "eta"))
add("ioc_eta_nan", "api", ioc_opts(eta=NAN), raises(OptionsError, "eta"))
add("ioc_eps_above_one", "api", ioc_opts(eps=2.0), raises(OptionsError, "eps"))
add("ioc_eps_negative", "api", ioc_opts(eps=-1e-7), raises(OptionsError, "eps"))
add("ioc_max_iter_2_31", "8", ioc_opts(max_iter=2 ** 31), raises(OptionsError, "max_iter"))
add("ioc_max_iter_bool", "8", ioc_opts(max_iter=True), raises(OptionsError, "max_iter"))
add("ioc_project_tol_nan", "8", ioc_opts(project_tol=NAN), raises(OptionsError, "project_tol"))
add("ioc_project_tol_negative", "8", ioc_opts(project_tol=-1e-7), raises(OptionsError, "project_tol"))
add("ioc_input_delay_negative", "api", ioc_opts(input_delay_steps=-1), raises(OptionsError, "input_delay_steps"))
add("ioc_input_delay_fraction", "api", ioc_opts(input_delay_steps=0.5), raises(OptionsError, "input_delay_steps"))
add("ioc_input_delay_bool", "api", ioc_opts(input_delay_steps=True), raises(OptionsError, "input_delay_steps"))
add("ioc_Q_not_psd", "api", ioc_build(Q_hat=-1.0), raises(OptionsError, "Q_hat"))
add("ioc_Q_indefinite_matrix", "api", ioc_build(Q_hat=[[1.0, 2.0], [2.0, 1.0]]), raises(OptionsError, "Q_hat"))
add("ioc_Q_not_symmetric", "api", ioc_build(Q_hat=[[1.0, 1.0], [0.0, 1.0]]), raises(OptionsError, "Q_hat"))
add("ioc_Q_wrong_shape", "api", ioc_build(Q_hat=np.eye(3)), raises(OptionsError, "Q_hat"))
add("ioc_Q_nan", "api", ioc_opts(Q_hat=NAN), raises(OptionsError, "Q_hat"))
add("ioc_R_singular", "api", ioc_build(R_hat=0.0), raises(OptionsError, "R_hat"))
add("ioc_R_singular_matrix", "api", ioc_build(R_hat=[[1.0, 1.0], [1.0, 1.0]]), raises(OptionsError, "R_hat"))
add("ioc_Qv_negative", "api", ioc_build(Qv_hat=-1.0), raises(OptionsError, "Qv_hat"))
add("ioc_bounds_nan", "api", ioc_opts(u_min=NAN), raises(OptionsError, "u_min"))
add("ioc_bounds_inverted", "api", ioc_opts(u_min=50.0, u_max=-50.0), raises(OptionsError, "u_min"))
add("ioc_bounds_wrong_shape", "api", ioc_build(u_min=-np.ones(3)), raises(OptionsError, "u_min"))
add("ioc_bounds_string", "api", ioc_opts(u_min="low"), raises(OptionsError, "u_min"))
add("ioc_bounds_equal", "api", ioc_build(u_min=1.0, u_max=1.0), raises(OptionsError, "u_min == u_max"))
add("ioc_not_a_model", "api", lambda ctx: __import__("sioc.controllers.ioc").controllers.ioc.SymplecticIOC(
    _pendulum(), "circle"), raises(OptionsError, "CompiledModel"))
add("ioc_model_without_inputs", "api", lambda ctx: ctx.ioc(model=ctx.hinge), raises(OptionsError, "m=0"))
add("ioc_one_sided_infinite_bound", "1", _one_sided_bounds, Works(_same_loops))

# ---------------------------------------------------------------- PD / NMPC options (api, 8)
add("pd_eta_zero", "api", pd_opts(eta=0.0), raises(OptionsError, "eta"))
add("pd_eta_nan", "api", pd_opts(eta=NAN), raises(OptionsError, "eta"))
add("pd_gain_nan", "api", pd_opts(Kp=NAN), raises(OptionsError, "Kp"))
add("pd_gain_string", "api", pd_opts(Kd="stiff"), raises(OptionsError, "Kd"))
add("pd_gain_wrong_shape", "api", lambda ctx: ctx.pd(Kp=np.ones(3)), raises(OptionsError, "Kp"))
add("pd_bounds_inverted", "api", pd_opts(u_min=1.0, u_max=-1.0), raises(OptionsError, "u_min"))
add("pd_feedforward_unknown", "api", pd_opts(feedforward="magic"), raises(OptionsError, "feedforward"))
add("pd_precompute_negative", "api", pd_opts(precompute_s=-1.0), raises(OptionsError, "precompute_s"))
add("nmpc1_horizon_zero", "api", nmpc1_opts(horizon_steps=0), raises(OptionsError, "horizon_steps"))
add("nmpc1_horizon_fraction", "api", nmpc1_opts(horizon_steps=2.5), raises(OptionsError, "horizon_steps"))
add("nmpc1_horizon_nan", "api", nmpc1_opts(horizon_steps=NAN), raises(OptionsError, "horizon_steps"))
add("nmpc1_horizon_bool", "8", nmpc1_opts(horizon_steps=True), raises(OptionsError, "horizon_steps"))
add("nmpc1_eta_negative", "api", nmpc1_opts(eta=-0.002), raises(OptionsError, "eta"))
add("nmpc1_rprop_iterations_negative", "api", nmpc1_opts(rprop_iterations=-1),
    raises(OptionsError, "rprop_iterations"))
add("nmpc1_rprop_steps_inverted", "api", nmpc1_opts(rprop_step_min=1.0, rprop_step_max=0.1),
    raises(OptionsError, "rprop_step"))
add("nmpc1_bounds_nan", "api", nmpc1_opts(u_max=NAN), raises(OptionsError, "u_"))
add("nmpc2_tol_zero", "api", nmpc2_opts(tol=0.0), raises(OptionsError, "tol"))
add("nmpc2_max_iter_negative", "api", nmpc2_opts(max_iter=-1), raises(OptionsError, "max_iter"))
add("nmpc2_max_iter_2_31", "8", nmpc2_opts(max_iter=2 ** 31), raises(OptionsError, "max_iter"))
add("nmpc2_baumgarte_nan", "api", nmpc2_opts(baumgarte=NAN), raises(OptionsError, "baumgarte"))
add("nmpc2_ipopt_not_pairs", "api", nmpc2_opts(ipopt=5), raises(OptionsError, "ipopt"))
add("registry_unknown_controller", "api",
    lambda ctx: __import__("sioc.controllers.registry").controllers.registry.make_controller(
        "bang_bang", ctx.arm, "circle"), raises(OptionsError, "bang_bang"))

# ---------------------------------------------------------------- measurements (8)
add("ioc_measured_q_nan", "api", ioc_step(lambda ctx: ctx.state(q=np.full(14, NAN))), raises(MeasurementError, "q"))
add("ioc_measured_q_wrong_shape", "api", ioc_step(lambda ctx: ctx.state(q=np.zeros(13))),
    raises(MeasurementError, "q"))
add("ioc_measured_qdot_nan", "api", ioc_step(lambda ctx: ctx.state(qdot=np.full(14, NAN))),
    raises(MeasurementError, "qdot"))
add("ioc_measured_qdot_wrong_shape", "api", ioc_step(lambda ctx: ctx.state(qdot=np.zeros(2))),
    raises(MeasurementError, "qdot"))
add("ioc_measured_p_wrong_shape", "api", ioc_step(lambda ctx: ctx.state(p=np.zeros(3))),
    raises(MeasurementError, "p"))
add("ioc_measured_q_10m_off", "8", ioc_step(lambda ctx: ctx.state(q=ctx.off())), raises(MeasurementError, "q"))
add("ioc_measured_no_velocity", "api", ioc_step(lambda ctx: PlantState(0.0, ctx.arm0.q.copy(), None)),
    raises(MeasurementError, "qdot"))
add("pd_measured_q_nan", "api", pd_step(lambda ctx: ctx.state(q=np.full(14, NAN))), raises(MeasurementError))
def _cfunction_broadcast(ctx):
    import casadi as cs
    from sioc.compiled.cfunction import CFunction
    x = cs.SX.sym("x", 3)
    f = CFunction(cs.Function("cat_square", [x], [x * x]), "cat_square")
    assert np.allclose(f(np.array([1.0, 2.0, 3.0]))[0], [1.0, 4.0, 9.0])
    return f(2.0)          # a scalar for a (3,) input: was broadcast silently


add("cfunction_input_broadcast", "api", _cfunction_broadcast, raises(ShapeError, "3 entries"))
add("pd_measured_q_wrong_shape", "api", pd_step(lambda ctx: ctx.state(q=np.zeros(5))),
    raises(MeasurementError, "q"))

# ---------------------------------------------------------------- references
add("ref_unknown_name", "api", ioc_build(reference="square"), raises(OptionsError, "square"))
add("ref_not_callable", "api", ioc_build(reference=42), raises(OptionsError, "42"))
add("ref_wrong_dimension", "api", lambda ctx: ctx.ioc(reference=__import__(
    "sioc.controllers.references").controllers.references.Helix()), raises(ShapeError, "r = 2"))
add("ref_callable_wrong_dimension", "api",
    lambda ctx: ctx.ioc(reference=lambda t: np.zeros(3)).step(0.0, ctx.state()), raises(ShapeError, "shape"))
add("ref_callable_nan", "api",
    lambda ctx: ctx.ioc(reference=lambda t: np.array([NAN, 1.0])).step(0.0, ctx.state()),
    raises(ShapeError, "non-finite"))


def _ref(cls, **kw):
    def run(ctx):
        from sioc.controllers import references
        return getattr(references, cls)(**kw)
    return run


add("ref_circle_radius_nan", "api", _ref("Circle", radius=NAN), raises(OptionsError, "radius"))
add("ref_circle_omega_inf", "api", _ref("Circle", omega=INF), raises(OptionsError, "omega"))
add("ref_helix_rise_nan", "api", _ref("Helix", rise=NAN), raises(OptionsError, "rise"))
add("ref_random_annulus_inverted", "api", _ref("RandomPath", r_min=2.0, r_max=1.0), raises(OptionsError, "r_min"))
add("ref_random_duration_nan", "api", _ref("RandomPath", duration=NAN), raises(OptionsError, "duration"))
add("ref_random_start_outside", "api", _ref("RandomPath", start=(5.0, 5.0)), raises(OptionsError, "start"))
add("ref_random_step_negative", "api", _ref("RandomPath", step=-0.5), raises(OptionsError, "step"))

# ---------------------------------------------------------------- disturbances and inputs (8, 9)
add("ioc_disturbance_scalar", "8", lambda ctx: ctx.ioc(disturbance=lambda t: 1.0).step(0.0, ctx.state()),
    raises(ShapeError, "disturbance"))
add("ioc_disturbance_shape3", "9", lambda ctx: ctx.ioc(disturbance=lambda t: np.ones(3)).step(0.0, ctx.state()),
    raises(ShapeError, "disturbance"))
add("ioc_disturbance_nan", "9",
    lambda ctx: ctx.ioc(disturbance=lambda t: np.array([NAN, 0.0])).step(0.0, ctx.state()),
    raises(ShapeError, "disturbance"))
add("loop_controller_disturbance_shape3", "9",
    lambda ctx: ctx.loop(controller=ctx.ioc(disturbance=lambda t: np.ones(3))), Fails(ShapeError, "disturbance"))
add("loop_controller_disturbance_scalar", "8",
    lambda ctx: ctx.loop(controller=ctx.ioc(disturbance=lambda t: 0.5)), Fails(ShapeError, "disturbance"))
add("loop_plant_disturbance_shape3", "9", lambda ctx: ctx.loop(plant=ctx.plant(disturbance=lambda t: np.ones(3))),
    Fails(ShapeError, "shape"))
add("loop_plant_disturbance_scalar", "8", lambda ctx: ctx.loop(plant=ctx.plant(disturbance=lambda t: 0.5)),
    Fails(ShapeError, "shape"))
add("loop_disturbance_nan", "9",
    lambda ctx: ctx.loop(controller=ctx.ioc(disturbance=lambda t: np.array([0.0, NAN]))),
    Fails(ShapeError, "disturbance"))
add("sim_disturbance_scalar", "8", sim(disturbance=lambda t: 1.0), Fails(ShapeError, "disturbance"))
add("sim_disturbance_shape3", "9", sim(disturbance=lambda t: np.ones(3)), Fails(ShapeError, "disturbance"))
add("sim_disturbance_nan", "9", sim(disturbance=lambda t: np.array([NAN, 0.0])), Fails(ShapeError, "disturbance"))
add("sim_inputs_wrong_shape", "api", sim(inputs=lambda t: np.zeros(5)), Fails(ShapeError, "inputs"))
add("sim_inputs_inf", "api", sim(inputs=lambda t: np.array([INF, 0.0])), Fails(ShapeError, "inputs"))
add("pd_disturbance_shape3", "9",
    lambda ctx: ctx.pd(disturbance=lambda t: np.ones(3)).step(0.0, ctx.state()), raises(ShapeError, "disturbance"))

# ---------------------------------------------------------------- run semantics (4, 5, 8)
add("sim_t_final_before_t0", "api", sim(-1.0), raises(OptionsError, "t_final"))
add("sim_t_final_nan", "api", sim(NAN), raises(OptionsError, "t_final"))
add("sim_t_final_zero_steps", "8", sim(0.0005), raises(OptionsError, "t_final"))
add("sim_initial_state_wrong_type", "api", sim(initial_state=np.zeros(14)), raises(OptionsError, "initial_state"))
add("sim_options_wrong_type", "api", sim(options={"eta": 0.001}), raises(OptionsError, "options"))
add("sim_failure_returns_partial_result", "9", sim(0.02, inputs=_failing_inputs), Works(_failed_partial))
add("sim_failure_raise_on_failure", "9", sim(0.02, inputs=_failing_inputs, raise_on_failure=True),
    raises(ConvergenceError, check=_has_partial))
add("sim_too_many_steps", "5", script("""
    from sioc import compile_model, simulate
    from sioc.robots import serial_arm
    simulate(compile_model(serial_arm()), 1e9)
    print("returned")
""", timeout=60), Proc())
add("loop_eta_mismatch", "4", lambda ctx: ctx.loop(plant=ctx.plant(eta=0.004)), raises(OptionsError, "eta"))
add("loop_t_final_zero_steps", "8", lambda ctx: ctx.loop(0.0005), raises(OptionsError, "t_final"))
add("loop_t_final_nan", "api", lambda ctx: ctx.loop(NAN), raises(OptionsError, "t_final"))
add("plant_substeps_zero", "api", lambda ctx: __import__("sioc.plants").plants.InternalPlant(ctx.arm, substeps=0),
    raises(OptionsError, "substeps"))

# ---------------------------------------------------------------- results (7, 9)
add("load_missing", "9", lambda ctx: Result.load(ctx.dir("missing") / "nothing_here"),
    raises(ResultFileError, "nothing_here"))
add("load_truncated", "9", load_after(_truncated), raises(ResultFileError))
add("load_garbage", "9", load_after(_garbage), raises(ResultFileError))
add("load_bad_json", "9", load_after(_bad_json), raises(ResultFileError))
add("load_json_not_object", "9", load_after(_json_list), raises(ResultFileError))
add("load_without_time", "9", load_after(_no_time), raises(ResultFileError))
add("load_pickled_arrays", "9", load_after(_pickled), raises(ResultFileError))
add("load_directory", "9", lambda ctx: Result.load(ctx.dir("adir.npz")), raises(ResultFileError))
add("result_without_time", "api", lambda ctx: Result({"q": np.zeros(3)}), raises(ShapeError, "t"))
add("result_nan_metadata_roundtrip", "7", _nan_metadata_roundtrip, Works(_nan_meta_ok))
add("table_csv_quoting", "7", _csv_quoting, Works(lambda rows: len(rows) == 2 and len(rows[1]) == len(rows[0])
                                                   and rows[1][0] == "IOC tuned (Q=4e12, Qv=3e7)"))


def _metrics(fn, **kw):
    def run(ctx):
        from sioc.experiments import metrics
        res = Result({"t": np.linspace(0, 1, 11), "error": np.zeros((11, 2)), "u": np.zeros((11, 2)),
                      "iterations": np.ones(11, int)})
        return getattr(metrics, fn)(res, **kw)
    return run


add("metrics_window_inverted", "api", _metrics("tracking_stats", t0=5.0, t1=1.0), raises(OptionsError, "t0"))
add("metrics_window_nan", "api", _metrics("control_stats", t0=NAN, t1=1.0), raises(OptionsError, "t0"))


def _defect(**kw):
    def run(ctx):
        from sioc.analysis.symplecticity import symplecticity_defect
        args = dict(theta=[0.4, 1.1], theta_dot_or_p_theta=[1.5, -2.0], eta=0.002)
        args.update(kw)
        return symplecticity_defect(ctx.arm, **args)
    return run


add("defect_theta_wrong_shape", "api", _defect(theta=[0.4]), raises(ShapeError, "theta"))
add("defect_eta_zero", "api", _defect(eta=0.0), raises(OptionsError, "eta"))
add("defect_eta_string", "api", _defect(eta="small"), raises(OptionsError, "eta"))
add("defect_chart_unknown", "api", _defect(chart="polar"), raises(OptionsError, "chart"))

# ---------------------------------------------------------------- LCP API
add("lcp_M_not_square", "api", lemke(np.ones((2, 3)), np.ones(2)), raises(ShapeError, "M"))
add("lcp_M_empty", "api", lemke(np.zeros((0, 0)), np.zeros(0)), raises(ShapeError, "M"))
add("lcp_M_3d", "api", lemke(np.ones((2, 2, 2)), np.ones(2)), raises(ShapeError, "M"))
add("lcp_M_nan", "api", lemke([[1.0, NAN], [0.0, 1.0]], np.ones(2)), raises(ShapeError, "M"))
add("lcp_M_strings", "api", lemke([["a", "b"], ["c", "d"]], np.ones(2)), raises(ShapeError, "M"))
add("lcp_q_nan", "api", lemke(np.eye(2), [NAN, 1.0]), raises(ShapeError, "q"))
add("lcp_q_wrong_shape", "api", lemke(np.eye(2), np.ones(3)), raises(ShapeError, "q"))
add("lcp_max_pivots_string", "api", lemke(np.eye(2), -np.ones(2), max_pivots="many"),
    raises(SiocError, "max_pivots"))
add("qp_zeta2_wrong_shape", "api", qp(zeta2=np.ones(3)), raises(ShapeError, "zeta2"))
add("qp_e_wrong_shape", "api", qp(e=np.ones(3)), raises(ShapeError, "e"))
add("qp_Q_wrong_shape", "api", qp(Q=np.eye(3)), raises(ShapeError, "Q_hat"))
add("qp_R_singular", "api", qp(zeta2=np.zeros((2, 2)), R=np.zeros((2, 2))), raises(OptionsError, "R_hat"))
add("qp_bounds_inverted", "api", qp(lo=np.ones(2), hi=-np.ones(2)), raises(OptionsError, "u_min"))
add("qp_bounds_nan", "api", qp(lo=np.array([NAN, -1.0])), raises(ShapeError, "u_min"))
add("qp_e_nan", "api", qp(e=np.array([NAN, 0.0])), raises(ShapeError, "e"))

# ---------------------------------------------------------------- CLI (9)
add("cli_no_command", "9", cli(), Cli(("command",)))
add("cli_unknown_subcommand", "9", cli("fly"), Cli(("fly",)))
add("cli_unknown_robot", "9", cli("info", "hexapod"), Cli(("hexapod", "serial_arm")))
add("cli_eta_not_a_number", "9", cli("simulate", "--eta", "abc"), Cli(("eta", "abc")))
add("cli_eta_negative", "9", cli("simulate", "--eta", "-1", "--t-final", "0.01", "--quiet",
                                 "--out", lambda ctx: str(ctx.dir("cli") / "o")), Cli(("eta",)))
add("cli_t_final_nan", "9", cli("simulate", "--t-final", "nan", "--quiet",
                                "--out", lambda ctx: str(ctx.dir("cli") / "o")), Cli(("t_final",)))
add("cli_t_final_zero_steps", "8", cli("simulate", "--t-final", "0.0005", "--quiet",
                                       "--out", lambda ctx: str(ctx.dir("cli") / "o")), Cli(("t_final",)))
add("cli_out_empty", "9", cli("simulate", "--t-final", "0.01", "--quiet", "--out", ""), Cli(("out",)))


def _under_a_file(ctx):
    f = ctx.dir("cli") / "plain_file"
    f.write_text("not a directory")
    return str(f / "out")


add("cli_out_unwritable", "9", cli("simulate", "--t-final", "0.01", "--quiet", "--out", _under_a_file),
    Cli(("plain_file",)))
def _cli_failed_simulate(ctx):
    """``sioc simulate`` whose simulate() *returns* a failed Result: eta = 0.2 s (eta omega_max =
    0.27: warned, not refused) makes Newton fail at step 45 of the 10 s swing (the calibration
    table of check_step_size).  The run must exit 1 with run.json "failed", not "completed"."""
    out = ctx.dir("cli_failed") / "run"
    proc = cli("simulate", "--t-final", "10", "--eta", "0.2", "--quiet", "--out", str(out))(ctx)
    marker = json.loads((out / "run.json").read_text())
    assert marker["status"] == "failed", f"run.json says {marker['status']!r} for a failed simulate"
    assert marker["failed_runs"] and "ConvergenceError" in marker["error"], marker
    assert (out / "trajectory.npz").exists() or any(out.rglob("*.npz")), "partial result not saved"
    return proc


add("cli_simulate_failed_result", "7", _cli_failed_simulate, Cli(("RunFailedError", "ConvergenceError")))
add("cli_reproduce_unknown_target", "9", cli("reproduce", "moon"), Cli(("moon",)))
add("cli_cosim_without_mujoco", "9", script("""
    import sys
    sys.modules["mujoco"] = None          # as if mujoco were not installed
    from sioc.cli import main
    sys.argv = ["sioc", "cosim", "serial", "--quick", "--quiet", "--out", "cosim_out"]
    rc = main(sys.argv[1:])
    print("exit", rc)
    assert rc != 0
""", timeout=120), Proc())


# ============================================================================ the test
@pytest.fixture(scope="module")
def ctx(tmp_path_factory):
    return Ctx(tmp_path_factory.mktemp("catalogue"))


def _check_words(text, words, what):
    missing = [w for w in words if _lower(w) not in _lower(text)]
    assert not missing, f"{what} does not mention {missing}: {text!r}"


def _as_check(value):
    if isinstance(value, tuple):
        return value
    return bool(value), ""


@pytest.mark.parametrize("case", [pytest.param(c, id=c.id) for c in CASES])
def test_bad_input(case: C, ctx):
    exp = case.expect
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        try:
            out, exc = case.action(ctx), None
        except Exception as e:   # noqa: BLE001 - the point is to classify it
            out, exc = None, e
    if isinstance(exp, Raises):
        assert exc is not None, f"silently accepted: returned {out!r:.200}"
        assert isinstance(exc, SiocError), _untyped(exc)
        assert isinstance(exc, exp.exc), f"expected {exp.exc.__name__}, got {type(exc).__name__}: {exc}"
        _check_words(str(exc), exp.words, f"{type(exc).__name__} message")
        if exp.check is not None:
            assert exp.check(exc), f"check failed on {type(exc).__name__}: {exc}"
    elif isinstance(exp, Warns):
        if exc is not None:
            assert isinstance(exc, SiocError), _untyped(exc)
            pytest.fail(f"expected a {exp.category.__name__}, got {type(exc).__name__}: {exc}")
        hits = [w for w in rec if issubclass(w.category, exp.category)
                and all(_lower(x) in _lower(w.message) for x in exp.words)]
        assert hits, (f"passed silently: no {exp.category.__name__} mentioning {exp.words} "
                      f"(warnings: {[str(w.message)[:100] for w in rec]})")
    elif isinstance(exp, Works):
        if exc is not None:
            assert isinstance(exc, SiocError), _untyped(exc)
            pytest.fail(f"must be handled, raised {type(exc).__name__}: {exc}")
        if exp.check is not None:
            ok, why = _as_check(exp.check(out))
            assert ok, f"wrong result: {why or repr(out)[:300]}"
    elif isinstance(exp, Fails):
        if exc is not None:
            assert isinstance(exc, SiocError), _untyped(exc)
            assert isinstance(exc, exp.exc), f"expected {exp.exc.__name__}, got {type(exc).__name__}: {exc}"
            _check_words(str(exc), exp.words, f"{type(exc).__name__} message")
        else:
            # A run (simulate, run_closed_loop) returns the failed Result instead of raising
            # (the merged run semantics, raise_on_failure=False): the failure it carries, named
            # in metadata["failure"] with step, time and residual, must be the expected class
            # or a subclass (e.g. RunInputError is a ShapeError and a RunFailure).
            assert isinstance(out, Result), f"returned {type(out).__name__}"
            assert out.status == "failed", f"silently accepted: status {out.status!r}"
            fail = out.metadata.get("failure")
            assert isinstance(fail, dict), f"failed Result without metadata['failure']: {out.metadata}"
            cls = getattr(sioc.errors, str(fail.get("type")), None)
            assert isinstance(cls, type) and issubclass(cls, exp.exc), (
                f"failure type {fail.get('type')!r} is not a {exp.exc.__name__}")
            assert {"step", "time", "residual"} <= set(fail), f"failure record lacks step/time/residual: {fail}"
            _check_words(out.message, (str(fail["type"]),) + exp.words, "failure message")
    elif isinstance(exp, SafeOrRefused):
        if exc is not None:
            assert isinstance(exc, SiocError), _untyped(exc)
            assert isinstance(exc, exp.exc), f"expected {exp.exc.__name__}, got {type(exc).__name__}: {exc}"
        else:
            assert exp.check(out), f"accepted unsafely: {str(out)[:400]}"
    elif isinstance(exp, Cli):
        assert exc is None, f"could not run the CLI: {exc!r}"
        err = out.stderr
        assert "Traceback" not in err + out.stdout, f"traceback:\n{err[-3000:]}"
        assert out.returncode > 0, f"exit status {out.returncode} (0 = accepted, < 0 = signal); stderr {err[-500:]!r}"
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert lines, "no message on stderr"
        _check_words(lines[-1], ("error",) + exp.words, "last stderr line")
    elif isinstance(exp, Proc):
        if isinstance(exc, subprocess.TimeoutExpired):
            pytest.fail(f"did not finish within {exc.timeout} s")
        assert exc is None, f"could not run the script: {exc!r}"
        assert "Traceback" not in out.stderr, f"traceback:\n{out.stderr[-3000:]}"
        assert out.returncode == 0, (f"exit status {out.returncode} (negative: killed by signal "
                                     f"{-out.returncode})\n{out.stderr[-2000:]}")
    else:  # pragma: no cover
        raise AssertionError(f"unknown expectation {exp!r}")


def test_catalogue_size_and_coverage():
    ids = [c.id for c in CASES]
    assert len(ids) == len(set(ids)), "duplicate case ids"
    assert len(CASES) >= 100
    points = {c.point for c in CASES}
    for p in ("1", "2", "3", "4", "5", "6", "7", "8", "9", "10"):
        assert p in points, f"issue point {p} has no row"
    assert sum(isinstance(c.expect, Cli) for c in CASES) >= 8


# ============================================================================ run failures (target 7)
def _pd_leaving_workspace(ctx):
    """PD on a circle that leaves the arm's reach (|y| = 2 m) at t ~ 0.18 s: the reference
    table extends chunk by chunk during the run, so the WorkspaceError comes from a step."""
    from sioc.controllers.pd import PDController, paper_pd_options
    from sioc.controllers.references import Circle
    ref = Circle(radius=1.0, omega=10.0, phase=-np.pi / 2, center=(0.0, 1.5))
    return PDController(ctx.arm, ref, paper_pd_options(ctx.arm, precompute_s=0.02)), ctx.plant()


def _ioc_lcp_failure(ctx):
    """IOC whose C step reports LCP_RAY at step 3 (forced: with the exact finite-bound QP the
    status no longer occurs on the paper's problems; this checks the typing and the record)."""
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.integrators.symplectic import StepStatus

    class Forced(SymplecticIOC):
        def step(self, t, state):
            if self.k == 3:
                # every C entry: the defaults' end-point hot path, the checked hot path and
                # the full path's plain step
                self._hot = self._hot_plain = lambda t: int(StepStatus.LCP_RAY)
                self._ep_func = lambda ref, t: int(StepStatus.LCP_RAY)
            return super().step(t, state)
    return Forced(ctx.arm, "circle", IOCOptions()), ctx.plant()


RUN_FAILURES = {
    # name: (run(ctx, raise_on_failure) -> Result, class, step)
    "convergence_simulate": (lambda ctx, r: simulate(ctx.arm, 0.02, inputs=_failing_inputs, raise_on_failure=r),
                             ConvergenceError, 3),
    "workspace_closed_loop": (lambda ctx, r: ctx.loop(0.3, *_pd_leaving_workspace(ctx), raise_on_failure=r),
                              sioc.errors.WorkspaceError, 91),
    "lcp_closed_loop": (lambda ctx, r: ctx.loop(0.02, *_ioc_lcp_failure(ctx), raise_on_failure=r),
                        LCPError, 3),
    "input_closed_loop": (lambda ctx, r: ctx.loop(0.02, plant=ctx.plant(disturbance=lambda t: 0.5),
                                                  raise_on_failure=r), sioc.errors.RunInputError, 0),
}


@pytest.mark.parametrize("name", sorted(RUN_FAILURES))
def test_run_failure_is_typed_with_step_time_residual_and_partial_result(name, ctx):
    """Issue 10 target: every failure is a typed error with step, time and residual as
    attributes and the partial Result attached; the default returns that Result, failed,
    with the same facts in ``metadata["failure"]``."""
    run, cls, step = RUN_FAILURES[name]
    eta = 0.002
    res = run(ctx, False)
    f = res.metadata["failure"]
    assert res.status == "failed" and f["type"] == cls.__name__ and res.message.startswith(cls.__name__)
    assert f["step"] == step and f["time"] == pytest.approx(eta * (step + 1))
    assert len(res.t) == step + 1 and np.all(np.isfinite(res.q))
    with pytest.raises(cls) as info:
        run(ctx, True)
    exc = info.value
    assert isinstance(exc, RunFailure)
    assert exc.step == step and exc.time == pytest.approx(eta * (step + 1))
    assert isinstance(exc.residual, float) and isinstance(exc.iterations, int)
    assert isinstance(exc.result, Result) and exc.result.status == "failed"
    assert np.array_equal(exc.result.q, res.q)


def test_cli_failed_runs_tell_findings_from_failures():
    """`sioc reproduce` / `cosim` summaries hold many runs: a failed one fails the CLI run,
    except in an exploratory section (a baseline losing track) or below an entry with a
    ``failure_expected`` reason (the under-actuated delta variant tipping over)."""
    from sioc.cli import EXPLORATORY_SECTIONS, failed_runs
    assert "baselines" in EXPLORATORY_SECTIONS
    summary = {"status": "completed",
               "translational": {"status": "failed", "message": "ConvergenceError: a"},
               "paper": {"failure_expected": "tips over", "status": "failed", "message": "b",
                         "nested": {"status": "failed", "message": "c"}},
               "baselines": {"stats": {"PD": {"status": "failed", "message": "d"}}},
               "weight_sweep": [{"status": "completed"}, {"status": "failed", "message": "e"}]}
    got = {p: (m, e) for p, m, e in failed_runs(summary)}
    assert got == {"translational": ("ConvergenceError: a", False), "paper": ("b", True),
                   "paper/nested": ("c", True), "baselines/stats/PD": ("d", True),
                   "weight_sweep/1": ("e", True)}
    assert failed_runs({"status": "failed", "message": "x"}) == [("run", "x", False)]
