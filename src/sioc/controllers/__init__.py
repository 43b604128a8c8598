"""Controllers: the symplectic IOC (paper eqs 35-53), references, and the baselines.

Every controller follows :class:`sioc.interfaces.Controller`: ``reset(state)`` then
``step(t, state) -> u`` once per sampling period.

* :class:`SymplecticIOC` with :class:`IOCOptions` - the paper's instantaneous optimal
  control, solved inside the Newton iteration of the symplectic step, with an LCP
  (Lemke) for the input bounds; optionally joint position / velocity limits on the next
  state as rows of the same LCP (:class:`StateLimits`, ``IOCOptions(joint_limits=...)``).  ``IOCOptions()`` defaults to the robust extensions
  chosen from the closed-loop analysis (end-point velocity weight, soft start);
  ``IOCOptions.paper()`` is the paper's method exactly.
* References (the desired output ``y~(t)``): :class:`Circle` (eq 54),
  :class:`Helix` (eq 58), :class:`RandomPath`, :class:`CallableReference`.
* Baselines: :class:`PDController` (PD + gravity / inverse-dynamics feedforward),
  :class:`NMPC1` (backward Euler + RPROP), :class:`NMPC2` (index-1 DAE, collocation,
  IPOPT); :func:`make_controller` builds any of them by name.

The acados peer (``sioc.controllers.acados_peer``) is not imported here: it needs its
own virtual environment (``make bench-peers``).
"""
from .ioc import IOCOptions, SymplecticIOC
from .limits import StateLimits
from .nmpc import NMPC1, NMPC1Options, NMPC2, NMPC2Options
from .pd import PDController, PDOptions, paper_pd_options
from .references import CallableReference, Circle, Helix, RandomPath, Reference, make_reference
from .registry import controller_names, make_controller

__all__ = ["SymplecticIOC", "IOCOptions", "StateLimits", "PDController", "PDOptions", "paper_pd_options",
           "NMPC1", "NMPC1Options", "NMPC2", "NMPC2Options", "Reference", "Circle", "Helix",
           "RandomPath", "CallableReference", "make_reference", "make_controller", "controller_names"]
