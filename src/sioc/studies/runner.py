"""Run a study on Dask distributed.

The default executor is a ``LocalCluster(n_workers=N, processes=True, threads_per_worker=1)``:
one process per worker, one thread each, because the generated C core keeps per-process
state (it is not re-entrant).  ``scheduler="tcp://host:8786"`` uses an existing cluster
(started with ``dask scheduler`` and ``dask worker ADDRESS --nthreads 1``, best with
``DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False``, see :func:`local_cluster`); its workers
must import the same ``sioc``, see the output directory when ``save_results`` is on, and see
a model-file robot at the same absolute path (``robot_path``; a worker refuses a case whose
file's SHA-256 is not the case's).

Each case is one Dask task keyed by its case key.  The driver writes the row of each task as
it finishes (:class:`~sioc.studies.store.StudyStore`, atomic, one file per case), so an
interrupted study loses only the cases in flight.  A task whose worker dies is rescheduled by
the scheduler (up to ``retries`` times on the LocalCluster, via
``distributed.scheduler.allowed-failures``), a task that raises is re-run ``retries`` times;
a row is written once per key whatever happens.

``executor="inprocess"`` runs the cases one after the other in the calling process instead
(no cluster to start: for a handful of cases, e.g. the robustness cases of
:mod:`sioc.reproduce.cosim`); a case that raises is re-run ``retries`` times there too.
"""
from __future__ import annotations

import json
import os
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import SiocError
from .spec import StudySpec, load_spec
from .store import StudyStore

__all__ = ["run_study", "local_cluster", "StudyReport", "StudyInterrupted", "TRACE_ENV", "EXECUTORS"]

#: ``run_study(executor=...)``: a Dask cluster (LocalCluster or ``scheduler``), or this process
EXECUTORS = ("dask", "inprocess")

#: environment variable naming a directory where every executed case leaves a marker file
#: ``<key>.<tag>.<uuid>`` (tests count executions with it; the tag comes from TRACE_TAG_ENV)
TRACE_ENV = "SIOC_STUDY_TRACE"
TRACE_TAG_ENV = "SIOC_STUDY_TRACE_TAG"


class StudyInterrupted(SiocError, KeyboardInterrupt):
    """A study stopped by SIGINT; the finished rows are on disk (``report`` has the counts)."""

    def __init__(self, report):
        super().__init__(f"study interrupted after {report.written} new case(s); rerun with --resume")
        self.report = report


@dataclass
class StudyReport:
    """What a :func:`run_study` call did.

    total : cases in the spec; skipped_done : already on disk before this call (``--resume``);
    written : new rows; errors : cases whose task raised after its retries (keys);
    wall_s : wall time of this call (s); cases_per_minute : written / wall time;
    by_status : rows on disk per status.
    """

    out: Path
    total: int = 0
    skipped_done: int = 0
    written: int = 0
    duplicates: int = 0
    errors: list = field(default_factory=list)
    wall_s: float = 0.0
    workers: int = 0
    by_status: dict = field(default_factory=dict)

    @property
    def cases_per_minute(self) -> float:
        return 60.0 * self.written / self.wall_s if self.wall_s > 0 else float("nan")

    def as_dict(self) -> dict:
        return {"out": str(self.out), "total": self.total, "skipped_done": self.skipped_done,
                "written": self.written, "duplicates": self.duplicates, "errors": self.errors,
                "wall_s": self.wall_s, "workers": self.workers, "cases_per_minute": self.cases_per_minute,
                "by_status": self.by_status}


def _task(params: dict, result_path):
    """The Dask task: one case -> its row (module-level so workers import it by name)."""
    from .case import run_case
    row = run_case(params, result_path=result_path)
    trace = os.environ.get(TRACE_ENV)
    if trace:
        tag = os.environ.get(TRACE_TAG_ENV, "run")
        Path(trace).mkdir(parents=True, exist_ok=True)
        (Path(trace) / f"{row['key']}.{tag}.{uuid.uuid4().hex[:8]}").touch()
    return row


def local_cluster(workers: int | None = None, retries: int = 2):
    """The default executor: ``LocalCluster(n_workers=workers or CPUs, processes=True,
    threads_per_worker=1)``; a task whose worker dies is rescheduled up to ``retries`` times.

    Dask's statistical profiler is switched off on these workers: it keeps a call-tree
    sample per second of task time, which grew each worker by ~0.2 MiB per case in the
    benchmark (benchmarks/bench_studies.py); without it the resident memory stays flat."""
    import dask
    from distributed import LocalCluster
    dask.config.set({"distributed.scheduler.allowed-failures": int(retries),
                     "distributed.worker.profile.enabled": False})
    n = int(workers) if workers else (os.cpu_count() or 1)
    return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                        silence_logs=40)


def _client(workers, scheduler, retries):
    from distributed import Client
    if scheduler:
        return Client(scheduler), None
    cluster = local_cluster(workers, retries)
    return Client(cluster), cluster


def _record(store, rep, row) -> None:
    """Write a finished case's row (once per key: a second write is counted as a duplicate)."""
    if store.write_row(row):
        rep.written += 1
    else:
        rep.duplicates += 1


def run_study(spec, out, *, workers: int | None = None, scheduler: str | None = None, resume: bool = False,
              overwrite: bool = False, progress: bool = True, retries: int | None = None,
              client=None, executor: str = "dask") -> StudyReport:
    """Run every case of ``spec`` not yet stored under ``out``.

    Parameters
    ----------
    spec : StudySpec or path
        The study (a path is read with :func:`~sioc.studies.spec.load_spec`).
    out : path
        Study directory (see :mod:`sioc.studies.store`).
    workers : int, optional
        LocalCluster worker processes (default: the number of CPUs).
    scheduler : str, optional
        Address of an existing Dask scheduler (then ``workers`` is ignored).
    resume : bool
        Skip the cases whose rows exist (otherwise existing rows are an error unless ``overwrite``).
    overwrite : bool
        Delete the rows of a previous study in ``out`` first.
    retries : int, optional
        Re-runs of a failed task (default: the spec's ``study.retries``).
    client : distributed.Client, optional
        Use this client (and leave it open).
    executor : {"dask", "inprocess"}
        ``"inprocess"``: run the cases sequentially in this process (no Dask; ``workers``,
        ``scheduler`` and ``client`` must not be given).

    Returns
    -------
    StudyReport

    Raises
    ------
    StudyInterrupted
        On KeyboardInterrupt (SIGINT): pending tasks are cancelled, finished rows kept.
    """
    if executor not in EXECUTORS:
        from ..errors import OptionsError
        raise OptionsError(f"executor must be one of {list(EXECUTORS)}, got {executor!r}")
    if executor == "inprocess" and (workers or scheduler or client is not None):
        from ..errors import OptionsError
        raise OptionsError("executor='inprocess' runs in this process: do not pass workers, scheduler or client")
    if not isinstance(spec, StudySpec):
        spec = load_spec(spec)
    from ..results import atomic_write_text
    retries = spec.retries if retries is None else int(retries)
    store = StudyStore(out)
    store.prepare(resume=resume, overwrite=overwrite)
    if spec.source and Path(spec.source).is_file():
        atomic_write_text(store.root / "spec.toml", Path(spec.source).read_text())
    cases = spec.cases()
    done = store.completed_keys()
    pending = [c for c in cases if c.key() not in done]
    rep = StudyReport(out=store.root, total=len(cases), skipped_done=len(cases) - len(pending))
    t0 = time.perf_counter()
    own = None
    bar = None
    futures = []
    try:
        if pending and executor == "inprocess":
            rep.workers = 1
            if store.results_dir and spec.save_results:
                store.results_dir.mkdir(parents=True, exist_ok=True)
            if progress:
                from tqdm import tqdm
                bar = tqdm(total=len(cases), initial=rep.skipped_done, unit="case", desc=spec.name,
                           smoothing=0.1, mininterval=0.5)
            for c in pending:
                k = c.key()
                rp = str(store.results_dir / k) if spec.save_results else None
                for attempt in range(retries + 1):
                    try:
                        row = _task(c.as_dict(), rp)
                    except Exception as exc:  # noqa: BLE001 - recorded after the last retry
                        if attempt == retries:
                            store.write_error(k, c.as_dict(), exc)
                            rep.errors.append(k)
                    else:
                        _record(store, rep, row)
                        break
                if bar is not None:
                    bar.update(1)
        elif pending:
            if client is None:
                client, own = _client(workers, scheduler, retries)
                own = (client, own)
            rep.workers = len(client.scheduler_info()["workers"])
            from distributed import as_completed
            if store.results_dir and spec.save_results:
                store.results_dir.mkdir(parents=True, exist_ok=True)
            by_key = {}
            for c in pending:
                k = c.key()
                rp = str(store.results_dir / k) if spec.save_results else None
                f = client.submit(_task, c.as_dict(), rp, key=f"sioc-case-{k}", retries=retries, pure=False)
                by_key[f.key] = (k, c)
                futures.append(f)
            if progress:
                from tqdm import tqdm
                bar = tqdm(total=len(cases), initial=rep.skipped_done, unit="case", desc=spec.name,
                           smoothing=0.1, mininterval=0.5)
            for fut in as_completed(futures):
                k, c = by_key[fut.key]
                try:
                    row = fut.result()
                except Exception as exc:  # noqa: BLE001 - the task's error after its retries is recorded
                    store.write_error(k, c.as_dict(), exc)
                    rep.errors.append(k)
                else:
                    _record(store, rep, row)
                fut.release()
                if bar is not None:
                    bar.update(1)
    except KeyboardInterrupt:
        if client is not None and futures:
            try:
                client.cancel(futures)
            except Exception:  # noqa: BLE001 - best effort while shutting down
                pass
        rep.wall_s = time.perf_counter() - t0
        _finish(store, spec, rep, bar, own, interrupted=True)
        raise StudyInterrupted(rep) from None
    rep.wall_s = time.perf_counter() - t0
    _finish(store, spec, rep, bar, own)
    return rep


def _finish(store, spec, rep, bar, own, interrupted=False):
    from ..results import atomic_write_text
    if bar is not None:
        bar.close()
    if own is not None:
        client, cluster = own
        client.close()
        if cluster is not None:
            cluster.close()
    counts = {}
    t = store.table()
    if t.num_rows:
        for s in t.column("status").to_pylist():
            counts[s] = counts.get(s, 0) + 1
    rep.by_status = counts
    info = {"name": spec.name, "description": spec.description, "source": spec.source, "cases": rep.total,
            "rows": int(t.num_rows), "by_status": counts, "errors": sorted(p.stem for p in store.errors_dir.glob("*.json")),
            "complete": int(t.num_rows) == rep.total, "interrupted": interrupted, "last_call": rep.as_dict()}
    atomic_write_text(store.root / "study.json", json.dumps(info, indent=2, default=str) + "\n")
