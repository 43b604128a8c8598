"""The library cache: hash sidecars, rebuild of corrupt entries, safe names, CPU/flags in the key.

Each test points ``SIOC_CACHE_DIR`` at its own tmp folder.  Runs that load a possibly
corrupt library go through a subprocess, so a SIGBUS fails the test instead of killing pytest.
"""
import ctypes
import hashlib
import json
import os
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import sioc
from sioc.compiled import cbuild
from sioc.errors import CompilationError

SRC = str(Path(sioc.__file__).resolve().parents[1])

_ARM = textwrap.dedent("""
    import sys, hashlib, warnings
    sys.path.insert(0, {src!r})
    warnings.simplefilter("always")
    from sioc.compiled import compile_model
    from sioc.robots import serial_arm
    from sioc.integrators import simulate
    model = serial_arm()
    model.name = {name!r}
    r = simulate(compile_model(model), 0.02, progress=False)
    print(r.status, hashlib.sha256(r.q.tobytes()).hexdigest())
""")


def _run_arm(cache: Path, name="serial_arm"):
    env = dict(os.environ, SIOC_CACHE_DIR=str(cache))
    return subprocess.run([sys.executable, "-c", _ARM.format(src=SRC, name=name)], env=env,
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def arm_cache(tmp_path_factory):
    """A cache holding the serial arm's libraries, and the run's output."""
    cache = tmp_path_factory.mktemp("cache")
    proc = _run_arm(cache)
    assert proc.returncode == 0, proc.stderr
    assert "CacheWarning" not in proc.stderr           # a fresh build is silent
    return cache, proc.stdout


def _copy_cache(src: Path, dst: Path) -> list[Path]:
    dst.mkdir()
    for p in src.iterdir():
        (dst / p.name).write_bytes(p.read_bytes())
    return sorted(dst.glob("*.so"))


# a truncated library is also the bad-input catalogue's case cache_truncated_library (default
# suite); this one (~19 s cold) runs in the slow suite, which CI runs too
@pytest.mark.parametrize("damage", [pytest.param("truncate", marks=pytest.mark.slow), "garbage",
                                    "garbage+sidecar", "no sidecar"])
def test_damaged_cache_entry_is_rebuilt(arm_cache, tmp_path, damage):
    cache, expected = arm_cache
    libs = _copy_cache(cache, tmp_path / "c")
    assert libs
    for so in libs:
        size = so.stat().st_size
        if damage == "truncate":            # SIGBUS inside dlopen before the sidecar check
            os.truncate(so, size // 2)
        elif damage.startswith("garbage"):  # same size, not an ELF file: never rebuilt before
            so.write_bytes(os.urandom(size))
            if damage == "garbage+sidecar":  # hash matches, dlopen fails: unloadable entry
                side = Path(str(so) + ".json")
                meta = json.loads(side.read_text())
                meta["sha256"] = cbuild._sha256_file(so)[0]
                side.write_text(json.dumps(meta))
        else:
            Path(str(so) + ".json").unlink()
    proc = _run_arm(tmp_path / "c")
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
    assert proc.stdout == expected                      # same trajectory as from the intact cache
    assert proc.stderr.count("CacheWarning") == len(libs) and "rebuilding" in proc.stderr
    for so in libs:                                     # the rebuilt entry is whole and verified
        assert cbuild._entry_problem(so, json.loads(Path(str(so) + ".json").read_text())["key"],
                                     json.loads(Path(str(so) + ".json").read_text())["cpu"]) is None
    if damage == "truncate":                            # and the next run uses it silently
        again = _run_arm(tmp_path / "c")
        assert again.returncode == 0 and again.stdout == expected and "CacheWarning" not in again.stderr


def test_hostile_model_name_stays_in_cache(tmp_path):
    cache = tmp_path / "deep" / "cache"
    proc = _run_arm(cache, name="../../evil/x y")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.startswith("completed")
    assert not (tmp_path / "evil").exists() and not (tmp_path / "deep" / "evil").exists()
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert files and all(p.parent == cache for p in files), files
    assert all(" " not in p.name and not p.name.startswith(".") for p in files)


_TINY = {"tiny.c": "int sioc_tiny(void) { return 42; }\n"}


@pytest.fixture(autouse=True)
def _fresh_signature():
    """Tests that monkeypatch the CPU probe must not leave a fake signature cached."""
    cbuild._cpu_signature.cache_clear()
    yield
    cbuild._cpu_signature.cache_clear()


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SIOC_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.mark.parametrize("name", ["../../evil/x y", "a\0b", "/abs/path", "..", "", "ü ünicode"])
def test_any_name_builds_inside_the_cache(cache, name):
    lib = cbuild.build_library(_TINY, name)
    assert lib.sioc_tiny() == 42
    files = list(cache.parent.rglob("*.so"))
    assert len(files) == 1 and files[0].parent == cache
    assert cbuild.library_path(_TINY, name) == files[0]


def test_similar_names_get_distinct_entries(cache):
    a = cbuild.library_path(_TINY, "x/y")
    b = cbuild.library_path(_TINY, "x y")
    assert a != b and a.parent == b.parent == cache


def test_key_includes_cpu_and_flags(cache, monkeypatch):
    base = cbuild.library_path(_TINY, "k")
    monkeypatch.setattr(cbuild, "_native_target", lambda cc: "-march=some_other_cpu")
    cbuild._cpu_signature.cache_clear()
    other_cpu = cbuild.library_path(_TINY, "k")
    monkeypatch.undo()
    cbuild._cpu_signature.cache_clear()
    monkeypatch.setattr(cbuild, "CFLAGS", cbuild.CFLAGS + ("-DSIOC_TEST_FLAG",))
    other_flags = cbuild.library_path(_TINY, "k")
    assert len({base, other_cpu, other_flags}) == 3


def test_native_target_is_part_of_the_signature():
    cc = cbuild._compiler()
    native = cbuild._native_target(cc)
    if "gcc" in cbuild._compiler_version(cc).lower() or "cc (" in cbuild._compiler_version(cc):
        assert re.search(r"-march=(?!native)\w", native)     # resolved to a concrete CPU
    assert native in cbuild._cpu_signature(cc)


def test_library_built_for_another_cpu_is_not_loaded(cache):
    lib = cbuild.build_library(_TINY, "cpu")
    path = cbuild.library_path(_TINY, "cpu")
    side = Path(str(path) + ".json")
    meta = json.loads(side.read_text())
    meta["cpu"] = "0" * 64                      # an entry claiming another CPU under this key
    side.write_text(json.dumps(meta))
    with pytest.warns(cbuild.CacheWarning, match="another CPU"):
        lib = cbuild.build_library(_TINY, "cpu")
    assert lib.sioc_tiny() == 42
    assert json.loads(side.read_text())["cpu"] != "0" * 64


def test_unfixable_library_is_a_compilation_error(cache, monkeypatch):
    cbuild.build_library(_TINY, "bad")
    real = ctypes.CDLL

    def refuse(path, *a, **k):
        if str(path).startswith(str(cache)):
            raise OSError(f"{path}: invalid ELF header")
        return real(path, *a, **k)
    monkeypatch.setattr(cbuild.ctypes, "CDLL", refuse)
    with pytest.warns(cbuild.CacheWarning, match="cannot be loaded"):
        with pytest.raises(CompilationError, match="even after rebuilding"):
            cbuild.build_library(_TINY, "bad")


def test_stale_build_temporaries_are_removed(cache):
    cache.mkdir(parents=True)
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = cache / f".x.so.{int(proc.stdout)}-abcdef.tmp"
    stale.write_bytes(b"\x7fELF half")
    fresh = cache / f".y.so.{int(proc.stdout)}-abcdef.tmp"      # maybe a peer host's write
    fresh.write_bytes(b"\x7fELF half")
    os.utime(stale, (time.time() - 3600, time.time() - 3600))
    cbuild.build_library(_TINY, "tmp")
    assert not stale.exists() and fresh.exists()


def test_compile_error_is_typed(cache):
    with pytest.raises(CompilationError, match="compiling broken failed"):
        cbuild.build_library({"b.c": "int f( {"}, "broken")


# ------------------------------------------------------------- translation units, object cache
_UNITS = {"main.c": 'int sioc_part(void);\nint sioc_whole(void) { return 2 * sioc_part(); }\n',
          "part.c": '#include "val.h"\nint sioc_part(void) { return VAL; }\n',
          "val.h": "#define VAL 21\n"}


def test_units_are_linked_and_shared_objects_reused(cache, monkeypatch):
    lib = cbuild.build_library(_UNITS, "units", unit_flags={"part.c": ("-O1",)}, share=("part.c",))
    assert lib.sioc_whole() == 42
    objs = sorted(cache.glob("obj_*.o"))
    assert len(objs) == 1                              # only the shared unit is kept
    calls = []
    real = cbuild._run_units
    monkeypatch.setattr(cbuild, "_run_units", lambda jobs, *a: (calls.append([j[0] for j in jobs]),
                                                               real(jobs, *a))[1])
    other = dict(_UNITS, **{"main.c": _UNITS["main.c"].replace("2 *", "3 *")})
    lib2 = cbuild.build_library(other, "units2", unit_flags={"part.c": ("-O1",)}, share=("part.c",))
    assert lib2.sioc_whole() == 63 and calls == [["main.c"]]     # part.o came from the cache
    changed = dict(other, **{"val.h": "#define VAL 5\n"})        # an included file is in the key
    lib3 = cbuild.build_library(changed, "units3", unit_flags={"part.c": ("-O1",)}, share=("part.c",))
    assert lib3.sioc_part() == 5 and sorted(calls[-1]) == ["main.c", "part.c"]


def test_unit_flags_are_in_the_key(cache):
    a = cbuild.library_path(_UNITS, "k")
    b = cbuild.library_path(_UNITS, "k", {"part.c": ("-O1",)})
    c = cbuild.library_path(_UNITS, "k", {"part.c": ("-O2",)})
    assert len({a, b, c}) == 3


def test_damaged_shared_object_is_compiled_again(cache):
    cbuild.build_library(_UNITS, "dmg", share=("part.c",))
    (obj,) = cache.glob("obj_*.o")
    obj.write_bytes(b"not an object file")
    other = dict(_UNITS, **{"main.c": _UNITS["main.c"].replace("2 *", "4 *")})
    with pytest.warns(cbuild.CacheWarning, match="does not match its hash"):
        lib = cbuild.build_library(other, "dmg2", share=("part.c",))
    assert lib.sioc_whole() == 84
    (new,) = cache.glob("obj_*.o")                      # replaced by a good object
    assert new.read_bytes()[:4] == b"\x7fELF"
    assert hashlib.sha256(new.read_bytes()).hexdigest()[:16] == new.stem.rsplit("_", 1)[-1]


def test_unlinkable_shared_object_is_compiled_again(cache):
    cbuild.build_library(_UNITS, "bad", share=("part.c",))
    (obj,) = cache.glob("obj_*.o")
    blob = b"not an object file"                        # hash-consistent, but not an object
    fake = obj.with_name(obj.name.rsplit("_", 1)[0] + "_" + hashlib.sha256(blob).hexdigest()[:16] + ".o")
    obj.unlink()
    fake.write_bytes(blob)
    other = dict(_UNITS, **{"main.c": _UNITS["main.c"].replace("2 *", "5 *")})
    with pytest.warns(cbuild.CacheWarning, match="cached objects failed"):
        lib = cbuild.build_library(other, "bad2", share=("part.c",))
    assert lib.sioc_whole() == 105 and not fake.exists()


def test_compile_error_in_one_of_several_units_is_typed(cache, monkeypatch):
    monkeypatch.setenv("SIOC_BUILD_JOBS", "2")
    bad = dict(_UNITS, **{"part.c": "int sioc_part(void) { return 1 }\n"})
    with pytest.raises(CompilationError, match="compiling units failed .*part.c"):
        cbuild.build_library(bad, "units")


@pytest.mark.parametrize("value", ["0", "-1", "two"])
def test_build_jobs_must_be_positive(monkeypatch, value):
    monkeypatch.setenv("SIOC_BUILD_JOBS", value)
    with pytest.raises(CompilationError, match="SIOC_BUILD_JOBS"):
        cbuild.build_jobs()


def test_diagnostics_entry_points_only_in_the_diagnostics_build(arm, monkeypatch):
    """The benchmarks' entry points (csrc/diagnostics.c) are compiled into the diagnostics build
    of a model library only (CompiledModel.library(..., diagnostics=True), or SIOC_DIAGNOSTICS=1
    for every library built meanwhile), which is cached beside the user's library under a key of
    its own and steps to the same bits."""
    import numpy as np
    from sioc.compiled import consistent_initial_state
    from sioc.compiled.binder import _has
    from sioc.integrators import StepOptions
    from sioc.integrators.symplectic import SymplecticStepper
    monkeypatch.delenv("SIOC_DIAGNOSTICS", raising=False)
    lib, diag = arm.library("midpoint"), arm.library("midpoint", diagnostics=True)
    assert lib.lib._name != diag.lib._name and "_diag_" in Path(diag.lib._name).name
    assert not lib.diagnostics and diag.diagnostics
    for name in ("sioc_bench_phase", "sioc_ioc_profile", "sioc_sparse_factor_compare", "sioc_lu_solve",
                 "sioc_noop"):
        assert _has(diag.lib, name) and not _has(lib.lib, name), name
    ws = lib.workspace()
    with pytest.raises(CompilationError, match="diagnostics build"):
        lib.noop()
    with pytest.raises(CompilationError, match="diagnostics build"):
        lib.set_ioc_mode(ws, "auto", profile=True)
    assert diag.noop() == 0
    s0 = consistent_initial_state(arm)
    runs = []
    for flag in ("0", "1"):
        monkeypatch.setenv("SIOC_DIAGNOSTICS", flag)
        st = SymplecticStepper(arm, StepOptions(eta=0.002, eps=1e-10))
        assert st.lib is (diag if flag == "1" else lib)
        q, p, lam = s0.q.copy(), s0.p.copy(), s0.lam.copy()
        for k in range(20):
            r = st.step(q, p, lam, 0.002 * k, u=np.array([0.3, -0.2]))
            q, p, lam = r.q, r.p, r.lam
        runs.append(np.concatenate([q, p, lam]))
    assert np.array_equal(runs[0], runs[1])
