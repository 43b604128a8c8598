"""The controller and plant interfaces shared by every controller and plant.

A *plant* owns the true dynamics and reports measured states; a *controller* maps
(t_k, measured state) to the input u_{k+1} held over [t_k, t_{k+1}].
"""
from __future__ import annotations

import numpy as np

from ..errors import OptionsError
from ..interfaces import Controller, Plant, PlantState, Status, StepStats

__all__ = ["PlantState", "Controller", "Plant", "Status", "StepStats", "check_bounds", "as_weight_matrix", "as_bounds"]


def check_bounds(u_min, u_max) -> None:
    """Shared validation of input bounds (scalars or vectors): no NaN, compatible shapes,
    u_min <= u_max; raises OptionsError naming the problem."""
    lo, hi = np.asarray(u_min, float), np.asarray(u_max, float)
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
        raise OptionsError("u_min and u_max must not contain NaN")
    try:
        bad = np.any(lo > hi)
    except ValueError:
        raise OptionsError(f"u_min and u_max have incompatible shapes {lo.shape}, {hi.shape}") from None
    if bad:
        raise OptionsError(f"infeasible bounds: u_min > u_max (u_min={lo.tolist()}, u_max={hi.tolist()})")


def as_weight_matrix(value, size: int, what: str) -> np.ndarray:
    """A (size, size) matrix from a scalar (times I), a diagonal vector or a matrix."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = float(a) * np.eye(size)
    elif a.ndim == 1:
        a = np.diag(a)
    if a.shape != (size, size):
        raise OptionsError(f"{what} must be a scalar, a ({size},) diagonal or a ({size}, {size}) matrix, "
                           f"got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise OptionsError(f"{what} must be finite")
    return a


def as_bounds(value, size: int, what: str) -> np.ndarray:
    """A (size,) bound vector from a scalar or a vector (no NaN; +-inf allowed)."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.full(size, float(a))
    if a.shape != (size,):
        raise OptionsError(f"{what} must be a scalar or have shape ({size},), got {a.shape}")
    if np.any(np.isnan(a)):
        raise OptionsError(f"{what} must not contain NaN")
    return a
