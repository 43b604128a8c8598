"""``sioc study SPEC --scheduler ADDRESS`` against a cluster started the way the README says
(``dask scheduler`` and two ``dask worker ADDRESS --nthreads 1`` processes): every case is
present once and was computed by those workers."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from sioc.studies import StudyStore, load_spec  # noqa: E402
from sioc.studies.runner import TRACE_ENV, TRACE_TAG_ENV  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SRC = str(ROOT / "src")
START_TIMEOUT_S = 90.0


def _stop(procs) -> None:
    """Stop the processes we started, last first (workers before their scheduler): SIGTERM to
    each one's process group, SIGKILL if it is still there after 10 s."""
    for p in reversed(procs):
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(10)


@pytest.fixture
def dask_cluster(tmp_path, request):
    """A scheduler on a free port (``--port 0``; the address from ``--scheduler-file``) and
    two single-threaded workers without nanny (so a worker's pid is the one we started), all
    killed by the finalizer even when the test fails.  Yields (address, worker pids, env)."""
    env = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False", TRACE_ENV: str(tmp_path / "trace"),
           TRACE_TAG_ENV: "sched"}
    procs = []
    request.addfinalizer(lambda: _stop(procs))
    sched_file = tmp_path / "scheduler.json"
    logs = tmp_path / "logs"
    logs.mkdir()

    def start(args, name):
        with open(logs / f"{name}.log", "w") as log:
            procs.append(subprocess.Popen([sys.executable, "-m", *args], env=env, stdout=log,
                                          stderr=subprocess.STDOUT, start_new_session=True))
        return procs[-1]

    start(["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
           "--scheduler-file", str(sched_file)], "scheduler")
    deadline = time.time() + START_TIMEOUT_S
    while not sched_file.exists() and time.time() < deadline and procs[0].poll() is None:
        time.sleep(0.1)
    if not sched_file.exists():
        pytest.fail(f"the scheduler did not start: {(logs / 'scheduler.log').read_text()[-2000:]}")
    time.sleep(0.2)                        # the file is written in one go; let it be complete
    address = json.loads(sched_file.read_text())["address"]
    workers = [start(["distributed.cli.dask_worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                      "--host", "127.0.0.1", "--name", f"w{i}"], f"worker{i}") for i in range(2)]
    from distributed import Client
    with Client(address, timeout=START_TIMEOUT_S) as client:
        try:
            client.wait_for_workers(2, timeout=START_TIMEOUT_S)
        except TimeoutError:
            pytest.fail("the workers did not connect: " + " | ".join(
                (logs / f"worker{i}.log").read_text()[-1000:] for i in range(2)))
    yield address, {w.pid for w in workers}, env


# 25-33 s of a cold default suite (CI, 2026-12-24: the suite took 9:15-10:49): slow suite;
# test_studies.py keeps a study on a 2-worker cluster in the default suite
@pytest.mark.slow
def test_study_on_an_existing_scheduler_runs_every_case_once_on_its_workers(tmp_path, dask_cluster):
    address, worker_pids, env = dask_cluster
    spec_path = tmp_path / "s.toml"
    spec_path.write_text("[study]\nname = 'sched'\n[base]\nt_final = 0.1\n"
                         "[grid]\nQ_hat = [1e10, 1e11, 1e12, 1e13]\nmass_scale = [1.0, 1.1]\n")
    keys = {c.key() for c in load_spec(spec_path).cases()}
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "sioc.cli", "study", str(spec_path), "--scheduler", address,
                           "--out", str(out), "--quiet", "--no-summary"], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rep = json.loads(proc.stdout)
    assert rep["workers"] == 2 and rep["written"] == len(keys) == 8 and not rep["errors"]
    assert sorted(p.name for p in (out / "rows").iterdir()) == sorted(f"{k}.parquet" for k in keys)
    rows = StudyStore(out).rows()
    assert sorted(r["key"] for r in rows) == sorted(keys)
    assert all(r["status"] == "completed" for r in rows)
    assert {r["worker_pid"] for r in rows} <= worker_pids          # computed on the external workers
    runs = sorted(m.name.split(".")[0] for m in (tmp_path / "trace").iterdir())
    assert runs == sorted(keys)                                    # each case computed exactly once
