"""Studies at scale: parameter sweeps and Monte-Carlo robustness runs on Dask distributed.

``sioc study SPEC.toml --out DIR`` (or :func:`run_study`) expands a TOML spec
(:mod:`sioc.studies.spec`) into cases, runs each case as one closed loop
(:func:`~sioc.studies.case.run_case`) on a Dask cluster (:mod:`sioc.studies.runner`),
stores one Parquet row per case as it finishes (:mod:`sioc.studies.store`) and draws the
summary figures and tables (:mod:`sioc.studies.summary`).
"""
from .case import run_case
from .runner import StudyInterrupted, StudyReport, run_study
from .spec import CaseParams, StudySpec, StudySpecError, load_spec, parse_spec
from .store import StudyDirError, StudyStore

__all__ = ["CaseParams", "StudySpec", "StudySpecError", "load_spec", "parse_spec", "run_case", "run_study",
           "StudyReport", "StudyInterrupted", "StudyStore", "StudyDirError"]
