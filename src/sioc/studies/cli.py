"""``sioc study SPEC.toml``: the handler behind the subcommand in :mod:`sioc.cli`."""
from __future__ import annotations

import json
import sys
from pathlib import Path

__all__ = ["run_study_command"]


def run_study_command(args) -> int:
    """Run the study of ``args.spec``; print the report as JSON.  Exit code 0 when every case
    has a row, 1 when some task raised after its retries, 130 on SIGINT (rerun with --resume)."""
    from .runner import StudyInterrupted, run_study
    from .spec import load_spec
    spec = load_spec(args.spec)
    out = Path(args.out) if args.out else Path("results") / "studies" / spec.name
    try:
        rep = run_study(spec, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                        overwrite=args.overwrite, progress=not args.quiet, retries=args.retries)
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
