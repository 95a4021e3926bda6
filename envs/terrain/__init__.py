"""Terrain for the legged suite: height-map generators, height queries / MuJoCo hfields, and the
stage curriculum.

* :mod:`envs.terrain.generators` — ``hills``, ``discrete_hills``, ``steps``, ``inclining_steps``,
  ``stairs``; the ``TERRAINS`` registry with per-type stage ranges; ``stage_params``, ``generate``.
* :mod:`envs.terrain.heightfield` — :class:`HeightField` (x-major map, vectorised ``height``),
  :func:`add_hfield` (MuJoCo asset + geom matching the map), :func:`tile_maps` (one tile per env).
* :mod:`envs.terrain.curriculum` — :class:`TerrainCurriculum` (per-type caps raised by
  traversability at the cap; uniform mode for the student).
"""

from envs.terrain.curriculum import TerrainCurriculum
from envs.terrain.generators import (
    DEFAULT_N_STAGES,
    DEFAULT_RESOLUTION,
    DEFAULT_SHAPE,
    TERRAINS,
    TerrainType,
    discrete_hills,
    generate,
    grid_shape,
    hills,
    inclining_steps,
    stage_params,
    stairs,
    steps,
)
from envs.terrain.heightfield import HeightField, Tiles, add_hfield, tile_maps, write_tile

__all__ = [
    "DEFAULT_N_STAGES",
    "DEFAULT_RESOLUTION",
    "DEFAULT_SHAPE",
    "TERRAINS",
    "HeightField",
    "TerrainCurriculum",
    "TerrainType",
    "Tiles",
    "add_hfield",
    "discrete_hills",
    "generate",
    "grid_shape",
    "hills",
    "inclining_steps",
    "stage_params",
    "stairs",
    "steps",
    "tile_maps",
    "write_tile",
]
