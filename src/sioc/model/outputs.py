"""Tracked outputs y(q): global positions of points fixed in bodies."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ModelError
from .bodies import as_vector

__all__ = ["PointOutput"]


@dataclass(frozen=True)
class PointOutput:
    """Global position (m) of ``point`` (body frame) of ``body``; optional component subset.

    ``components`` selects global axes, e.g. ``(0, 1)`` for X and Y of a planar arm.
    Several outputs stack in the order they are added to the model.
    """

    name: str
    body: str
    point: np.ndarray
    components: tuple[int, ...] = (0, 1, 2)

    def __post_init__(self):
        object.__setattr__(self, "point", as_vector(self.point, 3, f"output {self.name!r}: point"))
        try:
            comps = tuple(int(c) for c in self.components)
        except (TypeError, ValueError):
            raise ModelError(f"output {self.name!r}: components must be distinct values in (0, 1, 2), "
                             f"got {self.components!r}") from None
        if not comps or any(c not in (0, 1, 2) for c in comps) or len(set(comps)) != len(comps):
            raise ModelError(f"output {self.name!r}: components must be distinct values in (0, 1, 2), "
                             f"got {self.components!r}")
        object.__setattr__(self, "components", comps)

    @property
    def size(self) -> int:
        return len(self.components)

    def rows(self, kin):
        p = kin.point(self.body, self.point)
        return [p[c] for c in self.components]
