"""The CLI under faults: run markers, SIGKILL at any point, bad --out, existing output, missing extras."""
import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import sioc
from sioc.cli import RUN_MARKER, main, run_status
from sioc.errors import ResultFileError, SiocError
from sioc.results import Result

SRC = str(Path(sioc.__file__).resolve().parents[1])
ENV = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
SIMULATE = [sys.executable, "-m", "sioc.cli", "simulate", "--t-final", "1", "--quiet", "--out"]


def _is_tmp(p: Path) -> bool:
    return p.name.startswith(".") and p.name.endswith(".tmp")


def _png_complete(p: Path) -> bool:
    raw = p.read_bytes()
    return raw.startswith(b"\x89PNG\r\n\x1a\n") and raw[-12:-8] == b"\0\0\0\0" and raw[-8:-4] == b"IEND"


def _check_run_dir(d: Path) -> str:
    """Classify what a (possibly killed) run left in ``d`` and assert it is never misleading.

    Returns "absent" (nothing written), "incomplete" (marker says so) or "completed"
    (marker says so, and then every file is whole, listed in the marker and loadable).
    """
    if not d.exists():
        return "absent"
    files = [p for p in d.rglob("*") if p.is_file()]
    status = run_status(d)
    if status == "none":      # the marker is the first file a run writes
        assert all(_is_tmp(p) for p in files), files
        return "absent"
    for p in files:           # any result set present loads whole or is refused, never half
        if p.suffix == ".npz" and not _is_tmp(p):
            try:
                Result.load(p)
            except ResultFileError:
                assert status != "completed", p
    if status != "completed":
        assert status == "running", status
        return "incomplete"
    marker = json.loads((d / RUN_MARKER).read_text())
    assert not [p for p in files if _is_tmp(p)]
    listed = {f["path"]: f for f in marker["files"]}
    assert set(listed) == {p.relative_to(d).as_posix() for p in files if p.name != RUN_MARKER}
    for p in files:
        if p.name == RUN_MARKER:
            continue
        assert p.stat().st_size == listed[p.relative_to(d).as_posix()]["bytes"]
        if p.suffix == ".json":
            json.loads(p.read_text())
        elif p.suffix == ".csv":
            with open(p, newline="") as fh:
                rows = list(csv.reader(fh))
            assert len(rows) > 1 and len({len(r) for r in rows}) == 1
        elif p.suffix == ".png":
            assert _png_complete(p), p
    res = Result.load(d / "trajectory")
    assert res.q.shape == (501, 14)
    return "completed"


def _kill_at(out: Path, delay: float) -> str:
    proc = subprocess.Popen(SIMULATE + [str(out)], env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return _check_run_dir(out)


def _kill_sweep(tmp_path, fractions):
    t0 = time.perf_counter()
    full = subprocess.run(SIMULATE + [str(tmp_path / "full")], env=ENV, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    assert full.returncode == 0, full.stderr
    assert _check_run_dir(tmp_path / "full") == "completed"
    seen = [_kill_at(tmp_path / f"k{i}", f * wall) for i, f in enumerate(fractions)]
    print("full run", round(wall, 2), "s; outcomes", seen)
    assert "incomplete" in seen, seen
    return seen


def test_sigkill_at_several_delays_leaves_complete_or_marked_runs(tmp_path):
    """Target: a SIGKILL at any point of a CLI run leaves only complete files, or a run
    directory marked incomplete (kill times spread over a measured full run)."""
    _kill_sweep(tmp_path, [0.3, 0.6, 0.85, 0.95])


@pytest.mark.slow
def test_sigkill_dense_sweep(tmp_path):
    """Kills spread densely over the whole run, up to and past its end.

    The killed runs may be slower than the measured full run (the other test worker loads the
    machine), so the sweep goes on past 1x with growing delays until a kill lands after the run
    has finished (at most 4x the measured time): every outcome is checked by ``_check_run_dir``,
    and the late ones must include a completed run.
    """
    fr = [0.05 + 0.03 * i for i in range(34)]
    seen = _kill_sweep(tmp_path, fr)
    t0 = time.perf_counter()
    full = subprocess.run(SIMULATE + [str(tmp_path / "full2")], env=ENV, capture_output=True)
    wall = time.perf_counter() - t0
    assert full.returncode == 0
    f = 1.1
    while "completed" not in seen and f <= 4.0:
        seen.append(_kill_at(tmp_path / f"late{len(seen)}", f * wall))
        f *= 1.25
    print("late outcomes", seen[len(fr):])
    assert "completed" in seen, seen


# ------------------------------------------------------------------ markers
def test_completed_marker_lists_the_run(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--t-final", "0.1", "--quiet", "--out", str(out)]) == 0
    marker = json.loads((out / RUN_MARKER).read_text())
    assert marker["status"] == "completed" and marker["command"][:2] == ["sioc", "simulate"]
    assert {f["path"] for f in marker["files"]} == {"energy_constraints.png", "summary.json",
                                                     "trajectory.csv", "trajectory.json", "trajectory.npz"}


def test_interrupted_and_failed_runs_are_marked(tmp_path, monkeypatch, capsys):
    import sioc.reproduce.uncontrolled as unc

    def interrupted(out, **kw):
        assert run_status(out) == "running"        # marker exists while the run works
        (Path(out) / "partial.txt").write_text("x")
        raise KeyboardInterrupt
    monkeypatch.setattr(unc, "run_uncontrolled", interrupted)
    assert main(["simulate", "--quiet", "--out", str(tmp_path / "a")]) == 130
    assert run_status(tmp_path / "a") == "interrupted"
    assert capsys.readouterr().err.strip() == f"sioc: interrupted; {tmp_path / 'a'} is incomplete"

    def failing(out, **kw):
        raise sioc.ConvergenceError("Newton did not converge at step 7\nresidual 1e3", step=7)
    monkeypatch.setattr(unc, "run_uncontrolled", failing)
    assert main(["simulate", "--quiet", "--out", str(tmp_path / "b")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sioc: error: ConvergenceError: Newton did not converge")
    marker = json.loads((tmp_path / "b" / RUN_MARKER).read_text())
    assert marker["status"] == "failed" and "residual 1e3" in marker["error"]


@pytest.mark.parametrize("exc", [sioc.ModelError("bad mass"), sioc.CompilationError("gcc said\nno"),
                                 sioc.LCPError("ray", status="LCP_RAY"), ResultFileError("x.npz: bad")])
def test_any_sioc_error_is_one_line(tmp_path, monkeypatch, capsys, exc):
    import sioc.reproduce.uncontrolled as unc

    def boom(out, **kw):
        raise exc
    monkeypatch.setattr(unc, "run_uncontrolled", boom)
    code = main(["simulate", "--quiet", "--out", str(tmp_path / "r")])
    assert code in (1, 2) and code == (2 if isinstance(exc, ValueError) else 1)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"sioc: error: {type(exc).__name__}: ")
    assert run_status(tmp_path / "r") == "failed"


# ------------------------------------------------------------------ --out
def _no_simulation(monkeypatch):
    import sioc.reproduce.uncontrolled as unc
    monkeypatch.setattr(unc, "run_uncontrolled", lambda *a, **k: pytest.fail("simulation ran"))


@pytest.mark.parametrize("bad", ["file", "proc"])
def test_unwritable_out_detected_before_simulation(tmp_path, monkeypatch, capsys, bad):
    _no_simulation(monkeypatch)
    (tmp_path / "f").write_text("a regular file")
    out = tmp_path / "f" / "sub" if bad == "file" else Path("/proc/sioc_no_such_dir/x")
    assert main(["simulate", "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot write to --out" in err[0] and str(out) in err[0]


def test_unwritable_out_no_traceback_subprocess(tmp_path):
    (tmp_path / "f").write_text("x")
    proc = subprocess.run(SIMULATE + [str(tmp_path / "f" / "out")], env=ENV, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("empty", ["", "  "])
def test_empty_out_rejected(tmp_path, monkeypatch, capsys, empty):
    _no_simulation(monkeypatch)
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--quiet", "--out", empty]) == 2
    assert "--out must name a directory" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_existing_output_is_refused_then_overwritten(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--t-final", "0.1", "--quiet", "--out", str(out)]) == 0
    (out / "stale_from_old_run.csv").write_text("old\n")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    assert main(["simulate", "--t-final", "0.2", "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "--overwrite" in err and len(err.strip().splitlines()) == 1
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before     # untouched
    assert main(["simulate", "--t-final", "0.2", "--quiet", "--overwrite", "--out", str(out)]) == 0
    assert not (out / "stale_from_old_run.csv").exists()
    assert run_status(out) == "completed" and len(Result.load(out / "trajectory")) == 101


def test_overwrite_never_clears_a_foreign_directory(tmp_path, monkeypatch, capsys):
    _no_simulation(monkeypatch)
    (tmp_path / "precious.txt").write_text("keep me")
    assert main(["simulate", "--quiet", "--overwrite", "--out", str(tmp_path)]) == 2
    assert "no sioc run.json" in capsys.readouterr().err
    assert (tmp_path / "precious.txt").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["precious.txt"]


def test_overwrite_refuses_a_live_run(tmp_path, monkeypatch, capsys):
    _no_simulation(monkeypatch)
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        import socket
        (tmp_path / RUN_MARKER).write_text(json.dumps({"format": "sioc-run", "status": "running",
                                                       "pid": child.pid, "host": socket.gethostname()}))
        (tmp_path / "x.csv").write_text("1\n")
        assert main(["simulate", "--quiet", "--overwrite", "--out", str(tmp_path)]) == 2
        assert "being written by a running sioc" in capsys.readouterr().err
        assert (tmp_path / "x.csv").exists()
    finally:
        child.kill()
        child.wait()


def test_reproduce_run_dirs_are_per_target(tmp_path, monkeypatch):
    """`reproduce serial` then `reproduce delta` into the same --out is not a conflict."""
    import sioc.reproduce.serial as ser
    import sioc.reproduce.delta as dl

    def fake(out, **kw):
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text("{}")
        return {}
    monkeypatch.setattr(ser, "reproduce_serial", fake)
    monkeypatch.setattr(dl, "reproduce_delta", fake)
    for target in ("serial", "delta"):
        assert main(["reproduce", target, "--no-baselines", "--quiet", "--out", str(tmp_path)]) == 0
        assert run_status(tmp_path / target) == "completed"


# ------------------------------------------------------------------ cosim without mujoco
def test_cosim_without_mujoco_names_the_extra(tmp_path):
    script = textwrap.dedent(f"""
        import sys
        sys.modules["mujoco"] = None          # 'import mujoco' now raises ImportError
        from sioc.cli import main
        sys.exit(main(["cosim", "serial", "--quick", "--quiet", "--out", {str(tmp_path / 'c')!r}]))
    """)
    proc = subprocess.run([sys.executable, "-c", script], env=ENV, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in proc.stderr
    assert "MuJoCo" in err[0] and "sioc[cosim]" in err[0]
    assert not (tmp_path / "c").exists()        # refused before creating anything


def test_usage_error_is_a_sioc_error():
    from sioc.cli import UsageError
    assert issubclass(UsageError, SiocError) and issubclass(UsageError, ValueError)
