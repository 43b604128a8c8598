"""Command-line interface: ``sioc <command>``; every table and figure has a command.

Run directories
---------------
Every command that writes files (``simulate``, ``demo``, ``reproduce``, ``cosim``)
writes into one run directory (``--out``; ``reproduce`` and ``cosim`` use
``--out/<target>``) and keeps a marker ``run.json`` in it:

* written first, with ``"status": "running"`` (so an unwritable ``--out`` is found
  before anything is simulated);
* replaced at the end by ``"status": "completed"`` and the list of every file of
  the run with its size and SHA-256, or by ``"failed"`` / ``"interrupted"`` with
  the error.  A run whose simulation or closed loop *returned* a Result with status
  ``"failed"`` (the library's default run semantics: the partial Result is saved
  instead of raising) is marked ``"failed"`` too and exits 1, with the failed runs
  listed under ``"failed_runs"`` - except where a failing run is a finding of the
  study: inside the exploratory sections of a reproduction
  (:data:`EXPLORATORY_SECTIONS`: baselines, weight sweeps, robustness cases, the run
  deliberately taken past the workspace) and in summary entries that carry a
  ``"failure_expected"`` reason (the under-actuated ``paper`` delta variant, whose
  platform tips over); those are listed under ``"failed_runs"`` of a completed marker.

A run directory is complete **only** if its ``run.json`` says ``completed``; a
SIGKILL at any point leaves ``running`` (or, before the marker exists, an empty
directory), which reads as incomplete.

An existing non-empty run directory is never mixed with a new run: the command
refuses, unless ``--overwrite`` is given, which first clears it.  ``--overwrite``
only clears directories that hold a sioc ``run.json`` (never an arbitrary folder)
and never one that a live sioc process is still writing.

Exit codes: 0 success; 1 the run failed (a :class:`~sioc.errors.RunFailure`,
a compilation error, a write error); 2 bad usage or input (unknown robot, bad
``--out``, existing output directory, missing optional dependency); 130
interrupted.  Errors print one line ``sioc: error: <Type>: <text>``, never a traceback.
"""
from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import shutil
import socket
import sys
from pathlib import Path

from .errors import RunFailure, SiocError

__all__ = ["main", "build_parser", "RUN_MARKER", "run_status", "failed_runs", "EXPLORATORY_SECTIONS",
           "RunFailedError"]

#: name of the marker file in every run directory
RUN_MARKER = "run.json"
_RUN_FORMAT = "sioc-run"


#: Summary sections of ``reproduce`` / ``demo`` / ``cosim`` whose runs may fail as a finding
#: (a baseline losing the reference, an extreme weight of a sweep, the delta run asked to go
#: beyond the helix's reachable time); a failed run anywhere else fails the CLI run.
EXPLORATORY_SECTIONS = ("baselines", "weight_sweep", "velocity_weight_sweep", "run_beyond_workspace",
                        "robustness")


def failed_runs(summary, path: tuple = (), expected: bool = False) -> list[tuple[str, str, bool]]:
    """(path, message, expected) of every run in a (nested) summary dict whose ``status`` is
    ``"failed"``; ``path`` joins the keys with ``/`` (``"run"`` for the top level).
    ``expected`` is true inside an :data:`EXPLORATORY_SECTIONS` key or below an entry with a
    ``"failure_expected"`` reason."""
    out = []
    if isinstance(summary, dict):
        expected = expected or bool(summary.get("failure_expected"))
        if summary.get("status") == "failed":
            out.append(("/".join(path) or "run", str(summary.get("message", "")), expected))
        for k, v in summary.items():
            out += failed_runs(v, path + (str(k),), expected or str(k) in EXPLORATORY_SECTIONS)
    elif isinstance(summary, (list, tuple)):
        for i, v in enumerate(summary):
            out += failed_runs(v, path + (str(i),), expected)
    return out


class RunFailedError(RunFailure):
    """A CLI run whose simulation or closed loop returned a Result with status ``"failed"``
    (the partial results are saved; see the module docstring)."""


class UsageError(SiocError, ValueError):
    """A command line that cannot run (bad --out, existing output, missing extra)."""


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def run_status(directory) -> str:
    """Status of a run directory: the ``status`` in its ``run.json`` (``"completed"``,
    ``"running"``, ``"failed"``, ``"interrupted"``), or ``"none"`` when it has no
    readable sioc marker."""
    try:
        marker = json.loads((Path(directory) / RUN_MARKER).read_text())
    except (OSError, ValueError):
        return "none"
    if not isinstance(marker, dict) or marker.get("format") != _RUN_FORMAT:
        return "none"
    return str(marker.get("status", "none"))


def _pid_alive(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except (ProcessLookupError, ValueError, TypeError, OverflowError):
        return False
    except PermissionError:
        return True
    return True


class RunDirectory:
    """The run directory of one CLI command and its ``run.json`` marker (module docstring)."""

    def __init__(self, path: Path, argv, *, overwrite: bool):
        self.path = Path(path)
        self.argv = list(argv)
        self.overwrite = overwrite
        self.started = _now()
        self.owned = False      # True once this process has written the 'running' marker

    def _marker(self, status: str, **extra) -> dict:
        return {"format": _RUN_FORMAT, "status": status, "command": ["sioc", *self.argv],
                "started": self.started, "pid": os.getpid(), "host": socket.gethostname(), **extra}

    def _write_marker(self, status: str, **extra) -> None:
        from .results import atomic_write_text
        atomic_write_text(self.path / RUN_MARKER, json.dumps(self._marker(status, **extra), indent=2) + "\n")

    def prepare(self) -> None:
        """Check the directory, clear it if allowed, write the ``running`` marker."""
        p = self.path
        if p.exists() and not p.is_dir():
            raise UsageError(f"--out {p} exists and is not a directory")
        entries = sorted(p.iterdir()) if p.is_dir() else []
        if entries:
            status = run_status(p)
            if not self.overwrite:
                what = (f"a previous sioc run, status {status!r}" if status != "none"
                        else "not a sioc run directory")
                raise UsageError(f"output directory {p} is not empty ({what}); pass --overwrite to "
                                 "replace it, or choose another --out")
            if status == "none":
                raise UsageError(f"output directory {p} is not empty and has no sioc {RUN_MARKER}; "
                                 "--overwrite only clears sioc run directories, remove it yourself")
            marker = json.loads((p / RUN_MARKER).read_text())
            if (status == "running" and marker.get("host") == socket.gethostname()
                    and marker.get("pid") != os.getpid() and _pid_alive(marker.get("pid"))):
                raise UsageError(f"output directory {p} is being written by a running sioc "
                                 f"(pid {marker.get('pid')}); not clearing it")
        try:
            p.mkdir(parents=True, exist_ok=True)
            self._write_marker("running")            # the write probe: fails before any work
            self.owned = True
            for e in entries:                        # clear only after the marker says 'running'
                if e.name == RUN_MARKER:
                    continue
                if e.is_dir() and not e.is_symlink():
                    shutil.rmtree(e)
                else:
                    e.unlink()
        except OSError as exc:
            raise UsageError(f"cannot write to --out {p}: {exc.strerror or exc}") from None

    def _inventory(self) -> list[dict]:
        files = []
        for f in sorted(self.path.rglob("*")):
            if not f.is_file() or f.name == RUN_MARKER:
                continue
            h = hashlib.sha256()
            with open(f, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
            files.append({"path": f.relative_to(self.path).as_posix(), "bytes": f.stat().st_size,
                          "sha256": h.hexdigest()})
        return files

    def finish(self, status: str, *, error: str | None = None, failed_runs=None) -> None:
        extra = {"finished": _now()}
        if error is not None:
            extra["error"] = error
        if failed_runs:
            extra["failed_runs"] = list(failed_runs)
        if status == "completed":
            extra["files"] = self._inventory()
        self._write_marker(status, **extra)


# ------------------------------------------------------------------ commands
def _report(args, summary: dict, *, quiet_summary: bool = False) -> int:
    """Print a command's summary; raise :class:`RunFailedError` if a run in it failed outside
    the :data:`EXPLORATORY_SECTIONS` (the run directory is then marked failed, exit 1).
    Failed exploratory runs are recorded for the completed marker."""
    if not quiet_summary:
        _print_summary(summary, args)
    failed = failed_runs(summary)
    real = [(p, m) for p, m, expected in failed if not expected]
    args.failed_runs = [{"run": p, "message": m, "expected": e} for p, m, e in failed]
    if real:
        path, msg = real[0]
        more = f" (and {len(real) - 1} more failed runs)" if len(real) > 1 else ""
        raise RunFailedError(f"{path} failed{more}: {msg}")
    return 0


#: robot names of the CLI (``sioc.robots.ROBOTS``) and the aliases it also accepts
ROBOT_ALIASES = {"serial": "serial_arm"}
ROBOT_NAMES = ("serial_arm", "delta")
#: run-directory name of each robot under --out (``reproduce``, ``cosim``)
_RUN_DIR = {"serial_arm": "serial", "delta": "delta", "all": "all"}


def _robot_name(text: str) -> str:
    """argparse type: a robot name, ``serial`` accepted for ``serial_arm``."""
    return ROBOT_ALIASES.get(text, text)


def _cmd_info(args):
    from .compiled import compile_model
    from .robots import get_robot
    opts = {"variant": args.variant} if args.robot == "delta" else {}
    cm = compile_model(get_robot(args.robot, **opts))
    print(cm.model.summary())
    print(cm.sizes)
    return 0


def _cmd_simulate(args):
    from .reproduce.uncontrolled import run_uncontrolled
    out = run_uncontrolled(args.run_dir, t_final=args.t_final, eta=args.eta, variant=args.variant,
                           progress=not args.quiet)
    return _report(args, out)


def _reproduce(target: str, out: Path, *, quick: bool, progress: bool, baselines: bool) -> dict:
    """One paper reproduction (IOC runs, then the baselines side by side) into ``out``."""
    if target == "serial_arm":
        from .reproduce.comparison import compare_serial as compare
        from .reproduce.serial import reproduce_serial as reproduce
    else:
        from .reproduce.comparison import compare_delta as compare
        from .reproduce.delta import reproduce_delta as reproduce
    summary = reproduce(out, quick=quick, progress=progress)
    if baselines:
        summary["baselines"] = compare(out / "baselines", quick=quick, progress=progress)
    return summary


def _cmd_demo(args):
    from .reproduce.demo import run_demo, summary_lines
    print(f"sioc demo: uncontrolled arm, serial arm, delta robot, MuJoCo delta into {args.run_dir} "
          "(1-3 min) ...", flush=True)
    summary = run_demo(args.run_dir, progress=not args.quiet)
    print("\n".join(summary_lines(summary)))
    return _report(args, summary, quiet_summary=True)


def _reproduce_all(out: Path, *, quick: bool, progress: bool, baselines: bool) -> dict:
    """Every reproduction into ``out``: uncontrolled arm, serial arm and delta (with the
    baselines), both co-simulations, the Fig 7 analogue in MuJoCo with NMPC2."""
    from .reproduce.cosim import cosim_delta, cosim_delta_controllers, cosim_serial
    from .reproduce.uncontrolled import run_uncontrolled
    summary = {"uncontrolled": run_uncontrolled(out / "uncontrolled", t_final=20.0, progress=progress)}
    for target in ROBOT_NAMES:
        summary[_RUN_DIR[target]] = _reproduce(target, out / _RUN_DIR[target], quick=quick,
                                               progress=progress, baselines=baselines)
    summary["cosim_serial"] = cosim_serial(out / "cosim" / "serial", quick=quick, progress=progress)
    summary["cosim_delta"] = cosim_delta(out / "cosim" / "delta", quick=quick, progress=progress)
    summary["fig7_mujoco"] = cosim_delta_controllers(out / "cosim" / "fig7", t_final=3.0 if quick else 15.0,
                                                     progress=progress, jit=not quick)
    return summary


def _cmd_reproduce(args):
    kw = dict(quick=args.quick, progress=not args.quiet, baselines=not args.no_baselines)
    if args.target == "all":
        summary = _reproduce_all(args.run_dir, **kw)
    else:
        summary = _reproduce(args.target, args.run_dir, **kw)
    return _report(args, summary)


def _print_summary(summary: dict, args) -> None:
    """The summary as JSON with --json, else where it was written."""
    if getattr(args, "json", False):
        print(json.dumps(summary, indent=2, default=str))
    else:
        print(f"done: {args.run_dir} (summary.json, figures and tables there; --json prints the summary)")


def _cmd_symplecticity(args):
    from .analysis.symplecticity import defect_table
    from .robots import serial_arm
    table = defect_table(arm=lambda c: serial_arm(joint_damping=c))
    print("Symplecticity defect max|S^T J S - J| of the serial arm's step map on the constraint")
    print("manifold (joint-angle chart, exact AD Jacobian; theta = (0.4, 1.1) rad,")
    print("theta_dot = (1.5, -2.0) rad/s):")
    print(table.format())
    return 0


def _check_mujoco(args):
    try:
        import mujoco  # noqa: F401
    except ImportError as exc:
        raise UsageError(f"sioc cosim needs MuJoCo, which cannot be imported ({exc}); it is a base "
                         "dependency of sioc: pip install mujoco (or pip install 'sioc[cosim]')") from None


def _cmd_cosim(args):
    from .reproduce.cosim import cosim_delta, cosim_serial
    if args.robot == "serial_arm":
        summary = cosim_serial(args.run_dir, quick=args.quick, progress=not args.quiet)
    else:
        summary = cosim_delta(args.run_dir, quick=args.quick, progress=not args.quiet)
    return _report(args, summary)


def _cmd_track(args):
    from .controllers.ioc import IOCOptions
    from .experiments.track import load_model_file, public, track
    model = load_model_file(args.model_file, locked_joints=args.lock or None)
    lo, hi = getattr(model, "input_bounds", None) or (-float("inf"), float("inf"))
    make = IOCOptions.paper if args.paper_method else IOCOptions
    opts = make(Q_hat=args.Q_hat, Qv_hat=args.Qv_hat, R_hat=args.R_hat, u_min=lo, u_max=hi, eta=args.eta,
                posture=not args.no_posture and "auto")
    t_final = min(args.t_final, 1.2) if args.quick else args.t_final
    runs = track(model, args.frame, path=args.path, radius=args.radius, period=args.period, normal=args.normal,
                 q0=args.q0, t_final=t_final, plants=args.plants, options=opts, out=args.run_dir,
                 error_threshold=args.error_threshold, progress=not args.quiet, parts=args.parts)
    print(json.dumps({k: public(v[1]) for k, v in runs.items()}, indent=2, default=str))
    return 0 if all(v[0].status == "completed" for v in runs.values()) else 1


def _add_out(s, default, what):
    s.add_argument("--out", default=default, help=what)
    s.add_argument("--overwrite", action="store_true",
                   help="clear an existing sioc run directory first (without it, a non-empty "
                        "directory is refused)")


def _add_quiet(s):
    s.add_argument("--quiet", action="store_true", help="no progress bars (results are still printed)")


def _add_json(s):
    s.add_argument("--json", action="store_true", help="print the whole summary as JSON")


def _cmd_study(args):
    from .studies.cli import run_study_command
    return run_study_command(args)


def _cmd_study_figure(args):
    from .studies.cli import study_figure_command
    return study_figure_command(args)


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = argparse.ArgumentParser(prog="sioc", description="sioc: symplectic instantaneous optimal control of robots modelled as multibody DAEs. Every table and figure of the paper has a command.", formatter_class=fmt,
                                epilog="Robots: serial_arm (alias serial), delta. Each writing command "
                                       "keeps run.json in its run directory: 'running' while it works, "
                                       "'completed' plus the file list when done. Exit codes: 0 ok, 1 run "
                                       "failed, 2 bad usage or input, 130 interrupted.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    s = sub.add_parser("info", help="print a robot's sizes and degrees of freedom", formatter_class=fmt)
    s.add_argument("robot", type=_robot_name, help="robot name: serial_arm (alias serial) or delta")
    s.add_argument("--variant", choices=("translational", "paper"), default="translational",
                   help="delta joint variant (translational tracks; paper is the printed one)")
    s.set_defaults(func=_cmd_info)
    s = sub.add_parser("simulate", help="uncontrolled serial arm: energy / constraint figure and CSV",
                       formatter_class=fmt)
    s.add_argument("--t-final", type=float, default=20.0, help="end time [s]")
    s.add_argument("--eta", type=float, default=0.002, help="step length [s]")
    s.add_argument("--variant", choices=("midpoint", "start"), default="midpoint", help="discretization")
    _add_out(s, "results/uncontrolled", "run directory")
    _add_quiet(s)
    s.set_defaults(func=_cmd_simulate, run_dir_of=lambda a: Path(a.out))
    s = sub.add_parser("demo", help="the paper's headline results in about 2 minutes, with an index page",
                       formatter_class=fmt,
                       description="Uncontrolled arm, IOC on the serial arm's circle (20 s) and the delta's "
                                   "helix (15 s), IOC and PD on the MuJoCo delta; prints ~15 lines and the "
                                   "path of index.md (every figure and table). The full reproduction is "
                                   "'sioc reproduce all'.")
    _add_out(s, "results/demo", "run directory")
    _add_quiet(s)
    s.set_defaults(func=_cmd_demo, run_dir_of=lambda a: Path(a.out))
    s = sub.add_parser("reproduce", help="reproduce the paper's tables and figures (target all: everything)",
                       formatter_class=fmt)
    s.add_argument("target", type=_robot_name, choices=(*ROBOT_NAMES, "all"),
                   help="serial_arm (alias serial): sec. V.A; delta: sec. V.B; all: both, the uncontrolled "
                        "arm and the MuJoCo virtual experiments")
    _add_out(s, "results", "parent of the run directory <out>/serial, <out>/delta or <out>/all")
    s.add_argument("--quick", action="store_true", help="short runs (for tests)")
    s.add_argument("--no-baselines", action="store_true",
                   help="IOC only (skip PD+FF, NMPC1, NMPC2 side by side)")
    _add_quiet(s)
    _add_json(s)
    s.set_defaults(func=_cmd_reproduce, run_dir_of=lambda a: Path(a.out) / _RUN_DIR[a.target])
    s = sub.add_parser("symplecticity", help="symplecticity defect of both schemes vs eta (Theorem, eqs 19-29)",
                       formatter_class=fmt)
    s.set_defaults(func=_cmd_symplecticity)
    s = sub.add_parser("cosim", help="virtual experiment: the IOC against a MuJoCo plant (paper V.B, Fig 5)",
                       formatter_class=fmt)
    s.add_argument("robot", type=_robot_name, choices=ROBOT_NAMES, help="serial_arm (alias serial) or delta")
    _add_out(s, "results/cosim", "parent of the run directory <out>/serial or <out>/delta")
    s.add_argument("--quick", action="store_true", help="short runs (for tests)")
    _add_quiet(s)
    _add_json(s)
    s.set_defaults(func=_cmd_cosim, run_dir_of=lambda a: Path(a.out) / _RUN_DIR[a.robot], precheck=_check_mujoco)
    s = sub.add_parser("track", help="track a pose path of a URDF / MJCF robot's frame with the IOC "
                                     "(internal plant and MuJoCo)", formatter_class=fmt)
    s.add_argument("model_file", help="a .urdf or MJCF .xml file")
    s.add_argument("--frame", required=True, help="frame (link) to track, e.g. tool0")
    s.add_argument("--path", choices=("circle", "hold"), default="circle",
                   help="circle through the start pose at constant orientation, or hold it")
    s.add_argument("--parts", choices=("pose", "position"), default="pose",
                   help="track the frame's whole pose or its origin only")
    s.add_argument("--radius", type=float, default=0.1, help="circle radius [m]")
    s.add_argument("--period", type=float, default=4.0, help="circle period [s]")
    s.add_argument("--normal", type=float, nargs=3, default=(0.0, 0.5, 1.0), metavar=("NX", "NY", "NZ"),
                   help="normal of the circle's plane (tilted)")
    s.add_argument("--q0", type=float, nargs="+", help="start joint coordinates (revolute [rad], prismatic [m], model order); None: the zero configuration")
    s.add_argument("--lock", action="append", metavar="JOINT", help="URDF joint to lock at zero (repeatable)")
    s.add_argument("--t-final", type=float, default=4.0, help="end time [s]")
    s.add_argument("--eta", type=float, default=0.002, help="sampling period [s]")
    s.add_argument("--Q-hat", type=float, default=1e13, help="output weight")
    s.add_argument("--Qv-hat", type=float, default=0.0, help="output-velocity weight")
    s.add_argument("--R-hat", type=float, default=1.0, help="input weight")
    s.add_argument("--no-posture", action="store_true", help="no posture task for redundant robots")
    s.add_argument("--paper-method", action="store_true",
                   help="the paper's IOC exactly (IOCOptions.paper); default: the robust extensions "
                        "(end-point velocity weight, 1 s soft start)")
    s.add_argument("--plants", nargs="+", choices=("internal", "mujoco"), default=["internal", "mujoco"])
    s.add_argument("--error-threshold", type=float, default=1e-3,
                   help="status 'degraded' when an output error exceeds this after 1 s [m, rad]")
    _add_out(s, "results/track", "run directory")
    s.add_argument("--quick", action="store_true", help="at most 1.2 s")
    _add_quiet(s)
    s.set_defaults(func=_cmd_track, run_dir_of=lambda a: Path(a.out))
    s = sub.add_parser("study", help="a parameter sweep / Monte-Carlo study from a TOML spec, on Dask", formatter_class=fmt)
    s.add_argument("spec", help="study spec (TOML), e.g. studies/serial_robustness.toml")
    s.add_argument("--out", default=None, help="study directory; None: results/studies/<name>")
    s.add_argument("--workers", type=int, default=None, help="LocalCluster worker processes; None: one per CPU")
    s.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    s.add_argument("--resume", action="store_true", help="skip the cases already stored in --out")
    s.add_argument("--overwrite", action="store_true", help="delete the rows of a previous study in --out")
    s.add_argument("--retries", type=int, default=None, help="re-runs of a failed case; None: the spec's")
    s.add_argument("--no-summary", action="store_true", help="skip the summary figures and tables")
    s.add_argument("--executor", choices=("dask", "inprocess"), default="dask",
                   help="dask: a LocalCluster (or --scheduler); inprocess: the cases one by one in this process")
    _add_quiet(s)
    s.set_defaults(func=_cmd_study)
    s = sub.add_parser("study-figure", formatter_class=fmt,
                       help="issue 12's robustness map (with / without the fixes) over one or more study directories")
    s.add_argument("dirs", nargs="+", help="study directories (e.g. results/studies/robustness_map_serial ...)")
    s.add_argument("--out", default="results/studies/robustness_map.png", help="PNG to write")
    s.add_argument("--x", default="mass_scale", help="parameter on the horizontal axis")
    s.add_argument("--y", default="noise_std", help="parameter on the vertical axis")
    s.add_argument("--metrics", default="error_rms_m,error_max_m,saturated_fraction_window",
                   help="comma-separated row metrics, one pair of panels (without | with fixes) each")
    s.set_defaults(func=_cmd_study_figure)
    return p


def _one_line(exc: BaseException, run: RunDirectory | None) -> str:
    lines = [ln for ln in str(exc).splitlines() if ln.strip()] or [""]
    text = lines[0]
    if len(lines) > 1:
        text += (f" [{len(lines) - 1} more lines in {run.path / RUN_MARKER}]" if run is not None
                 else " | " + " | ".join(lines[1:]))
    return f"sioc: error: {type(exc).__name__}: {text}"


def _exit_code(exc: BaseException) -> int:
    return 2 if isinstance(exc, ValueError) else 1


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    run = None
    try:
        if getattr(args, "precheck", None):
            args.precheck(args)
        if getattr(args, "run_dir_of", None):
            if not args.out.strip():
                raise UsageError("--out must name a directory, got an empty string")
            run = RunDirectory(args.run_dir_of(args), argv, overwrite=args.overwrite)
            run.prepare()
            args.run_dir = run.path
        code = args.func(args)
    except KeyboardInterrupt:
        _finish_quietly(run, "interrupted", "KeyboardInterrupt")
        print("sioc: interrupted" + (f"; {run.path} is incomplete" if run and run.owned else ""),
              file=sys.stderr)
        return 130
    except (SiocError, ValueError, RuntimeError, OSError) as exc:
        wrote = _finish_quietly(run, "failed", f"{type(exc).__name__}: {exc}",
                                getattr(args, "failed_runs", None))
        print(_one_line(exc, run if wrote else None), file=sys.stderr)
        return _exit_code(exc)
    except BaseException as exc:   # a bug: keep the traceback, but never leave 'running' behind
        _finish_quietly(run, "failed", f"{type(exc).__name__}: {exc}")
        raise
    if run is not None:
        try:
            run.finish("completed" if code == 0 else "failed",
                       error=None if code == 0 else f"exit code {code}",
                       failed_runs=getattr(args, "failed_runs", None))
        except OSError as exc:
            print(_one_line(exc, None) + f" (while marking {run.path} completed)", file=sys.stderr)
            return 1
    return code


def _finish_quietly(run: RunDirectory | None, status: str, error: str, failed_runs=None) -> bool:
    """Mark a run this process started as ``status``; True if the marker was written."""
    if run is None or not run.owned:
        return False
    try:
        run.finish(status, error=error, failed_runs=failed_runs)
    except OSError:
        return False
    return True


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
