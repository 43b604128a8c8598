"""Result objects: named arrays over time plus metadata; saved as NPZ + CSV + JSON.

Every simulation and experiment returns a :class:`Result`.  Arrays whose first
dimension equals ``len(t)`` are time series and go to the CSV (one column per
component: ``q[0]``, ``q[1]``, ...); everything else goes only to the NPZ.

Files on disk
-------------
``Result.save(path)`` writes three files side by side:

* ``path.npz`` - every array plus the encoded metadata (``__metadata__``) and the
  save id (``__save_id__``); this is what :meth:`Result.load` reads;
* ``path.csv`` - the numeric time series, written through :mod:`csv` (floats as
  their shortest exact ``repr``, so ``nan`` / ``inf`` are spelled as numpy reads them);
* ``path.json`` - the **manifest**, written last: a random save id, the size and
  SHA-256 of the NPZ and the CSV, and the metadata (human readable).

Atomicity of the set (manifest + checksums)
-------------------------------------------
Each file is first written under a temporary name (``.path.npz.<pid>-<id>.tmp``,
hidden and ending in ``.tmp``, so no ``*.npz`` / ``*.csv`` / ``*.json`` glob ever
matches it), flushed and fsync'ed, then renamed into place; the manifest is
renamed last and acts as the commit record.  :meth:`Result.load` checks that the
NPZ and CSV on disk are the ones the manifest names (size, SHA-256 and save id),
so a set mixed from two saves, or one whose save was killed before its manifest
was written, raises :class:`~sioc.errors.ResultFileError` instead of loading.
Temporaries left by a killed save are ignored by every reader and deleted by
the next save to the same directory (only those whose writing process is gone).

Metadata round-trip
-------------------
Metadata is stored as strict JSON (no ``NaN`` literals).  Non-finite floats are
tagged (``{"__float__": "nan"}``, ``"inf"``, ``"-inf"``) and come back as floats;
nested dicts and lists round-trip exactly; numpy scalars come back as the
equal Python scalar (``float``, ``int``, ``bool``, ``str``), numpy arrays and
tuples as (nested) lists, ``str`` enums as their value.  A value that cannot be
stored exactly (an arbitrary object, a non-string dict key) raises
:class:`~sioc.errors.ResultFileError` at save time rather than being altered.
"""
from __future__ import annotations

import csv
import enum
import hashlib
import io
import json
import math
import os
import re
import uuid
import zipfile
from pathlib import Path

import numpy as np

from .errors import ResultFileError, ShapeError

__all__ = ["Result", "atomic_write_text", "atomic_write_bytes", "encode_metadata", "decode_metadata",
           "FORMAT", "FORMAT_VERSION"]

#: ``format`` field of a result manifest (``path.json``)
FORMAT = "sioc-result"
#: version of the on-disk layout described in the module docstring
FORMAT_VERSION = 2

_TMP_RE = re.compile(r"^\.(?P<target>.+)\.(?P<pid>\d+)-[0-9a-f]+\.tmp$")
_CSV_CHUNK = 4096        # rows formatted at a time (keeps the CSV writer's memory O(1) in N)


# --------------------------------------------------------------------------- atomic files
def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:      # exists, owned by someone else
        return True
    return True


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:12]}.tmp")


def clean_stale_temporaries(folder: Path, *, min_age: float = 0.0) -> list[Path]:
    """Delete temporaries (``.<name>.<pid>-<id>.tmp``) in ``folder`` left by killed writers.

    Only files whose writing process no longer exists (on this host) are removed, so
    concurrent writers are never disturbed; ``min_age`` (seconds since the last
    modification) also spares writers on other hosts of a shared folder.  Returns the
    removed paths.
    """
    import time
    now = time.time()
    removed = []
    try:
        entries = list(Path(folder).iterdir())
    except OSError:
        return removed
    for p in entries:
        m = _TMP_RE.match(p.name)
        if m and not _pid_alive(int(m["pid"])):
            try:
                if min_age and now - p.stat().st_mtime < min_age:
                    continue
                p.unlink()
                removed.append(p)
            except OSError:
                pass
    return removed


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_tmp(path: Path, writer) -> Path:
    """Write through ``writer(fh)`` (binary file) to a temporary next to ``path``; return it."""
    tmp = _tmp_name(path)
    try:
        with open(tmp, "wb") as fh:
            writer(fh)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _write_tmp(path, lambda fh: fh.write(data))
    os.replace(tmp, path)
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path: Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically: a reader sees the old file or the new one."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# --------------------------------------------------------------------------- metadata codec
_TAGS = ("__float__", "__dict__")


def encode_metadata(obj, _where: str = "metadata"):
    """Map metadata to a strict-JSON tree that :func:`decode_metadata` inverts exactly."""
    if isinstance(obj, enum.Enum) and isinstance(obj, (str, int, float)):
        obj = obj.value
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.generic):
        obj = obj.item()
        if isinstance(obj, (bytes, complex)) or not isinstance(obj, (bool, int, float, str)):
            raise ResultFileError(f"{_where}: numpy scalar of type {type(obj).__name__} cannot be stored")
        return encode_metadata(obj, _where)
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        if math.isnan(obj):
            return {"__float__": "nan"}
        if math.isinf(obj):
            return {"__float__": "inf" if obj > 0 else "-inf"}
        return float(obj)
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if isinstance(k, np.str_):
                k = str(k)
            if not isinstance(k, str):
                raise ResultFileError(f"{_where}: dict key {k!r} is not a string; JSON metadata "
                                      "would turn it into one")
            out[k] = encode_metadata(v, f"{_where}[{k!r}]")
        return {"__dict__": out} if len(out) == 1 and next(iter(out)) in _TAGS else out
    if isinstance(obj, (list, tuple)):
        return [encode_metadata(v, f"{_where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biuf":
            raise ResultFileError(f"{_where}: array of dtype {obj.dtype} cannot be stored in metadata")
        return encode_metadata(obj.tolist(), _where)
    raise ResultFileError(f"{_where}: value of type {type(obj).__name__} cannot be stored in result "
                          "metadata (use str, int, float, bool, None, list, dict or numpy scalars)")


def decode_metadata(obj):
    """Inverse of :func:`encode_metadata`."""
    if isinstance(obj, list):
        return [decode_metadata(v) for v in obj]
    if isinstance(obj, dict):
        if len(obj) == 1:
            (k, v), = obj.items()
            if k == "__float__":
                if v not in ("nan", "inf", "-inf"):
                    raise ValueError(f"bad tagged float {v!r}")
                return float(v)
            if k == "__dict__":
                if not isinstance(v, dict):
                    raise ValueError("bad tagged dict")
                return {kk: decode_metadata(vv) for kk, vv in v.items()}
        return {k: decode_metadata(v) for k, v in obj.items()}
    return obj


def _dumps(tree) -> str:
    return json.dumps(tree, indent=2, allow_nan=False)


# --------------------------------------------------------------------------- Result
class Result:
    """Time series (``t`` plus named arrays) with metadata.

    Parameters
    ----------
    arrays : dict of str -> ndarray
        Must contain ``"t"`` (N+1,) in seconds.  Time series have first dimension N+1.
    metadata : dict
        JSON-serializable facts about the run (model, options, status, message...);
        see the module docstring for what round-trips exactly.

    Attributes are the arrays: ``res.t``, ``res.q``...  ``res.status`` and
    ``res.message`` come from the metadata.
    """

    def __init__(self, arrays: dict, metadata: dict | None = None):
        if "t" not in arrays:
            raise ShapeError("a Result needs a time array 't'")
        self._arrays = {k: np.asarray(v) for k, v in arrays.items()}
        for a in self._arrays.values():
            a.setflags(write=False)
        self.metadata = dict(metadata or {})
        self.metadata.setdefault("status", "completed")
        self.metadata.setdefault("message", "")

    def __getattr__(self, name):
        arrays = self.__dict__.get("_arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(f"Result has no array {name!r}; arrays: {sorted(arrays)}")

    def __contains__(self, name):
        return name in self._arrays

    @property
    def names(self) -> list[str]:
        return list(self._arrays)

    @property
    def status(self) -> str:
        return self.metadata["status"]

    @property
    def message(self) -> str:
        return self.metadata["message"]

    def __len__(self):
        return len(self._arrays["t"])

    def __repr__(self):
        return (f"Result({len(self)} samples, t = {self.t[0]:.4g}..{self.t[-1]:.4g} s, "
                f"arrays={self.names}, status={self.status!r})")

    def with_arrays(self, **extra) -> "Result":
        arrays = dict(self._arrays); arrays.update(extra)
        return Result(arrays, self.metadata)

    def window(self, t0: float, t1: float) -> "Result":
        """Time series restricted to t0 <= t <= t1 (non-time arrays kept)."""
        mask = (self.t >= t0 - 1e-12) & (self.t <= t1 + 1e-12)
        N = len(self)
        return Result({k: (v[mask] if v.ndim and v.shape[0] == N else v) for k, v in self._arrays.items()},
                      self.metadata)

    # ------------------------------------------------------------ persistence
    @staticmethod
    def _stem(path) -> Path:
        path = Path(path)
        if str(path) in ("", "."):
            raise ResultFileError(f"empty result path {str(path)!r}")
        if path.suffix in (".npz", ".csv", ".json"):
            path = path.with_suffix("")
        return path

    def _write_csv(self, fh) -> None:
        N = len(self)
        series, header = [], []
        for k, v in self._arrays.items():
            if v.ndim == 0 or v.shape[0] != N or v.dtype.kind not in "biuf":
                continue
            v2 = v.reshape(N, -1)
            series.append(v2)
            header += [k] if v.ndim == 1 else [f"{k}[{j}]" for j in range(v2.shape[1])]
        text = io.TextIOWrapper(fh, encoding="utf-8", newline="")
        w = csv.writer(text, lineterminator="\n")
        w.writerow(header)
        for i in range(0, N, _CSV_CHUNK):
            block = np.hstack([s[i:i + _CSV_CHUNK].astype(float) for s in series]) if series \
                else np.zeros((min(_CSV_CHUNK, N - i), 0))
            w.writerows(block.tolist())
        text.flush()
        text.detach()

    def save(self, path) -> dict:
        """Write ``path.npz``, ``path.csv`` and the manifest ``path.json`` as one set.

        The set is atomic in the sense of the module docstring: after a crash at any
        point, :meth:`load` either returns a complete result of one save or raises
        :class:`~sioc.errors.ResultFileError`.  A suffix ``.npz`` / ``.csv`` / ``.json``
        on ``path`` is dropped.  Returns ``{"npz": ..., "csv": ..., "json": ...}``.
        """
        path = self._stem(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        clean_stale_temporaries(path.parent)
        save_id = uuid.uuid4().hex
        meta_tree = encode_metadata(self.metadata)
        meta_json = _dumps(meta_tree)
        reserved = {"__metadata__", "__save_id__"} & set(self._arrays)
        if reserved:
            raise ResultFileError(f"array names {sorted(reserved)} are reserved by the result format")
        final = {"npz": path.with_suffix(".npz"), "csv": path.with_suffix(".csv")}
        tmps = {}
        try:
            tmps["npz"] = _write_tmp(final["npz"], lambda fh: np.savez_compressed(
                fh, __metadata__=np.array(meta_json), __save_id__=np.array(save_id), **self._arrays))
            tmps["csv"] = _write_tmp(final["csv"], self._write_csv)
            entries = {k: {"name": final[k].name, "bytes": tmps[k].stat().st_size, "sha256": _sha256(tmps[k])}
                       for k in ("npz", "csv")}
            manifest = {"format": FORMAT, "version": FORMAT_VERSION, "save_id": save_id,
                        "files": entries, "metadata": meta_tree}
            # the old manifest goes first: from here until the new one lands, the set reads
            # as incomplete rather than as a mix of two saves
            path.with_suffix(".json").unlink(missing_ok=True)
            for k in ("npz", "csv"):
                os.replace(tmps[k], final[k])
                del tmps[k]
            atomic_write_text(path.with_suffix(".json"), _dumps(manifest) + "\n")
        finally:
            for t in tmps.values():
                t.unlink(missing_ok=True)
        return {"npz": final["npz"], "csv": final["csv"], "json": path.with_suffix(".json")}

    @staticmethod
    def _read_manifest(jpath: Path):
        try:
            raw = jpath.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise ResultFileError(f"{jpath}: cannot read the manifest ({exc.strerror})") from exc
        try:
            man = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ResultFileError(f"{jpath}: manifest is not valid JSON ({exc}); the file is "
                                  "truncated or corrupt") from exc
        if not isinstance(man, dict):
            raise ResultFileError(f"{jpath}: manifest is a JSON {type(man).__name__}, expected an object")
        return man

    @classmethod
    def verify(cls, path) -> dict:
        """Check that ``path``'s files form one complete save; return the manifest.

        Raises :class:`~sioc.errors.ResultFileError` naming the file and the problem.
        """
        stem = cls._stem(path)
        jpath = stem.with_suffix(".json")
        man = cls._read_manifest(jpath)
        if man is None:
            npz = stem.with_suffix(".npz")
            if npz.exists():
                raise ResultFileError(f"{jpath}: manifest missing, so {npz.name} is from an interrupted "
                                      "save (or was copied without its .json); use "
                                      "Result.load(..., verify=False) to read it anyway")
            raise ResultFileError(f"{npz}: no such result file")
        if man.get("format") != FORMAT:
            raise ResultFileError(f"{jpath}: not a sioc result manifest (format={man.get('format')!r}); "
                                  "a result saved before sioc wrote manifests loads with "
                                  "Result.load(..., verify=False)")
        if man.get("version") != FORMAT_VERSION:
            raise ResultFileError(f"{jpath}: result format version {man.get('version')!r} is not "
                                  f"supported (this sioc reads version {FORMAT_VERSION})")
        files = man.get("files")
        if not isinstance(files, dict) or not {"npz", "csv"} <= set(files) or \
                not isinstance(man.get("save_id"), str):
            raise ResultFileError(f"{jpath}: manifest lacks its save id or file entries")
        for kind in ("npz", "csv"):
            entry, fpath = files[kind], stem.with_suffix("." + kind)
            if not isinstance(entry, dict):
                raise ResultFileError(f"{jpath}: bad manifest entry for {kind}")
            try:
                size = fpath.stat().st_size
            except FileNotFoundError:
                raise ResultFileError(f"{fpath}: missing (listed in the manifest {jpath.name})") from None
            if size != entry.get("bytes"):
                raise ResultFileError(f"{fpath}: {size} bytes, the manifest {jpath.name} says "
                                      f"{entry.get('bytes')} (truncated, or from another save)")
            if _sha256(fpath) != entry.get("sha256"):
                raise ResultFileError(f"{fpath}: SHA-256 differs from the manifest {jpath.name} "
                                      "(corrupt, or from another save)")
        return man

    @classmethod
    def load(cls, path, *, verify: bool = True) -> "Result":
        """Load a result written by :meth:`save` (path with or without a suffix).

        With ``verify=True`` (default) the manifest ``path.json`` must be present and the
        NPZ and CSV must be the files it names (see :meth:`verify`).  ``verify=False``
        reads the NPZ alone (e.g. one copied without its manifest, or written by sioc
        before the manifest existed).  Any unreadable, truncated, garbage or inconsistent
        file raises :class:`~sioc.errors.ResultFileError` naming the file and the problem.
        """
        stem = cls._stem(path)
        npz = stem.with_suffix(".npz")
        man = cls.verify(stem) if verify else None
        if not npz.exists():
            raise ResultFileError(f"{npz}: no such result file")
        try:
            with np.load(npz, allow_pickle=False) as data:
                if not isinstance(data, np.lib.npyio.NpzFile):
                    raise ResultFileError(f"{npz}: a single .npy array, not a sioc result archive")
                arrays = {k: data[k] for k in data.files if k not in ("__metadata__", "__save_id__")}
                meta_txt = str(data["__metadata__"]) if "__metadata__" in data.files else None
                save_id = str(data["__save_id__"]) if "__save_id__" in data.files else None
        except ResultFileError:
            raise
        except (zipfile.BadZipFile, zipfile.LargeZipFile) as exc:
            raise ResultFileError(f"{npz}: not a valid NPZ archive ({exc}); truncated or corrupt") from exc
        except ValueError as exc:
            msg = str(exc)
            if "pickle" in msg:
                msg = "not an NPZ archive (unrecognized content)"
            raise ResultFileError(f"{npz}: {msg}") from exc
        except (OSError, EOFError, KeyError) as exc:
            raise ResultFileError(f"{npz}: cannot read ({type(exc).__name__}: {exc}); truncated "
                                  "or corrupt") from exc
        except Exception as exc:    # zlib.error and the like from a damaged member
            raise ResultFileError(f"{npz}: damaged archive member ({type(exc).__name__}: {exc})") from exc
        if man is not None and save_id != man["save_id"]:
            raise ResultFileError(f"{npz}: save id {save_id!r} differs from the manifest's "
                                  f"{man['save_id']!r} (files from different saves)")
        meta = {}
        if meta_txt is not None:
            try:
                tree = json.loads(meta_txt)
                meta = decode_metadata(tree) if save_id is not None else tree
            except (json.JSONDecodeError, ValueError) as exc:
                raise ResultFileError(f"{npz}: metadata is not valid JSON ({exc})") from exc
            if not isinstance(meta, dict):
                raise ResultFileError(f"{npz}: metadata is a JSON {type(meta).__name__}, expected an object")
        if "t" not in arrays:
            raise ResultFileError(f"{npz}: no time array 't' (arrays: {sorted(arrays)})")
        return cls(arrays, meta)
