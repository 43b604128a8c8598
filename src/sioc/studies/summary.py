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

__all__ = ["UNITS", "robustness_table", "heatmap", "pareto", "pareto_front", "summarize", "varying",
           "robustness_map", "plane_rows", "MAP_PARAMS", "MAP_PLANES", "robustness_map_figures"]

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
         "orientation_error_max_rad": "orientation error max (rad)",
         "saturated_fraction_window": "saturated steps after the window start (fraction)"}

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
    if "ioc_method" in var:          # issue 12's robustness map: with and without the fixes
        outputs["robustness_maps"] = robustness_map_figures(rows, out)
    return outputs


# ------------------------------------------------------------------ robustness map (issue 12)
#: model-error parameters of a robustness map; a map plane fixes all but two at their nominal
#: (CaseParams default) values
MAP_PARAMS = ("mass_scale", "inertia_scale", "noise_std", "delay_steps", "friction", "damping", "actuator_gain",
              "actuator_limit")
#: the planes :func:`robustness_map_figures` draws when the study has them
MAP_PLANES = (("mass_scale", "noise_std"), ("mass_scale", "inertia_scale"), ("mass_scale", "delay_steps"),
              ("mass_scale", "friction"))
_MAP_AXES = {"mass_scale": ("plant mass error (%)", lambda v: f"{100 * (v - 1):+.0f}"),
             "inertia_scale": ("plant inertia error (%, on top of the mass)", lambda v: f"{100 * (v - 1):+.0f}"),
             "noise_std": ("sensor noise σ (m)", lambda v: "0" if v == 0 else f"{v:.0e}".replace("e-0", "e-")),
             "delay_steps": ("input delay (sampling periods η)", lambda v: f"{v:d}"),
             "friction": ("joint dry friction (N m)", lambda v: f"{v:g}")}
_METHOD_LABEL = {"paper": "without fixes (paper's method)", "robust": "with fixes (Q̂d = 0.5 η² Q̂, 1 s soft start)"}


def plane_rows(rows, x, y):
    """The rows of the (x, y) plane: every other :data:`MAP_PARAMS` entry at its nominal value."""
    from .spec import CaseParams
    nominal = CaseParams()
    others = [k for k in MAP_PARAMS if k not in (x, y)]
    return [r for r in rows if all(r[k] == getattr(nominal, k) for k in others if k in r)]


def _cell_grid(rows, x, y, value):
    """xs, ys, Z (median of value over the completed cases), failed mask (no completed case)."""
    xs = sorted({r[x] for r in rows})
    ys = sorted({r[y] for r in rows})
    Z = np.full((len(ys), len(xs)), np.nan)
    failed = np.zeros(Z.shape, bool)
    for (vx, vy), grp in _groups(rows, [x, y]).items():
        vals = [r[value] for r in grp if r["status"] == "completed" and np.isfinite(r[value])]
        i, j = ys.index(vy), xs.index(vx)
        if vals:
            Z[i, j] = np.median(vals)
        else:
            failed[i, j] = True
    return xs, ys, Z, failed


def robustness_map(rows, path, *, x="mass_scale", y="noise_std",
                   metrics=("error_rms_m", "error_max_m", "saturated_fraction_window"), title=None):
    """Issue 12's robustness map: heatmaps of ``metrics`` over the (x, y) plane
    (:func:`plane_rows`), one row of panels per robot, and per metric the paper's method and the
    fixes (``ioc_method`` "paper" / "robust") side by side on one shared colour scale (errors in
    m on a log10 scale, saturated fractions on 0..1).  Cell text: the value (median over the
    cell's completed cases); red "fail": no case of the cell completed (a failed run).
    Returns the path of the PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm, Normalize
    rows = plane_rows(rows, x, y)
    robots = sorted({r["robot"] for r in rows})
    methods = [m for m in ("paper", "robust") if any(r["ioc_method"] == m for r in rows)]
    nr, nc = len(robots), len(metrics) * len(methods)
    W, H = 3.3 * nc + 1.0, 3.3 * nr + 1.0
    fig, axes = plt.subplots(nr, nc, figsize=(W, H), squeeze=False)
    fig.subplots_adjust(left=0.9 / W, right=1 - 0.2 / W, bottom=0.75 / H, top=1 - 0.85 / H, wspace=0.45,
                        hspace=0.75)
    xl, xf = _MAP_AXES.get(x, (UNITS.get(x, x), lambda v: f"{v:g}"))
    yl, yf = _MAP_AXES.get(y, (UNITS.get(y, y), lambda v: f"{v:g}"))
    for i, robot in enumerate(robots):
        rr = [r for r in rows if r["robot"] == robot]
        plant = ", ".join(sorted({r["plant"] for r in rr}))
        window = min(r["window_s"] for r in rr)
        for k, metric in enumerate(metrics):
            grids = {m: _cell_grid([r for r in rr if r["ioc_method"] == m], x, y, metric) for m in methods}
            vals = np.concatenate([g[2][np.isfinite(g[2])].ravel() for g in grids.values()] + [np.array([])])
            is_err = metric.startswith("error")
            if is_err:
                pos = vals[vals > 0]
                lo, hi = (pos.min(), pos.max()) if pos.size else (1e-9, 1e-8)
                norm = LogNorm(vmin=lo, vmax=max(hi, lo * 10))
                cmap = "viridis"
            else:
                norm, cmap = Normalize(vmin=0.0, vmax=1.0), "magma"
            im = None
            for jm, m in enumerate(methods):
                ax = axes[i, k * len(methods) + jm]
                xs, ys, Z, failed = grids[m]
                ax.set_facecolor("0.85")
                im = ax.imshow(np.ma.masked_invalid(np.where(Z > 0, Z, np.nan) if is_err else Z), origin="lower",
                               aspect="auto", cmap=cmap, norm=norm)
                for a in range(len(ys)):
                    for b in range(len(xs)):
                        if failed[a, b]:
                            ax.text(b, a, "fail", ha="center", va="center", color="red", fontsize=7, weight="bold")
                        elif np.isfinite(Z[a, b]):
                            z = Z[a, b]
                            light = (norm(z) if z > 0 or not is_err else 0.0) > 0.6
                            txt = (f"{z:.0e}".replace("e-0", "e-").replace("e+00", "") if is_err
                                   else f"{z:.2f}".replace("0.", ".").replace("1.00", "1"))
                            ax.text(b, a, txt, ha="center", va="center", fontsize=6.5, color="k" if light else "w")
                ax.set_xticks(range(len(xs)), [xf(v) for v in xs], fontsize=7)
                ax.set_yticks(range(len(ys)), [yf(v) for v in ys], fontsize=7)
                ax.set_xlabel(xl, fontsize=8)
                if k == 0 and jm == 0:
                    ax.set_ylabel(f"{robot} ({plant})\n{yl}", fontsize=8)
                short = {"error_rms_m": f"error RMS, t ≥ {window:g} s (m)",
                         "error_max_m": f"max error, t ≥ {window:g} s (m)",
                         "saturated_fraction_window": f"saturated steps, t ≥ {window:g} s"}.get(metric, metric)
                ax.set_title(f"{short}\n{_METHOD_LABEL.get(m, m)}", fontsize=7.5)
            cb = fig.colorbar(im, ax=[axes[i, k * len(methods) + jm] for jm in range(len(methods))], shrink=0.9,
                              pad=0.02)
            cb.ax.tick_params(labelsize=7, which="both")
            cb.set_label(UNITS.get(metric, metric) + (" (log)" if is_err else ""), fontsize=7)
    fig.suptitle(title or f"Issue 12 robustness map: IOC over {xl} × {yl}, without and with the fixes "
                          "(shared colour scale per metric; grey: no value, red: failed run)", fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def robustness_map_figures(rows, out, *, prefix="robustness_map", planes=MAP_PLANES) -> list[str]:
    """:func:`robustness_map` for every plane of ``planes`` that the rows span (more than one
    value of each axis on the plane), written as ``out/<prefix>__<x>__<y>.png``."""
    paths = []
    for x, y in planes:
        pr = plane_rows(rows, x, y)
        if len({r[x] for r in pr}) > 1 and len({r[y] for r in pr}) > 1:
            paths.append(str(robustness_map(rows, Path(out) / f"{prefix}__{x}__{y}.png", x=x, y=y)))
    return paths
