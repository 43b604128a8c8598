"""``sioc study SPEC.toml``: the handler behind the subcommand in :mod:`sioc.cli`."""
from __future__ import annotations

import json
import sys
from pathlib import Path

__all__ = ["run_study_command", "study_figure_command"]


def run_study_command(args) -> int:
    """Run the study of ``args.spec``; print the report as JSON.  Exit code 0 when every case
    has a row, 1 when some task raised after its retries, 130 on SIGINT (rerun with --resume)."""
    from .runner import StudyInterrupted, run_study
    from .spec import load_spec
    spec = load_spec(args.spec)
    out = Path(args.out) if args.out else Path("results") / "studies" / spec.name
    try:
        rep = run_study(spec, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                        overwrite=args.overwrite, progress=not args.quiet, retries=args.retries,
                        executor=getattr(args, "executor", "dask"))
    except StudyInterrupted as exc:
        print(f"sioc: {exc}", file=sys.stderr)
        print(json.dumps(exc.report.as_dict(), indent=2, default=str))
        return 130
    summary = {}
    if not args.no_summary:
        from .summary import summarize
        summary = summarize(out)
    print(json.dumps({**rep.as_dict(), "summary": summary}, indent=2, default=str))
    return 1 if rep.errors else 0


def study_figure_command(args) -> int:
    """``sioc study-figure DIR [DIR ...] --out PNG``: issue 12's robustness map over the rows of
    several study directories (e.g. one per robot), :func:`~sioc.studies.summary.robustness_map`;
    prints the PNG path."""
    from ..errors import OptionsError
    from .store import StudyStore
    from .summary import robustness_map
    rows = []
    for d in args.dirs:
        got = StudyStore(d).rows()
        if not got:
            raise OptionsError(f"study directory {d!r} has no rows (run `sioc study SPEC --out {d}` first)")
        rows += got
    for name in (args.x, args.y):
        if name not in rows[0]:
            raise OptionsError(f"{name!r} is not a case parameter of these studies")
    metrics = tuple(m.strip() for m in args.metrics.split(",") if m.strip())
    for m in metrics:
        if m not in rows[0]:
            raise OptionsError(f"unknown metric {m!r}; e.g. error_rms_m, error_max_m, saturated_fraction_window")
    print(robustness_map(rows, args.out, x=args.x, y=args.y, metrics=metrics))
    return 0
