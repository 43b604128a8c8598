"""Plants: the internal symplectic DAE plant and the MuJoCo co-simulation plant.

MuJoCo is imported only when a MuJoCo plant is built, so ``import sioc.plants`` works
without it.
"""
from .internal import InternalPlant
from .mjcf_writer import build_mujoco, to_mjcf
from .mujoco_plant import MujocoPlant, PlantDivergenceError

__all__ = ["InternalPlant", "MujocoPlant", "PlantDivergenceError", "to_mjcf", "build_mujoco"]
