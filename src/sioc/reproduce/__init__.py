"""The paper's reproductions (section V): each writes figures, tables and ``summary.json``
into a folder, and the CLI commands call them.

* :func:`~sioc.reproduce.serial.reproduce_serial` - the planar serial arm (sec. V.A,
  Tables I-II, Figs 2-4; ``sioc reproduce serial``);
* :func:`~sioc.reproduce.delta.reproduce_delta` - the delta robot (sec. V.B, Figs 5-8);
* :func:`~sioc.reproduce.comparison.compare_serial` /
  :func:`~sioc.reproduce.comparison.compare_delta` - the baselines side by side;
* :func:`~sioc.reproduce.cosim.cosim_serial` / :func:`~sioc.reproduce.cosim.cosim_delta` -
  the MuJoCo virtual experiment (``sioc cosim``);
* :func:`~sioc.reproduce.demo.run_demo` - ``sioc demo``;
* :func:`~sioc.reproduce.uncontrolled.run_uncontrolled` - the uncontrolled serial arm;
  :mod:`sioc.reproduce.tables` - the Markdown / CSV writers of their tables.

They are built on the generic layers below them: the closed loop, metrics and figures of
:mod:`sioc.experiments`, the robots of :mod:`sioc.robots` and the studies of
:mod:`sioc.studies` (the weight sweeps and robustness cases run as studies).  Nothing is
imported here (the modules pull in matplotlib and, for co-simulation, MuJoCo), so
``import sioc.reproduce`` stays fast.
"""
