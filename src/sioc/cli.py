"""Command-line interface: ``sioc <command>``; every table and figure has a command."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["main"]


def _cmd_info(args):
    from .compiled import compile_model
    from .robots import get_robot
    cm = compile_model(get_robot(args.robot))
    print(cm.model.summary())
    print(cm.sizes)
    return 0


def _cmd_simulate(args):
    from .experiments.uncontrolled import run_uncontrolled
    out = run_uncontrolled(Path(args.out), t_final=args.t_final, eta=args.eta, variant=args.variant,
                           progress=not args.quiet)
    print(json.dumps(out, indent=2))
    return 0


def _reproduce(target: str, out: Path, *, quick: bool, progress: bool, baselines: bool) -> dict:
    """One paper reproduction (IOC runs, then the baselines side by side)."""
    if target == "serial":
        from .experiments.comparison import compare_serial as compare
        from .experiments.serial import reproduce_serial as reproduce
    else:
        from .experiments.comparison import compare_delta as compare
        from .experiments.delta import reproduce_delta as reproduce
    summary = reproduce(out / target, quick=quick, progress=progress)
    if baselines:
        summary["baselines"] = compare(out / target / "baselines", quick=quick, progress=progress)
    return summary


def _cmd_demo(args):
    from .experiments.uncontrolled import run_uncontrolled
    out = Path(args.out)
    kw = dict(quick=args.quick, progress=not args.quiet, baselines=not args.no_baselines)
    summary = {"uncontrolled": run_uncontrolled(out / "uncontrolled", t_final=20.0, progress=not args.quiet),
               "serial": _reproduce("serial", out, **kw)}
    if not args.no_delta:
        summary["delta"] = _reproduce("delta", out, **kw)
    print(json.dumps(summary, indent=2, default=str))
    return 0


def _cmd_reproduce(args):
    summary = _reproduce(args.target, Path(args.out), quick=args.quick, progress=not args.quiet,
                         baselines=not args.no_baselines)
    print(json.dumps(summary, indent=2, default=str))
    return 0


def _cmd_symplecticity(args):
    from .analysis.symplecticity import defect_table
    table = defect_table()
    print("Symplecticity defect max|S^T J S - J| of the serial arm's step map on the constraint")
    print("manifold (joint-angle chart, exact AD Jacobian; theta = (0.4, 1.1) rad,")
    print("theta_dot = (1.5, -2.0) rad/s):")
    print(table.format())
    return 0


def _cmd_cosim(args):
    from .experiments.cosim import cosim_delta, cosim_serial
    out = Path(args.out) / args.robot
    if args.robot == "serial":
        summary = cosim_serial(out, quick=args.quick, progress=not args.quiet)
    else:
        summary = cosim_delta(out, quick=args.quick, progress=not args.quiet)
    print(json.dumps(summary, indent=2, default=str))
    return 0


def _cmd_study(args):
    from .studies.cli import run_study_command
    return run_study_command(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sioc", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("info", help="print a robot's sizes and degrees of freedom")
    s.add_argument("robot", help="registered robot name, e.g. serial_arm")
    s.set_defaults(func=_cmd_info)
    s = sub.add_parser("simulate", help="uncontrolled serial arm: energy / constraint figure and CSV")
    s.add_argument("--t-final", type=float, default=20.0, help="end time [s]")
    s.add_argument("--eta", type=float, default=0.002, help="step length [s]")
    s.add_argument("--variant", choices=("midpoint", "start"), default="midpoint")
    s.add_argument("--out", default="results/uncontrolled")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_simulate)
    s = sub.add_parser("demo", help="the main job: uncontrolled arm, serial-arm and delta reproductions")
    s.add_argument("--out", default="results/demo")
    s.add_argument("--no-delta", action="store_true", help="skip the delta-robot reproduction")
    s.add_argument("--no-baselines", action="store_true", help="skip PD+FF / NMPC1 / NMPC2 side by side")
    s.add_argument("--quick", action="store_true", help="short runs (for tests)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_demo)
    s = sub.add_parser("reproduce", help="reproduce the paper's tables and figures")
    s.add_argument("target", choices=("serial", "delta"))
    s.add_argument("--out", default="results")
    s.add_argument("--quick", action="store_true")
    s.add_argument("--no-baselines", action="store_true",
                   help="IOC only (skip PD+FF, NMPC1, NMPC2 side by side)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_reproduce)
    s = sub.add_parser("symplecticity", help="symplecticity defect of both schemes vs eta (Theorem, eqs 19-29)")
    s.set_defaults(func=_cmd_symplecticity)
    s = sub.add_parser("cosim", help="virtual experiment: the IOC against a MuJoCo plant (paper V.B, Fig 5)")
    s.add_argument("robot", choices=("serial", "delta"))
    s.add_argument("--out", default="results/cosim")
    s.add_argument("--quick", action="store_true")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_cosim)
    s = sub.add_parser("study", help="a parameter sweep / Monte-Carlo study from a TOML spec, on Dask")
    s.add_argument("spec", help="study spec (TOML), e.g. studies/serial_robustness.toml")
    s.add_argument("--out", default=None, help="study directory (default results/studies/<name>)")
    s.add_argument("--workers", type=int, default=None, help="LocalCluster worker processes (default: CPUs)")
    s.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    s.add_argument("--resume", action="store_true", help="skip the cases already stored in --out")
    s.add_argument("--overwrite", action="store_true", help="delete the rows of a previous study in --out")
    s.add_argument("--retries", type=int, default=None, help="re-runs of a failed case (default: the spec's)")
    s.add_argument("--no-summary", action="store_true", help="skip the summary figures and tables")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_study)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, RuntimeError) as exc:
        print(f"sioc: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
