"""The exact Jacobian of the IOC fixed-point map psi, re-exported for back-compatibility.

It lives in :mod:`sioc.controllers.psi`: the controller itself uses it
(:meth:`sioc.controllers.ioc.SymplecticIOC.psi_jacobian`), and ``controllers`` sits below
``analysis`` in the package's layers (issue 24, ``tests/test_layers.py``).
"""
from ..controllers.psi import psi_function, psi_jacobian_at

__all__ = ["psi_function", "psi_jacobian_at"]
