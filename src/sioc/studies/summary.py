"""Summary figures and tables of a study: heatmap over two parameters, Pareto front of
tracking error against controller CPU time per controller, and a robustness table
(Markdown + CSV).  :func:`summarize` draws what fits the study's varying parameters."""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from ..results import atomic_write_text

__all__ = ["UNITS", "robustness_table", "heatmap", "pareto", "pareto_front", "summarize", "varying"]

#: axis labels with units for parameters and metrics
UNITS = {"Q_hat": "Q̂ (weight, 1)", "R_hat": "R̂ (weight, 1)", "Qv_hat": "Q̂v (weight, s²)", "bound": "|u| bound (N m)",
         "eta": "η (s)", "mass_scale": "plant mass / model mass (1)", "inertia_scale": "plant inertia scale (1)",
         "damping": "joint damping (N m s/rad)", "friction": "joint friction (N m)",
         "actuator_gain": "actuator gain (1)", "actuator_limit": "actuator limit / bound (1)",
         "noise_std": "sensor noise σ (m)", "delay_steps": "input delay (steps)",
         "ioc_method": "IOC method (defaults / paper)", "compensate_delay": "IOC compensates the delay",
         "error_rms_m": "tracking error RMS (m)", "error_max_m": "tracking error max (m)",
         "cpu_median_us": "controller CPU per step, median (µs)", "cpu_p99_us": "controller CPU per step, p99 (µs)",
         "saturated_fraction": "saturated steps (fraction)", "newton_iterations_mean": "Newton iterations / step",
         "path_radius": "path radius (m)", "path_period": "path period (s)",
         "orientation_error_rms_rad": "orientation error RMS (rad)",
         "orientation_error_max_rad": "orientation error max (rad)"}

_TABLE_COLS = ("cases", "completed", "error_rms_median_m", "error_rms_max_m", "error_max_m", "saturated_fraction",
               "cpu_median_us", "cpu_p99_us", "failures")


def varying(rows, exclude=("seed", "robot_path", "robot_sha256")) -> list[str]:
    """Parameter columns that take more than one value over ``rows`` (in column order; a
    model-file parameter absent from a bundled robot's row counts as None)."""
    from .spec import CaseParams
    import dataclasses
    names = [f.name for f in dataclasses.fields(CaseParams) if f.name not in exclude]
    return [n for n in names if len({_hashable(r.get(n)) for r in rows}) > 1]


def _hashable(v):
    if isinstance(v, (list, tuple)):
        return tuple(v)
    return "nan" if isinstance(v, float) and math.isnan(v) else v


def _groups(rows, by):
    g = {}
    for r in rows:
        g.setdefault(tuple(_hashable(r.get(b)) for b in by), []).append(r)
    return dict(sorted(g.items(), key=lambda kv: tuple(_order(x) for x in kv[0])))


def _order(x):
    """Sort key of a parameter value: numbers first, by value, then the rest by text."""
    if isinstance(x, (int, float)) and not isinstance(x, bool):
        return (0, x, "")
    return (1, 0.0, str(x))


def _fmt(v):
    if isinstance(v, float):
        return "—" if math.isnan(v) else f"{v:.3g}"
    return str(v)


def robustness_table(rows, by, stem) -> dict:
    """One line per combination of the ``by`` parameters: number of cases, completed ones,
    median and max of the error RMS (m), the largest error (m), mean saturated fraction, the
    median / p99 controller CPU (us, medians over the cases) and the failure reasons.
    Writes ``stem.md`` and ``stem.csv``; returns their paths."""
    stem = Path(stem)
    lines = []
    for key, grp in _groups(rows, list(by)).items():
        ok = [r for r in grp if r["status"] == "completed"]
        err = np.array([r["error_rms_m"] for r in ok], float)
        fails = sorted({r["failure_type"] or r["status"] for r in grp if r["status"] != "completed"})
        lines.append(list(key) + [len(grp), len(ok),
                                  float(np.median(err)) if err.size else math.nan,
                                  float(np.max(err)) if err.size else math.nan,
                                  float(np.max([r["error_max_m"] for r in ok])) if ok else math.nan,
                                  float(np.mean([r["saturated_fraction"] for r in ok])) if ok else math.nan,
                                  float(np.median([r["cpu_median_us"] for r in ok])) if ok else math.nan,
                                  float(np.median([r["cpu_p99_us"] for r in ok])) if ok else math.nan,
                                  ", ".join(fails)])
    header = list(by) + list(_TABLE_COLS)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows(lines)
    atomic_write_text(stem.with_suffix(".csv"), buf.getvalue())
    md = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    md += ["| " + " | ".join(_fmt(v) for v in ln) + " |" for ln in lines]
    atomic_write_text(stem.with_suffix(".md"), "\n".join(md) + "\n")
    return {"md": stem.with_suffix(".md"), "csv": stem.with_suffix(".csv")}


def heatmap(rows, x, y, value, path, *, title=None, log=True):
    """Median of ``value`` over the completed cases of each (x, y) cell, as an image
    (log10 colour scale by default; failed-only cells are blank and marked 'x')."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    xs = sorted({r[x] for r in rows})
    ys = sorted({r[y] for r in rows})
    Z = np.full((len(ys), len(xs)), np.nan)
    failed = np.zeros_like(Z, bool)
    for (vx, vy), grp in _groups(rows, [x, y]).items():
        vals = [r[value] for r in grp if r["status"] == "completed" and np.isfinite(r[value])]
        i, j = ys.index(vy), xs.index(vx)
        if vals:
            Z[i, j] = np.median(vals)
        else:
            failed[i, j] = True
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    data = np.log10(np.where(Z > 0, Z, np.nan)) if log else Z
    im = ax.imshow(data, origin="lower", aspect="auto", cmap="viridis")
    for i, j in zip(*np.nonzero(failed)):
        ax.text(j, i, "x", ha="center", va="center", color="red")
    for i in range(len(ys)):
        for j in range(len(xs)):
            if np.isfinite(Z[i, j]):
                ax.text(j, i, f"{Z[i, j]:.2g}", ha="center", va="center", color="w", fontsize=7)
    ax.set_xticks(range(len(xs)), [f"{v:g}" if isinstance(v, float) else str(v) for v in xs], rotation=45)
    ax.set_yticks(range(len(ys)), [f"{v:g}" if isinstance(v, float) else str(v) for v in ys])
    ax.set_xlabel(UNITS.get(x, x))
    ax.set_ylabel(UNITS.get(y, y))
    cb = fig.colorbar(im, ax=ax)
    cb.set_label(("log10 " if log else "") + UNITS.get(value, value))
    ax.set_title(title or f"{UNITS.get(value, value)} (median over cases; x: all failed)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def pareto_front(points) -> list[int]:
    """Indices of the non-dominated points of (cost, error) pairs (both minimized), by cost."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def pareto(rows, path, *, title=None, cost="cpu_median_us", error="error_rms_m"):
    """Tracking error against controller CPU per step, one colour per controller: every
    completed case as a dot, each controller's Pareto front as a line; skipped controllers
    are named in the legend with their status (the reason is in the rows); open circles mark
    the front."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    for name, grp in _groups(rows, ["controller"]).items():
        ok = [r for r in grp if r["status"] == "completed" and np.isfinite(r[cost]) and np.isfinite(r[error])]
        if not ok:
            why = sorted({r["status"] for r in grp})
            ax.plot([], [], " ", label=f"{name[0]}: no completed case ({', '.join(why)})")
            continue
        pts = [(r[cost], r[error]) for r in ok]
        line = ax.scatter(*zip(*pts), s=14, alpha=0.5, label=f"{name[0]} ({len(ok)} cases)")
        fr = [pts[i] for i in pareto_front(pts)]
        ax.step(*zip(*fr), where="post", color=line.get_facecolor()[0], lw=1.5, marker="o", mfc="none", ms=8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(UNITS.get(cost, cost))
    ax.set_ylabel(UNITS.get(error, error))
    ax.set_title(title or "Pareto front: tracking error vs controller CPU")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def summarize(out, *, rows=None) -> dict:
    """Draw the summary of the study in ``out``: the robustness table over the varying
    parameters (always; plus one table per varying parameter with the others pooled), a heatmap
    of the error RMS over the first two varying numeric parameters (pooled, and one per
    combination of the other varying parameters when there are 2 to 8), and the Pareto
    figure when the controller or its weights vary."""
    from .store import StudyStore
    out = Path(out)
    rows = StudyStore(out).rows() if rows is None else rows
    if not rows:
        return {}
    var = varying(rows)
    outputs = {"table": {k: str(v) for k, v in robustness_table(rows, var or ["robot"], out / "robustness").items()}}
    if len(var) > 1:      # one marginal table per varying parameter (all other parameters pooled)
        outputs["by_parameter"] = {v: str(robustness_table(rows, [v], out / f"robustness_by_{v}")["md"])
                                   for v in var}
    numeric = [v for v in var if all(isinstance(r.get(v), (int, float)) and not isinstance(r.get(v), bool)
                                     for r in rows)]
    if len(numeric) >= 2:
        x, y = numeric[0], numeric[1]
        outputs["heatmap"] = str(heatmap(rows, x, y, "error_rms_m", out / "heatmap_error_rms.png"))
        rest = [v for v in var if v not in (x, y)]
        facets = _groups(rows, rest) if rest else {}
        if 1 < len(facets) <= 8:      # one heatmap per combination of the other varying parameters
            outputs["heatmaps"] = []
            for vals, grp in facets.items():
                tag = "__".join(f"{k}={_fmt(v)}" for k, v in zip(rest, vals))
                title = f"{UNITS['error_rms_m']}, " + ", ".join(f"{k} = {_fmt(v)}" for k, v in zip(rest, vals))
                outputs["heatmaps"].append(str(heatmap(grp, x, y, "error_rms_m", out / f"heatmap_error_rms__{tag}.png",
                                                       title=title)))
    if {"controller", "Q_hat", "R_hat", "Qv_hat"} & set(var):
        outputs["pareto"] = str(pareto(rows, out / "pareto.png"))
    return outputs
