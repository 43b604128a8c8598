"""Metrics of the paper's tables (computed over a time window, default 4-20 s).

RMS is the ordinary root mean square sqrt(sum(x_k^2) / N).  The printed eq (57),
sqrt(sum(x_k^2)) / N, is smaller by a factor sqrt(N) (about 89 for the 8000
samples of 4-20 s at 2 ms); the paper's tables cannot have used it (its M1 RMS
10.31 N m would then mean an ordinary RMS of ~920 N m under a 50 N m bound), so
eq (57) is a misprint.  :func:`paper_eq57_rms` computes it for the record.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import OptionsError

__all__ = ["rms", "paper_eq57_rms", "tracking_stats", "control_stats", "chatter_index",
           "iteration_histogram"]


def rms(x, axis=0):
    x = np.asarray(x, float)
    return np.sqrt(np.mean(x ** 2, axis=axis))


def paper_eq57_rms(x, axis=0):
    x = np.asarray(x, float)
    return np.sqrt(np.sum(x ** 2, axis=axis)) / x.shape[axis]


def _window(res, t0, t1):
    """Mask of the samples with t0 <= t <= t1 (s); OptionsError unless t0 <= t1 are numbers."""
    try:
        a, b = float(t0), float(t1)
    except (TypeError, ValueError):
        raise OptionsError(f"metrics window needs numbers t0 <= t1, got t0={t0!r}, t1={t1!r}") from None
    if math.isnan(a) or math.isnan(b) or a > b:
        raise OptionsError(f"metrics window needs t0 <= t1 (s), got t0={t0!r}, t1={t1!r}")
    return (res.t >= t0 - 1e-9) & (res.t <= t1 + 1e-9)


def tracking_stats(res, t0=4.0, t1=20.0, labels=("X", "Y", "Z")) -> dict:
    """RMS and max |e| (m) of the tracking error per output component over [t0, t1]."""
    w = _window(res, t0, t1)
    e = res.error[w]
    out = {}
    if e.shape[0] == 0:   # a run that stopped before the window
        nan = float("nan")
        for i in range(e.shape[1]):
            out[labels[i]] = {"rms_m": nan, "max_abs_m": nan}
        out["norm"] = {"rms_m": nan, "max_abs_m": nan}
        return out
    for i in range(e.shape[1]):
        out[labels[i]] = {"rms_m": float(rms(e[:, i])), "max_abs_m": float(np.abs(e[:, i]).max())}
    out["norm"] = {"rms_m": float(rms(np.linalg.norm(e, axis=1))),
                   "max_abs_m": float(np.linalg.norm(e, axis=1).max())}
    return out


def control_stats(res, t0=4.0, t1=20.0, names=None) -> dict:
    """RMS, max and min of each input over [t0, t1] (N m)."""
    w = _window(res, t0, t1)
    u = res.u[w]
    names = names or [f"u{i+1}" for i in range(u.shape[1])]
    if u.shape[0] == 0:
        return {n: {"rms": float("nan"), "max": float("nan"), "min": float("nan")} for n in names}
    return {names[i]: {"rms": float(rms(u[:, i])), "max": float(u[:, i].max()), "min": float(u[:, i].min())}
            for i in range(u.shape[1])}


def chatter_index(res, t0=1.0, t1=None) -> float:
    """RMS of the second difference of u over [t0, t1] (N m): ~|u''| eta^2 for smooth
    inputs (1e-4 N m here), of the order of the input itself when it chatters."""
    t1 = res.t[-1] if t1 is None else t1
    w = _window(res, t0, t1)
    u = res.u[w]
    if len(u) < 3:
        return float("nan")
    return float(rms(np.diff(u, 2, axis=0).ravel()))


def iteration_histogram(res, t0=0.0, t1=None) -> dict:
    t1 = res.t[-1] if t1 is None else t1
    w = _window(res, t0, t1) & (np.arange(len(res.t)) > 0)
    vals, counts = np.unique(res.iterations[w], return_counts=True)
    return {int(v): int(c) for v, c in zip(vals, counts)}
