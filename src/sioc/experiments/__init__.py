"""Experiments: the generic closed loop, metrics, figures and ``sioc track``.

* :func:`run_closed_loop` - run any controller against any plant for ``t_final``
  seconds and return a :class:`sioc.Result`.
* Metrics (:func:`tracking_stats`, :func:`control_stats`, :func:`rms`, ...).
* :mod:`sioc.experiments.plots` - matplotlib helpers (mechanism skeletons, animations).
* :mod:`sioc.experiments.track` - track a path with any model file (``sioc track``).

The paper's reproductions, built on these, are in :mod:`sioc.reproduce` (one layer up,
above :mod:`sioc.studies`).
"""
from .closed_loop import check_pairing, run_closed_loop
from .metrics import control_stats, rms, tracking_stats

__all__ = ["run_closed_loop", "check_pairing", "tracking_stats", "control_stats", "rms"]
