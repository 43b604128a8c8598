"""Results survive faults: atomic multi-file saves, exact metadata, typed load errors, quoted CSV."""
import csv
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from sioc.errors import ResultFileError
from sioc.reproduce.tables import write_csv
from sioc.results import Result

import sioc

SRC = str(Path(sioc.__file__).resolve().parents[1])   # the sioc under test, also in the child


def _result(n=5, fill=1.0, **meta):
    t = np.linspace(0.0, 0.1, n)
    return Result({"t": t, "q": np.full((n, 3), fill), "x": np.full(n, fill), "const": np.eye(2)},
                  {"fill": fill, **meta})


def _same(a, b):
    """Equality that treats NaN as equal to NaN and requires equal types."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and math.isnan(a):
        return math.isnan(b)
    return a == b


# ------------------------------------------------------------------ metadata round trip
def test_metadata_round_trips_exactly(tmp_path):
    meta = {"nan": float("nan"), "inf": math.inf, "ninf": -math.inf, "tiny": 5e-324, "third": 1 / 3,
            "big": 2**70, "neg": -3, "flag": True, "none": None, "s": "IOC tuned (Q=4e12, Qv=3e7)",
            "nested": {"a": [1.5, float("nan"), {"b": [math.inf, "x", [None, False]]}], "empty": {}},
            "tagged_lookalike": {"__float__": "nan"}, "tagged_dict": {"__dict__": 1}}
    _result(**meta).save(tmp_path / "r")
    back = Result.load(tmp_path / "r").metadata
    for k, v in meta.items():
        assert _same(back[k], v), (k, back[k], v)
    # the human-readable manifest is strict JSON (no NaN literals) and carries the same metadata
    man = json.loads((tmp_path / "r.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    assert man["metadata"]["nan"] == {"__float__": "nan"}


def test_numpy_scalars_and_arrays_in_metadata(tmp_path):
    meta = {"f64": np.float64(0.1), "f32": np.float32(0.1), "i": np.int64(7), "b": np.bool_(True),
            "nan32": np.float32("nan"), "arr": np.array([[1.0, np.inf], [2.0, 3.0]]), "tup": (1, 2.5)}
    _result(**meta).save(tmp_path / "r")
    back = Result.load(tmp_path / "r").metadata
    assert type(back["f64"]) is float and back["f64"] == 0.1
    assert type(back["f32"]) is float and back["f32"] == float(np.float32(0.1))
    assert type(back["i"]) is int and back["i"] == 7
    assert back["b"] is True
    assert type(back["nan32"]) is float and math.isnan(back["nan32"])
    assert back["arr"] == [[1.0, math.inf], [2.0, 3.0]]
    assert back["tup"] == [1, 2.5]


def test_unstorable_metadata_refused_at_save(tmp_path):
    with pytest.raises(ResultFileError, match="object"):
        _result(bad=object()).save(tmp_path / "r")
    with pytest.raises(ResultFileError, match="key 3"):
        _result(bad={3: "x"}).save(tmp_path / "r")
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------ typed load errors
def test_load_missing_file(tmp_path):
    with pytest.raises(ResultFileError, match="no such result file") as e:
        Result.load(tmp_path / "nothing")
    assert "nothing.npz" in str(e.value)


@pytest.mark.parametrize("verify", [True, False])
def test_load_truncated_npz(tmp_path, verify):
    _result(n=200).save(tmp_path / "r")
    p = tmp_path / "r.npz"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    with pytest.raises(ResultFileError, match="truncated") as e:
        Result.load(tmp_path / "r", verify=verify)
    assert "r.npz" in str(e.value)


@pytest.mark.parametrize("content", [b"", b"garbage" * 50, b"\x80\x04K\x01." * 10])
def test_load_garbage_npz(tmp_path, content):
    (tmp_path / "r.npz").write_bytes(content)
    with pytest.raises(ResultFileError) as e:
        Result.load(tmp_path / "r", verify=False)
    assert "r.npz" in str(e.value) and "pickle" not in str(e.value)


def test_load_damaged_member(tmp_path):
    """Flip bytes inside the compressed data (the zip directory stays intact)."""
    _result(n=2000, fill=0.25).save(tmp_path / "r")
    p = tmp_path / "r.npz"
    raw = bytearray(p.read_bytes())
    for i in range(200, 600):
        raw[i] ^= 0x5A
    p.write_bytes(bytes(raw))
    with pytest.raises(ResultFileError, match="r.npz"):
        Result.load(tmp_path / "r", verify=False)
    with pytest.raises(ResultFileError, match="SHA-256"):
        Result.load(tmp_path / "r")


def test_load_bad_json_metadata(tmp_path):
    t = np.arange(3.0)
    np.savez(tmp_path / "a.npz", t=t, __metadata__=np.array("{not json"))
    np.savez(tmp_path / "b.npz", t=t, __metadata__=np.array("[1, 2]"))
    with pytest.raises(ResultFileError, match="not valid JSON") as e:
        Result.load(tmp_path / "a", verify=False)
    assert "a.npz" in str(e.value)
    with pytest.raises(ResultFileError, match="expected an object"):
        Result.load(tmp_path / "b", verify=False)


def test_load_bad_manifest(tmp_path):
    _result().save(tmp_path / "r")
    (tmp_path / "r.json").write_text('{"format": "sioc-result", "vers')
    with pytest.raises(ResultFileError, match="r.json.*not valid JSON"):
        Result.load(tmp_path / "r")
    (tmp_path / "r.json").write_text("[1]")
    with pytest.raises(ResultFileError, match="r.json"):
        Result.load(tmp_path / "r")


def test_load_without_time_array(tmp_path):
    np.savez(tmp_path / "a.npz", q=np.ones(3))
    with pytest.raises(ResultFileError, match="no time array"):
        Result.load(tmp_path / "a", verify=False)


# ------------------------------------------------------------------ set consistency
def test_files_from_two_saves_are_detected(tmp_path):
    _result(fill=1.0).save(tmp_path / "a")
    _result(fill=2.0).save(tmp_path / "b")
    for kind in ("npz", "csv"):       # a set mixed from two saves
        d = tmp_path / kind
        d.mkdir()
        for k in ("npz", "csv", "json"):
            src = tmp_path / ("b" if k == kind else "a")
            (d / f"r.{k}").write_bytes(src.with_suffix("." + k).read_bytes())
        with pytest.raises(ResultFileError, match=f"r.{kind}.*another save"):
            Result.load(d / "r")


def test_npz_without_manifest_reads_as_incomplete(tmp_path):
    _result().save(tmp_path / "r")
    (tmp_path / "r.json").unlink()
    with pytest.raises(ResultFileError, match="interrupted"):
        Result.load(tmp_path / "r")
    assert Result.load(tmp_path / "r", verify=False).metadata["fill"] == 1.0


def test_failed_save_keeps_no_temporaries(tmp_path, monkeypatch):
    res = _result()
    res.save(tmp_path / "r")

    def boom(*a, **k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr("sioc.results.os.replace", boom)
    with pytest.raises(OSError):
        _result(fill=3.0).save(tmp_path / "r")
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv", "r.npz"]  # old manifest withdrawn
    with pytest.raises(ResultFileError):
        Result.load(tmp_path / "r")


def test_stale_temporaries_are_cleaned(tmp_path):
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = int(proc.stdout)
    stale = tmp_path / f".r.npz.{dead}-0123abcd.tmp"
    live = tmp_path / f".r.npz.{os.getpid()}-0123abcd.tmp"
    stale.write_bytes(b"half")
    live.write_bytes(b"in progress")
    _result().save(tmp_path / "r")
    assert not stale.exists() and live.exists()


_KILL_CHILD = textwrap.dedent("""
    import sys, numpy as np
    sys.path.insert(0, {src!r})
    from sioc.results import Result
    i = 0
    print("ready", flush=True)
    while True:
        i += 1
        n = 3000 + 7 * (i % 5)
        Result({{"t": np.arange(n) * 0.002, "q": np.full((n, 6), float(i)), "k": np.full(n, i)}},
               {{"i": i}}).save({path!r})
""")


def test_sigkill_during_saves_never_yields_a_mixed_result(tmp_path):
    """Kill a process that saves over the same path in a loop; whatever is left either loads
    as one complete save (NPZ, CSV and metadata agree) or raises ResultFileError."""
    rng = np.random.default_rng(0)
    outcomes = {"loaded": 0, "refused": 0}
    for trial in range(8):
        d = tmp_path / f"k{trial}"
        d.mkdir()
        child = subprocess.Popen([sys.executable, "-c", _KILL_CHILD.format(src=SRC, path=str(d / "r"))],
                                 stdout=subprocess.PIPE, text=True)
        assert child.stdout.readline().strip() == "ready"
        time.sleep(0.05 + 0.4 * rng.random())
        child.send_signal(signal.SIGKILL)
        child.wait()
        for p in d.iterdir():   # no temporary can pass for a result
            assert p.name in ("r.npz", "r.csv", "r.json") or (p.name.startswith(".") and p.name.endswith(".tmp")), p
        try:
            res = Result.load(d / "r")
        except ResultFileError:
            outcomes["refused"] += 1
            continue
        outcomes["loaded"] += 1
        i = res.metadata["i"]
        assert np.all(res.q == i) and np.all(res.k == i)
        with open(d / "r.csv", newline="") as fh:
            rows = list(csv.reader(fh))
        assert rows[0] == ["t"] + [f"q[{j}]" for j in range(6)] + ["k"]
        data = np.array(rows[1:], float)
        assert data.shape == (len(res), 8)
        assert np.array_equal(data[:, 0], res.t) and np.all(data[:, 1:] == i)
    assert outcomes["loaded"] > 0, outcomes


# ------------------------------------------------------------------ CSV through the csv module
def test_result_csv_is_exact_and_quoted(tmp_path):
    t = np.array([0.0, 0.1, 0.2])
    x = np.array([1 / 3, np.nan, -np.inf])
    Result({"t": t, "a,b": x}).save(tmp_path / "r")
    with open(tmp_path / "r.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t", "a,b"]
    back = np.array(rows[1:], float)
    assert np.array_equal(back[:, 0], t)               # exact, not 17-digit rounded
    assert back[0, 1] == 1 / 3 and np.isnan(back[1, 1]) and back[2, 1] == -np.inf
    assert np.loadtxt(tmp_path / "r.csv", delimiter=",", skiprows=1).shape == (3, 2)


def test_table_csv_quotes_fields(tmp_path):
    header = ["controller", "path", "e_max", "e_rms", "u_max"]
    rows = [["IOC tuned (Q=4e12, Qv=3e7)", "circle", "1e-4", "2e-5", 'say "hi"'],
            ["PD+FF", "random,path", 1.5, float("nan"), "multi\nline"]]
    write_csv(tmp_path / "t.csv", header, rows)
    with open(tmp_path / "t.csv", newline="") as fh:
        back = list(csv.reader(fh))
    assert back[0] == header
    assert all(len(r) == len(header) for r in back)
    assert back[1] == rows[0]
    assert back[2] == ["PD+FF", "random,path", "1.5", "nan", "multi\nline"]


def test_legacy_result_needs_verify_false(tmp_path):
    """A result written before manifests existed (plain metadata .json, no save id)."""
    np.savez_compressed(tmp_path / "r.npz", t=np.arange(3.0), __metadata__=np.array('{"eta": 0.002}'))
    (tmp_path / "r.json").write_text('{"eta": 0.002}\n')
    with pytest.raises(ResultFileError, match="verify=False"):
        Result.load(tmp_path / "r")
    assert Result.load(tmp_path / "r", verify=False).metadata["eta"] == 0.002
