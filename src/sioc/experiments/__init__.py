"""Experiments: closed loops, metrics, tables, figures and the paper's reproductions.

* :func:`run_closed_loop` - run any controller against any plant for ``t_final``
  seconds and return a :class:`sioc.Result`.
* Metrics (:func:`tracking_stats`, :func:`control_stats`, :func:`rms`, ...) and
  Markdown / CSV tables.
* Reproductions, each writing figures, tables and ``summary.json`` into a folder
  (the CLI commands call them): :func:`~sioc.experiments.serial.reproduce_serial`
  (paper sec. V.A), :func:`~sioc.experiments.delta.reproduce_delta` (sec. V.B),
  :func:`~sioc.experiments.comparison.compare_serial` /
  :func:`~sioc.experiments.comparison.compare_delta` (baselines side by side),
  :func:`~sioc.experiments.cosim.cosim_serial` / :func:`~sioc.experiments.cosim.cosim_delta`
  (MuJoCo virtual experiment), :func:`~sioc.experiments.demo.run_demo` (``sioc demo``).

The reproduction modules are imported on first use (they pull in matplotlib and,
for co-simulation, MuJoCo), so ``import sioc.experiments`` stays fast.
"""
from .closed_loop import check_pairing, run_closed_loop
from .metrics import control_stats, rms, tracking_stats

__all__ = ["run_closed_loop", "check_pairing", "tracking_stats", "control_stats", "rms"]
