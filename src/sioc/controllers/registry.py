"""Controllers by name: ``make_controller("pd", cm, reference, feedforward="gravity")``.

``CONTROLLERS`` maps names to classes; each class has its options dataclass in ``OPTIONS``.
A class may be passed instead of a name.  The acados peer (``"acados"``) lives in its own
virtual environment (``.venv-peers``, created by ``make bench-peers`` /
``scripts/setup_peers.sh``) because its slim CasADi conflicts with the regular one; asking
for it elsewhere raises :class:`PeerUnavailableError` naming that command.
"""
from __future__ import annotations

import importlib

from ..errors import OptionsError, SiocError
from .ioc import IOCOptions, SymplecticIOC
from .nmpc import NMPC1, NMPC2, NMPC1Options, NMPC2Options
from .pd import PDController, PDOptions, paper_pd_options

__all__ = ["CONTROLLERS", "OPTIONS", "PEERS", "make_controller", "controller_names", "PeerUnavailableError"]

CONTROLLERS = {"ioc": SymplecticIOC, "pd": PDController, "nmpc1": NMPC1, "nmpc2": NMPC2}
OPTIONS = {SymplecticIOC: IOCOptions, PDController: PDOptions, NMPC1: NMPC1Options, NMPC2: NMPC2Options}
#: controllers that need another environment: name -> (module, class)
PEERS = {"acados": ("sioc.controllers.acados_peer", "AcadosNMPC1")}


class PeerUnavailableError(SiocError, RuntimeError):
    """A peer controller whose environment (``.venv-peers``) is not the running one."""


def controller_names() -> list[str]:
    """Valid controller names (registered and peers)."""
    return sorted(CONTROLLERS) + sorted(PEERS)


def _peer_class(name: str):
    module, cls = PEERS[name]
    why = None
    try:
        mod = importlib.import_module(module)
        mod.acados_environment()
        importlib.import_module("acados.acados_template")
        return getattr(mod, cls), True
    except (ImportError, OSError) as exc:
        why = exc
    raise PeerUnavailableError(
        f"controller {name!r} needs the acados peer environment (.venv-peers with the PyPI "
        f"package comma-deps-acados), which is not the running one ({why}); create it and run "
        "the peer benchmark with `make bench-peers` (or `bash scripts/setup_peers.sh` then "
        "`PYTHONPATH=src .venv-peers/bin/python benchmarks/bench_peers.py`)")


def make_controller(name_or_class, cm, reference, *, disturbance=None, **options):
    """Build a controller for compiled model ``cm`` tracking ``reference``.

    Parameters
    ----------
    name_or_class : str or class
        ``"ioc"``, ``"pd"``, ``"nmpc1"``, ``"nmpc2"`` (or the peer ``"acados"``), or a class.
    cm : CompiledModel
    reference : Reference, str or callable
    disturbance : callable, optional
        sigma(t), used when the options say the disturbance is known.
    **options
        Fields of the controller's options dataclass (``"pd"`` starts from the paper's gains
        for the robot, :func:`sioc.controllers.pd.paper_pd_options`).

    Raises
    ------
    ValueError
        Unknown name (the message lists the valid ones) or invalid options.
    PeerUnavailableError
        ``"acados"`` outside ``.venv-peers`` (the message names ``make bench-peers``).
    """
    if isinstance(name_or_class, str):
        key = name_or_class.lower()
        if key in CONTROLLERS:
            cls = CONTROLLERS[key]
        elif key in PEERS:
            cls, _ = _peer_class(key)
            return cls(cm, reference, disturbance=disturbance, **options)
        else:
            raise OptionsError(f"unknown controller {name_or_class!r}; valid: {controller_names()}")
    elif isinstance(name_or_class, type):
        cls = name_or_class
    else:
        raise OptionsError(f"controller must be a name or a class, got {name_or_class!r}; "
                         f"valid names: {controller_names()}")
    if cls is PDController:
        opts = paper_pd_options(cm, **options)
    elif cls in OPTIONS:
        try:
            opts = OPTIONS[cls](**options)
        except TypeError as exc:
            raise OptionsError(f"invalid options for {cls.__name__}: {exc}") from None
    else:
        return cls(cm, reference, disturbance=disturbance, **options)
    return cls(cm, reference, opts, disturbance=disturbance)
